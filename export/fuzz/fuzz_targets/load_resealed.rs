//! Fuzz target past the checksums: the input is a *payload*, sealed with the seed bundle's header
//! by the core's writer (payload length and both CRCs recomputed), so every input reaches rkyv's
//! structural validation and the semantic checks. Loading must never panic; a payload that loads
//! must run ticks.
#![no_main]

use foresight_core::bundle::Bundle;
use foresight_core::format::{Header, write_bundle};
use foresight_core::monitor::Monitor;
use foresight_export::AlignedBytes;
use libfuzzer_sys::fuzz_target;

static SEED: &[u8] = include_bytes!("../corpus/load_bundle/seed.fsgt");

fn seed_header() -> Header {
    let hlen = u32::from_le_bytes([SEED[4], SEED[5], SEED[6], SEED[7]]) as usize;
    postcard::from_bytes(&SEED[8..8 + hlen]).expect("seed header")
}

fuzz_target!(|payload: &[u8]| {
    let header = seed_header();
    let mut out = vec![0u8; payload.len() + 512];
    let Ok(n) = write_bundle(&header, payload, &mut out) else { return };
    out.truncate(n);
    let aligned = AlignedBytes::new(&out);
    let Ok(bundle) = Bundle::load(aligned.as_slice()) else { return };
    let mut scratch = vec![0u8; Monitor::scratch_bytes(&bundle)];
    let Ok(mut m) = Monitor::new(&bundle, &mut scratch) else { return };
    let sh = *bundle.shape();
    let obs = vec![0.0f32; sh.obs];
    let act = vec![0.0f32; sh.action];
    for _ in 0..sh.history.max(sh.window) + 2 {
        let v = m.step(&obs, &act);
        assert!(v.ood_score.is_finite());
    }
});
