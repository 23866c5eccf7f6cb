//! Foresight's controller-side inference core.
//!
//! `#![no_std]`, no allocator, no panics on the tick path. See `docs/DESIGN.md` for the contract.
//!
//! - [`format`]: the bundle format (header, file layout, payload types), shared with the exporter.
//! - [`bundle`]: [`bundle::Bundle::load`], the one place where a bundle is validated.
//! - [`monitor`]: [`monitor::Monitor`], one tick (`step`, or `begin` + `advance`) in caller memory.
//! - [`kernels`]: the int8 kernels, pure functions over flat slices; [`kernels::Kernels`] picks
//!   the SIMD path at run time (CPUID), so one build runs on any x86-64 CPU.
//! - [`config`]: the monitor's hyperparameters and their defaults.
#![no_std]

pub mod bundle;
pub mod config;
pub mod format;
pub mod kernels;
pub mod monitor;

pub use bundle::{AlignedBundle, Bundle, Limits, LoadError};
pub use config::MonitorConfig;
pub use monitor::{Monitor, Reason, Verdict};
