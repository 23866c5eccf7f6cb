//! The shadowing table: one row of metrics and lead time per alarm source, the chance-level
//! row, and an episode's timeline for the plots.

use std::fmt::Write as _;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::{Dataset, StepClass, action_mode};
use crate::metrics::ShadowReport;
use crate::plot::EpisodeTimeline;
use crate::shadow::{self, AlarmSource, EpisodeVerdicts, LeadTime};

/// One row of the shadowing table.
#[derive(Clone, Debug)]
pub struct MethodRow {
    pub method: String,
    pub report: ShadowReport,
    pub alarm_steps: usize,
    pub lead: LeadTime,
}

/// Shadowing metrics and lead time of one alarm source.
pub fn method_row(method: &str, data: &Dataset, flags: &[Vec<bool>]) -> MethodRow {
    let report = ShadowReport::of_episodes(data.episodes.iter().zip(flags.iter().map(Vec::as_slice)));
    MethodRow {
        method: method.to_string(),
        report,
        alarm_steps: flags.iter().map(|f| f.iter().filter(|x| **x).count()).sum(),
        lead: shadow::lead_time(&data.episodes, flags, LEAD_WINDOW),
    }
}

/// Steps before an intervention start in which an alarm counts as anticipating it (the labels'
/// pre-intervention window is 15 steps; twice that allows for alarms that start earlier).
pub const LEAD_WINDOW: usize = 30;

/// Alarms at random steps with the same count per episode as `like`: the chance level.
pub(super) fn random_flags(like: &[Vec<bool>], seed: u64) -> Vec<Vec<bool>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    like.iter()
        .map(|f| {
            let n = f.len();
            let k = f.iter().filter(|x| **x).count();
            let mut out = vec![false; n];
            let mut placed = 0;
            while placed < k {
                let t = rng.random_range(0..n);
                if !out[t] {
                    out[t] = true;
                    placed += 1;
                }
            }
            out
        })
        .collect()
}

/// Renders the table of [`MethodRow`]s.
pub fn format_table(rows: &[MethodRow]) -> String {
    let opt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |x| format!("{x:.p$}"));
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<28} {:>7} {:>8} {:>8} {:>8} {:>8} {:>14} {:>10}",
        "method", "IOU", "IOU(p)", "DCI", "DCI(p)", "alarms", "anticipated", "mean lead"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{:<28} {:>7} {:>8} {:>8} {:>8} {:>8} {:>14} {:>10}",
            r.method,
            opt(r.report.iou, 3),
            opt(r.report.iou_pooled, 3),
            opt(r.report.dci, 1),
            opt(r.report.dci_pooled, 1),
            r.alarm_steps,
            format!("{}/{}", r.lead.anticipated, r.lead.interventions),
            opt(r.lead.mean_lead, 1),
        );
    }
    s
}

/// Timeline of one episode under one monitor, for [`plot_episode`].
pub fn timeline(
    title: String,
    ep: &crate::data::Episode,
    v: &EpisodeVerdicts,
    model: &foresight_core::config::MonitorConfig,
    other: Option<(&str, &EpisodeVerdicts)>,
) -> EpisodeTimeline {
    EpisodeTimeline {
        title,
        ood_score: v.steps.iter().map(|s| s.ood_score).collect(),
        ood_threshold: model.ood_threshold,
        failure_score: v.steps.iter().map(|s| s.failure_score).collect(),
        failure_threshold: model.failure_threshold,
        alarms: v.flags(AlarmSource::Verdict),
        human_failure: ep.classes.iter().map(|c| *c == StepClass::PreIntervention).collect(),
        human_control: ep.action_modes.iter().map(|m| *m == action_mode::HUMAN).collect(),
        other_alarms: other.map(|(name, o)| (name.to_string(), o.flags(AlarmSource::Verdict))),
    }
}
