//! The clock every benchmark here uses: this thread's CPU time.
//!
//! The machine is shared (two cores, several builds running at once). Wall-clock time counts the
//! time our thread waits for a core; the thread's CPU time counts only the time it runs, which is
//! what the kernels cost. Caches and the turbo frequency are still disturbed by neighbours, so
//! quiet-machine numbers remain the ones to quote; see `load_average`.

use std::time::Duration;

/// CPU time consumed so far by the calling thread (`CLOCK_THREAD_CPUTIME_ID`, ns resolution).
pub fn thread_cpu() -> Duration {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant Linux supports.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

/// Runs `f` and returns the thread CPU time it took.
pub fn cpu_time_of(f: impl FnOnce()) -> Duration {
    let start = thread_cpu();
    f();
    thread_cpu() - start
}

/// The 1-minute load average, printed next to results so a reader can judge how noisy they are.
pub fn load_average() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    s.split_whitespace().next()?.parse().ok()
}
