//! The trainer: from a [`Dataset`] to a [`FloatModel`] (burn 0.22, `flex` CPU backend).
//!
//! Two stages, as in the paper:
//! 1. [`world_model`]: encoder + cVAE dynamics + BC-RNN policy trained jointly (sum of losses),
//!    autoregressively over 20-step windows.
//! 2. [`classifier`]: the 3-class bi-LSTM failure classifier on the frozen latent space, with
//!    class-balanced sampling.
//!
//! [`train`] runs both with a seeded episode split (validation by episode), the observation
//! normalisation of the training episodes and fresh weights; [`train_with`] adds progress bars
//! and per-epoch checkpoints (resumable) in a directory. The networks live in [`nets`] as burn
//! modules that are built from and extracted to the float form, and [`float_forward`] is the
//! plain-Rust meaning of that float form.
//!
//! # Determinism
//! Every random choice (initial weights, split, batch order, reparameterisation noise, balanced
//! sampling) comes from ChaCha8 streams derived from `TrainConfig::seed`; burn's own global RNG is
//! never used (it is process-wide, so parallel tests would race on it). The flex backend is built
//! here without its `rayon` feature, so every kernel runs on one thread in a fixed order: two
//! runs with the same seed on the same machine and build give bit-identical losses and weights
//! (tested). Across CPUs or compiler versions, matmul kernels selected at run time (AVX2 vs
//! AVX-512, FMA) can change the last bits, so bit-identity is promised only per machine and build.
//! A run resumed from a checkpoint ends with bit-identical weights (tested): f32 weights
//! round-trip through JSON exactly, the optimizer state through burnpack bytes, parameter ids are
//! assigned in construction order, and each epoch's random stream depends only on (seed, stage,
//! epoch). Only the report rows read back from `state.json` may differ in the last f64 bit
//! (serde_json's default float parsing).
//!
//! # Cost
//! Measured epoch times are in `TrainConfig::controller`'s docs; the default epoch counts keep
//! the full demo's training within its budget on 2 cores in release builds.

pub mod checkpoint;
pub mod classifier;
pub mod config;
pub mod float_forward;
mod imagined;
mod init;
pub(crate) mod losses;
pub mod nets;
pub mod policy_stage;
pub mod samples;
pub mod synthetic;
pub mod world_model;

use std::f64::consts::TAU;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use burn::tensor::{Device, Tensor, TensorData};
use foresight_export::FloatModel;
use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use checkpoint::{Checkpoint, CheckpointState, Stage};
pub use classifier::{ClassifierEpoch, ClassifierLosses, ClassifierOutput, ClassifierVal, train_classifier};
pub use config::{
    ClassifierSchedule, ClassifierSelect, NetworkSizes, PRESETS, SampleWeights, TrainConfig,
    WorldModelSchedule, WorldSelect,
};
pub use init::random_model;
pub use nets::ResidualMlpWeights;
pub use samples::{Split, obs_normalization, split_episodes};
pub use world_model::{WorldEpoch, WorldLosses, WorldModelOutput, train_world_model};

use crate::data::Dataset;

/// How a training run reports and persists itself.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TrainOptions {
    /// Draw an indicatif progress bar per epoch (stderr) with the running losses.
    pub progress: bool,
    /// Write a checkpoint into this directory after every epoch (see [`checkpoint`]).
    pub checkpoint_dir: Option<PathBuf>,
    /// Continue from the checkpoint in `checkpoint_dir` if there is one (its configuration must
    /// equal this run's).
    pub resume: bool,
    /// Stop after this many epochs (of either stage) in this call, as an interruption would:
    /// `train_with` then returns an [`Interrupted`] error and the checkpoint holds the progress.
    pub epoch_budget: Option<usize>,
}

/// `train_with` stopped because `TrainOptions::epoch_budget` ran out; resume from the checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("training stopped after its epoch budget; resume from the checkpoint to continue")]
pub struct Interrupted;

/// Per-epoch losses of both stages and what the run was made of.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    pub preset: String,
    pub seed: u64,
    pub split: Option<Split>,
    pub world_model: Vec<WorldEpoch>,
    /// The policy stage's epochs (empty when it is off).
    #[serde(default)]
    pub policy: Vec<policy_stage::PolicyEpoch>,
    pub classifier: Vec<ClassifierEpoch>,
    /// Classifier training windows per class (normal, pre-intervention, intervention).
    pub classifier_train_counts: [usize; 3],
    /// The epochs each stage kept (model selection; `None` when the stage ran no epoch).
    #[serde(default)]
    pub world_model_best_epoch: Option<usize>,
    #[serde(default)]
    pub classifier_best_epoch: Option<usize>,
    /// Statistics of the trained encoder's latents over the training frames.
    pub latents: Option<LatentStats>,
}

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

/// The trained model and how training went.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainOutput {
    pub model: FloatModel,
    pub report: TrainReport,
}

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
}

impl<T> Selection<T> {
    pub fn new(best: Option<BestEpoch<T>>, patience: Option<usize>) -> Self {
        Self { best, patience }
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
    pub fn stop_before(&self, next: usize) -> bool {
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

/// Trains both stages with fresh weights, without progress output or checkpoints.
pub fn train(data: &Dataset, cfg: &TrainConfig) -> Result<TrainOutput> {
    train_with(data, cfg, &TrainOptions::default())
}

fn check_dataset(data: &Dataset) -> Result<()> {
    let (d, a) = (data.obs_dim(), data.action_dim);
    if d == 0 || a == 0 {
        bail!("dataset: observation width {d} and action width {a} must both be > 0");
    }
    if data.episodes.is_empty() {
        bail!("dataset has no episodes");
    }
    for ep in &data.episodes {
        let n = ep.len();
        if ep.obs.len() != n * d || ep.actions.len() != n * a || ep.classes.len() != n {
            bail!("episode {}: obs/actions/classes lengths do not match its {n} steps", ep.name);
        }
        if let Some(i) = ep.obs.iter().chain(&ep.actions).position(|v| !v.is_finite()) {
            bail!("episode {}: non-finite value (index {i} of obs ++ actions)", ep.name);
        }
    }
    Ok(())
}

/// [`train`] with progress bars and checkpoints as `opts` says.
pub fn train_with(data: &Dataset, cfg: &TrainConfig, opts: &TrainOptions) -> Result<TrainOutput> {
    cfg.validate()?;
    check_dataset(data)?;
    let resumed = match (&opts.checkpoint_dir, opts.resume) {
        (Some(dir), true) => checkpoint::load(dir)?,
        _ => None,
    };
    let (mut state, mut model, mut posterior, mut optimizer, mut best) = match resumed {
        Some(c) => {
            if c.state.config != *cfg {
                bail!("the checkpoint was made with a different training configuration; not resuming");
            }
            if c.model.obs_keys != data.obs_keys || c.model.action_dim != data.action_dim {
                bail!("the checkpoint's observation keys or action width differ from the dataset's");
            }
            (c.state, c.model, c.posterior, c.optimizer, c.best)
        }
        None => {
            let mut rng = stage_rng(cfg.seed, 0, 0);
            let split = split_episodes(data, cfg.val_fraction, &mut rng);
            if split.train.is_empty() {
                bail!("no training episodes");
            }
            let (mut model, posterior) =
                init::random_model(&cfg.sizes, &data.obs_keys, data.action_dim, &mut rng);
            model.obs_norm = obs_normalization(data, &split.train);
            model.check().context("initial model")?;
            let report = TrainReport {
                preset: cfg.preset.clone(),
                seed: cfg.seed,
                split: Some(split),
                ..TrainReport::default()
            };
            (
                CheckpointState { config: cfg.clone(), stage: Stage::WorldModel, report },
                model,
                posterior,
                None,
                None,
            )
        }
    };
    let split = state.report.split.clone().context("checkpoint without a split")?;
    let dir = opts.checkpoint_dir.clone();
    let mut budget = opts.epoch_budget;

    if state.stage == Stage::WorldModel {
        let first_world = state.report.world_model.len();
        let out = {
            let scores: Vec<Option<f64>> = state
                .report
                .world_model
                .iter()
                .map(|r| world_model::selection_score(r, cfg.world_model.select))
                .collect();
            let mut hooks = StageHooks {
                progress: opts.progress,
                first_epoch: first_world,
                optimizer_state: optimizer.take(),
                on_epoch: None,
                epoch_budget: budget,
                best: best_of_rows(&scores, best.take()),
            };
            let shadow = &mut state;
            if let Some(dir) = &dir {
                hooks.on_epoch = Some(Box::new(move |e: EpochState<'_>| {
                    let EpochState::World { row, model, posterior, optimizer, best } = e else {
                        unreachable!()
                    };
                    shadow.report.world_model.push(row);
                    if best {
                        checkpoint::save_best(dir, model)?;
                    }
                    checkpoint::save(dir, shadow, model, posterior, Some(&optimizer))
                }));
            }
            let out = train_world_model(data, &split, (model, posterior), cfg, &mut hooks)?;
            budget = hooks.epoch_budget;
            out
        };
        if first_world + out.epochs.len() < cfg.world_model.epochs && !out.stopped_early {
            return Err(Interrupted.into());
        }
        if dir.is_none() {
            state.report.world_model.extend(out.epochs);
        }
        state.report.world_model_best_epoch = out.best_epoch;
        model = out.model;
        posterior = out.posterior;
        state.report.policy = policy_stage::train_policy(data, &split, &mut model, cfg, opts.progress)?;
        state.stage = Stage::Classifier;
        if let Some(dir) = &dir {
            checkpoint::clear_best(dir);
            checkpoint::save(dir, &state, &model, &posterior, None)?;
        }
    }

    if state.stage == Stage::Classifier {
        let first_classifier = state.report.classifier.len();
        let out = {
            let scores: Vec<Option<f64>> = state
                .report
                .classifier
                .iter()
                .map(|r| classifier::selection_score(r, cfg.classifier.select))
                .collect();
            let mut hooks = StageHooks {
                progress: opts.progress,
                first_epoch: first_classifier,
                optimizer_state: optimizer.take(),
                on_epoch: None,
                epoch_budget: budget,
                best: best_of_rows(&scores, best.take()),
            };
            let shadow = &mut state;
            let base = model.clone();
            let post = &posterior;
            if let Some(dir) = &dir {
                hooks.on_epoch = Some(Box::new(move |e: EpochState<'_>| {
                    let EpochState::Classifier { row, classifier, optimizer, best } = e else {
                        unreachable!()
                    };
                    shadow.report.classifier.push(row);
                    let mut m = base.clone();
                    m.classifier = classifier.clone();
                    if best {
                        checkpoint::save_best(dir, &m)?;
                    }
                    checkpoint::save(dir, shadow, &m, post, Some(&optimizer))
                }));
            }
            train_classifier(data, &split, &model, cfg, &mut hooks)?
        };
        if first_classifier + out.epochs.len() < cfg.classifier.epochs && !out.stopped_early {
            return Err(Interrupted.into());
        }
        if dir.is_none() {
            state.report.classifier.extend(out.epochs);
        }
        state.report.classifier_best_epoch = out.best_epoch;
        state.report.classifier_train_counts = out.train_counts;
        model.classifier = out.classifier;
        state.stage = Stage::Done;
    }

    model.check().context("trained model")?;
    if let Some(dir) = &dir {
        checkpoint::clear_best(dir);
    }
    state.report.latents = Some(latent_stats(&model, data, &split.train));
    if let Some(dir) = &dir {
        checkpoint::save(dir, &state, &model, &posterior, None)?;
    }
    Ok(TrainOutput { model, report: state.report })
}

/// Latents of every frame of every episode, one `[steps x E]` row-major vector per episode (the
/// layout of `Episode::obs`). Uses the model's normalisation and encoder on the flex backend in
/// batches of 4096 frames; numerically it is [`float_forward::encode`] up to summation order.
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
        let x: Vec<f32> = chunk
            .chunks_exact(d)
            .flat_map(|f| f.iter().zip(norm.mean.iter().zip(&norm.std)).map(|(v, (m, s))| (v - m) / s))
            .collect();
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

fn latent_stats(model: &FloatModel, data: &Dataset, episodes: &[usize]) -> LatentStats {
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
