//! The float (f32) reference monitor: the whole tick of `docs/DESIGN.md` over a [`FloatModel`].
//!
//! Same structure as the core's tick and exactly the same random draws (the draws come from
//! [`crate::draws`], which uses the core's PRNG, counter layout, purposes and gaussian table), so
//! that the difference between this monitor and the int8 core is quantization error alone, plus
//! the few mode picks whose uniform falls between the float and the int8 cumulative weights.
//!
//! Cost: the `N` futures of a tick advance together, so every layer is one f32 matrix product
//! over the batch of futures (`matrixmultiply`'s sgemm); element-wise steps are plain loops. It
//! is a reference and a host-side tool, not the product, but it is fast enough to shadow whole
//! episodes.

use std::collections::{BTreeMap, VecDeque};

use foresight_core::config::MonitorConfig;

use crate::draws::{self, POLICY_MODE, PRIOR_MODE};
use crate::float_model::{FloatModel, LayerNorm, Linear, LstmLayer};

/// Trusted input ranges (inclusive): a component outside them makes the tick untrusted.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrustedRanges {
    pub obs_lo: Vec<f32>,
    pub obs_hi: Vec<f32>,
    pub act_lo: Vec<f32>,
    pub act_hi: Vec<f32>,
}

impl TrustedRanges {
    /// Whether every component is finite and inside its range.
    pub fn admits(&self, obs: &[f32], act: &[f32]) -> bool {
        let inside = |x: &[f32], lo: &[f32], hi: &[f32]| {
            x.len() == lo.len()
                && x.iter().zip(lo).zip(hi).all(|((v, l), h)| v.is_finite() && *v >= *l && *v <= *h)
        };
        inside(obs, &self.obs_lo, &self.obs_hi) && inside(act, &self.act_lo, &self.act_hi)
    }
}

/// What the float monitor needs besides the model.
#[derive(Clone, Debug)]
pub struct FloatMonitorConfig {
    /// Hyperparameters (the bundle header's values).
    pub monitor: MonitorConfig,
    /// Demo bank, `[bank_size x latent_dim]` row-major; normalised to unit length by `new`.
    pub bank: Vec<f32>,
    /// Trusted input ranges; `None` trusts every finite input.
    pub trusted: Option<TrustedRanges>,
}

/// Why a tick has no scores, or that it has them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum FloatStatus {
    /// Not enough history yet (no help asked, no scores).
    WarmingUp,
    /// An input component was non-finite or outside the trusted range (help asked, no state change).
    UntrustedInput,
    /// Both tests ran.
    Scored,
}

/// One tick's verdict of the float monitor.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FloatVerdict {
    pub status: FloatStatus,
    pub ask_for_help: bool,
    /// Smoothed OOD score (moving average of the raw scores).
    pub ood_score: f32,
    /// This tick's raw OOD score (mean over futures of the kNN distance).
    pub ood_raw: f32,
    /// Fraction of futures classified as failure.
    pub failure_score: f32,
    /// `ood_score > alpha`.
    pub ood: bool,
    /// `failure_score >= beta`.
    pub failure_tick: bool,
    /// Gate: at least K failure ticks among the last P.
    pub gated: bool,
    /// Failure ticks among the last P.
    pub gate_count: u16,
}

impl FloatVerdict {
    fn unscored(status: FloatStatus, gate_count: u16) -> Self {
        Self {
            status,
            ask_for_help: status == FloatStatus::UntrustedInput,
            ood_score: 0.0,
            ood_raw: 0.0,
            failure_score: 0.0,
            ood: false,
            failure_tick: false,
            gated: false,
            gate_count,
        }
    }
}

/// One traced tensor: every application of a layer during the traced ticks, concatenated.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TraceEntry {
    pub in_width: usize,
    pub out_width: usize,
    /// `[applications x in_width]`.
    pub input: Vec<f32>,
    /// `[applications x out_width]`.
    pub output: Vec<f32>,
}

impl TraceEntry {
    pub fn applications(&self) -> usize {
        self.output.len().checked_div(self.out_width).unwrap_or(0)
    }
}

/// Receives every layer application of the float monitor (tracing, calibration statistics).
pub trait Recorder {
    /// Whether `record` wants calls (names are formatted only if so).
    fn enabled(&self) -> bool {
        true
    }
    /// One application of the layer `name`: its input (may be empty) and output.
    fn record(&mut self, name: &str, input: &[f32], output: &[f32]);
}

/// Records nothing.
pub struct NoRecord;

impl Recorder for NoRecord {
    fn enabled(&self) -> bool {
        false
    }
    fn record(&mut self, _: &str, _: &[f32], _: &[f32]) {}
}

/// Per-layer intermediate values, by layer name (`encoder.0`, `dynamics.prior_head`, ...).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trace {
    pub layers: BTreeMap<String, TraceEntry>,
}

impl Recorder for Trace {
    fn record(&mut self, name: &str, input: &[f32], output: &[f32]) {
        let e = self.layers.entry(name.to_string()).or_default();
        e.in_width = input.len();
        e.out_width = output.len();
        e.input.extend_from_slice(input);
        e.output.extend_from_slice(output);
    }
}

// ------------------------------------------------------------------------------------------------
// Float layers.

fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `ln(1 + e^x)` without overflow.
pub fn softplus(x: f32) -> f32 {
    if x > 20.0 { x } else { x.exp().ln_1p() }
}

/// Dot product with eight partial sums (vectorises; the order differs from a plain sum by f32
/// rounding only).
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    (acc[0] + acc[4]) + (acc[1] + acc[5]) + (acc[2] + acc[6]) + (acc[3] + acc[7]) + tail
}

/// `y = x W^T + b` for `rows` inputs (`x` is `rows x in_dim` row-major; `y` `rows x out_dim`).
///
/// One sgemm from `matrixmultiply` (the crate nalgebra's own products use): the reference must
/// be fast enough to shadow whole episodes, and a batched product is what makes it so.
fn linear_rows(l: &Linear, x: &[f32], rows: usize) -> Vec<f32> {
    let mut y: Vec<f32> = Vec::with_capacity(rows * l.out_dim);
    for _ in 0..rows {
        y.extend_from_slice(&l.bias);
    }
    accumulate(x, rows, l.in_dim, &l.weight, l.out_dim, &mut y);
    y
}

/// `y += x W^T` with `x` `rows x k`, `W` `n x k`, `y` `rows x n`, all row-major.
fn accumulate(x: &[f32], rows: usize, k: usize, w: &[f32], n: usize, y: &mut [f32]) {
    assert!(x.len() == rows * k && w.len() == n * k && y.len() == rows * n, "matrix shapes");
    if rows == 0 || k == 0 || n == 0 {
        return;
    }
    // SAFETY: the assertion above makes every strided access of the three operands (row-major
    // `x`, `W` read transposed, row-major `y`) fall inside its slice.
    unsafe {
        matrixmultiply::sgemm(
            rows,
            k,
            n,
            1.0,
            x.as_ptr(),
            k as isize,
            1,
            w.as_ptr(),
            1,
            k as isize,
            1.0,
            y.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// Hands every row of a batched layer application to `rec`.
fn record_rows(rec: &mut dyn Recorder, name: &str, x: &[f32], y: &[f32], rows: usize) {
    if !rec.enabled() || rows == 0 {
        return;
    }
    let (iw, ow) = (x.len() / rows, y.len() / rows);
    for r in 0..rows {
        rec.record(name, &x[r * iw..(r + 1) * iw], &y[r * ow..(r + 1) * ow]);
    }
}

/// Row-wise concatenation `[a_r | b_r]` of two batches of `rows` rows.
fn concat_rows(a: &[f32], b: &[f32], rows: usize) -> Vec<f32> {
    let (aw, bw) = (a.len() / rows.max(1), b.len() / rows.max(1));
    let mut out = Vec::with_capacity(a.len() + b.len());
    for r in 0..rows {
        out.extend_from_slice(&a[r * aw..(r + 1) * aw]);
        out.extend_from_slice(&b[r * bw..(r + 1) * bw]);
    }
    out
}

fn layer_norm(n: &LayerNorm, x: &mut [f32]) {
    let d = x.len() as f32;
    let mean = x.iter().sum::<f32>() / d;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d;
    let inv = 1.0 / (var + n.eps).sqrt();
    for (i, v) in x.iter_mut().enumerate() {
        *v = (*v - mean) * inv * n.gamma[i] + n.beta[i];
    }
}

/// The states of one LSTM layer for a batch of rows (`rows x hidden` each).
#[derive(Clone, Debug)]
struct LstmRows {
    h: Vec<f32>,
    c: Vec<f32>,
}

impl LstmRows {
    fn zero(rows: usize, hidden: usize) -> Self {
        Self { h: vec![0.0; rows * hidden], c: vec![0.0; rows * hidden] }
    }
}

/// The element-wise LSTM cell of one row: gate pre-activations `[i, f, g, o]` (`4H`) update `h`
/// and `c` (`H` each) in place.
pub fn lstm_cells(gates: &[f32], h: &mut [f32], c: &mut [f32]) {
    let hs = h.len();
    for j in 0..hs {
        let i = sigmoid(gates[j]);
        let f = sigmoid(gates[hs + j]);
        let g = gates[2 * hs + j].tanh();
        let o = sigmoid(gates[3 * hs + j]);
        c[j] = f * c[j] + i * g;
        h[j] = o * c[j].tanh();
    }
}

/// One LSTM step for `rows` inputs; returns the gate pre-activations (`[i, f, g, o]` per row,
/// for tracing) and records them with their input `[x, h]` and the new `h` when `rec` wants.
fn lstm_rows(l: &LstmLayer, x: &[f32], rows: usize, s: &mut LstmRows, name: &str, rec: &mut dyn Recorder) {
    let hs = l.hidden;
    let mut gates: Vec<f32> = Vec::with_capacity(rows * 4 * hs);
    let bias: Vec<f32> = l.b_ih.iter().zip(&l.b_hh).map(|(a, b)| a + b).collect();
    for _ in 0..rows {
        gates.extend_from_slice(&bias);
    }
    accumulate(x, rows, l.in_dim, &l.w_ih, 4 * hs, &mut gates);
    accumulate(&s.h, rows, hs, &l.w_hh, 4 * hs, &mut gates);
    let xin = if rec.enabled() { concat_rows(x, &s.h, rows) } else { Vec::new() };
    for (g, (h, c)) in gates.chunks_exact(4 * hs).zip(s.h.chunks_exact_mut(hs).zip(s.c.chunks_exact_mut(hs)))
    {
        lstm_cells(g, h, c);
    }
    if rec.enabled() {
        record_rows(rec, &format!("{name}.gates"), &xin, &gates, rows);
        for r in 0..rows {
            rec.record(&format!("{name}.h"), &[], &s.h[r * hs..(r + 1) * hs]);
        }
    }
}

/// Index of the first largest value.
pub fn argmax(x: &[f32]) -> usize {
    let mut best = 0;
    for (i, v) in x.iter().enumerate() {
        if *v > x[best] {
            best = i;
        }
    }
    best
}

/// Unit-length copy (a zero vector stays zero).
pub fn l2_normalised(x: &[f32]) -> Vec<f32> {
    let n = x.iter().map(|v| v * v).sum::<f32>().sqrt();
    if n > 0.0 { x.iter().map(|v| v / n).collect() } else { x.to_vec() }
}

/// The model's networks as float functions over batches of rows (`rows x width` row-major),
/// with optional tracing (one record per row).
pub struct FloatNets<'m> {
    pub model: &'m FloatModel,
}

impl<'m> FloatNets<'m> {
    /// `e = E((o - mean) / std)` for one observation.
    pub fn encode(&self, obs: &[f32], rec: &mut dyn Recorder) -> Vec<f32> {
        let n = &self.model.obs_norm;
        let mut x: Vec<f32> = obs.iter().zip(&n.mean).zip(&n.std).map(|((o, m), s)| (o - m) / s).collect();
        let layers = &self.model.encoder.layers;
        for (i, l) in layers.iter().enumerate() {
            let mut y = linear_rows(l, &x, 1);
            if i + 1 < layers.len() {
                relu(&mut y);
            }
            record_rows(rec, &format!("encoder.{i}"), &x, &y, 1);
            x = y;
        }
        x
    }

    pub fn action_embed(&self, a: &[f32], rows: usize, rec: &mut dyn Recorder) -> Vec<f32> {
        let y = linear_rows(&self.model.dynamics.action_embed, a, rows);
        record_rows(rec, "dynamics.action_embed", a, &y, rows);
        y
    }

    /// The prior head's raw output `[logits (M) | means (M Z) | std_raw (M Z)]` per row.
    pub fn prior(&self, cond: &[f32], rows: usize, rec: &mut dyn Recorder) -> Vec<f32> {
        let dy = &self.model.dynamics;
        let mut x = cond.to_vec();
        for (i, l) in dy.prior.iter().enumerate() {
            let mut y = linear_rows(l, &x, rows);
            relu(&mut y);
            record_rows(rec, &format!("dynamics.prior.{i}"), &x, &y, rows);
            x = y;
        }
        let y = linear_rows(&dy.prior_head, &x, rows);
        record_rows(rec, "dynamics.prior_head", &x, &y, rows);
        y
    }

    /// The next latents from `[cond, z]` rows.
    pub fn decode(&self, cond_z: &[f32], rows: usize, rec: &mut dyn Recorder) -> Vec<f32> {
        let dy = &self.model.dynamics;
        let mut x = linear_rows(&dy.decoder_in, cond_z, rows);
        record_rows(rec, "dynamics.decoder_in", cond_z, &x, rows);
        for (i, b) in dy.decoder_blocks.iter().enumerate() {
            let mut r = linear_rows(&b.first, &x, rows);
            relu(&mut r);
            record_rows(rec, &format!("dynamics.decoder_blocks.{i}.first"), &x, &r, rows);
            let mut r2 = linear_rows(&b.second, &r, rows);
            relu(&mut r2);
            record_rows(rec, &format!("dynamics.decoder_blocks.{i}.second"), &r, &r2, rows);
            let mut y: Vec<f32> = x.iter().zip(&r2).map(|(a, b)| a + b).collect();
            let sum = if rec.enabled() { y.clone() } else { Vec::new() };
            for row in y.chunks_exact_mut(b.norm.gamma.len().max(1)) {
                layer_norm(&b.norm, row);
            }
            record_rows(rec, &format!("dynamics.decoder_blocks.{i}.norm"), &sum, &y, rows);
            x = y;
        }
        let y = linear_rows(&dy.decoder_out, &x, rows);
        record_rows(rec, "dynamics.decoder_out", &x, &y, rows);
        y
    }

    /// One policy step on latent rows; returns the head's raw output `[means | scales_raw |
    /// logits]` per row.
    fn policy_step(
        &self,
        e: &[f32],
        rows: usize,
        state: &mut [LstmRows],
        rec: &mut dyn Recorder,
    ) -> Vec<f32> {
        let p = &self.model.policy;
        let mut x = e.to_vec();
        for (i, (l, s)) in p.lstm.iter().zip(state.iter_mut()).enumerate() {
            lstm_rows(l, &x, rows, s, &format!("policy.lstm.{i}"), rec);
            x = s.h.clone();
        }
        let y = linear_rows(&p.head, &x, rows);
        record_rows(rec, "policy.head", &x, &y, rows);
        y
    }

    /// Classifier logits for `rows` windows; `steps[j]` is the `rows x (E + A)` batch of pair `j`
    /// of every window (`W` of them).
    pub fn classify(&self, steps: &[Vec<f32>], rows: usize, rec: &mut dyn Recorder) -> Vec<f32> {
        let c = &self.model.classifier;
        let w = steps.len();
        let mut xs: Vec<Vec<f32>> = steps.to_vec();
        for (li, (fl, bl)) in c.forward.iter().zip(&c.backward).enumerate() {
            let mut fwd = vec![Vec::new(); w];
            let mut s = LstmRows::zero(rows, fl.hidden);
            for j in 0..w {
                lstm_rows(fl, &xs[j], rows, &mut s, &format!("classifier.forward.{li}"), rec);
                fwd[j] = s.h.clone();
            }
            let mut bwd = vec![Vec::new(); w];
            let mut s = LstmRows::zero(rows, bl.hidden);
            for j in (0..w).rev() {
                lstm_rows(bl, &xs[j], rows, &mut s, &format!("classifier.backward.{li}"), rec);
                bwd[j] = s.h.clone();
            }
            xs = (0..w).map(|j| concat_rows(&fwd[j], &bwd[j], rows)).collect();
        }
        // Feature: [fwd_out_{W-1}, bwd_out_0] of the last layer.
        let hf = c.forward.last().map_or(0, |l| l.hidden);
        let hb = c.backward.last().map_or(0, |l| l.hidden);
        let (last, first) = (&xs[w - 1], &xs[0]);
        let width = hf + hb;
        let mut x = Vec::with_capacity(rows * width);
        for r in 0..rows {
            x.extend_from_slice(&last[r * width..r * width + hf]);
            x.extend_from_slice(&first[r * width + hf..(r + 1) * width]);
        }
        for (i, l) in c.head.iter().enumerate() {
            let mut y = linear_rows(l, &x, rows);
            if i + 1 < c.head.len() {
                relu(&mut y);
            }
            record_rows(rec, &format!("classifier.head.{i}"), &x, &y, rows);
            x = y;
        }
        x
    }
}

// ------------------------------------------------------------------------------------------------
// The monitor.

/// The float reference monitor, stepped tick by tick like the core's `Monitor`.
pub struct FloatMonitor<'m> {
    nets: FloatNets<'m>,
    config: MonitorConfig,
    /// Unit-length bank rows.
    bank: Vec<f32>,
    trusted: Option<TrustedRanges>,
    /// Real `(e, a)` pairs, oldest first, capacity `max(H, W)`.
    history: VecDeque<(Vec<f32>, Vec<f32>)>,
    ood_window: VecDeque<f32>,
    gate: VecDeque<bool>,
    /// Ticks taken into the history so far (the PRNG's tick counter).
    tick: u64,
}

impl<'m> FloatMonitor<'m> {
    pub fn new(model: &'m FloatModel, config: FloatMonitorConfig) -> Self {
        let e = model.latent_dim;
        let bank = config.bank.chunks(e.max(1)).flat_map(l2_normalised).collect();
        Self {
            nets: FloatNets { model },
            config: config.monitor,
            bank,
            trusted: config.trusted,
            history: VecDeque::new(),
            ood_window: VecDeque::new(),
            gate: VecDeque::new(),
            tick: 0,
        }
    }

    pub fn model(&self) -> &'m FloatModel {
        self.nets.model
    }

    pub fn nets(&self) -> &FloatNets<'m> {
        &self.nets
    }

    /// Forget the history, the OOD smoothing window and the gate (a new episode).
    pub fn reset(&mut self) {
        self.history.clear();
        self.ood_window.clear();
        self.gate.clear();
        self.tick = 0;
    }

    fn gate_count(&self) -> u16 {
        self.gate.iter().filter(|f| **f).count() as u16
    }

    /// One tick.
    pub fn step(&mut self, obs: &[f32], act: &[f32]) -> FloatVerdict {
        self.step_recorded(obs, act, &mut NoRecord)
    }

    /// Takes `(obs, act)` into the history like a tick but imagines nothing (calibration runs
    /// the expensive part only on some ticks). Returns whether the input was trusted.
    pub fn push_only(&mut self, obs: &[f32], act: &[f32], rec: &mut dyn Recorder) -> bool {
        if !self.admits(obs, act) {
            return false;
        }
        self.tick += 1;
        let e_t = self.nets.encode(obs, rec);
        let cap = self.nets.model.dynamics.history.max(self.nets.model.classifier.window);
        if self.history.len() == cap {
            self.history.pop_front();
        }
        self.history.push_back((e_t, act.to_vec()));
        true
    }

    fn admits(&self, obs: &[f32], act: &[f32]) -> bool {
        let m = self.nets.model;
        obs.len() == m.obs_dim()
            && act.len() == m.action_dim
            && obs.iter().chain(act).all(|v| v.is_finite())
            && self.trusted.as_ref().is_none_or(|r| r.admits(obs, act))
    }

    /// One tick, handing every layer application to `rec` (a [`Trace`], calibration statistics).
    pub fn step_recorded(&mut self, obs: &[f32], act: &[f32], rec: &mut dyn Recorder) -> FloatVerdict {
        let m = self.nets.model;
        if !self.admits(obs, act) {
            return FloatVerdict::unscored(FloatStatus::UntrustedInput, self.gate_count());
        }
        let h = m.dynamics.history;
        let w = m.classifier.window;
        let la = usize::from(self.config.classifier_lookahead);
        let tick = self.tick;
        self.tick += 1;

        let e_t = self.nets.encode(obs, rec);
        if self.history.len() == h.max(w) {
            self.history.pop_front();
        }
        self.history.push_back((e_t, act.to_vec()));
        if self.history.len() < h || self.history.len() < w - la {
            return FloatVerdict::unscored(FloatStatus::WarmingUp, self.gate_count());
        }

        let n = usize::from(self.config.futures);
        let (last, imagined) = self.imagine(tick, n, act, rec);
        let ood_sum: f64 = self.knn_distances(&last, n).iter().map(|&d| f64::from(d)).sum();
        let logits = self.classify_futures(&imagined, n, rec);
        let classes = logits.len() / n.max(1);
        let failures = logits.chunks_exact(classes.max(1)).filter(|l| argmax(l) == 1).count();
        let ood_raw = (ood_sum / n as f64) as f32;
        let s = usize::from(self.config.ood_smoothing);
        if self.ood_window.len() == s {
            self.ood_window.pop_front();
        }
        self.ood_window.push_back(ood_raw);
        let ood_score = self.ood_window.iter().sum::<f32>() / self.ood_window.len() as f32;
        let failure_score = failures as f32 / n as f32;
        let ood = ood_score > self.config.ood_threshold;
        let failure_tick = failure_score >= self.config.failure_threshold;
        if self.gate.len() == usize::from(self.config.gate_window) {
            self.gate.pop_front();
        }
        self.gate.push_back(failure_tick);
        let gate_count = self.gate_count();
        let gated = gate_count >= self.config.gate_count;
        FloatVerdict {
            status: FloatStatus::Scored,
            ask_for_help: ood || gated,
            ood_score,
            ood_raw,
            failure_score,
            ood,
            failure_tick,
            gated,
            gate_count,
        }
    }

    /// The `n` imagined futures of a tick, advanced together: their last latents `e_{t+l}`
    /// (`n x E`) and, per imagination step up to the look-ahead, the `n x E` latents and `n x A`
    /// actions.
    fn imagine(
        &self,
        tick: u64,
        n: usize,
        a_t: &[f32],
        rec: &mut dyn Recorder,
    ) -> (Vec<f32>, Vec<(Vec<f32>, Vec<f32>)>) {
        let m = self.nets.model;
        let (e, hist) = (m.latent_dim, m.dynamics.history);
        let (z_dim, modes) = (m.dynamics.z_dim, m.dynamics.prior_modes);
        let (a_dim, p_modes) = (m.action_dim, m.policy.modes);
        let l = usize::from(self.config.horizon);
        let la = usize::from(self.config.classifier_lookahead);
        let seed = self.config.seed;
        let real: Vec<f32> = self
            .history
            .iter()
            .skip(self.history.len() - hist)
            .flat_map(|(e, _)| e.iter().copied())
            .collect();
        let hw = hist * e;
        let mut window: Vec<f32> = (0..n).flat_map(|_| real.iter().copied()).collect();
        let mut a_cond: Vec<f32> = (0..n).flat_map(|_| a_t.iter().copied()).collect();
        let mut pstate: Vec<LstmRows> = m.policy.lstm.iter().map(|l| LstmRows::zero(n, l.hidden)).collect();
        let mut imagined = Vec::with_capacity(la);
        for k in 1..=l {
            let emb = self.nets.action_embed(&a_cond, n, rec);
            let cond = concat_rows(&window, &emb, n);
            let head = self.nets.prior(&cond, n, rec);
            let hw_out = head.len() / n.max(1);
            let mut z = Vec::with_capacity(n * z_dim);
            for f in 0..n {
                let head = &head[f * hw_out..(f + 1) * hw_out];
                let logits = &head[..modes];
                let f32_ = f as u32;
                let mode = draws::pick_mode(logits, draws::draw(seed, tick, f32_, k as u32, PRIOR_MODE, 0));
                let mean = &head[modes + mode * z_dim..modes + (mode + 1) * z_dim];
                let std_raw = &head[modes + modes * z_dim + mode * z_dim..][..z_dim];
                let eps = draws::gaussians(seed, tick, f32_, k as u32, z_dim);
                z.extend((0..z_dim).map(|i| mean[i] + (softplus(std_raw[i]) + 1e-4) * eps[i]));
            }
            record_rows(rec, "dynamics.z", &[], &z, n);
            let e_next = self.nets.decode(&concat_rows(&cond, &z, n), n, rec);
            for (win, new) in window.chunks_exact_mut(hw).zip(e_next.chunks_exact(e)) {
                win.copy_within(e.., 0);
                win[hw - e..].copy_from_slice(new);
            }
            // The policy's action at k = l matters only if the classifier window reaches it.
            if k < l || la == l {
                let head = self.nets.policy_step(&e_next, n, &mut pstate, rec);
                let hw_p = head.len() / n.max(1);
                for f in 0..n {
                    let head = &head[f * hw_p..(f + 1) * hw_p];
                    let logits = &head[2 * p_modes * a_dim..];
                    let pm =
                        draws::pick_mode(logits, draws::draw(seed, tick, f as u32, k as u32, POLICY_MODE, 0));
                    let mean = &head[pm * a_dim..(pm + 1) * a_dim];
                    for (o, v) in a_cond[f * a_dim..(f + 1) * a_dim].iter_mut().zip(mean) {
                        *o = v.tanh();
                    }
                }
                record_rows(rec, "policy.action", &[], &a_cond, n);
            }
            if k <= la {
                imagined.push((e_next, a_cond.clone()));
            }
        }
        let last = window.chunks_exact(hw).flat_map(|w| w[hw - e..].iter().copied()).collect();
        (last, imagined)
    }

    /// Per latent row: the mean of `2 - 2 cos` over the `k` nearest bank vectors.
    fn knn_distances(&self, latents: &[f32], n: usize) -> Vec<f32> {
        let e = self.nets.model.latent_dim;
        let count = self.bank.len() / e.max(1);
        if count == 0 {
            return vec![2.0; n]; // no bank: cosine 0 to everything, as the core's zero query
        }
        let q: Vec<f32> = latents.chunks_exact(e).flat_map(l2_normalised).collect();
        let mut cos = vec![0.0f32; n * count];
        accumulate(&q, n, e, &self.bank, count, &mut cos);
        let k = usize::from(self.config.knn_k).min(count).max(1);
        cos.chunks_exact_mut(count)
            .map(|row| {
                row.iter_mut().for_each(|c| *c = 2.0 - 2.0 * *c);
                row.select_nth_unstable_by(k - 1, f32::total_cmp);
                row[..k].iter().sum::<f32>() / k as f32
            })
            .collect()
    }

    /// Classifier logits of every future: its window is the last `W - C` real pairs followed by
    /// its `C` imagined pairs.
    fn classify_futures(
        &self,
        imagined: &[(Vec<f32>, Vec<f32>)],
        n: usize,
        rec: &mut dyn Recorder,
    ) -> Vec<f32> {
        let w = self.nets.model.classifier.window;
        let real = w - imagined.len();
        let mut steps: Vec<Vec<f32>> = Vec::with_capacity(w);
        for (e, a) in self.history.iter().skip(self.history.len() - real) {
            let pair: Vec<f32> = e.iter().chain(a).copied().collect();
            steps.push((0..n).flat_map(|_| pair.iter().copied()).collect());
        }
        for (e, a) in imagined {
            steps.push(concat_rows(e, a, n));
        }
        self.nets.classify(&steps, n, rec)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::float_model::ModelDims;

    fn small_config(model: &FloatModel) -> FloatMonitorConfig {
        let mut monitor = model.config;
        monitor.futures = 8;
        let bank = (0..16 * model.latent_dim).map(|i| ((i * 37 % 11) as f32) - 5.0).collect();
        FloatMonitorConfig { monitor, bank, trusted: None }
    }

    fn walk(model: &FloatModel, t: usize) -> (Vec<f32>, Vec<f32>) {
        let obs = (0..model.obs_dim()).map(|i| ((t + i) as f32 * 0.1).sin()).collect();
        let act = (0..model.action_dim).map(|i| ((t * 3 + i) as f32 * 0.05).cos() * 0.5).collect();
        (obs, act)
    }

    #[test]
    fn warms_up_then_scores_deterministically() {
        let model = FloatModel::random(&ModelDims::TINY, 3);
        let run = || {
            let mut mon = FloatMonitor::new(&model, small_config(&model));
            (0..14)
                .map(|t| {
                    let (o, a) = walk(&model, t);
                    mon.step(&o, &a)
                })
                .collect::<Vec<_>>()
        };
        let v = run();
        let warm = model.dynamics.history.max(model.classifier.window - 5);
        for (t, verdict) in v.iter().enumerate() {
            let expect = if t + 1 < warm { FloatStatus::WarmingUp } else { FloatStatus::Scored };
            assert_eq!(verdict.status, expect, "tick {t}");
        }
        assert_eq!(v, run());
        let scored = v.last().unwrap();
        assert!(scored.ood_raw >= 0.0 && scored.ood_raw <= 4.0);
        assert!((0.0..=1.0).contains(&scored.failure_score));
    }

    #[test]
    fn untrusted_input_changes_no_state() {
        let model = FloatModel::random(&ModelDims::TINY, 4);
        let mut a = FloatMonitor::new(&model, small_config(&model));
        let mut b = FloatMonitor::new(&model, small_config(&model));
        for t in 0..13 {
            let (o, act) = walk(&model, t);
            a.step(&o, &act);
            let mut bad = o.clone();
            bad[1] = f32::NAN;
            let v = b.step(&bad, &act);
            assert_eq!(v.status, FloatStatus::UntrustedInput);
            assert!(v.ask_for_help);
            b.step(&o, &act);
        }
        let (o, act) = walk(&model, 13);
        assert_eq!(a.step(&o, &act), b.step(&o, &act));
    }

    #[test]
    fn trace_records_every_layer() {
        let model = FloatModel::random(&ModelDims::TINY, 5);
        let mut mon = FloatMonitor::new(&model, small_config(&model));
        let mut tr = Trace::default();
        for t in 0..10 {
            let (o, a) = walk(&model, t);
            mon.step_recorded(&o, &a, &mut tr);
        }
        for name in [
            "encoder.0",
            "encoder.1",
            "dynamics.prior_head",
            "dynamics.decoder_out",
            "policy.head",
            "classifier.head.1",
        ] {
            assert!(tr.layers.get(name).is_some_and(|e| e.applications() > 0), "{name}");
        }
        // 8 futures x 10 steps of the decoder on the one scored tick.
        assert_eq!(tr.layers["dynamics.decoder_out"].applications(), 80);
    }
}
