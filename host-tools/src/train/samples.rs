//! From a [`Dataset`] to training samples: the episode split, the observation normalisation,
//! the world-model windows and the classifier windows.

use foresight_export::float_model::Normalization;
use rand::Rng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use crate::data::{Dataset, StepClass, action_mode};

/// Which episodes (indices into `Dataset::episodes`) train and which validate.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Split {
    pub train: Vec<usize>,
    pub val: Vec<usize>,
    /// Every episode's step count, in the data's order: what `export` checks its data against
    /// (`baselines::training_split`). Empty in reports written before it was kept.
    #[serde(default)]
    pub steps: Vec<usize>,
}

impl Split {
    /// The split without the episodes whose steps carry no label ([`Episode::unhelped_failure`]):
    /// what the failure classifier trains and validates on, and what the rule calibrates its
    /// thresholds on (a nominal step must be known to be nominal). The world model and the
    /// policy keep every episode. Also returns how many episodes it left out.
    ///
    /// [`Episode::unhelped_failure`]: crate::data::Episode::unhelped_failure
    pub fn labelled(&self, data: &Dataset) -> (Split, usize) {
        let keep = |v: &[usize]| -> Vec<usize> {
            v.iter().copied().filter(|&i| !data.episodes[i].unhelped_failure()).collect()
        };
        let (train, val) = (keep(&self.train), keep(&self.val));
        let left_out = self.train.len() + self.val.len() - train.len() - val.len();
        (Split { train, val, steps: self.steps.clone() }, left_out)
    }
}

/// Splits by episode, stratified by whether an episode has any intervention step (so that the
/// classifier's validation set sees interventions when the data has more than one such episode).
/// Every stratum with at least two episodes gives `round(val_fraction * n)` (at least one when the
/// fraction is > 0) to validation; the order within each side is ascending.
pub fn split_episodes(data: &Dataset, val_fraction: f64, rng: &mut impl Rng) -> Split {
    let (mut with, mut without): (Vec<usize>, Vec<usize>) =
        (0..data.episodes.len()).partition(|&i| data.episodes[i].classes.contains(&StepClass::Intervention));
    let steps = data.episodes.iter().map(|e| e.len()).collect();
    let mut split = Split { train: Vec::new(), val: Vec::new(), steps };
    for stratum in [&mut with, &mut without] {
        stratum.shuffle(rng);
        let n = stratum.len();
        let mut n_val = (val_fraction * n as f64).round() as usize;
        if val_fraction > 0.0 && n >= 2 {
            n_val = n_val.clamp(1, n - 1);
        } else if n < 2 {
            n_val = 0;
        }
        split.val.extend_from_slice(&stratum[..n_val]);
        split.train.extend_from_slice(&stratum[n_val..]);
    }
    split.train.sort_unstable();
    split.val.sort_unstable();
    split
}

/// Per-feature mean and standard deviation over every frame of the given episodes. A feature
/// that is constant there (std < 1e-6) gets std 1 so that it passes through unscaled instead of
/// being blown up at run time.
pub fn obs_normalization(data: &Dataset, episodes: &[usize]) -> Normalization {
    let d = data.obs_dim();
    let mut sum = vec![0.0f64; d];
    let mut sq = vec![0.0f64; d];
    let mut n = 0usize;
    for &i in episodes {
        for frame in data.episodes[i].obs.chunks_exact(d) {
            for (j, &v) in frame.iter().enumerate() {
                sum[j] += f64::from(v);
                sq[j] += f64::from(v) * f64::from(v);
            }
            n += 1;
        }
    }
    let n = n.max(1) as f64;
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let std = sq
        .iter()
        .zip(&mean)
        .map(|(s, m)| {
            let sd = (s / n - m * m).max(0.0).sqrt();
            if sd < 1e-6 { 1.0 } else { sd as f32 }
        })
        .collect();
    Normalization { mean: mean.iter().map(|&m| m as f32).collect(), std }
}

/// Every episode's observations normalised, `[steps x D]` each.
pub(crate) fn normalize_all(data: &Dataset, norm: &Normalization) -> Vec<Vec<f32>> {
    let d = data.obs_dim();
    data.episodes.iter().map(|ep| normalize_frames(&ep.obs, d, norm)).collect()
}

/// Frames of width `d` (row-major) normalised, `(x - mean) / std` per feature.
pub(crate) fn normalize_frames(frames: &[f32], d: usize, norm: &Normalization) -> Vec<f32> {
    frames
        .chunks_exact(d)
        .flat_map(|f| f.iter().zip(norm.mean.iter().zip(&norm.std)).map(|(v, (m, s))| (v - m) / s))
        .collect()
}

/// A run of `len` consecutive steps of one episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Window {
    pub episode: usize,
    pub start: usize,
}

/// Every window of `len` steps inside the given episodes (episodes shorter than `len` give none).
pub(crate) fn windows(data: &Dataset, episodes: &[usize], len: usize) -> Vec<Window> {
    episodes
        .iter()
        .flat_map(|&e| {
            let n = data.episodes[e].len();
            (0..(n + 1).saturating_sub(len)).map(move |start| Window { episode: e, start })
        })
        .collect()
}

/// At most `max` of `items`, evenly spaced (all of them if there are fewer): a fixed validation
/// subset that does not depend on any random state.
pub(crate) fn evenly_spaced<T: Copy>(items: &[T], max: usize) -> Vec<T> {
    if items.len() <= max {
        return items.to_vec();
    }
    (0..max).map(|i| items[i * items.len() / max]).collect()
}

/// Observations `[B x len x D]` and actions `[B x len x A]` of the windows, flattened.
pub(crate) fn gather(
    data: &Dataset,
    normalized: &[Vec<f32>],
    windows: &[Window],
    len: usize,
) -> (Vec<f32>, Vec<f32>) {
    let (d, a) = (data.obs_dim(), data.action_dim);
    let mut obs = Vec::with_capacity(windows.len() * len * d);
    let mut act = Vec::with_capacity(windows.len() * len * a);
    for w in windows {
        obs.extend_from_slice(&normalized[w.episode][w.start * d..(w.start + len) * d]);
        act.extend_from_slice(&data.episodes[w.episode].actions[w.start * a..(w.start + len) * a]);
    }
    (obs, act)
}

/// The policy-loss weight of every step of the windows, `[B x len]` flattened (see
/// [`super::config::SampleWeights`]).
pub(crate) fn step_weights(
    data: &Dataset,
    windows: &[Window],
    len: usize,
    weights: &super::config::SampleWeights,
) -> Vec<f32> {
    windows
        .iter()
        .flat_map(|w| {
            let ep = &data.episodes[w.episode];
            (w.start..w.start + len).map(move |t| weights.at(&ep.action_modes, &ep.classes, t) as f32)
        })
        .collect()
}

/// Whether an episode is demonstration data (every step a demo step): the frames the OOD bank is
/// built from.
pub fn is_demo(ep: &crate::data::Episode) -> bool {
    !ep.action_modes.is_empty() && ep.action_modes.iter().all(|&m| m == action_mode::DEMO)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Episode;

    fn episode(modes: &[i8], success: bool) -> Episode {
        let classes = crate::labels::classes_from_action_modes(modes);
        Episode { action_modes: modes.to_vec(), classes, success, ..Default::default() }
    }

    #[test]
    fn only_failed_deployments_nobody_stepped_into_are_left_unlabelled() {
        let (d, r, h) = (action_mode::DEMO, action_mode::ROBOT, action_mode::HUMAN);
        let episodes = vec![
            episode(&[d, d, d], true),
            episode(&[r, r, r], false),
            episode(&[r, r, h, h, r], false),
            episode(&[r, r, r], true),
            episode(&[d, d, d], false),
            episode(&[r, r, r, r], false),
        ];
        let unhelped: Vec<bool> = episodes.iter().map(Episode::unhelped_failure).collect();
        assert_eq!(unhelped, [false, true, false, false, false, true]);
        // A failed full rollout nobody stepped into is one too; stored labels that mark a step
        // make an episode labelled, with or without a human step.
        assert!(episode(&[action_mode::FULL_ROLLOUT; 3], false).unhelped_failure());
        let mut marked = episode(&[r, r, r], false);
        marked.classes[1] = StepClass::PreIntervention;
        assert!(!marked.unhelped_failure());
        let data = Dataset { obs_keys: Vec::new(), action_dim: 0, episodes, env_args: String::new() };
        let split = Split { train: vec![0, 1, 2, 4], val: vec![3, 5], steps: vec![3, 3, 5, 3, 3, 4] };
        let (labelled, left_out) = split.labelled(&data);
        assert_eq!((labelled.train, labelled.val), (vec![0, 2, 4], vec![3]));
        assert_eq!(labelled.steps, split.steps);
        assert_eq!(left_out, 2);
    }
}
