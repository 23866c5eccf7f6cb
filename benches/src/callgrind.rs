//! Instruction counts with callgrind, restricted to one function of a probe binary.
//!
//! Valgrind runs the program on a synthetic CPU, so the count does not depend on the machine's
//! load, only on the instructions executed: equal counts for different inputs show the tick has
//! no data-dependent control flow. Valgrind 3.19 decodes AVX2 but not AVX-512 or AVX-VNNI, so only
//! the scalar and AVX2 builds can be counted here.

use std::path::Path;
use std::process::Command;

/// `valgrind --version`, or `None` if valgrind is not installed.
pub fn valgrind_version() -> Option<String> {
    let out = Command::new("valgrind").arg("--version").output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// Runs `exe args` under callgrind, collecting only inside functions matching `toggle`, and
/// returns the instructions executed there (`Ir`) and the program's stdout.
pub fn count(exe: &Path, args: &[String], toggle: &str, out_file: &Path) -> Result<(u64, String), String> {
    let output = Command::new("valgrind")
        .arg("--tool=callgrind")
        .arg(format!("--toggle-collect={toggle}"))
        .arg(format!("--callgrind-out-file={}", out_file.display()))
        .arg("--compress-strings=no")
        .arg(exe)
        .args(args)
        .output()
        .map_err(|e| format!("cannot run valgrind: {e}"))?;
    let stdout = String::from_utf8_lossy(&output.stdout).to_string();
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        let reason = if stderr.contains("unhandled instruction") || stderr.contains("SIGILL") {
            "valgrind cannot decode this build's instructions".to_string()
        } else {
            format!("valgrind failed: {}", stderr.lines().rev().take(3).collect::<Vec<_>>().join(" | "))
        };
        return Err(reason);
    }
    let text = std::fs::read_to_string(out_file).map_err(|e| format!("no callgrind output: {e}"))?;
    let ir = parse_total(&text).ok_or("callgrind output has no totals line")?;
    Ok((ir, stdout))
}

/// The `Ir` total of a callgrind output file (`totals:` or `summary:`; Ir is the first event).
fn parse_total(text: &str) -> Option<u64> {
    text.lines()
        .find_map(|l| l.strip_prefix("totals:").or_else(|| l.strip_prefix("summary:")))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
}
