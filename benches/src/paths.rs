//! The instruction-set paths the core can be built for, and which one this build has.
//!
//! The core picks its kernels at compile time from `cfg(target_feature)`, so a whole-tick
//! comparison needs one build per path; these are the `-C target-feature` sets used.

/// One build configuration of the core.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BuildPath {
    /// Name in tables (matches `peak::PeakPath::name` where the path has a peak probe).
    pub name: &'static str,
    /// Value for `-C target-feature=`; empty for the baseline x86-64 build (scalar kernels).
    pub target_features: &'static str,
}

/// Every path, slowest first.
pub const ALL: [BuildPath; 4] = [
    BuildPath { name: "scalar", target_features: "" },
    BuildPath { name: "avx2", target_features: "+avx2" },
    BuildPath { name: "avx-vnni-256", target_features: "+avx2,+avxvnni" },
    BuildPath { name: "avx512-vnni", target_features: "+avx512f,+avx512bw,+avx512vl,+avx512vnni" },
];

impl BuildPath {
    pub fn by_name(name: &str) -> Option<Self> {
        ALL.iter().copied().find(|p| p.name == name)
    }

    /// `RUSTFLAGS` for this path's build: its target features, and LLVM's cmov-to-branch
    /// conversion off (it turns the kernels' branch-free clamps back into data-dependent
    /// branches in the baseline x86-64 build, so the tick's instruction count would vary by a
    /// few thousand with the input; README, "SIMD paths").
    pub fn rustflags(self) -> String {
        let no_cmov_branches = "-C llvm-args=-x86-cmov-converter=false";
        if self.target_features.is_empty() {
            no_cmov_branches.to_string()
        } else {
            format!("-C target-feature={} {no_cmov_branches}", self.target_features)
        }
    }

    /// Whether this CPU can run the path's build.
    pub fn runs_here(self) -> bool {
        self.target_features
            .split(',')
            .filter(|f| !f.is_empty())
            .all(|f| feature_detected(f.trim_start_matches('+')))
    }
}

fn feature_detected(feature: &str) -> bool {
    match feature {
        "avx2" => std::is_x86_feature_detected!("avx2"),
        "avxvnni" => std::is_x86_feature_detected!("avxvnni"),
        "avx512f" => std::is_x86_feature_detected!("avx512f"),
        "avx512bw" => std::is_x86_feature_detected!("avx512bw"),
        "avx512vl" => std::is_x86_feature_detected!("avx512vl"),
        "avx512vnni" => std::is_x86_feature_detected!("avx512vnni"),
        _ => false,
    }
}

/// The path this binary's core was compiled for, as the core reports it
/// (`kernels::DENSE_PATH`).
pub fn compiled() -> BuildPath {
    let name = match foresight_core::kernels::DENSE_PATH {
        "avx512vnni" => "avx512-vnni",
        "avxvnni" => "avx-vnni-256",
        "avx2" => "avx2",
        _ => "scalar",
    };
    BuildPath::by_name(name).unwrap_or(ALL[0])
}
