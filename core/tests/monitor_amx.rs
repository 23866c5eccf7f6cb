//! The tick on `Kernels::Amx` gives the same verdict bytes as on the compiled path, whole
//! (`step`) and in slices (`begin` + `advance`), with batches that fill AMX tiles (40 futures:
//! full and partial 16-row tiles). Runs only where the CPU has AMX-INT8 and the kernel grants
//! tile data; says so when skipped.

#![cfg(target_arch = "x86_64")]

mod common;

use common::{OwnedModel, TestDims, inputs, test_config};
use foresight_core::bundle::Bundle;
use foresight_core::kernels::{AmxGrant, Kernels};
use foresight_core::monitor::{Monitor, Reason};

#[test]
fn amx_tick_equals_compiled_tick() {
    let Some(grant) = AmxGrant::request() else {
        eprintln!(
            "skipping amx: {}",
            if AmxGrant::cpu_supports() { "the kernel refused tile data" } else { "CPU lacks AMX-INT8" }
        );
        return;
    };
    for (dims, seed) in [(TestDims::TINY, 41), (TestDims::DEEP, 42)] {
        let mut cfg = test_config(seed);
        cfg.futures = 40;
        let m = OwnedModel::random(&dims, cfg, seed);
        let bytes = m.bundle();
        let b = Bundle::load(&bytes).unwrap();
        let d = b.header().dims;
        let (mut m1, mut m2) = (vec![0u8; Monitor::scratch_bytes(&b)], vec![0u8; Monitor::scratch_bytes(&b)]);
        let mut compiled = Monitor::new(&b, &mut m1).unwrap();
        let mut amx = Monitor::new(&b, &mut m2).unwrap();
        amx.set_kernels(Kernels::Amx(grant));
        assert_eq!(amx.kernels().name(), "amx");
        let mut scored = 0;
        for t in 0..14 {
            let (o, a) = inputs(&d, t, 0.4);
            let want = compiled.step(&o, &a);
            let got = if t % 2 == 0 {
                amx.step(&o, &a)
            } else {
                amx.begin(&o, &a);
                loop {
                    if let Some(v) = amx.advance(17) {
                        break v;
                    }
                }
            };
            assert_eq!(got.to_bytes(), want.to_bytes(), "tick {t}");
            scored += (want.reason != Reason::WarmingUp) as usize;
        }
        assert!(scored > 0);
    }
}
