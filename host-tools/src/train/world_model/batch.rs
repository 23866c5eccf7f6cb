//! Stage 1's batches: windows of normalised observations and actions with the loss weights and
//! the random draws of one optimiser step.

use burn::tensor::{Device, Tensor, TensorData};
use foresight_export::FloatModel;
use rand::Rng;

use crate::data::Dataset;
use crate::train::config::TrainConfig;
use crate::train::normals;
use crate::train::samples::{Window, gather, step_weights};

/// Tensor shapes of one stage-1 computation.
pub(super) struct Dims {
    pub history: usize,
    pub z: usize,
    pub prior_modes: usize,
    pub policy_modes: usize,
    pub action: usize,
    pub latent: usize,
}

impl Dims {
    pub fn of(m: &FloatModel) -> Self {
        Self {
            history: m.dynamics.history,
            z: m.dynamics.z_dim,
            prior_modes: m.dynamics.prior_modes,
            policy_modes: m.policy.modes,
            action: m.action_dim,
            latent: m.latent_dim,
        }
    }
}

/// The tensors and random draws of one optimiser step (or one validation chunk).
pub(super) struct Batch {
    pub obs: Tensor<3>,
    pub actions: Tensor<3>,
    /// One `[B, Z]` standard-normal draw per prediction.
    pub eps: Vec<Tensor<2>>,
    /// Policy-loss weight per step `[B * T]`, and their sum.
    pub weights: Tensor<1>,
    pub weight_sum: f64,
    /// Uniform draws in [0, 1) that pick the prior's mode, one per row and prediction, for the
    /// imagination term (empty when it is off).
    pub mode_draws: Vec<f64>,
}

/// What a stage's batches are cut from: the episodes, their normalised observations, the
/// configuration and the model's shapes.
pub(super) struct BatchSource<'a> {
    pub data: &'a Dataset,
    pub normalized: Vec<Vec<f32>>,
    pub cfg: &'a TrainConfig,
    pub dims: Dims,
}

impl BatchSource<'_> {
    /// The batch of windows `ws`, with Gaussian noise of `noise_std` on the normalised
    /// observations, the reparameterisation noise and (with the imagination term on) the mode
    /// draws from `rng`, on `device`.
    pub fn batch(&self, ws: &[Window], noise_std: f64, rng: &mut impl Rng, device: &Device) -> Batch {
        let Self { data, normalized, cfg, dims } = self;
        let s = &cfg.world_model;
        let b = ws.len();
        let (mut obs, act) = gather(data, normalized, ws, s.window);
        if noise_std > 0.0 {
            let noise = normals(rng, obs.len());
            for (o, n) in obs.iter_mut().zip(noise) {
                *o += noise_std as f32 * n;
            }
        }
        let weights = step_weights(data, ws, s.window, &cfg.sample_weights);
        let weight_sum = weights.iter().map(|&w| f64::from(w)).sum::<f64>();
        let eps = (dims.history..s.window)
            .map(|_| Tensor::<2>::from_data(TensorData::new(normals(rng, b * dims.z), [b, dims.z]), device))
            .collect();
        let mode_draws = if s.imagination_weight > 0.0 {
            (0..(s.window - dims.history) * b).map(|_| rng.random::<f64>()).collect()
        } else {
            Vec::new()
        };
        Batch {
            obs: Tensor::from_data(TensorData::new(obs, [b, s.window, data.obs_dim()]), device),
            actions: Tensor::from_data(TensorData::new(act, [b, s.window, data.action_dim]), device),
            eps,
            weights: Tensor::from_data(TensorData::new(weights, [b * s.window]), device),
            weight_sum,
            mode_draws,
        }
    }
}
