//! One method's deployment in one round: the robot on `n` episodes, with the int8 monitor (or an
//! ablation of it) deciding when the supervisor watches.

use anyhow::{Result, anyhow, bail};
use foresight_core::bundle::Bundle;
use foresight_core::monitor::Monitor;
use foresight_export::{AlignedBytes, FloatModel};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::task::{RobotPolicy, Task, Watch};
use crate::baselines::thrifty::ThriftyAsker;
use crate::data::keys::Feed;
use crate::data::{Dataset, action_mode};
use crate::metrics::RoundStats;
use crate::policy::{LearnedPolicy, ModeRule};
use crate::sim;

/// Steps a request makes the supervisor watch.
pub const WATCH_STEPS: usize = 20;

/// Who decides when the supervisor watches.
#[derive(Clone, Copy, Debug)]
pub enum Asker<'a> {
    /// The supervisor watches every step (full supervision).
    Always,
    /// The monitor's verdict (OOD or gated failure).
    Monitor,
    /// The monitor's OOD test alone.
    OodOnly,
    /// A request with probability `p` per step, independent of the state.
    Random { p: f64 },
    /// Nobody (the robot alone).
    Nobody,
    /// ThriftyDAgger's novelty and risk tests, on the observation as the model reads it.
    Thrifty(&'a ThriftyAsker),
}

impl Asker<'_> {
    fn needs_monitor(self) -> bool {
        matches!(self, Asker::Monitor | Asker::OodOnly)
    }
}

/// The robot deployed.
#[derive(Clone, Copy)]
pub enum Robot<'m> {
    /// The learned BC-RNN policy of a trained model ([`LearnedPolicy`]), picking its mixture mode
    /// by the rule (mode draws seeded by the episode's seed).
    Learned(&'m FloatModel, ModeRule),
    /// The task's scripted robot (the built-in task has one).
    Scripted,
}

impl<'m> Robot<'m> {
    /// The robot's policy for one episode; a learned one reads the observation through `feed`.
    fn policy<'a>(self, task: &dyn Task, feed: &'a Feed, seed: u64) -> Result<RobotPolicy<'a>>
    where
        'm: 'a,
    {
        match self {
            Robot::Learned(model, rule) => {
                let mut p = LearnedPolicy::new(model, rule, seed);
                Ok(Box::new(move |obs: &[f32]| p.act(&feed.obs(obs))))
            }
            Robot::Scripted => {
                task.scripted_robot(seed).ok_or_else(|| anyhow!("{} has no scripted robot", task.name()))
            }
        }
    }
}

/// One method's deployment in one round.
#[derive(Clone, Debug)]
pub struct Deployment {
    pub data: Dataset,
    /// Times control passed to the supervisor.
    pub takeovers: usize,
    /// Robot steps the supervisor watched.
    pub watched: usize,
    /// Robot steps on which the method asked for help, and all robot steps.
    pub asks: usize,
    pub robot_steps: usize,
}

impl Deployment {
    pub fn stats(&self) -> RoundStats {
        RoundStats::of_episodes(self.data.episodes.iter())
    }
}

/// Deploys `robot` on `n` episodes of `task` (seeds from `seed`, the same for every method),
/// with `asker` deciding when the supervisor watches. The monitor (the int8 core on
/// `bundle_bytes`, one tick per control step) runs only for the methods that read it; it sees
/// every step, human ones included, so its history stays in step with the episode. The learned
/// policy and the monitor read the task's observations through `feed` (the model's keys); the
/// episodes are recorded as the task stores them. With `progress`, a bar on stderr counts the
/// episodes.
#[allow(clippy::too_many_arguments)]
pub fn deploy(
    task: &mut dyn Task,
    robot: Robot<'_>,
    feed: &Feed,
    bundle_bytes: Option<&[u8]>,
    asker: Asker<'_>,
    n: usize,
    seed: u64,
    progress: bool,
) -> Result<Deployment> {
    let fed = feed.keys();
    if let Robot::Learned(model, _) = robot
        && model.obs_keys != fed
    {
        bail!("the policy reads {:?}, the feed gives {:?}", model.obs_keys, fed);
    }
    let aligned;
    let bundle;
    let mut scratch;
    let mut monitor = None;
    if asker.needs_monitor() {
        let bytes = bundle_bytes.ok_or_else(|| anyhow!("{asker:?} needs a monitor bundle"))?;
        aligned = AlignedBytes::new(bytes);
        bundle = Bundle::load(aligned.as_slice()).map_err(|e| anyhow!("bundle does not load: {e:?}"))?;
        let reads: Vec<(String, usize)> =
            bundle.obs_keys().map(|(k, w)| (k.to_string(), w as usize)).collect();
        if reads != fed.iter().map(|k| (k.name.clone(), k.width)).collect::<Vec<_>>() {
            bail!("the monitor reads {reads:?}, the feed gives {fed:?}");
        }
        scratch = vec![0u8; Monitor::scratch_bytes(&bundle)];
        monitor = Some(Monitor::new(&bundle, &mut scratch).map_err(|e| anyhow!("monitor: {e:?}"))?);
    }
    let mut coin = ChaCha8Rng::seed_from_u64(seed ^ 0xA5C0);
    let (mut asks, mut robot_steps, mut takeovers, mut watched) = (0usize, 0usize, 0usize, 0usize);
    let mut episodes = Vec::with_capacity(n);
    let name = match asker {
        Asker::Thrifty(_) => "ThriftyDAgger".to_string(),
        _ => format!("{asker:?}"),
    };
    let bar = crate::train::Progress::bar(progress, n, name.clone());
    for i in 0..n {
        let s = sim::episode_seed(seed, i);
        if let Some(m) = monitor.as_mut() {
            m.reset();
        }
        let mut ask = |obs: &[f32], act: &[f32], human: bool| {
            let asked = match asker {
                Asker::Monitor | Asker::OodOnly => {
                    let v = monitor.as_mut().expect("built above").step(&feed.obs(obs), act);
                    if matches!(asker, Asker::Monitor) { v.ask_for_help } else { v.ood }
                }
                Asker::Thrifty(t) => t.asks(&feed.obs(obs)),
                Asker::Random { p } => coin.random_bool(p.clamp(0.0, 1.0)),
                Asker::Always | Asker::Nobody => false,
            };
            if !human {
                robot_steps += 1;
                asks += usize::from(asked);
            }
            asked
        };
        let watch = match asker {
            Asker::Always => Watch::Always,
            Asker::Nobody => Watch::Never,
            _ => Watch::OnRequest { steps: WATCH_STEPS, ask: &mut ask },
        };
        let mut policy = robot.policy(task, feed, s)?;
        let out = task.episode(s, &mut policy, watch)?;
        if matches!(asker, Asker::Always | Asker::Nobody) {
            // Nobody was asked: count the robot steps from the outcome.
            let r = out.episode.action_modes.iter().filter(|&&m| m != action_mode::HUMAN).count();
            robot_steps += r;
            asks += if matches!(asker, Asker::Always) { r } else { 0 };
        }
        takeovers += out.takeovers;
        watched += out.watched;
        episodes.push(out.episode);
        let successes = episodes.iter().filter(|e| e.success).count();
        bar.tick(format!("{successes}/{} succeeded, {takeovers} takeovers", episodes.len()));
    }
    let summary = format!(
        "{}/{n} succeeded, {takeovers} takeovers, {watched} watched steps",
        episodes.iter().filter(|e| e.success).count()
    );
    bar.finish(summary.clone());
    if progress {
        // One line per deployment also when stderr is a log file (the bar then draws nothing).
        eprintln!("deployment {name}: {summary}");
    }
    let kind = match asker {
        Asker::Always => "supervised",
        Asker::Nobody => "robot",
        _ => "monitored",
    };
    Ok(Deployment { data: task.dataset(kind, seed, episodes), takeovers, watched, asks, robot_steps })
}

/// The request rate that makes the supervisor watch a fraction `w` of the robot steps: a step is
/// watched when one of the last [`WATCH_STEPS`] steps asked, so `p = 1 - (1 - w)^(1 / WATCH_STEPS)`.
pub fn equal_attention_rate(watched: usize, robot_steps: usize) -> f64 {
    let w = (watched as f64 / robot_steps.max(1) as f64).min(1.0);
    1.0 - (1.0 - w).powf(1.0 / WATCH_STEPS as f64)
}
