//! The robomimic HDF5 reader and writer against h5py: committed fixtures written by
//! `scripts/make_fixtures.py` (h5py 3.16), Rust -> Rust round trips, and Rust -> h5py (skipped
//! with a note when h5py is not installed; CI installs it).

use std::path::{Path, PathBuf};
use std::process::Command;

use foresight_host::data::hdf5::{self, DataError, ReadOptions, WriteOptions};
use foresight_host::data::{Dataset, StepClass, action_mode};
use foresight_host::{labels, sim};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn expected() -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fixture("expected.json")).unwrap()).unwrap()
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("foresight-{}-{name}", std::process::id()))
}

fn keys(order: &[&str]) -> ReadOptions {
    ReadOptions { obs_keys: Some(order.iter().map(|s| s.to_string()).collect()), ..Default::default() }
}

#[test]
fn reads_the_h5py_fixture_with_the_users_key_order() {
    let exp = expected();
    let order: Vec<&str> = exp["key_order"].as_array().unwrap().iter().map(|k| k.as_str().unwrap()).collect();
    let ds = hdf5::read(&fixture("good.hdf5"), &keys(&order)).unwrap();
    let names: Vec<_> = ds.episodes.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(names, ["demo_0", "demo_1", "demo_2"]);
    let widths: Vec<_> = ds.obs_keys.iter().map(|k| (k.name.as_str(), k.width)).collect();
    assert_eq!(
        widths,
        [("robot0_eef_pos", 3), ("robot0_gripper_qpos", 2), ("object", 7), ("robot0_eef_quat", 4)]
    );
    assert_eq!(ds.action_dim, 7);
    assert!(ds.env_args.contains("FixtureTask"), "{}", ds.env_args);
    for (e, n) in ds.episodes.iter().zip(exp["steps"].as_array().unwrap()) {
        assert_eq!(e.len() as u64, n.as_u64().unwrap());
        assert_eq!(e.obs.len(), e.len() * 16);
        assert!(e.success, "reward 1 at the last step");
    }
    // The observation rows are the keys' rows concatenated in the requested order (values are
    // f64 in the file, f32 here).
    let d2 = &ds.episodes[2];
    for (got, want) in d2.obs[..16].iter().zip(floats(&exp["first_obs_row_demo_2"])) {
        assert!((*got as f64 - want).abs() < 1e-6, "{got} vs {want}");
    }
    for (got, want) in d2.obs[d2.obs.len() - 16..].iter().zip(floats(&exp["last_obs_row_demo_2"])) {
        assert!((*got as f64 - want).abs() < 1e-6, "{got} vs {want}");
    }
    for (e, want) in ds.episodes.iter().zip(floats(&exp["actions_sum"])) {
        let sum: f64 = e.actions.iter().map(|&a| a as f64).sum();
        assert!((sum - want).abs() < 1e-4, "{sum} vs {want}");
    }
    // The stored three_class labels (computed by the script's own implementation of the rule).
    let want: Vec<i64> =
        exp["three_class_demo_2"].as_array().unwrap().iter().map(|v| v.as_i64().unwrap()).collect();
    let got: Vec<i64> = d2.classes.iter().map(|&c| c as u8 as i64).collect();
    assert_eq!(got, want);
    assert!(ds.episodes[0].action_modes.iter().all(|&m| m == action_mode::DEMO));
}

#[test]
fn quaternion_specs_feed_sign_free_rotations_in_place() {
    use foresight_host::data::keys::rot6;
    let raw = hdf5::read(&fixture("good.hdf5"), &keys(&["object", "robot0_eef_quat"])).unwrap();
    let fed = hdf5::read(&fixture("good.hdf5"), &keys(&["object@rot6:3", "robot0_eef_quat@rot6:0"])).unwrap();
    let widths: Vec<_> = fed.obs_keys.iter().map(|k| (k.name.as_str(), k.width)).collect();
    assert_eq!(widths, [("object@rot6:3", 9), ("robot0_eef_quat@rot6:0", 6)]);
    for (r, f) in raw.episodes.iter().zip(&fed.episodes) {
        for (rr, fr) in r.obs.chunks_exact(11).zip(f.obs.chunks_exact(15)) {
            assert_eq!(rr[..3], fr[..3]);
            assert_eq!(rot6(rr[3..7].try_into().unwrap()), fr[3..9]);
            assert_eq!(rot6(rr[7..11].try_into().unwrap()), fr[9..15]);
        }
    }
    // A quaternion that does not fit in its key is refused, naming the demo and the spec.
    let err = hdf5::read(&fixture("good.hdf5"), &keys(&["object@rot6:4"])).unwrap_err().to_string();
    assert!(err.contains("demo_0") && err.contains("object@rot6:4"), "{err}");
    let err = hdf5::read(&fixture("good.hdf5"), &keys(&["object@rot6"])).unwrap_err().to_string();
    assert!(err.contains("expected `name@rot6:OFFSET"), "{err}");
}

#[test]
fn default_key_order_is_sorted_and_masks_filter_demos() {
    let ds = hdf5::read(&fixture("good.hdf5"), &ReadOptions::default()).unwrap();
    let names: Vec<_> = ds.obs_keys.iter().map(|k| k.name.as_str()).collect();
    assert_eq!(names, ["object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]);
    let train = ReadOptions { filter: Some("train".into()), ..Default::default() };
    let ds = hdf5::read(&fixture("good.hdf5"), &train).unwrap();
    let names: Vec<_> = ds.episodes.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(names, ["demo_0", "demo_2"]);
    let missing = ReadOptions { filter: Some("nope".into()), ..Default::default() };
    assert!(matches!(hdf5::read(&fixture("good.hdf5"), &missing), Err(DataError::NoMask(_))));
}

#[test]
fn labels_are_derived_when_the_file_has_none_and_match_the_stored_ones() {
    // Same episodes (same seed in the script), float32, gzip-chunked, latest format, no labels.
    let a = hdf5::read(&fixture("good.hdf5"), &ReadOptions::default()).unwrap();
    let b = hdf5::read(&fixture("good_nolabels_gzip.hdf5"), &ReadOptions::default()).unwrap();
    assert_eq!(a.episodes.len(), b.episodes.len());
    for (x, y) in a.episodes.iter().zip(&b.episodes) {
        assert_eq!(x.action_modes, y.action_modes);
        assert_eq!(x.classes, y.classes, "{}", x.name);
        assert_eq!(x.obs.len(), y.obs.len());
    }
    let c = &b.episodes[2].classes;
    assert!(c.contains(&StepClass::PreIntervention) && c.contains(&StepClass::Intervention));
}

#[test]
fn info_summarises_a_file() {
    let info = hdf5::info(&fixture("good.hdf5")).unwrap();
    assert_eq!(info.demos.len(), 3);
    assert_eq!(info.steps, 71);
    assert_eq!(info.total_attr, Some(71));
    assert!(info.first_demo_keys.iter().any(|k| k.key == "obs/object" && k.shape == [12, 7]));
    assert_eq!(info.masks, [("train".to_string(), 2), ("valid".to_string(), 1)]);
}

/// Every bad fixture has one defect in `demo_1`; the error must name that demo and the key.
#[test]
fn bad_files_name_the_demo_and_the_key() {
    let cases: [(&str, &str); 9] = [
        ("missing_obs_key", "obs/object"),
        ("missing_actions", "actions"),
        ("ragged", "actions"),
        ("wrong_dtype", "actions"),
        ("nan_obs", "obs/robot0_eef_pos"),
        ("inf_action", "actions"),
        ("wrong_width", "obs/robot0_gripper_qpos"),
        ("bad_mode", "action_modes"),
        ("num_samples", "actions"),
    ];
    for (name, key) in cases {
        let err = hdf5::read(&fixture(&format!("bad_{name}.hdf5")), &ReadOptions::default()).expect_err(name);
        let msg = err.to_string();
        assert!(
            msg.starts_with(&format!("demo_1/{key}")) || msg.starts_with("demo_1: missing"),
            "{name}: {msg}"
        );
        assert!(msg.contains(key), "{name}: {msg}");
        let kind_ok = match name {
            "missing_obs_key" | "missing_actions" => matches!(err, DataError::Missing { .. }),
            "ragged" | "num_samples" => matches!(err, DataError::Ragged { .. }),
            "wrong_dtype" => matches!(err, DataError::Dtype { .. }),
            "nan_obs" | "inf_action" => matches!(err, DataError::NonFinite { .. }),
            "wrong_width" => matches!(err, DataError::Shape { .. }),
            "bad_mode" => matches!(err, DataError::BadValue { step: 4, .. }),
            _ => false,
        };
        assert!(kind_ok, "{name}: {err:?}");
    }
    let err = hdf5::read(&fixture("bad_nan_obs.hdf5"), &ReadOptions::default()).unwrap_err();
    assert!(matches!(err, DataError::NonFinite { step: 2, .. }), "{err:?}");
    let err = hdf5::read(&fixture("expected.json"), &ReadOptions::default()).unwrap_err();
    assert!(matches!(err, DataError::Open { .. }), "{err:?}");
}

fn small_built_in_dataset() -> Dataset {
    let mut ds = sim::generate_supervised(4, 11, sim::SupervisorRules::default(), sim::HORIZON);
    let demos = sim::generate_demos(2, 5, 0.05, sim::HORIZON);
    for (i, mut e) in demos.episodes.into_iter().enumerate() {
        e.name = format!("demo_{}", 4 + i);
        ds.episodes.push(e);
    }
    ds
}

fn key_opts(ds: &Dataset) -> ReadOptions {
    ReadOptions { obs_keys: Some(ds.obs_keys.iter().map(|k| k.name.clone()).collect()), ..Default::default() }
}

#[test]
fn rust_write_then_rust_read_is_lossless() {
    let ds = small_built_in_dataset();
    let opts = WriteOptions { masks: vec![("train".into(), vec!["demo_0".into(), "demo_5".into()])] };
    let bytes = hdf5::to_bytes(&ds, &opts).unwrap();
    let back = hdf5::read_bytes(bytes.clone(), &key_opts(&ds)).unwrap();
    assert_eq!(back, ds);
    let path = temp_path("roundtrip.hdf5");
    hdf5::write(&path, &ds, &opts).unwrap();
    let train = ReadOptions { filter: Some("train".into()), ..key_opts(&ds) };
    let back = hdf5::read(&path, &train).unwrap();
    assert_eq!(back.episodes.len(), 2);
    assert_eq!(back.episodes[1], ds.episodes[5]);
    let _ = std::fs::remove_file(&path);
}

fn h5py_available() -> bool {
    Command::new("python3").args(["-c", "import h5py"]).output().map(|o| o.status.success()).unwrap_or(false)
}

/// h5py reads what we write, with robomimic's own access patterns (`num_samples`, `total`,
/// `json.loads(env_args)`, `mask` as bytes).
#[test]
fn files_we_write_open_in_h5py() {
    if !h5py_available() {
        eprintln!(
            "NOTE: skipping files_we_write_open_in_h5py: python3 with h5py not found (pip install h5py==3.16.*)"
        );
        return;
    }
    let ds = small_built_in_dataset();
    let path = temp_path("h5py.hdf5");
    let opts = WriteOptions { masks: vec![("valid".into(), vec!["demo_1".into(), "demo_3".into()])] };
    hdf5::write(&path, &ds, &opts).unwrap();
    let script = r#"
import sys, json, h5py, numpy as np
f = h5py.File(sys.argv[1], "r")
demos = sorted(f["data"].keys(), key=lambda x: int(x[5:]))
out = {"demos": demos, "total": int(f["data"].attrs["total"]),
       "env": json.loads(f["data"].attrs["env_args"])["env_name"],
       "mask": [m.decode() for m in f["mask/valid"][:]], "eps": []}
for d in demos:
    g = f["data/" + d]
    obs = np.concatenate([g["obs/" + k][:] for k in sys.argv[2].split(",")], axis=1)
    out["eps"].append({"n": int(g.attrs["num_samples"]), "obs_sum": float(obs.astype(np.float64).sum()),
        "obs_shape": list(obs.shape), "act_shape": list(g["actions"].shape),
        "modes": g["action_modes"][:].tolist(), "intv": g["intv_labels"][:].tolist(),
        "three": g["three_class"][:].tolist(), "reward": float(g["rewards"][:].sum()),
        "dones": int(g["dones"][:].sum()), "success": int(g.attrs["success"])})
print(json.dumps(out))
"#;
    let keys: Vec<_> = ds.obs_keys.iter().map(|k| k.name.as_str()).collect();
    let out = Command::new("python3").args(["-c", script]).arg(&path).arg(keys.join(",")).output().unwrap();
    let _ = std::fs::remove_file(&path);
    assert!(out.status.success(), "h5py failed: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let total: usize = ds.episodes.iter().map(|e| e.len()).sum();
    assert_eq!(v["total"].as_u64().unwrap() as usize, total);
    assert_eq!(v["env"], sim::ENV_NAME);
    assert_eq!(v["mask"], serde_json::json!(["demo_1", "demo_3"]));
    let eps = v["eps"].as_array().unwrap();
    assert_eq!(eps.len(), ds.episodes.len());
    for (e, p) in ds.episodes.iter().zip(eps) {
        assert_eq!(p["n"].as_u64().unwrap() as usize, e.len());
        assert_eq!(p["obs_shape"], serde_json::json!([e.len(), ds.obs_dim()]));
        assert_eq!(p["act_shape"], serde_json::json!([e.len(), 7]));
        let sum: f64 = e.obs.iter().map(|&x| x as f64).sum();
        assert!((p["obs_sum"].as_f64().unwrap() - sum).abs() < 1e-6 * (1.0 + sum.abs()));
        let modes: Vec<i64> = e.action_modes.iter().map(|&m| m as i64).collect();
        assert_eq!(p["modes"], serde_json::json!(modes));
        let intv: Vec<i64> = labels::intv_labels(&e.action_modes).iter().map(|&m| m as i64).collect();
        assert_eq!(p["intv"], serde_json::json!(intv));
        let three: Vec<i64> = e.classes.iter().map(|&c| c as u8 as i64).collect();
        assert_eq!(p["three"], serde_json::json!(three));
        assert_eq!(p["success"].as_i64().unwrap(), e.success as i64);
        assert_eq!(p["dones"].as_i64().unwrap(), 1);
    }
}

/// The documented limit of hdf5-pure 0.47: HDF5 >= 2.0 "latest"-format files (data layout v5) are
/// refused with an error that names the demo and key, not a panic or garbage.
#[test]
fn latest_format_files_fail_cleanly() {
    match hdf5::read(&fixture("latest_format.hdf5"), &ReadOptions::default()) {
        // If a future hdf5-pure reads layout v5, the data must be right: one demo of 9 steps.
        Ok(ds) => assert_eq!(ds.episodes[0].len(), 9),
        Err(e) => {
            let msg = e.to_string();
            assert!(matches!(e, DataError::Hdf5 { .. }), "{e:?}");
            assert!(msg.starts_with("demo_0/"), "{msg}");
        }
    }
}
