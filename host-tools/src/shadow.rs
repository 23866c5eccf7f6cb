//! Shadowing: run a monitor over every step of recorded episodes and keep one record per step.
//!
//! The int8 core ([`run_int8`]) and the float reference ([`run_float`]) produce the same record
//! type, so metrics, CSV files and plots treat them alike. The monitor is reset at the start of
//! every episode and sees each step's observation and the action executed at that step (the
//! robot's, or the human's during an intervention), as it would on the controller.

use std::fmt::Write as _;
use std::io::{BufRead, BufReader};
use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use foresight_core::bundle::Bundle;
use foresight_core::monitor::{Monitor, Reason, Verdict};
use foresight_export::{
    AlignedBytes, FloatModel, FloatMonitor, FloatMonitorConfig, FloatStatus, FloatVerdict,
};

use crate::data::{Dataset, Episode, StepClass, action_mode};
use crate::labels;
use crate::metrics::ShadowReport;

/// What a monitor said at one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepVerdict {
    pub ask_for_help: bool,
    pub reason: Reason,
    /// `None` while warming up or on untrusted input.
    pub ood_score: Option<f32>,
    pub failure_score: Option<f32>,
    pub ood: bool,
    pub failure_tick: bool,
    /// The K-of-P gate fired.
    pub gated: bool,
    pub gate_count: u32,
}

impl StepVerdict {
    /// The int8 core's verdict.
    pub fn of_core(v: &Verdict) -> Self {
        let scored = !matches!(v.reason, Reason::WarmingUp | Reason::UntrustedInput);
        Self {
            ask_for_help: v.ask_for_help,
            reason: v.reason,
            ood_score: scored.then_some(v.ood_score),
            failure_score: scored.then_some(v.failure_score),
            ood: v.ood,
            failure_tick: v.failure_tick,
            gated: matches!(v.reason, Reason::Failure | Reason::Both),
            gate_count: v.gate_count,
        }
    }

    /// The float reference monitor's verdict.
    pub fn of_float(v: &FloatVerdict) -> Self {
        let scored = v.status == FloatStatus::Scored;
        let reason = match (v.status, v.ood, v.gated) {
            (FloatStatus::WarmingUp, _, _) => Reason::WarmingUp,
            (FloatStatus::UntrustedInput, _, _) => Reason::UntrustedInput,
            (_, true, true) => Reason::Both,
            (_, true, false) => Reason::Ood,
            (_, false, true) => Reason::Failure,
            (_, false, false) => Reason::None,
        };
        Self {
            ask_for_help: v.ask_for_help,
            reason,
            ood_score: scored.then_some(v.ood_score),
            failure_score: scored.then_some(v.failure_score),
            ood: v.ood,
            failure_tick: v.failure_tick,
            gated: v.gated,
            gate_count: u32::from(v.gate_count),
        }
    }
}

/// One episode's verdicts, step by step.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeVerdicts {
    pub name: String,
    pub steps: Vec<StepVerdict>,
}

impl EpisodeVerdicts {
    /// Per-step flags of one alarm source.
    pub fn flags(&self, source: AlarmSource) -> Vec<bool> {
        self.steps.iter().map(|s| source.fires(s)).collect()
    }
}

/// Which part of a verdict counts as "predicted failure" for the metrics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AlarmSource {
    /// The monitor's verdict, `ask_for_help`: OOD, gated failure or an input it cannot trust
    /// (what the controller is told).
    Verdict,
    /// The verdict's failure prediction: OOD or gated failure on a scored tick (the paper's
    /// method; an untrusted input is not a prediction).
    Prediction,
    /// The OOD test alone (the unsupervised baseline).
    OodOnly,
    /// The gated failure test alone (ablation).
    FailureOnly,
}

impl AlarmSource {
    pub fn fires(self, s: &StepVerdict) -> bool {
        let scored = s.ood_score.is_some();
        match self {
            AlarmSource::Verdict => s.ask_for_help,
            AlarmSource::Prediction => scored && (s.ood || s.gated),
            AlarmSource::OodOnly => scored && s.ood,
            AlarmSource::FailureOnly => scored && s.gated,
        }
    }
}

/// Runs the int8 core over every episode. The bundle is validated once; the episodes are split
/// over the machine's cores, a monitor each (every episode starts from a reset monitor, so the
/// verdicts do not depend on how many).
pub fn run_int8(bundle_bytes: &[u8], data: &Dataset) -> Result<Vec<EpisodeVerdicts>> {
    Ok(run_int8_reading(bundle_bytes, data, |_, _| ())?.into_iter().map(|(v, _)| v).collect())
}

/// [`run_int8`], also reading `read(monitor, verdict)` after every step (e.g. the tree views of
/// a scored tick, [`Monitor::tree_view`]): per episode, its verdicts and what was read at each
/// step.
pub fn run_int8_reading<T: Send>(
    bundle_bytes: &[u8],
    data: &Dataset,
    read: impl Fn(&Monitor, &StepVerdict) -> T + Sync,
) -> Result<Vec<(EpisodeVerdicts, Vec<T>)>> {
    let aligned = AlignedBytes::new(bundle_bytes);
    let bundle = Bundle::load(aligned.as_slice()).map_err(|e| anyhow!("bundle does not load: {e:?}"))?;
    check_widths(&bundle, data)?;
    run_loaded(&bundle, data, read)
}

/// [`run_int8_reading`] with a loaded bundle, whose widths the caller has checked against the
/// data's (a step of other widths is an untrusted input to the core).
pub fn run_loaded<T: Send>(
    bundle: &Bundle<'_>,
    data: &Dataset,
    read: impl Fn(&Monitor, &StepVerdict) -> T + Sync,
) -> Result<Vec<(EpisodeVerdicts, Vec<T>)>> {
    let (d, a) = (data.obs_dim(), data.action_dim);
    let episodes: Vec<usize> = (0..data.episodes.len()).collect();
    crate::train::imagined::over_episodes(&episodes, |e| {
        let mut scratch = vec![0u8; Monitor::scratch_bytes(bundle)];
        let mut monitor = Monitor::new(bundle, &mut scratch).map_err(|e| anyhow!("monitor: {e:?}"))?;
        let ep = &data.episodes[e];
        let (steps, reads) = ep
            .obs
            .chunks_exact(d)
            .zip(ep.actions.chunks_exact(a))
            .map(|(o, act)| {
                let v = StepVerdict::of_core(&monitor.step(o, act));
                let r = read(&monitor, &v);
                (v, r)
            })
            .unzip();
        Ok((EpisodeVerdicts { name: ep.name.clone(), steps }, reads))
    })
    .into_iter()
    .collect()
}

fn check_widths(bundle: &Bundle<'_>, data: &Dataset) -> Result<()> {
    let keys: Vec<(String, usize)> = bundle.obs_keys().map(|(k, w)| (k.to_string(), w as usize)).collect();
    let ours: Vec<(String, usize)> = data.obs_keys.iter().map(|k| (k.name.clone(), k.width)).collect();
    if keys != ours {
        bail!("the data's observation keys {ours:?} differ from the bundle's {keys:?}");
    }
    Ok(())
}

/// Runs the float reference monitor over every episode.
pub fn run_float(model: &FloatModel, config: &FloatMonitorConfig, data: &Dataset) -> Vec<EpisodeVerdicts> {
    let mut monitor = FloatMonitor::new(model, config.clone());
    let (d, a) = (data.obs_dim(), data.action_dim);
    data.episodes
        .iter()
        .map(|ep| {
            monitor.reset();
            let steps = ep
                .obs
                .chunks_exact(d)
                .zip(ep.actions.chunks_exact(a))
                .map(|(o, act)| StepVerdict::of_float(&monitor.step(o, act)))
                .collect();
            EpisodeVerdicts { name: ep.name.clone(), steps }
        })
        .collect()
}

/// Shadowing metrics of one alarm source against the episodes' labels.
pub fn shadow_report(data: &Dataset, verdicts: &[EpisodeVerdicts], source: AlarmSource) -> ShadowReport {
    let flags: Vec<Vec<bool>> = verdicts.iter().map(|v| v.flags(source)).collect();
    ShadowReport::of_episodes(data.episodes.iter().zip(flags.iter().map(Vec::as_slice)))
}

/// How early the alarms come relative to the supervisor's interventions.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct LeadTime {
    /// Interventions in the episodes.
    pub interventions: usize,
    /// Interventions with an alarm in the `window` steps before their start (or at it).
    pub anticipated: usize,
    /// Mean over anticipated interventions of (start - first step of the alarm run that reaches
    /// into the window): positive means the alarm came first.
    pub mean_lead: Option<f64>,
}

/// Lead time of alarms before each intervention start: for each start `s`, look at the robot
/// steps `[s - window, s]`; if any alarm is among them, the lead is `s` minus the first step of
/// the alarm run containing the earliest such alarm (a run may begin before the window).
pub fn lead_time(episodes: &[Episode], alarms: &[Vec<bool>], window: usize) -> LeadTime {
    let mut lead = LeadTime::default();
    let mut sum = 0.0;
    for (ep, flags) in episodes.iter().zip(alarms) {
        for s in labels::intervention_starts(&ep.action_modes) {
            lead.interventions += 1;
            let from = s.saturating_sub(window);
            let Some(first) = (from..=s.min(flags.len().saturating_sub(1))).find(|&t| flags[t]) else {
                continue;
            };
            let mut run_start = first;
            while run_start > 0 && flags[run_start - 1] {
                run_start -= 1;
            }
            lead.anticipated += 1;
            sum += (s - run_start) as f64;
        }
    }
    lead.mean_lead = (lead.anticipated > 0).then(|| sum / lead.anticipated as f64);
    lead
}

/// Where the alarm steps fall. IOU counts every alarm outside the label's window before a
/// takeover as false; this tells the early warnings (a run of alarms that lasts, unbroken, until
/// the supervisor takes over) from the rest.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct AlarmSteps {
    /// On pre-intervention steps (the label's window).
    pub hits: usize,
    /// On the other robot steps of a run of alarms that lasts until a takeover.
    pub early: usize,
    /// On the other robot steps.
    pub other: usize,
    /// While a human drives (a takeover, or a demonstration).
    pub human: usize,
}

/// [`AlarmSteps`] of `alarms` over `episodes` (a flag per step of each).
pub fn alarm_steps(episodes: &[Episode], alarms: &[Vec<bool>]) -> AlarmSteps {
    let mut out = AlarmSteps::default();
    for (ep, flags) in episodes.iter().zip(alarms) {
        let n = flags.len().min(ep.len());
        let mut t = 0;
        while t < n {
            if !flags[t] {
                t += 1;
                continue;
            }
            if ep.action_modes[t] != action_mode::ROBOT {
                out.human += 1;
                t += 1;
                continue;
            }
            // A run of alarms on robot steps, and whether a takeover follows it at once.
            let start = t;
            while t < n && flags[t] && ep.action_modes[t] == action_mode::ROBOT {
                t += 1;
            }
            let into_takeover = t < ep.len() && ep.action_modes[t] == action_mode::HUMAN;
            for u in start..t {
                if ep.classes[u] == StepClass::PreIntervention {
                    out.hits += 1;
                } else if into_takeover {
                    out.early += 1;
                } else {
                    out.other += 1;
                }
            }
        }
    }
    out
}

/// Fraction of steps (over all episodes) on which two verdict streams agree on asking for help.
pub fn alarm_agreement(a: &[EpisodeVerdicts], b: &[EpisodeVerdicts]) -> (f64, f64) {
    let (mut same, mut n, mut both, mut either) = (0usize, 0usize, 0usize, 0usize);
    for (x, y) in a.iter().zip(b) {
        for (s, t) in x.steps.iter().zip(&y.steps) {
            n += 1;
            same += (s.ask_for_help == t.ask_for_help) as usize;
            both += (s.ask_for_help && t.ask_for_help) as usize;
            either += (s.ask_for_help || t.ask_for_help) as usize;
        }
    }
    let agreement = if n == 0 { 1.0 } else { same as f64 / n as f64 };
    let iou = if either == 0 { 1.0 } else { both as f64 / either as f64 };
    (agreement, iou)
}

const CSV_HEADER: &str = "episode,step,action_mode,class,ask_for_help,reason,ood_score,failure_score,ood,failure_tick,gated,gate_count";

fn reason_name(r: Reason) -> &'static str {
    match r {
        Reason::None => "none",
        Reason::Ood => "ood",
        Reason::Failure => "failure",
        Reason::Both => "both",
        Reason::UntrustedInput => "untrusted_input",
        Reason::WarmingUp => "warming_up",
    }
}

fn reason_of(name: &str) -> Option<Reason> {
    Some(match name {
        "none" => Reason::None,
        "ood" => Reason::Ood,
        "failure" => Reason::Failure,
        "both" => Reason::Both,
        "untrusted_input" => Reason::UntrustedInput,
        "warming_up" => Reason::WarmingUp,
        _ => return None,
    })
}

/// Step `t`'s recorded action mode and class (robot and normal where the file has none): the
/// label columns of every per-step CSV.
pub fn step_label(ep: &Episode, t: usize) -> (i8, u8) {
    let mode = ep.action_modes.get(t).copied().unwrap_or(action_mode::ROBOT);
    (mode, ep.classes.get(t).copied().unwrap_or(StepClass::Normal) as u8)
}

/// Writes one CSV row per step (with the step's label for reference).
pub fn write_csv(path: &Path, data: &Dataset, verdicts: &[EpisodeVerdicts]) -> Result<()> {
    let mut text = String::with_capacity(64 * verdicts.iter().map(|v| v.steps.len()).sum::<usize>());
    text.push_str(CSV_HEADER);
    text.push('\n');
    let opt = |v: Option<f32>| v.map_or(String::new(), |x| format!("{x}"));
    for (ep, v) in data.episodes.iter().zip(verdicts) {
        for (t, s) in v.steps.iter().enumerate() {
            let (mode, class) = step_label(ep, t);
            let _ = writeln!(
                text,
                "{},{t},{mode},{class},{},{},{},{},{},{},{},{}",
                v.name,
                s.ask_for_help as u8,
                reason_name(s.reason),
                opt(s.ood_score),
                opt(s.failure_score),
                s.ood as u8,
                s.failure_tick as u8,
                s.gated as u8,
                s.gate_count
            );
        }
    }
    write_text(path, &text)?;
    Ok(())
}

/// Reads a CSV written by [`write_csv`]; episodes in file order.
pub fn read_csv(path: &Path) -> Result<Vec<EpisodeVerdicts>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut lines = BufReader::new(file).lines();
    let header = lines.next().transpose()?.unwrap_or_default();
    if header.trim() != CSV_HEADER {
        bail!("{}: not a verdicts file (unexpected header)", path.display());
    }
    let mut out: Vec<EpisodeVerdicts> = Vec::new();
    for (i, line) in lines.enumerate() {
        let line = line?;
        let row = i + 2;
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 12 {
            bail!("{}:{row}: expected 12 fields, found {}", path.display(), f.len());
        }
        let bad = |what: &str| anyhow!("{}:{row}: bad {what}", path.display());
        let flag = |s: &str, what: &str| match s {
            "0" => Ok(false),
            "1" => Ok(true),
            _ => Err(bad(what)),
        };
        let score = |s: &str, what: &str| -> Result<Option<f32>> {
            if s.is_empty() { Ok(None) } else { s.parse().map(Some).map_err(|_| bad(what)) }
        };
        let step: usize = f[1].parse().map_err(|_| bad("step"))?;
        let v = StepVerdict {
            ask_for_help: flag(f[4], "ask_for_help")?,
            reason: reason_of(f[5]).ok_or_else(|| bad("reason"))?,
            ood_score: score(f[6], "ood_score")?,
            failure_score: score(f[7], "failure_score")?,
            ood: flag(f[8], "ood")?,
            failure_tick: flag(f[9], "failure_tick")?,
            gated: flag(f[10], "gated")?,
            gate_count: f[11].parse().map_err(|_| bad("gate_count"))?,
        };
        match out.last_mut() {
            Some(ep) if ep.name == f[0] => {
                if step != ep.steps.len() {
                    bail!("{}:{row}: step {step} out of order in {}", path.display(), f[0]);
                }
                ep.steps.push(v);
            }
            _ => {
                if step != 0 {
                    bail!("{}:{row}: episode {} does not start at step 0", path.display(), f[0]);
                }
                out.push(EpisodeVerdicts { name: f[0].to_string(), steps: vec![v] });
            }
        }
    }
    Ok(out)
}

/// Matches verdicts to the dataset's episodes by name and checks the step counts.
pub fn align<'a>(
    data: &'a Dataset,
    verdicts: &[EpisodeVerdicts],
) -> Result<Vec<(&'a Episode, EpisodeVerdicts)>> {
    let mut out = Vec::with_capacity(verdicts.len());
    for v in verdicts {
        let ep = data
            .episodes
            .iter()
            .find(|e| e.name == v.name)
            .ok_or_else(|| anyhow!("verdicts name episode {} which the data does not have", v.name))?;
        if ep.len() != v.steps.len() {
            bail!("episode {}: {} verdicts for {} steps", v.name, v.steps.len(), ep.len());
        }
        out.push((ep, v.clone()));
    }
    Ok(out)
}

/// Writes `text` to `path` atomically (the exporter's temp-file, fsync, rename).
pub fn write_text(path: &Path, text: &str) -> Result<()> {
    foresight_export::write_bundle_atomic(path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(modes: &[i8]) -> Episode {
        let n = modes.len();
        Episode {
            name: "demo_0".into(),
            obs: vec![0.0; n],
            actions: vec![0.0; n],
            action_modes: modes.to_vec(),
            classes: labels::classes_from_action_modes(modes),
            rewards: vec![0.0; n],
            success: false,
        }
    }

    #[test]
    fn lead_time_counts_runs_that_start_before_the_intervention() {
        // Intervention starts at step 10 (first human step).
        let mut modes = vec![0i8; 20];
        modes[10..14].fill(1);
        let e = ep(&modes);
        let mut alarms = vec![false; 20];
        alarms[3..9].fill(true);
        let l = lead_time(std::slice::from_ref(&e), &[alarms.clone()], 5);
        assert_eq!((l.interventions, l.anticipated), (1, 1));
        assert_eq!(l.mean_lead, Some(7.0));
        // An alarm only after the start does not anticipate it.
        let mut late = vec![false; 20];
        late[11] = true;
        let l = lead_time(std::slice::from_ref(&e), &[late], 5);
        assert_eq!((l.anticipated, l.mean_lead), (0, None));
    }

    #[test]
    fn alarm_steps_tell_early_warnings_from_false_alarms() {
        // Robot 0..20, a takeover 20..24, robot again 24..30: steps 5..20 are pre-intervention.
        let mut modes = vec![0i8; 30];
        modes[20..24].fill(1);
        let e = ep(&modes);
        assert_eq!(e.classes[4..6], [StepClass::Normal, StepClass::PreIntervention]);
        let mut alarms = vec![false; 30];
        alarms[0] = true; // alone: a false alarm
        alarms[2..22].fill(true); // 3 early, 15 hits, then 2 while the human drives
        alarms[26..28].fill(true); // no takeover follows
        let a = alarm_steps(std::slice::from_ref(&e), &[alarms.clone()]);
        assert_eq!(a, AlarmSteps { hits: 15, early: 3, other: 3, human: 2 });
        // A gap before the takeover: the run does not last until it.
        alarms[19] = false;
        let a = alarm_steps(std::slice::from_ref(&e), &[alarms]);
        assert_eq!(a, AlarmSteps { hits: 14, early: 0, other: 6, human: 2 });
    }

    #[test]
    fn csv_round_trip() {
        let e = ep(&[0, 0, 1, 1, 1]);
        let data = Dataset { obs_keys: vec![], action_dim: 1, episodes: vec![e], env_args: String::new() };
        let s = |ask, reason, score| StepVerdict {
            ask_for_help: ask,
            reason,
            ood_score: score,
            failure_score: score.map(|x| x / 2.0),
            ood: ask,
            failure_tick: false,
            gated: false,
            gate_count: 3,
        };
        let v = vec![EpisodeVerdicts {
            name: "demo_0".into(),
            steps: vec![
                s(false, Reason::WarmingUp, None),
                s(true, Reason::Ood, Some(0.125)),
                s(false, Reason::None, Some(0.01)),
                s(true, Reason::UntrustedInput, None),
                s(false, Reason::None, Some(0.3)),
            ],
        }];
        let dir = std::env::temp_dir().join(format!("foresight-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("v.csv");
        write_csv(&path, &data, &v).unwrap();
        assert_eq!(read_csv(&path).unwrap(), v);
        std::fs::write(&path, "nope\n").unwrap();
        assert!(read_csv(&path).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
