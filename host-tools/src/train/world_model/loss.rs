//! Stage 1's loss terms: the autoregressive dynamics with the posterior's z, the policy's NLL,
//! the latent anchor and the rollout with the prior's z (the imagination term and validation).

use burn::tensor::{Tensor, TensorData};
use rand::Rng;

use super::batch::{Batch, Dims};
use crate::train::config::WorldModelSchedule;
use crate::train::losses::{gaussian_log_prob, gmm_log_prob, split_policy, split_prior, std_from_raw};
use crate::train::nets::WorldModel;

pub(super) struct Terms {
    pub total: Tensor<1>,
    pub mse: Tensor<1>,
    pub kl: Tensor<1>,
    pub nll: Tensor<1>,
    pub anchor: Tensor<1>,
    pub imagination: Option<Tensor<1>>,
    /// The batch's real latents `[B, T, E]`, for validation's prior rollout.
    pub latents: Tensor<3>,
}

fn step_of(x: &Tensor<3>, t: usize) -> Tensor<2> {
    let [b, _, w] = x.dims();
    x.clone().narrow(1, t, 1).reshape([b, w])
}

/// The real latents `[B, T, E]` and the losses of one batch.
pub(super) fn losses(model: &WorldModel, batch: &Batch, s: &WorldModelSchedule, d: &Dims) -> Terms {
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
        prior_rollout(model, &latents, batch, d, |l| mode_at(l, draws.next().copied().unwrap_or(0.0))).mean()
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

/// The mean squared error of an autoregressive rollout of the batch's windows whose z come from
/// the prior, as in imagination, per window `[B]` (mean over its predictions and latent
/// dimensions): per row and prediction `pick(logits)` chooses the mode, then
/// `z = mean + std * eps`. The mode choice is not differentiated.
pub(super) fn prior_rollout(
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
        mse.push((predicted.clone() - target).square().mean_dim(1).reshape([b]));
        window.remove(0);
        window.push(predicted);
    }
    let n = mse.len() as f64;
    Tensor::stack::<2>(mse, 0).sum_dim(0).reshape([b]).div_scalar(n)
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
