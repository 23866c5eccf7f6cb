//! The checks every call makes at the C boundary: panics caught, pointers checked (null,
//! alignment, length), the bundle validated, the monitor handle recognised.

use foresight_core::bundle::Bundle;

use crate::FS_BUNDLE_ALIGN;
use crate::monitor::{FsMonitor, MONITOR_MAGIC};
use crate::status::{FsStatus, load_status};
use crate::verdict::{FsVerdict, refused};

/// Runs a call's body; a panic (a bug, unreachable by design) becomes `FS_STATUS_PANIC` instead of
/// unwinding into C.
pub(crate) fn guarded(body: impl FnOnce() -> FsStatus) -> FsStatus {
    std::panic::catch_unwind(core::panic::AssertUnwindSafe(body)).unwrap_or(FsStatus::Panic)
}

/// [`guarded`] for a call that writes a verdict: after a panic the verdict asks for help.
fn guarded_verdict(out: *mut FsVerdict, body: impl FnOnce() -> FsStatus) -> FsStatus {
    let status = guarded(body);
    if status == FsStatus::Panic && check_out(out).is_ok() {
        // SAFETY: checked non-null and aligned; the caller guarantees it is writable.
        unsafe { out.write(refused(status)) };
    }
    status
}

/// An output pointer must be non-null and aligned for `T`.
pub(crate) fn check_out<T>(p: *mut T) -> Result<(), FsStatus> {
    if p.is_null() {
        Err(FsStatus::NullPointer)
    } else if !p.is_aligned() {
        Err(FsStatus::MisalignedPointer)
    } else {
        Ok(())
    }
}

/// An input buffer of `len` elements: non-null, aligned to `align`, at most `isize::MAX` bytes.
pub(crate) fn check_ptr<T>(p: *const T, len: usize, align: usize) -> Result<(), FsStatus> {
    if p.is_null() {
        Err(FsStatus::NullPointer)
    } else if (p as usize) % align != 0 {
        Err(FsStatus::MisalignedPointer)
    } else if len.checked_mul(core::mem::size_of::<T>()).is_none_or(|b| b > isize::MAX as usize) {
        Err(FsStatus::InvalidLength)
    } else {
        Ok(())
    }
}

/// Checks and validates a bundle buffer.
///
/// # Safety
/// A non-null `p` points to `len` readable bytes that outlive every use of the result.
pub(crate) unsafe fn load(p: *const u8, len: usize) -> Result<Bundle<'static>, FsStatus> {
    check_ptr(p, len, FS_BUNDLE_ALIGN)?;
    // SAFETY: non-null, `len <= isize::MAX` (checked), readable and alive (caller).
    let bytes: &'static [u8] = unsafe { core::slice::from_raw_parts(p, len) };
    Bundle::load(bytes).map_err(load_status)
}

/// The monitor behind a pointer from `fs_monitor_init`.
///
/// # Safety
/// A non-null, aligned `p` points to memory initialised by `fs_monitor_init` (the magic word
/// catches memory that was since cleared or reused, not arbitrary pointers).
pub(crate) unsafe fn handle<'h>(p: *mut FsMonitor) -> Result<&'h mut FsMonitor, FsStatus> {
    check_out(p)?;
    // SAFETY: non-null and aligned (checked), initialised by `fs_monitor_init` (caller).
    let h = unsafe { &mut *p };
    if h.magic != MONITOR_MAGIC { Err(FsStatus::NotInitialized) } else { Ok(h) }
}

/// The observation and action slices, or empty slices (which the core treats as untrusted,
/// wrong-length input) with the pointer's status if a pointer is null or misaligned.
///
/// # Safety
/// Non-null pointers point to as many readable floats as their lengths say.
pub(crate) unsafe fn inputs<'i>(
    obs: *const f32,
    obs_len: usize,
    act: *const f32,
    act_len: usize,
) -> (&'i [f32], &'i [f32], FsStatus) {
    let align = core::mem::align_of::<f32>();
    match check_ptr(obs, obs_len, align).and_then(|()| check_ptr(act, act_len, align)) {
        // SAFETY: both non-null, aligned, at most `isize::MAX` bytes; readable (caller).
        Ok(()) => unsafe {
            (
                core::slice::from_raw_parts(obs, obs_len),
                core::slice::from_raw_parts(act, act_len),
                FsStatus::Ok,
            )
        },
        Err(s) => (&[], &[], s),
    }
}

/// [`handle`] for a call that writes to `out`: `out` is checked first (non-null, aligned).
///
/// # Safety
/// As [`handle`].
pub(crate) unsafe fn handle_with_out<'h, T>(
    p: *mut FsMonitor,
    out: *mut T,
) -> Result<&'h mut FsMonitor, FsStatus> {
    check_out(out)?;
    // SAFETY: the caller's contract.
    unsafe { handle(p) }
}

/// [`handle_with_out`] for a call that writes a verdict: when `out` is valid but the monitor is
/// not, `*out` gets a verdict that asks for help.
///
/// # Safety
/// As [`handle`]; a non-null, aligned `out` points to a writable `FsVerdict`.
unsafe fn handle_for_verdict<'h>(
    p: *mut FsMonitor,
    out: *mut FsVerdict,
) -> Result<&'h mut FsMonitor, FsStatus> {
    check_out(out)?;
    // SAFETY: the caller's contract for `p`.
    unsafe { handle(p) }.inspect_err(|&s| {
        // SAFETY: checked non-null and aligned; the caller guarantees it is writable.
        unsafe { out.write(refused(s)) }
    })
}

/// The frame of a call that writes a verdict: [`guarded_verdict`] around `body` run on the
/// monitor behind `p` ([`handle_for_verdict`]; a bad monitor or `out` is its status).
///
/// # Safety
/// As [`handle_for_verdict`].
pub(crate) unsafe fn verdict_call(
    p: *mut FsMonitor,
    out: *mut FsVerdict,
    body: impl FnOnce(&mut FsMonitor) -> FsStatus,
) -> FsStatus {
    guarded_verdict(out, || {
        // SAFETY: the caller's contract.
        match unsafe { handle_for_verdict(p, out) } {
            Ok(h) => body(h),
            Err(s) => s,
        }
    })
}
