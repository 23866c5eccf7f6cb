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
//! (tested). Across CPUs or compiler versions it is not: the matrix kernel sizes its blocks from
//! the caches it finds at run time, so another CPU sums in another order and trains other last
//! bits. Bit-identity is promised per machine and build, and the report records the machine
//! ([`machine`]).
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
pub(crate) mod imagined;
mod init;
mod latents;
pub(crate) mod losses;
pub mod machine;
pub mod nets;
pub mod policy_stage;
pub mod samples;
mod stage;
pub mod synthetic;
pub mod world_model;

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use foresight_export::FloatModel;
use serde::{Deserialize, Serialize};

pub use checkpoint::{Checkpoint, CheckpointState, Stage};
pub use classifier::{ClassifierEpoch, ClassifierLosses, ClassifierOutput, ClassifierVal, train_classifier};
pub use config::{
    ClassifierSchedule, ClassifierSelect, NetworkSizes, PRESETS, SampleWeights, TrainConfig,
    WorldModelSchedule, WorldSelect,
};
pub use init::random_model;
pub use latents::{LatentStats, encode_demo_frames, encode_frames, encode_latents};
pub use nets::ResidualMlpWeights;
pub use policy_stage::{PolicySelect, PolicySnapshot};
pub use samples::{Split, obs_normalization, split_episodes};
pub use stage::{BestEpoch, EpochState, Progress, StageHooks};
pub(crate) use stage::{Selection, adam, best_of_rows, normals, optimizer_bytes, stage_rng, with_state};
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

impl TrainOptions {
    /// A run that checkpoints into `dir` after every epoch, resumes from it and stops after
    /// `epoch_budget` epochs in this call, without progress output.
    pub fn resumable(dir: &std::path::Path, epoch_budget: Option<usize>) -> Self {
        Self { progress: false, checkpoint_dir: Some(dir.to_path_buf()), resume: true, epoch_budget }
    }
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
    /// The split's episodes the classifier left out as unlabelled: failed, and nobody stepped
    /// in (`Split::labelled`).
    #[serde(default)]
    pub classifier_left_out: usize,
    /// The epochs each stage kept (model selection; `None` when the stage ran no epoch).
    #[serde(default)]
    pub world_model_best_epoch: Option<usize>,
    #[serde(default)]
    pub classifier_best_epoch: Option<usize>,
    /// Statistics of the trained encoder's latents over the training frames.
    pub latents: Option<LatentStats>,
    /// The machine the run started on (`None` in reports written before it was kept): another
    /// CPU may train other last bits from the same seed ([`machine`]).
    #[serde(default)]
    pub machine: Option<machine::Machine>,
}

impl TrainReport {
    /// The report `foresight train` wrote into `dir` (`train_report.json`, beside `model.json`).
    pub fn read(dir: &std::path::Path) -> Result<Self> {
        let path = dir.join("train_report.json");
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{}: not a training report", path.display()))
    }
}

/// The trained model and how training went.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainOutput {
    pub model: FloatModel,
    /// The training-only posterior network (with `model`, the start of a warm-started run:
    /// [`Start`]).
    pub posterior: ResidualMlpWeights,
    pub report: TrainReport,
    /// The policy stage's snapshots (`PolicySchedule::snapshot_every`); empty when the stage ran
    /// in an earlier call (a resumed run).
    pub policy_snapshots: Vec<PolicySnapshot>,
}

impl TrainOutput {
    /// Writes the model (`model.json`) and its report (`train_report.json`, which
    /// [`TrainReport::read`] reads back) into `dir`, each atomically. Returns the model's path.
    pub fn save(&self, dir: &std::path::Path) -> Result<PathBuf> {
        let model = dir.join("model.json");
        crate::shadow::write_text(&model, &serde_json::to_string(&self.model)?)?;
        crate::shadow::write_text(
            &dir.join("train_report.json"),
            &serde_json::to_string_pretty(&self.report)?,
        )?;
        Ok(model)
    }
}

/// Where a warm-started run begins: a trained model and its posterior (a [`TrainOutput`]'s),
/// instead of fresh weights. The model keeps its observation normalisation (its encoder was
/// trained on it); the episode split is drawn anew over the new data.
#[derive(Clone, Debug, PartialEq)]
pub struct Start {
    pub model: FloatModel,
    pub posterior: ResidualMlpWeights,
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
    train_from(data, cfg, opts, None)
}

/// [`train_with`], from `start`'s weights when given (fine-tuning; see [`Start`]) instead of
/// fresh ones. A checkpoint to resume from takes precedence over `start`.
pub fn train_from(
    data: &Dataset,
    cfg: &TrainConfig,
    opts: &TrainOptions,
    start: Option<Start>,
) -> Result<TrainOutput> {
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
            if let Some(then) = &c.state.report.machine {
                let changed = then.differences(&machine::Machine::this());
                if !changed.is_empty() && opts.progress {
                    eprintln!(
                        "resuming on another machine ({}): the weights may differ in their last bits from a run that was not interrupted",
                        changed.join("; ")
                    );
                }
            }
            (c.state, c.model, c.posterior, c.optimizer, c.best)
        }
        None => {
            let mut rng = stage_rng(cfg.seed, 0, 0);
            let split = split_episodes(data, cfg.val_fraction, &mut rng);
            if split.train.is_empty() {
                bail!("no training episodes");
            }
            let (mut model, posterior) = match start {
                Some(Start { model, posterior }) => {
                    if model.obs_keys != data.obs_keys || model.action_dim != data.action_dim {
                        bail!("the start model's observation keys or action width differ from the dataset's");
                    }
                    let z = &cfg.sizes;
                    let policy_hidden = model.policy.lstm.first().map(|l| l.hidden);
                    if (model.latent_dim, model.policy.modes, model.policy.lstm.len(), policy_hidden)
                        != (z.latent_dim, z.policy_modes, z.policy_layers, Some(z.policy_hidden))
                        || model.classifier.window != z.classifier_window
                    {
                        bail!("the start model's sizes differ from the training configuration's");
                    }
                    (model, posterior)
                }
                None => {
                    let (mut m, p) =
                        init::random_model(&cfg.sizes, &data.obs_keys, data.action_dim, &mut rng);
                    m.obs_norm = obs_normalization(data, &split.train);
                    (m, p)
                }
            };
            model.config.classifier_lookahead =
                u16::try_from(cfg.classifier.lookahead).context("classifier.lookahead")?;
            model.check().context("initial model")?;
            let report = TrainReport {
                preset: cfg.preset.clone(),
                seed: cfg.seed,
                split: Some(split),
                machine: Some(machine::Machine::this()),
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
    let mut policy_snapshots = Vec::new();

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
        let run = policy_stage::train_policy(data, &split, &mut model, cfg, opts.progress)?;
        state.report.policy = run.epochs;
        policy_snapshots = run.snapshots;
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
        state.report.classifier_left_out = out.left_out;
        model.classifier = out.classifier;
        state.stage = Stage::Done;
    }

    model.check().context("trained model")?;
    if let Some(dir) = &dir {
        checkpoint::clear_best(dir);
    }
    state.report.latents = Some(latents::latent_stats(&model, data, &split.train));
    if let Some(dir) = &dir {
        checkpoint::save(dir, &state, &model, &posterior, None)?;
    }
    Ok(TrainOutput { model, posterior, report: state.report, policy_snapshots })
}
