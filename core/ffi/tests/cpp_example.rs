//! The C++17 example controller (`examples/controller.cpp`) built with g++ against the staticlib
//! and the checked-in header, run for half a second of its 1 kHz loop on the tiny bundle with
//! `--check` (every verdict of the budgeted loop equals `fs_monitor_step`'s), and the header
//! compiled as C11. Timings printed here come from a debug build; see README "On the controller"
//! for the release figures.

use std::path::{Path, PathBuf};
use std::process::Command;

fn manifest() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// `libforesight_ffi.a` of this build: cargo builds the library's crate types (staticlib too)
/// next to this test's executable (`<target>/<profile>/deps/`), and uplifts it one level up.
fn staticlib() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let deps = exe.parent().unwrap();
    let uplifted = deps.parent().unwrap().join("libforesight_ffi.a");
    if uplifted.exists() {
        return uplifted;
    }
    std::fs::read_dir(deps)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            name.starts_with("libforesight_ffi") && name.ends_with(".a")
        })
        .max_by_key(|p| p.metadata().and_then(|m| m.modified()).ok())
        .expect("libforesight_ffi.a next to the test executable")
}

fn run(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{cmd:?} failed ({}):\n{text}", out.status);
    text
}

#[test]
fn cpp_example_builds_and_runs_against_the_staticlib() {
    let dir = std::env::temp_dir().join(format!("foresight-ffi-cpp-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let exe = dir.join("controller");
    let include = manifest().join("include");
    run(Command::new("gcc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fsyntax-only", "-x", "c"])
        .arg(include.join("foresight.h")));
    run(Command::new("g++")
        .args(["-std=c++17", "-O2", "-Wall", "-Wextra", "-Werror"])
        .arg("-I")
        .arg(&include)
        .arg(manifest().join("examples/controller.cpp"))
        .arg(staticlib())
        .args(["-lpthread", "-ldl", "-lm", "-o"])
        .arg(&exe));
    let bundle = manifest().join("../../tests/firmware/tiny.fsgt");
    let text = run(Command::new(&exe).arg(&bundle).args(["--seconds", "0.5", "--budget", "7", "--check"]));
    println!("{text}");
    assert!(text.contains("loop: 500 callbacks at 1000 us"), "{text}");
    assert!(text.contains("step parity: 0 of "), "{text}");
    // 30 units per tick of the tiny bundle at 7 units per call: a verdict every 5 callbacks once
    // warm (warm-up verdicts come from `begin` in one call).
    let verdicts: usize = text
        .split("verdicts: ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .expect("a verdicts line");
    assert!((100..=103).contains(&verdicts), "verdicts {verdicts}:\n{text}");
    // A bundle that is not one is a status, not a crash.
    let junk = dir.join("junk.fsgt");
    std::fs::write(&junk, [0u8; 64]).unwrap();
    let out = Command::new(&exe).arg(&junk).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("FS_STATUS_BUNDLE_BAD_MAGIC"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
