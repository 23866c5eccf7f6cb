//! The tasks the rounds deploy on: the built-in peg insertion and robosuite's NutAssemblySquare
//! through the bridge. Both give the same things: demonstrations by their expert, and episodes of
//! any robot policy with a supervisor who watches always, never, or when asked.

use anyhow::{Result, bail};
use foresight_export::float_model::ObsKey;

use crate::data::{Dataset, Episode, action_mode};
use crate::labels;
use crate::robosuite::{Driver, SimServer};
use crate::sim::{self, Supervision, SupervisorRules};

/// Who watches the robot in an episode.
pub enum Watch<'a> {
    /// Nobody: the robot runs alone.
    Never,
    /// The supervisor watches every robot step (full supervision).
    Always,
    /// The paper's protocol: `ask(observation, executed_action, human_in_control)` is called after
    /// every step; a `true` makes the supervisor watch the next `steps` robot steps, and while
    /// watching its own rules decide whether to intervene.
    OnRequest { steps: usize, ask: &'a mut dyn FnMut(&[f32], &[f32], bool) -> bool },
}

/// One episode and what the supervisor did in it.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    pub episode: Episode,
    /// Times control passed to the supervisor.
    pub takeovers: usize,
    /// Robot steps the supervisor watched.
    pub watched: usize,
}

/// A robot's policy for one episode: observation in, action out. It is called on every step,
/// also while the supervisor is in control, so that a recurrent policy stays in step.
pub type RobotPolicy<'a> = Box<dyn FnMut(&[f32]) -> Vec<f32> + 'a>;

/// A task the rounds can deploy on.
pub trait Task {
    /// A short name for reports.
    fn name(&self) -> String;
    fn obs_keys(&self) -> Vec<ObsKey>;
    fn action_dim(&self) -> usize;
    /// `data.env_args` of the task's datasets.
    fn env_args(&self, kind: &str, seed: u64) -> String;
    /// One expert demonstration with action noise `noise`; `None` if the expert failed. Its
    /// actions are the task's demonstration labels: the built-in task records the executed
    /// (noisy) action, robosuite the expert's command before the noise (DART).
    fn demo(&mut self, seed: u64, noise: f32) -> Result<Option<Episode>>;
    /// One episode of `robot` under `watch`.
    fn episode(
        &mut self,
        seed: u64,
        robot: &mut dyn FnMut(&[f32]) -> Vec<f32>,
        watch: Watch<'_>,
    ) -> Result<Outcome>;
    /// The task's scripted robot for one episode, if it has one.
    fn scripted_robot(&self, _seed: u64) -> Option<RobotPolicy<'static>> {
        None
    }

    /// Episodes as a dataset of `kind` (named `demo_0..`, as robomimic does).
    fn dataset(&self, kind: &str, seed: u64, episodes: Vec<Episode>) -> Dataset {
        let episodes = episodes
            .into_iter()
            .enumerate()
            .map(|(i, mut e)| {
                e.name = format!("demo_{i}");
                e
            })
            .collect();
        Dataset {
            obs_keys: self.obs_keys(),
            action_dim: self.action_dim(),
            episodes,
            env_args: self.env_args(kind, seed),
        }
    }

    /// `n` successful demonstrations; failed attempts are replaced by the next seed, at most
    /// `4 n + 16` attempts in all.
    fn demos(&mut self, n: usize, seed: u64, noise: f32) -> Result<Dataset> {
        let mut out = Vec::with_capacity(n);
        let mut i = 0;
        while out.len() < n && i < 4 * n + 16 {
            if let Some(e) = self.demo(sim::episode_seed(seed, i), noise)? {
                out.push(e);
            }
            i += 1;
        }
        if out.len() < n {
            bail!("the expert succeeded in only {} of {i} demonstration attempts", out.len());
        }
        Ok(self.dataset("demos", seed, out))
    }
}

/// The built-in peg insertion ([`crate::sim`]), supervised by [`SupervisorRules`].
pub struct BuiltinTask {
    pub rules: SupervisorRules,
    pub horizon: usize,
}

impl Default for BuiltinTask {
    fn default() -> Self {
        Self { rules: SupervisorRules::default(), horizon: sim::HORIZON }
    }
}

impl Task for BuiltinTask {
    fn name(&self) -> String {
        "built-in peg insertion".into()
    }

    fn obs_keys(&self) -> Vec<ObsKey> {
        sim::obs_keys()
    }

    fn action_dim(&self) -> usize {
        sim::ACTION_DIM
    }

    fn env_args(&self, kind: &str, seed: u64) -> String {
        sim::env_args(kind, seed, self.horizon)
    }

    fn demo(&mut self, seed: u64, noise: f32) -> Result<Option<Episode>> {
        let r = sim::demo_episode(seed, noise, self.horizon);
        Ok(r.episode.success.then_some(r.episode))
    }

    fn episode(
        &mut self,
        seed: u64,
        robot: &mut dyn FnMut(&[f32]) -> Vec<f32>,
        watch: Watch<'_>,
    ) -> Result<Outcome> {
        let rules = self.rules;
        let supervision = match watch {
            Watch::Never => Supervision::None,
            Watch::Always => Supervision::Rules(rules),
            Watch::OnRequest { steps, ask } => Supervision::Watch { rules, watch: steps, ask },
        };
        let r = sim::run_episode(seed, robot, supervision, self.horizon);
        Ok(Outcome { episode: r.episode, takeovers: r.takeovers, watched: r.watched })
    }

    fn scripted_robot(&self, seed: u64) -> Option<RobotPolicy<'static>> {
        Some(Box::new(sim::robot_policy(seed)))
    }
}

/// robosuite's NutAssemblySquare through the bridge server; the supervisor is the server's.
pub struct RobosuiteTask {
    pub server: SimServer,
}

impl Task for RobosuiteTask {
    fn name(&self) -> String {
        format!("robosuite {} (supervisor {})", self.server.hello.env, self.server.hello.supervisor)
    }

    fn obs_keys(&self) -> Vec<ObsKey> {
        self.server.hello.obs_keys()
    }

    fn action_dim(&self) -> usize {
        self.server.hello.action_dim
    }

    fn env_args(&self, kind: &str, seed: u64) -> String {
        let h = &self.server.hello;
        format!(
            r#"{{"env_name":"{}","type":1,"env_kwargs":{{"robots":"Panda","control_freq":20,"use_camera_obs":false,"horizon":{}}},"foresight":{{"kind":"{kind}","seed":{seed},"protocol":"{}"}}}}"#,
            h.env, h.horizon, h.protocol
        )
    }

    fn demo(&mut self, seed: u64, noise: f32) -> Result<Option<Episode>> {
        let mut obs = self.server.reset(seed, Driver::Expert { noise })?;
        let mut ep = Episode::default();
        loop {
            let r = self.server.step(None, false)?;
            // The expert's command before the noise (DART, Laskey et al. 2017): the noise widens
            // the states the policy learns from, the label stays the expert's correction there.
            ep.push(&obs, r.intended.as_ref().unwrap_or(&r.executed), action_mode::DEMO, r.reward);
            obs = r.obs;
            if r.done {
                ep.success = r.success;
                break;
            }
        }
        ep.classes = labels::classes_from_action_modes(&ep.action_modes);
        Ok(ep.success.then_some(ep))
    }

    fn episode(
        &mut self,
        seed: u64,
        robot: &mut dyn FnMut(&[f32]) -> Vec<f32>,
        mut watch: Watch<'_>,
    ) -> Result<Outcome> {
        let mut obs = self.server.reset(seed, Driver::Robot)?;
        let mut ep = Episode::default();
        let (mut takeovers, mut watched, mut watching) = (0, 0, 0usize);
        let mut human = false;
        loop {
            let proposal = robot(&obs);
            let looking = match &watch {
                Watch::Never => false,
                Watch::Always => true,
                Watch::OnRequest { .. } => watching > 0,
            };
            let r = self.server.step(Some(&proposal), looking)?;
            if looking && !human {
                watched += 1;
                watching = watching.saturating_sub(1);
            }
            takeovers += usize::from(r.took_over);
            human = r.mode == action_mode::HUMAN && !r.handed_back;
            if let Watch::OnRequest { steps, ask } = &mut watch {
                if ask(&obs, &r.executed, r.mode == action_mode::HUMAN) {
                    watching = *steps;
                }
            }
            ep.push(&obs, &r.executed, r.mode, r.reward);
            obs = r.obs;
            if r.done {
                ep.success = r.success;
                break;
            }
        }
        ep.classes = labels::classes_from_action_modes(&ep.action_modes);
        Ok(Outcome { episode: ep, takeovers, watched })
    }
}
