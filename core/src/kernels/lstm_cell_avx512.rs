//! The element-wise LSTM cell on AVX-512 (`avx512f`, `avx512bw`), 32 units at a time,
//! bit-identical to [`lstm_cells_s8_scalar`](super::lstm_cells_s8_scalar).
//!
//! The gate tables (256 entries of Q15) are looked up in registers rather than gathered: the
//! table sits in eight 512-bit registers, `vpermt2w` picks from a pair of them by the index's low
//! six bits and two masked blends by bits 6 and 7 (seven instructions for 32 lookups, where AVX2
//! needs four 8-lane gathers). The cell arithmetic is the AVX2 path's exact i32 identities on 16
//! lanes; only the interpolated `tanh` of the cell state (513 knots) stays a gather.

use core::arch::x86_64::*;

use super::tables::{SIGMOID_Q15, TANH_KNOTS_Q15, TANH_Q15};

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

/// A 256-entry i16 table in eight registers.
#[derive(Clone, Copy)]
struct Table([__m512i; 8]);

impl Table {
    #[target_feature(enable = "avx512f,avx512bw")]
    fn load(t: &[i16; 256]) -> Self {
        // SAFETY: eight 64-byte loads cover exactly the 512 bytes of `t`.
        Self(core::array::from_fn(|i| unsafe { _mm512_loadu_si512(t.as_ptr().add(32 * i).cast()) }))
    }

    /// `t[idx]` for 32 u16 lanes in `0..=255`.
    #[target_feature(enable = "avx512f,avx512bw")]
    fn lookup(&self, idx: __m512i) -> __m512i {
        let t = &self.0;
        let q0 = _mm512_permutex2var_epi16(t[0], idx, t[1]);
        let q1 = _mm512_permutex2var_epi16(t[2], idx, t[3]);
        let q2 = _mm512_permutex2var_epi16(t[4], idx, t[5]);
        let q3 = _mm512_permutex2var_epi16(t[6], idx, t[7]);
        let bit6 = _mm512_test_epi16_mask(idx, _mm512_set1_epi16(64));
        let bit7 = _mm512_test_epi16_mask(idx, _mm512_set1_epi16(128));
        let lo = _mm512_mask_blend_epi16(bit6, q0, q1);
        let hi = _mm512_mask_blend_epi16(bit6, q2, q3);
        _mm512_mask_blend_epi16(bit7, lo, hi)
    }
}

/// The two 16-lane i32 halves of 32 i16 lanes.
#[target_feature(enable = "avx512f,avx512bw")]
fn halves(v: __m512i) -> [__m512i; 2] {
    [
        _mm512_cvtepi16_epi32(_mm512_castsi512_si256(v)),
        _mm512_cvtepi16_epi32(_mm512_extracti64x4_epi64::<1>(v)),
    ]
}

/// 16 units: gate values (Q15 sigmoid / tanh, i32 lanes) and cell state in, `(c', h')` out.
#[target_feature(enable = "avx512f,avx512bw")]
fn cell16(i: __m512i, f: __m512i, g: __m512i, o: __m512i, c: __m512i) -> (__m512i, __m512i) {
    let a = _mm512_mullo_epi32(f, c);
    let b = _mm512_mullo_epi32(i, g);
    let s = _mm512_add_epi32(_mm512_add_epi32(a, _mm512_srai_epi32::<4>(b)), _mm512_set1_epi32(1 << 14));
    let nc = _mm512_srai_epi32::<15>(s);
    let nc = _mm512_max_epi32(_mm512_min_epi32(nc, _mm512_set1_epi32(32767)), _mm512_set1_epi32(-32768));
    // Interpolated tanh of the Q11 cell state.
    let u = _mm512_max_epi32(_mm512_min_epi32(nc, _mm512_set1_epi32(16383)), _mm512_set1_epi32(-16384));
    let u = _mm512_add_epi32(u, _mm512_set1_epi32(16384));
    let k = _mm512_srli_epi32::<6>(u);
    let frac = _mm512_and_si512(u, _mm512_set1_epi32(63));
    // SAFETY: k <= 511.
    let pair = unsafe { _mm512_i32gather_epi32::<4>(k, KNOT_PAIRS.as_ptr().cast()) };
    let ta = _mm512_srai_epi32::<16>(_mm512_slli_epi32::<16>(pair));
    let tb = _mm512_srai_epi32::<16>(pair);
    let d = _mm512_add_epi32(_mm512_mullo_epi32(_mm512_sub_epi32(tb, ta), frac), _mm512_set1_epi32(32));
    let t = _mm512_add_epi32(ta, _mm512_srai_epi32::<6>(d));
    let p = _mm512_mullo_epi32(o, t);
    let k127 = _mm512_set1_epi32(127);
    let hi = _mm512_mullo_epi32(_mm512_srai_epi32::<8>(p), k127);
    let lo = _mm512_srli_epi32::<8>(_mm512_mullo_epi32(_mm512_and_si512(p, _mm512_set1_epi32(255)), k127));
    let h = _mm512_srai_epi32::<22>(_mm512_add_epi32(_mm512_add_epi32(hi, lo), _mm512_set1_epi32(1 << 21)));
    let h = _mm512_max_epi32(_mm512_min_epi32(h, k127), _mm512_set1_epi32(-127));
    (nc, h)
}

/// [`lstm_cells_s8_scalar`](super::lstm_cells_s8_scalar) on AVX-512: one batch row of `H` units
/// (`gates` is `4H` int8 in the order i, f, g, o). Units past a multiple of 32 use the scalar
/// cell.
///
/// # Safety
/// The CPU must support `avx512f` and `avx512bw`.
#[target_feature(enable = "avx512f,avx512bw")]
pub unsafe fn lstm_cells_s8_avx512(gates: &[i8], h: &mut [i8], c: &mut [i16]) {
    let hd = h.len().min(c.len());
    if hd == 0 || gates.len() < 4 * hd {
        return super::lstm_cells_s8_scalar(gates, h, c);
    }
    let (sig, tanh) = (Table::load(&SIGMOID_Q15), Table::load(&TANH_Q15));
    let full = hd / 32 * 32;
    let g = gates.as_ptr();
    let off = _mm512_set1_epi16(128);
    for u in (0..full).step_by(32) {
        // SAFETY: u + 32 <= hd, so every 32-byte gate load and 32-unit state access is in bounds.
        unsafe {
            // Gate block `blk`, as table indices (int8 + 128).
            let idx = |blk: usize| {
                let raw = _mm256_loadu_si256(g.add(blk * hd + u).cast());
                _mm512_add_epi16(_mm512_cvtepi8_epi16(raw), off)
            };
            let [i0, i1] = halves(sig.lookup(idx(0)));
            let [f0, f1] = halves(sig.lookup(idx(1)));
            let [g0, g1] = halves(tanh.lookup(idx(2)));
            let [o0, o1] = halves(sig.lookup(idx(3)));
            let [c0, c1] = halves(_mm512_loadu_si512(c.as_ptr().add(u).cast()));
            let (nc0, nh0) = cell16(i0, f0, g0, o0, c0);
            let (nc1, nh1) = cell16(i1, f1, g1, o1, c1);
            // Narrow to i16 / i8 (values already in range, so the saturating narrowings are exact).
            _mm256_storeu_si256(c.as_mut_ptr().add(u).cast(), _mm512_cvtsepi32_epi16(nc0));
            _mm256_storeu_si256(c.as_mut_ptr().add(u + 16).cast(), _mm512_cvtsepi32_epi16(nc1));
            _mm_storeu_si128(h.as_mut_ptr().add(u).cast(), _mm512_cvtsepi32_epi8(nh0));
            _mm_storeu_si128(h.as_mut_ptr().add(u + 16).cast(), _mm512_cvtsepi32_epi8(nh1));
        }
    }
    if full < hd {
        let (hh, cc) = (h.get_mut(full..hd).unwrap_or(&mut []), c.get_mut(full..hd).unwrap_or(&mut []));
        // The last units: the AVX2 cell (itself scalar past a multiple of 8) on the tails of
        // each gate block, gathered into a small contiguous copy.
        let n = hd - full;
        let mut tail = [0i8; 4 * 32];
        for blk in 0..4 {
            for j in 0..n {
                tail[blk * n + j] = gates.get(blk * hd + full + j).copied().unwrap_or(0);
            }
        }
        // SAFETY: avx512f implies avx2.
        unsafe { super::lstm_cells_s8_avx2(tail.get(..4 * n).unwrap_or(&[]), hh, cc) };
    }
}
