//! The robomimic HDF5 layout (with Sirius labels), read and written in pure Rust.
//!
//! Crate choice: `hdf5-pure` 0.47 (no C library). Both pure-Rust candidates, `hdf5-pure` 0.47 and
//! `rust-hdf5` 0.7.9, were probed against h5py 3.16 (bundling HDF5 2.0.0) files and by writing a
//! nested robomimic-shaped file that h5py then read:
//! - both read h5py's default-format files (symbol-table groups, contiguous and gzip-chunked
//!   datasets) and both wrote files h5py reads;
//! - `rust-hdf5` has no public way to read a *numeric attribute of a group* (only `attr_string`),
//!   and robomimic keeps `num_samples` and `total` exactly there; its reads do not convert types
//!   (`f64` data must be read as `f64`);
//! - `hdf5-pure` reads group attributes as typed values, converts on read (`read_f32` of f64
//!   data), reports a simplified dtype per dataset (our dtype errors need it), builds a file in
//!   memory (write = one `fs::write`, 0.2 ms for 600 steps against 8 ms) and was already verified
//!   here on robosuite-written robomimic files.
//!
//! Known limit of `hdf5-pure` 0.47: a file written by HDF5 >= 2.0 with `libver="latest"` uses data
//! layout message version 5, which it rejects ("invalid data layout version: 5"); the reader turns
//! that into a [`DataError::Hdf5`] naming the demo and key (tested with a fixture). robomimic,
//! robosuite and Sirius write with h5py's default `libver`, which is read fine; a "latest" file can
//! be converted with `h5repack` or an h5py copy.
//!
//! Layout read (SPEC.md "Labels"): `data/demo_N/{obs/<key>, actions, rewards, dones,
//! action_modes, intv_labels?, three_class?}` (+ `next_obs`, `states`, ignored), attributes
//! `data.total`, `data.env_args`, `demo_N.num_samples`, optional `mask/<filter>` (demo names).
//! Demos are ordered by their number (`demo_2` before `demo_10`, as robomimic sorts them).
//!
//! Labels: `three_class` if present, else `intv_labels`, else derived from `action_modes`
//! ([`crate::labels`]). Success: the demo attribute `success` if present (we write it), else
//! "some reward >= 1" (the sparse task reward of robosuite / the built-in task).
//!
//! Validation (each error names the demo and the key, [`DataError`]): missing datasets, ragged
//! lengths (every per-step dataset must have `num_samples` rows), wrong shapes (observation and
//! action widths must agree across demos), wrong dtypes (strings / compounds where numbers belong,
//! fractional label values), non-finite observations, actions or rewards, unknown label values.
//!
//! Files: `read` (a file into a [`super::Dataset`], validating as it goes), `info` (a summary
//! for `foresight data info`), `write` (a dataset into a file).

mod info;
mod read;
mod write;

use std::path::Path;

use hdf5_pure::{AttrValue, File};

use super::action_mode;

pub use info::info;
pub use read::{read, read_bytes};
pub use write::{to_bytes, write};

/// Everything that can be wrong with a dataset file. Display is one line naming demo and key.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: cannot read: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: not a readable HDF5 file: {source}")]
    Open { path: String, source: hdf5_pure::Error },
    #[error("{demo}: missing `{key}`")]
    Missing { demo: String, key: String },
    #[error("{demo}/{key}: {rows} rows, but the demo has {expected} steps")]
    Ragged { demo: String, key: String, rows: usize, expected: usize },
    #[error("{demo}/{key}: shape {shape:?}, expected {expected}")]
    Shape { demo: String, key: String, shape: Vec<u64>, expected: String },
    #[error("{demo}/{key}: dtype {dtype}, expected {expected}")]
    Dtype { demo: String, key: String, dtype: String, expected: &'static str },
    #[error("{demo}/{key}: non-finite value ({value}) at step {step}")]
    NonFinite { demo: String, key: String, step: usize, value: f32 },
    #[error("{demo}/{key}: invalid value {value} at step {step}")]
    BadValue { demo: String, key: String, step: usize, value: f64 },
    #[error("{demo}/{key}: {source}")]
    Hdf5 { demo: String, key: String, source: hdf5_pure::Error },
    #[error("{demo}: {source}")]
    KeySpec { demo: String, source: crate::data::keys::KeySpecError },
    #[error("no demos in `data`")]
    NoDemos,
    #[error("mask/{0}: no such filter")]
    NoMask(String),
    #[error("mask/{filter}: lists `{demo}`, which is not in `data`")]
    MaskDemo { filter: String, demo: String },
    #[error("write {path}: {message}")]
    Write { path: String, message: String },
}

type Result<T> = std::result::Result<T, DataError>;

/// What to read.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReadOptions {
    /// Observation keys to concatenate, in this order, each a [`crate::data::keys::KeySpec`]
    /// (`name`, or `name@rot6:OFFSET...` for sign-free quaternions). `None`: every key under the
    /// first demo's `obs`, sorted by name.
    pub obs_keys: Option<Vec<String>>,
    /// Read only the demos listed in `mask/<filter>`.
    pub filter: Option<String>,
    /// Value for `action_modes` when a demo has none (plain robomimic demo files have none; use
    /// `Some(action_mode::DEMO)` for them). `None`: a missing `action_modes` is an error.
    pub default_action_mode: Option<i8>,
}

/// Extras to write besides the dataset.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WriteOptions {
    /// `mask/<name>` lists of demo names.
    pub masks: Vec<(String, Vec<String>)>,
}

/// Shape and dtype of one dataset, for `foresight data info`.
#[derive(Clone, Debug, PartialEq)]
pub struct KeyInfo {
    pub key: String,
    pub shape: Vec<u64>,
    pub dtype: String,
}

/// Summary of a file without validation of the values (for `foresight data info`).
#[derive(Clone, Debug, PartialEq)]
pub struct FileInfo {
    pub demos: Vec<String>,
    /// Sum of the demos' step counts.
    pub steps: usize,
    /// `data.total`, if present.
    pub total_attr: Option<i64>,
    pub env_args: Option<String>,
    /// Datasets of the first demo (relative to it), sorted.
    pub first_demo_keys: Vec<KeyInfo>,
    pub masks: Vec<(String, usize)>,
}

/// Demo names ordered by their number, then by name for names without one.
fn sort_demos(names: &mut [String]) {
    let num = |s: &str| s.rsplit('_').next().and_then(|n| n.parse::<u64>().ok());
    names.sort_by(|a, b| (num(a), a).cmp(&(num(b), b)));
}

fn open(path: &Path) -> Result<File> {
    let bytes =
        std::fs::read(path).map_err(|source| DataError::Io { path: path.display().to_string(), source })?;
    File::from_bytes(bytes).map_err(|source| DataError::Open { path: path.display().to_string(), source })
}

fn attr_int(v: Option<&AttrValue>) -> Option<i64> {
    match v? {
        AttrValue::I64(x) => Some(*x),
        AttrValue::I32(x) => Some(*x as i64),
        AttrValue::I16(x) => Some(*x as i64),
        AttrValue::I8(x) => Some(*x as i64),
        AttrValue::U64(x) => i64::try_from(*x).ok(),
        AttrValue::U32(x) => Some(*x as i64),
        AttrValue::U16(x) => Some(*x as i64),
        AttrValue::U8(x) => Some(*x as i64),
        AttrValue::I64Array(v) if v.len() == 1 => Some(v[0]),
        _ => None,
    }
}

fn attr_string(v: Option<&AttrValue>) -> Option<String> {
    match v? {
        AttrValue::VarLenString(s)
        | AttrValue::VarLenAsciiString(s)
        | AttrValue::String(s)
        | AttrValue::AsciiString(s) => Some(s.clone()),
        AttrValue::StringSized { value, .. } | AttrValue::AsciiStringSized { value, .. } => {
            Some(value.clone())
        }
        AttrValue::StringArray(v) | AttrValue::VarLenStringArray(v) if v.len() == 1 => Some(v[0].clone()),
        _ => None,
    }
}

fn demo_names(file: &File) -> Result<Vec<String>> {
    let data = file.group("data").map_err(|_| DataError::Missing { demo: "/".into(), key: "data".into() })?;
    let mut demos =
        data.groups().map_err(|source| DataError::Hdf5 { demo: "/".into(), key: "data".into(), source })?;
    sort_demos(&mut demos);
    Ok(demos)
}

fn read_mask(file: &File, filter: &str) -> Result<Vec<String>> {
    let ds = file.dataset(&format!("mask/{filter}")).map_err(|_| DataError::NoMask(filter.into()))?;
    let names = ds.read_string().map_err(|source| DataError::Hdf5 {
        demo: "mask".into(),
        key: filter.into(),
        source,
    })?;
    Ok(names.into_iter().map(|s| s.trim_end_matches('\0').to_string()).collect())
}

/// Default action mode for plain robomimic demo files (no `action_modes`).
pub const PLAIN_DEMO_MODE: i8 = action_mode::DEMO;
