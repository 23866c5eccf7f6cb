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

use super::dense_s8::{
    DenseParams, GROUP_BYTES, K_GROUP, PANEL_ROWS, dense_s8_acc, dense_s8_acc_scalar, weight_sums_match,
    weights_len,
};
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

/// The k best scores so far, ascending in `best[..width]` (`width` = 8 when `k <= 8`, else 16;
/// the top `k` are the last `k`), fixed capacity. Empty slots hold `i64::MIN` (below any score:
/// `|dot * inv_norm| < 2^62`), so after `k` pushes the top `k` are real scores.
///
/// A push is a fixed compare network, not an insertion that stops early: for ascending `b` and
/// a score `s`, `b'_j = min(max(s, b_j), b_{j+1})` (with `b_width = +inf`) drops the smallest
/// and keeps the order. Every push costs the same instructions whatever the scores, so the
/// tick's instruction count does not depend on its inputs; only values are kept, so ties cannot
/// make paths differ.
#[derive(Clone, Copy)]
pub(crate) struct TopK {
    best: [i64; KNN_MAX_K],
    k: usize,
}

/// Slots of the narrow form (one 512-bit register of i64).
const NARROW: usize = 8;

impl TopK {
    pub(crate) fn new(k: usize) -> Self {
        Self { best: [i64::MIN; KNN_MAX_K], k: k.clamp(1, KNN_MAX_K) }
    }

    /// The narrow form's slots, when `k` fits in them.
    #[inline(always)]
    fn narrow(&mut self) -> Option<&mut [i64; NARROW]> {
        if self.k > NARROW {
            return None;
        }
        self.best.first_chunk_mut::<NARROW>()
    }

    /// Pushes `dots[i] * inv[i]` for every `i` (scalar form of the network).
    #[inline(always)]
    pub(crate) fn push_row(&mut self, dots: &[i32], inv: &[u32]) {
        match self.narrow() {
            Some(b) => push_row_network(b, dots, inv),
            None => push_row_network(&mut self.best, dots, inv),
        }
    }

    /// Sum of the top `k` scores and how many of them are real (`k` once `k` scores were pushed).
    pub(crate) fn sum(&self) -> (i64, usize) {
        let width = if self.k > NARROW { KNN_MAX_K } else { NARROW };
        let top = self.best.get(width.saturating_sub(self.k)..width).unwrap_or(&[]);
        top.iter().fold((0i64, 0usize), |(s, n), &v| {
            let real = v != i64::MIN;
            (s.wrapping_add(if real { v } else { 0 }), n + real as usize)
        })
    }
}

/// The compare network over `W` ascending slots held in locals (so they live in registers).
#[inline(always)]
fn push_row_network<const W: usize>(slots: &mut [i64; W], dots: &[i32], inv: &[u32]) {
    let mut b = *slots;
    for (&d, &w) in dots.iter().zip(inv) {
        let s = d as i64 * w as i64;
        for j in 0..W {
            let up = if j + 1 < W { b[j + 1] } else { i64::MAX };
            b[j] = s.max(b[j]).min(up);
        }
    }
    *slots = b;
}

/// Queries whose networks [`push_rows_avx512`] runs side by side.
const LANES: usize = 8;

/// AVX-512 form of the narrow network, eight queries at a time (eight independent dependency
/// chains, always all eight: a short group computes throw-away chains rather than branching): per
/// score a broadcast max, a lane shift (`valignq`) and a min on one register. Bit-identical to
/// [`push_row_network`] (exact integer max/min of the same values).
///
/// # Safety
/// The CPU must support `avx512f`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn push_rows_avx512(tops: &mut [TopK], dots: &[i32], inv: &[u32]) {
    use core::arch::x86_64::*;
    let nc = inv.len();
    if nc == 0 || nc > BANK_CHUNK || tops.iter().any(|t| t.k > NARROW) {
        select_scalar(tops, dots, inv);
        return;
    }
    let mut scores = [[0i64; BANK_CHUNK]; LANES];
    let top = _mm512_set1_epi64(i64::MAX);
    for (group, rows) in tops.chunks_mut(LANES).zip(dots.chunks(LANES * nc)) {
        // Scores of the group's rows (plain loops, vectorised by the compiler); rows past the
        // group keep stale values whose chains are discarded.
        for (sc, row) in scores.iter_mut().zip(rows.chunks_exact(nc)) {
            for ((o, &d), &w) in sc.iter_mut().zip(row).zip(inv) {
                *o = d as i64 * w as i64;
            }
        }
        let mut b = [_mm512_set1_epi64(i64::MIN); LANES];
        for (r, t) in b.iter_mut().zip(group.iter()) {
            // SAFETY: each `best` is 16 i64; the first 8 are the narrow slots.
            *r = unsafe { _mm512_loadu_si512(t.best.as_ptr().cast()) };
        }
        for i in 0..nc {
            for (r, sc) in b.iter_mut().zip(&scores) {
                let s = _mm512_set1_epi64(sc.get(i).copied().unwrap_or(0));
                let up = _mm512_alignr_epi64::<1>(top, *r);
                *r = _mm512_min_epi64(_mm512_max_epi64(s, *r), up);
            }
        }
        for (r, t) in b.iter().zip(group.iter_mut()) {
            // SAFETY: as above.
            unsafe { _mm512_storeu_si512(t.best.as_mut_ptr().cast(), *r) };
        }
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
    let q = num.saturating_mul(2).saturating_add(den).checked_div_euclid(2 * den).unwrap_or(0);
    (2 * DISTANCE_ONE as i64).saturating_sub(q).clamp(0, 4 * DISTANCE_ONE as i64) as u32
}

/// Queries per block and bank vectors per chunk of the blocked kNN: the dot products of one
/// block and chunk (4 KiB of i32) live on the stack.
///
/// `select` pushes each query's row of `dots` (`tops.len()` rows of `inv.len()`) into its top-k:
/// [`select_scalar`] or a SIMD form with the same result.
const QUERY_BLOCK: usize = 16;
const BANK_CHUNK: usize = 64;
static ZERO_BIAS: [i32; BANK_CHUNK] = [0; BANK_CHUNK];

/// The kNN over a dense accumulator kernel (`acc(params, input, batch, out)`): blocks of 16
/// queries against chunks of 64 bank vectors. Every path uses this with its own dense kernel, so
/// the paths agree bit for bit exactly when the dense kernels do.
#[inline(always)]
fn knn_with(
    bank: &KnnBank<'_>,
    queries: &[i8],
    batch: usize,
    k: usize,
    out: &mut [u32],
    mut acc: impl FnMut(&DenseParams<'_>, &[i8], usize, &mut [i32]),
    mut select: impl FnMut(&mut [TopK], &[i32], &[u32]),
) {
    let dim = bank.dim;
    if dim == 0 || bank.count == 0 {
        return;
    }
    // Only the first `batch` queries count.
    let queries = queries.get(..batch.saturating_mul(dim)).unwrap_or(queries);
    let panel_len = dim.div_ceil(K_GROUP) * GROUP_BYTES;
    let chunk_bytes = panel_len.wrapping_mul(BANK_CHUNK / PANEL_ROWS);
    // Zero only for absurd widths; the guards keep `chunks` provably panic-free.
    if chunk_bytes == 0 {
        return;
    }
    let mut dots = [0i32; QUERY_BLOCK * BANK_CHUNK];
    let blocks = queries.chunks(QUERY_BLOCK * dim).zip(out.chunks_mut(QUERY_BLOCK));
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
            select(tops.get_mut(..nq).unwrap_or(&mut []), d, inv);
        }
        for ((q, o), top) in qb.chunks_exact(dim).zip(ob.iter_mut()).zip(&tops).take(nq) {
            let ee: u64 = q.iter().map(|&v| (v as i64 * v as i64) as u64).sum();
            let (sum, n) = top.sum();
            *o = mean_distance(ee, sum, n);
        }
    }
}

/// Scalar reference: for each of `batch` queries (`batch x dim` int8, any scale), the mean over
/// its `k` (`1..=16`, at most `count`) nearest bank vectors of `2 - 2 cos`, in Q16 (0 ..= 4.0).
/// A zero query gets 2.0. Cost: `batch * count * dim` MACs plus a `k`-insertion per bank vector
/// (a fixed compare network); 7 KiB of stack. Never allocates or panics.
pub fn knn_distance_s8_scalar(bank: &KnnBank<'_>, queries: &[i8], batch: usize, k: usize, out: &mut [u32]) {
    knn_with(bank, queries, batch, k, out, dense_s8_acc_scalar, select_scalar)
}

/// The scalar top-k update of a block (see [`knn_with`]).
fn select_scalar(tops: &mut [TopK], dots: &[i32], inv: &[u32]) {
    if inv.is_empty() {
        return;
    }
    for (t, row) in tops.iter_mut().zip(dots.chunks_exact(inv.len())) {
        t.push_row(row, inv);
    }
}

/// The fastest top-k update compiled in.
#[inline(always)]
fn select_best(tops: &mut [TopK], dots: &[i32], inv: &[u32]) {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
    // SAFETY: the feature was enabled at compile time.
    unsafe {
        push_rows_avx512(tops, dots, inv)
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx512f")))]
    select_scalar(tops, dots, inv)
}

/// kNN distances on the fastest dense path compiled in (see [`dense_s8`](super::dense_s8)), bit-identical to
/// [`knn_distance_s8_scalar`].
#[inline]
pub fn knn_distance_s8(bank: &KnnBank<'_>, queries: &[i8], batch: usize, k: usize, out: &mut [u32]) {
    knn_with(bank, queries, batch, k, out, dense_s8_acc, select_best)
}

/// [`knn_distance_s8_scalar`] on AVX-512 VNNI.
///
/// # Safety
/// The CPU must support `avx512f`, `avx512bw`, `avx512vl` and `avx512vnni`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn knn_distance_s8_avx512vnni(
    bank: &KnnBank<'_>,
    queries: &[i8],
    batch: usize,
    k: usize,
    out: &mut [u32],
) {
    // SAFETY: same features as this function's.
    knn_with(
        bank,
        queries,
        batch,
        k,
        out,
        |p, x, b, a| unsafe { super::dense_s8_acc_avx512vnni(p, x, b, a) },
        // SAFETY: `avx512f` is among this function's features.
        |t, d, i| unsafe { push_rows_avx512(t, d, i) },
    )
}

/// [`knn_distance_s8_scalar`] on AVX-VNNI (256-bit).
///
/// # Safety
/// The CPU must support `avx2` and `avxvnni`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avxvnni")]
pub unsafe fn knn_distance_s8_avxvnni(
    bank: &KnnBank<'_>,
    queries: &[i8],
    batch: usize,
    k: usize,
    out: &mut [u32],
) {
    // SAFETY: same features as this function's.
    knn_with(
        bank,
        queries,
        batch,
        k,
        out,
        |p, x, b, a| unsafe { super::dense_s8_acc_avxvnni(p, x, b, a) },
        select_scalar,
    )
}

/// [`knn_distance_s8_scalar`] on AVX2.
///
/// # Safety
/// The CPU must support `avx2`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub unsafe fn knn_distance_s8_avx2(
    bank: &KnnBank<'_>,
    queries: &[i8],
    batch: usize,
    k: usize,
    out: &mut [u32],
) {
    // SAFETY: same features as this function's.
    knn_with(
        bank,
        queries,
        batch,
        k,
        out,
        |p, x, b, a| unsafe { super::dense_s8_acc_avx2(p, x, b, a) },
        select_scalar,
    )
}
