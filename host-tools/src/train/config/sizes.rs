//! Widths and depths of the networks, and their relation to the format's [`ModelDims`].

use anyhow::{Result, bail};
use foresight_export::ModelDims;
use serde::{Deserialize, Serialize};

/// Widths and depths of the four networks (and of the training-only posterior).
///
/// The observation and action widths are not here: they come from the data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkSizes {
    /// Latent width E.
    pub latent_dim: usize,
    /// Hidden widths of the encoder MLP (each followed by ReLU); the last layer maps to E.
    pub encoder_hidden: Vec<usize>,
    /// Latent history H of the dynamics condition.
    pub history: usize,
    /// z width.
    pub z_dim: usize,
    /// Modes M of the GMM prior.
    pub prior_modes: usize,
    /// Hidden widths of the prior MLP (each followed by ReLU) before the prior head.
    pub prior_hidden: Vec<usize>,
    /// Decoder residual MLP width and block count B.
    pub decoder_hidden: usize,
    pub decoder_blocks: usize,
    /// Posterior q(z | e_next, c) residual MLP width and block count (training only).
    pub posterior_hidden: usize,
    pub posterior_blocks: usize,
    /// Policy LSTM width Hp and depth.
    pub policy_hidden: usize,
    pub policy_layers: usize,
    /// Policy GMM modes Mp.
    pub policy_modes: usize,
    /// Classifier bi-LSTM width Hc (per direction) and depth.
    pub classifier_hidden: usize,
    pub classifier_layers: usize,
    /// Hidden widths of the classifier head MLP; the last layer maps to 3 classes.
    pub classifier_head_hidden: Vec<usize>,
    /// Classifier window W.
    pub classifier_window: usize,
}

impl NetworkSizes {
    /// The sizes of a [`ModelDims`] (its observation and action widths are ignored). The posterior
    /// mirrors the decoder.
    pub fn from_dims(d: &ModelDims) -> Self {
        Self {
            latent_dim: d.latent_dim,
            encoder_hidden: vec![d.encoder_hidden; d.encoder_layers.saturating_sub(1)],
            history: d.history,
            z_dim: d.z_dim,
            prior_modes: d.prior_modes,
            prior_hidden: vec![d.prior_hidden],
            decoder_hidden: d.decoder_hidden,
            decoder_blocks: d.decoder_blocks,
            posterior_hidden: d.decoder_hidden,
            posterior_blocks: d.decoder_blocks,
            policy_hidden: d.policy_hidden,
            policy_layers: d.policy_layers,
            policy_modes: d.policy_modes,
            classifier_hidden: d.classifier_hidden,
            classifier_layers: d.classifier_layers,
            classifier_head_hidden: vec![d.classifier_head_hidden],
            classifier_window: d.classifier_window,
        }
    }

    pub(super) fn validate(&self) -> Result<()> {
        let positive = [
            ("latent_dim", self.latent_dim),
            ("history", self.history),
            ("z_dim", self.z_dim),
            ("prior_modes", self.prior_modes),
            ("decoder_hidden", self.decoder_hidden),
            ("posterior_hidden", self.posterior_hidden),
            ("policy_hidden", self.policy_hidden),
            ("policy_layers", self.policy_layers),
            ("policy_modes", self.policy_modes),
            ("classifier_hidden", self.classifier_hidden),
            ("classifier_layers", self.classifier_layers),
            ("classifier_window", self.classifier_window),
        ];
        for (name, v) in positive {
            if v == 0 {
                bail!("sizes.{name} must be > 0");
            }
        }
        if [&self.encoder_hidden, &self.prior_hidden, &self.classifier_head_hidden]
            .iter()
            .any(|v| v.contains(&0))
        {
            bail!("hidden widths must be > 0");
        }
        if self.prior_hidden.is_empty() {
            bail!("sizes.prior_hidden needs at least one layer (the format's prior MLP is not empty)");
        }
        Ok(())
    }
}
