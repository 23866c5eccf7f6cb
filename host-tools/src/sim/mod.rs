//! The built-in task: a simulated peg insertion in plain Rust (no external simulator).
//!
//! A Cartesian hand picks a peg off the table, carries it to a block and inserts it into a hole
//! with a 5 mm clearance ([`task`]). Failures build up over several steps: a grasp that slips
//! when the hand moves too fast or tilts, a misaligned approach that presses the peg onto the block
//! and jams it, a drift off the path ([`task::Failure`]). Three controllers act in it
//! ([`control`]): a scripted expert (demonstrations, `action_modes = -1`), a flawed scripted
//! robot policy (`0`), and a supervisor that watches the state by documented rules and takes over
//! with expert actions (`1`) when it judges that the robot is heading for failure.
//!
//! Everything is seeded (ChaCha8) and deterministic: the same seed gives the same episodes, bit
//! for bit. An episode of 300 steps costs a few microseconds per step or less (see the tests).
//!
//! Entry points:
//! - [`generate_demos`], [`generate_supervised`], [`generate_robot`]: datasets of N episodes,
//!   written with [`crate::data::hdf5::write`].
//! - [`run_episode`]: any policy closure over observations, with [`Supervision`] deciding who
//!   may take over (none, the supervisor's own rules, or a monitor callback that asks for help).

pub mod control;
pub mod task;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::data::{Dataset, Episode, action_mode};
use crate::labels;
use foresight_export::float_model::ObsKey;

pub use control::{ExpertParams, RobotFlaws, ScriptedRobot, Supervisor, SupervisorRules};
pub use task::{ACTION_DIM, Failure, HORIZON, OBS_DIM, OBS_KEYS, State, Status};

/// The `env_name` recorded in `data.env_args`.
pub const ENV_NAME: &str = "ForesightPegInsert";

/// Who may take control from the robot during an episode.
pub enum Supervision<'a> {
    /// Nobody: the robot runs alone (`action_modes` all 0).
    None,
    /// The scripted supervisor watches every step and takes over by its rules (round 1).
    Rules(SupervisorRules),
    /// A monitor decides: `ask(observation, executed_action, human_in_control)` is called after
    /// every step's action is chosen (so the monitor sees every step and the action actually
    /// executed); when it returns `true` on a robot step, the supervisor takes control from the
    /// next step on and hands back by its rules (`min_takeover`, `clear`, `max_takeover`). The
    /// supervisor's own risk rules do not trigger takeovers in this mode.
    Monitor { rules: SupervisorRules, ask: &'a mut dyn FnMut(&[f32], &[f32], bool) -> bool },
    /// The paper's protocol: a monitor's request makes the supervisor *watch* for the next
    /// `watch` steps (renewed by every request); while watching, the supervisor's own rules decide
    /// whether to intervene, exactly as under full supervision; otherwise nobody looks and the
    /// robot runs on. `ask` is called as in `Monitor`. Interventions (and so the labels) come
    /// from the supervisor's judgment, not from the requests.
    Watch { rules: SupervisorRules, watch: usize, ask: &'a mut dyn FnMut(&[f32], &[f32], bool) -> bool },
}

/// One episode and how it ended.
#[derive(Clone, Debug, PartialEq)]
pub struct Rollout {
    pub episode: Episode,
    pub status: Status,
    /// Number of times control passed to the supervisor.
    pub takeovers: usize,
    /// Robot steps the supervisor watched (all of them under `Rules`, the requested windows
    /// under `Watch`, none otherwise).
    pub watched: usize,
}

/// Seed of episode `index` of a generation run with `seed` (so episodes can be regenerated alone).
pub fn episode_seed(seed: u64, index: usize) -> u64 {
    seed ^ (index as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

/// The observation keys of the task in concatenation order.
pub fn obs_keys() -> Vec<ObsKey> {
    OBS_KEYS.iter().map(|&(name, width)| ObsKey { name: name.into(), width }).collect()
}

/// `data.env_args` for the task.
pub fn env_args(kind: &str, seed: u64, horizon: usize) -> String {
    format!(
        r#"{{"env_name":"{ENV_NAME}","type":"foresight_builtin","env_kwargs":{{"horizon":{horizon},"seed":{seed},"kind":"{kind}"}}}}"#
    )
}

/// Run one episode from the environment seed `env_seed`.
///
/// `policy` maps an observation (layout [`OBS_KEYS`]) to an action (at least [`ACTION_DIM`]
/// values; extra values are ignored, missing ones are 0). It is called on *every* step, also while
/// the supervisor is in control (its action is then discarded), so a recurrent policy's state
/// stays in step with the episode. The supervisor's noise comes from its own stream of the seed.
pub fn run_episode(
    env_seed: u64,
    policy: &mut dyn FnMut(&[f32]) -> Vec<f32>,
    supervision: Supervision<'_>,
    horizon: usize,
) -> Rollout {
    run(env_seed, &mut |obs: &[f32], _: &State| policy(obs), supervision, horizon)
}

/// [`run_episode`] for a controller that may also read the privileged state (the expert).
fn run(
    env_seed: u64,
    policy: &mut dyn FnMut(&[f32], &State) -> Vec<f32>,
    mut supervision: Supervision<'_>,
    horizon: usize,
) -> Rollout {
    let mut env_rng = rng(env_seed, 0);
    let mut sup_rng = rng(env_seed, 2);
    let mut state = State::reset(&mut env_rng);
    let rules = match &supervision {
        Supervision::None => None,
        Supervision::Rules(r) => Some(*r),
        Supervision::Monitor { rules, .. } | Supervision::Watch { rules, .. } => Some(*rules),
    };
    let mut supervisor = rules.map(Supervisor::new);
    let mut ep = Episode {
        name: String::new(),
        obs: Vec::with_capacity(horizon * OBS_DIM),
        actions: Vec::with_capacity(horizon * ACTION_DIM),
        action_modes: Vec::with_capacity(horizon),
        classes: Vec::new(),
        rewards: Vec::with_capacity(horizon),
        success: false,
    };
    let mut obs = vec![0.0f32; OBS_DIM];
    let (mut takeovers, mut watched) = (0, 0);
    let mut monitor_asked = false;
    // Steps the supervisor still watches (`Watch`).
    let mut watching = 0usize;
    while state.status == Status::Running {
        state.observe(&mut obs);
        let proposed = policy(&obs, &state);
        let mut robot = [0.0f32; ACTION_DIM];
        for (r, p) in robot.iter_mut().zip(&proposed) {
            *r = *p;
        }
        let (action, mode) = match supervisor.as_mut() {
            None => (robot, action_mode::ROBOT),
            Some(sup) => {
                if !sup.in_control() {
                    let take = match &supervision {
                        Supervision::Rules(_) => {
                            watched += 1;
                            sup.watch(&state)
                        }
                        Supervision::Watch { .. } if watching > 0 => {
                            watching -= 1;
                            watched += 1;
                            sup.watch(&state)
                        }
                        Supervision::Watch { .. } => {
                            sup.look_away(&state);
                            false
                        }
                        _ => {
                            if monitor_asked {
                                sup.take_over();
                            }
                            monitor_asked
                        }
                    };
                    takeovers += take as usize;
                }
                if sup.in_control() {
                    (sup.control(&state, &mut sup_rng).0, action_mode::HUMAN)
                } else {
                    (robot, action_mode::ROBOT)
                }
            }
        };
        match &mut supervision {
            Supervision::Monitor { ask, .. } => {
                let human = mode == action_mode::HUMAN;
                monitor_asked = ask(&obs, &action, human) && !human;
            }
            Supervision::Watch { ask, watch, .. } => {
                if ask(&obs, &action, mode == action_mode::HUMAN) {
                    watching = *watch;
                }
            }
            _ => {}
        }
        ep.obs.extend_from_slice(&obs);
        ep.actions.extend_from_slice(&action);
        ep.action_modes.push(mode);
        state.step(&action, horizon);
        ep.rewards.push(if state.status == Status::Success { 1.0 } else { 0.0 });
    }
    ep.success = state.status == Status::Success;
    ep.classes = labels::classes_from_action_modes(&ep.action_modes);
    Rollout { episode: ep, status: state.status, takeovers, watched }
}

/// One expert demonstration (`action_modes = -1`) with action noise `noise`.
pub fn demo_episode(env_seed: u64, noise: f32, horizon: usize) -> Rollout {
    let mut noise_rng = rng(env_seed, 1);
    let params = ExpertParams::default();
    // The expert reads the state (it knows the hidden jam level).
    let mut policy = |_: &[f32], state: &State| {
        let mut a = control::expert_action(&task::View::of_state(state), &params, [0.0; 2]);
        control::add_noise(&mut a, noise, &mut noise_rng);
        a.to_vec()
    };
    let mut r = run(env_seed, &mut policy, Supervision::None, horizon);
    r.episode.action_modes.fill(action_mode::DEMO);
    r.episode.classes = labels::classes_from_action_modes(&r.episode.action_modes);
    r
}

/// The built-in robot policy of one episode as a closure (flaws drawn from the episode seed).
pub fn robot_policy(env_seed: u64) -> impl FnMut(&[f32]) -> Vec<f32> {
    let mut flaw_rng = rng(env_seed, 3);
    let flaws = RobotFlaws::sample(&mut flaw_rng);
    let mut robot = ScriptedRobot::new(flaws, rng(env_seed, 4));
    move |obs: &[f32]| robot.act(obs).to_vec()
}

/// Rollouts as a dataset of `kind` (episodes named `demo_0..`, as robomimic does).
pub fn dataset(kind: &str, seed: u64, horizon: usize, rollouts: Vec<Rollout>) -> Dataset {
    let episodes = rollouts
        .into_iter()
        .enumerate()
        .map(|(i, mut r)| {
            r.episode.name = format!("demo_{i}");
            r.episode
        })
        .collect();
    Dataset {
        obs_keys: obs_keys(),
        action_dim: ACTION_DIM,
        episodes,
        env_args: env_args(kind, seed, horizon),
    }
}

/// `n` successful expert demonstrations. Failed attempts (rare with small noise) are skipped and
/// replaced by the next seed, at most `4 n + 16` attempts in all.
pub fn generate_demos(n: usize, seed: u64, noise: f32, horizon: usize) -> Dataset {
    let mut out = Vec::with_capacity(n);
    let mut i = 0;
    while out.len() < n && i < 4 * n + 16 {
        let r = demo_episode(episode_seed(seed, i), noise, horizon);
        if r.episode.success {
            out.push(r);
        }
        i += 1;
    }
    dataset("demos", seed, horizon, out)
}

/// `n` deployment episodes of the built-in robot policy under the supervisor's rules (round 1).
pub fn generate_supervised(n: usize, seed: u64, rules: SupervisorRules, horizon: usize) -> Dataset {
    dataset("supervised", seed, horizon, supervised_rollouts(n, seed, rules, horizon))
}

/// The rollouts of [`generate_supervised`], with their takeover and watch counts.
pub fn supervised_rollouts(n: usize, seed: u64, rules: SupervisorRules, horizon: usize) -> Vec<Rollout> {
    (0..n)
        .map(|i| {
            let s = episode_seed(seed, i);
            run_episode(s, &mut robot_policy(s), Supervision::Rules(rules), horizon)
        })
        .collect()
}

/// `n` episodes of the built-in robot policy alone.
pub fn generate_robot(n: usize, seed: u64, horizon: usize) -> Dataset {
    let out = (0..n)
        .map(|i| {
            let s = episode_seed(seed, i);
            run_episode(s, &mut robot_policy(s), Supervision::None, horizon)
        })
        .collect();
    dataset("robot", seed, horizon, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::StepClass;
    use std::collections::HashMap;

    fn replay_states(env_seed: u64, actions: &[f32]) -> Vec<State> {
        let mut s = State::reset(&mut rng(env_seed, 0));
        let mut out = vec![s.clone()];
        for a in actions.chunks_exact(ACTION_DIM) {
            s.step(a, HORIZON);
            out.push(s.clone());
        }
        out
    }

    #[test]
    fn generation_is_deterministic() {
        let rules = SupervisorRules::default();
        assert_eq!(generate_supervised(5, 3, rules, HORIZON), generate_supervised(5, 3, rules, HORIZON));
        assert_eq!(generate_demos(3, 3, 0.05, HORIZON), generate_demos(3, 3, 0.05, HORIZON));
        assert_ne!(generate_robot(3, 3, HORIZON), generate_robot(3, 4, HORIZON));
    }

    #[test]
    fn the_expert_succeeds_and_its_demos_are_labelled_normal() {
        let n = 60;
        let ok = (0..n).filter(|&i| demo_episode(episode_seed(1, i), 0.05, HORIZON).episode.success).count();
        assert!(ok >= n * 95 / 100, "expert succeeded {ok}/{n}");
        let d = generate_demos(5, 1, 0.05, HORIZON);
        assert_eq!(d.episodes.len(), 5);
        for e in &d.episodes {
            assert!(e.action_modes.iter().all(|&m| m == action_mode::DEMO));
            assert!(e.classes.iter().all(|&c| c == StepClass::Normal));
            assert_eq!(e.rewards.last(), Some(&1.0));
            assert_eq!(e.obs.len(), e.len() * OBS_DIM);
            assert!(e.len() > 40 && e.len() < HORIZON, "{}", e.len());
        }
    }

    /// The robot alone fails often, in more than one way, and its failures build up: the
    /// supervisor's risk rules, evaluated on the replayed states, fire several steps before the
    /// failure step.
    #[test]
    fn the_robot_fails_in_several_ways_after_a_build_up() {
        let n = 120;
        let rules = SupervisorRules::default();
        let mut kinds: HashMap<Failure, usize> = HashMap::new();
        let mut lead_ok = 0;
        let mut failed_physical = 0;
        let mut successes = 0;
        for i in 0..n {
            let s = episode_seed(7, i);
            let r = run_episode(s, &mut robot_policy(s), Supervision::None, HORIZON);
            match r.status {
                Status::Success => successes += 1,
                Status::Failed(f) => {
                    *kinds.entry(f).or_default() += 1;
                    if f != Failure::Timeout {
                        failed_physical += 1;
                        let states = replay_states(s, &r.episode.actions);
                        let end = states.len() - 1;
                        let first = states.iter().position(|st| rules.risk(st, st.stress).is_some());
                        if first.is_some_and(|t| end - t >= 5) {
                            lead_ok += 1;
                        }
                    }
                }
                Status::Running => unreachable!(),
            }
        }
        let rate = successes as f64 / n as f64;
        assert!((0.2..0.8).contains(&rate), "robot success {rate}, failures {kinds:?}");
        assert!(kinds.get(&Failure::Dropped).copied().unwrap_or(0) >= 3, "{kinds:?}");
        assert!(kinds.get(&Failure::Jammed).copied().unwrap_or(0) >= 3, "{kinds:?}");
        assert!(lead_ok * 10 >= failed_physical * 8, "risk lead >= 5 steps in {lead_ok}/{failed_physical}");
    }

    #[test]
    fn the_supervisor_intervenes_and_improves_success() {
        let n = 100;
        let sup = generate_supervised(n, 9, SupervisorRules::default(), HORIZON);
        let alone = generate_robot(n, 9, HORIZON);
        let rate = |d: &Dataset| d.episodes.iter().filter(|e| e.success).count() as f64 / n as f64;
        assert!(rate(&sup) > rate(&alone) + 0.15, "supervised {} vs alone {}", rate(&sup), rate(&alone));
        let with_intv =
            sup.episodes.iter().filter(|e| !labels::intervention_starts(&e.action_modes).is_empty()).count();
        assert!(with_intv * 4 >= n, "{with_intv} episodes with interventions");
        // Pre-intervention windows exist and are robot steps.
        let pre: usize = sup
            .episodes
            .iter()
            .map(|e| e.classes.iter().filter(|&&c| c == StepClass::PreIntervention).count())
            .sum();
        assert!(pre > 100, "{pre}");
        for e in &sup.episodes {
            for (c, m) in e.classes.iter().zip(&e.action_modes) {
                if *c == StepClass::PreIntervention {
                    assert_eq!(*m, action_mode::ROBOT);
                }
            }
        }
        // Robot steps before the takeover are identical to the unsupervised run of the same seed.
        let (a, b) = (&sup.episodes[0], &alone.episodes[0]);
        let first_h = a.action_modes.iter().position(|&m| m == action_mode::HUMAN).unwrap_or(a.len());
        let k = first_h.min(b.len());
        assert_eq!(a.obs[..k * OBS_DIM], b.obs[..k * OBS_DIM]);
    }

    #[test]
    fn a_monitor_decides_when_the_supervisor_takes_over() {
        let s = episode_seed(2, 0);
        let mut calls = 0;
        let mut humans = 0;
        let mut ask = |_: &[f32], a: &[f32], human: bool| {
            calls += 1;
            humans += human as usize;
            assert_eq!(a.len(), ACTION_DIM);
            calls == 10
        };
        let r = run_episode(
            s,
            &mut robot_policy(s),
            Supervision::Monitor { rules: SupervisorRules::default(), ask: &mut ask },
            HORIZON,
        );
        assert_eq!(calls, r.episode.len());
        assert_eq!(r.takeovers, 1);
        // Asked after step 9 (0-based): the supervisor controls from step 10 for >= min_takeover.
        assert_eq!(r.episode.action_modes[9], action_mode::ROBOT);
        let min = SupervisorRules::default().min_takeover.min(r.episode.len() - 10);
        assert!(r.episode.action_modes[10..10 + min].iter().all(|&m| m == action_mode::HUMAN));
        assert_eq!(humans, r.episode.action_modes.iter().filter(|&&m| m == action_mode::HUMAN).count());
        // A monitor that never asks: the robot alone, same as Supervision::None.
        let mut never = |_: &[f32], _: &[f32], _: bool| false;
        let quiet = run_episode(
            s,
            &mut robot_policy(s),
            Supervision::Monitor { rules: SupervisorRules::default(), ask: &mut never },
            HORIZON,
        );
        let alone = run_episode(s, &mut robot_policy(s), Supervision::None, HORIZON);
        assert_eq!(quiet.episode, alone.episode);
    }

    #[test]
    fn the_observation_decodes_to_the_state_view() {
        for i in 0..5 {
            let s = episode_seed(4, i);
            let r = demo_episode(s, 0.05, HORIZON);
            let states = replay_states(s, &r.episode.actions);
            for (t, st) in states.iter().enumerate().take(r.episode.len()) {
                let o = &r.episode.obs[t * OBS_DIM..(t + 1) * OBS_DIM];
                let v = task::View::of_observation(o).unwrap();
                let w = task::View::of_state(st);
                for k in 0..3 {
                    assert!((v.eef[k] - w.eef[k]).abs() < 1e-6);
                    assert!((v.rpy[k] - w.rpy[k]).abs() < 1e-4, "rpy {t}: {:?} {:?}", v.rpy, w.rpy);
                    assert!((v.tip[k] - w.tip[k]).abs() < 1e-6);
                }
                // While carrying (not in the grasp/release transitions) both agree on the grasp.
                if st.grasped && st.opening < 0.2 {
                    assert!(v.grasped, "step {t}");
                }
            }
        }
    }
}
