//! The top-k selection of a block of queries on AVX2 (the AVX-512 and AMX paths use it too),
//! bit-identical to the scalar network of [`TopK`].

use super::select_scalar;
use super::top_k::{NARROW, TopK};

/// The SIMD top-k update (AVX2; the AVX-512 paths use it too), one query per 32-bit lane: for
/// `k <= 8` the `k` kept scores of a group of eight queries live in `k` registers (register `j`
/// holds slot `j` of every query of the group), so the network is `2 k` lane-wise `vpmaxsd` /
/// `vpminsd` per bank vector for the whole group, with no lane shuffles. A group's dots are
/// transposed from its rows of the block in registers. Bit-identical to `top_k`'s `push_row_network`.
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

/// The shared `k`, when every query has the same `k <= 8` (always, from `knn_with`).
fn lane_k(tops: &[TopK]) -> Option<usize> {
    let k = tops.first()?.k;
    (k <= NARROW && tops.iter().all(|t| t.k == k)).then_some(k)
}

/// Slot `j` (of `K`, ascending) of the queries of `group`, lane by lane (lanes past the group:
/// `i32::MIN`).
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
#[target_feature(enable = "avx2")]
pub(super) unsafe fn select_avx2(tops: &mut [TopK], dots: &[i32], inv: &[u32], shift: u32) {
    let nc = inv.len();
    match lane_k(tops) {
        // SAFETY: same feature as this function's.
        Some(k) if nc > 0 && dots.len() >= tops.len() * nc && shift <= 32 => unsafe {
            dispatch_k!(k, lanes_avx2, tops, dots, inv, shift)
        },
        _ => select_scalar(tops, dots, inv, shift),
    }
}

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
