//! The K-of-P failure gate (the paper's K = 5 of the last P = 10 ticks) and the OOD score's
//! moving average: heapless rings of fixed capacity, no heap, no panic paths.
//!
//! Both are `heapless::Deque`s whose capacity is the largest window a bundle may ask for; the
//! bundle's own window (checked at load) is enforced by popping the oldest entry first.
//! `Deque::push_back` / `pop_front` return `Result` / `Option` instead of panicking, so nothing
//! here adds a panic path (the firmware link proof, `tests/firmware/check.sh`, checks it).
//! `HistoryBuf` would fit a window fixed at compile time; ours is the bundle's, chosen at load.

use heapless::Deque;

/// Largest gate window P a bundle may ask for.
pub const GATE_CAPACITY: usize = 64;
/// Largest OOD smoothing window a bundle may ask for.
pub const SMOOTHING_CAPACITY: usize = 16;

/// `n` clamped to `1..=max`.
const fn clamp_window(n: usize, max: usize) -> usize {
    if n == 0 {
        1
    } else if n > max {
        max
    } else {
        n
    }
}

/// The last `window` (P) failure-tick flags; `gated()` iff at least `count` (K) of them are set.
/// Push and count are O(1): the ring keeps the number of set flags it holds.
#[derive(Clone, Debug)]
pub struct Gate {
    flags: Deque<bool, GATE_CAPACITY>,
    failures: u32,
    window: usize,
    count: u32,
}

impl Gate {
    /// A gate of `count` of the last `window` ticks; `window` is clamped to `1..=64` and `count`
    /// to `1..=window` (the loader rejects bundles outside these).
    pub const fn new(count: usize, window: usize) -> Self {
        let w = clamp_window(window, GATE_CAPACITY);
        Self { flags: Deque::new(), failures: 0, window: w, count: clamp_window(count, w) as u32 }
    }

    /// Records one tick's flag (the oldest of the window falls out).
    pub fn push(&mut self, failure_tick: bool) {
        if self.flags.len() >= self.window
            && let Some(oldest) = self.flags.pop_front()
        {
            self.failures = self.failures.wrapping_sub(u32::from(oldest));
        }
        if self.flags.push_back(failure_tick).is_ok() {
            self.failures = self.failures.wrapping_add(u32::from(failure_tick));
        }
    }

    /// Failure ticks among the last P.
    pub fn failures(&self) -> u32 {
        self.failures
    }

    /// Whether at least K of the last P ticks were failure ticks.
    pub fn gated(&self) -> bool {
        self.failures >= self.count
    }

    /// Forgets every flag (new episode).
    pub fn reset(&mut self) {
        self.flags.clear();
        self.failures = 0;
    }
}

/// The last `window` raw OOD sums (one per scored tick). O(1) push, O(window) sum.
#[derive(Clone, Debug)]
pub struct Smoothing {
    sums: Deque<u64, SMOOTHING_CAPACITY>,
    window: usize,
}

impl Smoothing {
    /// A moving window of `window` ticks, clamped to `1..=16`.
    pub const fn new(window: usize) -> Self {
        Self { sums: Deque::new(), window: clamp_window(window, SMOOTHING_CAPACITY) }
    }

    /// Adds one tick's raw sum and returns `(sum over the window, ticks in the window)`; fewer
    /// than `window` ticks right after a reset.
    pub fn push(&mut self, raw: u64) -> (u64, usize) {
        if self.sums.len() >= self.window {
            let _ = self.sums.pop_front();
        }
        let _ = self.sums.push_back(raw);
        let sum = self.sums.iter().fold(0u64, |s, &v| s.saturating_add(v));
        (sum, self.sums.len())
    }

    /// Forgets every tick (new episode).
    pub fn reset(&mut self) {
        self.sums.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Feeds a flag sequence and returns `gated()` after each push.
    fn run(k: usize, p: usize, flags: &[u8]) -> heapless::Vec<bool, 64> {
        let mut g = Gate::new(k, p);
        let mut out = heapless::Vec::new();
        for &f in flags {
            g.push(f == 1);
            let _ = out.push(g.gated());
        }
        out
    }

    #[test]
    fn k_of_p_counts_only_the_last_p_ticks() {
        // K = 2 of P = 3.
        let got = run(2, 3, &[1, 0, 0, 1, 0, 1, 1, 0, 0, 0]);
        let want = [false, false, false, false, false, true, true, true, false, false];
        assert_eq!(&got[..], &want[..]);
    }

    #[test]
    fn paper_gate_needs_five_of_ten() {
        let mut g = Gate::new(5, 10);
        for _ in 0..4 {
            g.push(true);
        }
        assert!(!g.gated());
        for _ in 0..5 {
            g.push(false);
        }
        g.push(true); // 4 + 1 = 5 within the last 10 ticks
        assert_eq!(g.failures(), 5);
        assert!(g.gated());
        g.push(false); // the first flag falls out
        assert_eq!(g.failures(), 4);
        assert!(!g.gated());
        g.reset();
        assert_eq!(g.failures(), 0);
    }

    #[test]
    fn k_equals_p_and_full_capacity() {
        assert_eq!(&run(3, 3, &[1, 1, 0, 1, 1, 1])[..], &[false, false, false, false, false, true][..]);
        let mut g = Gate::new(64, 64);
        for _ in 0..63 {
            g.push(true);
        }
        assert!(!g.gated());
        g.push(true);
        assert!(g.gated());
        assert_eq!(g.failures(), 64);
    }

    #[test]
    fn smoothing_averages_the_last_s_ticks() {
        let mut s = Smoothing::new(3);
        assert_eq!(s.push(10), (10, 1));
        assert_eq!(s.push(20), (30, 2));
        assert_eq!(s.push(30), (60, 3));
        assert_eq!(s.push(40), (90, 3));
        assert_eq!(s.push(50), (120, 3));
        s.reset();
        assert_eq!(s.push(7), (7, 1));
    }
}
