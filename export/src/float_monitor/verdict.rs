//! What the float monitor is given besides the model, and what one tick returns.

use foresight_core::config::MonitorConfig;

/// Trusted input ranges (inclusive): a component outside them makes the tick untrusted.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrustedRanges {
    pub obs_lo: Vec<f32>,
    pub obs_hi: Vec<f32>,
    pub act_lo: Vec<f32>,
    pub act_hi: Vec<f32>,
}

impl TrustedRanges {
    /// Whether every component is finite and inside its range.
    pub fn admits(&self, obs: &[f32], act: &[f32]) -> bool {
        let inside = |x: &[f32], lo: &[f32], hi: &[f32]| {
            x.len() == lo.len()
                && x.iter().zip(lo).zip(hi).all(|((v, l), h)| v.is_finite() && *v >= *l && *v <= *h)
        };
        inside(obs, &self.obs_lo, &self.obs_hi) && inside(act, &self.act_lo, &self.act_hi)
    }
}

/// What the float monitor needs besides the model.
#[derive(Clone, Debug)]
pub struct FloatMonitorConfig {
    /// Hyperparameters (the bundle header's values).
    pub monitor: MonitorConfig,
    /// Demo bank, `[bank_size x latent_dim]` row-major; normalised to unit length by `new`.
    pub bank: Vec<f32>,
    /// Trusted input ranges; `None` trusts every finite input.
    pub trusted: Option<TrustedRanges>,
}

/// Why a tick has no scores, or that it has them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum FloatStatus {
    /// Not enough history yet (no help asked, no scores).
    WarmingUp,
    /// An input component was non-finite or outside the trusted range (help asked, no state change).
    UntrustedInput,
    /// Both tests ran.
    Scored,
}

/// One tick's verdict of the float monitor.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FloatVerdict {
    pub status: FloatStatus,
    pub ask_for_help: bool,
    /// Smoothed OOD score (moving average of the raw scores).
    pub ood_score: f32,
    /// This tick's raw OOD score (mean over futures of the kNN distance).
    pub ood_raw: f32,
    /// Fraction of futures classified as failure.
    pub failure_score: f32,
    /// `ood_score > alpha`.
    pub ood: bool,
    /// `failure_score >= beta`.
    pub failure_tick: bool,
    /// Gate: at least K failure ticks among the last P.
    pub gated: bool,
    /// Failure ticks among the last P.
    pub gate_count: u16,
}

impl FloatVerdict {
    pub(crate) fn unscored(status: FloatStatus, gate_count: u16) -> Self {
        Self {
            status,
            ask_for_help: status == FloatStatus::UntrustedInput,
            ood_score: 0.0,
            ood_raw: 0.0,
            failure_score: 0.0,
            ood: false,
            failure_tick: false,
            gated: false,
            gate_count,
        }
    }
}
