//! The K-of-P failure gate (the paper's K = 5 of the last P = 10 ticks) and the OOD score's
//! moving average: fixed-capacity rings, no heap, no panic paths.

/// Largest gate window P a bundle may ask for.
pub const GATE_CAPACITY: usize = 64;
/// Largest OOD smoothing window a bundle may ask for.
pub const SMOOTHING_CAPACITY: usize = 16;

/// The last `window` (P) failure-tick flags as a bit ring; `gated()` iff at least `count` (K)
/// of them are set. Push and count are O(1) (a shift and a popcount).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Gate {
    bits: u64,
    window: u32,
    count: u32,
}

impl Gate {
    /// A gate of `count` of the last `window` ticks; `window` is clamped to `1..=64` and `count`
    /// to `1..=window` (the loader rejects bundles outside these).
    pub const fn new(count: usize, window: usize) -> Self {
        let w = if window == 0 {
            1
        } else if window > GATE_CAPACITY {
            GATE_CAPACITY
        } else {
            window
        };
        let c = if count == 0 {
            1
        } else if count > w {
            w
        } else {
            count
        };
        Self { bits: 0, window: w as u32, count: c as u32 }
    }

    fn mask(&self) -> u64 {
        if self.window >= 64 { u64::MAX } else { (1u64 << self.window) - 1 }
    }

    /// Records one tick's flag (the oldest of the window falls out).
    pub fn push(&mut self, failure_tick: bool) {
        self.bits = ((self.bits << 1) | failure_tick as u64) & self.mask();
    }

    /// Failure ticks among the last P.
    pub fn failures(&self) -> u32 {
        self.bits.count_ones()
    }

    /// Whether at least K of the last P ticks were failure ticks.
    pub fn gated(&self) -> bool {
        self.failures() >= self.count
    }

    /// Forgets every flag (new episode).
    pub fn reset(&mut self) {
        self.bits = 0;
    }
}

/// The last `window` raw OOD sums (one per scored tick). O(1) push, O(window) sum.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Smoothing {
    ring: [u64; SMOOTHING_CAPACITY],
    next: usize,
    len: usize,
    window: usize,
}

impl Smoothing {
    /// A moving window of `window` ticks, clamped to `1..=16`.
    pub const fn new(window: usize) -> Self {
        let w = if window == 0 {
            1
        } else if window > SMOOTHING_CAPACITY {
            SMOOTHING_CAPACITY
        } else {
            window
        };
        Self { ring: [0; SMOOTHING_CAPACITY], next: 0, len: 0, window: w }
    }

    /// Adds one tick's raw sum and returns `(sum over the window, ticks in the window)`; fewer
    /// than `window` ticks right after a reset.
    pub fn push(&mut self, raw: u64) -> (u64, usize) {
        if let Some(slot) = self.ring.get_mut(self.next) {
            *slot = raw;
        }
        self.next += 1;
        if self.next >= self.window {
            self.next = 0;
        }
        self.len = (self.len + 1).min(self.window);
        (self.sum(), self.len)
    }

    fn sum(&self) -> u64 {
        // The valid entries are the first `len` slots until the ring wraps, then all `window`.
        self.ring.iter().take(self.len).fold(0u64, |s, &v| s.saturating_add(v))
    }

    /// Forgets every tick (new episode).
    pub fn reset(&mut self) {
        self.next = 0;
        self.len = 0;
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
