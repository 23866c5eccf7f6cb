//! Host-side half of the bundle format: float weights in, a validated int8 bundle out.
//!
//! - [`float_monitor`]: the whole tick in f32 over a [`FloatModel`], with the core's exact draws.
//! - [`calibrate`]: activation ranges (float model incl. imagined rollouts) and trusted inputs.
//! - [`prepare`]: the kernels' constants from float values (multipliers, packed weights and row
//!   sums, LayerNorm folds, bank vectors, mode-weight tables).
//! - [`quantize`]: the one quantization rule of `docs/DESIGN.md` into the core's format types.
//! - [`bank`]: the demo bank by k-center greedy on L2-normalised latents.
//! - [`write`]: atomic file writes. [`parity`]: float vs int8 report. [`inspect`]: bundle summary.
//! - [`aligned`]: a 16-aligned copy of a bundle, for loading.
//! - [`export()`]: all of it in one call.

pub mod aligned;
pub mod bank;
pub mod calibrate;
pub mod draws;
pub mod export;
pub mod float_model;
pub mod float_monitor;
pub mod inspect;
pub mod parity;
pub mod prepare;
pub mod quantize;
pub mod write;

pub use aligned::AlignedBytes;
pub use bank::{DemoBank, build_bank};
pub use calibrate::{
    Calibration, CalibrationData, CalibrationEpisode, CalibrationOptions, RangeMethod, calibrate,
};
pub use export::{
    ExportError, ExportOptions, ExportOutput, ExportReport, OodCalibration, OodThreshold, export,
};
pub use float_model::{FloatModel, ModelDims};
pub use float_monitor::{FloatMonitor, FloatMonitorConfig, FloatStatus, FloatVerdict, TrustedRanges};
pub use inspect::{InspectError, InspectReport, inspect};
pub use parity::{ParityOptions, ParityReport, ParitySummary};
pub use quantize::{QuantModel, quantize};
pub use write::write_bundle_atomic;
