//! Per-step weights of the policy's behaviour-cloning loss.

use serde::{Deserialize, Serialize};

/// Per-step weights of the policy's behaviour-cloning loss by who acted and how the step is
/// labelled, in the spirit of Sirius (Liu et al., "Robot Learning on the Job", RSS 2023): human
/// intervention steps are weighted up (the human's correction is the most valuable data),
/// the robot's pre-intervention steps down (the behaviour the human judged bad), demonstrations
/// and the robot's other steps stay at 1. These are our values; Sirius sets its weights from
/// sample ratios. The dynamics and the encoder train on every step unweighted: the monitor must
/// imagine the robot's bad behaviour too.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleWeights {
    pub demo: f64,
    pub robot: f64,
    pub intervention: f64,
    pub pre_intervention: f64,
    /// The first this many steps of every takeover (a run of intervention steps) weigh 0: a
    /// supervisor who steps in where the robot was heading wrong first backs off, and those moves
    /// answer the robot's mistake, not the state, so a policy that copies them hesitates where
    /// the demonstrations go on. Absent in older files: 0, every intervention step counts.
    #[serde(default)]
    pub takeover_onset: usize,
}

impl Default for SampleWeights {
    fn default() -> Self {
        Self { demo: 1.0, robot: 1.0, intervention: 2.0, pre_intervention: 0.1, takeover_onset: 0 }
    }
}

impl SampleWeights {
    /// The weight of one step.
    pub fn of(&self, mode: i8, class: crate::data::StepClass) -> f64 {
        use crate::data::{StepClass, action_mode};
        match (mode, class) {
            (_, StepClass::Intervention) => self.intervention,
            (_, StepClass::PreIntervention) => self.pre_intervention,
            (action_mode::DEMO, _) => self.demo,
            _ => self.robot,
        }
    }

    /// The weight of step `t` of an episode with these classes and action modes: [`Self::of`],
    /// or 0 within the first [`Self::takeover_onset`] steps of a takeover.
    pub fn at(&self, modes: &[i8], classes: &[crate::data::StepClass], t: usize) -> f64 {
        let into_takeover = classes[..=t]
            .iter()
            .rev()
            .take(self.takeover_onset + 1)
            .take_while(|&&c| c == crate::data::StepClass::Intervention)
            .count();
        if into_takeover > 0 && into_takeover <= self.takeover_onset {
            0.0
        } else {
            self.of(modes[t], classes[t])
        }
    }
}
