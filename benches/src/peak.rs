//! This machine's single-core int8 multiply-accumulate ceiling, per instruction-set path.
//!
//! Each probe runs a loop of `CHAINS` independent accumulator chains of the best int8 MAC sequence
//! the path has, on register operands only (no loads), so the only limit is the multiply ports'
//! throughput. Twelve chains cover the 4-5 cycle `vpdpbusd` latency on two ports with room to
//! spare. The sequences are written in inline asm so the compiler cannot reorder, fuse or drop them.

use crate::clock::cpu_time_of;
use std::arch::asm;

/// Independent accumulator chains per loop iteration.
pub const CHAINS: u64 = 12;

/// One instruction-set path whose int8 ceiling can be probed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PeakPath {
    /// AVX-512 VNNI `vpdpbusd zmm` (64 u8 x s8 MACs per instruction).
    Avx512Vnni,
    /// AVX-VNNI `{vex} vpdpbusd ymm` (32 MACs per instruction).
    AvxVnni,
    /// AVX2 `vpmaddubsw` + `vpmaddwd` (by ones) + `vpaddd` (32 MACs per three instructions).
    Avx2,
    /// AMX-INT8 `tdpbssd` on 16 x 64-byte tiles (16,384 s8 x s8 MACs per instruction), after the
    /// OS grants tile data.
    Amx,
}

/// Independent `tdpbssd` accumulator tiles per loop iteration (tmm0..5; tmm6, 7 the operands).
const AMX_CHAINS: u64 = 6;

impl PeakPath {
    pub const ALL: [Self; 4] = [Self::Avx512Vnni, Self::AvxVnni, Self::Avx2, Self::Amx];

    pub fn name(self) -> &'static str {
        match self {
            Self::Avx512Vnni => "avx512-vnni",
            Self::AvxVnni => "avx-vnni-256",
            Self::Avx2 => "avx2",
            Self::Amx => "amx",
        }
    }

    /// The sequence measured, for the report.
    pub fn sequence(self) -> &'static str {
        match self {
            Self::Avx512Vnni => "vpdpbusd zmm x12 chains",
            Self::AvxVnni => "{vex} vpdpbusd ymm x12 chains",
            Self::Avx2 => "vpmaddubsw+vpmaddwd+vpaddd ymm x12 chains",
            Self::Amx => "tdpbssd 16x64 tiles x6 chains",
        }
    }

    /// Whether this CPU (and OS) can run the path.
    pub fn available(self) -> bool {
        match self {
            Self::Avx512Vnni => {
                std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512vnni")
            }
            Self::AvxVnni => std::is_x86_feature_detected!("avxvnni"),
            Self::Avx2 => std::is_x86_feature_detected!("avx2"),
            Self::Amx => foresight_core::kernels::AmxGrant::request().is_some(),
        }
    }

    /// int8 MACs done by one loop iteration.
    fn macs_per_iteration(self) -> u64 {
        match self {
            Self::Avx512Vnni => CHAINS * 64,
            Self::AvxVnni | Self::Avx2 => CHAINS * 32,
            Self::Amx => AMX_CHAINS * 16 * 16 * 64,
        }
    }

    /// Runs `iterations` loop iterations; returns nothing useful, only burns the ports.
    fn run(self, iterations: u64) {
        assert!(self.available(), "{} is not available on this CPU", self.name());
        // SAFETY: the features each probe needs were detected just above.
        unsafe {
            match self {
                Self::Avx512Vnni => avx512_vnni(iterations),
                Self::AvxVnni => avx_vnni(iterations),
                Self::Avx2 => avx2(iterations),
                Self::Amx => amx(iterations),
            }
        }
    }
}

/// A measured ceiling.
#[derive(Clone, Copy, Debug)]
pub struct Peak {
    pub path: PeakPath,
    /// Best of the repeats, in int8 GMAC/s.
    pub gmacs: f64,
}

/// Measures `path`'s ceiling: `repeats` runs of about `run_ms` of thread CPU time each, the best
/// one reported (the run least disturbed by the other tenants of this machine).
pub fn measure(path: PeakPath, run_ms: u64, repeats: u32) -> Option<Peak> {
    if !path.available() {
        return None;
    }
    // Calibrate the iteration count so one run lasts about `run_ms`.
    let mut iterations: u64 = 1 << 16;
    loop {
        let elapsed = cpu_time_of(|| path.run(iterations)).as_secs_f64();
        if elapsed * 1e3 >= run_ms as f64 / 4.0 {
            iterations = ((iterations as f64) * (run_ms as f64 / 1e3) / elapsed).max(1.0) as u64;
            break;
        }
        iterations *= 4;
    }
    let mut best = 0.0f64;
    for _ in 0..repeats.max(1) {
        let secs = cpu_time_of(|| path.run(iterations)).as_secs_f64();
        best = best.max((iterations * path.macs_per_iteration()) as f64 / secs / 1e9);
    }
    Some(Peak { path, gmacs: best })
}

/// Measures every available path.
pub fn measure_all(run_ms: u64, repeats: u32) -> Vec<Peak> {
    PeakPath::ALL.iter().filter_map(|&p| measure(p, run_ms, repeats)).collect()
}

/// One probe: the `$setup` template lines, then a loop of `$body` run `$iterations` times (counted
/// down in `rcx`). Every register the templates write is caller-saved, so the C ABI's clobbers
/// cover them all.
macro_rules! probe_loop {
    ($iterations:expr, [$($setup:literal),*], $body:expr) => {
        asm!(
            $($setup,)*
            "2:",
            $body,
            "dec rcx",
            "jnz 2b",
            inout("rcx") $iterations => _,
            clobber_abi("C"),
            options(nostack, nomem),
        )
    };
}

/// The loop body of [`CHAINS`] accumulator chains: one template line per chain `0..=11`, the
/// concatenation of the parts with `N` standing for the chain's register number.
macro_rules! per_chain {
    ($($part:tt),+) => {
        concat!(
            per_chain!(@chain 0; $($part),+), per_chain!(@chain 1; $($part),+),
            per_chain!(@chain 2; $($part),+), per_chain!(@chain 3; $($part),+),
            per_chain!(@chain 4; $($part),+), per_chain!(@chain 5; $($part),+),
            per_chain!(@chain 6; $($part),+), per_chain!(@chain 7; $($part),+),
            per_chain!(@chain 8; $($part),+), per_chain!(@chain 9; $($part),+),
            per_chain!(@chain 10; $($part),+), per_chain!(@chain 11; $($part),+),
        )
    };
    (@chain $n:literal; $($part:tt),+) => { concat!($(per_chain!(@part $n; $part)),+, "\n") };
    (@part $n:literal; N) => { $n };
    (@part $n:literal; $s:literal) => { $s };
}

#[target_feature(enable = "avx512f,avx512vnni")]
unsafe fn avx512_vnni(iterations: u64) {
    // SAFETY: register-only arithmetic on clobbered registers.
    unsafe {
        probe_loop!(
            iterations,
            ["vpternlogd zmm12, zmm12, zmm12, 0xff", "vpabsb zmm13, zmm12"],
            per_chain!("vpdpbusd zmm", N, ", zmm12, zmm13")
        );
    }
}

#[target_feature(enable = "avx2,avxvnni")]
unsafe fn avx_vnni(iterations: u64) {
    // SAFETY: register-only arithmetic on clobbered registers.
    unsafe {
        probe_loop!(
            iterations,
            ["vpcmpeqb ymm12, ymm12, ymm12", "vpabsb ymm13, ymm12"],
            per_chain!("{{vex}} vpdpbusd ymm", N, ", ymm12, ymm13")
        );
    }
}

#[target_feature(enable = "avx2")]
unsafe fn avx2(iterations: u64) {
    // Twelve accumulators (ymm0-11) need all but four of the sixteen AVX2 registers: ymm12/13 are
    // the operands, ymm14 the i16 ones, ymm15 the one temporary that register renaming turns into
    // independent chains.
    // SAFETY: register-only arithmetic on clobbered registers.
    unsafe {
        probe_loop!(
            iterations,
            ["vpcmpeqb ymm12, ymm12, ymm12", "vpabsb ymm13, ymm12", "vpabsw ymm14, ymm12"],
            per_chain!(
                "vpmaddubsw ymm15, ymm13, ymm12\nvpmaddwd ymm15, ymm15, ymm14\nvpaddd ymm",
                N,
                ", ymm",
                N,
                ", ymm15"
            )
        );
    }
}

/// `ldtilecfg` operand: palette 1, tmm0..7 all 16 rows x 64 bytes.
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

static AMX_CONFIG: TileConfig = {
    let mut c = [0u8; 64];
    c[0] = 1;
    let mut t = 0;
    while t < 8 {
        c[16 + 2 * t] = 64;
        c[48 + t] = 16;
        t += 1;
    }
    TileConfig(c)
};

/// Six independent `tdpbssd` chains on zeroed tiles (the values do not change the throughput).
unsafe fn amx(iterations: u64) {
    // SAFETY: the caller checked the grant (`available`); tile-register-only arithmetic between
    // `ldtilecfg` and `tilerelease`.
    unsafe {
        asm!(
            "ldtilecfg [{cfg}]",
            "tilezero tmm6",
            "tilezero tmm7",
            "2:",
            "tdpbssd tmm0, tmm6, tmm7",
            "tdpbssd tmm1, tmm6, tmm7",
            "tdpbssd tmm2, tmm6, tmm7",
            "tdpbssd tmm3, tmm6, tmm7",
            "tdpbssd tmm4, tmm6, tmm7",
            "tdpbssd tmm5, tmm6, tmm7",
            "dec {n}",
            "jnz 2b",
            "tilerelease",
            cfg = in(reg) AMX_CONFIG.0.as_ptr(),
            n = inout(reg) iterations => _,
            options(nostack),
        );
    }
}
