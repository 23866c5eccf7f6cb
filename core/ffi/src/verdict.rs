//! The verdict in its C form ([`FsVerdict`] with [`FsReason`] and [`FsUntrusted`]), converted
//! from the core's, and the verdict of a refused call.
//!
//! The C enums repeat the core's variants and docs on purpose: they are the ABI that compiled C++
//! controllers rely on, so their values are pinned here, and the conversions below are exhaustive
//! matches, so a variant added to the core fails to compile until it has a C value of its own.

use foresight_core::monitor::{Reason, Untrusted, Verdict};

use crate::status::FsStatus;

/// Why a verdict does (or does not) ask for help (`foresight_core::Reason`).
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FsReason {
    /// Both tests passed.
    None = 0,
    /// The smoothed OOD score exceeds alpha.
    Ood = 1,
    /// At least K of the last P ticks were failure ticks.
    Failure = 2,
    /// Both of the above.
    Both = 3,
    /// The input could not be trusted (see `untrusted`): help asked, no state changed.
    UntrustedInput = 4,
    /// Not enough history yet: no help asked, no scores.
    WarmingUp = 5,
}

/// Which input made a verdict `FS_REASON_UNTRUSTED_INPUT`.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FsUntrusted {
    /// The input was trusted.
    None = 0,
    /// The observation has the wrong length (or its pointer was null or misaligned).
    ObservationLength = 1,
    /// The action has the wrong length.
    ActionLength = 2,
    /// Observation feature `untrusted_index` is NaN, infinite or outside its trusted range.
    Observation = 3,
    /// Action dimension `untrusted_index` is NaN, infinite or outside its trusted range.
    Action = 4,
    /// The call was rejected before the monitor saw it (null or misaligned pointer, bad monitor).
    InvalidCall = 5,
}

/// The verdict of one monitor tick (`foresight_core::Verdict`).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FsVerdict {
    /// `ood || gated`, or an untrusted input.
    pub ask_for_help: bool,
    /// The smoothed OOD score exceeds alpha.
    pub ood: bool,
    /// This tick's failure score reached beta.
    pub failure_tick: bool,
    pub reason: FsReason,
    pub untrusted: FsUntrusted,
    /// The feature or dimension that was untrusted (with `FS_UNTRUSTED_OBSERVATION` / `_ACTION`).
    pub untrusted_index: u16,
    /// Smoothed OOD score (mean of `2 - 2 cos` over the k nearest bank vectors, futures, window).
    pub ood_score: f32,
    /// Fraction of futures the classifier calls failure.
    pub failure_score: f32,
    /// Futures whose classifier argmax is failure.
    pub failure_votes: u32,
    /// Failure ticks among the last P.
    pub gate_count: u32,
    /// Smoothed OOD denominator (`N` x scored ticks in the window).
    pub ood_terms: u32,
    /// This tick's raw OOD sum (Q16).
    pub ood_tick_sum: u64,
    /// Smoothed OOD numerator (Q16).
    pub ood_sum: u64,
    /// Index of this tick among accepted samples since the last reset.
    pub tick: u64,
}

/// The status a verdict's wrong-length input maps to.
pub(crate) fn length_status(v: &Verdict) -> FsStatus {
    match v.untrusted {
        Untrusted::ObservationLength => FsStatus::ObservationLength,
        Untrusted::ActionLength => FsStatus::ActionLength,
        _ => FsStatus::Ok,
    }
}

/// The C form of a core verdict.
pub(crate) fn verdict(v: &Verdict) -> FsVerdict {
    let reason = match v.reason {
        Reason::None => FsReason::None,
        Reason::Ood => FsReason::Ood,
        Reason::Failure => FsReason::Failure,
        Reason::Both => FsReason::Both,
        Reason::UntrustedInput => FsReason::UntrustedInput,
        Reason::WarmingUp => FsReason::WarmingUp,
    };
    let (untrusted, untrusted_index) = match v.untrusted {
        Untrusted::None => (FsUntrusted::None, 0),
        Untrusted::ObservationLength => (FsUntrusted::ObservationLength, 0),
        Untrusted::ActionLength => (FsUntrusted::ActionLength, 0),
        Untrusted::Observation(i) => (FsUntrusted::Observation, i),
        Untrusted::Action(i) => (FsUntrusted::Action, i),
    };
    FsVerdict {
        ask_for_help: v.ask_for_help,
        ood: v.ood,
        failure_tick: v.failure_tick,
        reason,
        untrusted,
        untrusted_index,
        ood_score: v.ood_score,
        failure_score: v.failure_score,
        failure_votes: v.failure_votes,
        gate_count: v.gate_count,
        ood_terms: v.ood_terms,
        ood_tick_sum: v.ood_tick_sum,
        ood_sum: v.ood_sum,
        tick: v.tick,
    }
}

/// The verdict of a call rejected before the monitor saw it: ask for help.
pub(crate) fn refused(_: FsStatus) -> FsVerdict {
    FsVerdict {
        ask_for_help: true,
        ood: false,
        failure_tick: false,
        reason: FsReason::UntrustedInput,
        untrusted: FsUntrusted::InvalidCall,
        untrusted_index: 0,
        ood_score: 0.0,
        failure_score: 0.0,
        failure_votes: 0,
        gate_count: 0,
        ood_terms: 0,
        ood_tick_sum: 0,
        ood_sum: 0,
        tick: 0,
    }
}
