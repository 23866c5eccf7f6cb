//! Prepare: the constants the core's kernels read, computed once on the host from float values
//! (the TFLM "Prepare" step, kept out of the controller's `no_std` core). Each function writes
//! the stored form the matching kernel's documentation describes; the core only checks them at
//! load.
//!
//! - [`multiplier`]: a real scale as the core's `(multiplier, shift)` pair.
//! - [`pack`]: row-major int8 weights into the dense kernels' panel layout, and their row sums.
//! - [`layer_norm`]: float LayerNorm parameters folded into integer ones.
//! - [`bank_vector`]: one float demo-bank vector in its stored form.
//! - [`mode_table`]: the mode-weight table of a mixture head's logit scale.

pub mod bank_vector;
pub mod layer_norm;
pub mod mode_table;
pub mod multiplier;
pub mod pack;

pub use bank_vector::bank_vector;
pub use layer_norm::layer_norm_fold;
pub use mode_table::mode_weight_table;
pub use multiplier::quantize_multiplier;
pub use pack::{fold_weight_sums, pack_weights, pack_with_sums};
