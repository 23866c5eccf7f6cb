//! The pieces the CLI chains together, and `foresight demo`: the whole pipeline on the built-in
//! task (generate -> train -> export -> shadow with the int8 core and the float monitor ->
//! metrics table -> plots).

mod demo;
mod table;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use foresight_export::{
    CalibrationData, CalibrationEpisode, ExportOptions, ExportOutput, FloatModel, FloatMonitorConfig,
    OodThreshold,
};

pub use demo::{DemoPlan, run_demo};
pub use table::{LEAD_WINDOW, MethodRow, format_table, method_row, timeline};

use crate::data::{Dataset, hdf5};
use crate::train;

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
