//! The float (f32) reference monitor: the whole tick of `docs/DESIGN.md` over a [`FloatModel`].
//!
//! Same structure as the core's tick and exactly the same random draws (the draws come from
//! [`crate::draws`], which uses the core's PRNG, counter layout, purposes and gaussian table), so
//! that the difference between this monitor and the int8 core is quantization error alone, plus
//! the few mode picks whose uniform falls between the float and the int8 cumulative weights.
//!
//! Cost: one tick is `N * l` imagination steps of plain scalar f32 loops (no batching, no SIMD):
//! this is a reference and a host-side tool, not the product.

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

fn linear(l: &Linear, x: &[f32]) -> Vec<f32> {
    (0..l.out_dim).map(|o| l.bias[o] + dot(&l.weight[o * l.in_dim..(o + 1) * l.in_dim], x)).collect()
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

/// The state of one LSTM layer.
#[derive(Clone, Debug)]
struct LstmState {
    h: Vec<f32>,
    c: Vec<f32>,
}

impl LstmState {
    fn zero(hidden: usize) -> Self {
        Self { h: vec![0.0; hidden], c: vec![0.0; hidden] }
    }
}

/// One LSTM cell step; returns the gate pre-activations (`[i, f, g, o]`, for tracing).
fn lstm_step(l: &LstmLayer, x: &[f32], s: &mut LstmState) -> Vec<f32> {
    let hs = l.hidden;
    let mut gates = vec![0.0f32; 4 * hs];
    for (r, g) in gates.iter_mut().enumerate() {
        let wi = &l.w_ih[r * l.in_dim..(r + 1) * l.in_dim];
        let wh = &l.w_hh[r * hs..(r + 1) * hs];
        *g = l.b_ih[r] + l.b_hh[r] + dot(wi, x) + dot(wh, &s.h);
    }
    for j in 0..hs {
        let i = sigmoid(gates[j]);
        let f = sigmoid(gates[hs + j]);
        let g = gates[2 * hs + j].tanh();
        let o = sigmoid(gates[3 * hs + j]);
        s.c[j] = f * s.c[j] + i * g;
        s.h[j] = o * s.c[j].tanh();
    }
    gates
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

/// The model's networks as float functions, with optional tracing.
pub struct FloatNets<'m> {
    pub model: &'m FloatModel,
}

impl<'m> FloatNets<'m> {
    /// `e = E((o - mean) / std)`.
    pub fn encode(&self, obs: &[f32], rec: &mut dyn Recorder) -> Vec<f32> {
        let n = &self.model.obs_norm;
        let mut x: Vec<f32> = obs.iter().zip(&n.mean).zip(&n.std).map(|((o, m), s)| (o - m) / s).collect();
        let layers = &self.model.encoder.layers;
        for (i, l) in layers.iter().enumerate() {
            let mut y = linear(l, &x);
            if i + 1 < layers.len() {
                relu(&mut y);
            }
            if rec.enabled() {
                rec.record(&format!("encoder.{i}"), &x, &y);
            }
            x = y;
        }
        x
    }

    pub fn action_embed(&self, a: &[f32], rec: &mut dyn Recorder) -> Vec<f32> {
        let y = linear(&self.model.dynamics.action_embed, a);
        if rec.enabled() {
            rec.record("dynamics.action_embed", a, &y);
        }
        y
    }

    /// The prior head's raw output `[logits (M) | means (M Z) | std_raw (M Z)]`.
    pub fn prior(&self, cond: &[f32], rec: &mut dyn Recorder) -> Vec<f32> {
        let dy = &self.model.dynamics;
        let mut x = cond.to_vec();
        for (i, l) in dy.prior.iter().enumerate() {
            let mut y = linear(l, &x);
            relu(&mut y);
            if rec.enabled() {
                rec.record(&format!("dynamics.prior.{i}"), &x, &y);
            }
            x = y;
        }
        let y = linear(&dy.prior_head, &x);
        if rec.enabled() {
            rec.record("dynamics.prior_head", &x, &y);
        }
        y
    }

    /// The next latent from `[cond, z]`.
    pub fn decode(&self, cond_z: &[f32], rec: &mut dyn Recorder) -> Vec<f32> {
        let dy = &self.model.dynamics;
        let mut x = linear(&dy.decoder_in, cond_z);
        if rec.enabled() {
            rec.record("dynamics.decoder_in", cond_z, &x);
        }
        for (i, b) in dy.decoder_blocks.iter().enumerate() {
            let mut r = linear(&b.first, &x);
            relu(&mut r);
            if rec.enabled() {
                rec.record(&format!("dynamics.decoder_blocks.{i}.first"), &x, &r);
            }
            let mut r2 = linear(&b.second, &r);
            relu(&mut r2);
            if rec.enabled() {
                rec.record(&format!("dynamics.decoder_blocks.{i}.second"), &r, &r2);
            }
            let mut y: Vec<f32> = x.iter().zip(&r2).map(|(a, b)| a + b).collect();
            let sum = y.clone();
            layer_norm(&b.norm, &mut y);
            if rec.enabled() {
                rec.record(&format!("dynamics.decoder_blocks.{i}.norm"), &sum, &y);
            }
            x = y;
        }
        let y = linear(&dy.decoder_out, &x);
        if rec.enabled() {
            rec.record("dynamics.decoder_out", &x, &y);
        }
        y
    }

    /// One policy step on a latent; returns the head's raw output `[means | scales_raw | logits]`.
    fn policy_step(&self, e: &[f32], state: &mut [LstmState], rec: &mut dyn Recorder) -> Vec<f32> {
        let p = &self.model.policy;
        let mut x = e.to_vec();
        for (i, (l, s)) in p.lstm.iter().zip(state.iter_mut()).enumerate() {
            let xin: Vec<f32> = x.iter().chain(&s.h).copied().collect();
            let gates = lstm_step(l, &x, s);
            if rec.enabled() {
                rec.record(&format!("policy.lstm.{i}.gates"), &xin, &gates);
                rec.record(&format!("policy.lstm.{i}.h"), &[], &s.h);
            }
            x = s.h.clone();
        }
        let y = linear(&p.head, &x);
        if rec.enabled() {
            rec.record("policy.head", &x, &y);
        }
        y
    }

    /// Classifier logits for a window of `[e_j, a_j]` pairs (`[W x (E + A)]`).
    pub fn classify(&self, window: &[f32], rec: &mut dyn Recorder) -> Vec<f32> {
        let c = &self.model.classifier;
        let w = c.window;
        let mut xs: Vec<Vec<f32>> = window.chunks(window.len() / w).map(<[f32]>::to_vec).collect();
        for (li, (fl, bl)) in c.forward.iter().zip(&c.backward).enumerate() {
            let mut fwd = vec![Vec::new(); w];
            let mut s = LstmState::zero(fl.hidden);
            for j in 0..w {
                let xin: Vec<f32> = xs[j].iter().chain(&s.h).copied().collect();
                let gates = lstm_step(fl, &xs[j], &mut s);
                if rec.enabled() {
                    rec.record(&format!("classifier.forward.{li}.gates"), &xin, &gates);
                    rec.record(&format!("classifier.forward.{li}.h"), &[], &s.h);
                }
                fwd[j] = s.h.clone();
            }
            let mut bwd = vec![Vec::new(); w];
            let mut s = LstmState::zero(bl.hidden);
            for j in (0..w).rev() {
                let xin: Vec<f32> = xs[j].iter().chain(&s.h).copied().collect();
                let gates = lstm_step(bl, &xs[j], &mut s);
                if rec.enabled() {
                    rec.record(&format!("classifier.backward.{li}.gates"), &xin, &gates);
                    rec.record(&format!("classifier.backward.{li}.h"), &[], &s.h);
                }
                bwd[j] = s.h.clone();
            }
            xs = (0..w).map(|j| fwd[j].iter().chain(&bwd[j]).copied().collect()).collect();
        }
        // Feature: [fwd_out_{W-1}, bwd_out_0] of the last layer.
        let hf = c.forward.last().map_or(0, |l| l.hidden);
        let mut x: Vec<f32> = xs[w - 1][..hf].iter().chain(&xs[0][hf..]).copied().collect();
        for (i, l) in c.head.iter().enumerate() {
            let mut y = linear(l, &x);
            if i + 1 < c.head.len() {
                relu(&mut y);
            }
            if rec.enabled() {
                rec.record(&format!("classifier.head.{i}"), &x, &y);
            }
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
        let mut ood_sum = 0.0f64;
        let mut failures = 0usize;
        for f in 0..n {
            let (last, imagined) = self.imagine(tick, f as u32, act, rec);
            ood_sum += f64::from(self.knn_distance(&last));
            let logits = self.classify_future(&imagined, rec);
            if argmax(&logits) == 1 {
                failures += 1;
            }
        }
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

    /// One imagined future: its last latent `e_{t+l}` and the imagined pairs up to the look-ahead.
    fn imagine(
        &self,
        tick: u64,
        f: u32,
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
        let mut window: Vec<f32> = self
            .history
            .iter()
            .skip(self.history.len() - hist)
            .flat_map(|(e, _)| e.iter().copied())
            .collect();
        let mut a_cond = a_t.to_vec();
        let mut pstate: Vec<LstmState> = m.policy.lstm.iter().map(|l| LstmState::zero(l.hidden)).collect();
        let mut imagined = Vec::with_capacity(la);
        for k in 1..=l {
            let emb = self.nets.action_embed(&a_cond, rec);
            let mut cond = window.clone();
            cond.extend_from_slice(&emb);
            let head = self.nets.prior(&cond, rec);
            let logits = &head[..modes];
            let mode = draws::pick_mode(logits, draws::draw(seed, tick, f, k as u32, PRIOR_MODE, 0));
            let mean = &head[modes + mode * z_dim..modes + (mode + 1) * z_dim];
            let std_raw = &head[modes + modes * z_dim + mode * z_dim..][..z_dim];
            let eps = draws::gaussians(seed, tick, f, k as u32, z_dim);
            let z: Vec<f32> = (0..z_dim).map(|i| mean[i] + (softplus(std_raw[i]) + 1e-4) * eps[i]).collect();
            if rec.enabled() {
                rec.record("dynamics.z", &[], &z);
            }
            cond.extend_from_slice(&z);
            let e_next = self.nets.decode(&cond, rec);
            window.drain(..e);
            window.extend_from_slice(&e_next);
            // The policy's action at k = l matters only if the classifier window reaches it.
            if k < l || la == l {
                let head = self.nets.policy_step(&e_next, &mut pstate, rec);
                let logits = &head[2 * p_modes * a_dim..];
                let pm = draws::pick_mode(logits, draws::draw(seed, tick, f, k as u32, POLICY_MODE, 0));
                a_cond = head[pm * a_dim..(pm + 1) * a_dim].iter().map(|v| v.tanh()).collect();
                if rec.enabled() {
                    rec.record("policy.action", &[], &a_cond);
                }
            }
            if k <= la {
                imagined.push((e_next.clone(), a_cond.clone()));
            }
        }
        (window[(hist - 1) * e..].to_vec(), imagined)
    }

    /// Mean of `2 - 2 cos` over the `k` nearest bank vectors.
    fn knn_distance(&self, latent: &[f32]) -> f32 {
        let e = self.nets.model.latent_dim;
        let q = l2_normalised(latent);
        let mut d: Vec<f32> = self.bank.chunks(e).map(|b| 2.0 - 2.0 * dot(b, &q)).collect();
        if d.is_empty() {
            return 2.0; // no bank: cosine 0 to everything, as the core's zero query
        }
        let k = usize::from(self.config.knn_k).min(d.len()).max(1);
        d.select_nth_unstable_by(k - 1, f32::total_cmp);
        d[..k].iter().sum::<f32>() / k as f32
    }

    fn classify_future(&self, imagined: &[(Vec<f32>, Vec<f32>)], rec: &mut dyn Recorder) -> Vec<f32> {
        let w = self.nets.model.classifier.window;
        let real = w - imagined.len();
        let mut x = Vec::new();
        for (e, a) in self.history.iter().skip(self.history.len() - real).chain(imagined.iter()) {
            x.extend_from_slice(e);
            x.extend_from_slice(a);
        }
        self.nets.classify(&x, rec)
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
