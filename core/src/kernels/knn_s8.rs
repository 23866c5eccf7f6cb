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
    best: [i32; KNN_MAX_K],
    k: usize,
}

/// Slots of the narrow form.
const NARROW: usize = 8;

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

/// The SIMD top-k update (AVX2; the AVX-512 paths use it too), one query per 32-bit lane: for
/// `k <= 8` the `k` kept scores of a group of eight queries live in `k` registers (register `j`
/// holds slot `j` of every query of the group), so the network is `2 k` lane-wise `vpmaxsd` /
/// `vpminsd` per bank vector for the whole group, with no lane shuffles. A group's dots are
/// transposed from its rows of the block in registers. Bit-identical to [`push_row_network`].
#[cfg(target_arch = "x86_64")]
macro_rules! dispatch_k {
    ($k:expr, $f:ident, $($arg:expr),*) => {
        match $k {
            1 => $f::<1>($($arg),*),
            2 => $f::<2>($($arg),*),
            3 => $f::<3>($($arg),*),
            4 => $f::<4>($($arg),*),
            5 => $f::<5>($($arg),*),
            6 => $f::<6>($($arg),*),
            7 => $f::<7>($($arg),*),
            _ => $f::<8>($($arg),*),
        }
    };
}

/// The shared `k`, when every query has the same `k <= 8` (always, from [`knn_with`]).
#[cfg(target_arch = "x86_64")]
fn lane_k(tops: &[TopK]) -> Option<usize> {
    let k = tops.first()?.k;
    (k <= NARROW && tops.iter().all(|t| t.k == k)).then_some(k)
}

/// Slot `j` (of `K`, ascending) of the queries of `group`, lane by lane (lanes past the group:
/// `i32::MIN`).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn slots_of<const K: usize>(group: &[TopK]) -> [[i32; 8]; K] {
    let mut out = [[i32::MIN; 8]; K];
    for (q, t) in group.iter().enumerate().take(8) {
        for (j, o) in out.iter_mut().enumerate() {
            if let (Some(dst), Some(&v)) = (o.get_mut(q), t.best.get(NARROW - K + j)) {
                *dst = v;
            }
        }
    }
    out
}

/// The inverse of [`slots_of`].
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn store_slots<const K: usize>(group: &mut [TopK], slots: &[[i32; 8]; K]) {
    for (q, t) in group.iter_mut().enumerate().take(8) {
        for (j, o) in slots.iter().enumerate() {
            if let (Some(dst), Some(&v)) = (t.best.get_mut(NARROW - K + j), o.get(q)) {
                *dst = v;
            }
        }
    }
}

/// Row offsets of a group's 8 queries in the block (lanes past the group read row 0 and are
/// discarded).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn row_offsets(n: usize, nc: usize) -> [usize; 8] {
    core::array::from_fn(|q| if q < n { q * nc } else { 0 })
}

/// Columns `i .. i + 8` of eight rows of the block: `out[c]` lane `q` = `rows[offs[q] + i + c]`
/// (an 8 x 8 i32 transpose in registers; gathers are slow on CPUs with the gather-data-sampling
/// mitigation).
///
/// # Safety
/// The CPU must support `avx2`; `offs[q] + i + 8 <= rows.len()` for every `q`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn columns8(rows: &[i32], offs: &[usize; 8], i: usize) -> [core::arch::x86_64::__m256i; 8] {
    use core::arch::x86_64::*;
    // SAFETY: the caller guarantees the 8 loads of 8 i32 are in bounds.
    let r: [__m256i; 8] =
        core::array::from_fn(|q| unsafe { _mm256_loadu_si256(rows.as_ptr().add(offs[q] + i).cast()) });
    let t: [__m256i; 8] = core::array::from_fn(|p| {
        let (a, b) = (r[2 * (p / 2)], r[2 * (p / 2) + 1]);
        if p % 2 == 0 { _mm256_unpacklo_epi32(a, b) } else { _mm256_unpackhi_epi32(a, b) }
    });
    // u[4 h + c] for rows 4h .. 4h + 4: columns c and c + 4 of those rows.
    let u: [__m256i; 8] = core::array::from_fn(|p| {
        let (h, c) = (p / 4, p % 4);
        let (a, b) = (t[4 * h + c / 2], t[4 * h + 2 + c / 2]);
        if c % 2 == 0 { _mm256_unpacklo_epi64(a, b) } else { _mm256_unpackhi_epi64(a, b) }
    });
    core::array::from_fn(|c| {
        if c < 4 {
            _mm256_permute2x128_si256::<0x20>(u[c], u[4 + c])
        } else {
            _mm256_permute2x128_si256::<0x31>(u[c - 4], u[c])
        }
    })
}

/// Column `i` of eight rows (the tail past a multiple of 8 columns).
///
/// # Safety
/// The CPU must support `avx2`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn column(rows: &[i32], offs: &[usize; 8], i: usize) -> core::arch::x86_64::__m256i {
    use core::arch::x86_64::*;
    let v: [i32; 8] = core::array::from_fn(|q| rows.get(offs[q] + i).copied().unwrap_or(0));
    // SAFETY: 8 i32.
    unsafe { _mm256_loadu_si256(v.as_ptr().cast()) }
}

/// [`select_scalar`] on AVX2.
///
/// # Safety
/// The CPU must support `avx2`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn select_avx2(tops: &mut [TopK], dots: &[i32], inv: &[u32], shift: u32) {
    let nc = inv.len();
    match lane_k(tops) {
        // SAFETY: same feature as this function's.
        Some(k) if nc > 0 && dots.len() >= tops.len() * nc && shift <= 32 => unsafe {
            dispatch_k!(k, lanes_avx2, tops, dots, inv, shift)
        },
        _ => select_scalar(tops, dots, inv, shift),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn lanes_avx2<const K: usize>(tops: &mut [TopK], dots: &[i32], inv: &[u32], shift: u32) {
    use core::arch::x86_64::*;
    let nc = inv.len();
    let top = _mm256_set1_epi32(i32::MAX);
    let sh = _mm_cvtsi32_si128(shift as i32);
    for (group, rows) in tops.chunks_mut(8).zip(dots.chunks(8 * nc)) {
        let n = group.len().min(rows.len() / nc);
        let mut slots = slots_of::<K>(group);
        // SAFETY: each load reads the 8 i32 of one slot array.
        let mut r: [__m256i; K] =
            core::array::from_fn(|j| unsafe { _mm256_loadu_si256(slots[j].as_ptr().cast()) });
        let offs = row_offsets(n, nc);
        let mut push = |d: __m256i, w: u32| {
            // Keys of 8 dots: even and odd lanes as i64 products, shifted, low halves merged (the
            // low 32 bits of a logical and an arithmetic shift agree for shift <= 32).
            let wv = _mm256_set1_epi64x(w as i64);
            let even = _mm256_srl_epi64(_mm256_mul_epi32(d, wv), sh);
            let odd = _mm256_srl_epi64(_mm256_mul_epi32(_mm256_srli_epi64::<32>(d), wv), sh);
            let s = _mm256_blend_epi32::<0b1010_1010>(even, _mm256_slli_epi64::<32>(odd));
            for j in 0..K {
                let up = if j + 1 < K { r[j + 1] } else { top };
                r[j] = _mm256_min_epi32(_mm256_max_epi32(s, r[j]), up);
            }
        };
        let full = nc / 8 * 8;
        for i in (0..full).step_by(8) {
            // SAFETY: every offset is `q * nc` with `q < n` (or 0) and `i + 8 <= nc`, so each
            // row's 8 loads are inside `rows`.
            let cols = unsafe { columns8(rows, &offs, i) };
            for (c, &w) in cols.iter().zip(inv.get(i..i + 8).unwrap_or(&[])) {
                push(*c, w);
            }
        }
        for (i, &w) in inv.iter().enumerate().skip(full) {
            // SAFETY: same feature as this function's.
            push(unsafe { column(rows, &offs, i) }, w);
        }
        for (j, v) in r.iter().enumerate() {
            // SAFETY: as the loads.
            unsafe { _mm256_storeu_si256(slots[j].as_mut_ptr().cast(), *v) };
        }
        store_slots::<K>(group, &slots);
    }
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
        // SAFETY: `avx512f` is among this function's features and implies avx2.
        |t, d, i, sh| unsafe { select_avx2(t, d, i, sh) },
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
        // SAFETY: `avx2` is among this function's features.
        |t, d, i, sh| unsafe { select_avx2(t, d, i, sh) },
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
        // SAFETY: `avx2` is among this function's features.
        |t, d, i, sh| unsafe { select_avx2(t, d, i, sh) },
    )
}

/// [`knn_distance_s8_scalar`] with the dot products on AMX-INT8 (the top-k network on AVX2).
/// Safe: the grant proves the CPU and OS support.
#[cfg(target_arch = "x86_64")]
pub fn knn_distance_s8_amx(
    grant: super::AmxGrant,
    bank: &KnnBank<'_>,
    queries: &[i8],
    batch: usize,
    k: usize,
    out: &mut [u32],
) {
    knn_with(
        bank,
        queries,
        batch,
        k,
        out,
        |p, x, b, a| super::dense_s8_acc_amx(grant, p, x, b, a),
        // SAFETY: the grant proves AVX-512 F, which implies AVX2.
        |t, d, i, sh| unsafe { select_avx2(t, d, i, sh) },
    )
}
