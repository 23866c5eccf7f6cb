//! One monitor tick through the C ABI: whole (`fs_monitor_step`) or in bounded slices
//! (`fs_monitor_begin`, then `fs_monitor_advance` until it returns the verdict).

use crate::boundary::{guarded, handle, inputs, verdict_call};
use crate::monitor::FsMonitor;
use crate::status::FsStatus;
use crate::verdict::{FsVerdict, length_status, verdict};

/// One whole tick (`foresight_core::Monitor::step`): trust check, encode, imagine, score,
/// verdict to `*out`. Cost: the encoder plus `tick_units` work units. A wrong length returns
/// `FS_STATUS_OBSERVATION_LENGTH` / `FS_STATUS_ACTION_LENGTH`; an invalid observation or action
/// pointer its pointer status; in both cases the verdict asks for help and the monitor state is
/// unchanged. A tick in progress is abandoned.
///
/// # Safety
/// `monitor` comes from `fs_monitor_init`; `observation` and `action` point to `observation_len`
/// and `action_len` readable floats; `out` to a writable `FsVerdict`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fs_monitor_step(
    monitor: *mut FsMonitor,
    observation: *const f32,
    observation_len: usize,
    action: *const f32,
    action_len: usize,
    out: *mut FsVerdict,
) -> FsStatus {
    let body = |h: &mut FsMonitor| {
        // SAFETY: the caller's contract for the input pointers.
        let (obs, act, status) = unsafe { inputs(observation, observation_len, action, action_len) };
        h.in_tick = false;
        let v = h.monitor.step(obs, act);
        // SAFETY: `verdict_call` checked `out` non-null and aligned; the caller guarantees it
        // is writable.
        unsafe { out.write(verdict(&v)) };
        if status != FsStatus::Ok { status } else { length_status(&v) }
    };
    // SAFETY: the caller's contract for `monitor` and `out`.
    unsafe { verdict_call(monitor, out, body) }
}

/// Starts a tick (`foresight_core::Monitor::begin`): trust check, encode, history. Cost: `D + A`
/// float conversions and the encoder for one vector. The verdict comes from
/// `fs_monitor_advance`; an untrusted input (or a wrong length or invalid input pointer, which
/// return their status here) makes that verdict ask for help, available even with budget 0. A
/// tick in progress is abandoned.
///
/// # Safety
/// As `fs_monitor_step` (without `out`).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fs_monitor_begin(
    monitor: *mut FsMonitor,
    observation: *const f32,
    observation_len: usize,
    action: *const f32,
    action_len: usize,
) -> FsStatus {
    guarded(|| {
        // SAFETY: the caller's contract for `monitor`.
        let h = match unsafe { handle(monitor) } {
            Ok(h) => h,
            Err(s) => return s,
        };
        // SAFETY: the caller's contract for the input pointers.
        let (obs, act, status) = unsafe { inputs(observation, observation_len, action, action_len) };
        h.monitor.begin(obs, act);
        h.in_tick = true;
        if status != FsStatus::Ok {
            return status;
        }
        let sh = h.monitor.bundle().shape();
        if obs.len() != sh.obs {
            FsStatus::ObservationLength
        } else if act.len() != sh.action {
            FsStatus::ActionLength
        } else {
            FsStatus::Ok
        }
    })
}

/// Continues the tick with at most `max_work` work units (`foresight_core::Monitor::advance`;
/// see `FsDims` for their cost). Returns `FS_STATUS_OK` with the verdict in `*out` from the call
/// that finishes the tick, `FS_STATUS_PENDING` (nothing written) before, `FS_STATUS_NO_TICK` when
/// no tick is in progress. Cost: at most `max_work` units plus O(1) bookkeeping.
///
/// # Safety
/// `monitor` comes from `fs_monitor_init`; `out` points to a writable `FsVerdict`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fs_monitor_advance(
    monitor: *mut FsMonitor,
    max_work: u32,
    out: *mut FsVerdict,
) -> FsStatus {
    let body = |h: &mut FsMonitor| {
        if !h.in_tick {
            return FsStatus::NoTick;
        }
        match h.monitor.advance(max_work) {
            Some(v) => {
                h.in_tick = false;
                // SAFETY: `verdict_call` checked `out` non-null and aligned; the caller
                // guarantees it is writable.
                unsafe { out.write(verdict(&v)) };
                FsStatus::Ok
            }
            None => FsStatus::Pending,
        }
    };
    // SAFETY: the caller's contract for `monitor` and `out`.
    unsafe { verdict_call(monitor, out, body) }
}
