//! The top-level export: float model + calibration data + demo latents -> a validated bundle and
//! its parity report.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use foresight_core::bundle::{Bundle, LoadError};
use foresight_core::monitor::{Monitor, Reason};

use crate::bank::{DemoBank, build_bank};
use crate::calibrate::{
    Calibration, CalibrationData, CalibrationEpisode, CalibrationError, CalibrationOptions, RangeMethod,
    calibrate,
};
use crate::float_model::FloatModel;
use crate::parity::{ParityError, ParityOptions, ParityReport, parity};
use crate::quantize::{AlignedBytes, QuantModel, QuantizeError, quantize};

/// The default bank size (the controller-scale configuration).
pub const DEFAULT_BANK_SIZE: usize = 4096;

/// Export settings.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExportOptions {
    pub calibration: CalibrationOptions,
    /// Range statistics to try: one is used as is; with several, each is quantized and run
    /// through the parity check and the best is kept (verdict agreement, then alarm IOU, then the
    /// summed mean score errors). The default is the measured choice (see `calibrate.rs`).
    pub range_methods: Vec<RangeMethod>,
    /// Demo bank size (fewer distinct latents keep them all).
    pub bank_size: usize,
    /// `None` skips the parity run (the report is then empty).
    pub parity: Option<ParityOptions>,
    /// How the bundle's OOD threshold alpha is chosen.
    #[serde(default)]
    pub ood_threshold: OodThreshold,
}

/// How the bundle's OOD threshold alpha is chosen.
///
/// The paper's alpha (0.06, `MonitorConfig::PAPER`) belongs to the paper's latent space: the same
/// number means little in another encoder's geometry (a well-trained 64-D latent of the built-in
/// task puts held-out *expert demonstrations* above 0.06 on most ticks). Calibrating alpha on
/// demonstrations the bank was not built from makes the OOD test mean what the paper means
/// ("farther from the demonstrations than demonstrations are"), whatever the geometry.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum OodThreshold {
    /// The model's configured alpha, unchanged.
    #[default]
    Configured,
    /// `max(configured alpha, q-quantile of the int8 monitor's smoothed OOD score)` over the
    /// scored ticks of the calibration data's in-distribution episodes: the paper's value is a
    /// floor, and in-distribution behaviour trips the test on at most a `1 - q` fraction of
    /// ticks. Without in-distribution episodes it falls back to the configured alpha.
    InDistribution { quantile: f32 },
}

/// What [`OodThreshold`] chose, for the report.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OodCalibration {
    /// The configured alpha.
    pub configured: f32,
    /// The alpha written into the bundle.
    pub chosen: f32,
    /// Scored in-distribution ticks the quantile was taken over (0: not calibrated).
    pub ticks: usize,
    /// The quantile asked for, and the in-distribution score at that quantile.
    pub quantile: f32,
    pub score_at_quantile: f32,
    /// Fraction of the in-distribution ticks above the configured alpha.
    pub above_configured: f32,
}

/// The int8 monitor's smoothed OOD score on every scored tick of `episodes`.
fn in_distribution_scores(bytes: &[u8], episodes: &[CalibrationEpisode]) -> Result<Vec<f32>, ExportError> {
    let aligned = AlignedBytes::new(bytes);
    let bundle = Bundle::load(aligned.as_slice()).map_err(ExportError::Validation)?;
    let mut scratch = vec![0u8; Monitor::scratch_bytes(&bundle)];
    let mut monitor =
        Monitor::new(&bundle, &mut scratch).map_err(|e| ExportError::Monitor(format!("{e:?}")))?;
    let dims = bundle.header().dims;
    let (d, a) = (usize::from(dims.obs), usize::from(dims.action));
    let mut scores = Vec::new();
    for ep in episodes {
        monitor.reset();
        for (o, act) in ep.obs.chunks_exact(d).zip(ep.actions.chunks_exact(a)) {
            let v = monitor.step(o, act);
            if !matches!(v.reason, Reason::WarmingUp | Reason::UntrustedInput) {
                scores.push(v.ood_score);
            }
        }
    }
    Ok(scores)
}

/// Applies `choice` to the candidate bundle `q` (rewriting its header's alpha).
fn choose_ood_threshold(
    q: &mut QuantModel,
    bytes: &mut Vec<u8>,
    choice: OodThreshold,
    calibration: &CalibrationData,
) -> Result<OodCalibration, ExportError> {
    let configured = q.header.config.ood_threshold;
    let mut out = OodCalibration { configured, chosen: configured, ..Default::default() };
    let OodThreshold::InDistribution { quantile } = choice else { return Ok(out) };
    let mut scores = in_distribution_scores(bytes, &calibration.in_distribution)?;
    if scores.is_empty() {
        return Ok(out);
    }
    scores.sort_by(f32::total_cmp);
    let q01 = quantile.clamp(0.0, 1.0);
    let at = ((scores.len() - 1) as f64 * f64::from(q01)).round() as usize;
    out.ticks = scores.len();
    out.quantile = q01;
    out.score_at_quantile = scores[at.min(scores.len() - 1)];
    out.above_configured = scores.iter().filter(|&&s| s > configured).count() as f32 / scores.len() as f32;
    out.chosen = configured.max(out.score_at_quantile);
    if out.chosen != configured {
        q.header.config.ood_threshold = out.chosen;
        *bytes = q.to_bundle()?;
    }
    Ok(out)
}

impl Default for ExportOptions {
    fn default() -> Self {
        Self {
            calibration: CalibrationOptions::default(),
            range_methods: vec![RangeMethod::Percentile(99.99)],
            bank_size: DEFAULT_BANK_SIZE,
            parity: Some(ParityOptions::default()),
            ood_threshold: OodThreshold::Configured,
        }
    }
}

/// Why export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Shape(#[from] crate::float_model::ShapeError),
    #[error("calibration: {0}")]
    Calibration(#[from] CalibrationError),
    #[error("quantization: {0}")]
    Quantize(#[from] QuantizeError),
    #[error("demo latents: {0}")]
    Latents(String),
    #[error("the exported bundle does not pass the core's validation: {0:?}")]
    Validation(LoadError),
    #[error("parity: {0}")]
    Parity(#[from] ParityError),
    #[error("the monitor rejects the exported bundle: {0}")]
    Monitor(String),
    #[error("no range method given")]
    NoRangeMethod,
    #[error("writing {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

/// Seconds spent in each phase.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExportTimings {
    pub calibrate_s: f64,
    pub bank_s: f64,
    pub quantize_s: f64,
    pub validate_s: f64,
    pub ood_threshold_s: f64,
    pub parity_s: f64,
}

/// What export reports besides the bytes.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExportReport {
    pub range_method: RangeMethod,
    /// Parity of every method tried (the chosen one first).
    pub candidates: Vec<(RangeMethod, crate::parity::ParitySummary)>,
    pub parity: ParityReport,
    pub bundle_bytes: usize,
    /// Bytes of the float weights (f32) plus the float bank.
    pub float_bytes: usize,
    pub bank_size: usize,
    pub demo_latents: usize,
    pub bank_radius: f32,
    pub latent_scale: f32,
    pub imagined_calibration_ticks: usize,
    /// How the OOD threshold was chosen.
    pub ood_threshold: OodCalibration,
    pub timings: ExportTimings,
}

impl ExportReport {
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }
}

impl fmt::Display for ExportReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "bundle {} bytes = {:.1} % of the f32 weights + bank ({} bytes)",
            self.bundle_bytes,
            100.0 * self.bundle_bytes as f64 / self.float_bytes.max(1) as f64,
            self.float_bytes
        )?;
        writeln!(
            f,
            "bank {} of {} demo latents (k-center, covering radius {:.4}); latent scale {:.5}",
            self.bank_size, self.demo_latents, self.bank_radius, self.latent_scale
        )?;
        writeln!(
            f,
            "calibration: {:?} over {} imagined ticks",
            self.range_method, self.imagined_calibration_ticks
        )?;
        let o = &self.ood_threshold;
        if o.ticks == 0 {
            writeln!(f, "OOD threshold alpha = {} (configured)", o.chosen)?;
        } else {
            writeln!(
                f,
                "OOD threshold alpha = {:.4}: max(configured {}, P{:.0} {:.4} of {} in-distribution ticks, {:.1} % of which exceed the configured alpha)",
                o.chosen,
                o.configured,
                100.0 * o.quantile,
                o.score_at_quantile,
                o.ticks,
                100.0 * o.above_configured
            )?;
        }
        if self.parity.summary.ticks == 0 {
            return write!(
                f,
                "time: calibrate {:.2} s, bank {:.2} s, quantize {:.2} s, validate {:.2} s\nparity: not run",
                self.timings.calibrate_s,
                self.timings.bank_s,
                self.timings.quantize_s,
                self.timings.validate_s
            );
        }
        for (m, s) in &self.candidates {
            writeln!(
                f,
                "  candidate {m:?}: agreement {:.4}, IOU {:.4}, OOD err {:.5}, failure err {:.5}",
                s.verdict_agreement, s.alarm_iou, s.ood_mean_abs_error, s.failure_mean_abs_error
            )?;
        }
        let t = &self.timings;
        writeln!(
            f,
            "time: calibrate {:.2} s, bank {:.2} s, quantize {:.2} s, validate {:.2} s, parity {:.2} s",
            t.calibrate_s, t.bank_s, t.quantize_s, t.validate_s, t.parity_s
        )?;
        write!(f, "{}", self.parity)
    }
}

/// The bundle and its report.
#[derive(Debug)]
pub struct ExportOutput {
    pub bundle_bytes: Vec<u8>,
    pub report: ExportReport,
    /// The quantized model (per-layer scales, for tools).
    pub quantized: QuantModel,
    pub calibration: Calibration,
    pub bank: DemoBank,
}

impl ExportOutput {
    /// Writes the bundle atomically to `path` and the report as JSON next to it
    /// (`<path>.parity.json`, also atomic).
    pub fn save(&self, path: &Path) -> Result<PathBuf, ExportError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| ExportError::Io { path, source }
        };
        crate::write::write_bundle_atomic(path, &self.bundle_bytes).map_err(io(path))?;
        let mut json = path.as_os_str().to_owned();
        json.push(".parity.json");
        let json = PathBuf::from(json);
        crate::write::write_bundle_atomic(&json, self.report.to_json().as_bytes()).map_err(io(&json))?;
        Ok(json)
    }
}

/// f32 bytes of every weight the monitor uses, plus the float bank (`4 * values`).
pub fn float_weight_bytes(model: &FloatModel, bank_size: usize) -> usize {
    let lin = |l: &crate::float_model::Linear| l.weight.len() + l.bias.len();
    let lstm = |l: &crate::float_model::LstmLayer| l.w_ih.len() + l.w_hh.len() + l.b_ih.len() + l.b_hh.len();
    let dy = &model.dynamics;
    let mut n = model.encoder.layers.iter().map(lin).sum::<usize>();
    n += lin(&dy.action_embed) + dy.prior.iter().map(lin).sum::<usize>() + lin(&dy.prior_head);
    n += lin(&dy.decoder_in) + lin(&dy.decoder_out);
    n += dy.decoder_blocks.iter().map(|b| lin(&b.first) + lin(&b.second) + 2 * b.norm.dim).sum::<usize>();
    n += model.policy.lstm.iter().map(lstm).sum::<usize>() + lin(&model.policy.head);
    let c = &model.classifier;
    n += c.forward.iter().chain(&c.backward).map(lstm).sum::<usize>() + c.head.iter().map(lin).sum::<usize>();
    n += 2 * model.obs_dim();
    4 * (n + bank_size * model.latent_dim)
}

/// Float model + calibration data + demo latents (`[n x latent_dim]`) -> bundle + report.
pub fn export(
    model: &FloatModel,
    calibration: &CalibrationData,
    demo_latents: &[f32],
    options: &ExportOptions,
) -> Result<ExportOutput, ExportError> {
    model.check()?;
    let e = model.latent_dim;
    if demo_latents.is_empty() || demo_latents.len() % e != 0 {
        return Err(ExportError::Latents(format!(
            "{} values are not a non-empty multiple of the latent width {e}",
            demo_latents.len()
        )));
    }
    if demo_latents.iter().any(|v| !v.is_finite()) {
        return Err(ExportError::Latents("non-finite value".into()));
    }
    if options.range_methods.is_empty() {
        return Err(ExportError::NoRangeMethod);
    }
    let mut timings = ExportTimings::default();
    let t = Instant::now();
    let base = calibrate(model, calibration, &options.calibration)?;
    timings.calibrate_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let bank = build_bank(demo_latents, e, options.bank_size);
    timings.bank_s = t.elapsed().as_secs_f64();

    let mut best: Option<(Vec<u8>, QuantModel, Calibration, ParityReport, OodCalibration)> = None;
    let mut candidates = Vec::new();
    for &method in &options.range_methods {
        let mut cal = base.clone();
        cal.method = method;
        let t = Instant::now();
        let mut q = quantize(model, &cal, &bank)?;
        let mut bytes = q.to_bundle()?;
        timings.quantize_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        Bundle::load(AlignedBytes::new(&bytes).as_slice()).map_err(ExportError::Validation)?;
        timings.validate_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let ood = choose_ood_threshold(&mut q, &mut bytes, options.ood_threshold, calibration)?;
        timings.ood_threshold_s += t.elapsed().as_secs_f64();
        let aligned = AlignedBytes::new(&bytes);
        let t = Instant::now();
        let report = match &options.parity {
            Some(p) => parity(model, &q, aligned.as_slice(), &bank, &cal.trusted, calibration, p)?,
            None => ParityReport::default(),
        };
        timings.parity_s += t.elapsed().as_secs_f64();
        candidates.push((method, report.summary));
        let better = match &best {
            None => true,
            Some((_, _, _, b, _)) => rank(&report.summary) > rank(&b.summary),
        };
        if better {
            best = Some((bytes, q, cal, report, ood));
        }
    }
    let (bundle_bytes, quantized, cal, parity, ood_threshold) = best.ok_or(ExportError::NoRangeMethod)?;
    candidates.sort_by_key(|(m, _)| *m != cal.method);
    let report = ExportReport {
        range_method: cal.method,
        candidates,
        parity,
        bundle_bytes: bundle_bytes.len(),
        float_bytes: float_weight_bytes(model, bank.count()),
        bank_size: bank.count(),
        demo_latents: demo_latents.len() / e,
        bank_radius: bank.radius,
        latent_scale: quantized.latent_scale,
        imagined_calibration_ticks: cal.imagined_ticks,
        ood_threshold,
        timings,
    };
    Ok(ExportOutput { bundle_bytes, report, quantized, calibration: cal, bank })
}

/// Ordering key of a candidate: agreement, then IOU, then (negated) score errors.
fn rank(s: &crate::parity::ParitySummary) -> (u64, u64, i64) {
    let err = f64::from(s.ood_mean_abs_error) + f64::from(s.failure_mean_abs_error);
    ((s.verdict_agreement * 1e9) as u64, (s.alarm_iou * 1e9) as u64, -((err * 1e12) as i64))
}
