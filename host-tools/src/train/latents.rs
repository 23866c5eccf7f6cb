//! The trained encoder over whole datasets: every frame's latent, the demonstration frames the
//! exporter's OOD bank is built from, and the latents' spread for the training report.

use burn::tensor::{Device, Tensor, TensorData};
use foresight_export::FloatModel;
use serde::{Deserialize, Serialize};

use super::{nets, samples};
use crate::data::Dataset;

/// Spread of the latents: what the latent anchor controls and what the exporter quantizes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LatentStats {
    /// Smallest and largest per-dimension standard deviation.
    pub min_std: f64,
    pub max_std: f64,
    /// Largest per-dimension |mean|.
    pub max_abs_mean: f64,
    /// Largest |value| of any latent component.
    pub max_abs: f64,
}

/// Latents of every frame of every episode, one `[steps x E]` row-major vector per episode (the
/// layout of `Episode::obs`). Uses the model's normalisation and encoder on the flex backend in
/// batches of 4096 frames; numerically it is [`super::float_forward::encode`] up to summation order.
pub fn encode_latents(model: &FloatModel, data: &Dataset) -> Vec<Vec<f32>> {
    data.episodes.iter().map(|ep| encode_frames(model, &ep.obs)).collect()
}

/// Latents of raw observations `[n x D]` (row-major), `[n x E]` out.
pub fn encode_frames(model: &FloatModel, obs: &[f32]) -> Vec<f32> {
    let device = Device::flex();
    let encoder = nets::Mlp::from_float(&mut nets::ParamFactory::new(&device, 1), &model.encoder.layers);
    let d = model.obs_dim();
    let norm = &model.obs_norm;
    let mut out = Vec::with_capacity(obs.len() / d.max(1) * model.latent_dim);
    for chunk in obs.chunks(4096 * d) {
        let n = chunk.len() / d;
        let x = samples::normalize_frames(chunk, d, norm);
        let e = encoder.forward(Tensor::<2>::from_data(TensorData::new(x, [n, d]), &device));
        out.extend(e.to_data().try_to_vec::<f32>().expect("f32"));
    }
    out
}

/// The latent of every frame of the demonstration episodes (every step a demo step), one vector
/// per frame: the raw material of the exporter's OOD bank.
pub fn encode_demo_frames(model: &FloatModel, data: &Dataset) -> Vec<Vec<f32>> {
    let e = model.latent_dim;
    data.episodes
        .iter()
        .filter(|ep| samples::is_demo(ep))
        .flat_map(|ep| encode_frames(model, &ep.obs).chunks_exact(e).map(<[f32]>::to_vec).collect::<Vec<_>>())
        .collect()
}

pub(crate) fn latent_stats(model: &FloatModel, data: &Dataset, episodes: &[usize]) -> LatentStats {
    let e = model.latent_dim;
    let (mut sum, mut sq, mut n, mut max_abs) = (vec![0.0f64; e], vec![0.0f64; e], 0usize, 0.0f64);
    for &i in episodes {
        for frame in encode_frames(model, &data.episodes[i].obs).chunks_exact(e) {
            for (k, &v) in frame.iter().enumerate() {
                sum[k] += f64::from(v);
                sq[k] += f64::from(v) * f64::from(v);
                max_abs = max_abs.max(f64::from(v).abs());
            }
            n += 1;
        }
    }
    let n = n.max(1) as f64;
    let stds: Vec<f64> = (0..e).map(|k| (sq[k] / n - (sum[k] / n).powi(2)).max(0.0).sqrt()).collect();
    LatentStats {
        min_std: stds.iter().copied().fold(f64::INFINITY, f64::min),
        max_std: stds.iter().copied().fold(0.0, f64::max),
        max_abs_mean: sum.iter().map(|s| (s / n).abs()).fold(0.0, f64::max),
        max_abs,
    }
}
