//! The tick on every kernel path this CPU runs (AMX too, where the kernel grants tile data) gives
//! the same verdict bytes as on the scalar path, whole (`step`) and in slices (`begin` +
//! `advance`), with batches that fill AMX tiles (40 futures: full and partial 16-row tiles). The
//! path is chosen at run time, so one binary compares them all; says which paths are skipped.

mod common;

use common::{TestDims, bundle, inputs, random_model, test_config};
use foresight_core::bundle::Bundle;
use foresight_core::kernels::{AmxGrant, Kernels};
use foresight_core::monitor::{Monitor, Reason};

#[test]
fn every_path_ticks_like_the_scalar_path() {
    let mut paths: Vec<Kernels> = Kernels::available().filter(|k| *k != Kernels::Scalar).collect();
    match AmxGrant::request() {
        Some(grant) => paths.push(Kernels::Amx(grant)),
        None => eprintln!(
            "skipping amx: {}",
            if AmxGrant::cpu_supports() { "the kernel refused tile data" } else { "CPU lacks AMX-INT8" }
        ),
    }
    eprintln!("comparing {:?} with scalar", paths.iter().map(|k| k.name()).collect::<Vec<_>>());
    for (dims, seed) in [(TestDims::TINY, 41), (TestDims::DEEP, 42)] {
        let mut cfg = test_config(seed);
        cfg.futures = 40;
        let m = random_model(&dims, cfg, seed);
        let bytes = bundle(&m);
        let b = Bundle::load(&bytes).unwrap();
        let d = b.header().dims;
        let mut m0 = vec![0u8; Monitor::scratch_bytes(&b)];
        let mut scalar = Monitor::new(&b, &mut m0).unwrap();
        scalar.set_kernels(Kernels::Scalar);
        let mut mems: Vec<Vec<u8>> = paths.iter().map(|_| vec![0u8; Monitor::scratch_bytes(&b)]).collect();
        let mut monitors: Vec<Monitor<'_, '_>> = mems
            .iter_mut()
            .zip(&paths)
            .map(|(mem, &k)| {
                let mut mon = Monitor::new(&b, mem).unwrap();
                mon.set_kernels(k);
                assert_eq!(mon.kernels(), k);
                mon
            })
            .collect();
        let mut scored = 0;
        for t in 0..14 {
            let (o, a) = inputs(&d, t, 0.4);
            let want = scalar.step(&o, &a);
            for mon in &mut monitors {
                let got = if t % 2 == 0 {
                    mon.step(&o, &a)
                } else {
                    mon.begin(&o, &a);
                    loop {
                        if let Some(v) = mon.advance(17) {
                            break v;
                        }
                    }
                };
                assert_eq!(got.to_bytes(), want.to_bytes(), "{} tick {t}", mon.kernels().name());
            }
            scored += (want.reason != Reason::WarmingUp) as usize;
        }
        assert!(scored > 0);
    }
}
