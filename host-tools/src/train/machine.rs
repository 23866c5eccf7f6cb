//! The machine a model was trained on, as training's float arithmetic depends on it.
//!
//! burn's flex backend multiplies matrices with the `gemm` crate, which picks its block sizes
//! (how many terms of a dot product it sums before moving on) from the CPU's cache sizes, read
//! at run time from `/sys/devices/system/cpu` on Linux, and its micro-kernel from the vector
//! features found then (FMA here; its AVX-512 kernels are behind a feature this build leaves
//! off). Two CPUs with other L1 or L2 caches sum in another order, so the last bits of the
//! gradients, and from there the trained weights, differ. A run is bit-reproducible on one machine
//! (tested), and the report keeps the machine so that two reports say whether their models could
//! be the same. The int8 core and export are integer or single IEEE operations and do not
//! depend on it.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// What training's float results depend on, beyond the seed, data and build.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Machine {
    /// The CPU's model name (`/proc/cpuinfo`), where the system says.
    pub cpu: Option<String>,
    /// The vector features a kernel may dispatch on that this CPU has, found at run time.
    pub features: Vec<String>,
    /// The data and unified caches of the first CPU, as `gemm` reads them.
    pub caches: Vec<Cache>,
}

/// One data or unified cache.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Cache {
    pub level: u8,
    pub bytes: u64,
    pub ways: u32,
    pub line_bytes: u32,
}

impl Machine {
    /// The machine this process runs on.
    pub fn this() -> Self {
        Self {
            cpu: cpu_name(Path::new("/proc/cpuinfo")),
            features: features(),
            caches: caches_in(Path::new("/sys/devices/system/cpu/cpu0/cache")),
        }
    }

    /// How `other` differs from `self`, one phrase per field that does (empty: the same).
    pub fn differences(&self, other: &Machine) -> Vec<String> {
        let mut out = Vec::new();
        if self.cpu != other.cpu {
            out.push(format!("CPU {} against {}", name(&self.cpu), name(&other.cpu)));
        }
        if self.features != other.features {
            out.push(format!("features {} against {}", self.features.join(" "), other.features.join(" ")));
        }
        if self.caches != other.caches {
            out.push(format!("caches {} against {}", describe(&self.caches), describe(&other.caches)));
        }
        out
    }
}

impl std::fmt::Display for Machine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}; {}; caches {}", name(&self.cpu), self.features.join(" "), describe(&self.caches))
    }
}

fn name(cpu: &Option<String>) -> &str {
    cpu.as_deref().unwrap_or("an unnamed CPU")
}

fn describe(caches: &[Cache]) -> String {
    if caches.is_empty() {
        return "unknown".into();
    }
    let parts: Vec<String> =
        caches.iter().map(|c| format!("L{} {} KiB {}-way", c.level, c.bytes / 1024, c.ways)).collect();
    parts.join(", ")
}

/// The first `model name` line of a `/proc/cpuinfo`-format file.
fn cpu_name(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .filter_map(|l| l.split_once(':'))
        .find(|(k, _)| k.trim() == "model name")
        .map(|(_, v)| v.trim().to_string())
}

#[cfg(target_arch = "x86_64")]
fn features() -> Vec<String> {
    let mut out = Vec::new();
    macro_rules! probe {
        ($($f:tt),*) => {$(
            if std::arch::is_x86_feature_detected!($f) {
                out.push($f.to_string());
            }
        )*};
    }
    probe!("sse4.2", "avx", "fma", "avx2", "avx512f");
    out
}

#[cfg(not(target_arch = "x86_64"))]
fn features() -> Vec<String> {
    Vec::new()
}

/// The data and unified caches under a `/sys/devices/system/cpu/cpuN/cache` directory, by
/// level; instruction caches are left out, and so is an entry whose files do not parse.
fn caches_in(dir: &Path) -> Vec<Cache> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let read =
        |p: &Path, file: &str| std::fs::read_to_string(p.join(file)).ok().map(|s| s.trim().to_string());
    let mut out: Vec<Cache> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("index")))
        .filter_map(|p| {
            if read(&p, "type")? == "Instruction" {
                return None;
            }
            Some(Cache {
                level: read(&p, "level")?.parse().ok()?,
                bytes: size_bytes(&read(&p, "size")?)?,
                ways: read(&p, "ways_of_associativity")?.parse().ok()?,
                line_bytes: read(&p, "coherency_line_size")?.parse().ok()?,
            })
        })
        .collect();
    out.sort_by_key(|c| c.level);
    out
}

/// A sysfs cache size: a number of bytes, or of KiB (`K`), MiB (`M`) or GiB (`G`).
fn size_bytes(s: &str) -> Option<u64> {
    let (digits, unit) = match s.char_indices().find(|(_, c)| !c.is_ascii_digit()) {
        Some((i, _)) => s.split_at(i),
        None => (s, ""),
    };
    let shift = match unit {
        "" => 0,
        "K" => 10,
        "M" => 20,
        "G" => 30,
        _ => return None,
    };
    digits.parse::<u64>().ok().map(|n| n << shift)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh scratch directory for one test, removed when it drops.
    struct Scratch(std::path::PathBuf);

    impl Scratch {
        fn new(name: &str) -> Self {
            let dir = std::env::temp_dir().join(format!("foresight-machine-{name}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            Self(dir)
        }

        fn path(&self) -> &Path {
            &self.0
        }
    }

    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn write_cache(dir: &Path, index: usize, files: &[(&str, &str)]) {
        let d = dir.join(format!("index{index}"));
        std::fs::create_dir_all(&d).unwrap();
        for (name, value) in files {
            std::fs::write(d.join(name), format!("{value}\n")).unwrap();
        }
    }

    #[test]
    fn caches_are_read_by_level_without_the_instruction_cache() {
        let dir = Scratch::new("caches");
        let cache = |level, kind, size, ways| {
            [
                ("level", level),
                ("type", kind),
                ("size", size),
                ("ways_of_associativity", ways),
                ("coherency_line_size", "64"),
            ]
        };
        write_cache(dir.path(), 3, &cache("3", "Unified", "32768K", "16"));
        write_cache(dir.path(), 0, &cache("1", "Data", "48K", "12"));
        write_cache(dir.path(), 1, &cache("1", "Instruction", "32K", "8"));
        write_cache(dir.path(), 2, &cache("2", "Unified", "1M", "16"));
        // A cache whose size does not parse is left out, not read as 0.
        write_cache(dir.path(), 4, &cache("4", "Unified", "lots", "16"));
        let caches = caches_in(dir.path());
        let got: Vec<(u8, u64, u32)> = caches.iter().map(|c| (c.level, c.bytes, c.ways)).collect();
        assert_eq!(got, [(1, 48 << 10, 12), (2, 1 << 20, 16), (3, 32 << 20, 16)]);
        assert!(caches_in(&dir.path().join("missing")).is_empty());
    }

    #[test]
    fn the_cpu_name_is_the_first_model_name_line() {
        let dir = Scratch::new("cpuinfo");
        let path = dir.path().join("cpuinfo");
        std::fs::write(&path, "processor\t: 0\nmodel name\t: Some CPU 9000\nmodel name\t: Other\n").unwrap();
        assert_eq!(cpu_name(&path).as_deref(), Some("Some CPU 9000"));
        std::fs::write(&path, "processor\t: 0\n").unwrap();
        assert_eq!(cpu_name(&path), None);
    }

    #[test]
    fn a_machine_with_another_l1_differs_in_its_caches_only() {
        let l1 = |bytes| Cache { level: 1, bytes, ways: 12, line_bytes: 64 };
        let a = Machine { cpu: Some("X".into()), features: vec!["fma".into()], caches: vec![l1(48 << 10)] };
        let b = Machine { caches: vec![l1(32 << 10)], ..a.clone() };
        assert!(a.differences(&a).is_empty());
        let d = a.differences(&b);
        assert_eq!(d.len(), 1, "{d:?}");
        assert!(d[0].starts_with("caches L1 48 KiB") && d[0].contains("L1 32 KiB"), "{d:?}");
        // It round-trips through the report's JSON.
        let json = serde_json::to_string(&a).unwrap();
        assert_eq!(serde_json::from_str::<Machine>(&json).unwrap(), a);
    }
}
