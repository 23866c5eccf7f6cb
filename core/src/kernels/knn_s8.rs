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

/// The k best scores so far, ascending in `best[KNN_MAX_K - k..]`, fixed capacity. Empty slots
/// hold `i64::MIN` (below any score), so after `k` pushes all `k` are real scores.
pub(crate) struct TopK {
    best: [i64; KNN_MAX_K],
    k: usize,
    /// The smallest kept score: a push at or below it changes nothing (the fast path).
    floor: i64,
}

impl TopK {
    pub(crate) fn new(k: usize) -> Self {
        Self { best: [i64::MIN; KNN_MAX_K], k: k.clamp(1, KNN_MAX_K), floor: i64::MIN }
    }

    #[inline(always)]
    pub(crate) fn push(&mut self, s: i64) {
        if s > self.floor {
            self.insert(s);
        }
    }

    /// Replaces the minimum and bubbles it up (k <= 16: a few compares).
    #[inline(never)]
    fn insert(&mut self, s: i64) {
        let Some(w) = self.best.get_mut(KNN_MAX_K - self.k..) else {
            return;
        };
        let Some(first) = w.first_mut() else { return };
        *first = s;
        for j in 1..w.len() {
            if w[j - 1] > w[j] {
                w.swap(j - 1, j);
            } else {
                break;
            }
        }
        self.floor = w.first().copied().unwrap_or(i64::MIN);
    }

    /// Sum of the kept scores and how many there are (`k` once `k` scores were pushed).
    pub(crate) fn sum(&self) -> (i64, usize) {
        let top = self.best.get(KNN_MAX_K - self.k..).unwrap_or(&[]);
        let kept = top.iter().filter(|&&v| v != i64::MIN);
        (kept.clone().sum(), kept.count())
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
            for (row, top) in d.chunks_exact(nc).zip(tops.iter_mut()) {
                for (&dot, &w) in row.iter().zip(inv) {
                    top.push(dot as i64 * w as i64);
                }
            }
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
/// (usually one compare); 7 KiB of stack. Never allocates or panics.
pub fn knn_distance_s8_scalar(bank: &KnnBank<'_>, queries: &[i8], batch: usize, k: usize, out: &mut [u32]) {
    knn_with(bank, queries, batch, k, out, dense_s8_acc_scalar)
}

/// kNN distances on the fastest dense path compiled in (see [`dense_s8`](super::dense_s8)), bit-identical to
/// [`knn_distance_s8_scalar`].
#[inline]
pub fn knn_distance_s8(bank: &KnnBank<'_>, queries: &[i8], batch: usize, k: usize, out: &mut [u32]) {
    knn_with(bank, queries, batch, k, out, dense_s8_acc)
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
    knn_with(bank, queries, batch, k, out, |p, x, b, a| unsafe { super::dense_s8_acc_avx512vnni(p, x, b, a) })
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
    knn_with(bank, queries, batch, k, out, |p, x, b, a| unsafe { super::dense_s8_acc_avxvnni(p, x, b, a) })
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
    knn_with(bank, queries, batch, k, out, |p, x, b, a| unsafe { super::dense_s8_acc_avx2(p, x, b, a) })
}
