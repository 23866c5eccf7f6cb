//! Building and running the tick probe (`src/bin/tick-probe.rs`) once per instruction-set path:
//! the core picks its kernels at compile time, so a whole-tick comparison needs one build per
//! path. Used by the `summary` bench and by `foresight bench-peers`.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::paths::{self, BuildPath};
use crate::report::Report;

/// `cargo build --release` of the tick probe for `path`, in `work/paths/<build name>` (paths
/// with the same target features share a build). Needs cargo and this source tree.
pub fn build(path: BuildPath, work: &Path) -> Result<PathBuf, String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let target = work.join("paths").join(path.build_name());
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let status = Command::new(cargo)
        .args(["build", "--release", "--quiet", "--bin", "tick-probe", "--manifest-path"])
        .arg(&manifest)
        .env("CARGO_TARGET_DIR", &target)
        .env("RUSTFLAGS", path.rustflags())
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .status()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    if !status.success() {
        return Err(format!("build failed ({status})"));
    }
    Ok(target.join("release").join("tick-probe"))
}

/// Runs the probe (told to select AMX when `path.amx`) and parses its report line.
pub fn run(exe: &Path, path: BuildPath, args: &[String]) -> Result<Report, String> {
    let out = Command::new(exe)
        .args(args)
        .env(paths::AMX_ENV, if path.amx { "1" } else { "0" })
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
