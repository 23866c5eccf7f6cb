//! How far apart do a tree head's imagined futures vote? Runs a bundle with a tree head over the
//! validation episodes of its training split and over a test file, and writes every tick's
//! failure logit of every future (Q16, at the bundle's bias, sorted from the most failing), as
//! CSV rows `set,episode,t,action_mode,class,ood,l_1,...,l_N` (`class` 0 normal,
//! 1 pre-intervention, 2 other; no logits on an unscored tick). A tick's failure score at beta
//! and offset `s` is whether its `ceil(beta N)`-th logit is above `s`, so these rows replay the
//! calibration at any beta and offset (`baselines::calibrate`). A diagnostic: it sets nothing.
//!
//! ```text
//! BUNDLE=monitor.fsb MODEL_DIR=model TRAIN=data/nut_dev_train.hdf5 TEST=data/nut_dev_test.hdf5 \
//!   KEYS=robot0_eef_pos,... OUT=logits.csv cargo run --release -p foresight-host --example tree_logit_probe
//! ```
//!
//! `KEYS` are the model's `obs_keys` names, in its order.
use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result};
use foresight_core::monitor::Monitor;
use foresight_host::data::{Dataset, StepClass, action_mode, hdf5};
use foresight_host::shadow::{self, StepVerdict};
use foresight_host::tree_head;

fn read(path: &str, keys: &[String]) -> Result<Dataset> {
    let opts = hdf5::ReadOptions {
        obs_keys: Some(keys.to_vec()),
        default_action_mode: Some(action_mode::DEMO),
        ..Default::default()
    };
    Ok(hdf5::read(&PathBuf::from(path), &opts)?)
}

fn main() -> Result<()> {
    let var = |k: &str| std::env::var(k).with_context(|| format!("set {k}"));
    let bytes = std::fs::read(var("BUNDLE")?)?;
    let keys: Vec<String> = var("KEYS")?.split(',').map(String::from).collect();
    let report = foresight_host::train::TrainReport::read(&PathBuf::from(var("MODEL_DIR")?))?;
    let split = report.split.context("no split")?;
    let train = read(&var("TRAIN")?, &keys)?;
    let val =
        Dataset { episodes: split.val.iter().map(|&i| train.episodes[i].clone()).collect(), ..train.clone() };
    let test = read(&var("TEST")?, &keys)?;
    let aligned = foresight_export::AlignedBytes::new(&bytes);
    let bundle =
        foresight_core::bundle::Bundle::load(aligned.as_slice()).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let t = &bundle.model().failure_trees;
    let cells: Vec<u32> = t.cells.iter().map(|x| x.to_native()).collect();
    let thresholds: Vec<i32> = t.thresholds.iter().map(|x| x.to_native()).collect();
    let leaves: Vec<i32> = t.leaves.iter().map(|x| x.to_native()).collect();
    let trees = foresight_core::format::FailureTrees {
        count: t.count.to_native(),
        history: t.history.to_native(),
        depth: t.depth.to_native(),
        cells: &cells,
        thresholds: &thresholds,
        leaves: &leaves,
        bias: t.bias.to_native(),
    };
    let futures = bundle.shape().futures;
    let mut out = std::io::BufWriter::new(std::fs::File::create(var("OUT")?)?);
    for (set, data) in [("val", &val), ("test", &test)] {
        let read = |m: &Monitor, _: &StepVerdict| {
            tree_head::views(m, futures, |view| trees.logit_q16(|k| i32::from(tree_head::cell(view, k))))
        };
        let runs = shadow::run_loaded(&bundle, data, read)?;
        for (e, ((v, logits), ep)) in runs.iter().zip(&data.episodes).enumerate() {
            for (t, (s, l)) in v.steps.iter().zip(logits).enumerate() {
                let class = match ep.classes[t] {
                    StepClass::Normal => 0,
                    StepClass::PreIntervention => 1,
                    _ => 2,
                };
                write!(
                    out,
                    "{set},{e},{t},{},{class},{}",
                    ep.action_modes[t],
                    u8::from(s.ood && s.ood_score.is_some())
                )?;
                if let (Some(l), true) = (l, s.failure_score.is_some()) {
                    let mut l = l.clone();
                    l.sort_unstable_by(|a, b| b.cmp(a));
                    for x in l {
                        write!(out, ",{x}")?;
                    }
                }
                writeln!(out)?;
            }
        }
    }
    Ok(())
}
