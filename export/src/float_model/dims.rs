//! The sizes of a model, for building random or fresh ones.

use serde::{Deserialize, Serialize};

/// Sizes of a model, for building random or fresh models.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelDims {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub latent_dim: usize,
    pub encoder_hidden: usize,
    pub encoder_layers: usize,
    pub history: usize,
    pub z_dim: usize,
    pub prior_modes: usize,
    pub prior_hidden: usize,
    pub decoder_hidden: usize,
    pub decoder_blocks: usize,
    pub policy_hidden: usize,
    pub policy_layers: usize,
    pub policy_modes: usize,
    pub classifier_hidden: usize,
    pub classifier_layers: usize,
    pub classifier_head_hidden: usize,
    pub classifier_window: usize,
}

impl ModelDims {
    /// The controller-scale configuration (the core's benchmark sizes).
    pub const CONTROLLER: Self = Self {
        obs_dim: 32,
        action_dim: 7,
        latent_dim: 64,
        encoder_hidden: 256,
        encoder_layers: 2,
        history: 10,
        z_dim: 16,
        prior_modes: 10,
        prior_hidden: 256,
        decoder_hidden: 256,
        decoder_blocks: 2,
        policy_hidden: 256,
        policy_layers: 1,
        policy_modes: 5,
        classifier_hidden: 128,
        classifier_layers: 1,
        classifier_head_hidden: 128,
        classifier_window: 10,
    };

    /// A tiny configuration for fast tests.
    pub const TINY: Self = Self {
        obs_dim: 6,
        action_dim: 3,
        latent_dim: 8,
        encoder_hidden: 16,
        encoder_layers: 2,
        history: 10,
        z_dim: 4,
        prior_modes: 3,
        prior_hidden: 16,
        decoder_hidden: 16,
        decoder_blocks: 1,
        policy_hidden: 16,
        policy_layers: 1,
        policy_modes: 2,
        classifier_hidden: 8,
        classifier_layers: 1,
        classifier_head_hidden: 8,
        classifier_window: 10,
    };
}
