//! What one tick reports.

use crate::kernels::DISTANCE_ONE;

/// Why the verdict asks (or does not ask) for help.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum Reason {
    /// Both tests passed: no help needed.
    None = 0,
    /// The smoothed OOD score exceeds alpha.
    Ood = 1,
    /// At least K of the last P ticks were failure ticks.
    Failure = 2,
    /// Both of the above.
    Both = 3,
    /// The observation or action is NaN, infinite, outside the trusted range or of the wrong
    /// length: help is asked and no state changed.
    UntrustedInput = 4,
    /// Not enough history yet: no help asked, no scores.
    WarmingUp = 5,
}

/// Which input made a verdict [`Reason::UntrustedInput`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Untrusted {
    /// The input was trusted.
    None,
    /// The observation slice has the wrong length.
    ObservationLength,
    /// The action slice has the wrong length.
    ActionLength,
    /// Observation feature `i` is NaN, infinite or outside its trusted range.
    Observation(u16),
    /// Action dimension `i` is NaN, infinite or outside its trusted range.
    Action(u16),
}

/// With the `defmt` feature, logs a verdict as it leaves the monitor: its reason at `warn` when it
/// asks for help, at `debug` otherwise (once per tick). Without the feature, nothing.
#[inline(always)]
pub(crate) fn log(v: &Verdict) {
    #[cfg(feature = "defmt")]
    if v.ask_for_help {
        defmt::warn!("foresight: tick {=u64} asks for help: {}", v.tick, v.reason);
    } else {
        defmt::debug!("foresight: tick {=u64}: {}", v.tick, v.reason);
    }
    #[cfg(not(feature = "defmt"))]
    let _ = v;
}

/// The verdict of one tick. The scores are computed exactly in fixed point (`ood_sum`,
/// `failure_votes`); the `f32` scores are one fixed sequence of IEEE operations on them (the same
/// bits on every target), and the decisions are `ood_score > alpha`, `failure_score >= beta`.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Verdict {
    /// `ood || gated`, or an untrusted input.
    pub ask_for_help: bool,
    pub reason: Reason,
    /// Smoothed OOD score `ood_sum / ood_terms / 2^16` (mean of `2 - 2 cos` over the k nearest
    /// bank vectors, the futures and the smoothing window).
    pub ood_score: f32,
    /// Fraction of futures the classifier calls failure, `failure_votes / N`.
    pub failure_score: f32,
    /// This tick's raw OOD sum: `sum over futures of d_f`, Q16.
    pub ood_tick_sum: u64,
    /// The smoothed numerator: sum of the raw sums of the last `ood_smoothing` scored ticks.
    pub ood_sum: u64,
    /// The smoothed denominator: `N * scored ticks in the window`.
    pub ood_terms: u32,
    /// Futures whose classifier argmax is class 1 (failure).
    pub failure_votes: u32,
    /// `ood_score > alpha`.
    pub ood: bool,
    /// `failure_score >= beta`.
    pub failure_tick: bool,
    /// Failure ticks among the last P (after this tick).
    pub gate_count: u32,
    /// Index of this tick among accepted samples since the last reset (the PRNG counter). An
    /// untrusted sample reports the index the next accepted sample will get.
    pub tick: u64,
    /// Which input was untrusted (only with [`Reason::UntrustedInput`]).
    pub untrusted: Untrusted,
}

/// Bytes of [`Verdict::to_bytes`].
pub const VERDICT_BYTES: usize = 56;

impl Verdict {
    pub(crate) const fn quiet(reason: Reason, tick: u64, untrusted: Untrusted) -> Self {
        Self {
            ask_for_help: matches!(reason, Reason::UntrustedInput),
            reason,
            ood_score: 0.0,
            failure_score: 0.0,
            ood_tick_sum: 0,
            ood_sum: 0,
            ood_terms: 0,
            failure_votes: 0,
            ood: false,
            failure_tick: false,
            gate_count: 0,
            tick,
            untrusted,
        }
    }

    /// A canonical little-endian encoding of every field (for determinism checks and logs).
    pub fn to_bytes(&self) -> [u8; VERDICT_BYTES] {
        let mut b = [0u8; VERDICT_BYTES];
        let (kind, idx) = match self.untrusted {
            Untrusted::None => (0u8, 0u16),
            Untrusted::ObservationLength => (1, 0),
            Untrusted::ActionLength => (2, 0),
            Untrusted::Observation(i) => (3, i),
            Untrusted::Action(i) => (4, i),
        };
        let flags = self.ask_for_help as u8 | (self.ood as u8) << 1 | (self.failure_tick as u8) << 2;
        let parts: [&[u8]; 12] = [
            &[flags, self.reason as u8, kind, 0],
            &idx.to_le_bytes(),
            &[0, 0],
            &self.ood_score.to_bits().to_le_bytes(),
            &self.failure_score.to_bits().to_le_bytes(),
            &self.ood_tick_sum.to_le_bytes(),
            &self.ood_sum.to_le_bytes(),
            &self.ood_terms.to_le_bytes(),
            &self.failure_votes.to_le_bytes(),
            &self.gate_count.to_le_bytes(),
            &[0; 4],
            &self.tick.to_le_bytes(),
        ];
        let mut at = 0;
        for p in parts {
            if let Some(dst) = b.get_mut(at..at + p.len()) {
                dst.copy_from_slice(p);
            }
            at += p.len();
        }
        b
    }
}

/// The smoothed OOD score as an `f32`: `sum / (terms * 2^16)` as one f64 division (both operands
/// exact in f64), rounded to f32.
pub(crate) fn ood_score_f32(sum: u64, terms: u32) -> f32 {
    if terms == 0 {
        return 0.0;
    }
    (sum as f64 / (terms as f64 * DISTANCE_ONE as f64)) as f32
}
