//! The AMX grant and the run-time kernel selection.
//!
//! AMX tile data is off for a process until the OS grants it (on Linux
//! `arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`); an AMX instruction before that is a
//! SIGILL. So the AMX path is never chosen by `cfg`: a caller picks it at run time with an
//! [`AmxGrant`], a token that exists only once the CPU was checked and the grant obtained
//! ([`AmxGrant::request`] does both on Linux; elsewhere the caller vouches for it with the
//! `unsafe` [`AmxGrant::assume_granted`]). Safe code therefore cannot select AMX without the grant.
//! [`Kernels`] carries the choice to the monitor; every kernel it runs is bit-identical to the
//! scalar reference, whichever it is.

use super::dense_s8::{DenseParams, dense_s8, dense_s8_acc};
use super::knn_s8::{KnnBank, knn_distance_s8};
use super::lstm_s8::{LstmParams, lstm_step_with};

/// Proof that this process may execute AMX-INT8 instructions: the CPU has AMX-TILE, AMX-INT8 and
/// AVX-512 (F, BW, VL, VNNI; the AMX kernels' epilogues use them) and the OS granted tile data.
/// `Copy`; holds no resource (the grant lasts for the process).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AmxGrant {
    _private: (),
}

/// `arch_prctl` codes (Linux `asm/prctl.h`) and the tile-data state component.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
const ARCH_GET_XCOMP_PERM: u64 = 0x1022;
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
const ARCH_REQ_XCOMP_PERM: u64 = 0x1023;
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
const XFEATURE_XTILEDATA: u64 = 18;
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
const SYS_ARCH_PRCTL: u64 = 158;

impl AmxGrant {
    /// Whether the CPU has AMX-TILE, AMX-INT8 and AVX-512 F/BW/VL/VNNI and the OS saves the
    /// AVX-512 state (CPUID, XCR0). Says nothing about the tile-data grant. A few CPUID reads.
    pub fn cpu_supports() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            use core::arch::x86_64::__cpuid_count;
            // SAFETY: CPUID exists on every x86-64 CPU.
            let (l1, l7) = (__cpuid_count(1, 0), __cpuid_count(7, 0));
            let osxsave = l1.ecx & (1 << 27) != 0;
            let avx512 = l7.ebx & (1 << 16) != 0 && l7.ebx & (1 << 30) != 0 && l7.ebx & (1 << 31) != 0;
            let vnni = l7.ecx & (1 << 11) != 0;
            let amx = l7.edx & (1 << 24) != 0 && l7.edx & (1 << 25) != 0;
            if !(osxsave && avx512 && vnni && amx) {
                return false;
            }
            let xcr0: u64;
            // SAFETY: XGETBV with ECX = 0 is valid when OSXSAVE is set (checked above).
            unsafe {
                let (lo, hi): (u32, u32);
                core::arch::asm!("xgetbv", in("ecx") 0u32, out("eax") lo, out("edx") hi,
                    options(nomem, nostack, preserves_flags));
                xcr0 = (hi as u64) << 32 | lo as u64;
            }
            // x87, SSE, AVX, opmask, ZMM_Hi256, Hi16_ZMM enabled by the OS.
            xcr0 & 0xE7 == 0xE7
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    }

    /// Linux: checks the CPU ([`AmxGrant::cpu_supports`]), asks the kernel for tile data
    /// (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`, a raw system call, so no libc is
    /// needed) and confirms it with `ARCH_GET_XCOMP_PERM`. `None` if the CPU lacks AMX or the kernel
    /// refuses (e.g. older than 5.16). The grant is per process and inherited by threads created
    /// afterwards. Two system calls; never panics.
    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    pub fn request() -> Option<Self> {
        if !Self::cpu_supports() {
            return None;
        }
        let ret: i64;
        // SAFETY: arch_prctl(ARCH_REQ_XCOMP_PERM, 18) only changes this process's permitted
        // XSAVE features; `syscall` clobbers rcx and r11.
        unsafe {
            core::arch::asm!("syscall", inlateout("rax") SYS_ARCH_PRCTL as i64 => ret,
                in("rdi") ARCH_REQ_XCOMP_PERM, in("rsi") XFEATURE_XTILEDATA,
                lateout("rcx") _, lateout("r11") _, options(nostack));
        }
        if ret != 0 {
            return None;
        }
        let mut perm = 0u64;
        let ret: i64;
        // SAFETY: ARCH_GET_XCOMP_PERM writes one u64 to the pointer, which is `perm`.
        unsafe {
            core::arch::asm!("syscall", inlateout("rax") SYS_ARCH_PRCTL as i64 => ret,
                in("rdi") ARCH_GET_XCOMP_PERM, in("rsi") &mut perm as *mut u64,
                lateout("rcx") _, lateout("r11") _, options(nostack));
        }
        (ret == 0 && perm & (1 << XFEATURE_XTILEDATA) != 0).then_some(Self { _private: () })
    }

    /// The grant, on the caller's word (another OS, or bare metal that set XCR0 itself).
    ///
    /// # Safety
    /// The CPU must have AMX-TILE, AMX-INT8, AVX-512 F/BW/VL/VNNI, and the OS must have enabled
    /// tile data for this process (XCR0 bits 17, 18 and, under Linux, the XFD permission);
    /// otherwise the AMX kernels fault.
    pub unsafe fn assume_granted() -> Self {
        Self { _private: () }
    }
}

/// Which kernels a monitor runs: the fastest path compiled in ([`Kernels::Compiled`], chosen by
/// `cfg(target_feature)`, the default) or AMX-INT8 for the dense layers, the LSTM gate products
/// and the kNN dot products ([`Kernels::Amx`], the rest on the compiled path). Bit-identical
/// results either way. `Copy`; the methods are the plain kernels with the choice applied.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Kernels {
    #[default]
    Compiled,
    Amx(AmxGrant),
}

impl Kernels {
    /// `"amx"` or the compiled dense path's name ([`super::DENSE_PATH`]).
    pub fn name(self) -> &'static str {
        match self {
            Self::Compiled => super::DENSE_PATH,
            Self::Amx(_) => "amx",
        }
    }

    /// [`dense_s8`] on this choice (AMX for batches of at least 16 rows).
    #[inline]
    pub fn dense_s8(self, p: &DenseParams<'_>, input: &[i8], batch: usize, output: &mut [i8]) {
        match self {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the grant proves the CPU features and the OS permission.
            Self::Amx(g) => super::dense_s8_amx(g, p, input, batch, output),
            _ => dense_s8(p, input, batch, output),
        }
    }

    /// [`dense_s8_acc`] on this choice.
    #[inline]
    pub fn dense_s8_acc(self, p: &DenseParams<'_>, input: &[i8], batch: usize, acc: &mut [i32]) {
        match self {
            #[cfg(target_arch = "x86_64")]
            Self::Amx(g) => super::dense_s8_acc_amx(g, p, input, batch, acc),
            _ => dense_s8_acc(p, input, batch, acc),
        }
    }

    /// [`knn_distance_s8`] on this choice.
    #[inline]
    pub fn knn_distance_s8(
        self,
        bank: &KnnBank<'_>,
        queries: &[i8],
        batch: usize,
        k: usize,
        out: &mut [u32],
    ) {
        match self {
            #[cfg(target_arch = "x86_64")]
            Self::Amx(g) => super::knn_distance_s8_amx(g, bank, queries, batch, k, out),
            _ => knn_distance_s8(bank, queries, batch, k, out),
        }
    }

    /// [`lstm_step_s8`](super::lstm_step_s8) with its gate layer on this choice.
    #[inline]
    pub fn lstm_step_s8(
        self,
        p: &LstmParams<'_>,
        x: &[i8],
        batch: usize,
        h: &mut [i8],
        c: &mut [i16],
        scratch: &mut [i8],
    ) {
        lstm_step_with(p, x, batch, h, c, scratch, |g, cat, b, out| self.dense_s8(g, cat, b, out))
    }
}
