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

use crate::data::{Dataset, Episode, StepClass, action_mode};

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
                let still = within(&ep.obs[t * d..(t + 1) * d], anchor, tolerance);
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

/// Whether `obs` lies within `tolerance` of `anchor` on every value (a NaN never does): the
/// robot still, as [`mark_still_before_takeovers`] and [`stalls_continued`] read it.
fn within(obs: &[f32], anchor: &[f32], tolerance: f32) -> bool {
    obs.iter().zip(anchor).all(|(a, b)| (a - b).abs() < tolerance)
}

/// A stall that a takeover ended, continued as if nobody had stepped in: episode `episode`'s
/// steps up to its pre-intervention window's end, then `steps` more in which the robot stays
/// where it stalled, every one labelled pre-intervention ([`stalls_continued`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ContinuedStall {
    /// The episode the stall was cut from.
    pub episode: usize,
    /// The real steps the continuation follows: the continued steps start here.
    pub start: usize,
    pub data: Episode,
}

/// The stalls of `episodes` continued `steps` past their takeovers ([`ContinuedStall`]).
///
/// The supervisor's no-progress rule ends every stall of its training episodes after 60 steps,
/// so a failure head learns stalls of that length only. Deployed under a monitor, with nobody
/// watching, a stall goes on for hundreds of steps, and every change over the head's longest lag
/// reads 0, a view no training step had: on `bench-sim`'s robosuite runs the tree heads scored
/// failure 0 on every step of such stalls (README, "A stall that outlasts the labels"). A state
/// the supervisor judged a failure after 60 still steps is one after 61 too, so each window whose
/// [`PRE_INTERVENTION_LEN`] robot steps all lie within `tolerance` of its first step's
/// observation on every value (the robot stalled through it; a NaN is not still) is continued:
/// the window's own steps, observations and actions, played back and forth (last, second last,
/// ..., first, second, ...), so the continuation keeps the stall's own jitter, labelled
/// pre-intervention, as robot steps. Windows cut short by an earlier takeover or the episode's
/// start are left out.
///
/// Cost: one pass over each episode's classes and `O(obs_dim)` per window step compared, then a
/// copy of each continued episode's steps.
pub fn stalls_continued(
    data: &Dataset,
    episodes: &[usize],
    tolerance: f32,
    steps: usize,
) -> Vec<ContinuedStall> {
    let (d, a) = (data.obs_dim(), data.action_dim);
    let mut out = Vec::new();
    for &e in episodes {
        let Some(ep) = data.episodes.get(e) else { continue };
        let pre = |t: usize| {
            ep.classes[t] == StepClass::PreIntervention && ep.action_modes[t] == action_mode::ROBOT
        };
        let mut t = 0;
        while t < ep.len() {
            if !pre(t) {
                t += 1;
                continue;
            }
            let first = t;
            while t < ep.len() && pre(t) {
                t += 1;
            }
            let window = first..t;
            let anchor = &ep.obs[first * d..(first + 1) * d];
            let still = window.clone().all(|s| within(&ep.obs[s * d..(s + 1) * d], anchor, tolerance));
            if window.len() < PRE_INTERVENTION_LEN || !still {
                continue;
            }
            let mut c = Episode { name: format!("{}_stall{first}", ep.name), ..Episode::default() };
            c.obs.extend_from_slice(&ep.obs[..t * d]);
            c.actions.extend_from_slice(&ep.actions[..t * a]);
            c.action_modes.extend_from_slice(&ep.action_modes[..t]);
            c.classes.extend_from_slice(&ep.classes[..t]);
            // A data set without rewards (0 where missing) still gets one per step.
            c.rewards.extend((0..t).map(|s| ep.rewards.get(s).copied().unwrap_or(0.0)));
            let w = window.len();
            for j in 0..steps {
                // Back and forth over the window: t - 2, ..., first, first + 1, ..., t - 1, t - 2, ...
                let k = (j + 1) % (2 * (w - 1));
                let s = if k < w { t - 1 - k } else { first + k - (w - 1) };
                c.push(&ep.obs[s * d..(s + 1) * d], &ep.actions[s * a..(s + 1) * a], action_mode::ROBOT, 0.0);
                c.classes.push(StepClass::PreIntervention);
            }
            out.push(ContinuedStall { episode: e, start: t, data: c });
        }
    }
    out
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

    /// 45 steps: the robot moves over steps 0..=9, then sits at 1.0 (within 0.004) until the
    /// takeover at 40 (window 25..=39); the observations and the action modes.
    fn stall_then_takeover() -> (Vec<f32>, Vec<i8>) {
        let mut obs: Vec<f32> = (0..10).map(|t| t as f32 * 0.1).collect();
        obs.extend((10..45).map(|t| 1.0 + 0.004 * ((t % 3) as f32 - 1.0)));
        let mut modes = vec![R; 45];
        modes[40..].fill(H);
        (obs, modes)
    }

    #[test]
    fn a_stall_before_a_takeover_is_marked_back_to_where_the_robot_moved() {
        let (obs, modes) = stall_then_takeover();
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

    #[test]
    fn a_still_window_is_continued_back_and_forth_and_a_moving_one_is_not() {
        // Episode 0: a stall through the window before a takeover (`stall_then_takeover`).
        // Episode 1: the same takeover, but the robot drifts 0.003 a step through its window.
        // Episode 2: a window cut to 5 steps by the episode's start.
        let (obs, modes) = stall_then_takeover();
        let mut data = still_episode(&obs, &modes);
        data.episodes[0].actions = (0..45).map(|t| t as f32).collect();
        let drift: Vec<f32> = (0..45).map(|t| t as f32 * 0.003).collect();
        data.episodes.push(still_episode(&drift, &modes).episodes.remove(0));
        let mut short = vec![R; 10];
        short[5..].fill(H);
        data.episodes.push(still_episode(&[0.5; 10], &short).episodes.remove(0));
        let c = stalls_continued(&data, &[0, 1, 2], 0.01, 40);
        assert_eq!(c.len(), 1);
        let (ep, src) = (&c[0].data, &data.episodes[0]);
        assert_eq!((c[0].episode, c[0].start, ep.len()), (0, 40, 80));
        // The real steps up to the window's end, as they were.
        assert_eq!(ep.obs[..40], src.obs[..40]);
        assert_eq!(ep.classes[..40], src.classes[..40]);
        // Then the window's steps back (38 ... 25), forth (26 ... 39), and back again (38 ... 27).
        let played: Vec<usize> = ep.actions[40..].iter().map(|&x| x as usize).collect();
        let want: Vec<usize> = (25..=38).rev().chain(26..=39).chain((27..=38).rev()).collect();
        assert_eq!(played, want);
        assert!(ep.obs[40..].iter().zip(&played).all(|(&o, &s)| o == src.obs[s]));
        assert!(ep.classes[40..].iter().all(|&x| x == P));
        assert!(ep.action_modes[40..].iter().all(|&m| m == R));
        // A tighter tolerance than the stall's jitter continues nothing; nor does a NaN.
        assert!(stalls_continued(&data, &[0], 0.003, 40).is_empty());
        data.episodes[0].obs[30] = f32::NAN;
        assert!(stalls_continued(&data, &[0], 0.01, 40).is_empty());
    }
}
