//! Stage 1b (optional, `TrainConfig::policy`): more behaviour cloning for the policy on the
//! frozen latent space of stage 1.
//!
//! Stage 1 trains the encoder, the dynamics and the policy together, and one of its batches costs
//! the autoregressive cVAE rollout; on a CPU budget the policy then sees too few gradient steps to
//! act well on a contact-rich task (on robosuite's Nut Assembly, a stage-1 policy alone solved no
//! episode). This stage continues only the policy's LSTM and head, on latents computed once by
//! the trained encoder (so the latent space the dynamics and the bank live in does not move),
//! over chunks of `policy_chunk` steps from a zero state as in stage 1, with the same
//! Sirius-style sample weights. By default the epoch with the lowest validation NLL is kept
//! (early stopping after `patience` epochs without improvement); `select = "last"` keeps the last
//! epoch and runs them all (robomimic's experience: a policy's rollouts go on improving after its
//! validation loss has stopped falling).
//!
//! Cost: one encoder pass over the data, then per batch one LSTM pass over `batch_size` chunks
//! (about 20-40 ms at controller sizes on one core).

use std::time::Instant;

use anyhow::Result;
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use foresight_export::FloatModel;
use foresight_export::float_model::Policy;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use super::config::TrainConfig;
use super::losses::{gmm_log_prob, split_policy};
use super::nets::{LstmCell, ParamFactory, linear_to_float};
use super::samples::{Split, Window, evenly_spaced, step_weights, windows};
use super::{Progress, encode_latents, stage_rng};
use crate::data::Dataset;

/// Schedule of the policy stage (`epochs = 0` skips it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicySchedule {
    pub epochs: usize,
    /// Chunks per batch.
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Cap on batches per epoch (None: every chunk once per epoch).
    pub max_batches_per_epoch: Option<usize>,
    /// Epochs without a better validation NLL before stopping (under [`PolicySelect::ValNll`]).
    pub patience: usize,
    pub grad_clip_norm: Option<f32>,
    /// Which epoch to keep.
    #[serde(default)]
    pub select: PolicySelect,
    /// Also hand back the policy of every `k`-th epoch (epochs `k`, `2k`, ...; counted from 1),
    /// for a selection the stage cannot make itself: the deployment rounds roll each one out on
    /// validation seeds (`rounds::RoundsPlan::policy_trials`). None: no snapshots.
    #[serde(default)]
    pub snapshot_every: Option<usize>,
}

/// Which policy-stage epoch to keep.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicySelect {
    /// The lowest validation NLL, with early stopping.
    #[default]
    ValNll,
    /// The last epoch; every epoch runs.
    Last,
}

impl Default for PolicySchedule {
    fn default() -> Self {
        Self {
            epochs: 0,
            batch_size: 128,
            learning_rate: 1e-3,
            max_batches_per_epoch: Some(200),
            patience: 3,
            grad_clip_norm: Some(10.0),
            select: PolicySelect::ValNll,
            snapshot_every: None,
        }
    }
}

/// One epoch of the policy stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyEpoch {
    pub epoch: usize,
    pub batches: usize,
    pub train_nll: f64,
    pub val_nll: Option<f64>,
    pub seconds: f64,
}

#[derive(Module, Debug)]
struct PolicyNet {
    lstm: Vec<LstmCell>,
    head: burn::nn::Linear,
}

impl PolicyNet {
    fn raw(&self, latents: Tensor<3>) -> Tensor<3> {
        let mut x = latents;
        for cell in &self.lstm {
            x = cell.sequence(x, false);
        }
        self.head.forward(x)
    }
}

/// Weighted mean NLL of one batch of chunks.
fn batch_nll(
    net: &PolicyNet,
    data: &Dataset,
    latents: &[Vec<f32>],
    chunks: &[Window],
    cfg: &TrainConfig,
    model: &FloatModel,
    device: &Device,
) -> Tensor<1> {
    let (len, e, a) = (cfg.world_model.policy_chunk, model.latent_dim, model.action_dim);
    let b = chunks.len();
    let mut x = Vec::with_capacity(b * len * e);
    let mut y = Vec::with_capacity(b * len * a);
    for w in chunks {
        x.extend_from_slice(&latents[w.episode][w.start * e..(w.start + len) * e]);
        y.extend_from_slice(&data.episodes[w.episode].actions[w.start * a..(w.start + len) * a]);
    }
    let weights = step_weights(data, chunks, len, &cfg.sample_weights);
    let sum = weights.iter().map(|&w| f64::from(w)).sum::<f64>().max(1e-6);
    let raw = net.raw(Tensor::from_data(TensorData::new(x, [b, len, e]), device));
    let width = raw.dims()[2];
    let (logits, means, stds) = split_policy(raw.reshape([b * len, width]), model.policy.modes, a);
    let log_p =
        gmm_log_prob(Tensor::from_data(TensorData::new(y, [b * len, a]), device), logits, means, stds);
    let w = Tensor::<1>::from_data(TensorData::new(weights, [b * len]), device);
    (log_p * w).sum().div_scalar(sum).neg()
}

/// The policy of one policy-stage epoch ([`PolicySchedule::snapshot_every`]).
#[derive(Clone, Debug, PartialEq)]
pub struct PolicySnapshot {
    /// Counted from 1: the policy after this many epochs.
    pub epoch: usize,
    pub policy: Policy,
}

/// What the policy stage ran and the snapshots it was asked for.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PolicyRun {
    pub epochs: Vec<PolicyEpoch>,
    pub snapshots: Vec<PolicySnapshot>,
}

/// Runs the policy stage on `model` (whose encoder is frozen) and writes the kept policy into it.
pub fn train_policy(
    data: &Dataset,
    split: &Split,
    model: &mut FloatModel,
    cfg: &TrainConfig,
    progress: bool,
) -> Result<PolicyRun> {
    let s = &cfg.policy;
    if s.epochs == 0 {
        return Ok(PolicyRun::default());
    }
    let len = cfg.world_model.policy_chunk;
    let latents = encode_latents(model, data);
    let train = windows(data, &split.train, len);
    let val = evenly_spaced(&windows(data, &split.val, len), 4096);
    let device = Device::flex().autodiff();
    let mut f = ParamFactory::new(&device, 1);
    let mut net = PolicyNet {
        lstm: model.policy.lstm.iter().map(|l| f.lstm(l)).collect(),
        head: f.linear(&model.policy.head),
    };
    let mut optim = super::adam(s.grad_clip_norm, 0.0);
    let per_epoch = {
        let all = train.len().div_ceil(s.batch_size);
        s.max_batches_per_epoch.map_or(all, |m| all.min(m))
    };
    // Only the policy changes in this stage: the best epoch's policy is kept, not a model copy.
    let mut best: Option<(f64, Policy)> = None;
    let mut since_best = 0;
    let mut rows = Vec::new();
    let mut snapshots = Vec::new();
    for epoch in 0..s.epochs {
        let started = Instant::now();
        let mut rng = stage_rng(cfg.seed, 4, epoch);
        let mut order = train.clone();
        order.shuffle(&mut rng);
        let bar = Progress::bar(progress, per_epoch, format!("policy {}/{}", epoch + 1, s.epochs));
        let mut sum = 0.0;
        for (i, chunk) in order.chunks(s.batch_size).take(per_epoch).enumerate() {
            let loss = batch_nll(&net, data, &latents, chunk, cfg, model, &device);
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            sum += f64::from(loss.into_scalar::<f32>());
            net = optim.step(s.learning_rate, net, grads);
            bar.tick(format!("nll {:.3}", sum / (i + 1) as f64));
        }
        let valid = net.valid();
        let val_nll = (!val.is_empty()).then(|| {
            let dev = Device::flex();
            let (mut total, mut n) = (0.0, 0.0);
            for chunk in val.chunks(512) {
                let l = batch_nll(&valid, data, &latents, chunk, cfg, model, &dev);
                total += f64::from(l.into_scalar::<f32>()) * chunk.len() as f64;
                n += chunk.len() as f64;
            }
            total / n
        });
        let row = PolicyEpoch {
            epoch,
            batches: per_epoch,
            train_nll: sum / per_epoch.max(1) as f64,
            val_nll,
            seconds: started.elapsed().as_secs_f64(),
        };
        bar.finish(format!(
            "train nll {:.3} | val nll {:?} | {:.1}s",
            row.train_nll, row.val_nll, row.seconds
        ));
        eprintln!(
            "policy epoch {}/{}: train nll {:.4}, val nll {}, {:.1} s",
            epoch + 1,
            s.epochs,
            row.train_nll,
            val_nll.map_or("-".into(), |v| format!("{v:.4}")),
            row.seconds
        );
        let score = val_nll.unwrap_or(row.train_nll);
        rows.push(row);
        let snapshot = s.snapshot_every.is_some_and(|k| k > 0 && (epoch + 1).is_multiple_of(k));
        let keep = s.select == PolicySelect::Last || best.as_ref().is_none_or(|(b, _)| score < *b);
        // The float copy of this epoch's policy, made once for both uses.
        let policy = (snapshot || keep).then(|| {
            let mut p = model.policy.clone();
            p.lstm = valid.lstm.iter().map(LstmCell::to_float).collect();
            p.head = linear_to_float(&valid.head);
            p
        });
        if snapshot && let Some(p) = &policy {
            snapshots.push(PolicySnapshot { epoch: epoch + 1, policy: p.clone() });
        }
        if keep && let Some(p) = policy {
            best = Some((score, p));
            since_best = 0;
        } else {
            since_best += 1;
            if since_best >= s.patience {
                break;
            }
        }
    }
    if let Some((_, p)) = best {
        model.policy = p;
    }
    Ok(PolicyRun { epochs: rows, snapshots })
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::train::synthetic::{SyntheticSpec, dataset};
    use crate::train::{random_model, split_episodes};

    #[test]
    fn last_runs_every_epoch_and_keeps_the_last_one() {
        let data = dataset(&SyntheticSpec::SMALL);
        let mut cfg = TrainConfig::tiny();
        cfg.policy = PolicySchedule {
            epochs: 4,
            max_batches_per_epoch: Some(2),
            batch_size: 16,
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (start, _) = random_model(&cfg.sizes, &data.obs_keys, data.action_dim, &mut rng);
        let split = split_episodes(&data, 0.25, &mut rng);
        let run = |select, patience| {
            let mut c = cfg.clone();
            c.policy.select = select;
            c.policy.patience = patience;
            let mut m = start.clone();
            let rows = train_policy(&data, &split, &mut m, &c, false).unwrap().epochs;
            (m, rows)
        };
        let (last, rows) = run(PolicySelect::Last, 1);
        assert_eq!(rows.len(), 4, "no early stop under Last");
        // Keeping the last epoch is keeping what four epochs trained: a rerun of three epochs
        // (same batches for the first three) gives other weights.
        let mut three = cfg.clone();
        three.policy.epochs = 3;
        three.policy.select = PolicySelect::Last;
        let mut m3 = start.clone();
        train_policy(&data, &split, &mut m3, &three, false).unwrap();
        assert_ne!(last.policy, m3.policy);
        assert_ne!(last.policy, start.policy);
        // Under ValNll the same epochs run (the selection does not change the training) and the
        // kept one is the lowest validation NLL: the last epoch's weights exactly when the last
        // epoch is that one. The encoder never moves.
        let (best, val_rows) = run(PolicySelect::ValNll, 4);
        let key = |r: &PolicyEpoch| (r.epoch, r.batches, r.train_nll, r.val_nll);
        assert_eq!(val_rows.iter().map(key).collect::<Vec<_>>(), rows.iter().map(key).collect::<Vec<_>>());
        assert_eq!(best.encoder, start.encoder);
        let nll: Vec<f64> = val_rows.iter().map(|r| r.val_nll.expect("a validation split")).collect();
        let last_is_best = nll.iter().all(|&v| nll[3] <= v);
        assert_eq!(best.policy == last.policy, last_is_best, "{nll:?}");
    }
}
