//! The AMX grant.
//!
//! AMX tile data is off for a process until the OS grants it (on Linux
//! `arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`); an AMX instruction before that is a
//! SIGILL. So the AMX path is never chosen by `cfg`: a caller picks it at run time with an
//! [`AmxGrant`], a token that exists only once the CPU was checked and the grant obtained
//! ([`AmxGrant::request`] does both on Linux; elsewhere the caller vouches for it with the
//! `unsafe` [`AmxGrant::assume_granted`]). Safe code therefore cannot select AMX without the grant.
//! [`Kernels::Amx`](super::Kernels::Amx) carries it to the monitor.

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
        super::cpu::avx512vnni() && super::cpu::amx_int8()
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
