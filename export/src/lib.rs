//! Host-side half of the bundle format: float weights in, a validated int8 bundle out.

pub mod bank;
pub mod calibrate;
pub mod draws;
pub mod float_model;
pub mod float_monitor;
pub mod write;

pub use bank::{DemoBank, build_bank};
pub use calibrate::{Calibration, CalibrationData, CalibrationEpisode, CalibrationOptions, RangeMethod, calibrate};
pub use float_model::{FloatModel, ModelDims};
pub use float_monitor::{FloatMonitor, FloatMonitorConfig, FloatStatus, FloatVerdict, TrustedRanges};
pub use write::write_bundle_atomic;
