//! Instruction counts (gungraun 0.20 on callgrind) of one full monitor tick, after warm-up, for
//! three different input streams: equal counts show the tick's control flow does not depend on
//! its inputs. Counts the kernel path `paths::counted` names (AVX2 where the CPU has it, else
//! scalar; `FORESIGHT_PROBE_PATH=scalar` for another: valgrind 3.19 decodes AVX2 but not AVX-512
//! or AVX-VNNI). The `summary` bench reuses these counts and asserts equality.
//!
//! Needs the runner: `cargo install gungraun-runner --version 0.20.0 --locked` (about 2.5 min),
//! on PATH or named at build time by `GUNGRAUN_RUNNER`; and valgrind (`apt-get install valgrind`).

use std::hint::black_box;

use foresight_benches::fixture::{self, AMPLITUDE, full, warm_up};
use foresight_benches::paths;
use foresight_core::bundle::Bundle;
use foresight_core::monitor::{Monitor, Verdict};
use foresight_export::AlignedBytes;
use gungraun::{library_benchmark, library_benchmark_group, main};

/// A monitor one tick before a measured tick, and that tick's inputs.
struct Ready {
    monitor: Monitor<'static, 'static>,
    obs: Vec<f32>,
    act: Vec<f32>,
}

/// Loads the bundle the main setup wrote, warms the monitor up on input stream `stream` (not
/// counted), and prepares the next tick's inputs.
fn warmed_up(stream: u64) -> Ready {
    let raw = std::fs::read(fixture::bundle_path()).expect("the main setup wrote the bundle");
    // Leaked: the monitor borrows them for the life of this one-shot process.
    let aligned: &'static AlignedBytes = Box::leak(Box::new(AlignedBytes::new(&raw)));
    let bundle = Bundle::load(aligned.as_slice()).expect("the bundle loads");
    let scratch: &'static mut [u8] = vec![0u8; Monitor::scratch_bytes(&bundle)].leak();
    let mut monitor = Monitor::new(&bundle, scratch).expect("scratch is large enough");
    monitor.set_kernels(paths::counted_kernels());
    let (mut obs, mut act) = (vec![0.0f32; fixture::DIMS.obs_dim], vec![0.0f32; fixture::DIMS.action_dim]);
    let t = warm_up(&mut monitor, stream, &mut obs, &mut act);
    fixture::input(stream, t, AMPLITUDE, &mut obs, &mut act);
    Ready { monitor, obs, act }
}

#[library_benchmark]
#[benches::stream(args = [1, 2, 3], setup = warmed_up)]
fn one_tick(mut r: Ready) -> Verdict {
    full(black_box(r.monitor.step(black_box(&r.obs), black_box(&r.act))))
}

library_benchmark_group!(name = tick; benchmarks = one_tick);

main!(setup = { fixture::write_bundle(); }; library_benchmark_groups = tick);
