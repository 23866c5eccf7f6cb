//! Foresight's controller-side inference core.
//!
//! `#![no_std]`, no allocator, no panics on the tick path. See `docs/DESIGN.md` for the contract.
#![no_std]

pub mod config;
