//! A synthetic dataset with the shape of real deployment data, for the trainer's tests and timing
//! (it does not replace the built-in task; it only needs to be learnable and labelled).
//!
//! Each episode is a stable linear system driven by a noisy linear-tanh controller:
//! `o_{t+1} = 0.9 o_t + B a_t + noise`, `a_t = tanh(K o_t + noise)`. Every `intervention_every`-th
//! episode is a deployment episode in which a drift pushes the state off course for a while
//! (robot steps), then a human takes over for 20 steps and steers back; the 15 robot steps before
//! the takeover are pre-intervention, as the Sirius labels would mark them. The others are demos.

use foresight_export::float_model::ObsKey;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::{Dataset, Episode, StepClass, action_mode};

/// Shape of a synthetic dataset.
#[derive(Clone, Copy, Debug)]
pub struct SyntheticSpec {
    pub episodes: usize,
    pub steps: usize,
    pub obs_dim: usize,
    pub action_dim: usize,
    /// Every n-th episode (starting with the second) has an intervention; 0 = none.
    pub intervention_every: usize,
    pub seed: u64,
}

impl SyntheticSpec {
    /// 50 episodes x 300 steps, 32-D observations, 7-D actions: the size of a realistic run.
    pub const REALISTIC: Self =
        Self { episodes: 50, steps: 300, obs_dim: 32, action_dim: 7, intervention_every: 2, seed: 11 };
    /// Small enough for debug-build tests.
    pub const SMALL: Self =
        Self { episodes: 8, steps: 80, obs_dim: 6, action_dim: 3, intervention_every: 2, seed: 5 };
}

fn gaussian(rng: &mut impl Rng) -> f32 {
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// Builds the dataset (deterministic in `spec.seed`).
pub fn dataset(spec: &SyntheticSpec) -> Dataset {
    let (d, a) = (spec.obs_dim, spec.action_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let b: Vec<f32> = (0..d * a).map(|_| 0.3 * gaussian(&mut rng)).collect();
    let k: Vec<f32> = (0..a * d).map(|_| 0.5 * gaussian(&mut rng) / (d as f32).sqrt()).collect();
    let half = d / 2;
    let keys = vec![
        ObsKey { name: "robot0_proprio".into(), width: half.max(1) },
        ObsKey { name: "object".into(), width: d - half.max(1) },
    ];
    let keys: Vec<ObsKey> = keys.into_iter().filter(|k| k.width > 0).collect();
    let mut episodes = Vec::new();
    for e in 0..spec.episodes {
        let deployed = spec.intervention_every > 0 && e % spec.intervention_every == 1;
        let takeover =
            if deployed { spec.steps / 3 + rng.random_range(0..spec.steps / 3) } else { usize::MAX };
        let mut o: Vec<f32> = (0..d).map(|_| gaussian(&mut rng)).collect();
        let (mut obs, mut actions, mut modes, mut classes) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for t in 0..spec.steps {
            let human = t >= takeover && t < takeover + 20;
            let drifting = deployed && t + 30 >= takeover && t < takeover;
            let act: Vec<f32> = (0..a)
                .map(|i| {
                    let u: f32 = (0..d).map(|j| k[i * d + j] * o[j]).sum();
                    let push = if drifting {
                        0.8
                    } else if human {
                        -0.8
                    } else {
                        0.0
                    };
                    (u + push + 0.1 * gaussian(&mut rng)).tanh()
                })
                .collect();
            obs.extend_from_slice(&o);
            actions.extend_from_slice(&act);
            modes.push(if !deployed {
                action_mode::DEMO
            } else if human {
                action_mode::HUMAN
            } else {
                action_mode::ROBOT
            });
            classes.push(if human {
                StepClass::Intervention
            } else if deployed && t + 15 >= takeover && t < takeover {
                StepClass::PreIntervention
            } else {
                StepClass::Normal
            });
            o = (0..d)
                .map(|j| {
                    0.9 * o[j]
                        + (0..a).map(|i| b[j * a + i] * act[i]).sum::<f32>()
                        + 0.05 * gaussian(&mut rng)
                })
                .collect();
        }
        episodes.push(Episode {
            name: format!("demo_{e}"),
            obs,
            actions,
            action_modes: modes,
            classes,
            rewards: vec![0.0; spec.steps],
            success: !deployed,
        });
    }
    Dataset { obs_keys: keys, action_dim: a, episodes, env_args: "{}".into() }
}
