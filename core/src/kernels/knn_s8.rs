//! kNN distance of int8 latents to the demo bank: mean over the `k` nearest bank vectors of
//! `2 - 2 cos`, in Q16.
//!
//! ## Bank stored form
//! Each bank vector `v` is stored as `round(127 v / max_i |v_i|)` (full int8 range, direction
//! kept) in the dense packed layout ([`pack_weights`](super::pack_weights) with `out_dim =
//! count`, `in_dim = dim`), with its row sum ([`fold_weight_sums`](super::fold_weight_sums)) and
//! `inv_norm = round(2^31 / |stored row|)` ([`bank_vector`]). The query is not rounded: with
//! `cos_j = (e . b_j) * inv_norm_j / (2^31 |e|)`, the ranking uses `(e . b_j) * inv_norm_j` (the
//! query norm is common), and `|e|` enters once per query through an integer square root.

use super::dense_s8::{PANEL_ROWS, panel_dot, weight_sums_match, weights_len};
use super::isqrt::isqrt_u64;

/// Largest supported `k`.
pub const KNN_MAX_K: usize = 16;
/// Fixed point of the returned distance: `value / 2^16` (so `2.0` is `131072`).
pub const DISTANCE_ONE: u32 = 1 << 16;

/// The demo bank in its stored form.
#[derive(Clone, Copy, Debug)]
pub struct KnnBank<'a> {
    /// Number of vectors.
    pub count: usize,
    /// Latent width.
    pub dim: usize,
    /// Packed vectors, `weights_len(count, dim)` bytes.
    pub vectors: &'a [i8],
    /// Row sums of the stored vectors, `count`.
    pub sums: &'a [i32],
    /// `round(2^31 / |stored row|)` per vector (0 for a zero vector), `count`.
    pub inv_norm: &'a [u32],
}

impl KnnBank<'_> {
    /// Lengths agree, sums match (for the loader, once).
    pub fn is_consistent(&self) -> bool {
        self.count > 0
            && self.dim > 0
            && self.inv_norm.len() == self.count
            && self.sums.len() == self.count
            && self.vectors.len() == weights_len(self.count, self.dim)
            && self.vectors.iter().all(|&v| v != i8::MIN)
            && weight_sums_match(self.vectors, self.count, self.dim, self.sums)
    }
}

/// Host side: the stored form of one float bank vector. Writes `row` (`v.len()` bytes) and
/// returns `inv_norm`. A zero (or non-finite) vector is stored as zeros with `inv_norm = 0`
/// (cosine 0 to everything).
pub fn bank_vector(v: &[f32], row: &mut [i8]) -> u32 {
    let max = v.iter().fold(0.0f64, |m, &x| m.max((x as f64).abs()));
    if !(max.is_finite() && max > 0.0) {
        row.iter_mut().for_each(|r| *r = 0);
        return 0;
    }
    let mut ss = 0u64;
    for (r, &x) in row.iter_mut().zip(v) {
        let q = libm::round(x as f64 * 127.0 / max).clamp(-127.0, 127.0) as i8;
        *r = q;
        ss += (q as i64 * q as i64) as u64;
    }
    if ss == 0 {
        return 0;
    }
    libm::round(2147483648.0 / libm::sqrt(ss as f64)) as u32
}

/// The k best scores so far, ascending in `best[KNN_MAX_K - k..]`, fixed capacity.
pub(crate) struct TopK {
    best: [i64; KNN_MAX_K],
    k: usize,
    len: usize,
}

impl TopK {
    pub(crate) fn new(k: usize) -> Self {
        Self {
            best: [i64::MIN; KNN_MAX_K],
            k: k.clamp(1, KNN_MAX_K),
            len: 0,
        }
    }

    #[inline(always)]
    pub(crate) fn push(&mut self, s: i64) {
        let Some(w) = self.best.get_mut(KNN_MAX_K - self.k..) else {
            return;
        };
        let Some(first) = w.first_mut() else { return };
        if self.len < self.k {
            self.len += 1;
        } else if s <= *first {
            return;
        }
        // Replace the minimum and bubble it up (k <= 16: a few compares).
        *first = s;
        for j in 1..w.len() {
            if w[j - 1] > w[j] {
                w.swap(j - 1, j);
            } else {
                break;
            }
        }
    }

    /// Sum of the kept scores and how many there are.
    pub(crate) fn sum(&self) -> (i64, usize) {
        let n = self.len.min(self.k);
        let top = self.best.get(KNN_MAX_K - n..).unwrap_or(&[]);
        (top.iter().sum(), n)
    }
}

/// The Q16 mean distance of a query given its squared norm and the sum of its `n` best scores.
pub(crate) fn mean_distance(ee: u64, sum: i64, n: usize) -> u32 {
    // cos_sum in Q16 = sum * 2^16 / (2^31 |e|) = 2 sum / R with R = floor(|e| 2^16), so the
    // distance 2 - 2 mean cos is 2 - 4 sum / (n R).
    let r = isqrt_u64(ee << 32) as i64;
    let den = r * n as i64;
    if den <= 0 {
        return 2 * DISTANCE_ONE;
    }
    let num = sum.saturating_mul(4);
    // Round half up.
    let q = num
        .saturating_mul(2)
        .saturating_add(den)
        .checked_div_euclid(2 * den)
        .unwrap_or(0);
    (2 * DISTANCE_ONE as i64)
        .saturating_sub(q)
        .clamp(0, 4 * DISTANCE_ONE as i64) as u32
}

/// Scalar reference: for each of `batch` queries (`batch x dim` int8, any scale), the mean over
/// its `k` (`1..=16`, at most `count`) nearest bank vectors of `2 - 2 cos`, in Q16 (0 ..= 4.0).
/// A zero query gets 2.0. Cost: `batch * count * dim` MACs plus a `k`-insertion per bank vector;
/// no scratch. Never allocates or panics.
pub fn knn_distance_s8_scalar(
    bank: &KnnBank<'_>,
    queries: &[i8],
    batch: usize,
    k: usize,
    out: &mut [u32],
) {
    if bank.dim == 0 || bank.count == 0 {
        return;
    }
    let panel_len = bank.dim.div_ceil(4) * 64;
    for (q, o) in queries
        .chunks_exact(bank.dim)
        .zip(out.iter_mut())
        .take(batch)
    {
        let mut top = TopK::new(k.min(bank.count));
        for (panel, inv) in bank
            .vectors
            .chunks_exact(panel_len)
            .zip(bank.inv_norm.chunks(PANEL_ROWS))
        {
            let dots = panel_dot(panel, q);
            for (&dot, &w) in dots.iter().zip(inv) {
                top.push(dot as i64 * w as i64);
            }
        }
        let ee: u64 = q.iter().map(|&v| (v as i64 * v as i64) as u64).sum();
        let (sum, n) = top.sum();
        *o = mean_distance(ee, sum, n);
    }
}

/// kNN distances on the fastest path compiled in, bit-identical to [`knn_distance_s8_scalar`].
#[inline]
pub fn knn_distance_s8(
    bank: &KnnBank<'_>,
    queries: &[i8],
    batch: usize,
    k: usize,
    out: &mut [u32],
) {
    knn_distance_s8_scalar(bank, queries, batch, k, out)
}
