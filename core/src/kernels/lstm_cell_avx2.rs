//! The element-wise LSTM cell on AVX2, 8 units at a time, bit-identical to
//! [`lstm_cells_s8_scalar`](super::lstm_cells_s8_scalar).
//!
//! Table lookups are 32-bit gathers from widened copies of the generated tables. The scalar
//! cell's i64 steps are done in i32 through exact identities: with `A = f*c`, `B = i*g`
//! (both below 2^30 in magnitude), `(16A + B + 2^18) >> 19 == (A + (B >> 4) + 2^14) >> 15`, and
//! with `P = o*t`, `(127P + 2^29) >> 30 == (127 (P >> 8) + ((127 (P & 255)) >> 8) + 2^21) >> 22`
//! (floor division by a power of two ignores a fraction below one added to an integer).

use core::arch::x86_64::*;

use super::tables::{SIGMOID_Q15, TANH_KNOTS_Q15, TANH_Q15};

const fn widen<const N: usize>(t: &[i16; N]) -> [i32; N] {
    let mut out = [0i32; N];
    let mut i = 0;
    while i < N {
        out[i] = t[i] as i32;
        i += 1;
    }
    out
}

static SIGMOID32: [i32; 256] = widen(&SIGMOID_Q15);
static TANH32: [i32; 256] = widen(&TANH_Q15);
/// Knot `k` in the low half and knot `k + 1` in the high half: one gather per interpolation.
static KNOT_PAIRS: [i32; 512] = pairs(&TANH_KNOTS_Q15);

const fn pairs(t: &[i16; 513]) -> [i32; 512] {
    let mut out = [0i32; 512];
    let mut k = 0;
    while k < 512 {
        out[k] = (t[k] as u16 as i32) | ((t[k + 1] as i32) << 16);
        k += 1;
    }
    out
}

/// 8 units: gate pre-activations (int8) and cell state in, `(c', h')` out as i32 lanes.
#[target_feature(enable = "avx2")]
#[inline]
fn cell8(gi: __m256i, gf: __m256i, gg: __m256i, go: __m256i, c: __m256i) -> (__m256i, __m256i) {
    let off = _mm256_set1_epi32(128);
    // SAFETY: every index is an int8 + 128 (0..=255).
    let (i, f, g, o) = unsafe {
        (
            _mm256_i32gather_epi32::<4>(SIGMOID32.as_ptr(), _mm256_add_epi32(gi, off)),
            _mm256_i32gather_epi32::<4>(SIGMOID32.as_ptr(), _mm256_add_epi32(gf, off)),
            _mm256_i32gather_epi32::<4>(TANH32.as_ptr(), _mm256_add_epi32(gg, off)),
            _mm256_i32gather_epi32::<4>(SIGMOID32.as_ptr(), _mm256_add_epi32(go, off)),
        )
    };
    let a = _mm256_mullo_epi32(f, c);
    let b = _mm256_mullo_epi32(i, g);
    let s = _mm256_add_epi32(_mm256_add_epi32(a, _mm256_srai_epi32(b, 4)), _mm256_set1_epi32(1 << 14));
    let nc = _mm256_srai_epi32(s, 15);
    let nc = _mm256_max_epi32(_mm256_min_epi32(nc, _mm256_set1_epi32(32767)), _mm256_set1_epi32(-32768));
    // Interpolated tanh of the Q11 cell state.
    let u = _mm256_max_epi32(_mm256_min_epi32(nc, _mm256_set1_epi32(16383)), _mm256_set1_epi32(-16384));
    let u = _mm256_add_epi32(u, _mm256_set1_epi32(16384));
    let k = _mm256_srli_epi32(u, 6);
    let frac = _mm256_and_si256(u, _mm256_set1_epi32(63));
    // SAFETY: k <= 511.
    let pair = unsafe { _mm256_i32gather_epi32::<4>(KNOT_PAIRS.as_ptr(), k) };
    let ta = _mm256_srai_epi32(_mm256_slli_epi32(pair, 16), 16);
    let tb = _mm256_srai_epi32(pair, 16);
    let d = _mm256_add_epi32(_mm256_mullo_epi32(_mm256_sub_epi32(tb, ta), frac), _mm256_set1_epi32(32));
    let t = _mm256_add_epi32(ta, _mm256_srai_epi32(d, 6));
    let p = _mm256_mullo_epi32(o, t);
    let k127 = _mm256_set1_epi32(127);
    let hi = _mm256_mullo_epi32(_mm256_srai_epi32(p, 8), k127);
    let lo = _mm256_srli_epi32(_mm256_mullo_epi32(_mm256_and_si256(p, _mm256_set1_epi32(255)), k127), 8);
    let h = _mm256_srai_epi32(_mm256_add_epi32(_mm256_add_epi32(hi, lo), _mm256_set1_epi32(1 << 21)), 22);
    let h = _mm256_max_epi32(_mm256_min_epi32(h, k127), _mm256_set1_epi32(-127));
    (nc, h)
}

/// [`lstm_cells_s8_scalar`](super::lstm_cells_s8_scalar) on AVX2: one batch row of `H` units
/// (`gates` is `4H` int8 in the order i, f, g, o). Units past a multiple of 8 use the scalar
/// cell.
///
/// # Safety
/// The CPU must support `avx2`.
#[target_feature(enable = "avx2")]
pub unsafe fn lstm_cells_s8_avx2(gates: &[i8], h: &mut [i8], c: &mut [i16]) {
    let hd = h.len().min(c.len());
    if hd == 0 || gates.len() < 4 * hd {
        return super::lstm_cells_s8_scalar(gates, h, c);
    }
    let full = hd / 8 * 8;
    let g = gates.as_ptr();
    for u in (0..full).step_by(8) {
        // SAFETY: u + 8 <= hd, so every 8-byte gate load and 8-unit state access is in bounds.
        unsafe {
            let ld8 = |at: usize| _mm256_cvtepi8_epi32(_mm_loadl_epi64(g.add(at).cast()));
            let cv = _mm256_cvtepi16_epi32(_mm_loadu_si128(c.as_ptr().add(u).cast()));
            let (nc, nh) = cell8(ld8(u), ld8(hd + u), ld8(2 * hd + u), ld8(3 * hd + u), cv);
            // Narrow to i16 / i8 (values already in range, so the saturating packs are exact).
            let c16 = _mm256_packs_epi32(nc, nc); // [c0..3 c0..3 | c4..7 c4..7]
            let c16 = _mm256_permute4x64_epi64(c16, 0b11_01_10_00);
            _mm_storeu_si128(c.as_mut_ptr().add(u).cast(), _mm256_castsi256_si128(c16));
            let h16 = _mm_packs_epi32(_mm256_castsi256_si128(nh), _mm256_extracti128_si256(nh, 1));
            let h8 = _mm_packs_epi16(h16, h16);
            _mm_storel_epi64(h.as_mut_ptr().add(u).cast(), h8);
        }
    }
    if full < hd {
        // The last units: the scalar cell on sub-slices of each gate block.
        for u in full..hd {
            let at = |blk: usize| gates.get(blk * hd + u).copied().unwrap_or(0);
            if let (Some(hv), Some(cv)) = (h.get_mut(u), c.get_mut(u)) {
                let (nc, nh) = super::lstm_cell(at(0), at(1), at(2), at(3), *cv);
                *cv = nc;
                *hv = nh;
            }
        }
    }
}
