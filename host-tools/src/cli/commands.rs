//! What each `foresight` command does (parsing is in `cli/mod.rs`).

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use foresight_export::{ExportOptions, FloatModel, OodThreshold};

use super::{
    BenchSimArgs, CompareArgs, DemoArgs, EpisodeKind, EvalArgs, ExportArgs, GenerateArgs, MonitorArg,
    MonitorArgs, PolicyModeArg, RobotArg, RoundsArgs, TrainArgs,
};
use crate::data::{Dataset, StepClass, action_mode, hdf5, keys};
use crate::pipeline::{self, DemoPlan};
use crate::plot::plot_episode;
use crate::shadow::{self, AlarmSource};
use crate::sim::{self, SupervisorRules};
use crate::train::{TrainConfig, TrainOptions};

fn read_data(path: &Path, keys: Option<Vec<String>>) -> Result<Dataset> {
    // Plain robomimic demo files have no action_modes: their steps are demonstrations.
    let opts = hdf5::ReadOptions {
        obs_keys: keys,
        default_action_mode: Some(action_mode::DEMO),
        ..Default::default()
    };
    Ok(hdf5::read(path, &opts)?)
}

fn read_all(paths: &[std::path::PathBuf], keys: Option<Vec<String>>) -> Result<Dataset> {
    let parts = paths.iter().map(|p| read_data(p, keys.clone())).collect::<Result<Vec<_>>>()?;
    pipeline::concat(&parts.iter().collect::<Vec<_>>())
}

/// Reads training data with `keys`; where a raw key holds a quaternion whose stored sign flips
/// ([`keys::flipping_quaternions`]), says so and reads it again with those blocks sign-free, unless
/// `raw_quaternions`. Returns the data and the keys it was read with (which every later read of
/// the same episodes' kind must use: a model records them).
fn read_training(
    read: impl Fn(Option<Vec<String>>) -> Result<Dataset>,
    keys: Option<Vec<String>>,
    raw_quaternions: bool,
) -> Result<(Dataset, Option<Vec<String>>)> {
    let data = read(keys.clone())?;
    let found = keys::flipping_quaternions(&data);
    if raw_quaternions || found.is_empty() {
        return Ok((data, keys));
    }
    let names: Vec<String> = data.obs_keys.iter().map(|k| k.name.clone()).collect();
    for f in &found {
        println!(
            "{}",
            f.describe(&data, "fed sign-free as a 6-D rotation (--raw-quaternions keeps them as stored)")
        );
    }
    let keys = Some(keys::with_rot6(&names, &found));
    Ok((read(keys.clone())?, keys))
}

fn read_model(path: &Path) -> Result<FloatModel> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let model: FloatModel =
        serde_json::from_str(&text).with_context(|| format!("{}: not a float model", path.display()))?;
    model.check().with_context(|| format!("{}", path.display()))?;
    Ok(model)
}

fn read_bundle(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("reading {}", path.display()))
}

/// What the CLI reads from a bundle's validated contents.
struct BundleFacts {
    obs_keys: Vec<String>,
    config: foresight_core::config::MonitorConfig,
}

/// Validates `bytes` (read from `path`) as a bundle.
fn loaded(path: &Path, bytes: &[u8]) -> Result<BundleFacts> {
    let aligned = foresight_export::AlignedBytes::new(bytes);
    let b = foresight_core::bundle::Bundle::load(aligned.as_slice())
        .map_err(|e| anyhow!("{}: bundle does not load: {e:?}", path.display()))?;
    Ok(BundleFacts { obs_keys: b.obs_keys().map(|(k, _)| k.to_string()).collect(), config: *b.config() })
}

pub fn demo(a: DemoArgs) -> Result<()> {
    let plan = DemoPlan::new(a.quick, a.seed);
    let report = pipeline::run_demo(&a.out, &plan)?;
    println!("{report}");
    Ok(())
}

pub fn rounds(a: RoundsArgs) -> Result<()> {
    let mut plan = crate::rounds::RoundsPlan::new(a.quick, a.seed);
    plan.robot = match a.robot {
        RobotArg::Learned => crate::rounds::RobotKind::Learned,
        RobotArg::Scripted => crate::rounds::RobotKind::Scripted,
    };
    plan.mode_rule = a.policy_mode.map_or(plan.mode_rule, mode_rule);
    plan.monitor = a.monitor.map_or(plan.monitor, monitor_kind);
    let mut task = crate::rounds::BuiltinTask::default();
    let report = crate::rounds::run_rounds(&mut task, &a.out, &plan)?;
    println!("{report}");
    Ok(())
}

fn monitor_kind(m: MonitorArg) -> crate::rounds::MonitorKind {
    monitor_at(m, crate::baselines::thresholds::RULE_RATE)
}

/// `m` with the rule at false-alarm `rate`.
fn monitor_at(m: MonitorArg, rate: f64) -> crate::rounds::MonitorKind {
    match m {
        MonitorArg::Paper => crate::rounds::MonitorKind::Paper,
        MonitorArg::Calibrated => crate::rounds::MonitorKind::Calibrated { rate },
        MonitorArg::Trees => crate::rounds::MonitorKind::TreeHead { rate },
    }
}

/// Refuses a `--continue-stalls` tolerance that is not a positive number.
fn check_tolerance(stalls: Option<f32>) -> Result<()> {
    match stalls {
        Some(t) if !(t.is_finite() && t > 0.0) => bail!("--continue-stalls {t} is not a positive tolerance"),
        _ => Ok(()),
    }
}

/// Refuses a false-alarm rate outside (0, 1).
fn check_rate(rate: f64) -> Result<()> {
    if !(rate > 0.0 && rate < 1.0) {
        bail!("--rate {rate} is not in (0, 1)");
    }
    Ok(())
}

fn mode_rule(m: PolicyModeArg) -> crate::policy::ModeRule {
    match m {
        PolicyModeArg::Likely => crate::policy::ModeRule::MostLikely,
        PolicyModeArg::Sampled => crate::policy::ModeRule::Sampled,
    }
}

pub fn bench_sim(a: BenchSimArgs) -> Result<()> {
    let mut plan = crate::rounds::RoundsPlan::robosuite(a.quick, a.seed);
    plan.episodes = a.episodes.unwrap_or(plan.episodes);
    plan.demos = a.demos.unwrap_or(plan.demos);
    plan.raw_quaternions = a.raw_quaternions;
    if a.still_labels {
        plan.still_labels = Some(crate::rounds::STILL_TOLERANCE);
    }
    if a.continue_stalls {
        plan.stalls = Some(crate::rounds::STILL_TOLERANCE);
    }
    plan.policy_trials = a.policy_trials.unwrap_or(plan.policy_trials);
    if plan.policy_trials > 0 && plan.train.policy.snapshot_every.is_none() {
        // Trials need candidates: snapshots at each quarter of the policy stage.
        plan.train.policy.snapshot_every = Some(plan.train.policy.epochs.div_ceil(4).max(1));
        if let Some(r) = plan.retrain.as_mut() {
            r.snapshot_every = Some(r.policy_epochs.div_ceil(3).max(1));
        }
    }
    if a.from_scratch {
        plan.retrain = None;
    }
    plan.mode_rule = a.policy_mode.map_or(plan.mode_rule, mode_rule);
    plan.monitor = a.monitor.map_or(plan.monitor, monitor_kind);
    let setup = crate::robosuite::BridgeSetup::default_paths(a.supervisor, 400);
    let server = crate::robosuite::SimServer::start(&setup)?;
    let mut task = crate::rounds::RobosuiteTask { server };
    let report = crate::rounds::run_rounds(&mut task, &a.out, &plan)?;
    task.server.close()?;
    println!("{report}");
    Ok(())
}

pub fn data_info(path: &Path) -> Result<()> {
    let info = hdf5::info(path)?;
    println!("{}: {} demos, {} steps", path.display(), info.demos.len(), info.steps);
    if let Some(t) = info.total_attr {
        println!("data.total = {t}");
    }
    if let Some(env) = &info.env_args {
        println!("data.env_args = {env}");
    }
    if let Some(first) = info.demos.first() {
        println!("datasets of {first}:");
        for k in &info.first_demo_keys {
            println!("  {:<36} {:?} {}", k.key, k.shape, k.dtype);
        }
    }
    for (name, n) in &info.masks {
        println!("mask/{name}: {n} demos");
    }
    let ds = read_data(path, None)?;
    let mut counts = [0usize; 3];
    let mut modes = std::collections::BTreeMap::<i8, usize>::new();
    for e in &ds.episodes {
        for c in &e.classes {
            counts[*c as usize] += 1;
        }
        for m in &e.action_modes {
            *modes.entry(*m).or_default() += 1;
        }
    }
    let keys: Vec<String> = ds.obs_keys.iter().map(|k| format!("{} ({})", k.name, k.width)).collect();
    println!("observation keys (concatenated, {} wide): {}", ds.obs_dim(), keys.join(", "));
    println!("action width: {}", ds.action_dim);
    println!("action_modes: {modes:?}");
    println!(
        "labels: {} normal, {} pre-intervention, {} intervention; {} successful episodes",
        counts[StepClass::Normal as usize],
        counts[StepClass::PreIntervention as usize],
        counts[StepClass::Intervention as usize],
        ds.episodes.iter().filter(|e| e.success).count()
    );
    Ok(())
}

pub fn generate(a: GenerateArgs) -> Result<()> {
    let ds = match a.kind {
        EpisodeKind::Demos => sim::generate_demos(a.episodes, a.seed, 0.02, sim::HORIZON),
        EpisodeKind::Supervised => {
            sim::generate_supervised(a.episodes, a.seed, SupervisorRules::default(), sim::HORIZON)
        }
        EpisodeKind::Robot => sim::generate_robot(a.episodes, a.seed, sim::HORIZON),
    };
    hdf5::write(&a.out, &ds, &Default::default())?;
    let steps: usize = ds.episodes.iter().map(|e| e.len()).sum();
    let ok = ds.episodes.iter().filter(|e| e.success).count();
    println!("wrote {}: {} episodes, {steps} steps, {ok} successful", a.out.display(), ds.episodes.len());
    Ok(())
}

/// The training configuration of a TOML file or a preset, with the seed overridden if given.
fn train_config(config: Option<&Path>, preset: &str, seed: Option<u64>) -> Result<TrainConfig> {
    let mut cfg = match config {
        Some(p) => TrainConfig::from_toml_file(p)?,
        None => TrainConfig::preset(preset)?,
    };
    if let Some(s) = seed {
        cfg.seed = s;
    }
    Ok(cfg)
}

pub fn train(a: TrainArgs) -> Result<()> {
    let cfg = train_config(a.config.as_deref(), &a.preset, a.seed)?;
    let (data, _) = read_training(|k| read_all(&a.data, k), a.keys.clone(), a.raw_quaternions)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let opts = TrainOptions {
        progress: true,
        checkpoint_dir: Some(a.out.join("checkpoints")),
        resume: true,
        ..Default::default()
    };
    let out = crate::train::train_with(&data, &cfg, &opts)?;
    let model_path = out.save(&a.out)?;
    let plots = crate::plot::plot_training(&a.out.join("plots"), &out.report)?;
    println!("wrote {} ({} episodes, preset {})", model_path.display(), data.episodes.len(), cfg.preset);
    println!(
        "kept world-model epoch {}, classifier epoch {} (of {} and {} run); curves in {}",
        out.report.world_model_best_epoch.map_or("-".into(), |e| (e + 1).to_string()),
        out.report.classifier_best_epoch.map_or("-".into(), |e| (e + 1).to_string()),
        out.report.world_model.len(),
        out.report.classifier.len(),
        plots.first().and_then(|p| p.parent()).map_or("-".into(), |p| p.display().to_string())
    );
    if let Some(m) = &out.report.machine {
        println!("trained on {m} (bit-reproducible on a machine like it; see the report's `machine`)");
    }
    Ok(())
}

pub fn compare(a: CompareArgs) -> Result<()> {
    let cfg = train_config(a.config.as_deref(), &a.preset, a.seed)?;
    check_rate(a.rate)?;
    check_tolerance(a.continue_stalls)?;
    let read = |k| crate::baselines::read(&a.train, k);
    let (train_data, keys) = match &a.model {
        // A trained model reads the keys it was trained on (sign-free quaternions included).
        Some(dir) => {
            let keys: Vec<String> =
                read_model(&dir.join("model.json"))?.obs_keys.iter().map(|k| k.name.clone()).collect();
            let bare = keys.iter().map(|k| k.split('@').next().unwrap_or(k));
            if let Some(given) = &a.keys
                && *given != keys
                && given.iter().map(String::as_str).ne(bare)
            {
                bail!("--keys differ from the keys of the model in {}: {}", dir.display(), keys.join(","));
            }
            (read(Some(keys.clone()))?, Some(keys))
        }
        None => read_training(read, a.keys.clone(), a.raw_quaternions)?,
    };
    let opts = crate::baselines::CompareOptions {
        train_data,
        test_data: crate::baselines::read(&a.test, keys)?,
        out: a.out.clone(),
        model_dir: a.model,
        train: cfg,
        rate: a.rate,
        float_episodes: a.float_episodes,
        baseline_fit: crate::baselines::nets::Fit { epochs: a.baseline_epochs, ..Default::default() },
        pato_samples: a.pato_samples,
        stalls: a.continue_stalls,
        progress: true,
    };
    let (text, _) = crate::baselines::run_compare(&opts)?;
    print!("{text}");
    let out = a.out.display();
    println!("wrote {out}/table3.{{txt,md,json}}, {out}/alarms_by_rule.csv and {out}/plots/");
    Ok(())
}

pub fn export(a: ExportArgs) -> Result<()> {
    let model = read_model(&a.model)?;
    let keys = model.obs_keys.iter().map(|k| k.name.clone()).collect();
    let data = read_all(&a.data, Some(keys))?;
    if !(0.0..=1.0).contains(&a.ood_quantile) {
        bail!("--ood-quantile {} is not in [0, 1]", a.ood_quantile);
    }
    // The rule's rate, the tree head or not, and the split to calibrate on; read before the long
    // export, so that a missing or mismatched report fails at once.
    check_tolerance(a.continue_stalls)?;
    let by_rule = match monitor_at(a.monitor, a.rate).by_rule() {
        Some((rate, trees)) => {
            check_rate(rate)?;
            let dir = a.model.parent().unwrap_or(Path::new("."));
            let report = crate::train::TrainReport::read(dir).map_err(|e| {
                anyhow!(
                    "{e:#} (--monitor paper keeps the paper's fixed thresholds and needs no training report)"
                )
            })?;
            let split = crate::baselines::training_split(&report, &data).map_err(|e| {
                anyhow!("{}: {e} (--monitor paper keeps the paper's fixed thresholds)", a.model.display())
            })?;
            Some((rate, trees, split))
        }
        None => None,
    };
    let ood_threshold = if a.ood_quantile > 0.0 {
        OodThreshold::InDistribution { quantile: a.ood_quantile }
    } else {
        OodThreshold::Configured
    };
    let options = ExportOptions { bank_size: a.bank, ood_threshold, ..pipeline::default_export_options() };
    let mut out = pipeline::export_from_dataset(&model, &data, &options)?;
    println!("{}", out.report);
    let mut note = a.out.as_os_str().to_owned();
    note.push(".calibration.txt");
    let note = std::path::PathBuf::from(note);
    if let Some((rate, trees, split)) = &by_rule {
        let params = crate::tree_head::TreeHeadParams { stalls: a.continue_stalls, ..Default::default() };
        let m =
            crate::baselines::calibrated_monitor(&out, &data, split, *rate, trees.then_some(&params), true)?;
        let exported = out.quantized.header.config;
        let text = format!(
            "deployed: {}\nthe parity report ({}.parity.json) checks the int8 networks against the float ones as exported, before this calibration: the BiLSTM classifier's verdicts at alpha {:.4}, beta {} and K {} of P {}{}\n",
            m.summary,
            a.out.display(),
            exported.ood_threshold,
            exported.failure_threshold,
            exported.gate_count,
            exported.gate_window,
            if *trees {
                "; the tree head is fitted on the core's own integers and has no float twin"
            } else {
                ""
            }
        );
        print!("{text}");
        shadow::write_text(&note, &text)?;
        out.bundle_bytes = m.bundle;
        out.quantized = m.model;
    } else if note.exists() {
        // A note of an earlier export to the same path would describe another bundle.
        std::fs::remove_file(&note).with_context(|| format!("removing {}", note.display()))?;
    }
    let report = out.save(&a.out)?;
    println!("wrote {} and {}", a.out.display(), report.display());
    Ok(())
}

pub fn inspect(path: &Path) -> Result<()> {
    let bytes = read_bundle(path)?;
    match foresight_export::inspect(&bytes) {
        Ok(r) => {
            println!("{r}");
            Ok(())
        }
        Err(e) => Err(anyhow!("{}: {e}", path.display())),
    }
}

pub fn monitor(a: MonitorArgs) -> Result<()> {
    let bytes = read_bundle(&a.bundle)?;
    let keys = loaded(&a.bundle, &bytes)?.obs_keys;
    let data = read_data(&a.data, Some(keys))?;
    let verdicts = shadow::run_int8(&bytes, &data)?;
    shadow::write_csv(&a.out, &data, &verdicts)?;
    let steps: usize = verdicts.iter().map(|v| v.steps.len()).sum();
    let asks: usize = verdicts.iter().flat_map(|v| &v.steps).filter(|s| s.ask_for_help).count();
    println!("wrote {}: {} episodes, {steps} steps, help asked on {asks}", a.out.display(), verdicts.len());
    Ok(())
}

pub fn eval(a: EvalArgs) -> Result<()> {
    let verdicts = shadow::read_csv(&a.verdicts)?;
    let data = read_data(&a.data, None)?;
    let pairs = shadow::align(&data, &verdicts)?;
    if pairs.is_empty() {
        bail!("{}: no verdicts", a.verdicts.display());
    }
    let subset = Dataset { episodes: pairs.iter().map(|(e, _)| (*e).clone()).collect(), ..data.clone() };
    let aligned: Vec<_> = pairs.iter().map(|(_, v)| v.clone()).collect();
    std::fs::create_dir_all(a.out.join("plots")).with_context(|| format!("creating {}", a.out.display()))?;
    let sources = [
        ("ask_for_help", AlarmSource::Verdict),
        ("OOD or gated failure", AlarmSource::Prediction),
        ("OOD test alone", AlarmSource::OodOnly),
        ("failure gate alone", AlarmSource::FailureOnly),
    ];
    let flags: Vec<Vec<Vec<bool>>> =
        sources.iter().map(|(_, src)| aligned.iter().map(|v| v.flags(*src)).collect()).collect();
    let rows: Vec<pipeline::MethodRow> =
        sources.iter().zip(&flags).map(|((name, _), f)| pipeline::method_row(name, &subset, f)).collect();
    let stats = crate::metrics::RoundStats::of_episodes(subset.episodes.iter());
    let mut text = pipeline::format_table(&rows);
    text.push_str(
        "where the alarm steps fall: in the label's window before a takeover / earlier, in a run \
         that lasts until the takeover / other robot steps / while a human drives\n",
    );
    for ((name, _), f) in sources.iter().zip(&flags) {
        let w = shadow::alarm_steps(&subset.episodes, f);
        text.push_str(&format!("  {name}: {} / {} / {} / {}\n", w.hits, w.early, w.other, w.human));
    }
    text.push_str(&format!(
        "success rate {:.3}, Normalized ROHE {:.3} ({} human steps of {})\n",
        stats.success_rate(),
        stats.normalized_rohe(),
        stats.human_steps,
        stats.total_steps
    ));
    // Thresholds are not in the CSV: the bundle's if given, else the paper's defaults.
    let cfg = match &a.bundle {
        Some(p) => loaded(p, &read_bundle(p)?)?.config,
        None => foresight_core::config::MonitorConfig::default(),
    };
    for (ep, v) in &pairs {
        let path = a.out.join("plots").join(format!("{}.png", ep.name));
        plot_episode(&path, &pipeline::timeline(ep.name.clone(), ep, v, &cfg, None))?;
    }
    shadow::write_text(&a.out.join("metrics.txt"), &text)?;
    print!("{text}");
    println!("wrote {} and {} plots", a.out.join("metrics.txt").display(), pairs.len());
    Ok(())
}
