//! The monitor in caller memory: sizing, construction over a validated bundle, what it reports
//! about the bundle, and reset. The tick itself is in `tick`.

use foresight_core::bundle::Bundle;
use foresight_core::monitor::Monitor;

use crate::FS_MEMORY_ALIGN;
use crate::boundary::{check_out, check_ptr, guarded, handle, handle_with_out, load};
use crate::status::FsStatus;

/// `which` argument of [`fs_monitor_input_range`]: an observation feature.
pub const FS_INPUT_OBSERVATION: u32 = 0;
/// `which` argument of [`fs_monitor_input_range`]: an action dimension.
pub const FS_INPUT_ACTION: u32 = 1;

/// Sizes and costs of a monitor's bundle.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FsDims {
    /// Observation width (floats per observation).
    pub observation_width: u32,
    /// Action width (floats per action).
    pub action_width: u32,
    /// Imagined futures per tick (N).
    pub futures: u32,
    /// Imagination horizon (l).
    pub horizon: u32,
    /// Work units of one tick (`N * l + 2 N`); `fs_monitor_advance(m, tick_units, ..)` finishes a
    /// tick in one call.
    pub tick_units: u32,
    /// Multiply-adds of one imagination unit (one future, one step).
    pub imagine_macs: u64,
    /// Multiply-adds of one OOD unit (one future against the bank).
    pub ood_macs: u64,
    /// Multiply-adds of one classifier unit (one future through the classifier).
    pub classify_macs: u64,
    /// Bytes of monitor memory (`fs_monitor_memory_bytes`).
    pub memory_bytes: usize,
}

/// A monitor living in caller memory (opaque; made by `fs_monitor_init`).
pub struct FsMonitor {
    pub(crate) magic: u64,
    /// A tick was begun and its verdict not yet returned.
    pub(crate) in_tick: bool,
    pub(crate) monitor: Monitor<'static, 'static>,
}

pub(crate) const MONITOR_MAGIC: u64 = 0x464F_5245_5349_4748; // "FORESIGH"

/// Bytes at the start of the monitor memory that hold the [`FsMonitor`] (rounded up so the
/// scratch that follows stays 16-aligned).
pub(crate) const HEAD_BYTES: usize =
    core::mem::size_of::<FsMonitor>().div_ceil(FS_MEMORY_ALIGN) * FS_MEMORY_ALIGN;

const _: () = assert!(core::mem::align_of::<FsMonitor>() <= FS_MEMORY_ALIGN);

/// Validates the bundle (`bundle_len` bytes at `bundle`, 16-aligned) completely and writes the
/// bytes of monitor memory `fs_monitor_init` needs for it to `*out_bytes`. Cost: one full
/// validation (two CRC passes and one pass over every weight).
///
/// # Safety
/// `bundle` points to `bundle_len` readable bytes; `out_bytes` to a writable `size_t`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fs_monitor_memory_bytes(
    bundle: *const u8,
    bundle_len: usize,
    out_bytes: *mut usize,
) -> FsStatus {
    guarded(|| {
        if let Err(s) = check_out(out_bytes) {
            return s;
        }
        // SAFETY: the caller guarantees `bundle_len` readable bytes at a non-null `bundle`.
        let bundle = match unsafe { load(bundle, bundle_len) } {
            Ok(b) => b,
            Err(s) => return s,
        };
        let bytes = memory_bytes(&bundle);
        // SAFETY: checked non-null and aligned above; the caller guarantees it is writable.
        unsafe { out_bytes.write(bytes) };
        if bytes == usize::MAX { FsStatus::BundleInvalid } else { FsStatus::Ok }
    })
}

/// Validates the bundle and makes a monitor over it in `memory` (`memory_len` bytes, 16-aligned,
/// at least `fs_monitor_memory_bytes`; contents ignored), written to `*out_monitor` (null on any
/// failure). The monitor reads the bundle in place: keep both buffers alive and unmodified while
/// it is used; there is nothing to free besides them. Cost: one full validation.
///
/// # Safety
/// `bundle` points to `bundle_len` readable bytes, `memory` to `memory_len` writable bytes (not
/// overlapping the bundle), `out_monitor` to a writable pointer.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fs_monitor_init(
    bundle: *const u8,
    bundle_len: usize,
    memory: *mut u8,
    memory_len: usize,
    out_monitor: *mut *mut FsMonitor,
) -> FsStatus {
    guarded(|| {
        if let Err(s) = check_out(out_monitor) {
            return s;
        }
        // SAFETY: checked non-null and aligned; the caller guarantees it is writable.
        unsafe { out_monitor.write(core::ptr::null_mut()) };
        if let Err(s) = check_ptr(memory.cast_const(), memory_len, FS_MEMORY_ALIGN) {
            return s;
        }
        // SAFETY: the caller guarantees `bundle_len` readable bytes at a non-null `bundle`.
        let bundle = match unsafe { load(bundle, bundle_len) } {
            Ok(b) => b,
            Err(s) => return s,
        };
        if memory_len < memory_bytes(&bundle) {
            return FsStatus::MemoryTooSmall;
        }
        let Some(scratch_len) = memory_len.checked_sub(HEAD_BYTES) else { return FsStatus::MemoryTooSmall };
        // SAFETY: `memory` is non-null, 16-aligned and `memory_len >= HEAD_BYTES + scratch` writable
        // bytes (caller); the scratch slice starts after the head, so it never overlaps the
        // `FsMonitor` written below, and it is borrowed for as long as the caller keeps the memory.
        let scratch: &'static mut [u8] =
            unsafe { core::slice::from_raw_parts_mut(memory.wrapping_add(HEAD_BYTES), scratch_len) };
        let monitor = match Monitor::new(&bundle, scratch) {
            Ok(m) => m,
            Err(_) => return FsStatus::MemoryTooSmall,
        };
        let handle = memory.cast::<FsMonitor>();
        // SAFETY: `memory` is 16-aligned (>= align_of::<FsMonitor>) with `HEAD_BYTES >=
        // size_of::<FsMonitor>()` writable bytes that nothing else references.
        unsafe {
            handle.write(FsMonitor { magic: MONITOR_MAGIC, in_tick: false, monitor });
            out_monitor.write(handle);
        }
        FsStatus::Ok
    })
}

/// Sizes and per-unit costs of the monitor's bundle, written to `*out`.
///
/// # Safety
/// `monitor` comes from `fs_monitor_init`; `out` points to a writable `FsDims`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fs_monitor_dims(monitor: *mut FsMonitor, out: *mut FsDims) -> FsStatus {
    guarded(|| {
        // SAFETY: the caller's contract for `monitor`.
        let h = match unsafe { handle_with_out(monitor, out) } {
            Ok(h) => h,
            Err(s) => return s,
        };
        let m = &h.monitor;
        let sh = m.bundle().shape();
        let macs = m.unit_macs();
        let dims = FsDims {
            observation_width: sh.obs as u32,
            action_width: sh.action as u32,
            futures: sh.futures as u32,
            horizon: sh.horizon as u32,
            tick_units: m.tick_units(),
            imagine_macs: macs.imagine,
            ood_macs: macs.ood,
            classify_macs: macs.classify,
            memory_bytes: memory_bytes(m.bundle()),
        };
        // SAFETY: checked non-null and aligned; the caller guarantees it is writable.
        unsafe { out.write(dims) };
        FsStatus::Ok
    })
}

/// The trusted range `[*lo, *hi]` of observation feature (`which = FS_INPUT_OBSERVATION`) or
/// action dimension (`FS_INPUT_ACTION`) `index`; values outside it make the monitor ask for help.
///
/// # Safety
/// `monitor` comes from `fs_monitor_init`; `lo` and `hi` point to writable floats.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fs_monitor_input_range(
    monitor: *mut FsMonitor,
    which: u32,
    index: u32,
    lo: *mut f32,
    hi: *mut f32,
) -> FsStatus {
    guarded(|| {
        if let Err(s) = check_out(lo).and_then(|()| check_out(hi)) {
            return s;
        }
        // SAFETY: the caller's contract for `monitor`.
        let h = match unsafe { handle(monitor) } {
            Ok(h) => h,
            Err(s) => return s,
        };
        let model = h.monitor.bundle().model();
        let quant = match which {
            FS_INPUT_OBSERVATION => model.observation.get().get(index as usize),
            FS_INPUT_ACTION => model.action.get().get(index as usize),
            _ => None,
        };
        let Some(q) = quant else { return FsStatus::OutOfRange };
        // SAFETY: checked non-null and aligned; the caller guarantees they are writable.
        unsafe {
            lo.write(q.lo.to_native());
            hi.write(q.hi.to_native());
        }
        FsStatus::Ok
    })
}

/// Forgets the episode: history, gate, smoothing, tick counter, any tick in progress. O(1).
///
/// # Safety
/// `monitor` comes from `fs_monitor_init`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fs_monitor_reset(monitor: *mut FsMonitor) -> FsStatus {
    guarded(|| {
        // SAFETY: the caller's contract for `monitor`.
        match unsafe { handle(monitor) } {
            Ok(h) => {
                h.monitor.reset();
                h.in_tick = false;
                FsStatus::Ok
            }
            Err(s) => s,
        }
    })
}

/// Monitor memory for a validated bundle: the handle, then the core's scratch (`usize::MAX` if
/// it overflows, which the loader's limits exclude).
pub(crate) fn memory_bytes(bundle: &Bundle<'_>) -> usize {
    HEAD_BYTES.checked_add(Monitor::scratch_bytes(bundle)).unwrap_or(usize::MAX)
}
