//! Training checkpoints: one directory holding the latest state, rewritten after every epoch.
//!
//! - `model.json`: the [`FloatModel`] as it stands (loadable by [`load_model`] and exportable at
//!   any point; during stage 1 its classifier is still the initial one),
//! - `posterior.json`: the training-only posterior,
//! - `state.json`: configuration, stage, epochs done and the report so far,
//! - `optimizer.bpk`: burn's Adam state (burnpack bytes) of the running stage,
//! - `best.json`: the model as it stood after the running stage's best epoch so far (model
//!   selection; written by [`save_best`], removed when a stage ends).
//!
//! Only the latest epoch is kept (a controller-size model is about 20 MB of JSON). Files are
//! written to a temporary name and renamed, so an interrupted write leaves the previous epoch's
//! file intact; `state.json` is written last and names what the others hold.

use std::fs;
use std::path::Path;

use anyhow::{Context, Result};
use foresight_export::FloatModel;
use serde::{Deserialize, Serialize};

use super::TrainReport;
use super::config::TrainConfig;
use super::nets::ResidualMlpWeights;

pub const MODEL_FILE: &str = "model.json";
pub const POSTERIOR_FILE: &str = "posterior.json";
pub const STATE_FILE: &str = "state.json";
pub const OPTIMIZER_FILE: &str = "optimizer.bpk";
pub const BEST_FILE: &str = "best.json";

/// Which stage the checkpoint is in. The epochs done are the report's rows of that stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Stage {
    WorldModel,
    Classifier,
    Done,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointState {
    pub config: TrainConfig,
    pub stage: Stage,
    pub report: TrainReport,
}

/// Everything read back from a checkpoint directory.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    pub state: CheckpointState,
    pub model: FloatModel,
    pub posterior: ResidualMlpWeights,
    /// The optimizer state of `state.stage` (absent when that stage has not run an epoch).
    pub optimizer: Option<Vec<u8>>,
    /// The model after the running stage's best epoch so far (absent before its first epoch).
    pub best: Option<FloatModel>,
}

/// Writes the running stage's best model so far into `dir` (before [`save`] writes the state
/// that refers to it).
pub fn save_best(dir: &Path, model: &FloatModel) -> Result<()> {
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    write_atomic(dir, BEST_FILE, &serde_json::to_vec(model)?)
}

/// Removes the best model of a finished stage.
pub fn clear_best(dir: &Path) {
    let _ = fs::remove_file(dir.join(BEST_FILE));
}

fn write_atomic(dir: &Path, name: &str, bytes: &[u8]) -> Result<()> {
    let tmp = dir.join(format!(".{name}.tmp"));
    fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    fs::rename(&tmp, dir.join(name)).with_context(|| format!("renaming into {}", dir.join(name).display()))
}

/// Writes a checkpoint into `dir` (created if missing). `optimizer: None` removes a stale
/// optimizer file (a new stage starts with a fresh optimizer).
pub fn save(
    dir: &Path,
    state: &CheckpointState,
    model: &FloatModel,
    posterior: &ResidualMlpWeights,
    optimizer: Option<&[u8]>,
) -> Result<()> {
    save_trained(dir, model, posterior)?;
    match optimizer {
        Some(bytes) => write_atomic(dir, OPTIMIZER_FILE, bytes)?,
        None => {
            let _ = fs::remove_file(dir.join(OPTIMIZER_FILE));
        }
    }
    write_atomic(dir, STATE_FILE, &serde_json::to_vec_pretty(state)?)
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let bytes = fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("parsing {}", path.display()))
}

/// Writes a finished training's model and posterior into `dir` (created if missing), where
/// [`load_start`] reads them back to fine-tune from.
pub fn save_trained(dir: &Path, model: &FloatModel, posterior: &ResidualMlpWeights) -> Result<()> {
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    write_atomic(dir, MODEL_FILE, &serde_json::to_vec(model)?)?;
    write_atomic(dir, POSTERIOR_FILE, &serde_json::to_vec(posterior)?)
}

/// The model and posterior [`save_trained`] (or a checkpoint) wrote into `dir`, as the start of a
/// fine-tuning run.
pub fn load_start(dir: &Path) -> Result<super::Start> {
    Ok(super::Start { model: load_model(dir)?, posterior: read_json(&dir.join(POSTERIOR_FILE))? })
}

/// Reads the checkpoint in `dir`; `Ok(None)` if there is none (no `state.json`).
pub fn load(dir: &Path) -> Result<Option<Checkpoint>> {
    if !dir.join(STATE_FILE).exists() {
        return Ok(None);
    }
    let state: CheckpointState = read_json(&dir.join(STATE_FILE))?;
    let super::Start { model, posterior } = load_start(dir)?;
    let optimizer = match fs::read(dir.join(OPTIMIZER_FILE)) {
        Ok(bytes) => Some(bytes),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(e).context("reading the optimizer state"),
    };
    let best = if dir.join(BEST_FILE).exists() { Some(read_json(&dir.join(BEST_FILE))?) } else { None };
    Ok(Some(Checkpoint { state, model, posterior, optimizer, best }))
}

/// The float model of a checkpoint directory (validated with [`FloatModel::check`]).
pub fn load_model(dir: &Path) -> Result<FloatModel> {
    let model: FloatModel = read_json(&dir.join(MODEL_FILE))?;
    model.check().with_context(|| format!("{}", dir.join(MODEL_FILE).display()))?;
    Ok(model)
}
