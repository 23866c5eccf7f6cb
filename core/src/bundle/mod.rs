//! Loading a bundle: every check the tick relies on, once, with a precise error.
//!
//! [`Bundle::load`] checks, in order: the file layout (magic, header length, header CRC, format
//! version, header decode, zero padding, exact total length), the alignment of the payload, the
//! payload CRC, rkyv's structural validation (`rkyv::api::low::access`, bytecheck: every offset
//! and length inside the buffer, UTF-8 names), and then every semantic fact of `docs/DESIGN.md`:
//! each layer's shapes against the next, slice lengths against the kernels' packed layouts, row
//! sums, multipliers and shifts in range, finite positive scales, trusted ranges, bank size and
//! `k`, the rollout budget against the caller's [`Limits`] and the fixed capacities of the gate
//! and the OOD smoothing. After `Ok`, the tick cannot fail.
//!
//! ## Byte order and alignment
//! The payload is an rkyv archive with `little_endian` and `pointer_width_32` pinned in the
//! workspace (identical bytes on a 64-bit host and a 32-bit MCU). rkyv needs the payload at a
//! 16-byte aligned address; the layout puts it at a multiple of 16 from the file start, so the
//! *file* must be loaded 16-aligned: use [`AlignedBundle`] (or [`crate::include_bundle!`]) for
//! `include_bytes!` data and a 16-aligned buffer for data read into RAM. A misaligned slice is
//! rejected with [`LoadError::Misaligned`] (never undefined behaviour).
//! The tick reads the archive's little-endian integer slices in place (`views`): this crate only
//! builds for little-endian targets (the `compile_error!` below).
//!
//! One file an idea: [`layout`] (the file layout and [`AlignedBundle`]), [`load`] (the
//! [`Bundle`] and its [`Limits`]), [`errors`] (the error taxonomy), [`shapes`] (sizes derived at
//! load), `validate` (the semantic checks) and `views` (archived layers as kernel parameters).

#[cfg(not(target_endian = "little"))]
compile_error!(
    "foresight-core reads little-endian bundle archives in place: big-endian targets are not supported"
);

pub mod errors;
pub mod layout;
pub mod load;
pub mod shapes;
mod validate;
mod views;

pub use errors::{LoadError, Part, Problem, Tensor};
pub use layout::AlignedBundle;
pub use load::{Bundle, Limits};
pub use shapes::Shape;
pub(crate) use views::{dense, knn_bank, layer_norm, lstm, mode_table, native_i32, native_u32};
