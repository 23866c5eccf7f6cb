//! Deployment data in memory, and its robomimic HDF5 form.
//!
//! The in-memory types here are what the trainer, the metrics and the CLI share; `hdf5` (this
//! module's children) reads and writes them.

pub mod hdf5;
pub mod keys;

use foresight_export::float_model::ObsKey;

/// Per-step class, Sirius conventions (SPEC.md "Labels").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum StepClass {
    /// Demo or robot rollout step.
    Normal = 0,
    /// Up to 15 non-human steps before an intervention starts (the human judged the state bad).
    PreIntervention = 1,
    /// A human-controlled step.
    Intervention = 2,
}

/// `action_modes` values.
pub mod action_mode {
    pub const DEMO: i8 = -1;
    pub const ROBOT: i8 = 0;
    pub const HUMAN: i8 = 1;
    pub const FULL_ROLLOUT: i8 = 2;
}

/// One episode (`data/demo_N`), observations concatenated in the dataset's key order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Episode {
    /// The group name, e.g. `demo_3`.
    pub name: String,
    /// `[steps x obs_dim]`, row-major.
    pub obs: Vec<f32>,
    /// `[steps x action_dim]`, row-major.
    pub actions: Vec<f32>,
    /// Per-step `action_modes`.
    pub action_modes: Vec<i8>,
    /// Per-step three-class label.
    pub classes: Vec<StepClass>,
    /// Per-step reward.
    pub rewards: Vec<f32>,
    /// Whether the episode ended in task success.
    pub success: bool,
}

impl Episode {
    pub fn len(&self) -> usize {
        self.action_modes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.action_modes.is_empty()
    }

    /// Appends one step; `classes` is left to be derived once the episode ends
    /// ([`crate::labels::classes_from_action_modes`]).
    pub fn push(&mut self, obs: &[f32], action: &[f32], mode: i8, reward: f32) {
        self.obs.extend_from_slice(obs);
        self.actions.extend_from_slice(action);
        self.action_modes.push(mode);
        self.rewards.push(reward);
    }

    /// A deployment that failed with nobody stepping in: robot (or full-rollout) steps, no human
    /// step, no success, and every step labelled normal. Its steps carry no real label. The
    /// Sirius labels mark a state bad only where a human took over, so they read "normal" on
    /// every step of such an episode, yet the robot ended up failing there (a stall the
    /// supervisor was not asked to watch, say). Under a monitor that decides when to watch, these
    /// are its own misses. An episode whose stored labels mark a step is labelled, human or not.
    pub fn unhelped_failure(&self) -> bool {
        use action_mode::{FULL_ROLLOUT, HUMAN, ROBOT};
        !self.success
            && self.action_modes.iter().any(|&m| m == ROBOT || m == FULL_ROLLOUT)
            && !self.action_modes.contains(&HUMAN)
            && self.classes.iter().all(|&c| c == StepClass::Normal)
    }
}

/// A set of episodes sharing one observation layout.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    /// Observation keys in concatenation order.
    pub obs_keys: Vec<ObsKey>,
    pub action_dim: usize,
    pub episodes: Vec<Episode>,
    /// `data.env_args` (JSON).
    pub env_args: String,
}

impl Dataset {
    pub fn obs_dim(&self) -> usize {
        self.obs_keys.iter().map(|k| k.width).sum()
    }
}
