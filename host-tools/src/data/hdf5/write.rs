//! Writing a [`Dataset`] in the robomimic layout, as h5py and robomimic read it.

use std::path::Path;

use hdf5_pure::{AttrValue, FileBuilder};

use super::{DataError, Result, WriteOptions};
use crate::data::Dataset;
use crate::labels;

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
