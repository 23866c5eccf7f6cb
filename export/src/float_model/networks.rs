//! The four networks and the observation they start from, as the trainer hands them over.

use serde::{Deserialize, Serialize};

use super::layers::{Linear, LstmLayer, ResidualBlock};

/// Observation normalisation applied before the encoder: `(x - mean) / std`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// One observation key of the low-dim vector, in concatenation order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsKey {
    pub name: String,
    pub width: usize,
}

/// Encoder: `Linear -> ReLU -> ... -> Linear` (no activation after the last layer).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Encoder {
    pub layers: Vec<Linear>,
}

/// Dynamics cVAE, the parts used at run time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dynamics {
    /// Latent history length H.
    pub history: usize,
    /// z width.
    pub z_dim: usize,
    /// Modes of the GMM prior.
    pub prior_modes: usize,
    /// `Linear(A -> E)`.
    pub action_embed: Linear,
    /// Prior MLP layers, each followed by ReLU.
    pub prior: Vec<Linear>,
    /// `Linear(-> M + 2 M Z)`: `[logits | means | std_raw]`, `std = softplus(std_raw) + 1e-4`.
    pub prior_head: Linear,
    /// `Linear((H+1)E + Z -> hidden)`, no activation.
    pub decoder_in: Linear,
    pub decoder_blocks: Vec<ResidualBlock>,
    /// `Linear(hidden -> E)`.
    pub decoder_out: Linear,
}

/// BC-RNN policy with a GMM head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Policy {
    pub modes: usize,
    pub lstm: Vec<LstmLayer>,
    /// `Linear(Hp -> 2 Mp A + Mp)`: `[means | scales_raw | logits]`; action = `tanh(mean)`.
    pub head: Linear,
}

/// Bidirectional LSTM failure classifier with an MLP head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Classifier {
    /// Window length W.
    pub window: usize,
    pub forward: Vec<LstmLayer>,
    pub backward: Vec<LstmLayer>,
    /// `Linear -> ReLU -> ... -> Linear(-> 3)`.
    pub head: Vec<Linear>,
}
