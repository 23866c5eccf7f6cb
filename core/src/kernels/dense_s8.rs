//! Dense (fully connected) int8 layer: the parameter struct, the packed weight layout, and the
//! scalar reference kernel every SIMD path must equal bit for bit.
//!
//! `y[b][o] = clamp(requantize(bias[o] + sum_i w[o][i] * x[b][i], multiplier[o], shift[o]), lo, hi)`
//!
//! ## Weight layout (packed)
//! Rows are grouped in panels of [`PANEL_ROWS`] (= 16) output channels; columns in groups of
//! [`K_GROUP`] (= 4) inputs. A panel stores, for each column group, 16 rows x 4 bytes (64 bytes,
//! row-major inside the group), column groups in order; panels follow each other. Rows past
//! `out_dim` and columns past `in_dim` are zero. This is the operand order of `vpdpbusd` (one
//! 32-bit lane = 4 inputs of one output channel), so one 64-byte load feeds 16 channels on
//! AVX-512 and two 32-byte loads do on AVX2/AVX-VNNI. Only [`weights_len`], the kernels, the
//! loader's row-sum check and the exporter's `prepare::pack_weights` and
//! `prepare::fold_weight_sums` need to know it.

use super::requantize::requantize;

/// Output channels per weight panel.
pub const PANEL_ROWS: usize = 16;
/// Inputs per column group (one 32-bit lane of `vpdpbusd`).
pub const K_GROUP: usize = 4;
/// Bytes of one column group of one panel.
pub const GROUP_BYTES: usize = PANEL_ROWS * K_GROUP;

/// One dense layer. Plain slices; a loader checks them once with [`DenseParams::is_consistent`].
#[derive(Clone, Copy, Debug)]
pub struct DenseParams<'a> {
    /// Input width.
    pub in_dim: usize,
    /// Output width.
    pub out_dim: usize,
    /// Packed int8 weights, [`weights_len`]`(out_dim, in_dim)` bytes, values in `[-127, 127]`.
    pub weights: &'a [i8],
    /// Bias in accumulator units, `out_dim`.
    pub bias: &'a [i32],
    /// `sum_i w[o][i]` per channel (written by the exporter), `out_dim`. Checked at load; no
    /// current path reads it (the VNNI paths make the weights unsigned and subtract
    /// `128 * sum x` per row instead, the AVX2 path needs no correction).
    pub weight_sums: &'a [i32],
    /// Per-channel Q31 multiplier in `[2^30, 2^31)`, `out_dim`.
    pub multiplier: &'a [i32],
    /// Per-channel shift in `[-30, 31]`, `out_dim`.
    pub shift: &'a [i8],
    /// Output clamp (`lo = 0` is ReLU); within `[-128, 127]`.
    pub lo: i32,
    /// Upper output clamp.
    pub hi: i32,
}

impl DenseParams<'_> {
    /// Whether every slice has the length the shapes imply, the multipliers and shifts are in the
    /// documented ranges, the clamp is a non-empty int8 range and the weight sums match the
    /// weights. O(weights); for the loader, once. The kernels never rely on it for memory safety.
    pub fn is_consistent(&self) -> bool {
        let o = self.out_dim;
        let lens = self.weights.len() == weights_len(o, self.in_dim)
            && self.bias.len() == o
            && self.weight_sums.len() == o
            && self.multiplier.len() == o
            && self.shift.len() == o;
        let ranges = self.multiplier.iter().all(|&m| m >= super::requantize::MULTIPLIER_MIN)
            && self
                .shift
                .iter()
                .all(|s| (super::requantize::SHIFT_MIN..=super::requantize::SHIFT_MAX).contains(s))
            && -128 <= self.lo
            && self.lo <= self.hi
            && self.hi <= 127
            && self.weights.iter().all(|&w| w != i8::MIN);
        lens && ranges && weight_sums_match(self.weights, o, self.in_dim, self.weight_sums)
    }
}

pub(crate) fn weight_sums_match(packed: &[i8], out_dim: usize, in_dim: usize, sums: &[i32]) -> bool {
    let mut ok = true;
    for_each_row_sum(packed, out_dim, in_dim, |o, s| {
        ok &= sums.get(o) == Some(&s);
    });
    ok
}

/// Bytes of the packed weights of an `out_dim x in_dim` layer (rows rounded up to 16, columns to
/// 4). Saturates instead of overflowing.
pub const fn weights_len(out_dim: usize, in_dim: usize) -> usize {
    out_dim
        .div_ceil(PANEL_ROWS)
        .saturating_mul(PANEL_ROWS)
        .saturating_mul(in_dim.div_ceil(K_GROUP).saturating_mul(K_GROUP))
}

fn for_each_row_sum(packed: &[i8], out_dim: usize, in_dim: usize, mut f: impl FnMut(usize, i32)) {
    let groups = in_dim.div_ceil(K_GROUP);
    if groups == 0 {
        (0..out_dim).for_each(|o| f(o, 0));
        return;
    }
    // `groups * GROUP_BYTES` can wrap to 0 for absurd widths: the guard keeps `chunks_exact`
    // provably panic-free (the firmware link check).
    let panel_len = groups.wrapping_mul(GROUP_BYTES);
    if panel_len == 0 {
        return;
    }
    for (p, panel) in packed.chunks_exact(panel_len).enumerate() {
        let mut s = [0i32; PANEL_ROWS];
        for group in panel.chunks_exact(GROUP_BYTES) {
            for (lane, acc) in group.chunks_exact(K_GROUP).zip(s.iter_mut()) {
                *acc = acc.wrapping_add(lane.iter().map(|&w| w as i32).sum::<i32>());
            }
        }
        for (r, v) in s.into_iter().enumerate() {
            let o = p * PANEL_ROWS + r;
            if o < out_dim {
                f(o, v);
            }
        }
    }
}

/// The 16 dot products of one panel with one input row (zero-padded past `in_dim`).
#[inline(always)]
pub(crate) fn panel_dot(panel: &[i8], x: &[i8]) -> [i32; PANEL_ROWS] {
    let mut acc = [0i32; PANEL_ROWS];
    for (group, xs) in panel.chunks_exact(GROUP_BYTES).zip(x.chunks(K_GROUP)) {
        // Fixed-size operands (the tail group zero-padded) so the 16 lanes vectorise.
        let mut x4 = [0i32; K_GROUP];
        x4.iter_mut().zip(xs).for_each(|(d, &v)| *d = v as i32);
        for (lane, a) in group.chunks_exact(K_GROUP).zip(acc.iter_mut()) {
            let d: i32 = lane.iter().zip(x4).map(|(&w, v)| w as i32 * v).sum();
            *a = a.wrapping_add(d);
        }
    }
    acc
}

/// Calls `f(batch_row, output_row_chunk_of_panel, first_channel, dots)` per (row, panel).
#[inline(always)]
fn for_each_panel<T>(
    p: &DenseParams<'_>,
    input: &[i8],
    batch: usize,
    output: &mut [T],
    mut f: impl FnMut(&mut [T], usize, &[i32; PANEL_ROWS]),
) {
    if p.in_dim == 0 || p.out_dim == 0 {
        return;
    }
    let panel_len = p.in_dim.div_ceil(K_GROUP).wrapping_mul(GROUP_BYTES);
    if panel_len == 0 {
        return;
    }
    for (x, y) in input.chunks_exact(p.in_dim).zip(output.chunks_exact_mut(p.out_dim)).take(batch) {
        for ((panel, ys), first) in
            p.weights.chunks_exact(panel_len).zip(y.chunks_mut(PANEL_ROWS)).zip((0..).step_by(PANEL_ROWS))
        {
            f(ys, first, &panel_dot(panel, x));
        }
    }
}

/// Scalar reference: `output[b][o] = clamp(requantize(bias + w . x))` for `b < batch`.
///
/// `input` is `batch x in_dim` row-major, `output` `batch x out_dim`. Cost: `batch * out * in`
/// multiply-adds plus one requantization per output. Never allocates or panics; on inconsistent
/// shapes it writes fewer (or garbage) outputs but never out of bounds.
pub fn dense_s8_scalar(p: &DenseParams<'_>, input: &[i8], batch: usize, output: &mut [i8]) {
    let (lo, hi) = (p.lo, p.hi);
    for_each_panel(p, input, batch, output, |ys, first, dots| {
        let bias = p.bias.get(first..).unwrap_or(&[]);
        let mult = p.multiplier.get(first..).unwrap_or(&[]);
        let shift = p.shift.get(first..).unwrap_or(&[]);
        for ((((y, &d), &b), &m), &s) in ys.iter_mut().zip(dots).zip(bias).zip(mult).zip(shift) {
            *y = requantize(d.wrapping_add(b), m, s, lo, hi) as i8;
        }
    });
}

/// Scalar reference of the raw accumulators: `acc[b][o] = bias[o] + w[o] . x[b]` (wrapping i32),
/// no requantization; `acc` is `batch x out_dim`. Multipliers, shifts and the clamp are unused.
pub fn dense_s8_acc_scalar(p: &DenseParams<'_>, input: &[i8], batch: usize, acc: &mut [i32]) {
    for_each_panel(p, input, batch, acc, |ys, first, dots| {
        let bias = p.bias.get(first..).unwrap_or(&[]).iter();
        for ((y, &d), &b) in ys.iter_mut().zip(dots).zip(bias) {
            *y = d.wrapping_add(b);
        }
    });
}

/// Whether every slice is long enough for `batch` rows of this layer and the clamp is an int8
/// range: the precondition of the SIMD paths' unchecked loads. They run the scalar reference
/// otherwise (same results, still never out of bounds).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))] // the SIMD paths are x86-64 only
pub(crate) fn simd_shapes_ok(
    p: &DenseParams<'_>,
    input_len: usize,
    batch: usize,
    output_len: usize,
    acc: bool,
) -> bool {
    let (o, k) = (p.out_dim, p.in_dim);
    let per_channel =
        acc || (p.multiplier.len() >= o && p.shift.len() >= o && -128 <= p.lo && p.lo <= p.hi && p.hi <= 127);
    o > 0
        && k > 0
        && p.weights.len() >= weights_len(o, k)
        && p.bias.len() >= o
        && per_channel
        && batch.checked_mul(k).is_some_and(|n| n <= input_len)
        && batch.checked_mul(o).is_some_and(|n| n <= output_len)
}
