//! The learned BC-RNN GMM policy, deployed: the robot of the deployment rounds.
//!
//! It is the same policy the monitor imagines with (the trained model's encoder, policy LSTM and
//! GMM head, in f32), run the way it was trained and the way the monitor imagines it:
//! - the LSTM restarts from a zero state every [`CHUNK`] steps (training sees chunks of that many
//!   steps from a zero state, `world_model.policy_chunk`; robomimic's BC-RNN rollouts reset
//!   every `rnn_horizon` steps the same way);
//! - each step executes one mode's mean, `tanh`-ed (std -> 0, as in imagination). Which mode is
//!   a [`ModeRule`]: deployment takes the most likely one ([`ModeRule::MostLikely`]); the
//!   imagination's rule, a draw from the mixture weights with a seeded ChaCha8 stream
//!   ([`ModeRule::Sampled`]), is kept for comparison. Measured on the built-in task (16
//!   demonstrations, the expert's observations fed open loop, 317 steps): the most likely mode
//!   got the gripper's sign wrong on 1.9 % of the steps and the position deltas by 0.087 on
//!   average, a draw on 8.8 % and 0.119, most of it on the first steps after an LSTM reset, where
//!   the mixture is widest. The monitor still imagines with draws: its futures should cover the
//!   modes the policy might take.
//!
//! Cost per step: one encoder pass, one LSTM step per layer and the head (about 0.4 M
//! multiply-adds at controller sizes), a few allocations; well below a millisecond.

use foresight_export::FloatModel;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::train::float_forward::{encode, lstm_step};
use crate::train::world_model::sample_logits;

/// Steps between LSTM resets (the training chunk of every preset).
pub const CHUNK: usize = 10;

/// How the policy picks the mixture mode whose mean it executes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModeRule {
    /// The mode with the largest weight (ties: the first); no randomness.
    MostLikely,
    /// A draw from the mixture weights (the imagination's rule).
    Sampled,
}

/// A stateful runner of a trained model's policy.
pub struct LearnedPolicy<'m> {
    model: &'m FloatModel,
    h: Vec<Vec<f32>>,
    c: Vec<Vec<f32>>,
    step: usize,
    rng: ChaCha8Rng,
    rule: ModeRule,
}

impl<'m> LearnedPolicy<'m> {
    /// A policy for one episode; `seed` drives its mode draws (under [`ModeRule::Sampled`]).
    pub fn new(model: &'m FloatModel, rule: ModeRule, seed: u64) -> Self {
        let layers = &model.policy.lstm;
        Self {
            model,
            h: layers.iter().map(|l| vec![0.0; l.hidden]).collect(),
            c: layers.iter().map(|l| vec![0.0; l.hidden]).collect(),
            step: 0,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x9011_C7),
            rule,
        }
    }

    /// The action for a raw observation (values in [-1, 1]). A non-finite observation gives a
    /// zero action (hold still) instead of propagating NaN into the arm's command.
    pub fn act(&mut self, obs: &[f32]) -> Vec<f32> {
        let m = self.model;
        let a = m.action_dim;
        if self.step.is_multiple_of(CHUNK) {
            self.h.iter_mut().chain(self.c.iter_mut()).for_each(|v| v.fill(0.0));
        }
        self.step += 1;
        if obs.len() != m.obs_dim() || obs.iter().any(|v| !v.is_finite()) {
            return vec![0.0; a];
        }
        let mut x = encode(m, obs);
        for (l, (h, c)) in m.policy.lstm.iter().zip(self.h.iter_mut().zip(self.c.iter_mut())) {
            lstm_step(l, &x, h, c);
            x.clone_from(h);
        }
        let mut raw = vec![0.0; m.policy.head.out_dim];
        m.policy.head.forward(&x, &mut raw);
        let modes = m.policy.modes;
        let logits = &raw[2 * modes * a..2 * modes * a + modes];
        let mode = match self.rule {
            ModeRule::MostLikely => foresight_export::float_monitor::argmax(logits),
            ModeRule::Sampled => sample_logits(logits, &mut self.rng),
        };
        raw[mode * a..(mode + 1) * a].iter().map(|v| v.tanh()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::{TrainConfig, random_model};

    #[test]
    fn actions_are_bounded_reproducible_and_reset_every_chunk() {
        let keys = vec![foresight_export::float_model::ObsKey { name: "x".into(), width: 5 }];
        let (model, _) =
            random_model(&TrainConfig::tiny().sizes, &keys, 3, &mut ChaCha8Rng::seed_from_u64(1));
        let obs: Vec<Vec<f32>> =
            (0..25).map(|t| (0..5).map(|i| (t * 5 + i) as f32 * 0.01).collect()).collect();
        let run = |seed| {
            let mut p = LearnedPolicy::new(&model, ModeRule::Sampled, seed);
            obs.iter().map(|o| p.act(o)).collect::<Vec<_>>()
        };
        let a = run(3);
        assert_eq!(a, run(3));
        assert!(a.iter().flatten().all(|v| v.is_finite() && v.abs() <= 1.0));
        // The state restarts every CHUNK steps: after two different first chunks (same number
        // of mode draws), the same observation gives the same action.
        let (mut p, mut q) = (
            LearnedPolicy::new(&model, ModeRule::Sampled, 3),
            LearnedPolicy::new(&model, ModeRule::Sampled, 3),
        );
        for t in 0..CHUNK {
            p.act(&obs[t]);
            q.act(&obs[t + 12]);
        }
        assert_eq!(p.act(&obs[24]), q.act(&obs[24]));
        assert_ne!(run(3)[CHUNK - 1], {
            let mut r = LearnedPolicy::new(&model, ModeRule::Sampled, 3);
            (0..CHUNK).map(|t| r.act(&obs[t + 12])).last().unwrap()
        });
        assert_eq!(p.act(&[f32::NAN; 5]), vec![0.0; 3]);
    }

    #[test]
    fn the_most_likely_mode_ignores_the_seed_and_executes_the_heaviest_mean() {
        let keys = vec![foresight_export::float_model::ObsKey { name: "x".into(), width: 5 }];
        let (model, _) =
            random_model(&TrainConfig::tiny().sizes, &keys, 3, &mut ChaCha8Rng::seed_from_u64(2));
        let obs: Vec<Vec<f32>> = (0..15).map(|t| (0..5).map(|i| ((t + i) as f32).sin()).collect()).collect();
        let run = |seed| {
            let mut p = LearnedPolicy::new(&model, ModeRule::MostLikely, seed);
            obs.iter().map(|o| p.act(o)).collect::<Vec<_>>()
        };
        assert_eq!(run(1), run(2));
        // The first step from a zero state, recomputed by hand from the head's output.
        let mut x = encode(&model, &obs[0]);
        for l in &model.policy.lstm {
            let (mut h, mut c) = (vec![0.0; l.hidden], vec![0.0; l.hidden]);
            lstm_step(l, &x, &mut h, &mut c);
            x = h;
        }
        let mut raw = vec![0.0; model.policy.head.out_dim];
        model.policy.head.forward(&x, &mut raw);
        let (m, a) = (model.policy.modes, model.action_dim);
        let logits = &raw[2 * m * a..];
        let best = (0..m).max_by(|&i, &j| logits[i].total_cmp(&logits[j]).then(j.cmp(&i))).unwrap();
        let want: Vec<f32> = raw[best * a..(best + 1) * a].iter().map(|v| v.tanh()).collect();
        assert_eq!(run(1)[0], want);
    }
}
