//! LayerNorm on AVX-512 (`avx512f`, `avx512bw`), 16 channels at a time, bit-identical to
//! [`layer_norm_s16`](super::layer_norm_s16).
//!
//! AVX-512 has the 64-bit arithmetic shifts and min/max the reference's i64 steps need, so every
//! step is the reference's own on 64-bit lanes (even and odd channels), for any parameters; the
//! final narrowing truncates like the reference's `as i8`. Rows go in blocks of [`ROWS`] as in
//! the AVX2 kernel: their factors first, then each 16-channel group's constants once per block.

use core::arch::x86_64::*;

use super::layer_norm_s16::{LayerNormParams, RowScale, deviation, normalize, row_scale, row_sum};

/// Rows whose factors are computed before their outputs.
const ROWS: usize = 16;

/// `V = sum (n x_i - S)^2` (wrapping u64), 16 inputs per step.
#[target_feature(enable = "avx512f,avx512bw")]
fn row_variance(x: &[i16], n32: i32, sum: i32) -> u64 {
    let (nv, sv) = (_mm512_set1_epi32(n32), _mm512_set1_epi32(sum));
    let mut acc = _mm512_setzero_si512();
    let chunks = x.chunks_exact(16);
    let rest = chunks.remainder();
    for c in chunks {
        // SAFETY: 16 i16 values are 32 bytes.
        let x32 = _mm512_cvtepi16_epi32(unsafe { _mm256_loadu_si256(c.as_ptr().cast()) });
        let d = _mm512_sub_epi32(_mm512_mullo_epi32(x32, nv), sv);
        let odd = _mm512_srli_epi64::<32>(d);
        acc = _mm512_add_epi64(acc, _mm512_add_epi64(_mm512_mul_epi32(d, d), _mm512_mul_epi32(odd, odd)));
    }
    let v = _mm512_reduce_add_epi64(acc) as u64;
    rest.iter().fold(v, |a, &xi| {
        let d = deviation(n32, sum, xi);
        a.wrapping_add((d * d) as u64)
    })
}

/// One 16-channel group's constants, split into even and odd channels (64-bit lanes).
#[derive(Clone, Copy)]
struct Group {
    m: [__m512i; 2],
    r: [__m512i; 2],
    round: [__m512i; 2],
    bias: [__m512i; 2],
}

impl Group {
    /// Channels `c..c + 16`.
    ///
    /// # Safety
    /// Every per-channel slice of `p` must hold them.
    #[target_feature(enable = "avx512f,avx512bw")]
    unsafe fn load(p: &LayerNormParams<'_>, c: usize) -> Self {
        // SAFETY: the caller's contract: 16 i32 multipliers and biases, 16 i8 shifts.
        let (m, sh, b) = unsafe {
            (
                _mm512_loadu_si512(p.multiplier.as_ptr().add(c).cast()),
                _mm512_cvtepi8_epi32(_mm_loadu_si128(p.shift.as_ptr().add(c).cast())),
                _mm512_loadu_si512(p.bias.as_ptr().add(c).cast()),
            )
        };
        let sh = _mm512_max_epi32(_mm512_min_epi32(sh, _mm512_set1_epi32(31)), _mm512_set1_epi32(-30));
        let r = _mm512_add_epi32(sh, _mm512_set1_epi32(31));
        let r = [_mm512_and_si512(r, _mm512_set1_epi64(0xFFFF_FFFF)), _mm512_srli_epi64::<32>(r)];
        let one = _mm512_set1_epi64(1);
        let round = r.map(|r| _mm512_sllv_epi64(one, _mm512_sub_epi64(r, one)));
        Group {
            m: [m, _mm512_srli_epi64::<32>(m)],
            r,
            round,
            // Sign-extended to 64 bits.
            bias: [_mm512_srai_epi64::<32>(_mm512_slli_epi64::<32>(b)), _mm512_srai_epi64::<32>(b)],
        }
    }
}

/// One row's factors as vectors.
#[derive(Clone, Copy)]
struct Row {
    n: __m512i,
    sum: __m512i,
    inv: __m512i,
    half: __m512i,
    sh: __m128i,
}

impl Row {
    #[target_feature(enable = "avx512f,avx512bw")]
    fn new(n32: i32, rs: RowScale) -> Self {
        Row {
            n: _mm512_set1_epi32(n32),
            sum: _mm512_set1_epi32(rs.sum),
            inv: _mm512_set1_epi64(rs.inv),
            half: _mm512_set1_epi64(rs.half),
            sh: _mm_set_epi64x(0, rs.sh as i64),
        }
    }
}

/// Sixteen outputs of one row, as 16 bytes.
#[target_feature(enable = "avx512f,avx512bw")]
#[inline]
fn normalize16(x: __m256i, row: &Row, g: &Group, lo: __m512i, hi: __m512i) -> __m128i {
    let d = _mm512_sub_epi32(_mm512_mullo_epi32(_mm512_cvtepi16_epi32(x), row.n), row.sum);
    let halves = [d, _mm512_srli_epi64::<32>(d)];
    // Per half: z' (its low 32 bits are the reference's `as i32`), then the requantization,
    // the bias and the clamp, all in i64.
    let y = core::array::from_fn::<__m512i, 2, _>(|h| {
        let z = _mm512_sra_epi64(_mm512_add_epi64(_mm512_mul_epi32(halves[h], row.inv), row.half), row.sh);
        let q = _mm512_srav_epi64(_mm512_add_epi64(_mm512_mul_epi32(z, g.m[h]), g.round[h]), g.r[h]);
        _mm512_min_epi64(_mm512_max_epi64(_mm512_add_epi64(q, g.bias[h]), lo), hi)
    });
    // The low byte of every lane: the reference's `as i8`.
    _mm512_cvtepi32_epi8(_mm512_mask_blend_epi32(0xAAAA, y[0], _mm512_slli_epi64::<32>(y[1])))
}

/// [`layer_norm_s16`](super::layer_norm_s16) on AVX-512.
///
/// # Safety
/// The CPU must support `avx512f` and `avx512bw`.
#[target_feature(enable = "avx512f,avx512bw")]
pub unsafe fn layer_norm_s16_avx512(p: &LayerNormParams<'_>, input: &[i16], batch: usize, output: &mut [i8]) {
    let n = p.dim;
    if n == 0 || p.multiplier.len() < n || p.shift.len() < n || p.bias.len() < n {
        return super::layer_norm_s16(p, input, batch, output);
    }
    let n32 = n as i32;
    let full = n / 16 * 16;
    let (lo, hi) = (_mm512_set1_epi64(p.lo as i64), _mm512_set1_epi64(p.hi as i64));
    let mut xs = input.chunks_exact(n).zip(output.chunks_exact_mut(n)).take(batch).peekable();
    let unset = RowScale { sum: 0, inv: 0, sh: 1, half: 1 };
    while xs.peek().is_some() {
        let mut block: [(&[i16], &mut [i8], RowScale); ROWS] =
            core::array::from_fn(|_| (&[][..], &mut [][..], unset));
        let mut rows = 0;
        for (slot, (x, y)) in block.iter_mut().zip(xs.by_ref()) {
            let sum = row_sum(x);
            *slot = (x, y, row_scale(p.eps_term, sum, row_variance(x, n32, sum)));
            rows += 1;
        }
        let block = block.get_mut(..rows).unwrap_or(&mut []);
        let mut factors = [Row::new(n32, unset); ROWS];
        for (f, (_, _, rs)) in factors.iter_mut().zip(block.iter()) {
            *f = Row::new(n32, *rs);
        }
        for c in (0..full).step_by(16) {
            // SAFETY: checked above: every per-channel slice holds `n >= c + 16` values.
            let g = unsafe { Group::load(p, c) };
            for ((x, y, _), row) in block.iter_mut().zip(&factors) {
                // SAFETY: rows hold `n >= c + 16` values.
                unsafe {
                    let out = normalize16(_mm256_loadu_si256(x.as_ptr().add(c).cast()), row, &g, lo, hi);
                    _mm_storeu_si128(y.as_mut_ptr().add(c).cast(), out);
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
