//! Parity report: the float reference monitor and the int8 core side by side.
//!
//! Both monitors see the same episodes tick by tick (same bundle seed, so the same draws). The
//! report has:
//! - **per layer** (isolated): for traced layer applications of the float monitor, the float
//!   input is quantized at the layer's input scales, run through the core's kernel, dequantized at
//!   the output scales and compared with the float output: max / mean absolute error, and the
//!   float output's `max |y|` for scale. This separates each layer's quantization error from the
//!   error it inherits.
//! - **per tick**: OOD and failure score of both monitors and whether each asks for help.
//! - **summary**: verdict agreement (fraction of ticks where `ask_for_help` is equal; warm-up and
//!   untrusted ticks included, and their statuses must match), OOD / failure score error over the
//!   ticks both scored, and the IOU of the two alarm timelines (ticks with `ask_for_help`;
//!   `1.0` when neither monitor ever alarms).

use std::fmt;

use foresight_core::bundle::Bundle;
use foresight_core::kernels;
use foresight_core::monitor::{Monitor, Reason, Verdict};

use crate::bank::DemoBank;
use crate::calibrate::CalibrationData;
use crate::float_model::FloatModel;
use crate::float_monitor::{
    FloatMonitor, FloatMonitorConfig, FloatStatus, FloatVerdict, Trace, TraceEntry, TrustedRanges,
};
use crate::quantize::QuantModel;

/// The issue-3 targets.
pub const TARGET_VERDICT_AGREEMENT: f64 = 0.99;
pub const TARGET_ALARM_IOU: f64 = 0.99;

/// What the parity run covers.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ParityOptions {
    /// At most this many ticks in total (episodes are taken in order, each from its start).
    pub max_ticks: usize,
    /// Scored ticks whose layer applications are traced for the per-layer table.
    pub trace_ticks: usize,
    /// At most this many applications per layer enter the per-layer table (evenly strided).
    pub max_applications: usize,
}

impl Default for ParityOptions {
    fn default() -> Self {
        Self { max_ticks: 400, trace_ticks: 2, max_applications: 512 }
    }
}

/// Isolated quantization error of one layer.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LayerError {
    pub name: String,
    pub applications: usize,
    pub max_abs_error: f32,
    pub mean_abs_error: f32,
    /// `max |y|` of the float outputs compared.
    pub float_abs_max: f32,
    /// The layer's output step (scale), for reference.
    pub out_scale: f32,
}

/// One tick of both monitors.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TickPair {
    pub episode: u32,
    pub tick: u32,
    pub float_status: FloatStatus,
    pub float_ask: bool,
    pub float_ood: f32,
    pub float_failure: f32,
    pub int8_ask: bool,
    /// `Reason` as its `u8` code.
    pub int8_reason: u8,
    pub int8_ood: f32,
    pub int8_failure: f32,
}

/// Summary figures.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ParitySummary {
    pub ticks: usize,
    pub scored_ticks: usize,
    pub verdict_agreement: f64,
    /// Agreement of the OOD flag and of the failure-tick flag over scored ticks.
    pub ood_flag_agreement: f64,
    pub failure_tick_agreement: f64,
    pub status_mismatches: usize,
    pub ood_max_abs_error: f32,
    pub ood_mean_abs_error: f32,
    /// Mean of `int8 - float` OOD score (a systematic bias shows here).
    pub ood_mean_signed_error: f32,
    pub failure_max_abs_error: f32,
    pub failure_mean_abs_error: f32,
    /// Mean float scores over the scored ticks (the scale of the errors above).
    pub float_ood_mean: f32,
    pub float_failure_mean: f32,
    pub float_alarm_ticks: usize,
    pub int8_alarm_ticks: usize,
    pub alarm_iou: f64,
    /// Ticks per second of the int8 core and of the float monitor during the run.
    pub int8_ticks_per_s: f64,
    pub float_ticks_per_s: f64,
}

impl ParitySummary {
    pub fn meets_targets(&self) -> bool {
        self.verdict_agreement >= TARGET_VERDICT_AGREEMENT && self.alarm_iou >= TARGET_ALARM_IOU
    }
}

/// The whole report (Display prints it; `to_json` saves it).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ParityReport {
    pub summary: ParitySummary,
    pub layers: Vec<LayerError>,
    pub ticks: Vec<TickPair>,
}

impl ParityReport {
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }
}

/// Why the parity run could not happen.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParityError {
    #[error("bundle does not load: {0:?}")]
    Load(foresight_core::bundle::LoadError),
    #[error("core monitor: {0:?}")]
    Monitor(foresight_core::monitor::MonitorError),
}

fn stats(pairs: impl Iterator<Item = (f32, f32)>) -> (f32, f32, usize) {
    let (mut max, mut sum, mut n) = (0.0f32, 0.0f64, 0usize);
    for (a, b) in pairs {
        let e = (a - b).abs();
        max = max.max(e);
        sum += f64::from(e);
        n += 1;
    }
    (max, if n > 0 { (sum / n as f64) as f32 } else { 0.0 }, n)
}

fn sampled(entry: &TraceEntry, max: usize) -> impl Iterator<Item = (&[f32], &[f32])> {
    let n = entry.applications();
    let step = n.div_ceil(max.max(1)).max(1);
    (0..n).step_by(step).map(move |k| {
        let x = if entry.in_width > 0 {
            &entry.input[k * entry.in_width..(k + 1) * entry.in_width]
        } else {
            &[][..]
        };
        (x, &entry.output[k * entry.out_width..(k + 1) * entry.out_width])
    })
}

/// Running absolute errors of one layer's dequantized outputs against the float ones.
#[derive(Default)]
struct Errors {
    max: f32,
    sum: f64,
    n: usize,
    float_abs_max: f32,
}

impl Errors {
    fn add(&mut self, got: f32, float: f32) {
        let e = (got - float).abs();
        self.max = self.max.max(e);
        self.sum += f64::from(e);
        self.n += 1;
        self.float_abs_max = self.float_abs_max.max(float.abs());
    }

    fn layer_error(&self, name: String, applications: usize, out_scale: f32) -> LayerError {
        LayerError {
            name,
            applications,
            max_abs_error: self.max,
            mean_abs_error: if self.n > 0 { (self.sum / self.n as f64) as f32 } else { 0.0 },
            float_abs_max: self.float_abs_max,
            out_scale,
        }
    }
}

/// Per-layer isolated errors from a float trace.
pub fn layer_errors(
    model: &FloatModel,
    q: &QuantModel,
    trace: &Trace,
    max_applications: usize,
) -> Vec<LayerError> {
    let mut out = Vec::new();
    let (pm, a) = (model.policy.modes, model.action_dim);
    for (name, layer) in q.dense_layers() {
        let Some(entry) = trace.layers.get(&name) else { continue };
        let mut errors = Errors::default();
        for (x, y) in sampled(entry, max_applications) {
            let yq = layer.run_float(x);
            // The policy head keeps rows [means | logits] of the trained [means | scales | logits].
            let yf: Vec<f32> = if name == "policy.head" {
                y[..pm * a].iter().chain(&y[2 * pm * a..]).copied().collect()
            } else {
                y.to_vec()
            };
            // ReLU layers' float outputs are already clamped at 0 like the kernel's.
            for (u, v) in yq.iter().zip(&yf) {
                errors.add(*u, *v);
            }
        }
        let out_scale = layer.out_scales.iter().copied().fold(0.0f32, f32::max);
        out.push(errors.layer_error(name, entry.applications().min(max_applications), out_scale));
    }
    for (i, b) in q.decoder_blocks.iter().enumerate() {
        let name = format!("dynamics.decoder_blocks.{i}.norm");
        let Some(entry) = trace.layers.get(&name) else { continue };
        let mut errors = Errors::default();
        let p = b.norm.params();
        for (x, y) in sampled(entry, max_applications) {
            let xi: Vec<i16> =
                x.iter().map(|v| (v / b.norm.in_scale).round().clamp(-256.0, 256.0) as i16).collect();
            let mut yq = vec![0i8; b.norm.dim];
            kernels::layer_norm_s16(&p, &xi, 1, &mut yq);
            for (u, v) in yq.iter().zip(y) {
                errors.add(f32::from(*u) * b.norm.out_scale, *v);
            }
        }
        out.push(errors.layer_error(name, entry.applications().min(max_applications), b.norm.out_scale));
    }
    out
}

fn float_reason_matches(f: &FloatVerdict, v: &Verdict) -> bool {
    matches!(
        (f.status, v.reason),
        (FloatStatus::WarmingUp, Reason::WarmingUp)
            | (FloatStatus::UntrustedInput, Reason::UntrustedInput)
            | (FloatStatus::Scored, Reason::None | Reason::Ood | Reason::Failure | Reason::Both)
    )
}

/// Runs both monitors over `data` and builds the report. `bundle` must be 16-aligned bytes.
pub fn parity(
    model: &FloatModel,
    q: &QuantModel,
    bundle: &[u8],
    bank: &DemoBank,
    trusted: &TrustedRanges,
    data: &CalibrationData,
    opts: &ParityOptions,
) -> Result<ParityReport, ParityError> {
    let b = Bundle::load(bundle).map_err(ParityError::Load)?;
    let mut scratch = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut core = Monitor::new(&b, &mut scratch).map_err(ParityError::Monitor)?;
    let cfg = FloatMonitorConfig {
        monitor: *b.config(),
        bank: bank.vectors.clone(),
        trusted: Some(trusted.clone()),
    };
    let mut float = FloatMonitor::new(model, cfg);
    let (d, a) = (model.obs_dim(), model.action_dim);

    let mut trace = Trace::default();
    let mut traced = 0usize;
    let mut ticks = Vec::new();
    let (mut t_core, mut t_float) = (std::time::Duration::ZERO, std::time::Duration::ZERO);
    'episodes: for (ei, ep) in data.episodes.iter().enumerate() {
        core.reset();
        float.reset();
        for (ti, (o, act)) in ep.obs.chunks_exact(d).zip(ep.actions.chunks_exact(a)).enumerate() {
            if ticks.len() >= opts.max_ticks {
                break 'episodes;
            }
            let t0 = std::time::Instant::now();
            let fv = if traced < opts.trace_ticks {
                float.step_recorded(o, act, &mut trace)
            } else {
                float.step(o, act)
            };
            let t1 = std::time::Instant::now();
            let cv = core.step(o, act);
            t_core += t1.elapsed();
            t_float += t1 - t0;
            if fv.status == FloatStatus::Scored {
                traced += 1;
            }
            ticks.push((ei, ti, fv, cv));
        }
    }

    let mut s = ParitySummary { ticks: ticks.len(), ..Default::default() };
    let mut agree = 0usize;
    let (mut ood_agree, mut fail_agree) = (0usize, 0usize);
    let (mut inter, mut union) = (0usize, 0usize);
    for (_, _, f, c) in &ticks {
        if f.ask_for_help == c.ask_for_help && float_reason_matches(f, c) {
            agree += 1;
        }
        if !float_reason_matches(f, c) {
            s.status_mismatches += 1;
        }
        if f.status == FloatStatus::Scored && float_reason_matches(f, c) {
            s.scored_ticks += 1;
            ood_agree += usize::from(f.ood == c.ood);
            fail_agree += usize::from(f.failure_tick == c.failure_tick);
        }
        s.float_alarm_ticks += usize::from(f.ask_for_help);
        s.int8_alarm_ticks += usize::from(c.ask_for_help);
        inter += usize::from(f.ask_for_help && c.ask_for_help);
        union += usize::from(f.ask_for_help || c.ask_for_help);
    }
    let frac = |k: usize, n: usize| if n == 0 { 1.0 } else { k as f64 / n as f64 };
    s.verdict_agreement = frac(agree, ticks.len());
    s.ood_flag_agreement = frac(ood_agree, s.scored_ticks);
    s.failure_tick_agreement = frac(fail_agree, s.scored_ticks);
    s.alarm_iou = frac(inter, union);
    let scored =
        || ticks.iter().filter(|(_, _, f, c)| f.status == FloatStatus::Scored && float_reason_matches(f, c));
    (s.ood_max_abs_error, s.ood_mean_abs_error, _) =
        stats(scored().map(|(_, _, f, c)| (f.ood_score, c.ood_score)));
    (s.failure_max_abs_error, s.failure_mean_abs_error, _) =
        stats(scored().map(|(_, _, f, c)| (f.failure_score, c.failure_score)));
    let nsc = scored().count().max(1) as f64;
    s.ood_mean_signed_error =
        (scored().map(|(_, _, f, c)| f64::from(c.ood_score - f.ood_score)).sum::<f64>() / nsc) as f32;
    s.float_ood_mean = (scored().map(|(_, _, f, _)| f64::from(f.ood_score)).sum::<f64>() / nsc) as f32;
    s.float_failure_mean =
        (scored().map(|(_, _, f, _)| f64::from(f.failure_score)).sum::<f64>() / nsc) as f32;
    let per_s = |d: std::time::Duration| {
        if d.as_secs_f64() > 0.0 { ticks.len() as f64 / d.as_secs_f64() } else { 0.0 }
    };
    s.int8_ticks_per_s = per_s(t_core);
    s.float_ticks_per_s = per_s(t_float);

    let layers = layer_errors(model, q, &trace, opts.max_applications);
    let ticks = ticks
        .iter()
        .map(|(e, t, f, c)| TickPair {
            episode: *e as u32,
            tick: *t as u32,
            float_status: f.status,
            float_ask: f.ask_for_help,
            float_ood: f.ood_score,
            float_failure: f.failure_score,
            int8_ask: c.ask_for_help,
            int8_reason: c.reason as u8,
            int8_ood: c.ood_score,
            int8_failure: c.failure_score,
        })
        .collect();
    Ok(ParityReport { summary: s, layers, ticks })
}

impl fmt::Display for ParitySummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ok = |v: f64, t: f64| if v >= t { "ok" } else { "MISSED" };
        writeln!(
            f,
            "ticks compared          {} ({} scored, {} status mismatches)",
            self.ticks, self.scored_ticks, self.status_mismatches
        )?;
        writeln!(
            f,
            "verdict agreement       {:.4}  (target >= {TARGET_VERDICT_AGREEMENT}: {})",
            self.verdict_agreement,
            ok(self.verdict_agreement, TARGET_VERDICT_AGREEMENT)
        )?;
        writeln!(
            f,
            "alarm IOU               {:.4}  (target >= {TARGET_ALARM_IOU}: {}; alarms float {} / int8 {})",
            self.alarm_iou,
            ok(self.alarm_iou, TARGET_ALARM_IOU),
            self.float_alarm_ticks,
            self.int8_alarm_ticks
        )?;
        writeln!(
            f,
            "OOD flag agreement      {:.4}   failure-tick agreement {:.4}",
            self.ood_flag_agreement, self.failure_tick_agreement
        )?;
        writeln!(
            f,
            "OOD score error         max {:.5}  mean {:.5}  signed mean {:+.5}  (float score mean {:.5})",
            self.ood_max_abs_error, self.ood_mean_abs_error, self.ood_mean_signed_error, self.float_ood_mean
        )?;
        writeln!(
            f,
            "failure score error     max {:.5}  mean {:.5}  (float score mean {:.5})",
            self.failure_max_abs_error, self.failure_mean_abs_error, self.float_failure_mean
        )?;
        write!(
            f,
            "speed                   int8 {:.1} ticks/s, float {:.1} ticks/s",
            self.int8_ticks_per_s, self.float_ticks_per_s
        )
    }
}

impl fmt::Display for ParityReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "Parity: float reference monitor vs int8 core")?;
        writeln!(f, "{}", self.summary)?;
        writeln!(f, "per layer (isolated: float input -> int8 kernel -> dequantized, vs float output)")?;
        writeln!(
            f,
            "  {:<36} {:>6} {:>10} {:>10} {:>10} {:>9}",
            "layer", "apps", "max err", "mean err", "max |y|", "step"
        )?;
        for l in &self.layers {
            writeln!(
                f,
                "  {:<36} {:>6} {:>10.5} {:>10.5} {:>10.4} {:>9.5}",
                l.name, l.applications, l.max_abs_error, l.mean_abs_error, l.float_abs_max, l.out_scale
            )?;
        }
        Ok(())
    }
}
