//! Run-time CPU feature detection, and the proofs that select a SIMD kernel path.
//!
//! The core detects features itself, with CPUID and XGETBV, rather than asking the host to use
//! `std::is_x86_feature_detected!`: the core is `no_std`, and firmware on an x86-64 controller
//! has no std to ask, yet should pick its path at run time as the host does. One detection for
//! both keeps one way of choosing. Each proof type below exists only once the CPU was checked
//! (`detect`), or on the caller's `unsafe` word (`assume_supported`), so safe code cannot run a
//! kernel the CPU lacks. On other architectures `detect` always says no.

/// CPUID and XGETBV reads behind the proofs. Cost: a few CPUID instructions per call (slow in a
/// VM, so callers detect once, not per tick).
#[cfg(target_arch = "x86_64")]
mod probe {
    use core::arch::x86_64::{__cpuid, __cpuid_count};

    /// XCR0 state components: SSE (1), AVX (2), AVX-512 opmask, ZMM_Hi256, Hi16_ZMM (5..7).
    const XCR0_AVX: u64 = 0b110;
    const XCR0_AVX512: u64 = 0b1110_0110;

    /// XCR0, or 0 when the OS has not enabled XSAVE (then no AVX state is usable).
    fn xcr0() -> u64 {
        if __cpuid(1).ecx & (1 << 27) == 0 {
            return 0;
        }
        let (lo, hi): (u32, u32);
        // SAFETY: XGETBV with ECX = 0 is valid when OSXSAVE is set (checked above).
        unsafe {
            core::arch::asm!("xgetbv", in("ecx") 0u32, out("eax") lo, out("edx") hi,
                options(nomem, nostack, preserves_flags));
        }
        (hi as u64) << 32 | lo as u64
    }

    /// Leaf 7 sub-leaf `sub`, or zeros where the CPU has no such leaf.
    fn leaf7(sub: u32) -> core::arch::x86_64::CpuidResult {
        let max = __cpuid(0).eax;
        let max_sub = if max >= 7 { __cpuid_count(7, 0).eax } else { 0 };
        if max >= 7 && sub <= max_sub {
            __cpuid_count(7, sub)
        } else {
            core::arch::x86_64::CpuidResult { eax: 0, ebx: 0, ecx: 0, edx: 0 }
        }
    }

    /// AVX and AVX2, with the YMM state enabled by the OS.
    pub(crate) fn avx2() -> bool {
        let avx = __cpuid(1).ecx & (1 << 28) != 0;
        avx && leaf7(0).ebx & (1 << 5) != 0 && xcr0() & XCR0_AVX == XCR0_AVX
    }

    /// AVX2 and AVX-VNNI (the VEX-encoded 256-bit `vpdpbusd`).
    pub(crate) fn avxvnni() -> bool {
        avx2() && leaf7(1).eax & (1 << 4) != 0
    }

    /// AVX-512 F, BW, VL and VNNI, with the ZMM and opmask state enabled by the OS.
    pub(crate) fn avx512vnni() -> bool {
        let l7 = leaf7(0);
        let f_bw_vl = l7.ebx & (1 << 16) != 0 && l7.ebx & (1 << 30) != 0 && l7.ebx & (1 << 31) != 0;
        avx2() && f_bw_vl && l7.ecx & (1 << 11) != 0 && xcr0() & XCR0_AVX512 == XCR0_AVX512
    }

    /// AMX-TILE and AMX-INT8 (the tile-data grant is the OS's, see `AmxGrant`).
    pub(crate) fn amx_int8() -> bool {
        let l7 = leaf7(0);
        l7.edx & (1 << 24) != 0 && l7.edx & (1 << 25) != 0
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod probe {
    pub(crate) fn avx2() -> bool {
        false
    }
    pub(crate) fn avxvnni() -> bool {
        false
    }
    pub(crate) fn avx512vnni() -> bool {
        false
    }
    pub(crate) fn amx_int8() -> bool {
        false
    }
}

pub(crate) use probe::{amx_int8, avx512vnni};

macro_rules! cpu_proof {
    ($(#[$doc:meta])* $name:ident, $detect:path, $features:literal) => {
        $(#[$doc])*
        /// `Copy`, zero-sized; holds no resource.
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub struct $name {
            _private: (),
        }

        impl $name {
            #[doc = concat!("The proof, if this CPU has ", $features, " and the OS saves their")]
            /// registers (CPUID, XGETBV). Always `None` off x86-64. A few CPUID reads; never panics.
            pub fn detect() -> Option<Self> {
                $detect().then_some(Self { _private: () })
            }

            /// The proof, on the caller's word.
            ///
            /// # Safety
            #[doc = concat!("The CPU must support ", $features, " with the OS saving their")]
            /// registers; otherwise the kernels this selects fault.
            pub unsafe fn assume_supported() -> Self {
                Self { _private: () }
            }
        }
    };
}

cpu_proof!(
    /// Proof that this CPU runs AVX2 (the `Kernels::Avx2` path).
    Avx2Cpu,
    probe::avx2,
    "AVX2"
);
cpu_proof!(
    /// Proof that this CPU runs AVX2 and AVX-VNNI (the `Kernels::AvxVnni256` path).
    AvxVnniCpu,
    probe::avxvnni,
    "AVX2 and AVX-VNNI"
);
cpu_proof!(
    /// Proof that this CPU runs AVX-512 F, BW, VL and VNNI (the `Kernels::Avx512Vnni` path).
    Avx512VnniCpu,
    probe::avx512vnni,
    "AVX-512 F, BW, VL and VNNI"
);
