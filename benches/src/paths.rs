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
    /// Whether the probe selects AMX at run time (`Kernels::Amx`, after the OS grants tile
    /// data) on top of the compiled path; the probe is told with [`AMX_ENV`].
    pub amx: bool,
}

/// Environment variable that makes the tick probe run `Kernels::Amx` (value `1`).
pub const AMX_ENV: &str = "FORESIGHT_PROBE_AMX";

const AVX512: &str = "+avx512f,+avx512bw,+avx512vl,+avx512vnni";

/// Every path, slowest first.
pub const ALL: [BuildPath; 5] = [
    BuildPath { name: "scalar", target_features: "", amx: false },
    BuildPath { name: "avx2", target_features: "+avx2", amx: false },
    BuildPath { name: "avx-vnni-256", target_features: "+avx2,+avxvnni", amx: false },
    BuildPath { name: "avx512-vnni", target_features: AVX512, amx: false },
    BuildPath { name: "amx", target_features: AVX512, amx: true },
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

    /// Whether this CPU can run the path's build (for AMX: and the OS grants tile data to this
    /// process, which says it will to the probe's).
    pub fn runs_here(self) -> bool {
        self.target_features
            .split(',')
            .filter(|f| !f.is_empty())
            .all(|f| feature_detected(f.trim_start_matches('+')))
            && (!self.amx || foresight_core::kernels::AmxGrant::request().is_some())
    }

    /// The build directory name: paths with the same target features share one build.
    pub fn build_name(self) -> &'static str {
        ALL.iter().find(|p| p.target_features == self.target_features).map_or(self.name, |p| p.name)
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

/// The path this binary runs: the compiled one, or AMX when [`AMX_ENV`] is `1` and the grant
/// was obtained (`Kernels::Amx`).
pub fn running(kernels: foresight_core::kernels::Kernels) -> BuildPath {
    match kernels {
        foresight_core::kernels::Kernels::Amx(_) => ALL[4],
        _ => compiled(),
    }
}

/// The kernels the tick probe should run: `Kernels::Amx` when [`AMX_ENV`] is `1` (panics if the
/// grant is refused: the summary only asks where `runs_here` said yes), else the compiled path.
pub fn probe_kernels() -> foresight_core::kernels::Kernels {
    use foresight_core::kernels::{AmxGrant, Kernels};
    if std::env::var(AMX_ENV).is_ok_and(|v| v == "1") {
        Kernels::Amx(AmxGrant::request().expect("AMX requested but the CPU or OS does not grant it"))
    } else {
        Kernels::Compiled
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
