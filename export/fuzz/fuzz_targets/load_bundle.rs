//! Fuzz target: any bytes through `Bundle::load` (from a 16-aligned copy), `inspect`, and, when a
//! bundle loads, a few monitor ticks on inputs derived from the same bytes. Must never panic,
//! read out of bounds or hang.
#![no_main]

use foresight_core::bundle::Bundle;
use foresight_core::monitor::Monitor;
use foresight_export::{AlignedBytes, inspect};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let aligned = AlignedBytes::new(data);
    let loaded = Bundle::load(aligned.as_slice());
    // inspect must agree with load.
    assert_eq!(inspect(data).is_ok(), loaded.is_ok());
    let Ok(bundle) = loaded else { return };
    let need = Monitor::scratch_bytes(&bundle);
    if need > 64 << 20 {
        return; // a valid but huge configuration: loading is what is fuzzed here
    }
    let mut scratch = vec![0u8; need];
    let Ok(mut m) = Monitor::new(&bundle, &mut scratch) else { return };
    let sh = *bundle.shape();
    if sh.futures * sh.horizon > 4096 {
        return;
    }
    let obs: Vec<f32> = (0..sh.obs).map(|i| data.get(i).map_or(0.0, |b| f32::from(*b) / 64.0 - 2.0)).collect();
    let act: Vec<f32> = (0..sh.action).map(|i| data.get(i + 7).map_or(0.0, |b| f32::from(*b) / 128.0 - 1.0)).collect();
    for _ in 0..sh.history.max(sh.window) + 2 {
        let v = m.step(&obs, &act);
        assert!(v.ood_score.is_finite());
    }
});
