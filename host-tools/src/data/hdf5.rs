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

use std::collections::HashMap;
use std::path::Path;

use hdf5_pure::{AttrValue, DType, File, FileBuilder};

use super::{Dataset, Episode, StepClass, action_mode};
use crate::labels;
use foresight_export::float_model::ObsKey;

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
    /// Observation keys to concatenate, in this order. `None`: every key under the first demo's
    /// `obs`, sorted by name.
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

/// Read a dataset file. Cost: the whole file is read into memory once.
pub fn read(path: &Path, opts: &ReadOptions) -> Result<Dataset> {
    read_file(&open(path)?, opts)
}

/// Read from bytes already in memory.
pub fn read_bytes(bytes: Vec<u8>, opts: &ReadOptions) -> Result<Dataset> {
    let file =
        File::from_bytes(bytes).map_err(|source| DataError::Open { path: "<bytes>".into(), source })?;
    read_file(&file, opts)
}

struct Ctx<'a> {
    file: &'a File,
    demo: &'a str,
}

impl Ctx<'_> {
    fn err(&self, key: &str, source: hdf5_pure::Error) -> DataError {
        DataError::Hdf5 { demo: self.demo.into(), key: key.into(), source }
    }

    fn dataset(&self, key: &str) -> Result<Option<hdf5_pure::Dataset>> {
        let group = self.file.group(&format!("data/{}", self.demo)).map_err(|e| self.err(key, e))?;
        let (parent, name) = match key.rsplit_once('/') {
            Some((p, n)) => (Some(p), n),
            None => (None, key),
        };
        let names = match parent {
            None => group.datasets(),
            Some(p) => match group.groups().map_err(|e| self.err(key, e))?.iter().any(|g| g == p) {
                true => self.file.group(&format!("data/{}/{p}", self.demo)).and_then(|g| g.datasets()),
                false => return Ok(None),
            },
        }
        .map_err(|e| self.err(key, e))?;
        if !names.iter().any(|n| n == name) {
            return Ok(None);
        }
        self.file.dataset(&format!("data/{}/{key}", self.demo)).map(Some).map_err(|e| self.err(key, e))
    }

    fn require(&self, key: &str) -> Result<hdf5_pure::Dataset> {
        self.dataset(key)?.ok_or_else(|| DataError::Missing { demo: self.demo.into(), key: key.into() })
    }

    /// A float dataset of `rows` rows as `[rows x width]`; 1-D counts as width 1.
    fn floats(&self, ds: &hdf5_pure::Dataset, key: &str, rows: usize) -> Result<(Vec<f32>, usize)> {
        let dtype = ds.dtype().map_err(|e| self.err(key, e))?;
        if !matches!(dtype, DType::F32 | DType::F64) {
            return Err(self.dtype(key, &dtype, "f32 or f64"));
        }
        let shape = ds.shape().map_err(|e| self.err(key, e))?;
        let width = self.rows_and_width(key, &shape, rows)?;
        let v = ds.read_f32().map_err(|e| self.err(key, e))?;
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(DataError::NonFinite {
                demo: self.demo.into(),
                key: key.into(),
                step: i / width.max(1),
                value: v[i],
            });
        }
        Ok((v, width))
    }

    fn rows_and_width(&self, key: &str, shape: &[u64], rows: usize) -> Result<usize> {
        let (n, width) = match shape {
            [n] => (*n as usize, 1),
            [n, w] => (*n as usize, *w as usize),
            _ => {
                return Err(DataError::Shape {
                    demo: self.demo.into(),
                    key: key.into(),
                    shape: shape.to_vec(),
                    expected: "[steps] or [steps x width]".into(),
                });
            }
        };
        if n != rows {
            return Err(DataError::Ragged {
                demo: self.demo.into(),
                key: key.into(),
                rows: n,
                expected: rows,
            });
        }
        Ok(width)
    }

    fn dtype(&self, key: &str, dtype: &DType, expected: &'static str) -> DataError {
        DataError::Dtype { demo: self.demo.into(), key: key.into(), dtype: format!("{dtype}"), expected }
    }

    /// A per-step integer dataset (integer dtype, or floats with integral values).
    fn ints(&self, ds: &hdf5_pure::Dataset, key: &str, rows: usize) -> Result<Vec<i64>> {
        let dtype = ds.dtype().map_err(|e| self.err(key, e))?;
        let shape = ds.shape().map_err(|e| self.err(key, e))?;
        let width = self.rows_and_width(key, &shape, rows)?;
        if width != 1 {
            return Err(DataError::Shape {
                demo: self.demo.into(),
                key: key.into(),
                shape,
                expected: "[steps]".into(),
            });
        }
        match dtype {
            DType::I8
            | DType::I16
            | DType::I32
            | DType::I64
            | DType::U8
            | DType::U16
            | DType::U32
            | DType::U64 => ds.read_i64().map_err(|e| self.err(key, e)),
            DType::F32 | DType::F64 => {
                let v = ds.read_f64().map_err(|e| self.err(key, e))?;
                v.iter()
                    .enumerate()
                    .map(|(step, &x)| {
                        if x.fract() == 0.0 && x.abs() < 1e9 {
                            Ok(x as i64)
                        } else {
                            Err(DataError::BadValue {
                                demo: self.demo.into(),
                                key: key.into(),
                                step,
                                value: x,
                            })
                        }
                    })
                    .collect()
            }
            other => Err(self.dtype(key, &other, "an integer type")),
        }
    }

    fn bad(&self, key: &str, step: usize, value: i64) -> DataError {
        DataError::BadValue { demo: self.demo.into(), key: key.into(), step, value: value as f64 }
    }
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

fn read_file(file: &File, opts: &ReadOptions) -> Result<Dataset> {
    let all = demo_names(file)?;
    let demos = match &opts.filter {
        None => all.clone(),
        Some(f) => {
            let mut listed = read_mask(file, f)?;
            if let Some(d) = listed.iter().find(|d| !all.contains(d)) {
                return Err(DataError::MaskDemo { filter: f.clone(), demo: d.clone() });
            }
            sort_demos(&mut listed);
            listed
        }
    };
    let Some(first) = demos.first() else { return Err(DataError::NoDemos) };
    let keys: Vec<String> = match &opts.obs_keys {
        Some(k) => k.clone(),
        None => {
            let mut k = file
                .group(&format!("data/{first}/obs"))
                .and_then(|g| g.datasets())
                .map_err(|_| DataError::Missing { demo: first.clone(), key: "obs".into() })?;
            k.sort();
            k
        }
    };
    let data_attrs = file.group("data").and_then(|g| g.attrs()).map_err(|source| DataError::Hdf5 {
        demo: "data".into(),
        key: "attrs".into(),
        source,
    })?;
    let env_args = attr_string(data_attrs.get("env_args")).unwrap_or_default();

    let mut widths: Option<Vec<usize>> = None;
    let mut action_dim: Option<usize> = None;
    let mut episodes = Vec::with_capacity(demos.len());
    for demo in &demos {
        let cx = Ctx { file, demo };
        let actions_ds = cx.require("actions")?;
        let shape = actions_ds.shape().map_err(|e| cx.err("actions", e))?;
        let attrs: HashMap<String, AttrValue> =
            file.group(&format!("data/{demo}")).and_then(|g| g.attrs()).map_err(|e| cx.err("attrs", e))?;
        let steps = shape.first().copied().unwrap_or(0) as usize;
        if let Some(n) = attr_int(attrs.get("num_samples")) {
            if n != steps as i64 {
                return Err(DataError::Ragged {
                    demo: demo.clone(),
                    key: "actions".into(),
                    rows: steps,
                    expected: n.max(0) as usize,
                });
            }
        }
        let (actions, a_dim) = cx.floats(&actions_ds, "actions", steps)?;
        if *action_dim.get_or_insert(a_dim) != a_dim {
            return Err(DataError::Shape {
                demo: demo.clone(),
                key: "actions".into(),
                shape,
                expected: format!("[{steps} x {}] like the first demo", action_dim.unwrap_or(0)),
            });
        }

        // Observations, concatenated per step in key order.
        let mut parts = Vec::with_capacity(keys.len());
        let mut w_here = Vec::with_capacity(keys.len());
        for k in &keys {
            let key = format!("obs/{k}");
            let ds = cx.require(&key)?;
            let (v, w) = cx.floats(&ds, &key, steps)?;
            w_here.push(w);
            parts.push(v);
        }
        let w0 = widths.get_or_insert_with(|| w_here.clone());
        if let Some(i) = (0..keys.len()).find(|&i| w0[i] != w_here[i]) {
            return Err(DataError::Shape {
                demo: demo.clone(),
                key: format!("obs/{}", keys[i]),
                shape: vec![steps as u64, w_here[i] as u64],
                expected: format!("width {} like the first demo", w0[i]),
            });
        }
        let obs_dim: usize = w_here.iter().sum();
        let mut obs = Vec::with_capacity(steps * obs_dim);
        for t in 0..steps {
            for (p, &w) in parts.iter().zip(&w_here) {
                obs.extend_from_slice(&p[t * w..(t + 1) * w]);
            }
        }

        let (rewards, rw) = cx.floats(&cx.require("rewards")?, "rewards", steps)?;
        if rw != 1 {
            return Err(DataError::Shape {
                demo: demo.clone(),
                key: "rewards".into(),
                shape: vec![steps as u64, rw as u64],
                expected: "[steps]".into(),
            });
        }
        // dones: only validated (ints or floats, one per step).
        let dones = cx.require("dones")?;
        let ddt = dones.dtype().map_err(|e| cx.err("dones", e))?;
        if matches!(ddt, DType::F32 | DType::F64) {
            cx.floats(&dones, "dones", steps)?;
        } else {
            cx.ints(&dones, "dones", steps)?;
        }

        let action_modes: Vec<i8> = match (cx.dataset("action_modes")?, opts.default_action_mode) {
            (Some(ds), _) => cx
                .ints(&ds, "action_modes", steps)?
                .into_iter()
                .enumerate()
                .map(|(t, m)| match m {
                    -1..=2 => Ok(m as i8),
                    _ => Err(cx.bad("action_modes", t, m)),
                })
                .collect::<Result<_>>()?,
            (None, Some(m)) => vec![m; steps],
            (None, None) => {
                return Err(DataError::Missing { demo: demo.clone(), key: "action_modes".into() });
            }
        };

        let classes: Vec<StepClass> = if let Some(ds) = cx.dataset("three_class")? {
            cx.ints(&ds, "three_class", steps)?
                .into_iter()
                .enumerate()
                .map(|(t, v)| labels::class_of_index(v).ok_or_else(|| cx.bad("three_class", t, v)))
                .collect::<Result<_>>()?
        } else if let Some(ds) = cx.dataset("intv_labels")? {
            cx.ints(&ds, "intv_labels", steps)?
                .into_iter()
                .enumerate()
                .map(|(t, v)| labels::class_of_intv_label(v).ok_or_else(|| cx.bad("intv_labels", t, v)))
                .collect::<Result<_>>()?
        } else {
            labels::classes_from_action_modes(&action_modes)
        };

        let success = match attr_int(attrs.get("success")) {
            Some(s) => s != 0,
            None => rewards.iter().any(|&r| r >= 1.0),
        };
        episodes.push(Episode { name: demo.clone(), obs, actions, action_modes, classes, rewards, success });
    }
    let widths = widths.unwrap_or_default();
    Ok(Dataset {
        obs_keys: keys.into_iter().zip(widths).map(|(name, width)| ObsKey { name, width }).collect(),
        action_dim: action_dim.unwrap_or(0),
        episodes,
        env_args,
    })
}

/// Summary of a file (demo names, steps, the first demo's datasets, masks).
pub fn info(path: &Path) -> Result<FileInfo> {
    let file = open(path)?;
    let demos = demo_names(&file)?;
    let mut steps = 0;
    for d in &demos {
        let cx = Ctx { file: &file, demo: d };
        let shape = cx.require("actions")?.shape().map_err(|e| cx.err("actions", e))?;
        steps += shape.first().copied().unwrap_or(0) as usize;
    }
    let attrs = file.group("data").and_then(|g| g.attrs()).unwrap_or_default();
    let mut first_demo_keys = Vec::new();
    if let Some(d) = demos.first() {
        let mut stack = vec![String::new()];
        while let Some(prefix) = stack.pop() {
            let gpath =
                format!("data/{d}{}", if prefix.is_empty() { String::new() } else { format!("/{prefix}") });
            let Ok(g) = file.group(&gpath) else { continue };
            let join = |n: &str| if prefix.is_empty() { n.to_string() } else { format!("{prefix}/{n}") };
            for n in g.datasets().unwrap_or_default() {
                if let Ok(ds) = file.dataset(&format!("{gpath}/{n}")) {
                    first_demo_keys.push(KeyInfo {
                        key: join(n.as_str()),
                        shape: ds.shape().unwrap_or_default(),
                        dtype: ds.dtype().map(|t| format!("{t}")).unwrap_or_else(|_| "?".into()),
                    });
                }
            }
            stack.extend(g.groups().unwrap_or_default().iter().map(|n| join(n.as_str())));
        }
        first_demo_keys.sort_by(|a, b| a.key.cmp(&b.key));
    }
    let mut masks = Vec::new();
    if let Ok(m) = file.group("mask") {
        for n in m.datasets().unwrap_or_default() {
            masks.push((n.clone(), read_mask(&file, &n).map(|v| v.len()).unwrap_or(0)));
        }
        masks.sort();
    }
    Ok(FileInfo {
        demos,
        steps,
        total_attr: attr_int(attrs.get("total")),
        env_args: attr_string(attrs.get("env_args")),
        first_demo_keys,
        masks,
    })
}

/// Serialize a dataset in the robomimic layout: per demo `obs/<key>` (f32 `[T x w]`), `actions`
/// (f32 `[T x A]`), `rewards` (f32), `dones` (i64, 1 at the last step), `action_modes`,
/// `intv_labels`, `three_class` (i64), attributes `num_samples`, `success`; `data.total`,
/// `data.env_args`; `mask/<name>` as fixed-length byte strings like robomimic's.
pub fn to_bytes(ds: &Dataset, opts: &WriteOptions) -> Result<Vec<u8>> {
    let werr = |message: String| DataError::Write { path: "<bytes>".into(), message };
    let obs_dim = ds.obs_dim();
    let mut b = FileBuilder::new();
    let mut data = b.create_group("data");
    let total: usize = ds.episodes.iter().map(|e| e.len()).sum();
    data.set_attr("total", AttrValue::I64(total as i64));
    // A variable-length UTF-8 string, as h5py writes a `str` attribute.
    data.set_attr("env_args", AttrValue::VarLenString(ds.env_args.clone()));
    for ep in &ds.episodes {
        let t = ep.len();
        let check = |what: &str, n: usize, want: usize| {
            if n == want {
                Ok(())
            } else {
                Err(werr(format!("{}/{what}: {n} values, expected {want}", ep.name)))
            }
        };
        check("obs", ep.obs.len(), t * obs_dim)?;
        check("actions", ep.actions.len(), t * ds.action_dim)?;
        check("classes", ep.classes.len(), t)?;
        check("rewards", ep.rewards.len(), t)?;
        if t == 0 {
            return Err(werr(format!("{}: empty episode", ep.name)));
        }
        let mut g = data.create_group(&ep.name);
        g.set_attr("num_samples", AttrValue::I64(t as i64));
        g.set_attr("success", AttrValue::I64(ep.success as i64));
        let mut obs = g.create_group("obs");
        let mut offset = 0;
        for k in &ds.obs_keys {
            let mut col = Vec::with_capacity(t * k.width);
            for row in ep.obs.chunks_exact(obs_dim) {
                col.extend_from_slice(&row[offset..offset + k.width]);
            }
            obs.create_dataset(&k.name).with_f32_data(&col).with_shape(&[t as u64, k.width as u64]);
            offset += k.width;
        }
        g.add_group(obs.finish());
        g.create_dataset("actions").with_f32_data(&ep.actions).with_shape(&[t as u64, ds.action_dim as u64]);
        g.create_dataset("rewards").with_f32_data(&ep.rewards);
        let mut dones = vec![0i64; t];
        dones[t - 1] = 1;
        g.create_dataset("dones").with_i64_data(&dones);
        let modes: Vec<i64> = ep.action_modes.iter().map(|&m| m as i64).collect();
        g.create_dataset("action_modes").with_i64_data(&modes);
        let intv: Vec<i64> = labels::intv_labels_from_classes(&ep.action_modes, &ep.classes)
            .iter()
            .map(|&l| l as i64)
            .collect();
        g.create_dataset("intv_labels").with_i64_data(&intv);
        let three: Vec<i64> = ep.classes.iter().map(|&c| c as u8 as i64).collect();
        g.create_dataset("three_class").with_i64_data(&three);
        data.add_group(g.finish());
    }
    b.add_group(data.finish());
    if !opts.masks.is_empty() {
        let mut mask = b.create_group("mask");
        for (name, demos) in &opts.masks {
            let width = demos.iter().map(|d| d.len()).max().unwrap_or(1).max(1) as u32;
            let names: Vec<&str> = demos.iter().map(|s| s.as_str()).collect();
            mask.create_dataset(name)
                .with_ascii_strings_sized(&names, width)
                .map_err(|e| werr(format!("mask/{name}: {e}")))?;
        }
        b.add_group(mask.finish());
    }
    b.finish().map_err(|e| werr(e.to_string()))
}

/// Write a dataset file (see [`to_bytes`]).
pub fn write(path: &Path, ds: &Dataset, opts: &WriteOptions) -> Result<()> {
    let bytes = to_bytes(ds, opts).map_err(|e| match e {
        DataError::Write { message, .. } => DataError::Write { path: path.display().to_string(), message },
        other => other,
    })?;
    std::fs::write(path, bytes)
        .map_err(|e| DataError::Write { path: path.display().to_string(), message: e.to_string() })
}

/// Default action mode for plain robomimic demo files (no `action_modes`).
pub const PLAIN_DEMO_MODE: i8 = action_mode::DEMO;
