//! What the stages share: the per-epoch hooks and checkpoint states, model selection with early
//! stopping, the optimiser, the seeded random streams and the progress bar.

use std::f64::consts::TAU;

use anyhow::Result;
use burn::optim::decay::WeightDecayConfig;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::Bytes;
use foresight_export::FloatModel;
use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{ClassifierEpoch, ResidualMlpWeights, WorldEpoch};

/// What a stage reports after each epoch (for checkpoints).
pub enum EpochState<'a> {
    World {
        row: WorldEpoch,
        model: &'a FloatModel,
        posterior: &'a ResidualMlpWeights,
        optimizer: Vec<u8>,
        /// This epoch is the stage's best so far by its selection score.
        best: bool,
    },
    Classifier {
        row: ClassifierEpoch,
        classifier: &'a foresight_export::float_model::Classifier,
        optimizer: Vec<u8>,
        best: bool,
    },
}

/// The best epoch of a stage so far: its index, its selection score (lower is better) and its
/// weights (a whole model for the world model, the classifier for stage 2).
#[derive(Clone, Debug)]
pub struct BestEpoch<T> {
    pub epoch: usize,
    pub score: f64,
    pub weights: T,
}

/// Model selection and early stopping of one stage: keeps the epoch with the lowest score and
/// says when `patience` epochs have passed without a better one. An epoch without a score (no
/// validation data, or selection of the last epoch) always replaces the best, so the stage then
/// keeps its last epoch.
pub(crate) struct Selection<T> {
    pub best: Option<BestEpoch<T>>,
    patience: Option<usize>,
    /// [`Selection::runs`] refused an epoch for want of a better score.
    pub stopped_early: bool,
}

impl<T> Selection<T> {
    pub fn new(best: Option<BestEpoch<T>>, patience: Option<usize>) -> Self {
        Self { best, patience, stopped_early: false }
    }

    /// Whether the stage runs epoch `epoch`: not once `patience` epochs have passed without a
    /// better score (then it records that it stopped early), nor when the call's epoch `budget`
    /// is spent (running the epoch uses one).
    pub fn runs(&mut self, epoch: usize, budget: &mut Option<usize>) -> bool {
        if self.stop_before(epoch) {
            self.stopped_early = true;
            return false;
        }
        match *budget {
            Some(0) => false,
            b => {
                *budget = b.map(|b| b - 1);
                true
            }
        }
    }

    /// Offers epoch `epoch` with `score`; returns whether it became the best (then `weights`
    /// was called).
    pub fn offer(&mut self, epoch: usize, score: Option<f64>, weights: impl FnOnce() -> T) -> bool {
        let better = match (score, &self.best) {
            (None, _) | (_, None) => true,
            // A NaN best (an epoch without a score) is replaced by any scored epoch.
            (Some(s), Some(b)) => !(b.score <= s),
        };
        if better {
            self.best = Some(BestEpoch { epoch, score: score.unwrap_or(f64::NAN), weights: weights() });
        }
        better
    }

    /// Whether the stage stops before running epoch `next`.
    fn stop_before(&self, next: usize) -> bool {
        match (self.patience, &self.best) {
            (Some(p), Some(b)) if b.score.is_finite() => next >= b.epoch + 1 + p,
            _ => false,
        }
    }
}

/// The best of earlier epochs' scores (their rows, read back from a checkpoint) with the weights
/// the checkpoint kept for it.
pub(crate) fn best_of_rows<T>(scores: &[Option<f64>], weights: Option<T>) -> Option<BestEpoch<T>> {
    let weights = weights?;
    let mut best: Option<(usize, f64)> = None;
    for (epoch, s) in scores.iter().enumerate() {
        match (s, best) {
            (None, _) => best = Some((epoch, f64::NAN)),
            (Some(s), None) => best = Some((epoch, *s)),
            (Some(s), Some((_, b))) if !(b <= *s) => best = Some((epoch, *s)),
            _ => {}
        }
    }
    best.map(|(epoch, score)| BestEpoch { epoch, score, weights })
}

/// How a stage starts and what it calls after each epoch.
pub struct StageHooks<'a> {
    pub progress: bool,
    /// First epoch to run (epochs before it are done).
    pub first_epoch: usize,
    /// burnpack bytes of the optimizer state to continue from.
    pub optimizer_state: Option<Vec<u8>>,
    pub on_epoch: Option<Box<dyn FnMut(EpochState<'_>) -> Result<()> + 'a>>,
    /// Epochs this call may still run (None: no limit); decremented by the stage.
    pub epoch_budget: Option<usize>,
    /// The best of the epochs before `first_epoch` (when resuming), with its weights as a whole
    /// model (the classifier stage reads only its classifier).
    pub best: Option<BestEpoch<FloatModel>>,
}

impl StageHooks<'_> {
    /// From epoch 0 with a fresh optimizer and no checkpoints.
    pub fn fresh(progress: bool) -> Self {
        Self {
            progress,
            first_epoch: 0,
            optimizer_state: None,
            on_epoch: None,
            epoch_budget: None,
            best: None,
        }
    }
}

/// Adam with a stage's gradient clipping and L2 weight decay (0: none).
pub(crate) fn adam(grad_clip_norm: Option<f32>, weight_decay: f64) -> ModuleOptimizer {
    AdamConfig::new()
        .with_grad_clipping(grad_clip_norm.map(GradientClippingConfig::Norm))
        .with_weight_decay((weight_decay > 0.0).then(|| WeightDecayConfig::new(weight_decay as f32)))
        .init()
}

/// `optim` continuing from the burnpack bytes of an earlier state (when resuming).
pub(crate) fn with_state(optim: ModuleOptimizer, state: Option<Vec<u8>>) -> Result<ModuleOptimizer> {
    match state {
        None => Ok(optim),
        Some(state) => optim
            .from_bytes(Bytes::from_bytes_vec(state))
            .map_err(|e| anyhow::anyhow!("loading the optimizer state: {e:?}")),
    }
}

/// The burnpack bytes of an optimizer's state (what a checkpoint keeps).
pub(crate) fn optimizer_bytes(optim: &ModuleOptimizer) -> Result<Vec<u8>> {
    Ok(optim.into_bytes().map_err(|e| anyhow::anyhow!("{e:?}"))?.to_vec())
}

/// The ChaCha8 stream of one (stage, epoch): 0 setup, 1 world-model epochs, 2 world-model
/// validation, 3 classifier epochs.
pub(crate) fn stage_rng(seed: u64, stage: u64, epoch: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stage << 32 | epoch as u64);
    rng
}

/// `n` standard-normal draws (Box-Muller).
pub(crate) fn normals(rng: &mut impl Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let u1 = 1.0 - rng.random::<f64>();
            let u2 = rng.random::<f64>();
            ((-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()) as f32
        })
        .collect()
}

/// A per-epoch progress bar (hidden when progress is off).
pub struct Progress(ProgressBar);

impl Progress {
    pub fn bar(show: bool, len: usize, prefix: String) -> Self {
        if !show {
            return Self(ProgressBar::hidden());
        }
        let bar = ProgressBar::new(len as u64);
        bar.set_style(
            ProgressStyle::with_template("{prefix:>18} [{bar:30}] {pos}/{len} {elapsed} {msg}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        bar.set_prefix(prefix);
        Self(bar)
    }

    pub fn tick(&self, msg: String) {
        self.0.inc(1);
        self.0.set_message(msg);
    }

    pub fn finish(&self, msg: String) {
        self.0.finish_with_message(msg);
    }
}
