//! The top-level export: float model + calibration data + demo latents -> a validated bundle and
//! its parity report.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use foresight_core::bundle::{Bundle, LoadError};

use crate::bank::{DemoBank, build_bank};
use crate::calibrate::{
    Calibration, CalibrationData, CalibrationError, CalibrationOptions, RangeMethod, calibrate,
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
}

impl Default for ExportOptions {
    fn default() -> Self {
        Self {
            calibration: CalibrationOptions::default(),
            range_methods: vec![RangeMethod::Percentile(99.99)],
            bank_size: DEFAULT_BANK_SIZE,
            parity: Some(ParityOptions::default()),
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

    let mut best: Option<(Vec<u8>, QuantModel, Calibration, ParityReport)> = None;
    let mut candidates = Vec::new();
    for &method in &options.range_methods {
        let mut cal = base.clone();
        cal.method = method;
        let t = Instant::now();
        let q = quantize(model, &cal, &bank)?;
        let bytes = q.to_bundle()?;
        timings.quantize_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let aligned = AlignedBytes::new(&bytes);
        Bundle::load(aligned.as_slice()).map_err(ExportError::Validation)?;
        timings.validate_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let report = match &options.parity {
            Some(p) => parity(model, &q, aligned.as_slice(), &bank, &cal.trusted, calibration, p)?,
            None => ParityReport::default(),
        };
        timings.parity_s += t.elapsed().as_secs_f64();
        candidates.push((method, report.summary));
        let better = match &best {
            None => true,
            Some((_, _, _, b)) => rank(&report.summary) > rank(&b.summary),
        };
        if better {
            best = Some((bytes, q, cal, report));
        }
    }
    let (bundle_bytes, quantized, cal, parity) = best.ok_or(ExportError::NoRangeMethod)?;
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
        timings,
    };
    Ok(ExportOutput { bundle_bytes, report, quantized, calibration: cal, bank })
}

/// Ordering key of a candidate: agreement, then IOU, then (negated) score errors.
fn rank(s: &crate::parity::ParitySummary) -> (u64, u64, i64) {
    let err = f64::from(s.ood_mean_abs_error) + f64::from(s.failure_mean_abs_error);
    ((s.verdict_agreement * 1e9) as u64, (s.alarm_iou * 1e9) as u64, -((err * 1e12) as i64))
}
