//! The kernel path a monitor runs, chosen by the controller: `fs_monitor_init` starts on the
//! fastest path this CPU has without AMX (`Kernels::detect`); `fs_monitor_set_kernels` picks
//! one explicitly and refuses, with a status, a path this CPU (or OS) cannot run. Every path
//! gives the same verdicts bit for bit; only the speed differs.

use core::ffi::c_char;

use foresight_core::kernels::Kernels;

use crate::boundary::{guarded, handle, handle_with_out};
use crate::monitor::FsMonitor;
use crate::status::FsStatus;

/// `kernels` argument of [`fs_monitor_set_kernels`]: the fastest path this CPU has without AMX
/// (what `fs_monitor_init` starts on).
pub const FS_KERNELS_DETECT: u32 = 0;
/// The scalar reference kernels (any CPU).
pub const FS_KERNELS_SCALAR: u32 = 1;
/// AVX2 (x86-64-v3).
pub const FS_KERNELS_AVX2: u32 = 2;
/// AVX-VNNI, 256-bit.
pub const FS_KERNELS_AVX_VNNI_256: u32 = 3;
/// AVX-512 VNNI.
pub const FS_KERNELS_AVX512_VNNI: u32 = 4;
/// AMX-INT8 tiles (asks Linux for tile data first; refused elsewhere).
pub const FS_KERNELS_AMX: u32 = 5;

/// The path names, indexed by the `FS_KERNELS_*` value (the core's `Kernels::name` from 1 on).
const NAMES: [&core::ffi::CStr; 6] = [c"detect", c"scalar", c"avx2", c"avx-vnni-256", c"avx512-vnni", c"amx"];

/// The `FS_KERNELS_*` value of a path (never `FS_KERNELS_DETECT`).
fn value_of(k: Kernels) -> u32 {
    match k {
        Kernels::Scalar => FS_KERNELS_SCALAR,
        Kernels::Avx2(_) => FS_KERNELS_AVX2,
        Kernels::AvxVnni256(_) => FS_KERNELS_AVX_VNNI_256,
        Kernels::Avx512Vnni(_) => FS_KERNELS_AVX512_VNNI,
        Kernels::Amx(_) => FS_KERNELS_AMX,
    }
}

/// The path `kernels` stands for if this process can run it; `Err` with the status otherwise.
fn resolve(kernels: u32) -> Result<Kernels, FsStatus> {
    match kernels {
        FS_KERNELS_DETECT => Ok(Kernels::detect()),
        FS_KERNELS_AMX => amx().ok_or(FsStatus::KernelsUnavailable),
        FS_KERNELS_SCALAR..=FS_KERNELS_AVX512_VNNI => {
            Kernels::available().find(|&k| value_of(k) == kernels).ok_or(FsStatus::KernelsUnavailable)
        }
        _ => Err(FsStatus::OutOfRange),
    }
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn amx() -> Option<Kernels> {
    foresight_core::kernels::AmxGrant::request().map(Kernels::Amx)
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn amx() -> Option<Kernels> {
    None
}

/// Runs the monitor's tick on kernel path `kernels` (an `FS_KERNELS_*` value) from the next call
/// on, also in the middle of a tick (the bits do not change). `FS_STATUS_KERNELS_UNAVAILABLE`
/// if this CPU lacks the path's instructions (or, for `FS_KERNELS_AMX`, the CPU lacks AMX or the
/// kernel refuses tile data), `FS_STATUS_OUT_OF_RANGE` for a value that is no path; on either the
/// monitor keeps its path. Cost: a few CPUID reads (two system calls for AMX); call it at start-up,
/// not per tick.
///
/// # Safety
/// `monitor` comes from `fs_monitor_init`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fs_monitor_set_kernels(monitor: *mut FsMonitor, kernels: u32) -> FsStatus {
    guarded(|| {
        // SAFETY: the caller's contract for `monitor`.
        let h = match unsafe { handle(monitor) } {
            Ok(h) => h,
            Err(s) => return s,
        };
        match resolve(kernels) {
            Ok(k) => {
                h.monitor.set_kernels(k);
                FsStatus::Ok
            }
            Err(s) => s,
        }
    })
}

/// The kernel path the monitor runs (an `FS_KERNELS_*` value other than `FS_KERNELS_DETECT`),
/// written to `*out`. O(1).
///
/// # Safety
/// `monitor` comes from `fs_monitor_init`; `out` points to a writable `uint32_t`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fs_monitor_kernels(monitor: *mut FsMonitor, out: *mut u32) -> FsStatus {
    guarded(|| {
        // SAFETY: the caller's contract for `monitor`.
        let h = match unsafe { handle_with_out(monitor, out) } {
            Ok(h) => h,
            Err(s) => return s,
        };
        // SAFETY: checked non-null and aligned; the caller guarantees it is writable.
        unsafe { out.write(value_of(h.monitor.kernels())) };
        FsStatus::Ok
    })
}

/// A static, NUL-terminated name for an `FS_KERNELS_*` value (`"detect"`, `"scalar"`, `"avx2"`,
/// `"avx-vnni-256"`, `"avx512-vnni"`, `"amx"`; `"unknown"` for a value that is no path), the
/// names the benchmarks and `examples/measure.sh` use.
#[unsafe(no_mangle)]
pub extern "C" fn fs_kernels_name(kernels: u32) -> *const c_char {
    NAMES.get(kernels as usize).copied().unwrap_or(c"unknown").as_ptr()
}
