//! Stage 1: the encoder, the cVAE dynamics and the BC-RNN policy, trained jointly.
//!
//! One sample is a window of `window` (20) consecutive steps. The encoder maps all of them to
//! real latents `e_0 .. e_{T-1}`; then
//! - **dynamics**, autoregressive: the condition starts from the real `e_0 .. e_{H-1}`; for
//!   `j = H .. T-1` it is `c = [window of H latents, action_embed(a_{j-1})]`, the posterior
//!   `q(z | e_j, c)` gives `z = mu + std * eps` (reparameterised), the decoder predicts `ê_j`
//!   from `[c, z]`, and `ê_j` (not `e_j`, except for the first `teacher_forcing_steps`
//!   predictions) slides into the window: the model learns to roll out on its own predictions,
//!   as it must in imagination. Loss `MSE(ê_j, e_j) + kl_weight * (log q(z) - log p(z))`, the KL
//!   estimated from the one sample against the GMM prior `p(z | c)`, both averaged over the
//!   predictions. Gradients flow through the whole rollout and into both sides of the MSE.
//! - **policy**: the window's latents in chunks of `policy_chunk` steps, each from a zero LSTM
//!   state (as in imagination), GMM negative log-likelihood of the recorded actions.
//! - **latent moment anchor** (our addition, against latent collapse): the dynamics MSE is
//!   measured on latents the encoder itself produces, so shrinking every latent towards a
//!   constant minimises it for free; the BC term alone resists that only as far as the policy
//!   needs the information. The anchor `mean_d(mean_b(e_d))^2 + mean_d(std_b(e_d) - 1)^2` over the
//!   batch's real latents keeps every latent dimension centred with unit spread. We chose it over
//!   a LayerNorm or tanh on the encoder output because it needs no change to the bundle format
//!   (the encoder ends in a plain Linear), and because it also *bounds* the latents (a few units),
//!   which the exporter's single latent quantization scale needs; a tanh would bound them but not
//!   stop collapse.
//!
//! - **imagination** (our addition, off unless `imagination_weight > 0`): with SPEC's KL weight
//!   of 1e-5 the posterior may carry the whole target in z, so the dynamics MSE is low while the
//!   prior, which is all the monitor samples from, stays untrained (on the Nut Assembly
//!   development data: training MSE 0.017, validation prior-rollout MSE 0.58-0.90, a mean made
//!   by two far out-of-range validation episodes; the median window's is about 0.05). This term
//!   rolls every training window out a second time with z from the prior, as in imagination (the
//!   mode drawn from the prior's logits, then `mean + std * eps`), and adds the MSE of those
//!   predictions. Gradients reach the chosen mode's mean and spread, the decoder, the action
//!   embedding and the encoder; the mode draw itself is not differentiated (the logits learn
//!   from the KL term).
//!
//! Total loss = MSE + kl_weight * KL + policy_weight * NLL + latent_anchor_weight * anchor
//! + imagination_weight * imagination MSE.
//!
//! Model selection: after every epoch the validation windows are rolled out with z from the
//! prior, as in imagination (`prior_rollout_mse`, and its median over the windows,
//! `prior_rollout_median`), and the stage keeps the epoch with the lowest such error
//! (`WorldModelSchedule::select`), stopping after `patience` epochs without a better
//! one. The total loss is a poor guide for the monitor: it is dominated by the policy NLL, which
//! keeps falling while the imagination error rises. Regularisers: Adam weight decay and Gaussian
//! noise on the normalised training observations.

use std::time::Instant;

mod batch;
mod loss;

use anyhow::{Result, bail};
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use foresight_export::FloatModel;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use super::config::{TrainConfig, WorldSelect};
use super::nets::{ResidualMlpWeights, WorldModel};
use super::samples::{Split, Window, evenly_spaced, normalize_all, windows};
use super::{Progress, Selection, StageHooks, adam, optimizer_bytes, stage_rng, with_state};
use crate::data::Dataset;
use batch::{BatchSource, Dims};
pub(crate) use loss::sample_logits;
use loss::{Terms, losses, prior_rollout};

/// Mean loss terms over an epoch (train) or over the validation windows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WorldLosses {
    /// The optimised sum.
    pub total: f64,
    /// Mean squared error of the predicted next latents (z from the posterior).
    pub dynamics_mse: f64,
    /// Sample-based KL(q || p) per prediction (before `kl_weight`).
    pub kl: f64,
    /// Policy negative log-likelihood per step.
    pub policy_nll: f64,
    /// Latent moment anchor (before its weight).
    pub latent_anchor: f64,
    /// Validation only: MSE of a rollout whose z are drawn from the prior (mode from the logits,
    /// then `mean + std * eps`), as in imagination; 0 in training rows.
    pub prior_rollout_mse: f64,
    /// Validation only: the median over the validation windows of that MSE. The mean is pulled
    /// up by a few episodes far outside the training range (on the Nut Assembly development
    /// data two of the 15 validation episodes sit more than 5 standard deviations out on more
    /// than half of their steps); the median says how well a typical window is imagined.
    #[serde(default)]
    pub prior_rollout_median: f64,
    /// The imagination term (before its weight; 0 when `imagination_weight` is 0).
    #[serde(default)]
    pub imagination_mse: f64,
}

/// One epoch of stage 1.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldEpoch {
    pub epoch: usize,
    pub batches: usize,
    pub train: WorldLosses,
    pub val: Option<WorldLosses>,
    pub seconds: f64,
}

/// The result of stage 1.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldModelOutput {
    /// Encoder, dynamics and policy trained, `obs_norm` set; the classifier is still the one the
    /// model came in with.
    pub model: FloatModel,
    /// The training-only posterior (kept for resuming).
    pub posterior: ResidualMlpWeights,
    pub epochs: Vec<WorldEpoch>,
    /// The epoch whose weights `model` holds.
    pub best_epoch: Option<usize>,
    /// The stage stopped before its last epoch (patience ran out).
    pub stopped_early: bool,
}

/// The selection score of one epoch (lower is better; `None`: keep the latest epoch).
pub fn selection_score(row: &WorldEpoch, select: WorldSelect) -> Option<f64> {
    let v = row.val.as_ref()?;
    match select {
        WorldSelect::Last => None,
        WorldSelect::PriorRolloutMse => Some(v.prior_rollout_mse),
        WorldSelect::PriorRolloutMedian => Some(v.prior_rollout_median),
        WorldSelect::Total => Some(v.total),
    }
}

fn scalar(t: Tensor<1>) -> f64 {
    f64::from(t.into_scalar::<f32>())
}

impl WorldLosses {
    /// Adds `w` times one batch's loss terms (all but the validation-only prior rollout).
    fn add(&mut self, t: Terms, w: f64) {
        self.total += w * scalar(t.total);
        self.dynamics_mse += w * scalar(t.mse);
        self.kl += w * scalar(t.kl);
        self.policy_nll += w * scalar(t.nll);
        self.latent_anchor += w * scalar(t.anchor);
        self.imagination_mse += w * t.imagination.map_or(0.0, scalar);
    }
}

fn validate(model: &WorldModel, source: &BatchSource<'_>, val: &[Window]) -> Option<WorldLosses> {
    if val.is_empty() {
        return None;
    }
    let (cfg, dims) = (source.cfg, &source.dims);
    let s = &cfg.world_model;
    let device = Device::flex();
    let model = model.valid();
    // Fixed noise for every epoch so that validation rows are comparable.
    let mut rng = stage_rng(cfg.seed, 2, 0);
    let mut sums = WorldLosses::default();
    let mut batches = 0.0;
    let mut rows: Vec<f32> = Vec::with_capacity(val.len());
    for chunk in val.chunks(s.batch_size) {
        let batch = source.batch(chunk, 0.0, &mut rng, &device);
        let w = chunk.len() as f64;
        let t = losses(&model, &batch, s, dims);
        let per_window = prior_rollout(&model, &t.latents, &batch, dims, |l| sample_logits(l, &mut rng));
        rows.extend(per_window.to_data().try_to_vec::<f32>().expect("f32"));
        sums.add(t, w);
        batches += w;
    }
    let mut out = scale(sums, 1.0 / batches);
    out.prior_rollout_mse = rows.iter().map(|&v| f64::from(v)).sum::<f64>() / rows.len() as f64;
    rows.sort_by(f32::total_cmp);
    out.prior_rollout_median = f64::from(rows[rows.len() / 2]);
    Some(out)
}

fn scale(l: WorldLosses, f: f64) -> WorldLosses {
    WorldLosses {
        total: l.total * f,
        dynamics_mse: l.dynamics_mse * f,
        kl: l.kl * f,
        policy_nll: l.policy_nll * f,
        latent_anchor: l.latent_anchor * f,
        prior_rollout_mse: l.prior_rollout_mse * f,
        prior_rollout_median: l.prior_rollout_median * f,
        imagination_mse: l.imagination_mse * f,
    }
}

/// Trains stage 1 from `start` (a float model whose `obs_norm` is used as is, and a posterior)
/// for the epochs `first_epoch .. cfg.world_model.epochs`.
///
/// Cost: one epoch is `min(windows / batch_size, max_batches_per_epoch)` optimiser steps plus a
/// validation pass over at most `max_val_windows` windows; see `TrainConfig::controller` for measured times.
pub fn train_world_model(
    data: &Dataset,
    split: &Split,
    start: (FloatModel, ResidualMlpWeights),
    cfg: &TrainConfig,
    hooks: &mut StageHooks<'_>,
) -> Result<WorldModelOutput> {
    let s = &cfg.world_model;
    let (mut float, posterior) = start;
    let source =
        BatchSource { data, normalized: normalize_all(data, &float.obs_norm), cfg, dims: Dims::of(&float) };
    let dims = &source.dims;
    let train_windows = windows(data, &split.train, s.window);
    if train_windows.is_empty() {
        bail!("no training episode has the {} steps of one world-model window", s.window);
    }
    let val_windows = evenly_spaced(&windows(data, &split.val, s.window), s.max_val_windows);

    let device = Device::flex().autodiff();
    let mut model = WorldModel::from_float(&device, &float, &posterior);
    let mut optim = with_state(adam(s.grad_clip_norm, s.weight_decay), hooks.optimizer_state.take())?;
    let per_epoch = {
        let all = train_windows.len().div_ceil(s.batch_size);
        s.max_batches_per_epoch.map_or(all, |m| all.min(m))
    };

    let mut epochs = Vec::new();
    let mut selection = Selection::new(hooks.best.take(), s.patience);
    for epoch in hooks.first_epoch..s.epochs {
        if !selection.runs(epoch, &mut hooks.epoch_budget) {
            break;
        }
        let started = Instant::now();
        let mut rng = stage_rng(cfg.seed, 1, epoch);
        let mut order = train_windows.clone();
        order.shuffle(&mut rng);
        let bar = Progress::bar(hooks.progress, per_epoch, format!("world model {}/{}", epoch + 1, s.epochs));
        let mut sums = WorldLosses::default();
        for (i, chunk) in order.chunks(s.batch_size).take(per_epoch).enumerate() {
            let batch = source.batch(chunk, s.obs_noise_std, &mut rng, &device);
            let t = losses(&model, &batch, s, dims);
            let grads = GradientsParams::from_grads(t.total.backward(), &model);
            model = optim.step(s.learning_rate, model, grads);
            sums.add(t, 1.0);
            let n = (i + 1) as f64;
            bar.tick(format!(
                "loss {:.4} mse {:.4} nll {:.3} kl {:.2}",
                sums.total / n,
                sums.dynamics_mse / n,
                sums.policy_nll / n,
                sums.kl / n
            ));
        }
        let train = scale(sums, 1.0 / per_epoch as f64);
        let val = validate(&model, &source, &val_windows);
        let row =
            WorldEpoch { epoch, batches: per_epoch, train, val, seconds: started.elapsed().as_secs_f64() };
        bar.finish(match &row.val {
            Some(v) => format!(
                "train {:.4} | val {:.4} (mse {:.4}, prior-rollout mse {:.4} median {:.4}, nll {:.3}) | {:.1}s",
                train.total,
                v.total,
                v.dynamics_mse,
                v.prior_rollout_mse,
                v.prior_rollout_median,
                v.policy_nll,
                row.seconds
            ),
            None => format!("train {:.4} | {:.1}s", train.total, row.seconds),
        });
        epochs.push(row.clone());
        model.write_into(&mut float);
        let score = selection_score(&row, s.select);
        let best = selection.offer(epoch, score, || float.clone());
        if hooks.progress {
            eprintln!(
                "world model epoch {}/{}: train loss {:.4} (mse {:.4}, imagination mse {:.4}, nll {:.3}), val {}{}, {:.1} s",
                epoch + 1,
                s.epochs,
                row.train.total,
                row.train.dynamics_mse,
                row.train.imagination_mse,
                row.train.policy_nll,
                row.val.map_or("-".into(), |v| format!(
                    "loss {:.4} mse {:.4} prior-rollout mse {:.4} median {:.4} nll {:.3}",
                    v.total, v.dynamics_mse, v.prior_rollout_mse, v.prior_rollout_median, v.policy_nll
                )),
                if best && score.is_some() { " (best)" } else { "" },
                row.seconds
            );
        }
        if let Some(save) = hooks.on_epoch.as_mut() {
            save(super::EpochState::World {
                row,
                model: &float,
                posterior: &model.posterior.to_float(),
                optimizer: optimizer_bytes(&optim)?,
                best,
            })?;
        }
    }
    model.write_into(&mut float);
    let posterior = model.posterior.to_float();
    let best_epoch = selection.best.as_ref().map(|b| b.epoch);
    if let Some(b) = selection.best {
        float = b.weights;
    }
    Ok(WorldModelOutput {
        model: float,
        posterior,
        epochs,
        best_epoch,
        stopped_early: selection.stopped_early,
    })
}
