//! kNN distance of int8 latents to the demo bank: mean over the `k` nearest bank vectors of
//! `2 - 2 cos`, in Q16.
//!
//! ## Bank stored form
//! Each bank vector `v` is stored as `round(127 v / max_i |v_i|)` (full int8 range, direction
//! kept) in the dense packed layout (as dense weights with `out_dim = count`, `in_dim = dim`),
//! with its row sum and `inv_norm = round(2^31 / |stored row|)`; the exporter writes it
//! (`prepare::bank_vector`, `prepare::pack_weights`, `prepare::fold_weight_sums`). The query is
//! not rounded: with `cos_j = (e . b_j) * inv_norm_j / (2^31 |e|)`, the ranking uses
//! `(e . b_j) * inv_norm_j` (the query norm is common), and `|e|` enters once per query through an
//! integer square root.

use super::dense_s8::{
    DenseParams, GROUP_BYTES, K_GROUP, PANEL_ROWS, dense_s8_acc_scalar, weight_sums_match, weights_len,
};
use super::isqrt::isqrt_u64;
use top_k::TopK;

// The x86-64 paths (`knn_with` over each path's dense kernel) and their SIMD top-k selection.
#[cfg(target_arch = "x86_64")]
mod paths;
#[cfg(target_arch = "x86_64")]
mod select_avx2;
mod top_k;

#[cfg(target_arch = "x86_64")]
pub use paths::{
    knn_distance_s8_amx, knn_distance_s8_avx2, knn_distance_s8_avx512vnni, knn_distance_s8_avxvnni,
};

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
    /// `round(2^31 / |stored row|)` per vector (0 for a zero vector), `count`; below `2^31`
    /// (the SIMD paths multiply them as signed 32-bit values).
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
            && self.inv_norm.iter().all(|&v| v <= i32::MAX as u32)
            && weight_sums_match(self.vectors, self.count, self.dim, self.sums)
    }
}

/// Right shift from a score `dot * inv_norm` to its stored i32 form. `|dot * inv_norm|` is at
/// most about `|e| 2^31` with `|e| <= 128 sqrt(dim)`, so shifting by `9 + ceil(ceil(log2 dim) /
/// 2)` leaves it below `2^30`; the shifted score still resolves the cosine to about 2^-18 of
/// `|e|`, far below the Q16 output step.
pub(crate) fn score_shift(dim: usize) -> u32 {
    let c = usize::BITS - dim.saturating_sub(1).leading_zeros();
    9 + c.div_ceil(2)
}

/// The Q16 mean distance of a query given its squared norm and the sum of its `n` best scores
/// (shifted by `shift`).
pub(crate) fn mean_distance(ee: u64, sum: i64, n: usize, shift: u32) -> u32 {
    // cos_sum in Q16 = S * 2^16 / (2^31 |e|) = 2 S / R with S = sum * 2^shift the unshifted
    // score sum and R = floor(|e| 2^16), so the distance 2 - 2 mean cos is 2 - 4 S / (n R).
    let r = isqrt_u64(ee << 32) as i64;
    let den = r * n as i64;
    if den <= 0 {
        return 2 * DISTANCE_ONE;
    }
    let num = sum.saturating_mul(1i64 << shift.min(32)).saturating_mul(4);
    // Round half up.
    let q = num.saturating_mul(2).saturating_add(den).checked_div_euclid(2 * den).unwrap_or(0);
    (2 * DISTANCE_ONE as i64).saturating_sub(q).clamp(0, 4 * DISTANCE_ONE as i64) as u32
}

/// Queries per block and bank vectors per chunk of the blocked kNN: the dot products of one
/// block and chunk (12 KiB of i32) live on the stack; 48 queries make four full 12-row tiles of
/// the dense kernels, so the short (64-input) products stay efficient.
///
/// `select` pushes each query's row of `dots` (`tops.len()` rows of `inv.len()`) into its top-k:
/// [`select_scalar`] or a SIMD form with the same result.
const QUERY_BLOCK: usize = 48;
const BANK_CHUNK: usize = 64;
static ZERO_BIAS: [i32; BANK_CHUNK] = [0; BANK_CHUNK];

/// The kNN over a dense accumulator kernel (`acc(params, input, batch, out)`): blocks of
/// `QUERY_BLOCK` (48) queries against chunks of `BANK_CHUNK` (64) bank vectors. Every path uses
/// this with its own dense kernel, so the paths agree bit for bit exactly when the dense kernels
/// do.
#[inline(always)]
fn knn_with(
    bank: &KnnBank<'_>,
    queries: &[i8],
    batch: usize,
    k: usize,
    out: &mut [u32],
    mut acc: impl FnMut(&DenseParams<'_>, &[i8], usize, &mut [i32]),
    mut select: impl FnMut(&mut [TopK], &[i32], &[u32], u32),
) {
    let dim = bank.dim;
    if dim == 0 || bank.count == 0 {
        return;
    }
    let shift = score_shift(dim);
    // Only the first `batch` queries count.
    let queries = queries.get(..batch.saturating_mul(dim)).unwrap_or(queries);
    let panel_len = dim.div_ceil(K_GROUP) * GROUP_BYTES;
    let chunk_bytes = panel_len.wrapping_mul(BANK_CHUNK / PANEL_ROWS);
    let block_len = QUERY_BLOCK.wrapping_mul(dim);
    // Zero only for absurd widths; the guards keep `chunks` provably panic-free.
    if chunk_bytes == 0 || block_len == 0 {
        return;
    }
    let mut dots = [0i32; QUERY_BLOCK * BANK_CHUNK];
    let blocks = queries.chunks(block_len).zip(out.chunks_mut(QUERY_BLOCK));
    for (qb, ob) in blocks {
        let nq = (qb.len() / dim).min(ob.len());
        let mut tops: [TopK; QUERY_BLOCK] = core::array::from_fn(|_| TopK::new(k.min(bank.count)));
        let chunks = bank.vectors.chunks(chunk_bytes).zip(bank.inv_norm.chunks(BANK_CHUNK));
        for ((vectors, inv), first) in chunks.zip((0..).step_by(BANK_CHUNK)) {
            let nc = inv.len();
            if nc == 0 {
                continue;
            }
            let view = DenseParams {
                in_dim: dim,
                out_dim: nc,
                weights: vectors,
                bias: ZERO_BIAS.get(..nc).unwrap_or(&[]),
                weight_sums: bank.sums.get(first..).unwrap_or(&[]),
                multiplier: &[],
                shift: &[],
                lo: -128,
                hi: 127,
            };
            let d = dots.get_mut(..nq * nc).unwrap_or(&mut []);
            acc(&view, qb, nq, d);
            select(tops.get_mut(..nq).unwrap_or(&mut []), d, inv, shift);
        }
        for ((q, o), top) in qb.chunks_exact(dim).zip(ob.iter_mut()).zip(&tops).take(nq) {
            let ee: u64 = q.iter().map(|&v| (v as i64 * v as i64) as u64).sum();
            let (sum, n) = top.sum();
            *o = mean_distance(ee, sum, n, shift);
        }
    }
}

/// Scalar reference: for each of `batch` queries (`batch x dim` int8, any scale), the mean over
/// its `k` (`1..=16`, at most `count`) nearest bank vectors of `2 - 2 cos`, in Q16 (0 ..= 4.0).
/// A zero query gets 2.0. Cost: `batch * count * dim` MACs plus a `k`-insertion per bank vector
/// (a fixed compare network); about 16 KiB of stack. Never allocates or panics.
pub fn knn_distance_s8_scalar(bank: &KnnBank<'_>, queries: &[i8], batch: usize, k: usize, out: &mut [u32]) {
    knn_with(bank, queries, batch, k, out, dense_s8_acc_scalar, select_scalar)
}

/// The scalar top-k update of a block (see [`knn_with`]).
fn select_scalar(tops: &mut [TopK], dots: &[i32], inv: &[u32], shift: u32) {
    if inv.is_empty() {
        return;
    }
    for (t, row) in tops.iter_mut().zip(dots.chunks_exact(inv.len())) {
        t.push_row(row, inv, shift);
    }
}
