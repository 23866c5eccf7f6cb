//! Foresight's controller-side inference core.
//!
//! `#![no_std]`, no allocator, no panics on the tick path. See `docs/DESIGN.md` for the contract.
#![no_std]

pub mod bundle;
pub mod config;
pub mod format;
pub mod kernels;
pub mod monitor;
