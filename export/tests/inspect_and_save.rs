//! `inspect` on good and bad bundles, and saving a bundle with its report.

mod common;

use foresight_core::bundle::Bundle;
use foresight_core::monitor::Monitor;
use foresight_export::{AlignedBytes, ExportOptions, ModelDims, ParityOptions, export, inspect};

fn small_export(parity: bool) -> foresight_export::ExportOutput {
    let mut model = common::exercised_model(&ModelDims::TINY, 8);
    model.config.futures = 4;
    let data = common::random_walks(&model, 1, 24, 4);
    let demo = common::latents(&model, &data);
    let opts = ExportOptions {
        bank_size: 16,
        calibration: foresight_export::CalibrationOptions {
            futures: 2,
            max_imagined_ticks: 8,
            ..Default::default()
        },
        parity: parity.then_some(ParityOptions { max_ticks: 20, ..ParityOptions::default() }),
        ..ExportOptions::default()
    };
    export(&model, &data, &demo, &opts).unwrap()
}

#[test]
fn inspect_reports_shapes_sizes_and_checks() {
    let out = small_export(false);
    let r = inspect(&out.bundle_bytes).unwrap();
    let a = AlignedBytes::new(&out.bundle_bytes);
    let b = Bundle::load(a.as_slice()).unwrap();
    assert_eq!(r.scratch_bytes, Monitor::scratch_bytes(&b));
    assert_eq!(r.bundle_bytes, out.bundle_bytes.len());
    assert_eq!(r.bank_size, 16);
    assert!(r.checksum_ok && r.validation_ok);
    let d = ModelDims::TINY;
    // encoder 2, embed, prior 1 + head, decoder in + 2 per block + out, policy lstm + head,
    // classifier fwd + bwd + 2 head layers.
    assert_eq!(r.layers.len(), 2 + 1 + 2 + 1 + 2 * d.decoder_blocks + 1 + 2 + 2 + 2);
    assert_eq!(r.layers[0].in_dim, d.obs_dim);
    assert!(r.parameters > 0 && r.macs_per_tick > 0);
    let text = r.to_string();
    for needle in ["checksum    ok", "validation  ok", "scratch", "MACs/tick", "encoder.0", "obs[6]"] {
        assert!(text.contains(needle), "{needle} missing in\n{text}");
    }
    println!("{text}");
}

#[test]
fn inspect_names_what_failed() {
    let out = small_export(false);
    let mut bad = out.bundle_bytes.clone();
    let n = bad.len();
    bad[n - 5] ^= 0x40;
    let e = inspect(&bad).unwrap_err().to_string();
    assert!(e.contains("checksum FAILED") && e.contains("payload CRC"), "{e}");
    assert!(e.contains("header (intact)"), "{e}");
    let e = inspect(&out.bundle_bytes[..100]).unwrap_err().to_string();
    assert!(e.contains("truncated"), "{e}");
    let e = inspect(b"not a bundle at all").unwrap_err().to_string();
    assert!(e.contains("bad magic"), "{e}");
    assert!(inspect(&[]).is_err());
}

#[test]
fn save_writes_bundle_and_report() {
    let out = small_export(true);
    let dir = std::env::temp_dir().join(format!("foresight-save-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.fsgt");
    let json = out.save(&path).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), out.bundle_bytes);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(v["parity"]["summary"]["verdict_agreement"].as_f64().is_some());
    assert!(v["parity"]["ticks"].as_array().is_some_and(|t| t.len() == 20));
    std::fs::remove_dir_all(&dir).unwrap();
}
