//! Building and running the tick probe (`src/bin/tick-probe.rs`): one build runs every kernel
//! path (the core chooses its kernels at run time; [`run`] names the path). Used by the `summary`
//! bench and by `foresight bench-peers`.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::paths::{self, KernelPath};
use crate::report::Report;

/// `RUSTFLAGS` of the probe's build: none but LLVM's cmov-to-branch conversion off (it turns the
/// kernels' branch-free clamps back into data-dependent branches, so the tick's instruction count
/// would vary by a few thousand with the input; README, "SIMD paths"). No `-C target-cpu`: the
/// binary runs on any x86-64 CPU and picks its kernels at run time.
pub const RUSTFLAGS: &str = "-C llvm-args=-x86-cmov-converter=false";

/// `cargo build --release` of the tick probe in `work/probe`, once for every path (`_path` is
/// only the caller's: the probe is told which path to run by [`run`]). Needs cargo and this
/// source tree.
pub fn build(_path: KernelPath, work: &Path) -> Result<PathBuf, String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let target = work.join("probe");
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let status = Command::new(cargo)
        .args(["build", "--release", "--quiet", "--bin", "tick-probe", "--manifest-path"])
        .arg(&manifest)
        .env("CARGO_TARGET_DIR", &target)
        .env("RUSTFLAGS", RUSTFLAGS)
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .status()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    if !status.success() {
        return Err(format!("build failed ({status})"));
    }
    Ok(target.join("release").join("tick-probe"))
}

/// Runs the probe on `path`'s kernels and parses its report line.
pub fn run(exe: &Path, path: KernelPath, args: &[String]) -> Result<Report, String> {
    let out = Command::new(exe)
        .args(args)
        .env(paths::PATH_ENV, path.name)
        .output()
        .map_err(|e| format!("cannot run the probe: {e}"))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(format!("probe failed: {}", String::from_utf8_lossy(&out.stderr).trim()));
    }
    Report::parse(&stdout).ok_or_else(|| "probe printed no report".into())
}

/// Input `t` inside a bundle's trusted ranges (a slow sweep around the centre of each
/// feature's range), for bundles other than the fixture's: `obs` and `act` get the bundle's
/// widths' worth of values (shorter slices get fewer).
pub fn trusted_input(
    bundle: &foresight_core::bundle::Bundle<'_>,
    t: usize,
    obs: &mut [f32],
    act: &mut [f32],
) {
    let m = bundle.model();
    let sweep =
        |lo: f32, hi: f32, i: usize| lo + (hi - lo) * (0.5 + 0.25 * (0.7 * t as f32 + 1.3 * i as f32).sin());
    for (i, (o, q)) in obs.iter_mut().zip(m.observation.iter()).enumerate() {
        *o = sweep(q.lo.to_native(), q.hi.to_native(), i);
    }
    for (i, (a, q)) in act.iter_mut().zip(m.action.iter()).enumerate() {
        *a = sweep(q.lo.to_native(), q.hi.to_native(), i + 17);
    }
}
