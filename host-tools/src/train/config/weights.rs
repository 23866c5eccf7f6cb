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
}

impl Default for SampleWeights {
    fn default() -> Self {
        Self { demo: 1.0, robot: 1.0, intervention: 2.0, pre_intervention: 0.1 }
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
}
