//! Views: archived layers as kernel parameter structs. Infallible; after validation every slice
//! has the length the kernels need.
//!
//! The tick reads the archive's little-endian integer slices as native `&[i32]` / `&[u32]`: this
//! crate only builds for little-endian targets (a `compile_error!` in the module root), where
//! rend's `i32_le` (`#[repr(C, align(4))]` around an `i32`) has exactly the layout of `i32`.

use rkyv::rend::{i32_le, u32_le};

use crate::format::{ArchivedBank, ArchivedDense, ArchivedLayerNorm, ArchivedLstm, MODE_TABLE_LEN};
use crate::kernels::{DenseParams, KnnBank, LayerNormParams, LstmParams};

/// The native view of an archived little-endian `i32` slice.
pub(crate) fn native_i32(s: &[i32_le]) -> &[i32] {
    // SAFETY: this crate only compiles for little-endian targets (compile_error above), where
    // `i32_le` is `#[repr(C, align(4))] struct(i32)` holding the value in native byte order: same
    // size, alignment and bit validity as `i32`, so the cast slice covers exactly the same bytes.
    unsafe { core::slice::from_raw_parts(s.as_ptr().cast::<i32>(), s.len()) }
}

/// The native view of an archived little-endian `u32` slice.
pub(crate) fn native_u32(s: &[u32_le]) -> &[u32] {
    // SAFETY: as for `native_i32` (`u32_le` is `#[repr(C, align(4))] struct(u32)`).
    unsafe { core::slice::from_raw_parts(s.as_ptr().cast::<u32>(), s.len()) }
}

/// A dense layer's kernel view; `relu` selects the `[0, 127]` clamp.
pub(crate) fn dense<'a>(d: &'a ArchivedDense<'_>, relu: bool) -> DenseParams<'a> {
    DenseParams {
        in_dim: d.in_dim.to_native() as usize,
        out_dim: d.out_dim.to_native() as usize,
        weights: &d.weights,
        bias: native_i32(&d.bias),
        weight_sums: native_i32(&d.weight_sums),
        multiplier: native_i32(&d.multiplier),
        shift: &d.shift,
        lo: if relu { 0 } else { -128 },
        hi: 127,
    }
}

pub(crate) fn lstm<'a>(l: &'a ArchivedLstm<'_>) -> LstmParams<'a> {
    LstmParams {
        input_dim: l.in_dim.to_native() as usize,
        hidden: l.hidden.to_native() as usize,
        gates: dense(&l.gates, false),
    }
}

pub(crate) fn layer_norm<'a>(n: &'a ArchivedLayerNorm<'_>) -> LayerNormParams<'a> {
    LayerNormParams {
        dim: n.dim.to_native() as usize,
        multiplier: native_i32(&n.multiplier),
        shift: &n.shift,
        bias: native_i32(&n.bias),
        eps_term: n.eps_term.to_native(),
        lo: -128,
        hi: 127,
    }
}

pub(crate) fn knn_bank<'a>(b: &'a ArchivedBank<'_>) -> KnnBank<'a> {
    KnnBank {
        count: b.count.to_native() as usize,
        dim: b.dim.to_native() as usize,
        vectors: &b.vectors,
        sums: native_i32(&b.sums),
        inv_norm: native_u32(&b.inv_norm),
    }
}

static ZERO_TABLE: [u32; MODE_TABLE_LEN] = [0; MODE_TABLE_LEN];

/// A mode-weight table (validated to have 256 entries).
pub(crate) fn mode_table(t: &[u32_le]) -> &[u32; MODE_TABLE_LEN] {
    <&[u32; MODE_TABLE_LEN]>::try_from(native_u32(t)).unwrap_or(&ZERO_TABLE)
}
