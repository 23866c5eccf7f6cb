//! The `k` best scores of one query as a fixed compare network ([`TopK`], the scalar form of
//! the selection; `select_avx2` is its SIMD form).

use super::KNN_MAX_K;

/// The stored form of one score: `floor(dot * inv_norm / 2^shift)` (the low 32 bits of the
/// arithmetic shift; exact for every validated bank).
#[inline(always)]
fn key(dot: i32, inv: u32, shift: u32) -> i32 {
    ((dot as i64 * inv as i64) >> shift) as i32
}

/// The k best (shifted) scores so far, ascending in `best[..width]` (`width` = 8 when `k <= 8`,
/// else 16; the top `k` are the last `k`), fixed capacity. Empty slots hold `i32::MIN` (below any
/// score, which stays within `+-2^30`), so after `k` pushes the top `k` are real scores.
///
/// A push is a fixed compare network, not an insertion that stops early: for ascending `b` and
/// a score `s`, `b'_j = min(max(s, b_j), b_{j+1})` (with `b_width = +inf`) drops the smallest
/// and keeps the order. Every push costs the same instructions whatever the scores, so the
/// tick's instruction count does not depend on its inputs; only values are kept, so ties cannot
/// make paths differ. The top `k` slots depend only on themselves and the scores, which is what
/// lets the SIMD form keep just those.
#[derive(Clone, Copy)]
pub(crate) struct TopK {
    pub(super) best: [i32; KNN_MAX_K],
    pub(super) k: usize,
}

/// Slots of the narrow form.
pub(super) const NARROW: usize = 8;

impl TopK {
    pub(crate) fn new(k: usize) -> Self {
        Self { best: [i32::MIN; KNN_MAX_K], k: k.clamp(1, KNN_MAX_K) }
    }

    /// Pushes the scores of `dots[i]` and `inv[i]` for every `i` (scalar form of the network).
    #[inline(always)]
    pub(crate) fn push_row(&mut self, dots: &[i32], inv: &[u32], shift: u32) {
        if self.k > NARROW {
            push_row_network(&mut self.best, dots, inv, shift);
        } else if let Some(b) = self.best.first_chunk_mut::<NARROW>() {
            push_row_network(b, dots, inv, shift);
        }
    }

    /// Sum of the top `k` scores and how many of them are real (`k` once `k` scores were pushed).
    pub(crate) fn sum(&self) -> (i64, usize) {
        let width = if self.k > NARROW { KNN_MAX_K } else { NARROW };
        let top = self.best.get(width.saturating_sub(self.k)..width).unwrap_or(&[]);
        top.iter().fold((0i64, 0usize), |(s, n), &v| {
            let real = v != i32::MIN;
            (s + if real { v as i64 } else { 0 }, n + real as usize)
        })
    }
}

/// The compare network over `W` ascending slots held in locals (so they live in registers).
#[inline(always)]
fn push_row_network<const W: usize>(slots: &mut [i32; W], dots: &[i32], inv: &[u32], shift: u32) {
    let mut b = *slots;
    for (&d, &w) in dots.iter().zip(inv) {
        let s = key(d, w, shift);
        for j in 0..W {
            let up = if j + 1 < W { b[j + 1] } else { i32::MAX };
            b[j] = s.max(b[j]).min(up);
        }
    }
    *slots = b;
}
