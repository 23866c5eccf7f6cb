//! The monitor's thresholds by the rule ([`super::thresholds`]), from int8 passes over the
//! validation episodes: alpha, the failure logit's offset, beta and K of P.
//!
//! The monitor is a two-test method, so it splits the rate: for each share of
//! [`FIRST_TEST_SHARES`] its OOD test gets, alpha is the exporter's (from held-out
//! demonstrations), raised where needed so that the test alone alarms on at most that share of
//! the rate of nominal validation steps ([`ood_by_rule`]; at a share of 0, above every nominal
//! validation step's score, so the test still guards states farther from the demonstrations
//! than any of them). Then, for each offset of
//! [`FAILURE_LOGIT_OFFSETS`] in turn, the failure logit is lowered in a copy of the bundle, the
//! validation episodes are shadowed (once per offset, for every share), and the gate is
//! calibrated for the verdict the monitor deploys (OOD or gated failure), which must keep the
//! whole rate. Each share keeps the smallest offset at which its gate meets the rate (when none
//! does, the lowest rate), and the share whose verdict has the best validation IOU is kept, as
//! for every two-test method. Not the best validation IOU over offsets: with 15 validation
//! episodes that choice overfits them (on the Nut Assembly development data it raised the
//! validation IOU from 0.192 to 0.224 and lowered the test IOU).
//!
//! The failure test alone, a one-test ablation like the window classifier, is calibrated the
//! same way with the whole rate to itself.

use anyhow::{Context, Result};
use foresight_core::format::FAILURE_CLASS;
use foresight_export::quantize::QuantModel;

use super::thresholds::{self, FAILURE_LOGIT_OFFSETS, FIRST_TEST_SHARES, GateChoice, Scores};
use crate::data::{Dataset, Episode};
use crate::shadow::{self, EpisodeVerdicts};

/// One calibrated gate with the candidates it was chosen from.
#[derive(Clone, Debug)]
pub(super) struct Pick {
    pub gate: GateChoice,
    /// Every (K, P) candidate at the gate's offset.
    pub candidates: Vec<GateChoice>,
}

/// The monitor's thresholds.
#[derive(Clone, Debug)]
pub(super) struct MonitorCalibration {
    pub alpha: f32,
    /// The share of the rate the OOD test was given ([`FIRST_TEST_SHARES`]).
    pub ood_share: f64,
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

/// The monitor's OOD test under the rule, as a two-test method's: alpha is `alpha0` (the
/// exporter's, from held-out demonstrations), raised where needed so that the test alone alarms
/// on at most `rate` of the nominal validation steps. Without a scored nominal step there is
/// nothing to raise it on and `alpha0` stays (an infinite alpha would make the bundle invalid).
/// Returns alpha and the validation alarms it gives (`ood_score > alpha`, as the core decides).
pub(super) fn ood_by_rule(
    val: &[&Episode],
    verdicts: &[EpisodeVerdicts],
    alpha0: f32,
    rate: f64,
) -> (f32, Vec<Vec<bool>>) {
    let scores: Scores =
        verdicts.iter().map(|e| e.steps.iter().map(|s| s.ood_score.unwrap_or(f32::NAN)).collect()).collect();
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

/// `q` as calibrated: alpha, beta and K of P in the header, the failure logit lowered by the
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

/// The validation episodes shadowed at each failure logit offset, run when first asked for.
struct Passes<'a> {
    q: &'a QuantModel,
    val: &'a Dataset,
    runs: Vec<Option<Vec<EpisodeVerdicts>>>,
}

impl Passes<'_> {
    fn at(&mut self, i: usize) -> Result<&[EpisodeVerdicts]> {
        if self.runs[i].is_none() {
            self.runs[i] = Some(shadow::run_int8(&bundle_at(self.q, FAILURE_LOGIT_OFFSETS[i])?, self.val)?);
        }
        Ok(self.runs[i].as_deref().unwrap_or_default())
    }
}

/// The gate calibrated on the validation episodes shadowed at `offset`, judged with `base`.
fn pick_at(
    val: &[&Episode],
    verdicts: &[EpisodeVerdicts],
    offset: f32,
    base: Option<&[Vec<bool>]>,
    rate: f64,
) -> Pick {
    let (mut gate, mut candidates) = thresholds::calibrate_gate(val, &failure_scores(verdicts), base, rate);
    gate.logit_offset = offset;
    candidates.iter_mut().for_each(|c| c.logit_offset = offset);
    Pick { gate, candidates }
}

/// The smallest offset's pick within `rate` (else the lowest rate), judged with `base`.
fn first_within(
    passes: &mut Passes,
    val: &[&Episode],
    base: Option<&[Vec<bool>]>,
    rate: f64,
    progress: Option<&str>,
) -> Result<Pick> {
    let mut best = None;
    for (i, &offset) in FAILURE_LOGIT_OFFSETS.iter().enumerate() {
        let pick = pick_at(val, passes.at(i)?, offset, base, rate);
        if let Some(what) = progress {
            let g = &pick.gate;
            eprintln!(
                "  {what}, failure logit -{offset}: beta {:.3}, K {} of P {}, nominal alarms {:.1} %, val IOU {}",
                g.beta,
                g.k,
                g.p,
                100.0 * g.nominal_rate,
                g.val_iou.map_or("-".into(), |v| format!("{v:.3}"))
            );
        }
        let done = pick.gate.nominal_rate <= rate;
        keep(&mut best, pick, rate);
        if done {
            break;
        }
    }
    best.context("no failure logit offset to try")
}

/// Calibrates the monitor of `q` on the validation episodes `val` ([the module](self)).
pub(super) fn calibrate_monitor(
    q: &QuantModel,
    val: &Dataset,
    rate: f64,
    progress: bool,
) -> Result<MonitorCalibration> {
    let val_eps: Vec<&Episode> = val.episodes.iter().collect();
    let mut passes = Passes { q, val, runs: vec![None; FAILURE_LOGIT_OFFSETS.len()] };
    let failure_alone =
        first_within(&mut passes, &val_eps, None, rate, progress.then_some("failure test alone"))?;
    // (alpha, its share, its validation alarms, the verdict's pick)
    let mut best: Option<(f32, f64, Vec<Vec<bool>>, Pick)> = None;
    let mut alphas_tried = Vec::new();
    for &share in &FIRST_TEST_SHARES {
        // The OOD score does not depend on the classifier: any pass gives alpha.
        let (alpha, val_ood) =
            ood_by_rule(&val_eps, passes.at(0)?, q.header.config.ood_threshold, share * rate);
        if alphas_tried.contains(&alpha) {
            continue; // the demonstrations' alpha for several shares: the same verdict
        }
        alphas_tried.push(alpha);
        let what = format!("verdict, OOD share {:.0} %", 100.0 * share);
        let verdict = first_within(&mut passes, &val_eps, Some(&val_ood), rate, progress.then_some(&what))?;
        if best.as_ref().is_none_or(|b| verdict.gate.beats(&b.3.gate, rate)) {
            best = Some((alpha, share, val_ood, verdict));
        }
    }
    let (alpha, ood_share, val_ood, verdict) = best.context("no OOD share to try")?;
    let pass = FAILURE_LOGIT_OFFSETS
        .iter()
        .position(|&o| o == verdict.gate.logit_offset)
        .context("the verdict's offset is not one tried")?;
    let val_verdicts = passes.at(pass)?.to_vec();
    Ok(MonitorCalibration { alpha, ood_share, val_ood, verdict, val_verdicts, failure_alone })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::action_mode;
    use crate::shadow::StepVerdict;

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
}
