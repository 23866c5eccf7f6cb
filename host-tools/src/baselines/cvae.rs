//! The conditional VAE of PATO and MoMaRT on low-dim observations: `p(x_{t+H} | x_t)`, the
//! normalised observation `H` = 9 steps ahead given the current one (FIELD-NOTES: z 16, layers
//! 300-400; the images of the originals become the observation vector).
//!
//! Encoder `q(z | x_{t+H}, x_t)`: MLP (300, 400) to mean and log-variance; decoder
//! `(z, x_t) -> x_{t+H}`: MLP (300, 400). Loss: MSE + `KL_WEIGHT` x KL(q || N(0, I)). Our
//! departure from both papers: the prior is the standard normal, not a 10-mode Gaussian mixture
//! (one conditional model serves both methods; the mixture matters for images of multi-modal
//! play data more than for one task's state vector). Trained on the nominal data of the training
//! episodes (demonstrations and robot steps labelled normal), where both ends of a pair are.

use rand::Rng;

use super::features::{Step, TrainingSet};
use super::nets::{Nets, fit, forward_rows, tensor};
use super::thresholds::is_nominal;
use crate::data::{Dataset, action_mode};
use crate::train::normals;
use crate::train::samples::evenly_spaced;

/// Steps between the condition and the predicted observation.
pub const AHEAD: usize = 9;
pub const Z: usize = 16;
pub const KL_WEIGHT: f64 = 1e-3;

pub struct Cvae {
    nets: Nets,
    d: usize,
}

fn nominal_step(data: &Dataset, e: usize, t: usize) -> bool {
    let ep = &data.episodes[e];
    ep.action_modes[t] == action_mode::DEMO || is_nominal(ep, t)
}

/// Pairs `(t, t + AHEAD)` of nominal steps in the episodes.
fn pairs(data: &Dataset, episodes: &[usize]) -> Vec<Step> {
    episodes
        .iter()
        .flat_map(|&e| {
            let n = data.episodes[e].len();
            (0..n.saturating_sub(AHEAD))
                .filter(move |&t| nominal_step(data, e, t) && nominal_step(data, e, t + AHEAD))
                .map(move |t| Step { episode: e, t })
        })
        .collect()
}

fn rows(data: &Dataset, obs: &[Vec<f32>], picked: &[Step]) -> (Vec<f32>, Vec<f32>) {
    let d = data.obs_dim();
    let mut cond = Vec::with_capacity(picked.len() * d);
    let mut target = Vec::with_capacity(picked.len() * d);
    for s in picked {
        cond.extend_from_slice(&obs[s.episode][s.t * d..(s.t + 1) * d]);
        target.extend_from_slice(&obs[s.episode][(s.t + AHEAD) * d..(s.t + AHEAD + 1) * d]);
    }
    (cond, target)
}

fn join(a: &[f32], wa: usize, b: &[f32], wb: usize) -> Vec<f32> {
    a.chunks_exact(wa).zip(b.chunks_exact(wb)).flat_map(|(x, y)| x.iter().chain(y).copied()).collect()
}

impl Cvae {
    pub fn train(set: &TrainingSet<'_>, seed: u64) -> Self {
        let TrainingSet { data, obs, train, val, fit: fit_opts, progress } = *set;
        let d = data.obs_dim();
        let all = pairs(data, train);
        let val_pairs = evenly_spaced(&pairs(data, val), 4096);
        let (vc, vt) = rows(data, obs, &val_pairs);
        let (nets, _) = fit(
            "cVAE (PATO, MoMaRT)",
            &[vec![2 * d, 300, 400, 2 * Z], vec![Z + d, 300, 400, d]],
            fit_opts,
            seed,
            progress,
            |rng, n| (0..n).map(|_| rng.random_range(0..all.len())).collect(),
            |nets, idx, device, rng| {
                let picked: Vec<Step> = idx.iter().map(|&i| all[i]).collect();
                let n = picked.len();
                let (c, t) = rows(data, obs, &picked);
                let enc = nets.parts[0].forward(tensor(join(&t, d, &c, d), n, 2 * d, device));
                let mu = enc.clone().narrow(1, 0, Z);
                let logvar = enc.narrow(1, Z, Z).clamp(-10.0, 10.0);
                let eps = tensor(normals(rng, n * Z), n, Z, device);
                let z = mu.clone() + logvar.clone().mul_scalar(0.5).exp() * eps;
                let dec_in = burn::tensor::Tensor::cat(vec![z, tensor(c, n, d, device)], 1);
                let rec = nets.parts[1].forward(dec_in);
                let mse = (rec - tensor(t, n, d, device)).square().mean();
                let kl = (logvar.clone().exp() + mu.square() - logvar)
                    .sub_scalar(1.0)
                    .mul_scalar(0.5)
                    .sum_dim(1)
                    .mean();
                mse + kl.mul_scalar(KL_WEIGHT)
            },
            |nets| {
                let cvae = Cvae { nets: nets.clone(), d };
                let err = cvae.reconstruction_error(&vc, &vt);
                err.iter().map(|v| f64::from(*v)).sum::<f64>() / err.len().max(1) as f64
            },
        );
        Self { nets, d }
    }

    /// Mean squared error per row of the reconstruction of `target` (rows of D) from the
    /// posterior mean given `cond`.
    pub fn reconstruction_error(&self, cond: &[f32], target: &[f32]) -> Vec<f32> {
        let d = self.d;
        let enc = forward_rows(&self.nets.parts[0], &join(target, d, cond, d), 2 * d);
        let mu: Vec<f32> = enc.chunks_exact(2 * Z).flat_map(|r| r[..Z].to_vec()).collect();
        let rec = forward_rows(&self.nets.parts[1], &join(&mu, Z, cond, d), Z + d);
        rec.chunks_exact(d)
            .zip(target.chunks_exact(d))
            .map(|(r, t)| r.iter().zip(t).map(|(a, b)| (a - b).powi(2)).sum::<f32>() / d as f32)
            .collect()
    }

    /// Per row of `cond`: the mean over dimensions of the variance of `samples` decoded prior
    /// draws (z ~ N(0, I)).
    pub fn prior_variance(&self, cond: &[f32], samples: usize, rng: &mut impl Rng) -> Vec<f32> {
        let d = self.d;
        let rows = cond.len() / d;
        let z = normals(rng, samples * Z);
        let mut out = Vec::with_capacity(rows);
        // One batch of `samples` decodes per condition row, many rows per call.
        for chunk in cond.chunks(64 * d) {
            let n = chunk.len() / d;
            let mut x = Vec::with_capacity(n * samples * (Z + d));
            for c in chunk.chunks_exact(d) {
                for zs in z.chunks_exact(Z) {
                    x.extend_from_slice(zs);
                    x.extend_from_slice(c);
                }
            }
            let y = forward_rows(&self.nets.parts[1], &x, Z + d);
            for block in y.chunks_exact(samples * d) {
                let mut v = 0.0;
                for k in 0..d {
                    let vals = block.chunks_exact(d).map(|r| r[k]);
                    let mean = vals.clone().sum::<f32>() / samples as f32;
                    v += vals.map(|x| (x - mean).powi(2)).sum::<f32>() / samples as f32;
                }
                out.push(v / d as f32);
            }
        }
        let _ = rows;
        out
    }
}
