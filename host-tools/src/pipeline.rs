//! The pieces the CLI chains together, and `foresight demo`: the whole pipeline on the built-in
//! task (generate -> train -> export -> shadow with the int8 core and the float monitor ->
//! metrics table -> plots).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use foresight_export::{
    CalibrationData, CalibrationEpisode, ExportOptions, ExportOutput, FloatModel, FloatMonitorConfig,
    OodThreshold,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::{Dataset, StepClass, action_mode, hdf5};
use crate::metrics::ShadowReport;
use crate::plot::{EpisodeTimeline, plot_episode};
use crate::shadow::{self, AlarmSource, EpisodeVerdicts, LeadTime};
use crate::sim::{self, SupervisorRules};
use crate::train::{self, TrainConfig, TrainOptions};

/// Calibration data and demo latents from a training dataset, then the bundle and its parity
/// report. Demo episodes (every step `action_modes == -1`) form the OOD bank.
pub fn export_from_dataset(
    model: &FloatModel,
    data: &Dataset,
    options: &ExportOptions,
) -> Result<ExportOutput> {
    let episode =
        |e: &crate::data::Episode| CalibrationEpisode { obs: e.obs.clone(), actions: e.actions.clone() };
    let demos: Vec<&crate::data::Episode> =
        data.episodes.iter().filter(|e| train::samples::is_demo(e)).collect();
    if demos.is_empty() {
        anyhow::bail!("the data has no demonstration episodes (action_modes -1) to build the OOD bank from");
    }
    // With an in-distribution OOD threshold, every `HELD_OUT_DEMO_EVERY`-th demonstration is
    // held out of the bank and the threshold is calibrated on it.
    let calibrate_alpha = matches!(options.ood_threshold, OodThreshold::InDistribution { .. })
        && demos.len() >= HELD_OUT_DEMO_EVERY;
    let held_out = |i: usize| calibrate_alpha && i % HELD_OUT_DEMO_EVERY == HELD_OUT_DEMO_EVERY - 1;
    let bank_demos: Vec<f32> = demos
        .iter()
        .enumerate()
        .filter(|&(i, _)| !held_out(i))
        .flat_map(|(_, e)| train::encode_frames(model, &e.obs))
        .collect();
    let calibration = CalibrationData {
        episodes: data.episodes.iter().map(episode).collect(),
        in_distribution: demos
            .iter()
            .enumerate()
            .filter(|&(i, _)| held_out(i))
            .map(|(_, e)| episode(e))
            .collect(),
    };
    Ok(foresight_export::export(model, &calibration, &bank_demos, options)?)
}

/// With [`OodThreshold::InDistribution`], one demonstration in this many is held out of the
/// bank to calibrate the OOD threshold on (fewer demonstrations than this: no calibration).
pub const HELD_OUT_DEMO_EVERY: usize = 5;

/// The export options of the CLI and the demo: the defaults, with the OOD threshold calibrated
/// on held-out demonstrations at the 99th percentile.
pub fn default_export_options() -> ExportOptions {
    ExportOptions { ood_threshold: OodThreshold::InDistribution { quantile: 0.99 }, ..Default::default() }
}

/// The float monitor's configuration that matches an export (same bank, ranges, hyperparameters,
/// including the chosen OOD threshold).
pub fn float_config(out: &ExportOutput) -> FloatMonitorConfig {
    FloatMonitorConfig {
        monitor: out.quantized.header.config,
        bank: out.bank.vectors.clone(),
        trusted: Some(out.calibration.trusted.clone()),
    }
}

/// Concatenates datasets with the same observation layout, renaming episodes `demo_0..`.
pub fn concat(parts: &[&Dataset]) -> Result<Dataset> {
    let first = parts.first().ok_or_else(|| anyhow!("no datasets"))?;
    let mut out = Dataset {
        obs_keys: first.obs_keys.clone(),
        action_dim: first.action_dim,
        episodes: Vec::new(),
        env_args: first.env_args.clone(),
    };
    for p in parts {
        if p.obs_keys != out.obs_keys || p.action_dim != out.action_dim {
            anyhow::bail!("datasets have different observation keys or action widths");
        }
        out.episodes.extend(p.episodes.iter().cloned());
    }
    for (i, e) in out.episodes.iter_mut().enumerate() {
        e.name = format!("demo_{i}");
    }
    Ok(out)
}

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
fn random_flags(like: &[Vec<bool>], seed: u64) -> Vec<Vec<bool>> {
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

/// `foresight demo` settings.
#[derive(Clone, Debug)]
pub struct DemoPlan {
    pub seed: u64,
    pub demos: usize,
    pub deploy: usize,
    pub held_out: usize,
    pub horizon: usize,
    pub demo_noise: f32,
    pub train: TrainConfig,
    pub export: ExportOptions,
    /// Held-out episodes the float monitor also runs on, and at most how many of their first steps
    /// (it runs the tick in f32, about 8x slower than the int8 core).
    pub float_episodes: usize,
    pub float_steps: usize,
    /// Episodes plotted.
    pub plots: usize,
}

impl DemoPlan {
    pub fn new(quick: bool, seed: u64) -> Self {
        let mut train = if quick { TrainConfig::quick() } else { TrainConfig::controller() };
        train.seed = seed;
        let mut export = default_export_options();
        // The parity run steps the float monitor too: bound its ticks.
        export.parity = Some(foresight_export::ParityOptions {
            max_ticks: if quick { 60 } else { 200 },
            ..Default::default()
        });
        if quick {
            export.bank_size = 1024;
        }
        Self {
            seed,
            demos: if quick { 16 } else { 40 },
            deploy: if quick { 24 } else { 60 },
            held_out: if quick { 8 } else { 20 },
            horizon: sim::HORIZON,
            demo_noise: 0.02,
            train,
            export,
            // The full demo shadows every held-out step with the float monitor too (about 4 min).
            float_episodes: if quick { 1 } else { usize::MAX },
            float_steps: if quick { 120 } else { usize::MAX },
            plots: if quick { 4 } else { 8 },
        }
    }
}

/// The first `n` steps of an episode (still a valid monitor input: the monitor only looks back).
fn truncated(e: &crate::data::Episode, n: usize) -> crate::data::Episode {
    let n = n.min(e.len());
    let (d, a) = (e.obs.len() / e.len().max(1), e.actions.len() / e.len().max(1));
    crate::data::Episode {
        name: e.name.clone(),
        obs: e.obs[..n * d].to_vec(),
        actions: e.actions[..n * a].to_vec(),
        action_modes: e.action_modes[..n].to_vec(),
        classes: e.classes[..n].to_vec(),
        rewards: e.rewards[..n].to_vec(),
        success: e.success,
    }
}

/// Prints a progress line: seconds since `t0` and the stage starting now.
pub(crate) fn stage(name: &str, t0: Instant) {
    eprintln!("[{:>6.1} s] {name}", t0.elapsed().as_secs_f64());
}

/// Creates `out/data` and `out/plots` (and `extra`) for a run.
pub(crate) fn create_run_dirs(out: &Path, extra: &[&str]) -> Result<()> {
    for d in ["data", "plots"].iter().chain(extra) {
        let d = out.join(d);
        std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
    }
    Ok(())
}

/// Writes `ds` to `out/data/name` and returns the path.
pub(crate) fn write_run_data(out: &Path, name: &str, ds: &Dataset) -> Result<PathBuf> {
    let p = out.join("data").join(name);
    hdf5::write(&p, ds, &Default::default()).with_context(|| format!("writing {}", p.display()))?;
    Ok(p)
}

/// Runs the demo into `out` and returns the printed report.
pub fn run_demo(out: &Path, plan: &DemoPlan) -> Result<String> {
    let t0 = Instant::now();
    create_run_dirs(out, &["model"])?;
    let rules = SupervisorRules::default();

    stage("generating demonstrations and supervised deployment episodes", t0);
    let demos = sim::generate_demos(plan.demos, plan.seed, plan.demo_noise, plan.horizon);
    let deploy = sim::generate_supervised(plan.deploy, plan.seed ^ 0xD1, rules, plan.horizon);
    let held_out = sim::generate_supervised(plan.held_out, plan.seed ^ 0xE7A1, rules, plan.horizon);
    let write = |name: &str, ds: &Dataset| write_run_data(out, name, ds);
    write("demos.hdf5", &demos)?;
    write("deploy.hdf5", &deploy)?;
    let held_path = write("held_out.hdf5", &held_out)?;
    let train_data = concat(&[&demos, &deploy])?;
    let interventions: usize =
        held_out.episodes.iter().map(|e| crate::labels::intervention_starts(&e.action_modes).len()).sum();

    stage("training encoder + dynamics + policy, then the classifier", t0);
    let opts = TrainOptions {
        progress: true,
        checkpoint_dir: Some(out.join("model").join("checkpoints")),
        ..Default::default()
    };
    let trained = train::train_with(&train_data, &plan.train, &opts)?;
    let model_path = out.join("model").join("model.json");
    shadow::write_text(&model_path, &serde_json::to_string(&trained.model)?)?;
    shadow::write_text(
        &out.join("model").join("train_report.json"),
        &serde_json::to_string_pretty(&trained.report)?,
    )?;

    stage("exporting the int8 bundle (calibration, demo bank, parity)", t0);
    let exported = export_from_dataset(&trained.model, &train_data, &plan.export)?;
    let bundle_path = out.join("monitor.fsb");
    exported.save(&bundle_path)?;

    stage("shadowing held-out episodes with the int8 core", t0);
    let t_int8 = Instant::now();
    let int8 = shadow::run_int8(&exported.bundle_bytes, &held_out)?;
    let int8_s = t_int8.elapsed().as_secs_f64();
    let ticks: usize = int8.iter().map(|v| v.steps.len()).sum();
    shadow::write_csv(&out.join("verdicts_int8.csv"), &held_out, &int8)?;

    stage("shadowing the first held-out episodes with the float monitor", t0);
    let n_float = plan.float_episodes.min(held_out.episodes.len());
    let float_subset = Dataset {
        episodes: held_out.episodes[..n_float].iter().map(|e| truncated(e, plan.float_steps)).collect(),
        ..held_out.clone()
    };
    let int8_subset: Vec<EpisodeVerdicts> = int8[..n_float]
        .iter()
        .map(|v| EpisodeVerdicts {
            name: v.name.clone(),
            steps: v.steps.iter().take(plan.float_steps).copied().collect(),
        })
        .collect();
    let t_float = Instant::now();
    let float = shadow::run_float(&trained.model, &float_config(&exported), &float_subset);
    let float_s = t_float.elapsed().as_secs_f64();
    let (agreement, alarm_iou) = shadow::alarm_agreement(&int8_subset, &float);

    stage("metrics and plots", t0);
    let verdict_flags: Vec<Vec<bool>> = int8.iter().map(|v| v.flags(AlarmSource::Verdict)).collect();
    let rows = vec![
        method_row("foresight int8", &held_out, &verdict_flags),
        method_row(
            "OOD test alone (baseline)",
            &held_out,
            &int8.iter().map(|v| v.flags(AlarmSource::OodOnly)).collect::<Vec<_>>(),
        ),
        method_row(
            "failure gate alone",
            &held_out,
            &int8.iter().map(|v| v.flags(AlarmSource::FailureOnly)).collect::<Vec<_>>(),
        ),
        method_row("random, same alarm count", &held_out, &random_flags(&verdict_flags, plan.seed)),
    ];
    let float_rows = vec![
        method_row(
            "foresight int8",
            &float_subset,
            &int8_subset.iter().map(|v| v.flags(AlarmSource::Verdict)).collect::<Vec<_>>(),
        ),
        method_row(
            "foresight float",
            &float_subset,
            &float.iter().map(|v| v.flags(AlarmSource::Verdict)).collect::<Vec<_>>(),
        ),
    ];
    let cfg = exported.quantized.header.config;
    let mut plotted = Vec::new();
    // Episodes with interventions first: they are the interesting ones.
    let mut order: Vec<usize> = (0..held_out.episodes.len()).collect();
    order.sort_by_key(|&i| crate::labels::intervention_starts(&held_out.episodes[i].action_modes).is_empty());
    for &i in order.iter().take(plan.plots) {
        let ep = &held_out.episodes[i];
        let other = None;
        let title = format!("held-out {} ({})", ep.name, if ep.success { "success" } else { "failure" });
        let path = out.join("plots").join(format!("{}.png", ep.name));
        plot_episode(&path, &timeline(title, ep, &int8[i], &cfg, other))?;
        plotted.push(path);
    }

    let mut report = String::new();
    let _ = writeln!(report, "Foresight demo: built-in peg insertion, seed {}", plan.seed);
    let _ = writeln!(
        report,
        "data: {} demos, {} supervised deployment episodes for training, {} held out ({} ticks, {} interventions)",
        demos.episodes.len(),
        deploy.episodes.len(),
        held_out.episodes.len(),
        ticks,
        interventions
    );
    let _ = writeln!(
        report,
        "monitor: N = {} futures, l = {} steps, alpha = {:.4}, beta = {}, K = {} of P = {}; bundle {} bytes",
        cfg.futures,
        cfg.horizon,
        cfg.ood_threshold,
        cfg.failure_threshold,
        cfg.gate_count,
        cfg.gate_window,
        exported.bundle_bytes.len()
    );
    let o = &exported.report.ood_threshold;
    if o.ticks > 0 {
        let _ = writeln!(
            report,
            "OOD threshold: alpha = max(paper {}, P{:.0} {:.4} of {} held-out demonstration ticks); {:.1} % of those ticks exceed the paper's alpha",
            o.configured,
            100.0 * o.quantile,
            o.score_at_quantile,
            o.ticks,
            100.0 * o.above_configured
        );
    }
    let p = &exported.report.parity.summary;
    let _ = writeln!(
        report,
        "export parity (calibration episodes, {} ticks): verdict agreement {:.4}, alarm IOU {:.4}",
        p.ticks, p.verdict_agreement, p.alarm_iou
    );
    let untrusted = int8
        .iter()
        .flat_map(|v| &v.steps)
        .filter(|s| s.reason == foresight_core::monitor::Reason::UntrustedInput)
        .count();
    let _ = writeln!(
        report,
        "untrusted-input ticks (outside the calibrated range; they ask for help): {untrusted}"
    );
    let _ = writeln!(
        report,
        "\nshadowing, all {} held-out episodes (int8 core, {:.1} ms/tick):",
        held_out.episodes.len(),
        1e3 * int8_s / ticks.max(1) as f64
    );
    report.push_str(&format_table(&rows));
    let float_ticks: usize = float.iter().map(|v| v.steps.len()).sum();
    let _ = writeln!(
        report,
        "\nint8 vs float on {} of {n_float} held-out episode(s) ({float_ticks} ticks, float {:.1} ms/tick): alarm agreement {:.4}, alarm IOU {:.4}",
        if plan.float_steps == usize::MAX {
            "every step".to_string()
        } else {
            format!("the first {} steps", plan.float_steps)
        },
        1e3 * float_s / float_ticks.max(1) as f64,
        agreement,
        alarm_iou
    );
    report.push_str(&format_table(&float_rows));
    let _ = writeln!(
        report,
        "\nIOU, DCI: per-episode means over episodes where defined; (p): pooled over all steps."
    );
    let _ = writeln!(
        report,
        "anticipated: interventions with an alarm within {LEAD_WINDOW} steps before their start; mean lead in steps."
    );
    let _ = writeln!(report, "\nfiles in {}:", out.display());
    let _ =
        writeln!(report, "  {} (float model), {} (int8 bundle)", model_path.display(), bundle_path.display());
    let _ = writeln!(report, "  {} (held-out data), verdicts_int8.csv, report.txt", held_path.display());
    for p in &plotted {
        let _ = writeln!(report, "  {}", p.display());
    }
    let _ = writeln!(report, "total time {:.1} s", t0.elapsed().as_secs_f64());
    shadow::write_text(&out.join("report.txt"), &report)?;
    Ok(report)
}
