//! One connection's 1 kHz control loop: episodes back to back inside one `control_torques`
//! motion, the monitor stepped inside the callback, the recording, and robot-time statistics.
//!
//! Timing is judged on robot time, never wall clock: the callback's `period` says how many 1 ms
//! robot cycles passed since the last call (a period of `n` ms means `n - 1` missed cycles), and
//! the robot state carries `control_command_success_rate`. The sim runs below real time on a
//! loaded machine; robot time is what the communication constraints are enforced on.
//!
//! The monitor runs at the policy rate, not the callback's: every `sample_ms` of robot time the
//! loop takes a sample (observation, action); if no monitor tick is in progress it begins one on
//! that sample, and every callback advances the tick by at most `budget` work units. A tick that
//! is still running at the next sample makes that sample skip the monitor (counted).

use std::time::Instant;

use anyhow::{Context, Result, bail};
use foresight_core::bundle::Bundle;
use foresight_core::monitor::{Monitor, Reason};
use franka::{Model, RealtimeConfig, Robot, RobotState, Torques};

use crate::observe::{self, ACTION_DIM, OBS_DIM};
use crate::task::{self, Fault, FaultTorque, Plan};

/// Whether an episode is a demonstration or a deployment (the supervisor may take over).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Demo,
    Deploy,
}

/// One episode to run.
#[derive(Clone, Copy, Debug)]
pub struct EpisodeSpec {
    pub seed: u64,
    pub kind: Kind,
    pub fault: Fault,
}

/// One recorded episode at the policy rate.
#[derive(Clone, Debug, Default)]
pub struct Recorded {
    /// `[steps x OBS_DIM]`.
    pub obs: Vec<f32>,
    /// `[steps x ACTION_DIM]`.
    pub actions: Vec<f32>,
    /// Per step: -1 demo, 0 robot, 1 human (after the supervisor took over).
    pub action_modes: Vec<i8>,
    /// The fault injected (its name).
    pub fault: &'static str,
    /// Step at which the supervisor took over.
    pub takeover: Option<usize>,
    /// Largest end-effector path error (m) before any takeover.
    pub max_path_error: f64,
}

/// The monitor inside the loop.
pub struct MonitorSetup<'b> {
    pub bundle: Bundle<'b>,
    /// Work units per callback.
    pub budget: u32,
}

/// What one session measured.
#[derive(Clone, Debug, Default)]
pub struct Stats {
    /// Callbacks run.
    pub callbacks: u64,
    /// Robot time covered (ms).
    pub robot_ms: u64,
    /// 1 ms robot cycles without a callback (sum of `period - 1` over the callbacks).
    pub missed_cycles: u64,
    /// Longest period between two callbacks (ms).
    pub max_period_ms: u64,
    /// `control_command_success_rate`: mean and last value over the callbacks, minimum after the
    /// first second (the robot's window starts empty).
    pub success_rate_mean: f64,
    pub success_rate_min: f64,
    pub success_rate_last: f64,
    /// Episodes completed.
    pub episodes: usize,
    /// Per-call monitor cost (ns), one entry per callback that ran the monitor.
    pub monitor_ns: Vec<u32>,
    /// Per-call cost of the whole callback body (ns).
    pub callback_ns: Vec<u32>,
    /// Verdicts, how many asked for help, how many were warm-up, samples the monitor skipped.
    pub verdicts: u64,
    pub asks: u64,
    pub warming_up: u64,
    pub untrusted: u64,
    pub skipped_samples: u64,
    /// Samples taken (the policy rate's ticks).
    pub samples: u64,
    /// The motion's error, if the robot aborted it (e.g. communication_constraints_violation).
    pub aborted: Option<String>,
}

impl Stats {
    /// `(median, p99, worst)` of a list of nanosecond costs, in microseconds.
    pub fn percentiles_us(ns: &[u32]) -> (f64, f64, f64) {
        if ns.is_empty() {
            return (0.0, 0.0, 0.0);
        }
        let mut s = ns.to_vec();
        s.sort_unstable();
        let at = |q: f64| s[((s.len() - 1) as f64 * q) as usize] as f64 / 1000.0;
        (at(0.5), at(0.99), at(1.0))
    }

    /// A multi-line human-readable summary.
    pub fn report(&self, label: &str) -> String {
        let (cm, cp, cw) = Self::percentiles_us(&self.callback_ns);
        let mut s = format!(
            "{label}: {:.1} s robot time, {} callbacks, {} episodes, missed cycles {}, longest period {} ms\n\
             {label}: control_command_success_rate mean {:.4} min {:.4} last {:.4}; aborted: {}\n\
             {label}: callback cost (us) median {cm:.1} p99 {cp:.1} worst {cw:.1}\n",
            self.robot_ms as f64 / 1000.0,
            self.callbacks,
            self.episodes,
            self.missed_cycles,
            self.max_period_ms,
            self.success_rate_mean,
            self.success_rate_min,
            self.success_rate_last,
            self.aborted.as_deref().unwrap_or("no"),
        );
        if !self.monitor_ns.is_empty() {
            let (mm, mp, mw) = Self::percentiles_us(&self.monitor_ns);
            s += &format!(
                "{label}: monitor per-call cost (us) median {mm:.1} p99 {mp:.1} worst {mw:.1} over {} calls\n\
                 {label}: verdicts {} ({:.2} per s of robot time) of {} samples, {} skipped (tick still running), \
                 {} warming up, {} untrusted, {} asked for help\n",
                self.monitor_ns.len(),
                self.verdicts,
                self.verdicts as f64 * 1000.0 / self.robot_ms.max(1) as f64,
                self.samples,
                self.skipped_samples,
                self.warming_up,
                self.untrusted,
                self.asks,
            );
        }
        s
    }
}

/// What to run on one connection.
pub struct SessionConfig<'b> {
    pub episodes: Vec<EpisodeSpec>,
    /// Repeat the episode list until this much robot time has passed (then finish the motion),
    /// instead of running it once.
    pub robot_seconds: Option<f64>,
    /// Policy-rate sample period (ms of robot time).
    pub sample_ms: u64,
    pub monitor: Option<MonitorSetup<'b>>,
    pub record: bool,
}

/// Connects to the robot at `host` (`RealtimeConfig::Ignore`: no real-time kernel needed),
/// moves to the ready pose and returns the robot and its model.
pub fn connect(host: &str) -> Result<(Robot, Model)> {
    let mut attempt = 0;
    let robot = loop {
        match Robot::new(host, RealtimeConfig::Ignore) {
            Ok(r) => break r,
            Err(_) if attempt < 40 => {
                attempt += 1;
                std::thread::sleep(std::time::Duration::from_millis(250));
            }
            Err(e) => return Err(e).with_context(|| format!("connecting to {host}")),
        }
    };
    robot
        .set_collision_behavior_simple([100.0; 7], [100.0; 7], [100.0; 6], [100.0; 6])
        .or_else(|_| Ok::<(), franka::FrankaError>(()))?;
    let model = robot.load_model().context("loading the robot model")?;
    Ok((robot, model))
}

/// Moves to the ready pose with the robot's own joint position control (before a session).
pub fn move_home(robot: &Robot) -> Result<()> {
    let start = robot.read_once()?.q_d;
    let plan = Plan::from_to(start, task::HOME, 3.0);
    let mut t = 0.0;
    robot.control_joint_positions(
        |_state, period| {
            t += period.as_secs_f64();
            let mut out = franka::JointPositions::new(plan.sample(t).0);
            out.motion_finished = t >= plan.duration() + 0.2;
            out
        },
        franka::ControllerMode::JointImpedance,
        false,
        franka::lowpass_filter::MAX_CUTOFF_FREQUENCY,
    )?;
    Ok(())
}

/// State of the episode in progress.
struct Current {
    index: usize,
    spec: EpisodeSpec,
    plan: Plan,
    start_ms: u64,
    fault: FaultTorque,
    taken_over: bool,
    rec: Recorded,
}

impl Current {
    fn new(index: usize, spec: EpisodeSpec, start_ms: u64) -> Self {
        Self {
            index,
            spec,
            plan: Plan::task(spec.seed),
            start_ms,
            fault: FaultTorque::new(spec.fault),
            taken_over: false,
            rec: Recorded { fault: spec.fault.name(), ..Recorded::default() },
        }
    }
}

/// Runs one session: one `control_torques` motion over the episodes. Returns the statistics and
/// (with `record`) the recorded episodes. An aborted motion is reported in `Stats::aborted`, not
/// as an error.
pub fn run(robot: &Robot, model: &Model, cfg: SessionConfig<'_>) -> Result<(Stats, Vec<Recorded>)> {
    if cfg.episodes.is_empty() || cfg.sample_ms == 0 {
        bail!("a session needs episodes and a positive sample period");
    }
    let mut scratch = vec![0u8; cfg.monitor.as_ref().map(|m| Monitor::scratch_bytes(&m.bundle)).unwrap_or(0)];
    let mut monitor = match &cfg.monitor {
        Some(m) => {
            let sh = m.bundle.shape();
            if (sh.obs, sh.action) != (OBS_DIM, ACTION_DIM) {
                bail!(
                    "the bundle's observation/action widths {:?} are not this loop's ({OBS_DIM}, {ACTION_DIM})",
                    (sh.obs, sh.action)
                );
            }
            let keys: Vec<(String, usize)> =
                m.bundle.obs_keys().map(|(k, w)| (k.to_string(), w as usize)).collect();
            let ours: Vec<(String, usize)> =
                observe::OBS_KEYS.iter().map(|&(k, w)| (k.to_string(), w)).collect();
            if keys != ours {
                bail!("the bundle's observation keys {keys:?} are not this loop's {ours:?}");
            }
            Some((Monitor::new(&m.bundle, &mut scratch).map_err(|e| anyhow::anyhow!("{e:?}"))?, m.budget))
        }
        None => None,
    };
    let mut stats = Stats { success_rate_min: 1.0, ..Stats::default() };
    let expected_calls =
        cfg.robot_seconds.map(|s| s * 1000.0).unwrap_or(cfg.episodes.len() as f64 * 8000.0) as usize;
    stats.callback_ns.reserve(expected_calls + 1000);
    if monitor.is_some() {
        stats.monitor_ns.reserve(expected_calls + 1000);
    }
    let mut done: Vec<Recorded> = Vec::new();
    let mut now_ms = 0u64;
    let mut cur = Current::new(0, cfg.episodes[0], 0);
    let mut in_tick = false;
    let mut success_sum = 0.0;
    let (mut obs, mut act) = ([0f32; OBS_DIM], [0f32; ACTION_DIM]);
    let mut finished = false;

    let result = robot.control_torques(
        |state: &RobotState, period| {
            let t0 = Instant::now();
            let mut begin_ns = 0u32;
            let p = period.as_millis() as u64;
            if stats.callbacks > 0 {
                stats.missed_cycles += p.saturating_sub(1);
                stats.max_period_ms = stats.max_period_ms.max(p);
            }
            now_ms += p;
            stats.callbacks += 1;
            stats.robot_ms = now_ms;
            let sr = state.control_command_success_rate;
            success_sum += sr;
            // The rate is a moving window that starts at 0 with the motion: its minimum counts
            // from the second second on.
            if now_ms > 1000 {
                stats.success_rate_min = stats.success_rate_min.min(sr);
            }
            stats.success_rate_last = sr;

            // Episode boundary: the plan (or the takeover's return) is over.
            let mut t = (now_ms - cur.start_ms) as f64 / 1000.0;
            if t > cur.plan.duration() + 0.1 {
                stats.episodes += 1;
                let next = cur.index + 1;
                let old = std::mem::replace(
                    &mut cur,
                    Current::new(next, cfg.episodes[next % cfg.episodes.len()], now_ms),
                );
                if cfg.record {
                    done.push(old.rec);
                }
                if let Some((m, _)) = monitor.as_mut() {
                    m.reset();
                    in_tick = false;
                }
                let out_of_episodes = cfg.robot_seconds.is_none() && next >= cfg.episodes.len();
                let out_of_time = cfg.robot_seconds.is_some_and(|s| now_ms as f64 >= s * 1000.0);
                finished = out_of_episodes || out_of_time;
                t = 0.0;
            }

            let (q_d, dq_d) = cur.plan.sample(t);
            let coriolis = model.coriolis(state);
            let tau = task::control_law(state, &q_d, &dq_d, &coriolis);
            let fault = if cur.taken_over { [0.0; 7] } else { cur.fault.torque(t, state, model) };

            if (now_ms - cur.start_ms) % cfg.sample_ms == 0 {
                stats.samples += 1;
                observe::observation(state, &mut obs);
                observe::action(&tau, &mut act);
                if !cur.taken_over {
                    let err = task::path_error(state, &q_d, model);
                    cur.rec.max_path_error = cur.rec.max_path_error.max(err);
                    if cur.spec.kind == Kind::Deploy && err > task::TAKEOVER_DISTANCE {
                        // The supervisor takes over: the fault is cleared and the arm returns
                        // to the ready pose from where it is; the rest is human control.
                        cur.taken_over = true;
                        cur.rec.takeover = Some(cur.rec.action_modes.len());
                        cur.plan = Plan::from_to(state.q, task::HOME, task::RETURN_SECONDS);
                        cur.start_ms = now_ms;
                    }
                }
                if cfg.record {
                    cur.rec.obs.extend_from_slice(&obs);
                    cur.rec.actions.extend_from_slice(&act);
                    cur.rec.action_modes.push(match (cur.spec.kind, cur.taken_over) {
                        (Kind::Demo, _) => -1,
                        (Kind::Deploy, false) => 0,
                        (Kind::Deploy, true) => 1,
                    });
                }
                if let Some((m, _)) = monitor.as_mut() {
                    if in_tick {
                        stats.skipped_samples += 1;
                    } else {
                        let s = Instant::now();
                        m.begin(&obs, &act);
                        begin_ns = s.elapsed().as_nanos() as u32;
                        in_tick = true;
                    }
                }
            }
            if let Some((m, budget)) = monitor.as_mut() {
                if in_tick {
                    let s = Instant::now();
                    let v = m.advance(*budget);
                    // One entry per callback that ran the monitor: begin (if it began a tick
                    // here) plus advance.
                    stats.monitor_ns.push(begin_ns + s.elapsed().as_nanos() as u32);
                    if let Some(v) = v {
                        in_tick = false;
                        stats.verdicts += 1;
                        stats.asks += v.ask_for_help as u64;
                        stats.warming_up += (v.reason == Reason::WarmingUp) as u64;
                        stats.untrusted += (v.reason == Reason::UntrustedInput) as u64;
                    }
                }
            }

            let cmd: [f64; 7] = core::array::from_fn(|i| tau[i] + fault[i]);
            let mut out = Torques::new(cmd);
            out.motion_finished = finished;
            stats.callback_ns.push(t0.elapsed().as_nanos() as u32);
            out
        },
        false,
        franka::lowpass_filter::MAX_CUTOFF_FREQUENCY,
    );
    stats.success_rate_mean = success_sum / stats.callbacks.max(1) as f64;
    if let Err(e) = result {
        stats.aborted = Some(e.to_string());
        let _ = robot.automatic_error_recovery();
    }
    Ok((stats, done))
}
