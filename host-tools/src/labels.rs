//! Failure labels from `action_modes` (SPEC.md "Labels", Sirius conventions).
//!
//! The rule: an intervention *starts* at a robot step (`action_modes == 0`) that is followed by at
//! least 2 human steps (`== 1`); the start index is that of the first human step `s`. The up to
//! [`PRE_INTERVENTION_LEN`] (15) steps before it, `s - 15 ..= s - 1`, that are not human steps are
//! pre-intervention (`intv_labels = -10`, class 1). Every other step keeps its action mode as its
//! `intv_labels` value. Classes: -10 -> [`StepClass::PreIntervention`], 1 (human) ->
//! [`StepClass::Intervention`], anything else (-1 demo, 0 robot, 2 full rollout) -> `Normal`.
//!
//! Edge cases (decided here, tested below):
//! - Human steps at the very start of an episode have no robot step before them: they are
//!   intervention steps, but no intervention *starts* there, so nothing is pre-intervention.
//! - A single human step (followed by a non-human step or the episode end) is not an intervention
//!   start; the step itself is still class `Intervention` (a human was in control).
//! - Only a robot step (0) can precede a start. A human step after a demo step (-1) or a
//!   full-rollout step (2) starts nothing (demos and full rollouts never hand over).
//! - The window is clipped at step 0, and human steps inside it are skipped, not replaced by
//!   earlier steps (hence "up to" 15). Windows of nearby interventions overlap; the labels are
//!   their union, and an earlier intervention's human steps inside a later window stay human.
//!
//! Differences from the reference script (Sirius `add_intv_labels`-style code), on purpose:
//! it loops `p in 0..15` over indices `s - p`, which includes the (human) start step itself and so
//! labels at most 14 steps; and near the episode start `s - p` goes negative, which in Python
//! wraps around to the end of the episode. We label the full 15 steps before `s` and clip at 0.

use crate::data::{Dataset, StepClass, action_mode};

/// Steps before an intervention start that are labelled pre-intervention.
pub const PRE_INTERVENTION_LEN: usize = 15;

/// `intv_labels` value of a pre-intervention step.
pub const PRE_INTV: i8 = -10;

/// Indices of the first human step of every intervention (see the module doc), ascending.
///
/// Cost: one pass over `modes`.
pub fn intervention_starts(modes: &[i8]) -> Vec<usize> {
    modes
        .windows(3)
        .enumerate()
        .filter(|(_, w)| {
            w[0] == action_mode::ROBOT && w[1] == action_mode::HUMAN && w[2] == action_mode::HUMAN
        })
        .map(|(i, _)| i + 1)
        .collect()
}

/// Sirius `intv_labels`: the action modes with pre-intervention steps replaced by [`PRE_INTV`].
pub fn intv_labels(modes: &[i8]) -> Vec<i8> {
    let mut labels = modes.to_vec();
    for s in intervention_starts(modes) {
        for t in s.saturating_sub(PRE_INTERVENTION_LEN)..s {
            if modes[t] != action_mode::HUMAN {
                labels[t] = PRE_INTV;
            }
        }
    }
    labels
}

/// The class of one `intv_labels` value, or `None` for a value that is not a Sirius label.
pub fn class_of_intv_label(label: i64) -> Option<StepClass> {
    match label {
        -10 => Some(StepClass::PreIntervention),
        1 => Some(StepClass::Intervention),
        -1 | 0 | 2 => Some(StepClass::Normal),
        _ => None,
    }
}

/// The class of one stored `three_class` value (0, 1, 2), or `None` if out of range.
pub fn class_of_index(value: i64) -> Option<StepClass> {
    match value {
        0 => Some(StepClass::Normal),
        1 => Some(StepClass::PreIntervention),
        2 => Some(StepClass::Intervention),
        _ => None,
    }
}

/// Per-step classes derived from `action_modes` by the rule of the module doc.
pub fn classes_from_action_modes(modes: &[i8]) -> Vec<StepClass> {
    intv_labels(modes)
        .iter()
        // Every value intv_labels produces is either PRE_INTV or an action mode; an unknown mode
        // (rejected by the reader, possible from a caller) is treated as a non-human step.
        .map(|&l| class_of_intv_label(l as i64).unwrap_or(StepClass::Normal))
        .collect()
}

/// `intv_labels` from the action modes and the classes (what the writer stores): pre-intervention
/// steps get [`PRE_INTV`], every other step its action mode.
pub fn intv_labels_from_classes(modes: &[i8], classes: &[StepClass]) -> Vec<i8> {
    modes
        .iter()
        .zip(classes)
        .map(|(&m, &c)| if c == StepClass::PreIntervention { PRE_INTV } else { m })
        .collect()
}

/// Marks as pre-intervention the robot steps that sat, still, in the state a takeover was judged
/// on, and returns how many it marked.
///
/// The Sirius window marks the 15 steps before a takeover: the state the person judged bad. A
/// robot that stalls sits in that state for longer (the robosuite supervisor's no-progress rule
/// waits 60 steps, and a monitor that asks late lets a stall run for hundreds), and the steps
/// before the window, showing the same state, carry the label normal. A failure head trained on
/// them learns that a stall is nominal up to some length, and the rule's nominal validation steps
/// hold stalls too. Walking back from each window's first step, this marks every robot step
/// labelled normal whose observation is within `tolerance` of that step's on every value (in the
/// units the monitor reads), and stops at the first that is not, or at a human, demonstration or
/// pre-intervention step. Comparing with the window's first step, not the next step, keeps a slow
/// drift from chaining back. A NaN stops the walk.
///
/// Cost: one pass over each episode's steps, `O(obs_dim)` per step compared.
pub fn mark_still_before_takeovers(data: &mut Dataset, tolerance: f32) -> usize {
    let d = data.obs_dim();
    let mut marked = 0;
    for ep in &mut data.episodes {
        let starts: Vec<usize> = (0..ep.len())
            .filter(|&t| {
                ep.classes[t] == StepClass::PreIntervention
                    && (t == 0 || ep.classes[t - 1] != StepClass::PreIntervention)
            })
            .collect();
        for s in starts {
            let anchor = &ep.obs[s * d..(s + 1) * d];
            for t in (0..s).rev() {
                let obs = &ep.obs[t * d..(t + 1) * d];
                let still = obs.iter().zip(anchor).all(|(a, b)| (a - b).abs() < tolerance);
                if ep.action_modes[t] != action_mode::ROBOT || ep.classes[t] != StepClass::Normal || !still {
                    break;
                }
                ep.classes[t] = StepClass::PreIntervention;
                marked += 1;
            }
        }
    }
    marked
}

#[cfg(test)]
mod tests {
    use super::*;
    use StepClass::{Intervention as I, Normal as N, PreIntervention as P};

    const R: i8 = action_mode::ROBOT;
    const H: i8 = action_mode::HUMAN;
    const D: i8 = action_mode::DEMO;

    #[test]
    fn a_start_needs_a_robot_step_and_two_human_steps() {
        assert_eq!(intervention_starts(&[R, H, H, R]), vec![1]);
        // A single human step is no start, and neither is one at the episode end.
        assert_eq!(intervention_starts(&[R, H, R, R, H]), Vec::<usize>::new());
        // Human steps at the episode start: no robot step before them.
        assert_eq!(intervention_starts(&[H, H, H, R]), Vec::<usize>::new());
        // After a demo step: not a start.
        assert_eq!(intervention_starts(&[D, H, H]), Vec::<usize>::new());
        // A long intervention starts once.
        assert_eq!(intervention_starts(&[R, R, H, H, H, H, R]), vec![2]);
    }

    #[test]
    fn fifteen_steps_before_the_start_are_pre_intervention() {
        let mut modes = vec![R; 30];
        modes[20] = H;
        modes[21] = H;
        let labels = intv_labels(&modes);
        // Steps 5..=19 (15 of them) are pre; 4 is not; 20, 21 stay human.
        for (t, &l) in labels.iter().enumerate() {
            let want = match t {
                5..=19 => PRE_INTV,
                20 | 21 => H,
                _ => R,
            };
            assert_eq!(l, want, "step {t}");
        }
        assert_eq!(labels.iter().filter(|&&l| l == PRE_INTV).count(), PRE_INTERVENTION_LEN);
    }

    #[test]
    fn the_window_is_clipped_at_the_episode_start() {
        let labels = intv_labels(&[R, R, R, H, H, R]);
        assert_eq!(labels, vec![PRE_INTV, PRE_INTV, PRE_INTV, H, H, R]);
    }

    #[test]
    fn a_single_human_step_is_intervention_class_but_labels_nothing_before_it() {
        let classes = classes_from_action_modes(&[R, R, R, H, R, R]);
        assert_eq!(classes, vec![N, N, N, I, N, N]);
    }

    #[test]
    fn human_steps_at_the_start_are_intervention_without_pre_intervention() {
        assert_eq!(classes_from_action_modes(&[H, H, H, R, R]), vec![I, I, I, N, N]);
    }

    #[test]
    fn overlapping_windows_are_a_union_and_skip_earlier_human_steps() {
        // Interventions start at 10 and 16 (robot steps 9 and 15 precede them).
        let mut modes = vec![R; 25];
        modes[10..13].fill(H);
        modes[16..18].fill(H);
        let c = classes_from_action_modes(&modes);
        for (t, &class) in c.iter().enumerate() {
            let want = match t {
                // Union of 0..=9 (clipped window of the first start) and 1..=15 (second start,
                // human steps 10..=12 skipped and kept as intervention).
                0..=9 | 13..=15 => P,
                10..=12 | 16 | 17 => I,
                _ => N,
            };
            assert_eq!(class, want, "step {t}");
        }
    }

    #[test]
    fn demos_and_pure_rollouts_are_all_normal() {
        assert!(classes_from_action_modes(&[D; 40]).iter().all(|&c| c == N));
        assert!(classes_from_action_modes(&[R; 40]).iter().all(|&c| c == N));
        assert!(classes_from_action_modes(&[]).is_empty());
    }

    #[test]
    fn labels_and_classes_round_trip() {
        let mut modes = vec![R; 40];
        modes[25..30].fill(H);
        modes[3] = H;
        let classes = classes_from_action_modes(&modes);
        let labels = intv_labels_from_classes(&modes, &classes);
        assert_eq!(labels, intv_labels(&modes));
        let back: Vec<_> = labels.iter().map(|&l| class_of_intv_label(l as i64).unwrap()).collect();
        assert_eq!(back, classes);
    }

    #[test]
    fn unknown_label_values_are_rejected() {
        assert_eq!(class_of_intv_label(-9), None);
        assert_eq!(class_of_intv_label(3), None);
        assert_eq!(class_of_index(3), None);
        assert_eq!(class_of_index(-1), None);
    }

    /// An episode of one observation value per step, with these action modes and their Sirius
    /// classes.
    fn still_episode(obs: &[f32], modes: &[i8]) -> Dataset {
        let mut data = crate::baselines::features::scalar_episode(obs.to_vec(), vec![0.0; obs.len()]);
        let ep = &mut data.episodes[0];
        ep.action_modes = modes.to_vec();
        ep.classes = classes_from_action_modes(modes);
        data
    }

    #[test]
    fn a_stall_before_a_takeover_is_marked_back_to_where_the_robot_moved() {
        // The robot moves over steps 0..=9, then sits at 1.0 (within 0.004) to the takeover at 40.
        let mut obs: Vec<f32> = (0..10).map(|t| t as f32 * 0.1).collect();
        obs.extend((10..45).map(|t| 1.0 + 0.004 * ((t % 3) as f32 - 1.0)));
        let mut modes = vec![R; 45];
        modes[40..].fill(H);
        let mut data = still_episode(&obs, &modes);
        let before = data.episodes[0].classes.clone();
        // Window 25..=39; steps 10..=24 are still within 0.01 of step 25's value.
        assert_eq!(mark_still_before_takeovers(&mut data, 0.01), 15);
        let c = &data.episodes[0].classes;
        assert!(c[10..40].iter().all(|&x| x == P));
        assert!(c[..10].iter().all(|&x| x == N));
        assert_eq!(c[40..], before[40..]);
        // A second pass marks nothing more, and a tighter tolerance marks nothing.
        assert_eq!(mark_still_before_takeovers(&mut data, 0.01), 0);
        let mut tight = still_episode(&obs, &modes);
        assert_eq!(mark_still_before_takeovers(&mut tight, 0.001), 0);
    }

    #[test]
    fn the_walk_stops_at_a_slow_drift_a_human_step_a_demo_and_a_nan() {
        // A drift of 0.003 a step stays within 0.01 of the window's first step for 3 steps.
        let drift: Vec<f32> = (0..40).map(|t| t as f32 * 0.003).collect();
        let mut modes = vec![R; 40];
        modes[35..].fill(H);
        let mut data = still_episode(&drift, &modes);
        assert_eq!(mark_still_before_takeovers(&mut data, 0.01), 3);
        // Still throughout, but step 9 is a human step (a one-step touch); then steps 0..=5 are
        // demonstration steps, and then step 8 is NaN.
        let still = vec![0.5_f32; 40];
        let mut modes = vec![R; 40];
        modes[35..].fill(H);
        modes[9] = H;
        let mut data = still_episode(&still, &modes);
        assert_eq!(mark_still_before_takeovers(&mut data, 0.01), 10);
        assert_eq!(data.episodes[0].classes[9], I);
        let mut modes = vec![D; 40];
        modes[6..].fill(R);
        modes[35..].fill(H);
        let mut data = still_episode(&still, &modes);
        assert_eq!(mark_still_before_takeovers(&mut data, 0.01), 14);
        assert!(data.episodes[0].classes[..6].iter().all(|&x| x == N));
        let mut nan = still.clone();
        nan[8] = f32::NAN;
        let mut data = still_episode(&nan, &modes);
        assert_eq!(mark_still_before_takeovers(&mut data, 0.01), 11);
        assert_eq!(data.episodes[0].classes[8], N);
        // An episode with no takeover is left alone.
        let mut data = still_episode(&still, &[R; 40]);
        assert_eq!(mark_still_before_takeovers(&mut data, 0.01), 0);
    }
}
