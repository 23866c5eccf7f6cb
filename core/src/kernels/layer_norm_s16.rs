//! LayerNorm over i16 rows (the residual sum `x + r` of two int8 tensors at one scale), int8 out.
//!
//! Per row of width `n`: `S = sum x`, `d_i = n x_i - S` (exact), `V = sum d_i^2` (exact),
//! `z'_i = d_i / sqrt(V + eps_term)` in Q24 with an integer inverse square root (31 bits;
//! deterministic, no libm). Since `(x_i - mean) / sqrt(var + eps) = sqrt(n) z'_i` when
//! `eps_term = n^3 eps / s_in^2`, the per-channel `gamma_c sqrt(n) / (2^24 s_out)` is one
//! requantization multiplier and `beta_c / s_out` an output bias:
//! `y = clamp(requantize(z'_q24, m_c, shift_c) + bias_c, lo, hi)`.
//! The exporter computes these from float parameters (its `prepare::layer_norm_fold`).

use super::isqrt::isqrt_u64;

/// One LayerNorm.
#[derive(Clone, Copy, Debug)]
pub struct LayerNormParams<'a> {
    /// Row width `n`.
    pub dim: usize,
    /// Per-channel multiplier (sign of gamma included; 0 for gamma = 0), `dim`.
    pub multiplier: &'a [i32],
    /// Per-channel shift in `[-30, 31]`, `dim`.
    pub shift: &'a [i8],
    /// Per-channel output bias `round(beta / s_out)`, `dim`.
    pub bias: &'a [i32],
    /// `round(n^3 * eps / s_in^2)`, in the units of `sum d^2`.
    pub eps_term: u64,
    /// Output clamp, within `[-128, 127]`.
    pub lo: i32,
    /// Upper output clamp.
    pub hi: i32,
}

impl LayerNormParams<'_> {
    /// Slice lengths match `dim`, shifts in range, clamp an int8 range (for the loader).
    pub fn is_consistent(&self) -> bool {
        self.dim > 0
            && self.multiplier.len() == self.dim
            && self.shift.len() == self.dim
            && self.bias.len() == self.dim
            && self.shift.iter().all(|s| (-30..=31).contains(s))
            && -128 <= self.lo
            && self.lo <= self.hi
            && self.hi <= 127
    }
}

/// Scale of the normalised value `z'` the multipliers apply to: `2^-24`.
pub const NORMALIZED_SHIFT: u32 = 24;

/// The per-row factors of the normalisation: `S = sum x`, the inverse square root `inv` of the
/// row's `V + eps_term` (below 2^31) and the shift `sh` (with `half = 2^(sh-1)`) that takes
/// `d_i * inv` to `z'` in Q24.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RowScale {
    pub(crate) sum: i32,
    pub(crate) inv: i64,
    pub(crate) sh: u32,
    pub(crate) half: i64,
}

/// `d_i = n x_i - S`: exact in i32 for residual sums (|x| <= 256, n <= 2^21), wrapping (garbage,
/// no panic) beyond. Every product of it below is i32 x i32 -> i64.
#[inline(always)]
pub(crate) fn deviation(n32: i32, sum: i32, xi: i16) -> i64 {
    n32.wrapping_mul(xi as i32).wrapping_sub(sum) as i64
}

/// `S = sum x` (wrapping i32).
#[inline(always)]
pub(crate) fn row_sum(x: &[i16]) -> i32 {
    x.iter().fold(0i32, |a, &v| a.wrapping_add(v as i32))
}

/// The row's factors from `S` and `V = sum d_i^2` (wrapping u64): one 32-step integer square
/// root and one division.
#[inline(always)]
pub(crate) fn row_scale(eps_term: u64, sum: i32, v: u64) -> RowScale {
    let q = v.saturating_add(eps_term).min((1u64 << 62) - 1);
    // Normalise q << 2a into [2^60, 2^62): sqrt r in [2^30, 2^31), inverse 2^61 / r in
    // (2^30, 2^31], kept below 2^31 so that it is an i32 factor. No branch: q = 0 gives
    // a = 31 and an inverse that multiplies only zeros (every d_i is 0).
    let a = q.leading_zeros().saturating_sub(2) / 2;
    let r = isqrt_u64(q << (2 * a)).max(1);
    let inv = ((1u64 << 61) / r).min(i32::MAX as u64) as i64;
    let sh = 61 - NORMALIZED_SHIFT - a;
    RowScale { sum, inv, sh, half: 1i64 << (sh - 1) }
}

/// One output: `z'_i` in Q24, requantized by channel `(m, shift)`, plus `b`, clamped.
#[inline(always)]
#[allow(clippy::too_many_arguments)] // the element's inputs, all scalars
pub(crate) fn normalize(n32: i32, rs: RowScale, xi: i16, m: i32, shift: i8, b: i32, lo: i32, hi: i32) -> i8 {
    // |z| <= 2^24 since |d_i| <= sqrt(V); the cast only truncates garbage.
    let z = ((deviation(n32, rs.sum, xi) * rs.inv + rs.half) >> rs.sh) as i32;
    let r = 31 + shift.clamp(-30, 31) as i64;
    let q = (z as i64 * m as i64 + (1i64 << (r - 1))) >> r;
    (q + b as i64).max(lo as i64).min(hi as i64) as i8
}

/// `output[b] = LayerNorm(input[b])` for `b < batch` (`batch x dim` both). Inputs are meant to be
/// residual sums (`|x| <= 256`); larger values saturate to garbage but never panic. Cost per row:
/// two passes of a few integer ops per element, one 32-step integer square root, one division.
/// Portable integer code, the reference of [`layer_norm_s16_avx2`](super::layer_norm_s16_avx2)
/// and [`layer_norm_s16_avx512`](super::layer_norm_s16_avx512), which
/// [`Kernels::layer_norm_s16`](super::Kernels::layer_norm_s16) runs on those paths.
#[inline(always)]
pub fn layer_norm_s16(p: &LayerNormParams<'_>, input: &[i16], batch: usize, output: &mut [i8]) {
    let n = p.dim;
    if n == 0 {
        return;
    }
    let n32 = n as i32;
    for (x, y) in input.chunks_exact(n).zip(output.chunks_exact_mut(n)).take(batch) {
        let s = row_sum(x);
        let v = x.iter().fold(0u64, |acc, &xi| {
            let d = deviation(n32, s, xi);
            acc.wrapping_add((d * d) as u64)
        });
        let rs = row_scale(p.eps_term, s, v);
        let (Some(m), Some(shift), Some(bias)) = (p.multiplier.get(..n), p.shift.get(..n), p.bias.get(..n))
        else {
            return;
        };
        // Plain equal-length slices and branch-free lane math, so the loop vectorises.
        for ((((yo, &xi), &m), &shift), &b) in y.iter_mut().zip(x).zip(m).zip(shift).zip(bias) {
            *yo = normalize(n32, rs, xi, m, shift, b, p.lo, p.hi);
        }
    }
}
