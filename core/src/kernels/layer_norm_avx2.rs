//! LayerNorm on AVX2, 8 channels at a time, bit-identical to
//! [`layer_norm_s16`](super::layer_norm_s16).
//!
//! Compiled for AVX2 the portable loop spends most of its time emulating the i64 arithmetic
//! shifts AVX2 lacks. Here both shifts of an output are logical ones on biased sums, exact as in
//! the 256-bit dense epilogue: with `t = prod + 2^(s-1)` and `|prod| <= 2^62`,
//! `(t + 2^62) >> s = (t >> s) + 2^(62-s)` for `s <= 62`. Rows go in blocks of [`ROWS`]: their
//! factors (sum, inverse root, shift) first, then each 8-channel group's constants once for the
//! block.
//!
//! The final `q + bias` and clamp run on 32-bit lanes, which is exact when every channel's
//! `shift >= 1` (so `|q| < 2^30 + 2^29 + 1`) and `|bias| <= 2^28`; the exporter's LayerNorms
//! always are. Other parameters, and clamps outside the int8 range, take the portable loop.

use core::arch::x86_64::*;

use super::layer_norm_s16::{
    LayerNormParams, RowScale, deviation, layer_norm_s16, normalize, row_scale, row_sum,
};

/// Rows whose factors are computed before their outputs.
const ROWS: usize = 16;

/// `2^62`, the bias that makes every product non-negative before a logical shift.
const BIAS62: i64 = 1 << 62;

/// Whether the 32-bit-lane epilogue is exact for these parameters (see the module docs).
fn narrow(p: &LayerNormParams<'_>) -> bool {
    let n = p.dim;
    let (Some(shift), Some(bias)) = (p.shift.get(..n), p.bias.get(..n)) else {
        return false;
    };
    p.multiplier.len() >= n
        && -128 <= p.lo
        && p.lo <= p.hi
        && p.hi <= 127
        && shift.iter().all(|&s| s >= 1)
        && bias.iter().all(|&b| b.unsigned_abs() <= 1 << 28)
}

/// `V = sum (n x_i - S)^2` (wrapping u64), 8 inputs per step.
#[target_feature(enable = "avx2")]
fn row_variance(x: &[i16], n32: i32, sum: i32) -> u64 {
    let (nv, sv) = (_mm256_set1_epi32(n32), _mm256_set1_epi32(sum));
    let mut acc = _mm256_setzero_si256();
    let chunks = x.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        // SAFETY: 8 i16 values are 16 bytes.
        let x32 = _mm256_cvtepi16_epi32(unsafe { _mm_loadu_si128(c.as_ptr().cast()) });
        let d = _mm256_sub_epi32(_mm256_mullo_epi32(x32, nv), sv);
        let even = _mm256_mul_epi32(d, d);
        let odd = _mm256_mul_epi32(_mm256_srli_epi64(d, 32), _mm256_srli_epi64(d, 32));
        acc = _mm256_add_epi64(acc, _mm256_add_epi64(even, odd));
    }
    let mut lanes = [0u64; 4];
    // SAFETY: 4 u64 lanes are 32 bytes.
    unsafe { _mm256_storeu_si256(lanes.as_mut_ptr().cast(), acc) };
    let v = lanes.iter().fold(0u64, |a, &l| a.wrapping_add(l));
    rest.iter().fold(v, |a, &xi| {
        let d = deviation(n32, sum, xi);
        a.wrapping_add((d * d) as u64)
    })
}

/// One 8-channel group's requantization constants (64-bit lanes, even and odd channels).
#[derive(Clone, Copy)]
struct Group {
    m_even: __m256i,
    m_odd: __m256i,
    r_even: __m256i,
    r_odd: __m256i,
    /// `2^(r-1) + 2^62`.
    round_even: __m256i,
    round_odd: __m256i,
    /// `2^(62-r)`.
    excess_even: __m256i,
    excess_odd: __m256i,
    bias: __m256i,
}

impl Group {
    /// Channels `c..c + 8`.
    ///
    /// # Safety
    /// Every per-channel slice of `p` must hold them.
    #[target_feature(enable = "avx2")]
    unsafe fn load(p: &LayerNormParams<'_>, c: usize) -> Self {
        // SAFETY: the caller's contract: 8 i32 multipliers and biases, 8 i8 shifts.
        let (m, sh, bias) = unsafe {
            (
                _mm256_loadu_si256(p.multiplier.as_ptr().add(c).cast()),
                _mm256_cvtepi8_epi32(_mm_loadl_epi64(p.shift.as_ptr().add(c).cast())),
                _mm256_loadu_si256(p.bias.as_ptr().add(c).cast()),
            )
        };
        let sh = _mm256_max_epi32(_mm256_min_epi32(sh, _mm256_set1_epi32(31)), _mm256_set1_epi32(-30));
        let r = _mm256_add_epi32(sh, _mm256_set1_epi32(31));
        let (one, b62) = (_mm256_set1_epi64x(1), _mm256_set1_epi64x(BIAS62));
        let r_even = _mm256_and_si256(r, _mm256_set1_epi64x(0xFFFF_FFFF));
        let r_odd = _mm256_srli_epi64(r, 32);
        let round = |r: __m256i| _mm256_add_epi64(_mm256_sllv_epi64(one, _mm256_sub_epi64(r, one)), b62);
        Group {
            m_even: m,
            m_odd: _mm256_srli_epi64(m, 32),
            r_even,
            r_odd,
            round_even: round(r_even),
            round_odd: round(r_odd),
            excess_even: _mm256_srlv_epi64(b62, r_even),
            excess_odd: _mm256_srlv_epi64(b62, r_odd),
            bias,
        }
    }
}

/// One row's factors as vectors.
#[derive(Clone, Copy)]
struct Row {
    n: __m256i,
    sum: __m256i,
    inv: __m256i,
    /// `half + 2^62`.
    round: __m256i,
    sh: __m128i,
    /// `2^(62-sh)`.
    excess: __m256i,
}

impl Row {
    #[target_feature(enable = "avx2")]
    fn new(n32: i32, rs: RowScale) -> Self {
        Row {
            n: _mm256_set1_epi32(n32),
            sum: _mm256_set1_epi32(rs.sum),
            inv: _mm256_set1_epi64x(rs.inv),
            round: _mm256_set1_epi64x(rs.half + BIAS62),
            sh: _mm_set_epi64x(0, rs.sh as i64),
            excess: _mm256_set1_epi64x(BIAS62 >> rs.sh),
        }
    }
}

/// Eight outputs of one row: `z'` in Q24, requantized, biased, clamped, as 8 bytes.
#[target_feature(enable = "avx2")]
#[inline]
fn normalize8(x: __m128i, row: &Row, g: &Group, lo: __m256i, hi: __m256i) -> i64 {
    let d = _mm256_sub_epi32(_mm256_mullo_epi32(_mm256_cvtepi16_epi32(x), row.n), row.sum);
    // z' in the low 32 bits of each 64-bit lane (the truncation of the reference's cast).
    let z = |d: __m256i| {
        let t = _mm256_add_epi64(_mm256_mul_epi32(d, row.inv), row.round);
        _mm256_sub_epi64(_mm256_srl_epi64(t, row.sh), row.excess)
    };
    let (z_even, z_odd) = (z(d), z(_mm256_srli_epi64(d, 32)));
    let q = |z: __m256i, m: __m256i, round: __m256i, r: __m256i, excess: __m256i| {
        _mm256_sub_epi64(_mm256_srlv_epi64(_mm256_add_epi64(_mm256_mul_epi32(z, m), round), r), excess)
    };
    let q_even = q(z_even, g.m_even, g.round_even, g.r_even, g.excess_even);
    let q_odd = q(z_odd, g.m_odd, g.round_odd, g.r_odd, g.excess_odd);
    let y = _mm256_add_epi32(_mm256_blend_epi32(q_even, _mm256_slli_epi64(q_odd, 32), 0b1010_1010), g.bias);
    let y = _mm256_min_epi32(_mm256_max_epi32(y, lo), hi);
    // Within [lo, hi], inside int8: the saturating packs are exact.
    let w = _mm_packs_epi32(_mm256_castsi256_si128(y), _mm256_extracti128_si256(y, 1));
    _mm_cvtsi128_si64(_mm_packs_epi16(w, w))
}

/// [`layer_norm_s16`](super::layer_norm_s16) on AVX2.
///
/// # Safety
/// The CPU must support `avx2`.
#[target_feature(enable = "avx2")]
pub unsafe fn layer_norm_s16_avx2(p: &LayerNormParams<'_>, input: &[i16], batch: usize, output: &mut [i8]) {
    let n = p.dim;
    if n < 8 || !narrow(p) {
        return layer_norm_s16(p, input, batch, output);
    }
    let n32 = n as i32;
    let full = n / 8 * 8;
    let (lo, hi) = (_mm256_set1_epi32(p.lo), _mm256_set1_epi32(p.hi));
    let mut xs = input.chunks_exact(n).zip(output.chunks_exact_mut(n)).take(batch).peekable();
    while xs.peek().is_some() {
        let mut block: [(&[i16], &mut [i8], RowScale); ROWS] =
            core::array::from_fn(|_| (&[][..], &mut [][..], RowScale { sum: 0, inv: 0, sh: 1, half: 1 }));
        let mut rows = 0;
        for (slot, (x, y)) in block.iter_mut().zip(xs.by_ref()) {
            let sum = row_sum(x);
            *slot = (x, y, row_scale(p.eps_term, sum, row_variance(x, n32, sum)));
            rows += 1;
        }
        let block = block.get_mut(..rows).unwrap_or(&mut []);
        let mut factors = [Row::new(n32, RowScale { sum: 0, inv: 0, sh: 1, half: 1 }); ROWS];
        for (f, (_, _, rs)) in factors.iter_mut().zip(block.iter()) {
            *f = Row::new(n32, *rs);
        }
        for c in (0..full).step_by(8) {
            // SAFETY: `narrow` checked that every per-channel slice holds `n >= c + 8` values.
            let g = unsafe { Group::load(p, c) };
            for ((x, y, _), row) in block.iter_mut().zip(&factors) {
                // SAFETY: rows hold `n >= c + 8` values.
                unsafe {
                    let xv = _mm_loadu_si128(x.as_ptr().add(c).cast());
                    let out = normalize8(xv, row, &g, lo, hi);
                    y.as_mut_ptr().add(c).cast::<i64>().write_unaligned(out);
                }
            }
        }
        for (x, y, rs) in block.iter_mut() {
            for c in full..n {
                let (Some(&xi), Some(&m), Some(&s), Some(&b)) =
                    (x.get(c), p.multiplier.get(c), p.shift.get(c), p.bias.get(c))
                else {
                    continue;
                };
                if let Some(yo) = y.get_mut(c) {
                    *yo = normalize(n32, *rs, xi, m, s, b, p.lo, p.hi);
                }
            }
        }
    }
}
