//! The monitor's thresholds by the rule ([`super::thresholds`]), from int8 passes over the
//! validation episodes: alpha, the failure logit's offset, beta and K of P.
//!
//! The monitor is a two-test method, so it splits the rate: for each share of
//! [`FIRST_TEST_SHARES`] its OOD test gets, alpha is the exporter's (from held-out
//! demonstrations), raised where needed so that the test alone alarms on at most that share of
//! the rate of nominal validation steps ([`ood_by_rule`]). At a share of 0 the test is a guard:
//! alpha is above every nominal step's score of the training and the validation episodes
//! ([`ood_guard`]), so it alarms only on a state farther from the demonstrations than any the
//! supervisor let the robot through. Then the gate is calibrated for the verdict the monitor
//! deploys (OOD or gated failure), which must keep the whole rate, and the share whose verdict
//! has the best validation IOU is kept, as for every two-test method.
//!
//! - **A tree head** ([`Passes::tree_pick`]): the failure logit's offset is the failure test's
//!   threshold. For each (K, P) candidate at beta [`TREE_BETA`], it is the smallest offset, to
//!   the Q16 step, at which the gated alarms keep the rate, as every method's threshold is set;
//!   of the candidates, the best validation IOU. One pass of the core gives every offset's votes
//!   exactly ([`Passes`]).
//! - **The BiLSTM classifier** ([`pick`]): for each offset of [`FAILURE_LOGIT_OFFSETS`]
//!   in turn, the failure logit is lowered in a copy of the bundle and the validation episodes
//!   are shadowed (once per offset, for every share); beta and K of P are calibrated there
//!   ([`thresholds::calibrate_gate`]), and each share keeps the smallest offset at which its
//!   gate meets the rate (when none does, the lowest rate). Not the best validation IOU over
//!   offsets: with 15 validation episodes that choice overfits them (on the Nut Assembly
//!   development data it raised the validation IOU from 0.192 to 0.224 and lowered the test
//!   IOU).
//!
//! The failure test alone, a one-test ablation like the window classifier, is calibrated the
//! same way with the whole rate to itself.

use anyhow::{Context, Result, bail};
use foresight_core::format::{FAILURE_CLASS, MAX_TREE_VALUE};
use foresight_core::monitor::Monitor;
use foresight_export::quantize::QuantModel;

use super::thresholds::{
    self, FAILURE_LOGIT_OFFSETS, FIRST_TEST_SHARES, GATE_CANDIDATES, GateChoice, Scores,
};
use crate::data::{Dataset, Episode};
use crate::shadow::{self, EpisodeVerdicts, StepVerdict};
use crate::tree_head;

/// A tree head's beta: the paper's (`SPEC.md`, Table I), kept. Its futures mostly agree, so its
/// vote fraction has little between 0 and 1 for beta to choose from (on the Nut Assembly
/// development data every beta from 0.1 to 1, each at its own offset within the rate, gave the
/// same validation alarm rate and IOU to three decimals, `examples/tree_logit_probe.rs`), and the
/// failure logit's offset, found to the Q16 step, is its threshold.
pub(super) const TREE_BETA: f32 = 0.6;

/// One calibrated gate with the candidates it was chosen from.
#[derive(Clone, Debug)]
pub(super) struct Pick {
    pub gate: GateChoice,
    /// Every (K, P) candidate: at the gate's offset (the BiLSTM classifier), or each at its own
    /// (a tree head).
    pub candidates: Vec<GateChoice>,
}

/// The monitor's thresholds.
#[derive(Clone, Debug)]
pub(super) struct MonitorCalibration {
    pub alpha: f32,
    /// The share of the rate the OOD test was given ([`FIRST_TEST_SHARES`]).
    pub ood_share: f64,
    /// The training episodes' highest nominal OOD score ([`ood_guard`]).
    pub guard: Option<f32>,
    /// The OOD alarms on the validation episodes at `alpha`.
    pub val_ood: Vec<Vec<bool>>,
    /// The gate of the verdict the monitor deploys.
    pub verdict: Pick,
    /// The validation episodes shadowed at the verdict's offset.
    pub val_verdicts: Vec<EpisodeVerdicts>,
    /// The gate of the failure test alone.
    pub failure_alone: Pick,
}

/// Per-tick failure scores of shadowed episodes.
pub(super) fn failure_scores(v: &[EpisodeVerdicts]) -> Vec<Vec<Option<f32>>> {
    v.iter().map(|e| e.steps.iter().map(|s| s.failure_score).collect()).collect()
}

/// The OOD test's guard, for a share of 0 of the rate: the highest OOD score `q`'s core gives a
/// nominal step ([`thresholds::is_nominal`]) of `train` (the training episodes), `None` without
/// one. The validation episodes alone are too few for a maximum to hold: a new episode's highest
/// nominal score passes the highest of `n` episodes' with odds 1 in `n + 1`, and the Nut Assembly
/// development files have 9 validation episodes with robot steps against 51 training ones
/// (README, "The OOD test as a guard"). The score does not depend on the failure head, so one
/// pass serves every head of a model. Only episodes with a nominal step are run
/// (demonstrations have none). With `progress`, says what it found.
pub(super) fn ood_guard(q: &QuantModel, train: &Dataset, progress: bool) -> Result<Option<f32>> {
    let with_nominal: Vec<usize> = (0..train.episodes.len())
        .filter(|&e| {
            let ep = &train.episodes[e];
            (0..ep.len()).any(|t| thresholds::is_nominal(ep, t))
        })
        .collect();
    let run = super::subset(train, &with_nominal);
    let nominal = if run.episodes.is_empty() {
        Vec::new()
    } else {
        let verdicts = shadow::run_int8(&q.to_bundle()?, &run)?;
        let eps: Vec<&Episode> = run.episodes.iter().collect();
        thresholds::nominal_scores(&eps, &ood_scores(&verdicts))
    };
    let guard = nominal.iter().copied().reduce(f32::max);
    if progress {
        match guard {
            Some(g) => eprintln!(
                "  OOD guard: {g:.4}, the highest OOD score of {} nominal steps of {} training episodes",
                nominal.len(),
                run.episodes.len()
            ),
            None => eprintln!("  OOD guard: none (no scored nominal robot step in the training episodes)"),
        }
    }
    Ok(guard)
}

/// Per-tick OOD scores of shadowed episodes, NaN where the tick was not scored.
fn ood_scores(verdicts: &[EpisodeVerdicts]) -> Scores {
    verdicts.iter().map(|e| e.steps.iter().map(|s| s.ood_score.unwrap_or(f32::NAN)).collect()).collect()
}

/// The monitor's OOD test under the rule, as a two-test method's: alpha is `alpha0` (the
/// exporter's, from held-out demonstrations, or at a share of 0 the higher of it and
/// [`ood_guard`]), raised where needed so that the test alone alarms
/// on at most `rate` of the nominal validation steps. Without a scored nominal step there is
/// nothing to raise it on and `alpha0` stays (an infinite alpha would make the bundle invalid).
/// Returns alpha and the validation alarms it gives (`ood_score > alpha`, as the core decides).
pub(super) fn ood_by_rule(
    val: &[&Episode],
    verdicts: &[EpisodeVerdicts],
    alpha0: f32,
    rate: f64,
) -> (f32, Vec<Vec<bool>>) {
    let scores = ood_scores(verdicts);
    let at_rate = thresholds::threshold_at_rate(&thresholds::nominal_scores(val, &scores), rate);
    let alpha = if at_rate.is_finite() { alpha0.max(at_rate) } else { alpha0 };
    (alpha, thresholds::flags_above(&scores, alpha))
}

/// `q` with its failure logit lowered by `offset`, as bundle bytes.
pub(super) fn bundle_at(q: &QuantModel, offset: f32) -> Result<Vec<u8>> {
    let mut q = q.clone();
    q.lower_class_logit(FAILURE_CLASS, offset).context("the classifier head has no failure class")?;
    Ok(q.to_bundle()?)
}

/// `q` as calibrated: alpha, beta and K of P in the header, the failure logit moved by the
/// verdict's offset.
pub(super) fn deployed(q: &QuantModel, cal: &MonitorCalibration) -> QuantModel {
    let gate = cal.verdict.gate;
    let mut deployed = q.clone();
    deployed.lower_class_logit(FAILURE_CLASS, gate.logit_offset);
    let header = &mut deployed.header.config;
    header.ood_threshold = cal.alpha;
    header.failure_threshold = gate.beta;
    header.gate_count = gate.k;
    header.gate_window = gate.p;
    deployed
}

/// Keeps the first pick within `rate`; until there is one, the one with the lowest rate.
fn keep(best: &mut Option<Pick>, new: Pick, rate: f64) {
    let replace = match best {
        None => true,
        Some(b) => b.gate.nominal_rate > rate && new.gate.nominal_rate < b.gate.nominal_rate,
    };
    if replace {
        *best = Some(new);
    }
}

/// Per validation episode and step, a tree head's Q16 logit of every future at the bundle's
/// bias (`None` where the tick was not scored).
type TreeLogits = Vec<Vec<Option<Vec<i64>>>>;

/// The validation episodes' failure scores at each failure logit offset, and the core's
/// verdicts where it ran, each computed when first asked for.
///
/// With the BiLSTM classifier every offset is a pass of the core. A tree head's offset lowers
/// only its bias (`QuantModel::lower_class_logit`), which shifts every future's logit by the
/// same integer. So the pass at offset 0 also reads each future's logit (the core's own walk,
/// `FailureTrees::logit_q16`, over the core's tree view), and the votes and scores at any other
/// offset follow exactly as the core makes them (`logit > 0`, `votes / N` in `f32`): one pass
/// instead of one per offset tried. The scores at offset 0 are checked against that pass, and
/// the offsets the rule keeps (the verdict's and the failure test's alone), where not 0, are run
/// by the core once each and checked ([`Passes::confirmed`]).
struct Passes<'a> {
    q: &'a QuantModel,
    val: &'a Dataset,
    /// The core's verdicts at each offset it ran at, in the order it ran.
    runs: Vec<(f32, Vec<EpisodeVerdicts>)>,
    scores: Vec<Option<Vec<Vec<Option<f32>>>>>,
    logits: Option<TreeLogits>,
}

impl<'a> Passes<'a> {
    fn new(q: &'a QuantModel, val: &'a Dataset) -> Self {
        let n = FAILURE_LOGIT_OFFSETS.len();
        Self { q, val, runs: Vec::new(), scores: vec![None; n], logits: None }
    }

    fn trees(&self) -> bool {
        !self.q.failure_trees.is_empty()
    }

    /// The core's verdicts at `offset`, run once (a tree head's logits too, at offset 0).
    fn verdicts(&mut self, offset: f32) -> Result<&[EpisodeVerdicts]> {
        let i = match self.runs.iter().position(|(o, _)| *o == offset) {
            Some(i) => i,
            None => {
                let bytes = bundle_at(self.q, offset)?;
                let runs = if offset == 0.0 && self.trees() {
                    let (runs, logits) = self.with_logits(&bytes)?;
                    self.logits = Some(logits);
                    runs
                } else {
                    shadow::run_int8(&bytes, self.val)?
                };
                self.runs.push((offset, runs));
                self.runs.len() - 1
            }
        };
        Ok(&self.runs[i].1)
    }

    /// The pass of `bytes` with each scored tick's tree logits, every future's.
    fn with_logits(&self, bytes: &[u8]) -> Result<(Vec<EpisodeVerdicts>, TreeLogits)> {
        let trees = &self.q.failure_trees;
        let read = |m: &Monitor, _: &StepVerdict| {
            tree_head::views(m, m.bundle().shape().futures, |view| {
                trees.logit_q16(|k| i32::from(tree_head::cell(view, k)))
            })
        };
        Ok(shadow::run_int8_reading(bytes, self.val, read)?.into_iter().unzip())
    }

    /// The failure scores at offset `i`.
    fn scores(&mut self, i: usize) -> Result<&[Vec<Option<f32>>]> {
        if self.scores[i].is_none() {
            let scores = if self.trees() {
                self.verdicts(0.0)?;
                let derived = self.tree_scores(FAILURE_LOGIT_OFFSETS[i])?;
                if i == 0 && derived != failure_scores(self.verdicts(0.0)?) {
                    bail!("the tree head's votes read from the core's views differ from its verdicts");
                }
                derived
            } else {
                failure_scores(self.verdicts(FAILURE_LOGIT_OFFSETS[i])?)
            };
            self.scores[i] = Some(scores);
        }
        Ok(self.scores[i].as_deref().unwrap_or_default())
    }

    /// A tree head's failure scores at `offset`, from the logits of the pass at offset 0.
    fn tree_scores(&self, offset: f32) -> Result<Vec<Vec<Option<f32>>>> {
        let logits = self.logits.as_ref().context("no tree logits read")?;
        let mut lowered = self.q.clone();
        lowered.lower_class_logit(FAILURE_CLASS, offset);
        let shift = i64::from(lowered.failure_trees.bias) - i64::from(self.q.failure_trees.bias);
        let n = u32::from(self.q.header.config.futures);
        let score = |l: &Vec<i64>| {
            let votes = l.iter().map(|&l| u32::from(l + shift > 0)).sum::<u32>();
            if n == 0 { 0.0 } else { votes as f32 / n as f32 }
        };
        Ok(logits.iter().map(|e| e.iter().map(|t| t.as_ref().map(score)).collect()).collect())
    }

    /// The failure scores at `offset`: a tree head's at any offset, the BiLSTM classifier's at
    /// one of [`FAILURE_LOGIT_OFFSETS`].
    fn scores_at(&mut self, offset: f32) -> Result<Vec<Vec<Option<f32>>>> {
        if self.trees() {
            self.scores(0)?;
            self.tree_scores(offset)
        } else {
            Ok(self.scores(offset_index(offset)?)?.to_vec())
        }
    }

    /// The core's verdicts at `offset`, checked against the scores the rule read there.
    fn confirmed(&mut self, offset: f32) -> Result<Vec<EpisodeVerdicts>> {
        let expected = self.scores_at(offset)?;
        let runs = self.verdicts(offset)?.to_vec();
        if failure_scores(&runs) != expected {
            bail!(
                "the core's failure scores at failure logit offset {offset} differ from those the calibration read"
            );
        }
        Ok(runs)
    }

    /// A tree head's offsets, in Q16 steps, at which a scored validation tick changes: each
    /// tick's logit of its `m`-th most failing future, where `m` is the fewest votes that reach
    /// [`TREE_BETA`]. At `s` steps the tick is a failure tick iff that logit is above `s`. The
    /// first level, one step below the lowest, makes every scored tick a failure tick. That holds
    /// while the lowered bias does not saturate; where it does, the alarms stop changing with the
    /// offset, so the bisection stays monotone (levels are kept within the format's bound).
    fn tree_levels(&self) -> Result<Vec<i64>> {
        let logits = self.logits.as_ref().context("no tree logits read")?;
        let n = u32::from(self.q.header.config.futures).max(1);
        let m = (1..=n).find(|&v| v as f32 / n as f32 >= TREE_BETA).unwrap_or(n) as usize;
        let bound = i64::from(MAX_TREE_VALUE);
        let mut levels: Vec<i64> = logits
            .iter()
            .flatten()
            .flatten()
            .map(|l| {
                let mut l = l.clone();
                l.sort_unstable_by(|a, b| b.cmp(a));
                l.get(m - 1).copied().unwrap_or(i64::MIN).clamp(-bound, bound)
            })
            .collect();
        levels.sort_unstable();
        levels.dedup();
        let low = levels.first().map_or(0, |&l| (l - 1).max(-bound));
        levels.insert(0, low);
        levels.dedup();
        Ok(levels)
    }

    /// A tree head's gate by the rule: for each (K, P) of [`GATE_CANDIDATES`] at beta
    /// [`TREE_BETA`], the smallest failure logit offset (to the Q16 step) at which the gated
    /// alarms, with `base`, keep `rate` of the nominal validation steps (when none does, the
    /// largest); of the candidates, the one [`GateChoice::beats`] keeps. The offset is the
    /// failure test's threshold, set by the rate as every method's is; the gate is chosen as for
    /// the BiLSTM classifier.
    fn tree_pick(&mut self, val: &[&Episode], base: Option<&[Vec<bool>]>, rate: f64) -> Result<Pick> {
        self.scores(0)?;
        let levels = self.tree_levels()?;
        let offset = |s: i64| s as f32 / 65536.0;
        let mut candidates = Vec::with_capacity(GATE_CANDIDATES.len());
        for &(k, p) in &GATE_CANDIDATES {
            let judge = |s: i64| -> Result<GateChoice> {
                let gated = thresholds::gated_flags(&self.tree_scores(offset(s))?, TREE_BETA, k, p);
                let flags = thresholds::with_base(base, gated);
                Ok(GateChoice::judged(val, &flags, offset(s), TREE_BETA, k, p))
            };
            // The alarms fall as the offset rises: bisect for the first level within the rate.
            let (mut lo, mut hi) = (0, levels.len() - 1);
            let mut at_hi = judge(levels[hi])?;
            while lo < hi {
                let mid = (lo + hi) / 2;
                let g = judge(levels[mid])?;
                if g.nominal_rate <= rate {
                    (hi, at_hi) = (mid, g);
                } else {
                    lo = mid + 1;
                }
            }
            candidates.push(at_hi);
        }
        Ok(Pick { gate: GateChoice::best(&candidates, rate), candidates })
    }
}

/// The gate calibrated on the validation episodes shadowed at `offset`, judged with `base`.
fn pick_at(
    val: &[&Episode],
    scores: &[Vec<Option<f32>>],
    offset: f32,
    base: Option<&[Vec<bool>]>,
    rate: f64,
) -> Pick {
    let (mut gate, mut candidates) = thresholds::calibrate_gate(val, scores, base, rate);
    gate.logit_offset = offset;
    candidates.iter_mut().for_each(|c| c.logit_offset = offset);
    Pick { gate, candidates }
}

/// The gate by the rule, judged with `base`: a tree head's at its offset to the Q16 step
/// ([`Passes::tree_pick`]); the BiLSTM classifier's at the smallest offset of
/// [`FAILURE_LOGIT_OFFSETS`] whose pick is within `rate` (else the lowest rate).
fn pick(
    passes: &mut Passes,
    val: &[&Episode],
    base: Option<&[Vec<bool>]>,
    rate: f64,
    progress: Option<&str>,
) -> Result<Pick> {
    let show = |g: &GateChoice| {
        if let Some(what) = progress {
            eprintln!("  {what}, {}", g.describe());
        }
    };
    if passes.trees() {
        let pick = passes.tree_pick(val, base, rate)?;
        pick.candidates.iter().for_each(show);
        return Ok(pick);
    }
    let mut best = None;
    for (i, &offset) in FAILURE_LOGIT_OFFSETS.iter().enumerate() {
        let pick = pick_at(val, passes.scores(i)?, offset, base, rate);
        show(&pick.gate);
        let done = pick.gate.nominal_rate <= rate;
        keep(&mut best, pick, rate);
        if done {
            break;
        }
    }
    best.context("no failure logit offset to try")
}

/// The index of `offset` in [`FAILURE_LOGIT_OFFSETS`].
fn offset_index(offset: f32) -> Result<usize> {
    FAILURE_LOGIT_OFFSETS.iter().position(|&o| o == offset).context("a failure logit offset not tried")
}

/// The lowest alpha the OOD test may have at `share` of the rate: the exporter's `alpha0`, and
/// at a share of 0 the training episodes' [`ood_guard`] where that is higher.
fn alpha_floor(share: f64, alpha0: f32, guard: Option<f32>) -> f32 {
    match guard {
        Some(g) if share == 0.0 => alpha0.max(g),
        _ => alpha0,
    }
}

/// Calibrates the monitor of `q` on the validation episodes `val` ([the module](self)), with
/// the training episodes' [`ood_guard`].
pub(super) fn calibrate_monitor(
    q: &QuantModel,
    val: &Dataset,
    guard: Option<f32>,
    rate: f64,
    progress: bool,
) -> Result<MonitorCalibration> {
    let val_eps: Vec<&Episode> = val.episodes.iter().collect();
    let mut passes = Passes::new(q, val);
    let failure_alone = pick(&mut passes, &val_eps, None, rate, progress.then_some("failure test alone"))?;
    passes.confirmed(failure_alone.gate.logit_offset)?;
    // (alpha, its share, its validation alarms, the verdict's pick)
    let mut best: Option<(f32, f64, Vec<Vec<bool>>, Pick)> = None;
    let mut alphas_tried = Vec::new();
    let alpha0 = q.header.config.ood_threshold;
    for &share in &FIRST_TEST_SHARES {
        // The OOD score does not depend on the classifier: any pass gives alpha.
        let floor = alpha_floor(share, alpha0, guard);
        let (alpha, val_ood) = ood_by_rule(&val_eps, passes.verdicts(0.0)?, floor, share * rate);
        if alphas_tried.contains(&alpha) {
            continue; // the demonstrations' alpha for several shares: the same verdict
        }
        alphas_tried.push(alpha);
        let what = format!("verdict, OOD share {:.0} %", 100.0 * share);
        let verdict = pick(&mut passes, &val_eps, Some(&val_ood), rate, progress.then_some(&what))?;
        if best.as_ref().is_none_or(|b| verdict.gate.beats(&b.3.gate, rate)) {
            best = Some((alpha, share, val_ood, verdict));
        }
    }
    let (alpha, ood_share, val_ood, verdict) = best.context("no OOD share to try")?;
    let val_verdicts = passes.confirmed(verdict.gate.logit_offset)?;
    Ok(MonitorCalibration { alpha, ood_share, guard, val_ood, verdict, val_verdicts, failure_alone })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::action_mode;

    #[test]
    fn the_ood_test_keeps_its_share_of_the_rate_and_never_goes_below_the_demonstrations_alpha() {
        // 40 nominal robot steps whose OOD scores are 0.00, 0.01, ..., 0.39; the first unscored.
        let modes = vec![action_mode::ROBOT; 40];
        let classes = crate::labels::classes_from_action_modes(&modes);
        let ep = Episode { name: "e".into(), action_modes: modes, classes, ..Default::default() };
        let steps = (0..40)
            .map(|t| StepVerdict {
                ask_for_help: false,
                reason: foresight_core::monitor::Reason::None,
                ood_score: (t > 0).then_some(0.01 * t as f32),
                failure_score: None,
                ood: false,
                failure_tick: false,
                gated: false,
                gate_count: 0,
            })
            .collect();
        let v = [EpisodeVerdicts { name: "e".into(), steps }];
        // Half of a 10 % rate: at most 1 of the 39 scored steps may exceed alpha.
        let (alpha, flags) = ood_by_rule(&[&ep], &v, 0.1, 0.05);
        assert_eq!(alpha, 0.38);
        assert_eq!(flags[0].iter().filter(|f| **f).count(), 1);
        assert!(!flags[0][0], "an unscored step never alarms");
        // A demonstrations' alpha above that stays.
        let (alpha, flags) = ood_by_rule(&[&ep], &v, 0.5, 0.05);
        assert_eq!(alpha, 0.5);
        assert!(flags[0].iter().all(|f| !f));
        // Without a nominal step (all human), the demonstrations' alpha stays, finite.
        let human = vec![action_mode::HUMAN; 40];
        let classes = crate::labels::classes_from_action_modes(&human);
        let ep = Episode { name: "e".into(), action_modes: human, classes, ..Default::default() };
        let (alpha, flags) = ood_by_rule(&[&ep], &v, 0.1, 0.05);
        assert_eq!(alpha, 0.1);
        assert_eq!(flags[0].iter().filter(|f| **f).count(), 29, "scores 0.11 to 0.39 exceed it");
    }

    #[test]
    fn the_guard_is_the_highest_nominal_score_of_the_training_episodes_and_only_share_0_takes_it() {
        let (data, q) = two_tree_head();
        let verdicts = shadow::run_int8(&q.to_bundle().unwrap(), &data).unwrap();
        let scores = ood_scores(&verdicts);
        let eps: Vec<&Episode> = data.episodes.iter().collect();
        let highest = |eps: &[&Episode], scores: &Scores| {
            thresholds::nominal_scores(eps, scores).into_iter().reduce(f32::max)
        };
        let guard = ood_guard(&q, &data, false).unwrap();
        assert!(guard.is_some());
        assert_eq!(guard, highest(&eps, &scores));
        // The failure head does not enter the OOD score: the model without its trees gives it too.
        let bare = QuantModel { failure_trees: Default::default(), ..q.clone() };
        assert_eq!(ood_guard(&bare, &data, false).unwrap(), guard);
        // The step holding it, handed to the human, no longer counts; demonstrations alone give none.
        let mut handed = data.clone();
        let (e, t) = (0..eps.len())
            .flat_map(|e| (0..eps[e].len()).map(move |t| (e, t)))
            .find(|&(e, t)| thresholds::is_nominal(eps[e], t) && Some(scores[e][t]) == guard)
            .unwrap();
        handed.episodes[e].action_modes[t] = action_mode::HUMAN;
        let lower = ood_guard(&q, &handed, false).unwrap();
        let handed_eps: Vec<&Episode> = handed.episodes.iter().collect();
        assert_eq!(lower, highest(&handed_eps, &scores));
        assert!(lower.unwrap() <= guard.unwrap());
        let demos: Vec<usize> =
            (0..eps.len()).filter(|&e| eps[e].action_modes.iter().all(|&m| m == action_mode::DEMO)).collect();
        assert!(!demos.is_empty());
        assert_eq!(ood_guard(&q, &super::super::subset(&data, &demos), false).unwrap(), None);
        // A guard above every score: at a share of 0 alpha is the guard and the test alone is
        // silent; whichever share is kept, its alpha is the rule's from its floor.
        let top = scores.iter().flatten().copied().filter(|s| s.is_finite()).fold(f32::MIN, f32::max);
        let far = top + 1.0;
        let share_0 = ood_by_rule(&eps, &verdicts, far, 0.0);
        assert_eq!(share_0.0, far);
        assert!(share_0.1.iter().flatten().all(|f| !f), "the guard alone alarms on no step");
        let alpha0 = q.header.config.ood_threshold;
        for guard in [None, Some(far)] {
            let cal = calibrate_monitor(&q, &data, guard, 0.2, false).unwrap();
            assert_eq!(cal.guard, guard);
            let floor = alpha_floor(cal.ood_share, alpha0, guard);
            assert_eq!(cal.alpha, ood_by_rule(&eps, &verdicts, floor, cal.ood_share * 0.2).0);
        }
    }

    #[test]
    fn only_a_share_of_0_raises_alpha_to_the_guard_and_only_where_it_is_higher() {
        assert_eq!(alpha_floor(0.0, 0.3, None), 0.3);
        assert_eq!(alpha_floor(0.0, 0.3, Some(0.9)), 0.9);
        assert_eq!(alpha_floor(0.0, 0.3, Some(0.1)), 0.3);
        for share in FIRST_TEST_SHARES.into_iter().filter(|&s| s > 0.0) {
            assert_eq!(alpha_floor(share, 0.3, Some(0.9)), 0.3);
        }
    }

    #[test]
    fn the_first_pick_within_the_rate_is_kept() {
        let gate = |rate: f64, iou: f64| GateChoice {
            logit_offset: 0.0,
            beta: 1.0,
            k: 1,
            p: 1,
            nominal_rate: rate,
            val_iou: Some(iou),
        };
        let pick = |rate, iou| Pick { gate: gate(rate, iou), candidates: Vec::new() };
        let mut best = None;
        for (r, iou) in [(0.2, 0.3), (0.1, 0.1), (0.04, 0.2), (0.01, 0.9)] {
            keep(&mut best, pick(r, iou), 0.05);
        }
        // Not the later one with the better IOU: the first within the rate.
        assert_eq!(best.unwrap().gate.nominal_rate, 0.04);
        let mut best = None;
        for (r, iou) in [(0.2, 0.3), (0.1, 0.1), (0.15, 0.2)] {
            keep(&mut best, pick(r, iou), 0.05);
        }
        assert_eq!(best.unwrap().gate.nominal_rate, 0.1, "none within: the lowest rate");
    }

    /// The tiny model with two trees on how far the first imagined step's latents moved from the
    /// present ones, which differ from future to future: logits -0.7, -0.1, 0.1 or 0.7.
    fn two_tree_head() -> (Dataset, QuantModel) {
        use crate::tree_head::{VIEW_HISTORY, ViewShape, view_bundle};
        use foresight_export::quantize::{TreeNode, freeze_trees};
        let (data, mut q) = crate::tree_head::tests::tiny_exported(9);
        let bytes = view_bundle(&q).unwrap();
        let aligned = foresight_export::AlignedBytes::new(&bytes);
        let w = ViewShape::of(&foresight_core::bundle::Bundle::load(aligned.as_slice()).unwrap());
        let pair = (w.latent + w.action) as u32;
        let (present, imagined) = ((w.real as u32 - 1) * pair, w.real as u32 * pair);
        let tree = |col: u32, leaf: f32| {
            let split =
                TreeNode::Split { a: imagined + col, b: present + col, threshold: 0, left: 1, right: 2 };
            vec![split, TreeNode::Leaf(-leaf), TreeNode::Leaf(leaf)]
        };
        q.failure_trees = freeze_trees(&[tree(0, 0.4), tree(1, 0.3)], 0.0, Some(1)).unwrap();
        q.failure_trees.history = VIEW_HISTORY;
        (data, q)
    }

    #[test]
    fn a_tree_head_s_scores_at_every_offset_are_the_core_s() {
        use foresight_core::format::MAX_TREE_VALUE;
        // The offsets 0.25 and 0.75 change the two trees' votes.
        let (data, q) = two_tree_head();
        let distinct = every_offset_as_the_core(&q, &data);
        assert!(distinct.len() >= 3, "the offsets change the votes ({} score sets)", distinct.len());
        let scored = distinct[0].iter().flatten().flatten();
        assert!(scored.clone().any(|&s| s > 0.0 && s < 1.0), "the futures vote apart");
        // A bias near the format's bound saturates as it is lowered, so an offset moves the
        // logits by less than its Q16 steps: logits -5000 +- 19661 (0.3), and every offset moves
        // them by 5000 (offset 0.25 by 16384 would drop the votes at 14661).
        let mut q = q;
        let t = &mut q.failure_trees;
        t.bias = 5000 - MAX_TREE_VALUE;
        t.leaves[..2].copy_from_slice(&[-MAX_TREE_VALUE, MAX_TREE_VALUE - 10_000]);
        let saturated = every_offset_as_the_core(&q, &data);
        assert_eq!(saturated.len(), 1, "the saturated bias keeps every vote");
        assert!(saturated[0].iter().flatten().flatten().any(|&s| s > 0.0), "there are votes to keep");
    }

    /// Asserts that `q`'s failure scores from the tree logits equal the core's at every offset,
    /// from one pass of the core, and that a disagreement stops the calibration; returns the
    /// distinct score sets in offset order.
    fn every_offset_as_the_core(q: &QuantModel, data: &Dataset) -> Vec<Vec<Vec<Option<f32>>>> {
        let mut passes = Passes::new(q, data);
        let mut distinct: Vec<Vec<Vec<Option<f32>>>> = Vec::new();
        for (i, &offset) in FAILURE_LOGIT_OFFSETS.iter().enumerate() {
            let core = failure_scores(&shadow::run_int8(&bundle_at(q, offset).unwrap(), data).unwrap());
            let derived = passes.scores(i).unwrap().to_vec();
            assert_eq!(derived, core, "failure logit offset {offset}");
            if !distinct.contains(&derived) {
                distinct.push(derived);
            }
        }
        assert_eq!(passes.runs.len(), 1, "one pass of the core");
        // A kept offset is run by the core again and agrees; scores it would not give stop it.
        let kept = passes.confirmed(FAILURE_LOGIT_OFFSETS[1]).unwrap();
        assert_eq!(passes.runs.len(), 2);
        assert_eq!(&failure_scores(&kept), passes.scores(1).unwrap());
        let corrupt = |p: &mut Passes| {
            p.logits
                .iter_mut()
                .flatten()
                .flatten()
                .flatten()
                .for_each(|l| l.iter_mut().for_each(|v| *v = -1));
        };
        let mut wrong = Passes::new(q, data);
        wrong.scores(0).unwrap();
        corrupt(&mut wrong);
        assert!(wrong.confirmed(FAILURE_LOGIT_OFFSETS[2]).is_err());
        // Logits that do not give the core's votes at offset 0 stop it.
        let mut wrong = Passes::new(q, data);
        wrong.verdicts(0.0).unwrap();
        corrupt(&mut wrong);
        assert!(wrong.scores(0).is_err());
        distinct
    }

    #[test]
    fn a_tree_head_s_offset_is_the_smallest_q16_step_within_the_rate() {
        let (data, q) = two_tree_head();
        let val: Vec<&Episode> = data.episodes.iter().collect();
        let core_rate = |offset: f32, k: u16, p: u16| {
            let scores = failure_scores(&shadow::run_int8(&bundle_at(&q, offset).unwrap(), &data).unwrap());
            thresholds::nominal_alarm_rate(&val, &thresholds::gated_flags(&scores, TREE_BETA, k, p))
        };
        // Raised by 0.8, the failure logit makes most nominal steps alarm on the single-tick
        // gate; half that rate needs an offset between the logits.
        let most = core_rate(-0.8, 1, 1);
        assert!(most > 0.5, "{most}");
        let rate = most / 2.0;
        let mut passes = Passes::new(&q, &data);
        let pick = passes.tree_pick(&val, None, rate).unwrap();
        assert_eq!(pick.candidates.len(), GATE_CANDIDATES.len());
        let step = 1.0 / 65536.0;
        let mut inner = 0;
        for g in &pick.candidates {
            // The core, run at the candidate's offset, alarms as the rule judged; one Q16 step
            // less exceeds the rate.
            assert_eq!(g.beta, TREE_BETA);
            assert_eq!(core_rate(g.logit_offset, g.k, g.p), g.nominal_rate, "{g:?}");
            assert!(g.nominal_rate <= rate, "{g:?}");
            assert!(core_rate(g.logit_offset - step, g.k, g.p) > rate, "{g:?}");
            inner += usize::from(g.nominal_rate > 0.0);
        }
        assert!(inner > 0, "some candidate alarms at its offset");
        assert!(pick.candidates.iter().all(|c| !c.beats(&pick.gate, rate)), "the kept one is the best");
        // The kept offset, not one of the BiLSTM's list, is run by the core and agrees.
        let between = pick.candidates.iter().find(|c| !FAILURE_LOGIT_OFFSETS.contains(&c.logit_offset));
        let kept = passes.confirmed(between.expect("an offset between the list's").logit_offset).unwrap();
        assert_eq!(kept.len(), data.episodes.len());
        assert_eq!(passes.runs.len(), 2, "the pass at offset 0 and the kept offset's");
        passes.confirmed(between.unwrap().logit_offset).unwrap();
        assert_eq!(passes.runs.len(), 2, "a kept offset runs once");
        // Base alarms on every step leave no candidate within a rate below 1.
        let base: Vec<Vec<bool>> = data.episodes.iter().map(|e| vec![true; e.len()]).collect();
        let none = passes.tree_pick(&val, Some(&base), 0.5).unwrap();
        assert!(none.candidates.iter().all(|c| c.nominal_rate == 1.0));
    }
}
