//! The float (f32) reference monitor: the whole tick of `docs/DESIGN.md` over a
//! [`FloatModel`](crate::FloatModel).
//!
//! Same structure as the core's tick and exactly the same random draws (the draws come from
//! [`crate::draws`], which uses the core's PRNG, counter layout, purposes and gaussian table), so
//! that the difference between this monitor and the int8 core is quantization error alone, plus
//! the few mode picks whose uniform falls between the float and the int8 cumulative weights.
//!
//! Cost: the `N` futures of a tick advance together, so every layer is one f32 matrix product
//! over the batch of futures (nalgebra's `gemm`, which runs `matrixmultiply`'s sgemm);
//! element-wise steps are plain loops. It is a reference and a host-side tool, not the product,
//! but it is fast enough to shadow whole episodes.
//!
//! - [`layers`]: the f32 layers over batches of rows (linear, LayerNorm, LSTM cell).
//! - [`nets`]: the four networks as [`FloatNets`].
//! - [`monitor`]: [`FloatMonitor`], the tick (imagination, kNN, classifier, smoothing, gate).
//! - [`trace`]: what a [`Recorder`] receives of every layer application.
//! - [`verdict`]: the monitor's configuration and verdict types.

pub mod layers;
pub mod monitor;
pub mod nets;
pub mod trace;
pub mod verdict;

pub use layers::{argmax, dot, l2_normalised, lstm_cells, lstm_step, softplus};
pub use monitor::FloatMonitor;
pub use nets::FloatNets;
pub use trace::{NoRecord, Recorder, Trace, TraceEntry};
pub use verdict::{FloatMonitorConfig, FloatStatus, FloatVerdict, TrustedRanges};
