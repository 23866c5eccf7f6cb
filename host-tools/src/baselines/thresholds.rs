//! Thresholds from training data: one rule for every method, and the monitor's failure
//! threshold (beta) and K-of-P gate.
//!
//! **The rule.** A method alarms on a step when its score exceeds its threshold. The threshold is
//! set so that the method alarms on at most a fraction `rate` of the *nominal* steps of the
//! validation episodes (episodes of the training file that no method trained on): robot steps
//! the supervisor labelled normal (`action_modes` 0, class 0; neither pre-intervention nor
//! human). This is a stated false-alarm rate, the way the OOD threshold alpha is set on held-out
//! demonstrations. A method with two tests (ThriftyDAgger, PATO, the monitor) splits the rate
//! between them: each share of [`FIRST_TEST_SHARES`] is tried for its first test, the second
//! gets the rest, and the split whose alarms have the highest pooled IOU on the validation
//! episodes is kept (ties: the earlier share, so half and half when nothing tells them apart).
//! A test given none of the rate is not switched off: its threshold is the highest score of any
//! nominal validation step, so it still alarms on a step beyond every nominal one. The monitor's
//! OOD test reads the training episodes' nominal steps too (`calibrate::ood_guard`): at a share
//! of 0 it alarms only on a state farther from the demonstrations than any the supervisor let
//! the robot through in the training or the validation episodes. A test that alarms on nominal
//! steps without finding failures would otherwise spend a share of the budget: on the Nut
//! Assembly development data the monitor's OOD test took half and scored IOU 0.04-0.05, and with
//! a tenth it still cost the monitor 0.10 of test IOU (README, "The OOD test's share").
//! No test episode and no test label is ever read here.
//!
//! **The monitor's gate.** The failure score is the fraction of imagined futures the classifier
//! calls class 1 (with the tree head, whose trees' logit is above 0); a tick is a failure tick
//! when the score is at least beta, and the monitor asks
//! for help when K of the last P scored ticks were failure ticks (the core's `Gate`, replayed
//! here on recorded scores: the scores do not depend on beta, K or P, so the replay is exact).
//! For each candidate (K, P) of [`GATE_CANDIDATES`], beta is the lowest score level whose gated
//! alarms stay within `rate` of the nominal validation steps (1, the highest a score reaches,
//! when none does); of the candidates within the rate, the one with the highest pooled IOU on
//! the validation episodes is kept (ties: the earlier candidate); when none is within the rate,
//! the one with the lowest nominal alarm rate. A tree head keeps the paper's beta and searches
//! its failure logit's offset the same way instead (`calibrate`, `Passes::tree_pick`).

use foresight_core::monitor::Gate;
use serde::Serialize;

use crate::data::{Episode, StepClass, action_mode};
use crate::metrics::ShadowReport;

/// The rule's default false-alarm rate on nominal validation steps (`compare --rate`, and the
/// rounds' calibrated monitor).
pub const RULE_RATE: f64 = 0.05;

/// A score per step of every episode; NaN where the method gives none (it never alarms there).
pub type Scores = Vec<Vec<f32>>;

/// Whether step `t` is a nominal step: the robot acting, labelled normal.
pub fn is_nominal(ep: &Episode, t: usize) -> bool {
    ep.action_modes[t] == action_mode::ROBOT && ep.classes[t] == StepClass::Normal
}

/// The scores of the nominal steps (finite ones only).
pub fn nominal_scores(episodes: &[&Episode], scores: &Scores) -> Vec<f32> {
    episodes
        .iter()
        .zip(scores)
        .flat_map(|(ep, s)| (0..ep.len()).filter(|&t| is_nominal(ep, t) && s[t].is_finite()).map(|t| s[t]))
        .collect()
}

/// The smallest threshold `v` among the scores such that at most `floor(rate * n)` of the `n`
/// scores exceed it (`+inf` without scores): alarms are `score > v`.
pub fn threshold_at_rate(scores: &[f32], rate: f64) -> f32 {
    let mut s: Vec<f32> = scores.iter().copied().filter(|v| v.is_finite()).collect();
    if s.is_empty() {
        return f32::INFINITY;
    }
    s.sort_by(f32::total_cmp);
    let allowed = ((rate.clamp(0.0, 1.0) * s.len() as f64).floor() as usize).min(s.len() - 1);
    s[s.len() - 1 - allowed]
}

/// Alarm flags `score > threshold` (NaN never alarms).
pub fn flags_above(scores: &Scores, threshold: f32) -> Vec<Vec<bool>> {
    scores.iter().map(|s| s.iter().map(|v| *v > threshold).collect()).collect()
}

/// Element-wise OR of several flag sets over the same steps.
pub fn any(sets: &[Vec<Vec<bool>>]) -> Vec<Vec<bool>> {
    let mut out = sets[0].clone();
    for set in &sets[1..] {
        for (o, s) in out.iter_mut().zip(set) {
            for (a, b) in o.iter_mut().zip(s) {
                *a |= *b;
            }
        }
    }
    out
}

/// Fraction of the nominal steps that alarm.
pub fn nominal_alarm_rate(episodes: &[&Episode], flags: &[Vec<bool>]) -> f64 {
    let (mut alarms, mut n) = (0usize, 0usize);
    for (ep, f) in episodes.iter().zip(flags) {
        for t in (0..ep.len()).filter(|&t| is_nominal(ep, t)) {
            n += 1;
            alarms += usize::from(f[t]);
        }
    }
    if n == 0 { 0.0 } else { alarms as f64 / n as f64 }
}

/// Fraction of all steps that alarm.
pub fn alarm_rate(flags: &[Vec<bool>]) -> f64 {
    let n: usize = flags.iter().map(Vec::len).sum();
    let a: usize = flags.iter().flatten().filter(|x| **x).count();
    if n == 0 { 0.0 } else { a as f64 / n as f64 }
}

/// The shares of the rate a two-test method's first test is given in turn ([the rule](self));
/// the second test gets the rest. At 0 or 1 one test alarms only above every nominal
/// validation score.
pub const FIRST_TEST_SHARES: [f64; 7] = [0.5, 0.25, 0.1, 0.75, 0.9, 0.0, 1.0];

/// Pooled IOU of `flags` on the validation episodes (`None` without an alarm or a
/// pre-intervention step).
pub fn val_iou(val: &[&Episode], flags: &[Vec<bool>]) -> Option<f64> {
    ShadowReport::of_episodes(val.iter().copied().zip(flags.iter().map(Vec::as_slice))).iou_pooled
}

/// A method's thresholds by [the rule](self), with the share of the rate its first test got.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibrated {
    pub thresholds: Vec<f32>,
    pub first_share: f64,
}

/// Thresholds of a method's tests by [the rule](self): one test gets the whole rate of the
/// nominal validation steps; two split it, the split chosen by validation IOU; more share it
/// equally.
pub fn calibrate(val: &[&Episode], channels: &[Scores], rate: f64) -> Calibrated {
    let at = |shares: &[f64]| -> Vec<f32> {
        channels
            .iter()
            .zip(shares)
            .map(|(c, s)| threshold_at_rate(&nominal_scores(val, c), s * rate))
            .collect()
    };
    if channels.len() != 2 {
        let share = 1.0 / channels.len().max(1) as f64;
        return Calibrated { thresholds: at(&vec![share; channels.len()]), first_share: share };
    }
    let split = |s: f64| {
        let thresholds = at(&[s, 1.0 - s]);
        (
            val_iou(val, &alarms(channels, &thresholds)).unwrap_or(0.0),
            Calibrated { thresholds, first_share: s },
        )
    };
    let first = split(FIRST_TEST_SHARES[0]);
    FIRST_TEST_SHARES[1..].iter().map(|&s| split(s)).fold(first, |b, c| if c.0 > b.0 { c } else { b }).1
}

/// The flags of a method's tests at the given thresholds (OR over the tests).
pub fn alarms(channels: &[Scores], thresholds: &[f32]) -> Vec<Vec<bool>> {
    let sets: Vec<Vec<Vec<bool>>> =
        channels.iter().zip(thresholds).map(|(c, t)| flags_above(c, *t)).collect();
    any(&sets)
}

/// The alarms of a method whose tests all alarm on the same fraction `share` of the given steps'
/// scores (not of the nominal ones): used to compare methods at one alarm rate.
fn alarms_at_share(channels: &[Scores], share: f64) -> Vec<Vec<bool>> {
    let thresholds: Vec<f32> = channels
        .iter()
        .map(|c| threshold_at_rate(&c.iter().flatten().copied().collect::<Vec<f32>>(), share))
        .collect();
    alarms(channels, &thresholds)
}

/// The alarms of a method at (as close as its scores allow, from below) an overall alarm rate
/// `target` on these episodes: its tests share one rate, found by bisection. Label-free: the
/// comparison "at equal alarm rate" reads only the method's own scores.
pub fn alarms_at_rate(channels: &[Scores], target: f64) -> Vec<Vec<bool>> {
    let (mut lo, mut hi) = (0.0f64, target.clamp(0.0, 1.0));
    let mut best = alarms_at_share(channels, lo);
    for _ in 0..30 {
        let mid = 0.5 * (lo + hi);
        let f = alarms_at_share(channels, mid);
        if alarm_rate(&f) <= target {
            lo = mid;
            best = f;
        } else {
            hi = mid;
        }
    }
    let top = alarms_at_share(channels, hi);
    if alarm_rate(&top) <= target { top } else { best }
}

/// The (K, P) gates tried: a single tick, growing windows through the paper's 5 of 10, and two
/// stricter ones.
pub const GATE_CANDIDATES: [(u16, u16); 7] = [(1, 1), (2, 3), (3, 5), (5, 10), (7, 10), (10, 10), (16, 20)];

/// How much the failure class's logit is lowered in the exported classifier head, in logit
/// units, tried by the calibration (`QuantModel::lower_class_logit`). The failure score counts
/// futures whose argmax is the failure class, and they mostly agree (the window's first `W - C`
/// pairs are real), so the score sits at 0 or 1 on most ticks and beta alone has little to
/// choose from: on the Nut Assembly development data even beta = 1 with the strictest gate
/// alarmed on 9.5-32 % of the nominal validation steps. Lowering the logit makes a future vote
/// failure only when the classifier is surer, a knob with resolution below beta = 1; it is exact
/// in int8 (another bias) and needs no format change. For the BiLSTM classifier the calibration
/// tries them in turn and keeps the smallest at which some gate meets the rule; a tree head's
/// offset is found to the Q16 step instead (`calibrate`).
pub const FAILURE_LOGIT_OFFSETS: [f32; 12] = [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0, 4.0];

/// `failure logit -0.25` for an offset that lowers the failure logit by 0.25, `failure logit
/// +0.5` for one that raises it (a tree head's offset may be negative), with the shortest
/// decimal that reads back as the same `f32`; `failure logit 0` for none.
pub fn logit_offset_text(offset: f32) -> String {
    if offset == 0.0 {
        return "failure logit 0".into();
    }
    let sign = if offset < 0.0 { '+' } else { '-' };
    format!("failure logit {sign}{}", offset.abs())
}

/// The betas the gate's calibration tries for vote-fraction `scores`, ascending: every level
/// strictly between 0 and 1 a score takes, then 1 (every future a failure; the last when none
/// keeps the rate).
fn beta_levels(scores: &[Vec<Option<f32>>]) -> Vec<f32> {
    let mut levels: Vec<f32> =
        scores.iter().flatten().flatten().copied().filter(|v| *v > 0.0 && *v < 1.0).collect();
    levels.sort_by(f32::total_cmp);
    levels.dedup();
    levels.push(1.0);
    levels
}

/// One calibrated gate.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct GateChoice {
    /// The failure logit's offset the scores were recorded with: one of
    /// [`FAILURE_LOGIT_OFFSETS`] for the BiLSTM classifier, any Q16 step for a tree head
    /// (negative: the logit raised).
    pub logit_offset: f32,
    pub beta: f32,
    pub k: u16,
    pub p: u16,
    /// Gated alarms on the nominal validation steps.
    pub nominal_rate: f64,
    /// Pooled IOU of the gated alarms on the validation episodes.
    pub val_iou: Option<f64>,
}

impl GateChoice {
    /// The gate (K, P) at `beta` and `logit_offset` whose alarms on the validation episodes are
    /// `flags`: their nominal rate and pooled IOU.
    pub fn judged(
        val: &[&Episode],
        flags: &[Vec<bool>],
        logit_offset: f32,
        beta: f32,
        k: u16,
        p: u16,
    ) -> Self {
        let (nominal_rate, val_iou) = (nominal_alarm_rate(val, flags), val_iou(val, flags));
        GateChoice { logit_offset, beta, k, p, nominal_rate, val_iou }
    }

    /// The candidate every other fails to [beat](Self::beats) (ties: the earlier); `candidates`
    /// is not empty.
    pub fn best(candidates: &[GateChoice], rate: f64) -> GateChoice {
        candidates[1..].iter().copied().fold(candidates[0], |b, c| if c.beats(&b, rate) { c } else { b })
    }

    /// `failure logit -0.25, beta 0.600, K 5 of P 10`, then the nominal rate and validation IOU.
    pub fn describe(&self) -> String {
        format!(
            "{}, beta {:.3}, K {} of P {}: nominal alarms {:.1} %, val IOU {}",
            logit_offset_text(self.logit_offset),
            self.beta,
            self.k,
            self.p,
            100.0 * self.nominal_rate,
            self.val_iou.map_or("-".into(), |v| format!("{v:.3}"))
        )
    }

    /// The selection rule between two calibrated gates: one within `rate` beats one that is not;
    /// two within it compete on validation IOU; two outside it on the lower nominal rate. Ties
    /// keep `other` (the earlier candidate).
    pub fn beats(&self, other: &GateChoice, rate: f64) -> bool {
        match (self.nominal_rate <= rate, other.nominal_rate <= rate) {
            (true, false) => true,
            (false, true) => false,
            (true, true) => self.val_iou.unwrap_or(0.0) > other.val_iou.unwrap_or(0.0),
            (false, false) => self.nominal_rate < other.nominal_rate,
        }
    }
}

/// Gated failure alarms for recorded per-tick failure scores (`None`: not scored, the gate
/// does not move), as the core computes them.
pub fn gated_flags(failure_scores: &[Vec<Option<f32>>], beta: f32, k: u16, p: u16) -> Vec<Vec<bool>> {
    failure_scores
        .iter()
        .map(|ep| {
            let mut gate = Gate::new(usize::from(k), usize::from(p));
            ep.iter()
                .map(|s| match s {
                    Some(v) => {
                        gate.push(*v >= beta);
                        gate.gated()
                    }
                    None => false,
                })
                .collect()
        })
        .collect()
}

/// Calibrates beta and K-of-P on validation episodes by [the rule](self), judging the gated
/// alarms OR-ed with `base` (the monitor's OOD alarms, so that the verdict it deploys keeps the
/// rate; `None`: the gate alone). The gated rate never rises with beta, so the lowest beta
/// within the rate is found by bisection over the score levels. Returns the choice and every
/// candidate.
pub fn calibrate_gate(
    val: &[&Episode],
    failure_scores: &[Vec<Option<f32>>],
    base: Option<&[Vec<bool>]>,
    rate: f64,
) -> (GateChoice, Vec<GateChoice>) {
    let levels = beta_levels(failure_scores);
    let top = levels[levels.len() - 1];
    let candidates: Vec<GateChoice> = GATE_CANDIDATES
        .iter()
        .map(|&(k, p)| {
            // The rate falls as beta rises: the first level within the rate is the lowest; when
            // even the top level exceeds it, the top level.
            let flags_of = |b: f32| with_base(base, gated_flags(failure_scores, b, k, p));
            let first = levels.partition_point(|&b| nominal_alarm_rate(val, &flags_of(b)) > rate);
            let beta = levels.get(first).copied().unwrap_or(top);
            GateChoice::judged(val, &flags_of(beta), 0.0, beta, k, p)
        })
        .collect();
    (GateChoice::best(&candidates, rate), candidates)
}

/// `gated` OR-ed with `base` (e.g. the monitor's OOD alarms), or `gated` alone without one.
pub fn with_base(base: Option<&[Vec<bool>]>, gated: Vec<Vec<bool>>) -> Vec<Vec<bool>> {
    match base {
        Some(b) => any(&[b.to_vec(), gated]),
        None => gated,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels;

    fn episode(modes: Vec<i8>) -> Episode {
        let classes = labels::classes_from_action_modes(&modes);
        Episode { name: "e".into(), action_modes: modes, classes, ..Default::default() }
    }

    #[test]
    fn a_logit_offset_reads_as_the_way_it_moves_the_logit() {
        assert_eq!(logit_offset_text(0.25), "failure logit -0.25");
        assert_eq!(logit_offset_text(-0.5), "failure logit +0.5");
        assert_eq!(logit_offset_text(0.0), "failure logit 0");
        assert_eq!(logit_offset_text(-0.0), "failure logit 0");
    }

    #[test]
    fn a_classifier_that_always_says_failure_gets_the_strictest_gate() {
        let ep = episode(vec![action_mode::ROBOT; 40]);
        let scores: Vec<Option<f32>> = (0..40).map(|t| (t >= 3).then_some(1.0)).collect();
        let (choice, all) = calibrate_gate(&[&ep], &[scores.clone()], None, 0.05);
        // No beta keeps the rate: every candidate takes beta = 1, the fewest alarms win.
        assert!(all.iter().all(|c| c.beta == 1.0 && c.nominal_rate > 0.05));
        assert_eq!((choice.k, choice.p), (16, 20));
        // Base alarms count in the rate: every candidate alarms at least as often with them.
        let base = vec![(0..40).map(|t| t % 10 == 0).collect::<Vec<bool>>()];
        let (_, with) = calibrate_gate(&[&ep], &[scores], Some(&base), 0.05);
        assert!(with.iter().zip(&all).all(|(w, a)| w.nominal_rate >= a.nominal_rate));
    }

    #[test]
    fn beta_is_the_lowest_level_within_the_rate_and_1_when_none_keeps_it() {
        // 110 robot steps, then 5 human ones: steps 95 .. 109 are pre-intervention, 0 .. 94
        // nominal. Scores 0.000 .. 0.495 for steps 0 .. 99, then 0.50 .. 0.92.
        let mut modes = vec![action_mode::ROBOT; 110];
        modes.extend([action_mode::HUMAN; 5]);
        let ep = episode(modes);
        let score = |t: usize| if t < 100 { 0.005 * t as f32 } else { 0.5 + 0.03 * (t - 100) as f32 };
        let scores: Vec<Option<f32>> = (0..115).map(|t| Some(score(t))).collect();
        assert_eq!((0..115).filter(|&t| is_nominal(&ep, t)).count(), 95);
        let (choice, all) = calibrate_gate(&[&ep], std::slice::from_ref(&scores), None, 0.05);
        for c in &all {
            assert!(c.nominal_rate <= 0.05, "{c:?}");
            // The lowest level within the rate: the level below it alarms on more nominal steps.
            let lower =
                scores.iter().flatten().copied().filter(|&v| v > 0.0 && v < c.beta).fold(0.0, f32::max);
            let flags = gated_flags(std::slice::from_ref(&scores), lower, c.k, c.p);
            assert!(lower == 0.0 || nominal_alarm_rate(&[&ep], &flags) > 0.05, "{c:?} at {lower}");
        }
        // The single tick gate alarms on 4 of the 95 nominal steps at most: beta is step 91's.
        assert_eq!(all[0].beta, score(91), "{:?}", all[0]);
        assert!(choice.val_iou.unwrap() > 0.5, "{choice:?}");
        // No level keeps a rate of 0 with the base alarming: beta 1.
        let base = vec![(0..115).map(|t| t == 0).collect::<Vec<bool>>()];
        let (_, none) = calibrate_gate(&[&ep], &[scores], Some(&base), 0.0);
        assert!(none.iter().all(|c| c.beta == 1.0), "{none:?}");
    }

    #[test]
    fn the_gate_takes_what_the_base_alarms_leave() {
        // 100 nominal robot steps; every future fails on 4 of them; the base alarms on 3 others.
        let ep = episode(vec![action_mode::ROBOT; 100]);
        let scores = vec![(0..100).map(|t| Some(if (90..94).contains(&t) { 1.0 } else { 0.0 })).collect()];
        let base = vec![(0..100).map(|t| t < 3).collect::<Vec<bool>>()];
        let verdict_rate = |g: &GateChoice| {
            let gated = gated_flags(&scores, g.beta, g.k, g.p);
            nominal_alarm_rate(&[&ep], &any(&[base.clone(), gated]))
        };
        // Calibrated alone, the gate keeps 5 % by itself, and the verdict with the base does not.
        let (alone, _) = calibrate_gate(&[&ep], &scores, None, 0.05);
        assert!(alone.nominal_rate <= 0.05);
        assert!(verdict_rate(&alone) > 0.05);
        // Calibrated with the base counted, the verdict keeps it.
        let (joint, _) = calibrate_gate(&[&ep], &scores, Some(&base), 0.05);
        assert!(joint.nominal_rate <= 0.05 && verdict_rate(&joint) <= 0.05);
    }

    #[test]
    fn the_threshold_keeps_the_stated_rate() {
        let s: Vec<f32> = (0..100).map(|i| i as f32).collect();
        let t = threshold_at_rate(&s, 0.05);
        assert_eq!(s.iter().filter(|v| **v > t).count(), 5);
        assert_eq!(threshold_at_rate(&s, 0.0), 99.0);
        assert_eq!(threshold_at_rate(&[], 0.1), f32::INFINITY);
        // NaN scores are not steps of the rate.
        assert_eq!(threshold_at_rate(&[f32::NAN, 1.0, 2.0], 0.5), 1.0);
    }

    /// 200 robot steps, then human control: steps 185..200 are pre-intervention.
    fn one_takeover() -> Episode {
        let mut modes = vec![action_mode::ROBOT; 200];
        modes.extend([action_mode::HUMAN; 20]);
        episode(modes)
    }

    /// One channel's scores over [`one_takeover`]'s 220 steps.
    fn over_steps(score: impl Fn(usize) -> f32) -> Scores {
        vec![(0..220).map(score).collect()]
    }

    #[test]
    fn a_test_that_only_costs_gets_none_of_the_rate_and_alarms_only_beyond_every_nominal_score() {
        let ep = one_takeover();
        // Noise, distinct on every nominal step; the useful test is 0 on nominal steps but one in
        // forty (1 there) and 50 before the intervention: more rate buys it no alarm.
        let noise = over_steps(|t| ((t * 37) % 211) as f32);
        let useful =
            over_steps(|t| if (185..200).contains(&t) { 50.0 } else { f32::from(u8::from(t % 40 == 0)) });
        let c = calibrate(&[&ep], &[noise.clone(), useful.clone()], 0.1);
        assert_eq!(c.first_share, 0.0, "{c:?}");
        // The noise keeps a threshold, its highest nominal score: it never alarms here.
        let top = nominal_scores(&[&ep], &noise).into_iter().fold(f32::MIN, f32::max);
        assert_eq!(c.thresholds[0], top);
        let f = alarms(&[noise.clone(), useful.clone()], &c.thresholds);
        assert_eq!(f, alarms(&[useful.clone()], &c.thresholds[1..]));
        // Swapped, the useful test (now first) gets the whole rate.
        assert_eq!(calibrate(&[&ep], &[useful, noise], 0.1).first_share, 1.0);
    }

    #[test]
    fn a_two_test_method_gives_the_rate_to_the_test_that_finds_failures() {
        let ep = one_takeover();
        // The first test's score is noise; the second rises before the intervention, with
        // nominal steps scattered above and below its pre-intervention level.
        let noise: Scores = vec![(0..220).map(|t| ((t * 37) % 101) as f32).collect()];
        let useful: Scores = vec![
            (0..220)
                .map(|t| {
                    if (185..200).contains(&t) {
                        50.0 + (t % 5) as f32
                    } else {
                        ((t * 13) % 97) as f32 - 40.0
                    }
                })
                .collect(),
        ];
        let c = calibrate(&[&ep], &[noise.clone(), useful.clone()], 0.1);
        assert_eq!(c.first_share, 0.1, "{c:?}");
        let f = alarms(&[noise.clone(), useful.clone()], &c.thresholds);
        assert!(nominal_alarm_rate(&[&ep], &f) <= 0.1);
        // With the tests swapped, the useful one (now first) gets nine tenths.
        assert_eq!(calibrate(&[&ep], &[useful.clone(), noise.clone()], 0.1).first_share, 0.9);
        // Tests that never alarm before an intervention: nothing tells the splits apart (IOU 0
        // for all) and half and half stays.
        let blind: Scores =
            vec![(0..220).map(|t| if t >= 185 { -100.0 } else { ((t * 37) % 101) as f32 }).collect()];
        assert_eq!(calibrate(&[&ep], &[blind.clone(), blind], 0.1).first_share, 0.5);
        // One test gets the whole rate.
        let one = calibrate(&[&ep], &[useful.clone()], 0.1);
        assert_eq!(one.first_share, 1.0);
        assert_eq!(one.thresholds, vec![threshold_at_rate(&nominal_scores(&[&ep], &useful), 0.1)]);
    }

    #[test]
    fn equal_rate_alarms_do_not_exceed_the_target() {
        let a: Scores = vec![(0..200).map(|i| (i % 37) as f32).collect()];
        let b: Scores = vec![(0..200).map(|i| ((i * 7) % 53) as f32).collect()];
        let f = alarms_at_rate(&[a, b], 0.1);
        let r = alarm_rate(&f);
        assert!(r <= 0.1 && r > 0.05, "{r}");
    }

    #[test]
    fn the_gate_is_calibrated_on_nominal_steps_and_matches_the_core() {
        // 60 robot steps, then human control: steps 45..60 are pre-intervention.
        let mut modes = vec![action_mode::ROBOT; 60];
        modes.extend([action_mode::HUMAN; 10]);
        let ep = episode(modes);
        // The failure score rises before the intervention, with noise on nominal steps.
        let scores: Vec<Option<f32>> = (0..70)
            .map(|t| {
                (t >= 3).then(|| {
                    if (42..60).contains(&t) {
                        0.8
                    } else if t % 7 == 0 {
                        0.5
                    } else {
                        0.1
                    }
                })
            })
            .collect();
        let (choice, all) = calibrate_gate(&[&ep], &[scores.clone()], None, 0.05);
        assert_eq!(all.len(), GATE_CANDIDATES.len());
        assert!(all.iter().all(|c| c.nominal_rate <= 0.05 || c.beta == 1.0));
        // The single-tick gate must rise above the 0.5 blips; a gate can keep them out at 0.5.
        assert!(all[0].beta > 0.5);
        assert!(choice.val_iou.unwrap() > 0.5, "{choice:?}");
        // The replay is the core's gate: 3 of 5 with beta 0.8 fires at the third 0.8 tick.
        let f = gated_flags(&[scores], 0.8, 3, 5);
        assert!(!f[0][43] && f[0][44]);
    }
}
