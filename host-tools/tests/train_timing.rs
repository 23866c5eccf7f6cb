//! Epoch times of the controller preset on a realistic synthetic dataset (50 episodes x 300
//! steps, 32-D observations, 7-D actions). Not a pass/fail test: run it in release and read the
//! numbers,
//!
//! ```text
//! cargo test --release -p foresight-host --test train_timing -- --ignored --nocapture
//! ```
//!
//! `FORESIGHT_TIMING_PRESET=quick` (or any preset name) times another preset, and
//! `FORESIGHT_TIMING_CONFIG=file.toml` a configuration file.

use std::time::Instant;

use foresight_host::train::synthetic::{self, SyntheticSpec};
use foresight_host::train::{TrainConfig, TrainOptions, train_with};

#[test]
#[ignore = "timing: run in release with --ignored --nocapture"]
fn controller_epoch_times_on_a_realistic_dataset() {
    let data = synthetic::dataset(&SyntheticSpec::REALISTIC);
    let preset = std::env::var("FORESIGHT_TIMING_PRESET").unwrap_or_else(|_| "controller".into());
    let cfg = match std::env::var("FORESIGHT_TIMING_CONFIG") {
        Ok(path) => TrainConfig::from_toml_file(std::path::Path::new(&path)).unwrap(),
        Err(_) => TrainConfig::preset(&preset).unwrap(),
    };
    let started = Instant::now();
    let out = train_with(&data, &cfg, &TrainOptions { progress: true, ..TrainOptions::default() }).unwrap();
    let total = started.elapsed().as_secs_f64();
    let r = &out.report;
    for e in &r.world_model {
        println!(
            "world model epoch {}: {} batches of {} in {:.1} s ({:.0} ms/batch); train {:.4}, val {:?}",
            e.epoch,
            e.batches,
            cfg.world_model.batch_size,
            e.seconds,
            1000.0 * e.seconds / e.batches as f64,
            e.train.total,
            e.val.map(|v| (v.total, v.dynamics_mse, v.prior_rollout_mse, v.policy_nll))
        );
    }
    for e in &r.classifier {
        println!(
            "classifier epoch {}: {} batches of {} in {:.1} s; train ce {:.4}, val {:?}",
            e.epoch,
            e.batches,
            cfg.classifier.batch_size,
            e.seconds,
            e.train.cross_entropy,
            e.val.map(|v| (v.cross_entropy, v.balanced_accuracy, v.recall))
        );
    }
    println!("latents: {:?}", r.latents);
    println!("preset {preset}: total {total:.1} s");
}
