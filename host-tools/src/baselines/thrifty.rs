//! ThriftyDAgger (Hoque et al., CoRL 2021) on low-dim observations, as its code configures it
//! (FIELD-NOTES): novelty from an ensemble of policies and risk from a Q-function of task success.
//!
//! - **Novelty**: 5 MLP policies (256, 256, ReLU, tanh output), each on its own bootstrap resample
//!   of the human-labelled steps (demonstrations and interventions), MSE to the recorded action.
//!   Novelty = mean over action dimensions of the ensemble's variance at the current observation.
//! - **Risk**: two Q-nets (256, 256, sigmoid output) on (observation, action). Our one departure:
//!   where ThriftyDAgger learns Q by temporal differences on the robot's own rollouts, we regress
//!   it (cross-entropy) on the Monte-Carlo return of the recorded episodes, `gamma^(T-1-t)` for a
//!   successful episode and 0 otherwise, which is the fixed point of its Bellman target with
//!   reward 1 on success for the data's behaviour; at run time Q is read at the ensemble's mean
//!   action, as ThriftyDAgger does. Risk = 1 - min(Q1, Q2).
//!
//! Both tests get half of the target alarm rate (`thresholds`); ThriftyDAgger's own code sets
//! them as quantiles of a target rate too.

use burn::tensor::activation::sigmoid;
use rand::Rng;

use super::features::{Step, TrainingSet, action_at, obs_at, steps};
use super::nets::{Fit, Nets, fit, forward_rows, tensor};
use super::thresholds::{self, Scores};
use crate::data::{Dataset, Episode, action_mode};
use crate::train::Split;
use crate::train::samples::evenly_spaced;
use foresight_export::float_model::Normalization;

/// Ensemble size.
pub const ENSEMBLE: usize = 5;
/// Discount of the success Q-function.
pub const GAMMA: f64 = 0.9999;

/// The trained ensemble and Q-nets.
pub struct Thrifty {
    pub policies: Nets,
    q: Nets,
}

fn human_step(data: &Dataset, s: Step) -> bool {
    let m = data.episodes[s.episode].action_modes[s.t];
    m == action_mode::DEMO || m == action_mode::HUMAN
}

fn gather(data: &Dataset, obs: &[Vec<f32>], picked: &[Step]) -> (Vec<f32>, Vec<f32>) {
    let mut x = Vec::new();
    let mut y = Vec::new();
    for s in picked {
        x.extend_from_slice(obs_at(data, obs, *s));
        y.extend_from_slice(action_at(data, *s));
    }
    (x, y)
}

/// Trains one policy on a bootstrap resample of `pool`.
pub fn train_policy(
    name: &str,
    data: &Dataset,
    obs: &[Vec<f32>],
    pool: &[Step],
    val: &[Step],
    fit_opts: &Fit,
    seed: u64,
    progress: bool,
) -> crate::train::nets::Mlp {
    let (d, a) = (data.obs_dim(), data.action_dim);
    let mut boot = crate::train::stage_rng(seed, 17, 0);
    let sample: Vec<Step> = (0..pool.len()).map(|_| pool[boot.random_range(0..pool.len())]).collect();
    let (vx, vy) = gather(data, obs, val);
    let (nets, _) = fit(
        name,
        &[vec![d, 256, 256, a]],
        fit_opts,
        seed,
        progress,
        |rng, n| (0..n).map(|_| rng.random_range(0..sample.len())).collect(),
        |nets, idx, device, _| {
            let picked: Vec<Step> = idx.iter().map(|&i| sample[i]).collect();
            let (x, y) = gather(data, obs, &picked);
            let out = nets.parts[0].forward(tensor(x, picked.len(), d, device)).tanh();
            (out - tensor(y, picked.len(), a, device)).square().mean()
        },
        |nets| {
            let p = forward_rows(&nets.parts[0], &vx, d);
            p.iter().zip(&vy).map(|(p, y)| f64::from((p.tanh() - y).powi(2))).sum::<f64>()
                / vy.len().max(1) as f64
        },
    );
    nets.parts.into_iter().next().expect("one net")
}

/// The ensemble's actions `[ENSEMBLE][steps x A]` at observations `x` (`[steps x D]`).
pub fn ensemble_actions(policies: &Nets, x: &[f32], d: usize) -> Vec<Vec<f32>> {
    policies.parts.iter().map(|p| forward_rows(p, x, d).into_iter().map(f32::tanh).collect()).collect()
}

/// Mean over action dimensions of the variance across the ensemble, per step.
pub fn ensemble_variance(actions: &[Vec<f32>], a: usize) -> Vec<f32> {
    let m = actions.len() as f32;
    let steps = actions[0].len() / a;
    (0..steps)
        .map(|t| {
            let mut v = 0.0;
            for k in 0..a {
                let vals = actions.iter().map(|p| p[t * a + k]);
                let mean = vals.clone().sum::<f32>() / m;
                v += vals.map(|x| (x - mean).powi(2)).sum::<f32>() / m;
            }
            v / a as f32
        })
        .collect()
}

impl Thrifty {
    /// Trains the ensemble on the human-labelled steps of the training episodes and the Q-nets
    /// on all their steps; the validation episodes select the epochs.
    pub fn train(set: &TrainingSet<'_>, seed: u64) -> Self {
        let TrainingSet { data, obs, train, val, fit: fit_opts, progress } = *set;
        let (d, a) = (data.obs_dim(), data.action_dim);
        let human: Vec<Step> = steps(data, train).into_iter().filter(|s| human_step(data, *s)).collect();
        let val_human: Vec<Step> = evenly_spaced(
            &steps(data, val).into_iter().filter(|s| human_step(data, *s)).collect::<Vec<_>>(),
            4096,
        );
        let policies = Nets {
            parts: (0..ENSEMBLE)
                .map(|i| {
                    train_policy(
                        &format!("thrifty policy {}", i + 1),
                        data,
                        obs,
                        &human,
                        &val_human,
                        fit_opts,
                        seed + i as u64,
                        progress,
                    )
                })
                .collect(),
        };
        let returns = |s: Step| -> f32 {
            let ep = &data.episodes[s.episode];
            if ep.success { GAMMA.powi((ep.len() - 1 - s.t) as i32) as f32 } else { 0.0 }
        };
        let all = steps(data, train);
        let val_all = evenly_spaced(&steps(data, val), 8192);
        let q_rows = |picked: &[Step]| -> (Vec<f32>, Vec<f32>) {
            let mut x = Vec::with_capacity(picked.len() * (d + a));
            for s in picked {
                x.extend_from_slice(obs_at(data, obs, *s));
                x.extend_from_slice(action_at(data, *s));
            }
            (x, picked.iter().map(|s| returns(*s)).collect())
        };
        let (vx, vy) = q_rows(&val_all);
        let (q, _) = fit(
            "thrifty Q",
            &[vec![d + a, 256, 256, 1], vec![d + a, 256, 256, 1]],
            fit_opts,
            seed + 100,
            progress,
            |rng, n| (0..n).map(|_| rng.random_range(0..all.len())).collect(),
            |nets, idx, device, _| {
                let picked: Vec<Step> = idx.iter().map(|&i| all[i]).collect();
                let (x, y) = q_rows(&picked);
                let n = picked.len();
                let x = tensor(x, n, d + a, device);
                let y = tensor(y, n, 1, device);
                let bce = |logit: burn::tensor::Tensor<2>| {
                    let p = sigmoid(logit).clamp(1e-6, 1.0 - 1e-6);
                    (y.clone() * p.clone().log()
                        + (y.clone().neg().add_scalar(1.0)) * p.neg().add_scalar(1.0).log())
                    .mean()
                    .neg()
                };
                bce(nets.parts[0].forward(x.clone())) + bce(nets.parts[1].forward(x))
            },
            |nets| {
                let mut total = 0.0;
                for net in &nets.parts {
                    let p = forward_rows(net, &vx, d + a);
                    total += p
                        .iter()
                        .zip(&vy)
                        .map(|(l, y)| {
                            let p = f64::from(1.0 / (1.0 + (-l).exp())).clamp(1e-6, 1.0 - 1e-6);
                            -(f64::from(*y) * p.ln() + (1.0 - f64::from(*y)) * (1.0 - p).ln())
                        })
                        .sum::<f64>()
                        / vy.len().max(1) as f64;
                }
                total
            },
        );
        Self { policies, q }
    }

    /// Novelty and risk at every step of every episode of `data`.
    pub fn scores(&self, data: &Dataset, obs: &[Vec<f32>]) -> (Scores, Scores) {
        let (d, a) = (data.obs_dim(), data.action_dim);
        obs.iter().map(|x| self.score_rows(x, d, a)).unzip()
    }

    /// Novelty and risk of each row of `x` (`[steps x D]` normalised observations, actions of
    /// width `a`): the ensemble's variance, and `1 - min(Q1, Q2)` at its mean action.
    pub fn score_rows(&self, x: &[f32], d: usize, a: usize) -> (Vec<f32>, Vec<f32>) {
        let actions = ensemble_actions(&self.policies, x, d);
        let novelty = ensemble_variance(&actions, a);
        let steps = x.len() / d;
        let mut qx = Vec::with_capacity(steps * (d + a));
        for t in 0..steps {
            qx.extend_from_slice(&x[t * d..(t + 1) * d]);
            for k in 0..a {
                qx.push(actions.iter().map(|p| p[t * a + k]).sum::<f32>() / actions.len() as f32);
            }
        }
        let q1 = forward_rows(&self.q.parts[0], &qx, d + a);
        let q2 = forward_rows(&self.q.parts[1], &qx, d + a);
        let risk = q1.iter().zip(&q2).map(|(a, b)| 1.0 - 1.0 / (1.0 + (-a.min(*b)).exp())).collect();
        (novelty, risk)
    }
}

/// ThriftyDAgger deployed as the rounds' asker: trained on a data set's training episodes, it
/// asks for help at a step when its novelty or its risk exceeds its threshold. As in its own
/// code, the thresholds are quantiles of its scores at a target request rate over the robot
/// steps of given episodes ([`ThriftyAsker::at_rate`]), here the rate at which it would make the
/// supervisor watch a given number of their steps ([`ThriftyAsker::at_attention`]); the split of
/// the rate between the two tests is the rule's on the validation episodes
/// (`thresholds::calibrate`), and until then the thresholds are the rule's.
pub struct ThriftyAsker {
    thrifty: Thrifty,
    norm: Normalization,
    action_dim: usize,
    /// Novelty and risk thresholds.
    pub thresholds: [f32; 2],
    /// The share of the rate the novelty test gets.
    pub novelty_share: f64,
}

/// Novelty and risk of some episodes: at every step, and at the robot steps only.
struct StepScores {
    all: [Scores; 2],
    robot: [Vec<f32>; 2],
}

impl std::fmt::Debug for ThriftyAsker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ThriftyDAgger (novelty > {:.4} or risk > {:.4})", self.thresholds[0], self.thresholds[1])
    }
}

impl ThriftyAsker {
    /// Trains ThriftyDAgger on `data`'s `split.train` episodes (observations normalised by their
    /// statistics), selects its epochs on `split.val` and sets its thresholds by the rule at
    /// `rate` on the nominal steps of `split.val`.
    pub fn train(data: &Dataset, split: &Split, rate: f64, fit: &Fit, seed: u64, progress: bool) -> Self {
        let norm = crate::train::obs_normalization(data, &split.train);
        let obs = super::features::normalized(data, &norm);
        let set = TrainingSet { data, obs: &obs, train: &split.train, val: &split.val, fit, progress };
        let thrifty = Thrifty::train(&set, seed);
        let val: Vec<&Episode> = split.val.iter().map(|&i| &data.episodes[i]).collect();
        let val_obs: Vec<Vec<f32>> = split.val.iter().map(|&i| obs[i].clone()).collect();
        let (novelty, risk) = thrifty.scores(data, &val_obs);
        let cal = thresholds::calibrate(&val, &[novelty, risk], rate);
        Self {
            thrifty,
            norm,
            action_dim: data.action_dim,
            thresholds: [cal.thresholds[0], cal.thresholds[1]],
            novelty_share: cal.first_share,
        }
    }

    /// Sets the thresholds so that the tests alarm on `rate` of the robot steps of `data`
    /// between them (novelty its share, risk the rest), from its scores alone (no label is
    /// read): ThriftyDAgger's own rule, here with the rate and the states the rounds hold equal
    /// to the monitor's.
    pub fn at_rate(&mut self, data: &Dataset, rate: f64) {
        let scores = self.robot_scores(data);
        self.thresholds = self.thresholds_at(&scores, rate);
    }

    /// Sets the thresholds at the rate ([`ThriftyAsker::at_rate`]) at which its requests on
    /// `data`'s episodes would make the supervisor watch at most `watched` robot steps, a request
    /// opening a window of `window` steps as the rounds' supervisor does (replayed on the
    /// recorded steps; human steps are not watched and do not close the window). Found by
    /// bisection: the steps watched never fall as the rate rises. Returns the rate.
    pub fn at_attention(&mut self, data: &Dataset, watched: usize, window: usize) -> f64 {
        let scores = self.robot_scores(data);
        let watched_at = |t: &[f32; 2]| -> usize {
            let mut total = 0;
            for (ep, (n, r)) in data.episodes.iter().zip(scores.all[0].iter().zip(&scores.all[1])) {
                let mut watching = 0usize;
                for (t_, m) in ep.action_modes.iter().enumerate() {
                    if watching > 0 && *m != action_mode::HUMAN {
                        total += 1;
                        watching -= 1;
                    }
                    if n[t_] > t[0] || r[t_] > t[1] {
                        watching = window;
                    }
                }
            }
            total
        };
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if watched_at(&self.thresholds_at(&scores, mid)) <= watched { lo = mid } else { hi = mid }
        }
        self.thresholds = self.thresholds_at(&scores, lo);
        lo
    }

    /// Novelty and risk at every step of `data` (`all`) and at its robot steps (`robot`).
    fn robot_scores(&self, data: &Dataset) -> StepScores {
        let obs = super::features::normalized(data, &self.norm);
        let (novelty, risk) = self.thrifty.scores(data, &obs);
        let robot = |s: &Scores| -> Vec<f32> {
            data.episodes
                .iter()
                .zip(s)
                .flat_map(|(ep, s)| {
                    ep.action_modes.iter().zip(s).filter(|(m, _)| **m == action_mode::ROBOT).map(|(_, v)| *v)
                })
                .collect()
        };
        StepScores { robot: [robot(&novelty), robot(&risk)], all: [novelty, risk] }
    }

    /// The thresholds at which the tests alarm on `rate` of the robot steps between them.
    fn thresholds_at(&self, scores: &StepScores, rate: f64) -> [f32; 2] {
        let s = self.novelty_share;
        [
            thresholds::threshold_at_rate(&scores.robot[0], s * rate),
            thresholds::threshold_at_rate(&scores.robot[1], (1.0 - s) * rate),
        ]
    }

    /// Whether ThriftyDAgger asks for help at observation `obs` (as the model reads it, not
    /// normalised). A non-finite observation asks (it cannot be judged).
    pub fn asks(&self, obs: &[f32]) -> bool {
        if obs.len() != self.norm.mean.len() || obs.iter().any(|v| !v.is_finite()) {
            return true;
        }
        let x = crate::train::samples::normalize_frames(obs, obs.len(), &self.norm);
        let (novelty, risk) = self.thrifty.score_rows(&x, obs.len(), self.action_dim);
        novelty[0] > self.thresholds[0] || risk[0] > self.thresholds[1]
    }
}
