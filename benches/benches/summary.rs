//! The last bench of `cargo bench -p foresight-benches`: the whole-tick comparison across
//! instruction-set paths, the int8 peak, the per-kernel breakdown, and one short table.
//!
//! The core chooses its kernels at run time, so this bench runs one `tick-probe` binary (built by
//! cargo with this bench) once per path (`paths::ALL`, named by `paths::PATH_ENV`), for
//! wall-clock (thread CPU time) and, where valgrind can decode the path, under callgrind for the
//! instruction count of one tick with three different inputs. Per-kernel times come from the
//! `kernels` bench's criterion estimates (run before this one by `cargo bench`).
//!
//! Environment: `FORESIGHT_BENCH_QUICK=1` (fewer ticks and repeats, instruction counts for the
//! AVX2 path only), `FORESIGHT_BENCH_PATHS=avx2,avx512-vnni` (a subset of paths),
//! `FORESIGHT_BENCH_STRICT=1` (fail if a tick's instruction count depends on its input).
//!
//! The path the `instructions` bench counts (gungraun; `paths::counted`, AVX2 unless
//! `FORESIGHT_PROBE_PATH` names another) in the same `cargo bench` run is not counted again: its
//! callgrind files are reused here.

use std::path::{Path, PathBuf};

use foresight_benches::paths::{self, KernelPath};
use foresight_benches::report::Report;
use foresight_benches::{callgrind, clock, fixture, peak, workload};

/// Inputs (seeds of the observation/action streams) whose tick instruction counts must agree.
const COUNT_INPUTS: [u64; 3] = [1, 2, 3];

struct PathResult {
    path: KernelPath,
    time: Result<Report, String>,
    counts: Result<Counts, String>,
}

/// Instruction counts of one tick per input stream, and the callgrind files they came from.
struct Counts {
    ir: Vec<u64>,
    files: Vec<PathBuf>,
    /// `gungraun` (the `instructions` bench of this `cargo bench` run) or `callgrind` (here).
    source: &'static str,
}

fn main() {
    let quick = std::env::var_os("FORESIGHT_BENCH_QUICK").is_some();
    let only: Option<Vec<String>> = std::env::var("FORESIGHT_BENCH_PATHS")
        .ok()
        .map(|s| s.split(',').map(|p| p.trim().to_string()).collect());
    let target = target_dir();
    let work = target.join("foresight-bench");
    std::fs::create_dir_all(&work).expect("create the bench work directory");

    eprintln!("[summary] measuring the int8 peak ...");
    let peaks = if quick { peak::measure_all(100, 3) } else { peak::measure_all(300, 7) };

    eprintln!("[summary] exporting the controller-scale bundle ...");
    let bundle = fixture::controller_bundle();
    let bundle_file = work.join("controller.bundle");
    std::fs::write(&bundle_file, &bundle).expect("write the bundle");
    let calls = workload::tick_calls(&fixture::DIMS, &fixture::config(), fixture::BANK);
    let tick_macs = workload::tick_macs(&calls);

    let valgrind = callgrind::valgrind_version();
    let exe = Path::new(env!("CARGO_BIN_EXE_tick-probe"));
    let mut results = Vec::new();
    for path in paths::ALL {
        if only.as_ref().is_some_and(|o| !o.iter().any(|n| n == path.name)) {
            continue;
        }
        if !path.runs_here() {
            results.push(PathResult { path, time: Err("CPU lacks it".into()), counts: Err("-".into()) });
            continue;
        }
        eprintln!("[summary] {}: timing ticks ...", path.name);
        let ticks = if quick { 10 } else { 50 };
        let time =
            run_probe(exe, path, &["time".into(), bundle_file.display().to_string(), ticks.to_string()]);
        let from_gungraun = if path == paths::counted() { gungraun_counts(&target) } else { None };
        let counts = match (&valgrind, path.name) {
            _ if from_gungraun.is_some() => Ok(from_gungraun.expect("checked")),
            (None, _) => Err("valgrind not installed".into()),
            (Some(v), "avx-vnni-256" | "avx512-vnni") => Err(format!("n/a: {v} lacks AVX-512/VNNI")),
            (Some(v), "amx") => Err(format!("n/a: {v} lacks AMX")),
            (Some(_), "scalar") if quick => Err("skipped (quick)".into()),
            (Some(_), _) => {
                eprintln!(
                    "[summary] {}: counting instructions of one tick for {} inputs ...",
                    path.name,
                    COUNT_INPUTS.len()
                );
                count_ticks(exe, path, &bundle_file, &work.join(path.name))
            }
        };
        results.push(PathResult { path, time, counts });
    }

    let kernel_times = kernel_estimates(&target);
    let exec_macs =
        workload::tick_macs(&workload::executed_calls(&fixture::DIMS, &fixture::config(), fixture::BANK));
    print_tables(&peaks, bundle.len(), tick_macs, exec_macs, &calls, &results, &kernel_times);
}

/// The target directory this bench runs from (`<target>/release/deps/summary-<hash>`).
fn target_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("CARGO_TARGET_DIR") {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().expect("current exe");
    exe.ancestors().nth(3).expect("bench exe lives in <target>/<profile>/deps").to_path_buf()
}

fn run_probe(exe: &Path, path: KernelPath, args: &[String]) -> Result<Report, String> {
    foresight_benches::probe::run(exe, path, args)
}

/// Ir of the first full tick for each of `COUNT_INPUTS`, counted here with callgrind.
fn count_ticks(exe: &Path, path: KernelPath, bundle: &Path, dir: &Path) -> Result<Counts, String> {
    std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
    let (mut ir, mut files) = (Vec::new(), Vec::new());
    for seed in COUNT_INPUTS {
        let args = ["count".to_string(), bundle.display().to_string(), seed.to_string()];
        let out = dir.join(format!("callgrind.tick.input{seed}.out"));
        let env = [(paths::PATH_ENV, path.name)];
        let (n, _) = callgrind::count(exe, &args, &env, fixture::MEASURED_TICK_SYMBOL, &out)?;
        ir.push(n);
        files.push(out);
    }
    Ok(Counts { ir, files, source: "callgrind" })
}

/// The `instructions` bench's counts from this target directory, if it ran after this bench was
/// built (i.e. in this `cargo bench` run or a later one of the same code).
fn gungraun_counts(target: &Path) -> Option<Counts> {
    let built = std::env::current_exe().ok()?.metadata().ok()?.modified().ok()?;
    let root = target.join("gungraun").join(env!("CARGO_PKG_NAME")).join("instructions");
    let mut files = Vec::new();
    let mut stack = vec![root];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).ok()?.flatten() {
            let p = entry.path();
            let name = p.file_name()?.to_string_lossy().to_string();
            if p.is_dir() {
                stack.push(p);
            } else if name.starts_with("callgrind.") && name.ends_with(".out") {
                let fresh = entry.metadata().ok()?.modified().ok()? > built;
                if fresh {
                    files.push(p);
                }
            }
        }
    }
    files.sort();
    if files.len() < 2 {
        return None;
    }
    let ir = files
        .iter()
        .map(|f| std::fs::read_to_string(f).ok().and_then(|t| callgrind::parse_total(&t)))
        .collect::<Option<Vec<u64>>>()?;
    Some(Counts { ir, files, source: "gungraun" })
}

/// Median CPU ns per call of each kernel bench, keyed by (bench id, path name), from criterion's
/// `estimates.json` files under `<target>/criterion/`.
fn kernel_estimates(target: &Path) -> Vec<(String, String, f64)> {
    let root = target.join("criterion");
    let mut out = Vec::new();
    let Ok(groups) = std::fs::read_dir(&root) else { return out };
    for group in groups.flatten() {
        let Ok(functions) = std::fs::read_dir(group.path()) else { continue };
        for f in functions.flatten() {
            let file = f.path().join("new").join("estimates.json");
            let Ok(text) = std::fs::read_to_string(&file) else { continue };
            let Ok(json) = serde_json::from_str::<serde_json::Value>(&text) else { continue };
            if let Some(ns) = json["median"]["point_estimate"].as_f64() {
                let g = group.file_name().to_string_lossy().to_string();
                out.push((g, f.file_name().to_string_lossy().to_string(), ns));
            }
        }
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn print_tables(
    peaks: &[peak::Peak],
    bundle_bytes: usize,
    tick_macs: u64,
    exec_macs: u64,
    calls: &[workload::KernelCall],
    results: &[PathResult],
    kernel_times: &[(String, String, f64)],
) {
    // Kernels with one (portable) implementation were measured once, as `scalar`.
    let lookup = |id: &str, path: &str| {
        let find = |p: &str| kernel_times.iter().find(|(g, q, _)| g == id && q == p).map(|(_, _, ns)| *ns);
        let only_one = !kernel_times.iter().any(|(g, q, _)| g == id && q != "scalar");
        find(path).or_else(|| if only_one { find("scalar") } else { None })
    };
    let timed: Vec<&PathResult> = results.iter().filter(|r| r.time.is_ok()).collect();

    // Per-kernel breakdown: time per tick each kernel would take at its tick shape and call count.
    println!();
    println!(
        "Per-kernel cost of one tick (criterion medians of the `kernels` bench x calls per tick; ms of thread CPU time)"
    );
    print!("{:<26} {:>16} {:>7} {:>9}", "kernel @ tick shape", "site(s)", "calls", "MMAC/tick");
    for r in &timed {
        print!(" {:>13}", r.path.name);
    }
    println!();
    let mut seen: Vec<String> = Vec::new();
    let mut totals = vec![0.0f64; timed.len()];
    for c in calls {
        let id = c.bench_id();
        if seen.contains(&id) {
            continue;
        }
        seen.push(id.clone());
        let same: Vec<&workload::KernelCall> = calls.iter().filter(|d| d.bench_id() == id).collect();
        let n_calls: usize = same.iter().map(|d| d.calls).sum();
        let macs: u64 = same.iter().map(|d| d.macs_per_tick()).sum();
        let sites = if same.len() == 1 { same[0].site.clone() } else { format!("{} sites", same.len()) };
        print!(
            "{:<26} {:>16} {:>7} {:>9.1}",
            format!("{} x{}", c.op.label(), c.batch),
            short(&sites, 16),
            n_calls,
            macs as f64 / 1e6
        );
        for (i, r) in timed.iter().enumerate() {
            match lookup(&id, r.path.name) {
                Some(ns) => {
                    let ms = ns * n_calls as f64 / 1e6;
                    totals[i] += ms;
                    let gmacs =
                        if macs > 0 { format!("{:.0}", macs as f64 / (ms * 1e6)) } else { "-".into() };
                    print!(" {:>7.3} {:>5}", ms, gmacs);
                }
                None => print!(" {:>13}", "-"),
            }
        }
        println!();
    }
    print!("{:<26} {:>16} {:>7} {:>9.1}", "sum of kernels", "", "", tick_macs as f64 / 1e6);
    for t in &totals {
        print!(
            " {:>7.3} {:>5}",
            t,
            if *t > 0.0 { format!("{:.0}", tick_macs as f64 / (t * 1e6)) } else { "-".into() }
        );
    }
    println!();
    print!("{:<26} {:>16} {:>7} {:>9}", "measured tick", "", "", "");
    for r in &timed {
        let ms = r.time.as_ref().ok().and_then(|t| t.num("median_ns")).map_or(f64::NAN, |ns| ns / 1e6);
        print!(" {:>7.3} {:>5}", ms, "");
    }
    println!();
    println!(
        "(columns per path: ms per tick, GMAC/s; the gap between the sum and the measured tick is the glue:"
    );
    println!(" PRNG draws, mode picks, z sampling, window shifts, residual adds, copies)");

    // The one short table.
    println!();
    println!("Foresight tick benchmark: {}", fixture::describe());
    let scratch = timed
        .iter()
        .find_map(|r| r.time.as_ref().ok().and_then(|t| t.get("scratch_bytes").map(str::to_string)));
    println!(
        "bundle {} B, scratch {} B, {:.3} GMAC per tick executed ({:.3} nominal), load average {:.1}",
        bundle_bytes,
        scratch.as_deref().unwrap_or("?"),
        exec_macs as f64 / 1e9,
        tick_macs as f64 / 1e9,
        clock::load_average().unwrap_or(f64::NAN)
    );
    let peak_line: Vec<String> = peaks.iter().map(|p| format!("{} {:.1}", p.path.name(), p.gmacs)).collect();
    println!(
        "int8 peak, one core (GMAC/s, best of repeats, {} chains; amx {} tiles): {}",
        peak::CHAINS,
        6,
        peak_line.join(" | ")
    );
    println!(
        "GMAC/s and % of peak count the multiply-adds the tick executes (shared step-1 prior, shared real prefix, \
         no dropped head rows); nominal beside"
    );
    println!();
    println!(
        "{:<13} {:>9} {:>9} {:>9} {:>9} {:>10} {:>10}  {:<34} {}",
        "path",
        "tick ms",
        "min ms",
        "GMAC/s",
        "nominal",
        "% own pk",
        "(median)",
        "Ir per tick (inputs 1,2,3)",
        "verdicts"
    );
    // (path, median ms, min ms, fraction of own peak at the fastest tick, at the median)
    let mut judged: Vec<(&str, f64, f64, Option<(f64, f64)>)> = Vec::new();
    for r in results {
        let own_peak = peaks.iter().find(|p| p.path.name() == r.path.name).map(|p| p.gmacs);
        let (ms, min_ms, gmacs, nominal, own, own_med, digest) = match &r.time {
            Ok(t) => {
                let ms = t.num("median_ns").unwrap_or(f64::NAN) / 1e6;
                let min_ms = t.num("min_ns").unwrap_or(f64::NAN) / 1e6;
                let gmacs = exec_macs as f64 / (ms * 1e6);
                let fast = exec_macs as f64 / (min_ms * 1e6);
                judged.push((r.path.name, ms, min_ms, own_peak.map(|p| (fast / p, gmacs / p))));
                (
                    format!("{ms:.3}"),
                    format!("{min_ms:.3}"),
                    format!("{gmacs:.1}"),
                    format!("{:.1}", tick_macs as f64 / (ms * 1e6)),
                    own_peak.map_or("-".to_string(), |p| format!("{:.1}%", fast / p * 100.0)),
                    own_peak.map_or("-".to_string(), |p| format!("{:.1}%", gmacs / p * 100.0)),
                    t.get("digest").unwrap_or("?").to_string(),
                )
            }
            Err(e) => (
                short(e, 9),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
            ),
        };
        let ir = match &r.counts {
            Ok(c) if c.ir.windows(2).all(|w| w[0] == w[1]) => format!("{} x{} equal", c.ir[0], c.ir.len()),
            Ok(c) => {
                let (lo, hi) = (c.ir.iter().min().unwrap_or(&0), c.ir.iter().max().unwrap_or(&0));
                format!("{lo}..{hi} DIFFER")
            }
            Err(e) => e.clone(),
        };
        println!(
            "{:<13} {:>9} {:>9} {:>9} {:>9} {:>10} {:>10}  {:<34} {}",
            r.path.name,
            ms,
            min_ms,
            gmacs,
            nominal,
            own,
            own_med,
            short(&ir, 34),
            digest
        );
    }
    println!(
        "(% own pk: executed GMAC/s of the fastest tick, a best of repeats like the peak, over the path's own peak)"
    );
    let verdict = |ok: bool| if ok { "MET" } else { "NOT MET" };
    for (name, ms, min_ms, frac) in &judged {
        match (*name, frac) {
            ("amx", _) => println!(
                "target amx: tick <= 4 ms (moonshot 2.5 ms): median {ms:.3} ms, fastest {min_ms:.3} ms: {} ({:+.3} ms); moonshot {}",
                verdict(*ms <= 4.0),
                4.0 - ms,
                verdict(*ms <= 2.5)
            ),
            ("avx512-vnni", Some((fast, med))) => println!(
                "target avx512-vnni: >= 60% of own peak, fastest and median tick: {:.1}% / {:.1}%: {}",
                fast * 100.0,
                med * 100.0,
                verdict(*fast >= 0.6 && *med >= 0.6)
            ),
            ("avx-vnni-256" | "avx2", Some((fast, med))) => println!(
                "target {name}: >= 55% of own peak: {:.1}% fastest ({:.1}% median): {}",
                fast * 100.0,
                med * 100.0,
                verdict(*fast >= 0.55)
            ),
            _ => {}
        }
    }
    let digests: Vec<&str> = results.iter().filter_map(|r| r.time.as_ref().ok()?.get("digest")).collect();
    if digests.len() > 1 {
        let same = digests.windows(2).all(|w| w[0] == w[1]);
        println!(
            "verdict bytes across paths: {}",
            if same { "identical" } else { "DIFFER (determinism bug)" }
        );
    }
    println!();
    for r in results {
        let Ok(c) = &r.counts else { continue };
        if c.ir.windows(2).all(|w| w[0] == w[1]) {
            println!(
                "DETERMINISM ({}, {}): one tick = {} instructions for all {} input streams",
                r.path.name,
                c.source,
                c.ir[0],
                c.ir.len()
            );
            continue;
        }
        let (lo, hi) = (*c.ir.iter().min().unwrap_or(&0), *c.ir.iter().max().unwrap_or(&0));
        println!(
            "DETERMINISM ({}, {}): one tick's instruction count DEPENDS ON THE INPUT: {:?} (spread {} = {:.5}%); \
             functions whose own count varies:",
            r.path.name,
            c.source,
            c.ir,
            hi - lo,
            (hi - lo) as f64 / lo.max(1) as f64 * 100.0
        );
        for (f, v) in callgrind::differing_functions(&c.files).iter().take(8) {
            println!("    {v:?}  {}", short(f, 100));
        }
    }
    let differ = results.iter().any(|r| matches!(&r.counts, Ok(c) if c.ir.windows(2).any(|w| w[0] != w[1])));
    if differ && std::env::var_os("FORESIGHT_BENCH_STRICT").is_some() {
        panic!("the instruction count of a tick depends on its input (see above)");
    }
}

fn short(s: &str, n: usize) -> String {
    if s.chars().count() <= n { s.to_string() } else { s.chars().take(n - 1).collect::<String>() + "~" }
}
