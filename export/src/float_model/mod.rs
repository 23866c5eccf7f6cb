//! The neutral float form of the four networks: what the trainer hands to export.
//!
//! Plain `Vec<f32>` tensors with explicit shapes and PyTorch conventions (`Linear` weights are
//! `[out x in]` row-major, `y = W x + b`; LSTM gates in the order `i, f, g, o`). The layout of
//! every network is described in `docs/DESIGN.md`; [`FloatModel::check`] verifies that the shapes
//! fit together so that a malformed model is rejected before quantization.
//!
//! - `layers`: dense, LayerNorm, LSTM and residual-block tensors; `networks`: the encoder,
//!   dynamics, policy and classifier built from them, and the observation they read.
//! - `dims`: model sizes; `random`: random models of given sizes; `check`: the shape check.

mod check;
mod dims;
mod layers;
mod networks;
mod random;

use serde::{Deserialize, Serialize};

use foresight_core::config::MonitorConfig;

pub use check::ShapeError;
pub use dims::ModelDims;
pub use layers::{LayerNorm, Linear, LstmLayer, ResidualBlock};
pub use networks::{Classifier, Dynamics, Encoder, Normalization, ObsKey, Policy};

/// The four networks and what the monitor needs around them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FloatModel {
    pub obs_keys: Vec<ObsKey>,
    pub obs_norm: Normalization,
    pub action_dim: usize,
    pub latent_dim: usize,
    pub encoder: Encoder,
    pub dynamics: Dynamics,
    pub policy: Policy,
    pub classifier: Classifier,
    pub config: MonitorConfig,
}

impl FloatModel {
    /// Observation width (sum of the key widths).
    pub fn obs_dim(&self) -> usize {
        self.obs_keys.iter().map(|k| k.width).sum()
    }

    /// Lowers the classifier's logit of `class` by `delta` in its last head layer's bias (the
    /// float counterpart of `QuantModel::lower_class_logit`). `false` (nothing changed) for a
    /// class the head does not have.
    pub fn lower_class_logit(&mut self, class: usize, delta: f32) -> bool {
        match self.classifier.head.last_mut().and_then(|l| l.bias.get_mut(class)) {
            Some(b) => {
                *b -= delta;
                true
            }
            None => false,
        }
    }
}
