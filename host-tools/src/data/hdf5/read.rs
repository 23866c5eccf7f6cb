//! Reading a robomimic file into a [`Dataset`], with the validation the module documents.

use std::collections::HashMap;
use std::path::Path;

use hdf5_pure::{AttrValue, DType, File};

use super::{DataError, ReadOptions, Result, attr_int, attr_string, demo_names, open, read_mask, sort_demos};
use crate::data::keys::KeySpec;
use crate::data::{Dataset, Episode, StepClass};
use crate::labels;
use foresight_export::float_model::ObsKey;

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

pub(super) struct Ctx<'a> {
    pub(super) file: &'a File,
    pub(super) demo: &'a str,
}

impl Ctx<'_> {
    pub(super) fn err(&self, key: &str, source: hdf5_pure::Error) -> DataError {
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

    pub(super) fn require(&self, key: &str) -> Result<hdf5_pure::Dataset> {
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
    let specs = keys
        .iter()
        .map(|k| KeySpec::parse(k).map_err(|e| DataError::KeySpec { demo: first.clone(), source: e }))
        .collect::<Result<Vec<_>>>()?;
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

        // Observations, concatenated per step in key order, each key as its spec feeds it.
        let mut parts = Vec::with_capacity(keys.len());
        let mut w_here = Vec::with_capacity(keys.len());
        for spec in &specs {
            let key = format!("obs/{}", spec.name);
            let ds = cx.require(&key)?;
            let (v, raw) = cx.floats(&ds, &key, steps)?;
            let w = spec.width(raw).map_err(|e| DataError::KeySpec { demo: demo.clone(), source: e })?;
            let mut fed = Vec::with_capacity(steps * w);
            for row in v.chunks_exact(raw.max(1)) {
                spec.feed(row, &mut fed);
            }
            w_here.push(w);
            parts.push(fed);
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
