//! The monitor tick of `docs/DESIGN.md` ("One tick") over a validated [`Bundle`], in caller
//! memory.
//!
//! - [`Monitor::scratch_bytes`] says how much memory a bundle needs; [`Monitor::new`] carves it
//!   from a caller `&mut [u8]` (any alignment). No heap, ever.
//! - [`Monitor::step`] runs one whole tick; [`Monitor::begin`] + [`Monitor::advance`] run the same
//!   tick in bounded slices for a fast control loop, bit for bit the same verdict (every draw is a
//!   pure function of `(seed, tick, future, step, purpose)` and all network arithmetic is integer,
//!   so the order and batching of the work cannot change a result).
//! - Nothing on these paths can fail or panic: every fact they rely on was checked by
//!   [`Bundle::load`]. An input that cannot be trusted gives [`Reason::UntrustedInput`].
//!
//! ## Work units of [`Monitor::advance`]
//! One unit is one of: one future advanced one imagination step (action embedding, prior, `z`,
//! decoder, policy), one future's kNN distance to the bank, or one future through the classifier
//! (both directions of every layer over the window, and the head). The tick is
//! `N * l + N + N` units, done in that order; [`Monitor::unit_macs`] gives the multiply-adds of
//! each kind so a caller can size `max_work` for its time slice. One call does at most
//! `max_work` units (and at least one if `max_work > 0`), plus O(1) bookkeeping; a call that
//! classifies futures also runs the classifier's first forward layer over the `W - C` real pairs
//! once for one row (shared by all futures; less than half a classifier unit).
//!
//! ## Where the tick lives
//! This file holds [`Monitor`] and the tick's order; `input` the trust check and quantization,
//! `rollout` the imagined futures, `score` the OOD distance and the classifier, `gate` the
//! K-of-P gate and the OOD smoothing, `verdict` the result, `scratch` the working memory.

mod gate;
mod input;
mod rollout;
mod score;
mod scratch;
mod verdict;

pub use gate::{GATE_CAPACITY, Gate, SMOOTHING_CAPACITY, Smoothing};
pub use verdict::{Reason, Untrusted, VERDICT_BYTES, Verdict};

use input::quantize;
pub(crate) use scratch::ScratchLayout;
use scratch::{Scratch, copy, rows, rows_mut};

use crate::bundle::{Bundle, Shape, dense};
use crate::kernels::{Kernels, seed_key, weights_len};

/// Why [`Monitor::new`] refused the memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum MonitorError {
    /// The scratch slice is shorter than [`Monitor::scratch_bytes`].
    ScratchTooSmall { needed: usize, found: usize },
}

/// Where an incremental tick is.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// No tick in progress.
    Idle,
    /// The verdict is known (untrusted input, warming up, or finished), not yet returned.
    Ready(Verdict),
    /// Imagination step `step` (1-based), futures below `next` done.
    Imagine { step: usize, next: usize },
    /// OOD distances, futures below `next` done.
    Ood { next: usize },
    /// Classifier, futures below `next` done.
    Classify { next: usize },
}

/// Multiply-adds of one work unit of each kind (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct UnitMacs {
    pub imagine: u64,
    pub ood: u64,
    pub classify: u64,
}

/// The runtime monitor: a validated bundle, caller scratch, the real history, the gate and the
/// OOD smoothing.
pub struct Monitor<'a, 's> {
    pub(crate) bundle: Bundle<'a>,
    pub(crate) sh: Shape,
    pub(crate) key: [u32; 2],
    pub(crate) s: Scratch<'s>,
    /// Next history slot to write, and how many pairs the history holds. The history is a ring
    /// of `max(H, W - C, view history)` slots (`Shape::history_capacity`) in the caller's
    /// scratch (`Scratch::hist_e`, `hist_a`, and the quantized observations `hist_o`), indexed
    /// here rather than a `heapless` ring: heapless owns its storage with a capacity fixed at
    /// compile time, and this capacity and its rows' width come from the bundle at load.
    pub(crate) hist_next: usize,
    pub(crate) hist_len: usize,
    /// Index of the next accepted sample (the PRNG's tick counter).
    next_tick: u64,
    /// Index of the tick in progress.
    pub(crate) tick: u64,
    gate: Gate,
    smoothing: Smoothing,
    /// OOD threshold (alpha) on the smoothed score.
    alpha: f32,
    /// Failure-tick threshold (beta) on the fraction of futures voting failure.
    beta: f32,
    phase: Phase,
    /// This tick's sum of OOD distances (Q16) and failure votes so far.
    pub(crate) ood_acc: u64,
    pub(crate) votes: u32,
    /// Whether the scratch holds the windows of a scored tick ([`Monitor::window`]).
    scored: bool,
    /// The kernels the tick runs ([`Kernels::detect`] unless [`Monitor::set_kernels`] chose another).
    pub(crate) kernels: Kernels,
}

impl<'a, 's> Monitor<'a, 's> {
    /// Bytes of scratch memory [`Monitor::new`] needs for `bundle` (any alignment). The sum of
    /// the regions listed in the source (history `max(H, W - C, view history) (E + A + D)`; per
    /// future the condition `(H+1)E`, the decoder input `(H+1)E + Z`, the action, three
    /// temporaries of the widest layer, the policy LSTM state (3 bytes per unit), `e_{t+l}`, `C`
    /// imagined pairs and a real pair, the classifier state and features; the LSTM gate scratch;
    /// with more than one classifier layer two `W x N x 2 Hc` sequences) plus 3 bytes of
    /// alignment slack.
    pub fn scratch_bytes(bundle: &Bundle<'_>) -> usize {
        ScratchLayout::new(bundle.shape()).map(|l| l.total).unwrap_or(usize::MAX)
    }

    /// A monitor over `bundle` in `scratch` (at least [`Monitor::scratch_bytes`] bytes, any
    /// alignment; the contents are ignored), on the kernels [`Kernels::detect`] picks. O(scratch
    /// carving) plus a few CPUID reads; never allocates.
    pub fn new(bundle: &Bundle<'a>, scratch: &'s mut [u8]) -> Result<Self, MonitorError> {
        let sh = *bundle.shape();
        let layout = ScratchLayout::new(&sh);
        let needed = layout.map(|l| l.total).unwrap_or(usize::MAX);
        let Some(layout) = layout.filter(|l| scratch.len() >= l.total) else {
            return Err(MonitorError::ScratchTooSmall { needed, found: scratch.len() });
        };
        let cfg = bundle.config();
        Ok(Self {
            bundle: *bundle,
            sh,
            key: seed_key(cfg.seed),
            s: Scratch::carve(&layout, scratch),
            hist_next: 0,
            hist_len: 0,
            next_tick: 0,
            tick: 0,
            gate: Gate::new(sh.gate_count, sh.gate_window),
            smoothing: Smoothing::new(sh.smoothing),
            alpha: cfg.ood_threshold,
            beta: cfg.failure_threshold,
            phase: Phase::Idle,
            ood_acc: 0,
            votes: 0,
            scored: false,
            kernels: Kernels::detect(),
        })
    }

    /// Runs the tick's dense layers, LSTM steps and kNN on `kernels` from now on (e.g.
    /// `Kernels::Amx(grant)`; the default is [`Kernels::detect`], the fastest path this CPU has
    /// without AMX). Every choice gives the same verdicts bit for bit; only the speed differs. O(1).
    pub fn set_kernels(&mut self, kernels: Kernels) {
        self.kernels = kernels;
    }

    /// The kernels the tick runs.
    pub fn kernels(&self) -> Kernels {
        self.kernels
    }

    /// The bundle this monitor runs.
    pub fn bundle(&self) -> &Bundle<'a> {
        &self.bundle
    }

    /// Forgets the episode: history, gate, smoothing, tick counter, any tick in progress. O(1).
    pub fn reset(&mut self) {
        self.hist_next = 0;
        self.hist_len = 0;
        self.next_tick = 0;
        self.gate.reset();
        self.smoothing.reset();
        self.phase = Phase::Idle;
        self.scored = false;
    }

    /// Future `f`'s tree view of the last scored tick (the tick that returned the latest verdict
    /// with scores): its [`Shape::view_cells`] int8 cells, as `format::FailureTrees` numbers
    /// them, into `out`. False, with `out` untouched, when no tick has been scored since
    /// the last `begin` or `reset`, `f >= N`, or `out` is shorter. A host fits a tree head on
    /// these cells, so that the head it exports sees exactly what it was trained on.
    /// O(view cells).
    pub fn tree_view(&self, f: usize, out: &mut [i8]) -> bool {
        let Some(out) = out.get_mut(..self.sh.view_cells) else { return false };
        if !self.scored || f >= self.sh.futures {
            return false;
        }
        for (k, o) in out.iter_mut().enumerate() {
            *o = self.view_cell(f, k as u32) as i8;
        }
        true
    }

    /// Work units of one full tick: `N * l + 2 N`.
    pub fn tick_units(&self) -> u32 {
        (self.sh.futures * (self.sh.horizon + 2)) as u32
    }

    /// Multiply-adds of one unit of each kind, counted over the packed (padded: rows to 16, inputs
    /// to 4) weights the kernels actually multiply.
    pub fn unit_macs(&self) -> UnitMacs {
        let m = self.bundle.model();
        let macs = |d: &crate::format::ArchivedDense<'_>| {
            weights_len(d.out_dim.to_native() as usize, d.in_dim.to_native() as usize) as u64
        };
        let dy = &m.dynamics;
        let mut imagine =
            macs(&dy.action_embed) + macs(&dy.prior_head) + macs(&dy.decoder_in) + macs(&dy.decoder_out);
        imagine += dy.prior.iter().map(macs).sum::<u64>();
        imagine += dy.decoder_blocks.iter().map(|b| macs(&b.first) + macs(&b.second)).sum::<u64>();
        imagine += m.policy.lstm.iter().map(|l| macs(&l.gates)).sum::<u64>() + macs(&m.policy.head);
        let ood = weights_len(self.sh.bank, self.sh.latent) as u64;
        let c = &m.classifier;
        let lstm = c.forward.iter().chain(c.backward.iter()).map(|l| macs(&l.gates)).sum::<u64>();
        let classify = if self.sh.trees > 0 {
            // One compare (two cell reads) per split walked.
            (self.sh.trees * self.sh.tree_depth) as u64
        } else {
            lstm * self.sh.window as u64 + c.head.iter().map(macs).sum::<u64>()
        };
        UnitMacs { imagine, ood, classify }
    }

    /// One whole tick (DESIGN.md "One tick"): trust check, encode, history, `N` futures of `l`
    /// steps batched over the futures, OOD, classifier, gate, verdict. Equal bit for bit to
    /// [`Monitor::begin`] followed by [`Monitor::advance`] calls. Cost: the encoder plus
    /// [`Monitor::tick_units`] units ([`Monitor::unit_macs`]). The work is fixed by the bundle:
    /// every future, step, layer and bank vector is always computed, whatever the inputs, and for
    /// trusted inputs no loop or branch depends on their values (mode pick and top-k are fixed compare
    /// networks), so the instruction count of a tick is constant. Never panics or allocates.
    pub fn step(&mut self, observation: &[f32], action: &[f32]) -> Verdict {
        self.begin(observation, action);
        loop {
            // One call does the whole tick: the budget exceeds `tick_units`.
            if let Some(v) = self.advance(u32::MAX) {
                return v;
            }
        }
    }

    /// Starts a tick: checks the inputs, encodes the observation and pushes the pair into the
    /// history (an untrusted input changes nothing). Cost: `D + A` float conversions and the
    /// encoder for one vector. A tick in progress is abandoned (its sample stays in the history,
    /// but it scores nothing and does not enter the gate or the smoothing).
    pub fn begin(&mut self, observation: &[f32], action: &[f32]) {
        let sh = self.sh;
        let untrusted = if observation.len() != sh.obs {
            Untrusted::ObservationLength
        } else if action.len() != sh.action {
            Untrusted::ActionLength
        } else if let Err(i) = quantize(&self.bundle.model().observation, observation, self.s.obs_q) {
            Untrusted::Observation(i)
        } else if let Err(i) = quantize(&self.bundle.model().action, action, self.s.act_q) {
            Untrusted::Action(i)
        } else {
            Untrusted::None
        };
        self.scored = false;
        if untrusted != Untrusted::None {
            self.phase = Phase::Ready(Verdict::quiet(Reason::UntrustedInput, self.next_tick, untrusted));
            return;
        }
        self.tick = self.next_tick;
        self.next_tick = self.next_tick.wrapping_add(1);
        self.encode_and_push();
        let warm = self.hist_len >= sh.history && self.hist_len >= sh.window - sh.lookahead;
        self.phase = if warm {
            self.ood_acc = 0;
            self.votes = 0;
            Phase::Imagine { step: 1, next: 0 }
        } else {
            Phase::Ready(Verdict::quiet(Reason::WarmingUp, self.tick, Untrusted::None))
        };
    }

    /// Continues the tick started by [`Monitor::begin`] with at most `max_work` units (see the
    /// module docs); returns the verdict from the call that finishes it (once), `None` before
    /// and when no tick is in progress. A verdict known at `begin` (untrusted input, warming up)
    /// is returned even for `max_work = 0`. Futures are batched up to the budget. Never panics.
    pub fn advance(&mut self, max_work: u32) -> Option<Verdict> {
        let n = self.sh.futures;
        let mut budget = max_work as usize;
        loop {
            match self.phase {
                Phase::Idle => return None,
                Phase::Ready(v) => {
                    self.phase = Phase::Idle;
                    verdict::log(&v);
                    return Some(v);
                }
                _ if budget == 0 => return None,
                Phase::Imagine { step, next } => {
                    let b = budget.min(n - next);
                    self.imagine(step, next, b);
                    budget -= b;
                    self.phase = match (next + b == n, step == self.sh.horizon) {
                        (false, _) => Phase::Imagine { step, next: next + b },
                        (true, false) => Phase::Imagine { step: step + 1, next: 0 },
                        (true, true) => Phase::Ood { next: 0 },
                    };
                }
                Phase::Ood { next } => {
                    let b = budget.min(n - next);
                    self.ood(next, b);
                    budget -= b;
                    self.phase = if next + b == n {
                        Phase::Classify { next: 0 }
                    } else {
                        Phase::Ood { next: next + b }
                    };
                }
                Phase::Classify { next } => {
                    let b = budget.min(n - next);
                    self.classify(next, b);
                    budget -= b;
                    if next + b == n {
                        self.phase = Phase::Ready(self.finish());
                    } else {
                        self.phase = Phase::Classify { next: next + b };
                    }
                }
            }
        }
    }

    /// Gate, smoothing and verdict from the accumulated scores. O(smoothing window).
    fn finish(&mut self) -> Verdict {
        let n = self.sh.futures as u32;
        let (sum, count) = self.smoothing.push(self.ood_acc);
        let terms = n.saturating_mul(count as u32);
        // The decisions are made on the displayed scores, each a fixed sequence of IEEE
        // operations on exact integers (the same on every target): the verdict is self-consistent
        // and a float reference that computes `votes / N` in f32 decides identically.
        let ood_score = verdict::ood_score_f32(sum, terms);
        let failure_score = if n == 0 { 0.0 } else { self.votes as f32 / n as f32 };
        let ood = ood_score > self.alpha;
        let failure_tick = failure_score >= self.beta;
        self.gate.push(failure_tick);
        let gated = self.gate.gated();
        self.scored = true;
        let reason = match (ood, gated) {
            (true, true) => Reason::Both,
            (true, false) => Reason::Ood,
            (false, true) => Reason::Failure,
            (false, false) => Reason::None,
        };
        Verdict {
            ask_for_help: ood || gated,
            reason,
            ood_score,
            failure_score,
            ood_tick_sum: self.ood_acc,
            ood_sum: sum,
            ood_terms: terms,
            failure_votes: self.votes,
            ood,
            failure_tick,
            gate_count: self.gate.failures(),
            tick: self.tick,
            untrusted: Untrusted::None,
        }
    }

    /// `e_t = E(o_t)` into the next history slot, with `a_t` and the quantized `o_t`. Cost: the
    /// encoder for one vector.
    fn encode_and_push(&mut self) {
        let (e, a, d) = (self.sh.latent, self.sh.action, self.sh.obs);
        let layers = &self.bundle.model().encoder.layers;
        let last = layers.len().saturating_sub(1);
        let k = self.kernels;
        let s = &mut self.s;
        let mut in_a = false; // where the current activations are: obs_q, then tmp0 / tmp1
        for (i, d) in layers.iter().enumerate() {
            let p = dense(d, i < last);
            if i == 0 {
                k.dense_s8(&p, s.obs_q, 1, s.tmp0);
                in_a = true;
            } else if in_a {
                k.dense_s8(&p, s.tmp0, 1, s.tmp1);
                in_a = false;
            } else {
                k.dense_s8(&p, s.tmp1, 1, s.tmp0);
                in_a = true;
            }
        }
        let out: &[i8] = if in_a { s.tmp0 } else { s.tmp1 };
        let slot = self.hist_next;
        copy(rows_mut(s.hist_e, slot, 1, e), rows(out, 0, 1, e));
        copy(rows_mut(s.hist_a, slot, 1, a), rows(s.act_q, 0, 1, a));
        copy(rows_mut(s.hist_o, slot, 1, d), rows(s.obs_q, 0, 1, d));
        self.hist_next = if slot + 1 >= self.sh.history_capacity { 0 } else { slot + 1 };
        self.hist_len = (self.hist_len + 1).min(self.sh.history_capacity);
    }

    /// History slot of the `i`-th (oldest first) of the last `n` pairs (`n <= len`).
    pub(crate) fn hist_slot(&self, n: usize, i: usize) -> usize {
        let cap = self.sh.history_capacity;
        let j = self.hist_next + cap - n + i;
        if j >= cap { j - cap } else { j }
    }
}
