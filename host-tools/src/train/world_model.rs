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
//!   development data: training MSE 0.017, validation prior-rollout MSE 0.58-0.90). This term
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
//! prior, as in imagination (`prior_rollout_mse`), and the stage keeps the epoch with the lowest
//! such error (`WorldModelSchedule::select`), stopping after `patience` epochs without a better
//! one. The total loss is a poor guide for the monitor: it is dominated by the policy NLL, which
//! keeps falling while the imagination error rises. Regularisers: Adam weight decay and Gaussian
//! noise on the normalised training observations.

use std::time::Instant;

use anyhow::{Result, bail};
use burn::module::Module;
use burn::optim::decay::WeightDecayConfig;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Bytes, Device, Tensor, TensorData};
use foresight_export::FloatModel;
use rand::Rng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use super::config::{TrainConfig, WorldModelSchedule, WorldSelect};
use super::losses::{gaussian_log_prob, gmm_log_prob, split_policy, split_prior, std_from_raw};
use super::nets::{ResidualMlpWeights, WorldModel};
use super::samples::{Split, Window, evenly_spaced, gather, normalize_all, step_weights, windows};
use super::{Progress, Selection, StageHooks, normals, stage_rng};
use crate::data::Dataset;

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
        WorldSelect::Total => Some(v.total),
    }
}

/// Tensor shapes of one stage-1 computation.
struct Dims {
    history: usize,
    z: usize,
    prior_modes: usize,
    policy_modes: usize,
    action: usize,
    latent: usize,
}

impl Dims {
    fn of(m: &FloatModel) -> Self {
        Self {
            history: m.dynamics.history,
            z: m.dynamics.z_dim,
            prior_modes: m.dynamics.prior_modes,
            policy_modes: m.policy.modes,
            action: m.action_dim,
            latent: m.latent_dim,
        }
    }
}

struct Batch {
    obs: Tensor<3>,
    actions: Tensor<3>,
    /// One `[B, Z]` standard-normal draw per prediction.
    eps: Vec<Tensor<2>>,
    /// Policy-loss weight per step `[B * T]`, and their sum.
    weights: Tensor<1>,
    weight_sum: f64,
    /// Uniform draws in [0, 1) that pick the prior's mode, one per row and prediction, for the
    /// imagination term (empty when it is off).
    mode_draws: Vec<f64>,
}

struct Terms {
    total: Tensor<1>,
    mse: Tensor<1>,
    kl: Tensor<1>,
    nll: Tensor<1>,
    anchor: Tensor<1>,
    imagination: Option<Tensor<1>>,
    /// The batch's real latents `[B, T, E]`, for validation's prior rollout.
    latents: Tensor<3>,
}

fn make_batch(
    data: &Dataset,
    normalized: &[Vec<f32>],
    ws: &[Window],
    cfg: &TrainConfig,
    dims: &Dims,
    noise_std: f64,
    rng: &mut impl Rng,
    device: &Device,
) -> Batch {
    let s = &cfg.world_model;
    let b = ws.len();
    let (mut obs, act) = gather(data, normalized, ws, s.window);
    if noise_std > 0.0 {
        let noise = normals(rng, obs.len());
        for (o, n) in obs.iter_mut().zip(noise) {
            *o += noise_std as f32 * n;
        }
    }
    let weights = step_weights(data, ws, s.window, &cfg.sample_weights);
    let weight_sum = weights.iter().map(|&w| f64::from(w)).sum::<f64>();
    let eps = (dims.history..s.window)
        .map(|_| Tensor::<2>::from_data(TensorData::new(normals(rng, b * dims.z), [b, dims.z]), device))
        .collect();
    let mode_draws = if s.imagination_weight > 0.0 {
        (0..(s.window - dims.history) * b).map(|_| rng.random::<f64>()).collect()
    } else {
        Vec::new()
    };
    Batch {
        obs: Tensor::from_data(TensorData::new(obs, [b, s.window, data.obs_dim()]), device),
        actions: Tensor::from_data(TensorData::new(act, [b, s.window, data.action_dim]), device),
        eps,
        weights: Tensor::from_data(TensorData::new(weights, [b * s.window]), device),
        weight_sum,
        mode_draws,
    }
}

fn step_of(x: &Tensor<3>, t: usize) -> Tensor<2> {
    let [b, _, w] = x.dims();
    x.clone().narrow(1, t, 1).reshape([b, w])
}

/// The real latents `[B, T, E]` and the losses of one batch.
fn losses(model: &WorldModel, batch: &Batch, s: &WorldModelSchedule, d: &Dims) -> Terms {
    let [b, t, _] = batch.obs.dims();
    let latents = model.encode(batch.obs.clone());

    // Latent moment anchor over every real latent of the batch.
    let flat = latents.clone().reshape([b * t, d.latent]);
    let mean = flat.clone().mean_dim(0);
    let std = (flat - mean.clone()).square().mean_dim(0).add_scalar(1e-6).sqrt();
    let anchor = mean.square().mean() + std.sub_scalar(1.0).square().mean();

    // Autoregressive dynamics.
    let mut window: Vec<Tensor<2>> = (0..d.history).map(|i| step_of(&latents, i)).collect();
    let mut mse = Vec::new();
    let mut kl = Vec::new();
    for (k, j) in (d.history..t).enumerate() {
        let cond = Tensor::cat(
            vec![Tensor::cat(window.clone(), 1), model.action_embed.forward(step_of(&batch.actions, j - 1))],
            1,
        );
        let target = step_of(&latents, j);
        let post = model.posterior_raw(target.clone(), cond.clone());
        let q_mean = post.clone().narrow(1, 0, d.z);
        let q_std = std_from_raw(post.narrow(1, d.z, d.z));
        let z = q_mean.clone() + q_std.clone() * batch.eps[k].clone();
        let (logits, means, stds) = split_prior(model.prior_raw(cond.clone()), d.prior_modes, d.z);
        kl.push(
            (gaussian_log_prob(z.clone(), q_mean, q_std) - gmm_log_prob(z.clone(), logits, means, stds))
                .mean(),
        );
        let predicted = model.decode(cond, z);
        mse.push((predicted.clone() - target.clone()).square().mean());
        window.remove(0);
        window.push(if k < s.teacher_forcing_steps { target } else { predicted });
    }
    let n = mse.len() as f64;
    let mse = Tensor::cat(mse, 0).sum().div_scalar(n);
    let kl = Tensor::cat(kl, 0).sum().div_scalar(n);

    // Policy over chunks from a zero state.
    let chunks = b * t / s.policy_chunk;
    let raw = model.policy_raw(latents.clone().reshape([chunks, s.policy_chunk, d.latent]));
    let width = raw.dims()[2];
    let (logits, means, stds) = split_policy(raw.reshape([b * t, width]), d.policy_modes, d.action);
    // Weighted mean over the steps (Sirius-style sample weights).
    let log_p = gmm_log_prob(batch.actions.clone().reshape([b * t, d.action]), logits, means, stds);
    let nll = (log_p * batch.weights.clone()).sum().div_scalar(batch.weight_sum.max(1e-6)).neg();

    let imagination = (s.imagination_weight > 0.0).then(|| {
        let mut draws = batch.mode_draws.iter();
        prior_rollout(model, &latents, batch, d, |l| mode_at(l, draws.next().copied().unwrap_or(0.0)))
    });
    let mut total = mse.clone()
        + kl.clone().mul_scalar(s.kl_weight)
        + nll.clone().mul_scalar(s.policy_weight)
        + anchor.clone().mul_scalar(s.latent_anchor_weight);
    if let Some(i) = &imagination {
        total = total + i.clone().mul_scalar(s.imagination_weight);
    }
    Terms { total, mse, kl, nll, anchor, imagination, latents }
}

/// The mean squared error `[1]` of an autoregressive rollout of the batch's windows whose z come
/// from the prior, as in imagination: per row and prediction `pick(logits)` chooses the mode,
/// then `z = mean + std * eps`. The mode choice is not differentiated.
fn prior_rollout(
    model: &WorldModel,
    latents: &Tensor<3>,
    batch: &Batch,
    d: &Dims,
    mut pick: impl FnMut(&[f32]) -> usize,
) -> Tensor<1> {
    let [b, t, _] = latents.dims();
    let device = latents.device();
    let mut window: Vec<Tensor<2>> = (0..d.history).map(|i| step_of(latents, i)).collect();
    let mut mse = Vec::new();
    for (k, j) in (d.history..t).enumerate() {
        let cond = Tensor::cat(
            vec![Tensor::cat(window.clone(), 1), model.action_embed.forward(step_of(&batch.actions, j - 1))],
            1,
        );
        let (logits, means, stds) = split_prior(model.prior_raw(cond.clone()), d.prior_modes, d.z);
        let logits: Vec<f32> = logits.to_data().try_to_vec::<f32>().expect("f32");
        let mut mask = vec![0.0f32; b * d.prior_modes];
        for row in 0..b {
            let mode = pick(&logits[row * d.prior_modes..(row + 1) * d.prior_modes]);
            mask[row * d.prior_modes + mode] = 1.0;
        }
        let mask = Tensor::<3>::from_data(TensorData::new(mask, [b, d.prior_modes, 1]), &device);
        let mean = (means * mask.clone()).sum_dim(1).reshape([b, d.z]);
        let std = (stds * mask).sum_dim(1).reshape([b, d.z]);
        let z = mean + std * batch.eps[k].clone();
        let predicted = model.decode(cond, z);
        let target = step_of(latents, j);
        mse.push((predicted.clone() - target).square().mean());
        window.remove(0);
        window.push(predicted);
    }
    let n = mse.len() as f64;
    Tensor::cat(mse, 0).sum().div_scalar(n)
}

/// A mode index drawn with probabilities `softmax(logits)`.
pub(crate) fn sample_logits(logits: &[f32], rng: &mut impl Rng) -> usize {
    mode_at(logits, rng.random::<f64>())
}

/// The mode at quantile `u` in [0, 1) of `softmax(logits)` (inverse CDF).
fn mode_at(logits: &[f32], u: f64) -> usize {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let w: Vec<f64> = logits.iter().map(|&l| f64::from(l - max).exp()).collect();
    let mut u = u * w.iter().sum::<f64>();
    for (i, wi) in w.iter().enumerate() {
        if u < *wi {
            return i;
        }
        u -= wi;
    }
    w.len() - 1
}

fn scalar(t: Tensor<1>) -> f64 {
    f64::from(t.into_scalar::<f32>())
}

fn validate(
    model: &WorldModel,
    data: &Dataset,
    normalized: &[Vec<f32>],
    val: &[Window],
    cfg: &TrainConfig,
    dims: &Dims,
    epoch: usize,
) -> Option<WorldLosses> {
    if val.is_empty() {
        return None;
    }
    let s = &cfg.world_model;
    let device = Device::flex();
    let model = model.valid();
    // Fixed noise for every epoch so that validation rows are comparable.
    let mut rng = stage_rng(cfg.seed, 2, 0);
    let _ = epoch;
    let mut sums = WorldLosses::default();
    let mut batches = 0.0;
    for chunk in val.chunks(s.batch_size) {
        let batch = make_batch(data, normalized, chunk, cfg, dims, 0.0, &mut rng, &device);
        let w = chunk.len() as f64;
        let t = losses(&model, &batch, s, dims);
        sums.total += w * scalar(t.total);
        sums.dynamics_mse += w * scalar(t.mse);
        sums.kl += w * scalar(t.kl);
        sums.policy_nll += w * scalar(t.nll);
        sums.latent_anchor += w * scalar(t.anchor);
        sums.imagination_mse += w * t.imagination.map_or(0.0, scalar);
        sums.prior_rollout_mse +=
            w * scalar(prior_rollout(&model, &t.latents, &batch, dims, |l| sample_logits(l, &mut rng)));
        batches += w;
    }
    Some(scale(sums, 1.0 / batches))
}

fn scale(l: WorldLosses, f: f64) -> WorldLosses {
    WorldLosses {
        total: l.total * f,
        dynamics_mse: l.dynamics_mse * f,
        kl: l.kl * f,
        policy_nll: l.policy_nll * f,
        latent_anchor: l.latent_anchor * f,
        prior_rollout_mse: l.prior_rollout_mse * f,
        imagination_mse: l.imagination_mse * f,
    }
}

/// Trains stage 1 from `start` (a float model whose `obs_norm` is used as is, and a posterior)
/// for the epochs `first_epoch .. cfg.world_model.epochs`.
///
/// Cost: one epoch is `min(windows / batch_size, max_batches_per_epoch)` optimiser steps plus a
/// validation pass over at most `max_val_windows` windows; see `train/mod.rs` for measured times.
pub fn train_world_model(
    data: &Dataset,
    split: &Split,
    start: (FloatModel, ResidualMlpWeights),
    cfg: &TrainConfig,
    hooks: &mut StageHooks<'_>,
) -> Result<WorldModelOutput> {
    let s = &cfg.world_model;
    let (mut float, posterior) = start;
    let dims = Dims::of(&float);
    let normalized = normalize_all(data, &float.obs_norm);
    let train_windows = windows(data, &split.train, s.window);
    if train_windows.is_empty() {
        bail!("no training episode has the {} steps of one world-model window", s.window);
    }
    let val_windows = evenly_spaced(&windows(data, &split.val, s.window), s.max_val_windows);

    let device = Device::flex().autodiff();
    let mut model = WorldModel::from_float(&device, &float, &posterior);
    let mut optim = AdamConfig::new()
        .with_grad_clipping(s.grad_clip_norm.map(GradientClippingConfig::Norm))
        .with_weight_decay((s.weight_decay > 0.0).then(|| WeightDecayConfig::new(s.weight_decay as f32)))
        .init();
    if let Some(state) = hooks.optimizer_state.take() {
        optim = optim
            .from_bytes(Bytes::from_bytes_vec(state))
            .map_err(|e| anyhow::anyhow!("loading the optimizer state: {e:?}"))?;
    }
    let per_epoch = {
        let all = train_windows.len().div_ceil(s.batch_size);
        s.max_batches_per_epoch.map_or(all, |m| all.min(m))
    };

    let mut epochs = Vec::new();
    let mut selection = Selection::new(hooks.best.take(), s.patience);
    let mut stopped_early = false;
    for epoch in hooks.first_epoch..s.epochs {
        if selection.stop_before(epoch) {
            stopped_early = true;
            break;
        }
        if hooks.epoch_budget == Some(0) {
            break;
        }
        hooks.epoch_budget = hooks.epoch_budget.map(|b| b - 1);
        let started = Instant::now();
        let mut rng = stage_rng(cfg.seed, 1, epoch);
        let mut order = train_windows.clone();
        order.shuffle(&mut rng);
        let bar = Progress::bar(hooks.progress, per_epoch, format!("world model {}/{}", epoch + 1, s.epochs));
        let mut sums = WorldLosses::default();
        for (i, chunk) in order.chunks(s.batch_size).take(per_epoch).enumerate() {
            let batch = make_batch(data, &normalized, chunk, cfg, &dims, s.obs_noise_std, &mut rng, &device);
            let t = losses(&model, &batch, s, &dims);
            let grads = GradientsParams::from_grads(t.total.backward(), &model);
            model = optim.step(s.learning_rate, model, grads);
            sums.total += scalar(t.total);
            sums.dynamics_mse += scalar(t.mse);
            sums.kl += scalar(t.kl);
            sums.policy_nll += scalar(t.nll);
            sums.latent_anchor += scalar(t.anchor);
            sums.imagination_mse += t.imagination.map_or(0.0, scalar);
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
        let val = validate(&model, data, &normalized, &val_windows, cfg, &dims, epoch);
        let row =
            WorldEpoch { epoch, batches: per_epoch, train, val, seconds: started.elapsed().as_secs_f64() };
        bar.finish(match &row.val {
            Some(v) => format!(
                "train {:.4} | val {:.4} (mse {:.4}, prior-rollout mse {:.4}, nll {:.3}) | {:.1}s",
                train.total, v.total, v.dynamics_mse, v.prior_rollout_mse, v.policy_nll, row.seconds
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
                    "loss {:.4} mse {:.4} prior-rollout mse {:.4} nll {:.3}",
                    v.total, v.dynamics_mse, v.prior_rollout_mse, v.policy_nll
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
                optimizer: optim.into_bytes().map_err(|e| anyhow::anyhow!("{e:?}"))?.to_vec(),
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
    Ok(WorldModelOutput { model: float, posterior, epochs, best_epoch, stopped_early })
}
