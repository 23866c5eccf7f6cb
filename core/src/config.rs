//! The monitor's hyperparameters and their defaults (the paper's Table I): the one source of
//! default values for every crate.

use serde::{Deserialize, Serialize};

/// Runtime-monitor hyperparameters recorded in a bundle's header.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MonitorConfig {
    /// Number of imagined futures per tick (N).
    pub futures: u16,
    /// Imagination horizon in steps (l).
    pub horizon: u16,
    /// OOD threshold on the smoothed kNN score (alpha).
    pub ood_threshold: f32,
    /// Fraction of futures classified as failure that makes a failure tick (beta).
    pub failure_threshold: f32,
    /// Failure ticks needed in the gate window to ask for help (K).
    pub gate_count: u16,
    /// Length of the gate window in ticks (P).
    pub gate_window: u16,
    /// Nearest demo latents averaged by the OOD test.
    pub knn_k: u16,
    /// Ticks in the OOD score's moving average.
    pub ood_smoothing: u16,
    /// Imagined step at which the classifier's window ends (1-based).
    pub classifier_lookahead: u16,
    /// Seed of the per-tick counter-based PRNG.
    pub seed: u64,
}

impl MonitorConfig {
    /// The paper's Table I values.
    pub const PAPER: Self = Self {
        futures: 200,
        horizon: 10,
        ood_threshold: 0.06,
        failure_threshold: 0.6,
        gate_count: 5,
        gate_window: 10,
        knn_k: 5,
        ood_smoothing: 3,
        classifier_lookahead: 5,
        seed: 0x5EED_F0E5_1647,
    };
}

impl Default for MonitorConfig {
    fn default() -> Self {
        Self::PAPER
    }
}
