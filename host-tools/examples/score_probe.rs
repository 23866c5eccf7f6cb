//! Does imagination help the failure classifier? Runs a trained float model over held-out
//! deployment episodes and compares four per-step failure scores, each from the same classifier:
//!
//! - `vote`: the monitor's score, the fraction of imagined futures whose argmax is class 1
//!   (SPEC.md step 4; its window is the last `W - C` real pairs and `C` imagined ones);
//! - `mean p1`: the mean class-1 probability over the same futures (a continuous score);
//! - `now`: the class-1 probability on the last `W` real pairs (no imagination: what the
//!   classifier says about the present);
//! - `real future`: `now` at step `t + C`, i.e. the window the imagination tries to predict,
//!   seen for real (an upper bound on what perfect imagination would give).
//!
//! Per score: average precision against the pre-intervention steps, and the best pooled IOU
//! over thresholds on these same episodes. Both use the test labels to pick nothing but the
//! threshold of a diagnostic; neither is a result to report as a monitor's IOU.
//!
//! ```text
//! MODEL=run/model.json TEST=data/nut_dev_test.hdf5 KEYS=robot0_eef_pos,... \
//!   cargo run --release -p foresight-host --example score_probe
//! ```
//!
//! `FUTURES` (default 64) futures per tick; `FILTER` (default `rollouts`) the test file's mask.

use std::path::PathBuf;

use anyhow::{Context, Result};
use foresight_export::FloatModel;
use foresight_export::float_monitor::{FloatMonitor, FloatMonitorConfig, NoRecord, Recorder, argmax};
use foresight_host::baselines::window::softmax;
use foresight_host::data::{StepClass, hdf5};

/// Keeps the classifier head's last layer outputs of one tick (one row per future).
struct HeadLogits {
    name: String,
    rows: Vec<[f32; 3]>,
}

impl Recorder for HeadLogits {
    fn record(&mut self, name: &str, _: &[f32], output: &[f32]) {
        if name == self.name && output.len() == 3 {
            self.rows.push([output[0], output[1], output[2]]);
        }
    }
}

/// Average precision and the best pooled IOU over thresholds, of `scores` against `truth`.
fn rank_metrics(scores: &[f32], truth: &[bool]) -> (f64, f64) {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let positives = truth.iter().filter(|&&t| t).count().max(1) as f64;
    let (mut tp, mut fp, mut ap, mut best) = (0.0, 0.0, 0.0, 0.0f64);
    for (i, &k) in order.iter().enumerate() {
        if truth[k] {
            tp += 1.0;
            ap += tp / (tp + fp);
        } else {
            fp += 1.0;
        }
        // A threshold between this score and the next.
        if order.get(i + 1).is_none_or(|&n| scores[n] < scores[k]) {
            best = best.max(tp / (positives + fp));
        }
    }
    (ap / positives, best)
}

fn main() -> Result<()> {
    let var = |k: &str| std::env::var(k).with_context(|| format!("set {k}"));
    let model: FloatModel = serde_json::from_str(&std::fs::read_to_string(var("MODEL")?)?)?;
    let keys: Vec<String> = var("KEYS")?.split(',').map(String::from).collect();
    let filter = std::env::var("FILTER").unwrap_or_else(|_| "rollouts".into());
    let opts = hdf5::ReadOptions { obs_keys: Some(keys), filter: Some(filter), ..Default::default() };
    let data = hdf5::read(&PathBuf::from(var("TEST")?), &opts)?;
    let futures: u16 = std::env::var("FUTURES").ok().and_then(|v| v.parse().ok()).unwrap_or(64);
    let mut monitor_cfg = model.config;
    monitor_cfg.futures = futures;
    let cfg = FloatMonitorConfig { monitor: monitor_cfg, bank: Vec::new(), trusted: None };
    let la = usize::from(monitor_cfg.classifier_lookahead);
    let w = model.classifier.window;
    let head = format!("classifier.head.{}", model.classifier.head.len() - 1);
    let (d, a) = (data.obs_dim(), data.action_dim);

    let mut scores: [Vec<f32>; 4] = Default::default();
    let mut truth = Vec::new();
    for ep in &data.episodes {
        let mut monitor = FloatMonitor::new(&model, cfg.clone());
        let nets = monitor.nets();
        let pairs: Vec<Vec<f32>> = ep
            .obs
            .chunks_exact(d)
            .zip(ep.actions.chunks_exact(a))
            .map(|(o, act)| nets.encode(o, &mut NoRecord).into_iter().chain(act.iter().copied()).collect())
            .collect();
        let now: Vec<f32> = (0..pairs.len())
            .map(|t| {
                if t + 1 < w {
                    return 0.0;
                }
                let steps = pairs[t + 1 - w..=t].to_vec();
                softmax(&nets.classify(&steps, 1, &mut NoRecord))[1]
            })
            .collect();
        for (t, (o, act)) in ep.obs.chunks_exact(d).zip(ep.actions.chunks_exact(a)).enumerate() {
            let mut rec = HeadLogits { name: head.clone(), rows: Vec::new() };
            monitor.step_recorded(o, act, &mut rec);
            let n = rec.rows.len().max(1) as f32;
            scores[0].push(rec.rows.iter().filter(|l| argmax(&l[..]) == 1).count() as f32 / n);
            scores[1].push(rec.rows.iter().map(|l| softmax(l)[1]).sum::<f32>() / n);
            scores[2].push(now[t]);
            scores[3].push(now.get(t + la).copied().unwrap_or(0.0));
            truth.push(ep.classes[t] == StepClass::PreIntervention);
        }
        eprint!(".");
    }
    eprintln!();
    let positives = truth.iter().filter(|&&t| t).count();
    println!(
        "{} episodes, {} steps, {positives} pre-intervention; {futures} futures, look-ahead {la}",
        data.episodes.len(),
        truth.len()
    );
    println!("score          average precision   best pooled IOU (threshold on these episodes)");
    for (name, s) in ["vote", "mean p1", "now", "real future"].iter().zip(&scores) {
        let (ap, iou) = rank_metrics(s, &truth);
        println!("{name:<14} {ap:>17.3} {iou:>17.3}");
    }
    Ok(())
}
