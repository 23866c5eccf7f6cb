//! The stages' schedules: epochs, batches, learning rates, loss weights, regularisers and which
//! epoch each stage keeps.

use serde::{Deserialize, Serialize};

/// Schedule of the joint encoder + dynamics + policy stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldModelSchedule {
    pub epochs: usize,
    /// Windows per batch.
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Steps per training window (SPEC: 20). The first `history` latents are the dynamics'
    /// initial condition; each later step is predicted autoregressively.
    pub window: usize,
    /// The policy sees the window in chunks of this many steps, each from a zero LSTM state, as in
    /// imagination (must divide `window`).
    pub policy_chunk: usize,
    /// Predictions whose history is refilled with the real latent instead of the prediction
    /// (0 = fully autoregressive after the real initial history).
    pub teacher_forcing_steps: usize,
    /// Weight of the sample-based KL term (SPEC: 1e-5).
    pub kl_weight: f64,
    /// Weight of the latent moment anchor (see `world_model.rs`: keeps every latent dimension at
    /// zero mean and unit standard deviation over a batch, against latent collapse).
    pub latent_anchor_weight: f64,
    /// Per-parameter gradient-norm clip (None: no clipping).
    pub grad_clip_norm: Option<f32>,
    /// Cap on batches per epoch (None: every training window once per epoch).
    pub max_batches_per_epoch: Option<usize>,
    /// Validation windows evaluated per epoch (at most; evenly spaced over the validation set).
    pub max_val_windows: usize,
    /// Which epoch the stage keeps (see [`WorldSelect`]).
    #[serde(default)]
    pub select: WorldSelect,
    /// Stop after this many epochs without a better selection score (None: run every epoch).
    #[serde(default)]
    pub patience: Option<usize>,
    /// Adam's L2 weight decay (0: none).
    #[serde(default)]
    pub weight_decay: f64,
    /// Standard deviation of Gaussian noise added to the normalised observations of training
    /// batches (0: none): a regulariser that also makes the dynamics see slightly perturbed
    /// latents, as they do in imagination.
    #[serde(default)]
    pub obs_noise_std: f64,
    /// Weight of the policy NLL in the total loss (the dynamics MSE has weight 1): the NLL of a
    /// 7-D GMM is a few units and falls for many epochs, while the MSE is a few hundredths, so at
    /// weight 1 the policy drives the shared encoder and the dynamics are an afterthought.
    #[serde(default = "one")]
    pub policy_weight: f64,
    /// Weight of the imagination loss (our addition; 0: off): the MSE of a second rollout of
    /// every training window whose z come from the prior, as in the monitor, so that the prior
    /// and the decoder learn to imagine, not only to decode a posterior that has seen the target.
    #[serde(default)]
    pub imagination_weight: f64,
}

fn one() -> f64 {
    1.0
}

/// Which world-model epoch to keep.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorldSelect {
    /// The last epoch run (the presets' choice: on the Nut Assembly development data the
    /// validation imagination error rose from the first epoch on, so `PriorRolloutMse` kept
    /// epoch 1, and the held-out IOU was no better than with the last epoch).
    #[default]
    Last,
    /// The lowest validation `prior_rollout_mse`: the imagination error of rollouts whose z come
    /// from the prior, as in the monitor.
    PriorRolloutMse,
    /// The lowest validation `prior_rollout_median`: the same error for a typical validation
    /// window, not pulled by the few far outside the training range.
    PriorRolloutMedian,
    /// The lowest validation total loss.
    Total,
}

/// Which classifier epoch to keep.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClassifierSelect {
    /// The last epoch run (the presets' choice, with which the README's figures were measured).
    #[default]
    Last,
    /// The highest validation balanced accuracy (mean per-class recall).
    BalancedAccuracy,
    /// The highest validation recall of class 1 (pre-intervention).
    PreInterventionRecall,
    /// The highest validation IOU of the class-1 predictions with the class-1 windows.
    PreInterventionIou,
}

/// Schedule of the classifier stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassifierSchedule {
    pub epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Windows drawn (with replacement, class-balanced) per epoch; None: as many as there are
    /// training windows.
    pub samples_per_epoch: Option<usize>,
    pub grad_clip_norm: Option<f32>,
    pub max_val_windows: usize,
    /// Which epoch the stage keeps (see [`ClassifierSelect`]).
    #[serde(default)]
    pub select: ClassifierSelect,
    /// Stop after this many epochs without a better selection score (None: run every epoch).
    #[serde(default)]
    pub patience: Option<usize>,
    /// Adam's L2 weight decay (0: none).
    #[serde(default)]
    pub weight_decay: f64,
    /// Standard deviation of Gaussian noise added to the training windows' latents (0: none).
    /// In the monitor the classifier reads imagined latents, which stray from real ones: noise
    /// keeps it from keying on details of the real latents that imagination does not reproduce.
    #[serde(default)]
    pub latent_noise_std: f64,
    /// Steps between a window's end and the step whose class labels it (0: the window's own
    /// last step). In the monitor the window ends at imagined step `classifier_lookahead`
    /// (SPEC.md step 4), so with a shift of that many steps the classifier answers "is the
    /// present a pre-intervention state, judging by where it is heading?" instead of "will the
    /// state `C` steps ahead be one?". The second misses the last `C` steps before an
    /// intervention: their state `C` steps ahead is already under human control (class 2).
    #[serde(default)]
    pub label_shift: usize,
    /// Fraction of each batch drawn from imagined windows (0: real windows only). An imagined
    /// window is what the monitor classifies at that step: the last `W - C` real pairs, then `C`
    /// pairs imagined by the trained world model and policy from the step's history, with the
    /// class of the step `label_shift - C` after the step (the step itself when the shift equals
    /// the look-ahead). With the fraction above 0 the validation windows are imagined too, so the
    /// selection judges the classifier on what it will see.
    #[serde(default)]
    pub imagined_fraction: f64,
    /// Imagined futures drawn per step for those windows (each one a training window).
    #[serde(default = "default_imagined_futures")]
    pub imagined_futures: usize,
    /// The monitor's look-ahead C: the imagined step at which the classifier's window ends
    /// (`MonitorConfig::classifier_lookahead`; SPEC.md and the paper: 5). The window holds the
    /// last `W - C` real pairs, then `C` imagined ones. Smaller is less imagination (1: one
    /// imagined pair); at most the horizon and the window.
    #[serde(default = "default_lookahead")]
    pub lookahead: usize,
}

pub(super) fn default_lookahead() -> usize {
    usize::from(foresight_core::config::MonitorConfig::PAPER.classifier_lookahead)
}

pub(super) fn default_imagined_futures() -> usize {
    2
}
