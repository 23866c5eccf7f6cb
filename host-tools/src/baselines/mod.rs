//! The paper's Table III on any labelled robomimic data: the monitor against the baselines,
//! each with its threshold set by one rule on training data (`thresholds`), on held-out
//! supervised episodes (`foresight compare`).
//!
//! Methods:
//! - the monitor, int8 core and float reference, its verdict and its two ablations (the OOD test
//!   alone, the gated failure test alone), with beta and K-of-P calibrated on the validation
//!   episodes; and the int8 monitor at the paper's fixed beta 0.6 and 5 of 10, for reference;
//! - two plain learned classifiers on the same 10-step window, without imagination: an MLP on the
//!   stacked window ([`window`]) and gradient-boosted trees on the present and its changes at
//!   lags 1, 3, 5 and 10 ([`lags`]);
//! - the same trees on the monitor's own latents, the observations and imagined futures (float,
//!   the int8 tree head's candidates), and without the imagination ([`imagined_trees`]): what
//!   imagining adds, head for head;
//!   and both again with the latents rounded to the bundle's int8 grid (what the rounding
//!   costs the int8 tree head);
//! - ThriftyDAgger ([`thrifty`]), PATO and MoMaRT ([`cvae`], [`pato_scores`], [`momart_scores`]);
//! - alarming on every step.
//!
//! The training file is split by episode into the monitor's training and validation episodes
//! (the same split `foresight train` makes, recorded in its report); every baseline trains on
//! the same training episodes and selects its epoch and sets its thresholds on the validation
//! ones. The test file is read only to score. Two paired tables set every method against the
//! tree head and the monitor's rows against the strongest plain classifier; a last table
//! compares every method at the monitor's alarm rate on the test episodes (set from each
//! method's own scores, label-free).

mod calibrate;
pub mod cvae;
pub mod features;
pub mod gbt;
pub mod imagined_trees;
pub mod lags;
pub mod nets;
mod report;
pub mod thresholds;
pub mod thrifty;
pub mod window;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use foresight_core::config::MonitorConfig;
use foresight_core::format::FAILURE_CLASS;
use foresight_export::FloatModel;
use foresight_export::quantize::QuantModel;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::data::{Dataset, Episode};
use crate::metrics::{Bootstrap, DciCounts, EpisodeShadow, Interval, IouCounts, ShadowReport};
use crate::pipeline;
use crate::shadow::{self, AlarmSource, EpisodeVerdicts};
use crate::train::{self, Split, TrainConfig, TrainOptions, TrainReport};
use crate::tree_head;
use calibrate::failure_scores;
use report::{render_markdown, render_text};
use thresholds::{GateChoice, Scores};

/// What `foresight compare` runs.
#[derive(Clone, Debug)]
pub struct CompareOptions {
    pub train_data: Dataset,
    pub test_data: Dataset,
    pub out: PathBuf,
    /// A `foresight train` output directory to reuse (model.json and train_report.json); None:
    /// train with `train` into `out/model`.
    pub model_dir: Option<PathBuf>,
    pub train: TrainConfig,
    /// The target false-alarm rate on nominal validation steps (the one rule).
    pub rate: f64,
    /// Run the float monitor on the first this many test episodes (None: all).
    pub float_episodes: Option<usize>,
    pub baseline_fit: nets::Fit,
    /// Prior samples per step of PATO's goal variance.
    pub pato_samples: usize,
    /// The tree heads' training stalls continued within this tolerance
    /// ([`tree_head::continue_stalls`]); None fits on the episodes as they are.
    pub stalls: Option<f32>,
    pub progress: bool,
}

/// One method's result on the test episodes.
#[derive(Clone, Debug, Serialize)]
pub struct MethodResult {
    pub method: String,
    /// The thresholds, as text.
    pub thresholds: String,
    /// Alarms on the nominal validation steps (what the rule fixes), when set by the rule.
    pub val_nominal_rate: Option<f64>,
    pub test_alarm_rate: f64,
    pub iou: Option<f64>,
    pub iou_pooled: Option<f64>,
    pub dci: Option<f64>,
    pub dci_pooled: Option<f64>,
    /// The pooled IOU's 95 % bootstrap interval over the test episodes
    /// ([`crate::metrics::Bootstrap`]).
    pub iou_pooled_interval: Option<Interval>,
    /// The pooled DCI's, over the same resamples.
    pub dci_pooled_interval: Option<Interval>,
    /// The takeovers with an alarm in the [`pipeline::LEAD_WINDOW`] steps before them, and how
    /// long before each the alarm run began ([`shadow::lead_time`], as `demo` reports it).
    pub lead: shadow::LeadTime,
    /// Where the test alarm steps fall: early warnings apart from false alarms
    /// ([`shadow::alarm_steps`]).
    pub alarm_steps: shadow::AlarmSteps,
    /// Per test episode, for the paired intervals of [`Comparison::paired`] and
    /// [`Comparison::paired_plain`].
    #[serde(skip)]
    pub counts: Vec<IouCounts>,
    #[serde(skip)]
    pub dci_counts: Vec<DciCounts>,
    /// The test alarms, per episode and step ([`write_alarms_csv`]).
    #[serde(skip)]
    pub flags: Vec<Vec<bool>>,
}

/// One method's pooled IOU against the reference method's, paired over the test episodes.
#[derive(Clone, Debug, Serialize)]
pub struct PairedDifference {
    pub method: String,
    /// `IOU(p)` of the method minus the reference's, on all test episodes.
    pub difference: Option<f64>,
    pub interval: Option<Interval>,
    /// `DCI(p)` of the method minus the reference's (below 0: the method is the closer).
    pub dci_difference: Option<f64>,
    pub dci_interval: Option<Interval>,
}

/// The name of the row that [`Comparison::paired`] compares every method with: the monitor
/// `bench-sim` deploys.
pub const PAIRED_REFERENCE: &str = "Foresight int8, tree head";

/// How a plain classifier's row ends: a baseline on the monitor's history, without imagination
/// (the test of what imagining adds).
pub const PLAIN_MARK: &str = "(no imagination)";

/// How the int8 monitor's rows begin (either head, its ablations, the paper's beta and gate,
/// every request).
pub const MONITOR_PREFIX: &str = "Foresight int8";

/// Each of `rows` but `reference` against `reference`, paired over the test episodes.
fn paired<'a>(
    reference: &MethodResult,
    rows: impl Iterator<Item = &'a MethodResult>,
) -> Vec<PairedDifference> {
    let b = Bootstrap::default();
    rows.filter(|r| r.method != reference.method)
        .map(|r| PairedDifference {
            method: r.method.clone(),
            difference: r.iou_pooled.zip(reference.iou_pooled).map(|(x, y)| x - y),
            interval: b.pooled_iou_difference(&r.counts, &reference.counts),
            dci_difference: r.dci_pooled.zip(reference.dci_pooled).map(|(x, y)| x - y),
            dci_interval: b.pooled_dci_difference(&r.dci_counts, &reference.dci_counts),
        })
        .collect()
}

/// Every row against the one named [`PAIRED_REFERENCE`] (none when it is missing).
fn paired_with_tree_head(rows: &[MethodResult]) -> Vec<PairedDifference> {
    rows.iter().find(|r| r.method == PAIRED_REFERENCE).map_or_else(Vec::new, |h| paired(h, rows.iter()))
}

/// The plain classifier with the highest IOU(p) on the test episodes (the later row on a tie),
/// and every monitor row against it. Picked on the test episodes, it is the hardest plain
/// classifier for the monitor to beat there; it sets no threshold, so nothing is tuned on the
/// test episodes. The bootstrap does not account for that pick, which errs against the
/// monitor.
fn paired_with_plain(rows: &[MethodResult]) -> Option<(String, Vec<PairedDifference>)> {
    let plain = rows
        .iter()
        .filter(|r| r.method.ends_with(PLAIN_MARK) && r.iou_pooled.is_some())
        .max_by(|a, b| a.iou_pooled.partial_cmp(&b.iou_pooled).unwrap_or(std::cmp::Ordering::Equal))?;
    let monitors = rows.iter().filter(|r| r.method.starts_with(MONITOR_PREFIX));
    Some((plain.method.clone(), paired(plain, monitors)))
}

/// Every method's test alarms by the rule, a column each (`episode,step,action_mode,class`, then
/// 0 or 1 per method, in the table's order): what any other pairing of two methods needs. Every
/// row must have been scored on `data`.
pub fn write_alarms_csv(path: &Path, data: &Dataset, rows: &[MethodResult]) -> Result<()> {
    use std::fmt::Write as _;
    for r in rows {
        let lengths = r.flags.iter().map(Vec::len);
        if !lengths.eq(data.episodes.iter().map(Episode::len)) {
            bail!("{}: its alarms were not scored on these {} episodes", r.method, data.episodes.len());
        }
    }
    let quoted = |name: &str| format!("\"{}\"", name.replace('"', "\"\""));
    let mut text = String::from("episode,step,action_mode,class");
    for r in rows {
        let _ = write!(text, ",{}", quoted(&r.method));
    }
    text.push('\n');
    for (e, ep) in data.episodes.iter().enumerate() {
        for t in 0..ep.len() {
            let (mode, class) = shadow::step_label(ep, t);
            let _ = write!(text, "{},{t},{mode},{class}", quoted(&ep.name));
            for r in rows {
                let _ = write!(text, ",{}", r.flags[e][t] as u8);
            }
            text.push('\n');
        }
    }
    shadow::write_text(path, &text)
}

fn result(
    method: &str,
    thresholds: String,
    val_nominal_rate: Option<f64>,
    data: &Dataset,
    flags: &[Vec<bool>],
) -> MethodResult {
    let r = ShadowReport::of_episodes(data.episodes.iter().zip(flags.iter().map(Vec::as_slice)));
    let counts: Vec<IouCounts> = r.episodes.iter().map(|e| e.iou).collect();
    let dci_counts: Vec<DciCounts> = r.episodes.iter().map(EpisodeShadow::dci_counts).collect();
    MethodResult {
        method: method.into(),
        thresholds,
        val_nominal_rate,
        test_alarm_rate: thresholds::alarm_rate(flags),
        iou: r.iou,
        iou_pooled: r.iou_pooled,
        dci: r.dci,
        dci_pooled: r.dci_pooled,
        iou_pooled_interval: Bootstrap::default().pooled_iou(&counts),
        dci_pooled_interval: Bootstrap::default().pooled_dci(&dci_counts),
        lead: shadow::lead_time(&data.episodes, flags, pipeline::LEAD_WINDOW),
        alarm_steps: shadow::alarm_steps(&data.episodes, flags),
        counts,
        dci_counts,
        flags: flags.to_vec(),
    }
}

/// Everything `compare` measured.
#[derive(Clone, Debug, Serialize)]
pub struct Comparison {
    pub rate: f64,
    pub train_episodes: usize,
    pub val_episodes: usize,
    /// Training-file episodes left out of every method but ThriftyDAgger: failed, and nobody
    /// stepped in (`Split::labelled`).
    pub left_out_episodes: usize,
    pub test_episodes: usize,
    pub gate: GateChoice,
    pub gate_candidates: Vec<GateChoice>,
    pub ood_threshold: f32,
    /// The share of the rate the monitor's OOD test was given.
    pub ood_share: f64,
    /// Table III: thresholds by the rule.
    pub by_rule: Vec<MethodResult>,
    /// Each row of `by_rule` against [`PAIRED_REFERENCE`]'s, paired over the test episodes.
    pub paired: Vec<PairedDifference>,
    /// The plain classifier ([`PLAIN_MARK`]) with the highest test IOU(p), if any ran.
    pub plain_reference: Option<String>,
    /// Each monitor row ([`MONITOR_PREFIX`]) against `plain_reference`'s, paired the same way.
    pub paired_plain: Vec<PairedDifference>,
    /// The same methods at the int8 monitor's test alarm rate.
    pub equal_rate: Vec<MethodResult>,
    pub equal_rate_target: f64,
    /// The float monitor on the first test episodes, with the int8 monitor on the same ones.
    pub float_rows: Vec<MethodResult>,
    pub float_episodes: usize,
    pub seconds: f64,
}

/// A monitor calibrated by the rule, as the rounds deploy it: `compare`'s "Foresight int8" row
/// (the BiLSTM classifier) or its "Foresight int8, tree head" row, without the test episodes.
pub struct CalibratedMonitor {
    pub model: QuantModel,
    pub bundle: Vec<u8>,
    /// The head, the thresholds and their validation figures, one line.
    pub summary: String,
}

/// Calibrates the exported (uncalibrated) monitor of a model trained on `data` with `split` at
/// the false-alarm `rate` of the rule: alpha, the failure logit's offset, beta and K of P on
/// the `split.val` episodes. With `trees`, a tree head fitted with these parameters first
/// replaces the classifier, fitted on the core's tree views of the `split.train` episodes
/// (imagined cells included; boosting stops early on `split.val`). Both use the split's labelled
/// episodes only ([`Split::labelled`]).
pub fn calibrated_monitor(
    exported: &foresight_export::ExportOutput,
    data: &Dataset,
    split: &Split,
    rate: f64,
    trees: Option<&tree_head::TreeHeadParams>,
    progress: bool,
) -> Result<CalibratedMonitor> {
    let (split, left_out) = split.labelled(data);
    if split.val.is_empty() {
        bail!("the training split has no validation episodes to calibrate the monitor on");
    }
    let mut q = exported.quantized.clone();
    let head = if let Some(params) = trees {
        let (shape, features) = tree_head::collect_views(&q, data, params.futures)?;
        let cands = tree_head::candidates(&shape, true);
        let c = tree_head::continue_stalls(&q, data, features, &split.train, params)?;
        let head = tree_head::fit(&c.data, &c.features, &cands, &c.train, &split.val, params, progress)?;
        q.failure_trees = head.frozen;
        let continued = match params.stalls {
            Some(t) => format!(", {} training stalls continued (tolerance {t})", c.stalls),
            None => String::new(),
        };
        format!("tree head of {} trees{continued}", head.gbt.trees.len())
    } else {
        "BiLSTM classifier".to_string()
    };
    // The OOD score does not depend on the failure head: the guard's pass skips the trees.
    let guard = calibrate::ood_guard(&exported.quantized, &subset(data, &split.train), progress)?;
    let cal = calibrate::calibrate_monitor(&q, &subset(data, &split.val), guard, rate, progress)?;
    let model = calibrate::deployed(&q, &cal);
    let g = cal.verdict.gate;
    let summary = format!(
        "{head}; alpha {:.4} (OOD share {:.0} %{}), {}, beta {:.3}, K {} of P {}: \
         {:.1} % alarms on nominal validation steps, validation IOU {}; {left_out} failed episodes \
         nobody stepped into left out",
        cal.alpha,
        100.0 * cal.ood_share,
        guard_text(&cal),
        thresholds::logit_offset_text(g.logit_offset),
        g.beta,
        g.k,
        g.p,
        100.0 * g.nominal_rate,
        g.val_iou.map_or("-".into(), |v| format!("{v:.3}"))
    );
    Ok(CalibratedMonitor { bundle: model.to_bundle()?, model, summary })
}

/// The episode split `report` recorded, checked against `data`, which must hold the episodes
/// `foresight train` read, in its order: the split is a list of episode indices. Fails when it
/// cannot be the same data (another episode count, an index twice or past the data, or, where
/// the report keeps them, other step counts episode by episode), or when the validation
/// episodes hold no pre-intervention step, which leaves the rule nothing to calibrate a failure
/// test on.
pub fn training_split(report: &TrainReport, data: &Dataset) -> Result<Split> {
    let split = report.split.clone().context("the training report has no split")?;
    let n = data.episodes.len();
    let mut seen = vec![false; n];
    let indices_fit =
        split.train.iter().chain(&split.val).all(|&i| i < n && !std::mem::replace(&mut seen[i], true));
    if split.train.len() + split.val.len() != n || !indices_fit {
        bail!(
            "the model was trained on {} episodes and the data has {n}: give the files `foresight train` read, in the same order",
            split.train.len() + split.val.len()
        );
    }
    let steps: Vec<usize> = data.episodes.iter().map(|e| e.len()).collect();
    let differs = |i: &usize| split.steps.get(*i) != Some(&steps[*i]);
    if !split.steps.is_empty()
        && let Some(i) = (0..n).find(differs)
    {
        bail!(
            "episode {i} of the data has {} steps where the model's training episode had {}: give the files `foresight train` read, in the same order",
            steps[i],
            split.steps.get(i).map_or("none".into(), |s| s.to_string())
        );
    }
    if split.val.is_empty() {
        bail!("the training split has no validation episodes (val_fraction 0): nothing to calibrate on");
    }
    let pre = |&i: &usize| data.episodes[i].classes.contains(&crate::data::StepClass::PreIntervention);
    if !split.val.iter().any(pre) {
        bail!(
            "the {} validation episodes have no pre-intervention step (no supervisor took over): nothing to calibrate a failure test on",
            split.val.len()
        );
    }
    Ok(split)
}

/// The OOD guard's part in the alpha's description: the training episodes' highest nominal
/// score, where the OOD test was given none of the rate.
fn guard_text(cal: &calibrate::MonitorCalibration) -> String {
    match cal.guard {
        Some(g) if cal.ood_share == 0.0 && cal.alpha == g => {
            "; the training episodes' highest nominal score".into()
        }
        Some(g) if cal.ood_share == 0.0 => {
            format!("; above the training episodes' highest nominal score {g:.4}")
        }
        _ => String::new(),
    }
}

fn subset(data: &Dataset, idx: &[usize]) -> Dataset {
    Dataset { episodes: idx.iter().map(|&i| data.episodes[i].clone()).collect(), ..data.clone() }
}

fn ood_flags(v: &[EpisodeVerdicts]) -> Vec<Vec<bool>> {
    v.iter().map(|e| e.flags(AlarmSource::OodOnly)).collect()
}

fn untrusted_flags(v: &[EpisodeVerdicts]) -> Vec<Vec<bool>> {
    let untrusted = |s: &shadow::StepVerdict| s.reason == foresight_core::monitor::Reason::UntrustedInput;
    v.iter().map(|e| e.steps.iter().map(untrusted).collect()).collect()
}

fn source_flags(v: &[EpisodeVerdicts], s: AlarmSource) -> Vec<Vec<bool>> {
    v.iter().map(|e| e.flags(s)).collect()
}

fn stage(text: &str, t0: Instant) {
    eprintln!("[{:>6.1} s] {text}", t0.elapsed().as_secs_f64());
}

/// The trained monitor model and its split: reused from a `foresight train` directory, or
/// trained now into `out/model` (resumable).
fn monitor_model(o: &CompareOptions) -> Result<(FloatModel, TrainReport)> {
    if let Some(dir) = &o.model_dir {
        let model: FloatModel = serde_json::from_str(
            &std::fs::read_to_string(dir.join("model.json"))
                .with_context(|| format!("reading {}", dir.display()))?,
        )?;
        model.check()?;
        return Ok((model, TrainReport::read(dir)?));
    }
    let dir = o.out.join("model");
    let opts = TrainOptions {
        progress: o.progress,
        checkpoint_dir: Some(dir.join("checkpoints")),
        resume: true,
        ..Default::default()
    };
    let out = train::train_with(&o.train_data, &o.train, &opts)?;
    out.save(&dir)?;
    crate::plot::plot_training(&dir.join("plots"), &out.report)?;
    Ok((out.model, out.report))
}

/// PATO's two tests: the policy ensemble's action variance and the goal cVAE's prior-sample
/// variance (FIELD-NOTES: 5 policies, 1024 prior samples; we draw `samples`).
pub fn pato_scores(
    thrifty: &thrifty::Thrifty,
    goal: &cvae::Cvae,
    data: &Dataset,
    obs: &[Vec<f32>],
    samples: usize,
    seed: u64,
) -> (Scores, Scores) {
    let (d, a) = (data.obs_dim(), data.action_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let action: Scores = obs
        .iter()
        .map(|x| thrifty::ensemble_variance(&thrifty::ensemble_actions(&thrifty.policies, x, d), a))
        .collect();
    let goal_var: Scores = obs.iter().map(|x| goal.prior_variance(x, samples, &mut rng)).collect();
    (action, goal_var)
}

/// MoMaRT's test: the cVAE's reconstruction error of the observation from the one
/// [`cvae::AHEAD`] steps before it; the first 10 steps of an episode are not scored.
pub fn momart_scores(model: &cvae::Cvae, data: &Dataset, obs: &[Vec<f32>]) -> Scores {
    let d = data.obs_dim();
    obs.iter()
        .map(|x| {
            let n = x.len() / d;
            if n <= cvae::AHEAD {
                return vec![f32::NAN; n];
            }
            let err = model.reconstruction_error(&x[..(n - cvae::AHEAD) * d], &x[cvae::AHEAD * d..]);
            let mut s = vec![f32::NAN; cvae::AHEAD];
            s.extend(err);
            for v in s.iter_mut().take(10) {
                *v = f32::NAN;
            }
            s
        })
        .collect()
}

/// A baseline's tests on the validation and the test episodes.
struct Baseline {
    name: String,
    val: Vec<Scores>,
    test: Vec<Scores>,
}

/// An int8 monitor calibrated by the rule on the validation episodes and shadowed on the test
/// ones: its verdict, its OOD test alone, its failure test alone and every request it makes.
struct Int8Monitor {
    cal: calibrate::MonitorCalibration,
    /// The calibrated model (thresholds in the header, the failure logit moved by its offset)
    /// and its bundle.
    deployed: QuantModel,
    bundle: Vec<u8>,
    /// The test episodes shadowed with `bundle`.
    test: Vec<EpisodeVerdicts>,
    verdict_test: Vec<Vec<bool>>,
    gate_text: String,
    alpha_text: String,
    /// `name`, `name, OOD only`, `name, failure only`, `name, every request`.
    rows: Vec<MethodResult>,
}

impl Int8Monitor {
    fn calibrate(
        name: &str,
        q: &QuantModel,
        val: &Dataset,
        guard: Option<f32>,
        test: &Dataset,
        o: &CompareOptions,
    ) -> Result<Self> {
        let cal = calibrate::calibrate_monitor(q, val, guard, o.rate, o.progress)?;
        let gate = cal.verdict.gate;
        let deployed = calibrate::deployed(q, &cal);
        let bundle = deployed.to_bundle()?;
        let verdicts = shadow::run_int8(&bundle, test)?;
        let ood_test = ood_flags(&verdicts);
        let verdict_test = source_flags(&verdicts, AlarmSource::Prediction);
        // The failure test alone, with its own gate (and, where it differs, its own offset).
        let alone = cal.failure_alone.gate;
        let alone_scores = if alone.logit_offset == gate.logit_offset {
            failure_scores(&verdicts)
        } else {
            failure_scores(&shadow::run_int8(&calibrate::bundle_at(q, alone.logit_offset)?, test)?)
        };
        let alone_test = thresholds::gated_flags(&alone_scores, alone.beta, alone.k, alone.p);
        let describe = |g: &GateChoice| {
            let offset = thresholds::logit_offset_text(g.logit_offset);
            format!("{offset}, beta {:.3}, K {} of P {}", g.beta, g.k, g.p)
        };
        let gate_text = describe(&gate);
        let alpha_text =
            format!("alpha {:.4} (rate {:.0} %{})", cal.alpha, 100.0 * cal.ood_share, guard_text(&cal));
        let val_eps: Vec<&Episode> = val.episodes.iter().collect();
        let val_gated =
            thresholds::gated_flags(&failure_scores(&cal.val_verdicts), gate.beta, gate.k, gate.p);
        let val_rate = |f: &[Vec<bool>]| Some(thresholds::nominal_alarm_rate(&val_eps, f));
        let rows = vec![
            result(
                name,
                format!("{alpha_text}; {gate_text}"),
                val_rate(&thresholds::any(&[cal.val_ood.clone(), val_gated.clone()])),
                test,
                &verdict_test,
            ),
            result(&format!("{name}, OOD only"), alpha_text.clone(), val_rate(&cal.val_ood), test, &ood_test),
            result(
                &format!("{name}, failure only"),
                describe(&alone),
                Some(alone.nominal_rate),
                test,
                &alone_test,
            ),
            // What the bundle tells the controller: the verdict, and a request on every input
            // it cannot trust (which does not depend on the thresholds).
            result(
                &format!("{name}, every request"),
                "the verdict, or an untrusted input".into(),
                val_rate(&thresholds::any(&[
                    cal.val_ood.clone(),
                    val_gated.clone(),
                    untrusted_flags(&cal.val_verdicts),
                ])),
                test,
                &source_flags(&verdicts, AlarmSource::Verdict),
            ),
        ];
        Ok(Self { cal, deployed, bundle, test: verdicts, verdict_test, gate_text, alpha_text, rows })
    }
}

/// Runs the comparison and writes `table3.txt`, `table3.md`, `table3.json`,
/// `alarms_by_rule.csv` and the plots into `out`. Returns the terminal text.
pub fn run_compare(o: &CompareOptions) -> Result<(String, Comparison)> {
    let t0 = Instant::now();
    std::fs::create_dir_all(o.out.join("plots")).with_context(|| format!("creating {}", o.out.display()))?;
    if o.test_data.obs_keys != o.train_data.obs_keys || o.test_data.action_dim != o.train_data.action_dim {
        bail!("the test file's observation keys or action width differ from the training file's");
    }
    stage("the monitor's model (trained, or read from --model)", t0);
    let (mut model, report) = monitor_model(o)?;
    // Every method learns from the labelled episodes and is calibrated on them (`Split::labelled`),
    // except that ThriftyDAgger, which learns from outcomes, trains on every episode (`full`).
    let full = training_split(&report, &o.train_data)?;
    let (split, left_out) = full.labelled(&o.train_data);
    let val_data = subset(&o.train_data, &split.val);
    let val_eps: Vec<&Episode> = val_data.episodes.iter().collect();

    stage("exporting the int8 bundle", t0);
    let mut exported =
        pipeline::export_from_dataset(&model, &o.train_data, &pipeline::default_export_options())?;
    stage(
        "calibrating alpha, the failure logit's offset, beta and K of P on the validation episodes (int8 core)",
        t0,
    );
    let calibrated_on = exported.quantized.clone();
    let test = &o.test_data;
    // The OOD score does not depend on the failure head: one guard for every head.
    let guard = calibrate::ood_guard(&calibrated_on, &subset(&o.train_data, &split.train), o.progress)?;
    let lstm = Int8Monitor::calibrate("Foresight int8", &calibrated_on, &val_data, guard, test, o)?;
    let (cal, gate) = (&lstm.cal, lstm.cal.verdict.gate);
    let gate_candidates = cal.verdict.candidates.clone();
    exported.quantized = lstm.deployed.clone();
    exported.bundle_bytes = lstm.bundle.clone();
    model.lower_class_logit(FAILURE_CLASS, gate.logit_offset);
    let config: MonitorConfig = exported.quantized.header.config;
    model.config = config;
    let bundle_path = o.out.join("monitor.fsb");
    exported.save(&bundle_path)?;
    shadow::write_text(&o.out.join("model.json"), &serde_json::to_string(&model)?)?;
    let int8 = &lstm.test;
    shadow::write_csv(&o.out.join("verdicts_int8.csv"), test, int8)?;
    let ood_test = ood_flags(int8);
    let verdict_test = lstm.verdict_test.clone();
    let paper = MonitorConfig::PAPER;
    let paper_gated = thresholds::gated_flags(
        &failure_scores(int8),
        paper.failure_threshold,
        paper.gate_count,
        paper.gate_window,
    );
    let (gate_text, alpha_text) = (lstm.gate_text.clone(), lstm.alpha_text.clone());
    let val_rate = |f: &[Vec<bool>]| Some(thresholds::nominal_alarm_rate(&val_eps, f));
    let mut rows = lstm.rows.clone();
    rows.push(result(
        "Foresight int8, paper beta/gate",
        format!("{alpha_text}; beta 0.6, K 5 of P 10"),
        None,
        test,
        &thresholds::any(&[ood_test.clone(), paper_gated]),
    ));

    stage("fitting the tree head on the int8 core's tree views of the training episodes", t0);
    // The views do not depend on the thresholds (`tree_head::collect`): the uncalibrated model's.
    let params = tree_head::TreeHeadParams { stalls: o.stalls, ..Default::default() };
    let (shape, features) = tree_head::collect_views(&calibrated_on, &o.train_data, params.futures)?;
    let c = tree_head::continue_stalls(&calibrated_on, &o.train_data, features, &split.train, &params)?;
    if let Some(t) = o.stalls {
        stage(&format!("{} training stalls continued past their takeovers (tolerance {t})", c.stalls), t0);
    }
    for (imagination, name) in
        [(true, "Foresight int8, tree head"), (false, "Foresight int8, tree head without imagination")]
    {
        let cands = tree_head::candidates(&shape, imagination);
        // Without imagination every future's row is the same: one a step.
        let p = tree_head::TreeHeadParams {
            futures: if imagination { params.futures } else { 1 },
            ..params.clone()
        };
        let head = tree_head::fit(&c.data, &c.features, &cands, &c.train, &split.val, &p, o.progress)?;
        let mut q = calibrated_on.clone();
        q.failure_trees = head.frozen;
        stage(&format!("calibrating {name} on the validation episodes"), t0);
        let m = Int8Monitor::calibrate(name, &q, &val_data, guard, test, o)?;
        if imagination {
            foresight_export::write_bundle_atomic(&o.out.join("monitor_trees.fsb"), &m.bundle)?;
            shadow::write_csv(&o.out.join("verdicts_int8_trees.csv"), test, &m.test)?;
        }
        rows.push(m.rows[0].clone());
        rows.push(m.rows[2].clone());
        if imagination {
            rows.push(m.rows[3].clone());
        }
    }

    stage("training the baselines on the same training episodes", t0);
    let norm = train::obs_normalization(&o.train_data, &full.train);
    let obs_train = features::normalized(&o.train_data, &norm);
    let obs_val = features::normalized(&val_data, &norm);
    let obs_test = features::normalized(test, &norm);
    let seed = o.train.seed;
    let fit = &o.baseline_fit;
    let set = features::TrainingSet {
        data: &o.train_data,
        obs: &obs_train,
        train: &split.train,
        val: &split.val,
        fit,
        progress: o.progress,
    };
    let mut baselines = Vec::new();
    {
        let w = window::WindowClassifier::train(&set, seed ^ 0x31);
        baselines.push(Baseline {
            name: "window classifier (no imagination)".into(),
            val: vec![w.scores(&val_data, &obs_val)],
            test: vec![w.scores(test, &obs_test)],
        });
    }
    {
        stage("training the lag trees", t0);
        let trees = lags::LagTrees::train(&set, &gbt::GbtParams::default());
        baselines.push(Baseline {
            name: "lag trees (no imagination)".into(),
            val: vec![trees.scores(&val_data, &obs_val)],
            test: vec![trees.scores(test, &obs_test)],
        });
    }
    {
        stage("walking the episodes through the monitor's imagination (float) for the tree head", t0);
        use imagined_trees::{Features, ImaginedTrees, Source, walk_all};
        let futures = imagined_trees::FUTURES;
        let walks = walk_all(&model, &o.train_data, futures);
        let val_walks: Vec<_> = split.val.iter().map(|&e| walks[e].clone()).collect();
        let test_walks = walk_all(&model, test, futures);
        // The same walks with the latents on the bundle's int8 grid: how much of the float
        // trees' lead over the int8 tree head the latents' rounding explains; and on a grid a
        // dimension (each its own 99.99th percentile over the training episodes' walks), 2-5
        // times finer on the Nut Assembly data, which tells rounding from the fit's own spread.
        let (scale, e, a) = (calibrated_on.latent_scale, model.latent_dim, model.action_dim);
        let train_walks = split.train.iter().map(|&e| &walks[e]);
        let per_dim = imagined_trees::latent_scales_per_dim(train_walks, e, a, 99.99);
        let grid = |w: &[imagined_trees::Walk], scales: &[f32]| -> Vec<_> {
            w.iter().map(|w| w.on_latent_grid(scales, a)).collect()
        };
        let on_grid = |s: &[f32]| (grid(&walks, s), grid(&val_walks, s), grid(&test_walks, s));
        let (shared, fine) = (on_grid(&vec![scale; e]), on_grid(&per_dim));
        let float = (walks, val_walks, test_walks);
        for (features, walks, name) in [
            (Features::Imagined, &float, "tree head, imagined futures (float)"),
            (Features::Lags, &float, "tree head, no imagination (float)"),
            (Features::Imagined, &shared, "tree head, imagined futures (float, int8 latent grid)"),
            (Features::Lags, &shared, "tree head, no imagination (float, int8 latent grid)"),
            (Features::Imagined, &fine, "tree head, imagined futures (float, int8 grid per dimension)"),
        ] {
            let (w, vw, tw) = (&walks.0, &walks.1, &walks.2);
            let trees = ImaginedTrees::train(&set, &model, w, features, futures, &gbt::GbtParams::default());
            let on = |data, obs, walks| Source { data, obs, walks };
            baselines.push(Baseline {
                name: name.into(),
                val: vec![trees.scores(on(&val_data, &obs_val, vw))],
                test: vec![trees.scores(on(test, &obs_test, tw))],
            });
        }
    }
    let outcomes = features::TrainingSet { train: &full.train, val: &full.val, ..set };
    let thrifty = thrifty::Thrifty::train(&outcomes, seed ^ 0x71);
    {
        let (vn, vr) = thrifty.scores(&val_data, &obs_val);
        let (tn, trk) = thrifty.scores(test, &obs_test);
        baselines.push(Baseline { name: "ThriftyDAgger".into(), val: vec![vn, vr], test: vec![tn, trk] });
    }
    let goal = cvae::Cvae::train(&set, seed ^ 0xC7);
    {
        stage("scoring PATO (prior samples per step)", t0);
        let (va_, vg) = pato_scores(&thrifty, &goal, &val_data, &obs_val, o.pato_samples, seed ^ 0x9A);
        let (ta, tg) = pato_scores(&thrifty, &goal, test, &obs_test, o.pato_samples, seed ^ 0x9B);
        baselines.push(Baseline { name: "PATO".into(), val: vec![va_, vg], test: vec![ta, tg] });
        baselines.push(Baseline {
            name: "MoMaRT".into(),
            val: vec![momart_scores(&goal, &val_data, &obs_val)],
            test: vec![momart_scores(&goal, test, &obs_test)],
        });
    }
    let mut equal = Vec::new();
    let target = thresholds::alarm_rate(&verdict_test);
    for b in &baselines {
        let cal = thresholds::calibrate(&val_eps, &b.val, o.rate);
        let th = cal.thresholds;
        let mut text = th.iter().map(|t| format!("{t:.4}")).collect::<Vec<_>>().join(", ");
        if th.len() == 2 {
            text.push_str(&format!(
                " (rate {:.0} / {:.0} %)",
                100.0 * cal.first_share,
                100.0 * (1.0 - cal.first_share)
            ));
        }
        let vflags = thresholds::alarms(&b.val, &th);
        rows.push(result(&b.name, text, val_rate(&vflags), test, &thresholds::alarms(&b.test, &th)));
        equal.push(result(
            &b.name,
            "rate-matched".into(),
            None,
            test,
            &thresholds::alarms_at_rate(&b.test, target),
        ));
    }
    let always: Vec<Vec<bool>> = test.episodes.iter().map(|e| vec![true; e.len()]).collect();
    rows.push(result("alarm on every step", "-".into(), None, test, &always));
    let mut equal_rate = vec![rows[0].clone()];
    equal_rate.extend(equal);

    let n_float = o.float_episodes.unwrap_or(test.episodes.len()).min(test.episodes.len());
    let mut float_rows = Vec::new();
    if n_float > 0 {
        stage(&format!("shadowing {n_float} test episodes with the float monitor"), t0);
        let sub = Dataset { episodes: test.episodes[..n_float].to_vec(), ..test.clone() };
        let float = shadow::run_float(&model, &pipeline::float_config(&exported), &sub);
        let int8_sub = &int8[..n_float];
        for (name, v) in [("Foresight int8", int8_sub), ("Foresight float", &float[..])] {
            let ood = ood_flags(v);
            let gated = source_flags(v, AlarmSource::FailureOnly);
            let verdict = thresholds::any(&[ood.clone(), gated.clone()]);
            float_rows.push(result(name, gate_text.clone(), None, &sub, &verdict));
            float_rows.push(result(&format!("{name}, OOD only"), alpha_text.clone(), None, &sub, &ood));
            float_rows.push(result(&format!("{name}, failure only"), gate_text.clone(), None, &sub, &gated));
        }
    }

    let plain = paired_with_plain(&rows);
    write_alarms_csv(&o.out.join("alarms_by_rule.csv"), test, &rows)?;
    let cmp = Comparison {
        rate: o.rate,
        train_episodes: split.train.len(),
        val_episodes: split.val.len(),
        left_out_episodes: left_out,
        test_episodes: test.episodes.len(),
        gate,
        gate_candidates,
        ood_threshold: config.ood_threshold,
        ood_share: cal.ood_share,
        paired: paired_with_tree_head(&rows),
        plain_reference: plain.as_ref().map(|p| p.0.clone()),
        paired_plain: plain.map_or_else(Vec::new, |p| p.1),
        by_rule: rows,
        equal_rate,
        equal_rate_target: target,
        float_rows,
        float_episodes: n_float,
        seconds: t0.elapsed().as_secs_f64(),
    };
    let text = render_text(&cmp);
    shadow::write_text(&o.out.join("table3.txt"), &text)?;
    shadow::write_text(&o.out.join("table3.md"), &render_markdown(&cmp))?;
    shadow::write_text(&o.out.join("table3.json"), &serde_json::to_string_pretty(&cmp)?)?;
    let bars = |f: fn(&MethodResult) -> Option<f64>| -> Vec<(String, Option<f32>)> {
        cmp.by_rule.iter().map(|r| (r.method.clone(), f(r).map(|v| v as f32))).collect()
    };
    let intervals: Vec<_> =
        cmp.by_rule.iter().map(|r| r.iou_pooled_interval.map(|i| (i.lo as f32, i.hi as f32))).collect();
    crate::plot::plot_bars_with_intervals(
        &o.out.join("plots/iou.png"),
        "IOU (pooled over test steps, 95 % bootstrap interval over episodes; higher is better)",
        "IOU",
        &bars(|r| r.iou_pooled),
        &intervals,
    )?;
    crate::plot::plot_bars(
        &o.out.join("plots/dci.png"),
        "DCI (mean per episode; lower is better)",
        "DCI",
        &bars(|r| r.dci),
    )?;
    Ok((text, cmp))
}

/// Reads one robomimic file for the comparison (plain demo files' steps are demonstrations).
pub fn read(path: &Path, keys: Option<Vec<String>>) -> Result<Dataset> {
    let opts = crate::data::hdf5::ReadOptions {
        obs_keys: keys,
        default_action_mode: Some(crate::data::action_mode::DEMO),
        ..Default::default()
    };
    Ok(crate::data::hdf5::read(path, &opts)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::action_mode;
    use crate::labels;

    fn episode(modes: Vec<i8>) -> Episode {
        let classes = labels::classes_from_action_modes(&modes);
        Episode { name: "e".into(), action_modes: modes, classes, ..Default::default() }
    }

    fn data(episodes: Vec<Episode>) -> Dataset {
        Dataset { obs_keys: Vec::new(), action_dim: 0, episodes, env_args: String::new() }
    }

    fn report(train: Vec<usize>, val: Vec<usize>) -> TrainReport {
        TrainReport { split: Some(Split { train, val, steps: Vec::new() }), ..Default::default() }
    }

    #[test]
    fn the_training_split_must_fit_the_data_and_leave_a_takeover_to_calibrate_on() {
        let nominal = || episode(vec![action_mode::ROBOT; 30]);
        let takeover = || {
            let mut modes = vec![action_mode::ROBOT; 30];
            modes.extend([action_mode::HUMAN; 5]);
            episode(modes)
        };
        let d = data(vec![nominal(), takeover(), nominal()]);
        assert_eq!(training_split(&report(vec![0, 2], vec![1]), &d).unwrap().val, vec![1]);
        // Another episode count, or an index past the data: not the episodes it was trained on.
        let e = training_split(&report(vec![0], vec![1]), &d).unwrap_err().to_string();
        assert!(e.contains("trained on 2 episodes and the data has 3"), "{e}");
        assert!(training_split(&report(vec![0, 1], vec![3]), &d).is_err());
        // Validation episodes without a takeover leave nothing to calibrate on.
        let e = training_split(&report(vec![0, 1], vec![2]), &d).unwrap_err().to_string();
        assert!(e.contains("no pre-intervention step"), "{e}");
        assert!(training_split(&report(vec![0, 1, 2], vec![]), &d).is_err());
        assert!(training_split(&TrainReport::default(), &d).is_err());
        // An index twice is not a split of this data.
        assert!(training_split(&report(vec![0, 1], vec![1]), &d).is_err());
        // Where the report keeps the step counts, the same count in another order is refused.
        let with_steps = |steps: Vec<usize>| TrainReport {
            split: Some(Split { train: vec![0, 2], val: vec![1], steps }),
            ..Default::default()
        };
        assert!(training_split(&with_steps(vec![30, 35, 30]), &d).is_ok());
        let e = training_split(&with_steps(vec![35, 30, 30]), &d).unwrap_err().to_string();
        assert!(
            e.contains("episode 0 of the data has 30 steps where the model's training episode had 35"),
            "{e}"
        );
    }
}
