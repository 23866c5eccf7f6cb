//! `foresight demo`: the whole pipeline on the built-in task.

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use anyhow::Result;
use foresight_export::ExportOptions;

use super::table::random_flags;
use super::{
    LEAD_WINDOW, concat, create_run_dirs, default_export_options, export_from_dataset, float_config,
    format_table, method_row, stage, timeline, write_run_data,
};
use crate::data::Dataset;
use crate::plot::plot_episode;
use crate::shadow::{self, AlarmSource, EpisodeVerdicts};
use crate::sim::{self, SupervisorRules};
use crate::train::{self, TrainConfig, TrainOptions};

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
    let model_path = trained.save(&out.join("model"))?;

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

    // The monitor `foresight export` deploys by default: the tree head, every threshold by the
    // rule on the training split's validation episodes (none of the held-out ones).
    stage("fitting the tree head on the core's tree views, thresholds by the rule (validation episodes)", t0);
    let fit_deployed = || -> Result<(String, Vec<EpisodeVerdicts>)> {
        let split = crate::baselines::training_split(&trained.report, &train_data)?;
        let rate = crate::baselines::thresholds::RULE_RATE;
        let m = crate::baselines::calibrated_monitor(
            &exported,
            &train_data,
            &split,
            rate,
            Some(&Default::default()),
            true,
        )?;
        foresight_export::write_bundle_atomic(&out.join("monitor_trees.fsb"), &m.bundle)?;
        let v = shadow::run_int8(&m.bundle, &held_out)?;
        shadow::write_csv(&out.join("verdicts_int8_trees.csv"), &held_out, &v)?;
        Ok((m.summary, v))
    };
    // The rest of the demo does not need it: a failure is reported, not fatal.
    let deployed = fit_deployed().map_err(|e| format!("{e:#}"));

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
    let mut rows = vec![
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
    if let Ok((_, v)) = &deployed {
        for (name, source) in [
            ("tree head by the rule", AlarmSource::Verdict),
            ("... failure gate alone", AlarmSource::FailureOnly),
        ] {
            rows.push(method_row(name, &held_out, &v.iter().map(|e| e.flags(source)).collect::<Vec<_>>()));
        }
    }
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
    let _ = match &deployed {
        Ok((summary, _)) => {
            writeln!(report, "tree head (monitor_trees.fsb, what `foresight export` deploys): {summary}")
        }
        Err(why) => writeln!(report, "tree head: not fitted ({why})"),
    };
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
    if deployed.is_ok() {
        let _ = writeln!(report, "  monitor_trees.fsb (the tree head by the rule), verdicts_int8_trees.csv");
    }
    let _ = writeln!(report, "  {} (held-out data), verdicts_int8.csv, report.txt", held_path.display());
    for p in &plotted {
        let _ = writeln!(report, "  {}", p.display());
    }
    let _ = writeln!(report, "total time {:.1} s", t0.elapsed().as_secs_f64());
    shadow::write_text(&out.join("report.txt"), &report)?;
    Ok(report)
}
