//! The whole tick on one kernel path (named by `FORESIGHT_PROBE_PATH`, see `paths::PATH_ENV`;
//! unset: the fastest this CPU has), for the `summary` bench, which runs it once per path.
//!
//! - `tick-probe time <bundle> <ticks>`: warms the monitor up, runs up to `ticks` full ticks
//!   (fewer past 10 s of CPU time, at least 5), prints a
//!   `report:` line (path, bundle and scratch bytes, median/min/mean thread CPU ns per tick, a
//!   digest of the verdict bytes of the first 7 full ticks).
//! - `tick-probe count <bundle> <stream>`: warms up on input stream `stream`, then runs exactly one
//!   full tick inside `foresight_bench_measured_tick`, the function callgrind counts.

use std::hint::black_box;

use foresight_benches::clock::cpu_time_of;
use foresight_benches::fixture::{self, AMPLITUDE, full, warm_up};
use foresight_benches::paths;
use foresight_benches::report::{FNV_START, Report, fnv1a};
use foresight_core::bundle::Bundle;
use foresight_core::monitor::{Monitor, Reason, Verdict};
use foresight_export::AlignedBytes;

/// Full ticks run before timing starts (caches, branch predictors).
const WARM_FULL_TICKS: usize = 2;
/// Fewest timed ticks, and the CPU time after which no more are started.
const MIN_TICKS: usize = 5;
const BUDGET_NS: f64 = 10e9;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let usage =
        "usage: tick-probe time <bundle> <ticks> | count <bundle> <stream> | time-bundle <bundle> <ticks>";
    let (mode, file, n) = match args.as_slice() {
        [_, mode, file, n] => (mode.as_str(), file.as_str(), n.parse::<u64>().expect(usage)),
        _ => panic!("{usage}"),
    };
    let raw = std::fs::read(file).expect("read the bundle");
    let aligned = AlignedBytes::new(&raw);
    let bundle = Bundle::load(aligned.as_slice()).expect("the bundle loads");
    let mut scratch = vec![0u8; Monitor::scratch_bytes(&bundle)];
    let mut monitor = Monitor::new(&bundle, &mut scratch).expect("scratch is large enough");
    monitor.set_kernels(paths::probe_kernels());
    let path = monitor.kernels().name();
    let scratch_bytes = Monitor::scratch_bytes(&bundle);
    let (d, a) = if mode == "time-bundle" {
        (bundle.shape().obs, bundle.shape().action)
    } else {
        (fixture::DIMS.obs_dim, fixture::DIMS.action_dim)
    };
    let (mut obs, mut act) = (vec![0.0f32; d], vec![0.0f32; a]);

    match mode {
        "time" => {
            let stream = 1;
            let mut t = warm_up(&mut monitor, stream, &mut obs, &mut act);
            let mut digest = FNV_START;
            for _ in 0..WARM_FULL_TICKS {
                fixture::input(stream, t, AMPLITUDE, &mut obs, &mut act);
                digest = fnv1a(&full(monitor.step(&obs, &act)).to_bytes(), digest);
                t += 1;
            }
            let mut times = Vec::new();
            // At most `n` ticks, and no more than about `BUDGET_NS` once `MIN_TICKS` are in (the
            // scalar build takes seconds per tick).
            while times.len() < n as usize
                && !(times.len() >= MIN_TICKS && times.iter().sum::<f64>() > BUDGET_NS)
            {
                fixture::input(stream, t, AMPLITUDE, &mut obs, &mut act);
                let mut verdict = None;
                let ns = cpu_time_of(|| verdict = Some(monitor.step(black_box(&obs), black_box(&act))))
                    .as_nanos() as f64;
                let verdict = full(verdict.expect("ran"));
                // A fixed number of ticks, so builds that time different numbers of ticks agree.
                if times.len() < MIN_TICKS {
                    digest = fnv1a(&verdict.to_bytes(), digest);
                }
                times.push(ns);
                t += 1;
            }
            times.sort_by(f64::total_cmp);
            let mut r = Report::default();
            r.set("path", path)
                .set("bundle_bytes", raw.len())
                .set("scratch_bytes", scratch_bytes)
                .set("ticks", times.len())
                .set("median_ns", times[times.len() / 2])
                .set("min_ns", times[0])
                .set("mean_ns", times.iter().sum::<f64>() / times.len() as f64)
                .set("digest", format!("{digest:016x}"))
                .set("digest_ticks", WARM_FULL_TICKS + MIN_TICKS);
            println!("{}", r.to_line());
        }
        "time-bundle" => {
            // Any bundle (e.g. a trained one): inputs swept inside its trusted ranges.
            let mut t = 0;
            let warm = loop {
                foresight_benches::probe::trusted_input(&bundle, t, &mut obs, &mut act);
                t += 1;
                let v = monitor.step(&obs, &act);
                assert!(v.reason != Reason::UntrustedInput, "input {t} outside the trusted ranges");
                if v.reason != Reason::WarmingUp || t > 64 {
                    break v;
                }
            };
            let mut digest = fnv1a(&full(warm).to_bytes(), FNV_START);
            let mut times = Vec::new();
            while times.len() < n as usize
                && !(times.len() >= MIN_TICKS && times.iter().sum::<f64>() > BUDGET_NS)
            {
                foresight_benches::probe::trusted_input(&bundle, t, &mut obs, &mut act);
                let mut verdict = None;
                let ns = cpu_time_of(|| verdict = Some(monitor.step(black_box(&obs), black_box(&act))))
                    .as_nanos() as f64;
                if times.len() < MIN_TICKS {
                    digest = fnv1a(&full(verdict.expect("ran")).to_bytes(), digest);
                }
                times.push(ns);
                t += 1;
            }
            times.sort_by(f64::total_cmp);
            let mut r = Report::default();
            r.set("path", path)
                .set("ticks", times.len())
                .set("median_ns", times[times.len() / 2])
                .set("min_ns", times[0])
                .set("digest", format!("{digest:016x}"));
            println!("{}", r.to_line());
        }
        "count" => {
            let t = warm_up(&mut monitor, n, &mut obs, &mut act);
            fixture::input(n, t, AMPLITUDE, &mut obs, &mut act);
            let v = full(foresight_bench_measured_tick(&mut monitor, &obs, &act));
            let mut r = Report::default();
            r.set("path", path).set("stream", n).set("verdict", format!("{:?}", v.reason));
            println!("{}", r.to_line());
        }
        _ => panic!("{usage}"),
    }
}

/// Exactly one monitor tick: the function callgrind's `--toggle-collect` counts.
#[unsafe(no_mangle)]
#[inline(never)]
pub extern "Rust" fn foresight_bench_measured_tick(
    monitor: &mut Monitor<'_, '_>,
    obs: &[f32],
    act: &[f32],
) -> Verdict {
    monitor.step(black_box(obs), black_box(act))
}
