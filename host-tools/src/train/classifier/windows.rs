//! The classifier's windows: real ones cut from the episodes' latents and actions, imagined ones
//! from the world model, and the noise the training windows get.

use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;

use crate::data::Dataset;
use crate::train::imagined::ImaginedWindows;
use crate::train::normals;

/// One real window: the episode, the step it ends at and its label.
#[derive(Clone, Copy, Debug)]
pub(super) struct Sample {
    pub episode: usize,
    pub end: usize,
    pub class: usize,
}

/// Every window of `w` steps of `episodes`, labelled with the class of the step `shift` steps
/// before its end (`ClassifierSchedule::label_shift`).
pub(super) fn samples(data: &Dataset, episodes: &[usize], w: usize, shift: usize) -> Vec<Sample> {
    episodes
        .iter()
        .flat_map(|&e| {
            let ep = &data.episodes[e];
            (w.saturating_sub(1).max(shift)..ep.len()).map(move |end| Sample {
                episode: e,
                end,
                class: ep.classes[end - shift] as usize,
            })
        })
        .collect()
}

/// The `[n, w, e + a]` windows and one-hot labels of real windows `picked`.
pub(super) fn batch(
    data: &Dataset,
    latents: &[Vec<f32>],
    picked: &[Sample],
    w: usize,
    e: usize,
    device: &Device,
) -> (Tensor<3>, Tensor<2>) {
    let a = data.action_dim;
    let mut x = Vec::with_capacity(picked.len() * w * (e + a));
    let mut y = vec![0.0f32; picked.len() * 3];
    for (i, s) in picked.iter().enumerate() {
        for j in s.end + 1 - w..=s.end {
            x.extend_from_slice(&latents[s.episode][j * e..(j + 1) * e]);
            x.extend_from_slice(&data.episodes[s.episode].actions[j * a..(j + 1) * a]);
        }
        y[i * 3 + s.class] = 1.0;
    }
    let n = picked.len();
    (
        Tensor::from_data(TensorData::new(x, [n, w, e + a]), device),
        Tensor::from_data(TensorData::new(y, [n, 3]), device),
    )
}

/// The `[n, w, e + a]` windows and one-hot labels of imagined windows `picked`.
pub(super) fn imagined_batch(
    windows: &ImaginedWindows,
    picked: &[usize],
    w: usize,
    e: usize,
    a: usize,
    device: &Device,
) -> (Tensor<3>, Tensor<2>) {
    let mut x = Vec::with_capacity(picked.len() * windows.width);
    let mut y = vec![0.0f32; picked.len() * 3];
    for (i, &p) in picked.iter().enumerate() {
        x.extend_from_slice(windows.window(p));
        y[i * 3 + usize::from(windows.classes[p])] = 1.0;
    }
    let n = picked.len();
    (
        Tensor::from_data(TensorData::new(x, [n, w, e + a]), device),
        Tensor::from_data(TensorData::new(y, [n, 3]), device),
    )
}

/// Gaussian noise on the latent part of `[n, w, e + a]` windows (the actions stay as recorded).
pub(super) fn latent_noise(
    rng: &mut impl Rng,
    n: usize,
    w: usize,
    e: usize,
    a: usize,
    std: f64,
    device: &Device,
) -> Tensor<3> {
    let draws = normals(rng, n * w * e);
    let mut x = vec![0.0f32; n * w * (e + a)];
    for (row, d) in x.chunks_exact_mut(e + a).zip(draws.chunks_exact(e)) {
        for (v, z) in row[..e].iter_mut().zip(d) {
            *v = std as f32 * z;
        }
    }
    Tensor::from_data(TensorData::new(x, [n, w, e + a]), device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Dataset;
    use crate::data::{Episode, StepClass};

    #[test]
    fn a_shifted_label_is_the_class_of_the_step_that_many_before_the_window_end() {
        let classes = [0, 0, 0, 1, 1, 2, 2, 0].map(|c| match c {
            0 => StepClass::Normal,
            1 => StepClass::PreIntervention,
            _ => StepClass::Intervention,
        });
        let n = classes.len();
        let ep = Episode {
            name: "demo_0".into(),
            obs: vec![0.0; n],
            actions: vec![0.0; n],
            action_modes: vec![0; n],
            classes: classes.to_vec(),
            rewards: vec![0.0; n],
            success: false,
        };
        let data =
            Dataset { obs_keys: Vec::new(), action_dim: 1, episodes: vec![ep], env_args: String::new() };
        let got = |w, shift| -> Vec<(usize, usize)> {
            samples(&data, &[0], w, shift).iter().map(|s| (s.end, s.class)).collect()
        };
        assert_eq!(got(3, 0), [(2, 0), (3, 1), (4, 1), (5, 2), (6, 2), (7, 0)]);
        // Shift 2: the window ending at 5 (human in control there) labels step 3 (pre-intervention).
        assert_eq!(got(3, 2), [(2, 0), (3, 0), (4, 0), (5, 1), (6, 1), (7, 2)]);
        // A shift longer than the window starts the windows later.
        assert_eq!(got(2, 4), [(4, 0), (5, 0), (6, 0), (7, 1)]);
    }
}
