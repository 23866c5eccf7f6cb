//! The kernel paths of the core, named as in the tables, and which ones this CPU runs.
//!
//! The core picks its kernels at run time (`kernels::Kernels`), so one build of the tick probe
//! runs every path: the probe is told which with [`PATH_ENV`].

use foresight_core::kernels::{AmxGrant, Kernels};

/// One kernel path of the core.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KernelPath {
    /// Name in tables: `Kernels::name` of the path (matches `peak::PeakPath::name` where the path
    /// has a peak probe).
    pub name: &'static str,
}

/// Environment variable naming the path the tick probe and the `instructions` bench run (a
/// [`KernelPath::name`]); unset: [`Kernels::detect`] for the probe, [`counted`] for the count.
pub const PATH_ENV: &str = "FORESIGHT_PROBE_PATH";

/// Every path, slowest first.
pub const ALL: [KernelPath; 5] = [
    KernelPath { name: "scalar" },
    KernelPath { name: "avx2" },
    KernelPath { name: "avx-vnni-256" },
    KernelPath { name: "avx512-vnni" },
    KernelPath { name: "amx" },
];

impl KernelPath {
    pub fn by_name(name: &str) -> Option<Self> {
        ALL.iter().copied().find(|p| p.name == name)
    }

    /// The core's kernels for this path, if this CPU has it (for AMX: and the OS grants tile
    /// data to this process, which says it will to the probe's).
    pub fn kernels(self) -> Option<Kernels> {
        if self.name == "amx" {
            return AmxGrant::request().map(Kernels::Amx);
        }
        Kernels::available().find(|k| k.name() == self.name)
    }

    /// Whether this CPU (and OS) runs the path.
    pub fn runs_here(self) -> bool {
        self.kernels().is_some()
    }
}

/// The path the `instructions` bench counts under callgrind: [`PATH_ENV`] if set, else AVX2
/// where the CPU has it (valgrind 3.19 decodes AVX2 but not AVX-512 or AVX-VNNI), else scalar.
pub fn counted() -> KernelPath {
    from_env().unwrap_or_else(|| if ALL[1].runs_here() { ALL[1] } else { ALL[0] })
}

/// The path named by [`PATH_ENV`], if set (panics on an unknown name).
fn from_env() -> Option<KernelPath> {
    let name = std::env::var(PATH_ENV).ok().filter(|n| !n.is_empty())?;
    Some(KernelPath::by_name(&name).unwrap_or_else(|| panic!("{PATH_ENV}={name}: no such kernel path")))
}

/// The kernels the tick probe runs: the path named by [`PATH_ENV`] (panics if this CPU or OS
/// lacks it: the summary only asks where `runs_here` said yes), else [`Kernels::detect`].
pub fn probe_kernels() -> Kernels {
    match from_env() {
        Some(p) => p.kernels().unwrap_or_else(|| panic!("{}: this CPU (or OS) lacks the path", p.name)),
        None => Kernels::detect(),
    }
}

/// The kernels the `instructions` bench counts ([`counted`]).
pub fn counted_kernels() -> Kernels {
    let p = counted();
    p.kernels().unwrap_or_else(|| panic!("{}: this CPU (or OS) lacks the path", p.name))
}
