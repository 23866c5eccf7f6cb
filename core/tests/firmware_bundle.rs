//! The firmware proof's inputs, generated here and never edited by hand:
//! `tests/firmware/tiny.fsgt` (a tiny random bundle) and `tests/firmware/expected-verdicts.txt`
//! (the host's verdicts for the firmware's input sequence, one hex line per tick).
//!
//! This test fails if the committed files differ from what this build generates. To regenerate:
//! `FORESIGHT_BLESS=1 cargo test -p foresight-core --test firmware_bundle`.

mod common;

use common::{TestDims, bundle, random_model, test_config};
use foresight_core::bundle::Bundle;
use foresight_core::monitor::Monitor;

/// Must match `tests/firmware/src/app.rs`.
const TICKS: usize = 12;

fn fill_inputs(t: usize, obs: &mut [f32], act: &mut [f32]) {
    for (i, o) in obs.iter_mut().enumerate() {
        *o = ((t * 7 + i * 3) % 17) as f32 * 0.2 - 1.6;
    }
    for (i, a) in act.iter_mut().enumerate() {
        *a = ((t * 5 + i * 2) % 11) as f32 * 0.18 - 0.9;
    }
}

fn dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/firmware")
}

#[test]
fn firmware_bundle_and_verdicts_are_current() {
    let model = random_model(&TestDims::TINY, test_config(0xF1A5), 0xF1A5);
    let bytes = bundle(&model);
    let bundle = Bundle::load(&bytes).unwrap();
    let mut mem = vec![0u8; Monitor::scratch_bytes(&bundle)];
    assert!(mem.len() <= 1 << 16, "the firmware's scratch is 64 KiB");
    let mut mon = Monitor::new(&bundle, &mut mem).unwrap();
    let (mut obs, mut act) = (vec![0f32; bundle.shape().obs], vec![0f32; bundle.shape().action]);
    let mut text = String::new();
    for t in 0..TICKS {
        fill_inputs(t, &mut obs, &mut act);
        let v = mon.step(&obs, &act);
        for b in v.to_bytes() {
            text.push_str(&format!("{b:02x}"));
        }
        text.push('\n');
    }
    let (bundle_path, verdict_path) = (dir().join("tiny.fsgt"), dir().join("expected-verdicts.txt"));
    if std::env::var_os("FORESIGHT_BLESS").is_some() {
        std::fs::write(&bundle_path, &bytes[..]).unwrap();
        std::fs::write(&verdict_path, &text).unwrap();
    }
    let on_disk =
        std::fs::read(&bundle_path).expect("tests/firmware/tiny.fsgt (regenerate: see the module docs)");
    assert!(on_disk == bytes[..], "tests/firmware/tiny.fsgt is stale: regenerate it (see the module docs)");
    let expected = std::fs::read_to_string(&verdict_path).unwrap();
    assert_eq!(expected, text, "tests/firmware/expected-verdicts.txt is stale: regenerate it");
}
