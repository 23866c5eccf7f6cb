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
pub fn count(
    exe: &Path,
    args: &[String],
    envs: &[(&str, &str)],
    toggle: &str,
    out_file: &Path,
) -> Result<(u64, String), String> {
    let output = Command::new("valgrind")
        .envs(envs.iter().copied())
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
pub fn parse_total(text: &str) -> Option<u64> {
    text.lines()
        .find_map(|l| l.strip_prefix("totals:").or_else(|| l.strip_prefix("summary:")))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
}

/// Self cost (`Ir`) per function of a callgrind output file (`--compress-strings=no`).
pub fn self_cost_by_function(text: &str) -> std::collections::BTreeMap<String, u64> {
    let mut out = std::collections::BTreeMap::new();
    let mut current = String::new();
    let mut skip_next_cost = false;
    for line in text.lines() {
        if let Some(name) = line.strip_prefix("fn=") {
            current = name.to_string();
        } else if line.starts_with("calls=") {
            // The cost line after `calls=` is the callee's inclusive cost, not this function's.
            skip_next_cost = true;
        } else if line.starts_with(|c: char| c.is_ascii_digit() || c == '+' || c == '-' || c == '*') {
            if std::mem::take(&mut skip_next_cost) {
                continue;
            }
            if let Some(ir) = line.split_whitespace().nth(1).and_then(|n| n.parse::<u64>().ok()) {
                *out.entry(current.clone()).or_insert(0) += ir;
            }
        }
    }
    out
}

/// Functions whose self cost differs between the given callgrind output files, largest spread
/// first: `(function, per-file self cost)`.
pub fn differing_functions(files: &[std::path::PathBuf]) -> Vec<(String, Vec<u64>)> {
    let maps: Vec<_> = files
        .iter()
        .map(|f| std::fs::read_to_string(f).map(|t| self_cost_by_function(&t)).unwrap_or_default())
        .collect();
    let mut names: Vec<&String> = maps.iter().flat_map(|m| m.keys()).collect();
    names.sort();
    names.dedup();
    let mut out: Vec<(String, Vec<u64>)> = names
        .into_iter()
        .map(|n| (n.clone(), maps.iter().map(|m| m.get(n).copied().unwrap_or(0)).collect::<Vec<u64>>()))
        .filter(|(_, v)| v.windows(2).any(|w| w[0] != w[1]))
        .collect();
    let spread = |v: &Vec<u64>| v.iter().max().unwrap_or(&0) - v.iter().min().unwrap_or(&0);
    out.sort_by_key(|(_, v)| std::cmp::Reverse(spread(v)));
    out
}
