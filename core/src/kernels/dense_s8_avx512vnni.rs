//! Dense layer on AVX-512 VNNI (`vpdpbusd` on 512-bit vectors), bit-identical to
//! [`dense_s8_scalar`].
//!
//! `vpdpbusd` multiplies unsigned by signed bytes. The weights are made unsigned in registers
//! (`w ^ 0x80 = w + 128`, one xor per 64 weights) and the activations stay signed, so
//! `sum (w + 128) x = w . x + 128 sum x`; the per-row `128 sum x` is subtracted once in the
//! epilogue. All sums wrap mod 2^32 exactly as the scalar reference's do, and the requantization
//! is the same i64 arithmetic lane by lane, so the outputs are equal bit for bit.
//!
//! Blocking: 12 batch rows x 2 panels (32 channels) = 24 accumulators; per group of 4 inputs, 2
//! weight loads, 12 broadcasts and 24 `vpdpbusd`. Rows are processed in chunks of 64 whose
//! activation sums are computed first; a pair of panels (about `in_dim * 32` bytes) stays in L1
//! while all rows of a chunk pass over it.

use core::arch::x86_64::*;

use super::dense_s8::{
    DenseParams, GROUP_BYTES, K_GROUP, PANEL_ROWS, dense_s8_acc_scalar, dense_s8_scalar, simd_shapes_ok,
};

const ROW_CHUNK: usize = 64;

#[derive(Clone, Copy)]
struct Shape {
    k: usize,
    full: usize,
    tail: usize,
    panel_len: usize,
    out: usize,
}

/// Requantization constants of one panel (64-bit lanes split into even and odd channels).
#[derive(Clone, Copy)]
pub(crate) struct Panel {
    pub(crate) bias: __m512i,
    m_even: __m512i,
    m_odd: __m512i,
    r_even: __m512i,
    r_odd: __m512i,
    round_even: __m512i,
    round_odd: __m512i,
    lo: __m512i,
    hi: __m512i,
    pub(crate) mask: u16,
    pub(crate) first: usize,
}

#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub(crate) unsafe fn panel_consts(p: &DenseParams<'_>, panel: usize, acc: bool) -> Panel {
    let first = panel * PANEL_ROWS;
    let n = (p.out_dim - first).min(PANEL_ROWS);
    let mask = ((1u32 << n) - 1) as u16;
    // SAFETY: masked loads touch only channels < out_dim, which the caller checked exist.
    unsafe {
        let bias = _mm512_maskz_loadu_epi32(mask, p.bias.as_ptr().add(first));
        let (m, sh) = if acc {
            (_mm512_setzero_si512(), _mm512_setzero_si512())
        } else {
            (
                _mm512_maskz_loadu_epi32(mask, p.multiplier.as_ptr().add(first)),
                _mm512_cvtepi8_epi32(_mm_maskz_loadu_epi8(mask, p.shift.as_ptr().add(first))),
            )
        };
        let sh = _mm512_max_epi32(_mm512_min_epi32(sh, _mm512_set1_epi32(31)), _mm512_set1_epi32(-30));
        let r = _mm512_add_epi32(sh, _mm512_set1_epi32(31));
        let r_even = _mm512_and_si512(r, _mm512_set1_epi64(0xFFFF_FFFF));
        let r_odd = _mm512_srli_epi64(r, 32);
        let one = _mm512_set1_epi64(1);
        Panel {
            bias,
            m_even: m,
            m_odd: _mm512_srli_epi64(m, 32),
            r_even,
            r_odd,
            round_even: _mm512_sllv_epi64(one, _mm512_sub_epi64(r_even, one)),
            round_odd: _mm512_sllv_epi64(one, _mm512_sub_epi64(r_odd, one)),
            lo: _mm512_set1_epi64(p.lo as i64),
            hi: _mm512_set1_epi64(p.hi as i64),
            mask,
            first,
        }
    }
}

/// [`super::requantize`] on 16 lanes: `clamp((v * m + 2^(r-1)) >> r, lo, hi)` in i64.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
pub(crate) fn requantize16(v: __m512i, q: &Panel) -> __m512i {
    let pe = _mm512_mul_epi32(v, q.m_even);
    let po = _mm512_mul_epi32(_mm512_srli_epi64(v, 32), q.m_odd);
    let ye = _mm512_srav_epi64(_mm512_add_epi64(pe, q.round_even), q.r_even);
    let yo = _mm512_srav_epi64(_mm512_add_epi64(po, q.round_odd), q.r_odd);
    let ye = _mm512_min_epi64(_mm512_max_epi64(ye, q.lo), q.hi);
    let yo = _mm512_min_epi64(_mm512_max_epi64(yo, q.lo), q.hi);
    _mm512_mask_blend_epi32(0xAAAA, ye, _mm512_slli_epi64(yo, 32))
}

/// Four input bytes of a row as one little-endian word, zero past `in_dim`.
#[inline(always)]
unsafe fn tail_word(row: *const i8, start: usize, n: usize) -> i32 {
    let mut v = 0u32;
    for j in 0..n {
        // SAFETY: start + j < in_dim, inside the row.
        v |= (unsafe { *row.add(start + j) } as u8 as u32) << (8 * j);
    }
    v as i32
}

/// The weights of input group `g` in each of `P` panels, made unsigned (`w ^ 0x80`): one load
/// and one xor per panel. A macro, not a function: the hot loop's code must not hang on an
/// inlining decision.
macro_rules! unsigned_weights {
    ($w:expr, $s:expr, $g:expr, $flip:expr, $P:ident) => {{
        let mut wv = [$flip; $P];
        for p in 0..$P {
            wv[p] = _mm512_xor_si512(
                _mm512_loadu_si512($w.add(p * $s.panel_len + $g * GROUP_BYTES).cast()),
                $flip,
            );
        }
        wv
    }};
}

/// `R` rows x `P` panels: accumulate, then store accumulators (`ACC`) or requantized bytes.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
#[allow(clippy::needless_range_loop)] // constant indices keep the accumulators in registers
unsafe fn tile<const R: usize, const P: usize, const ACC: bool>(
    s: &Shape,
    x: *const i8,
    sums: *const i32,
    w: *const i8,
    panels: &[Panel; 2],
    out: *mut u8,
) {
    let flip = _mm512_set1_epi8(-128);
    let mut acc = [[_mm512_setzero_si512(); P]; R];
    // SAFETY (whole body): the caller checked that R rows of `in_dim` inputs start at `x`, that
    // P panels of `panel_len` bytes start at `w`, and that the output rows exist; loads stay in
    // full input groups (the tail is read byte by byte) and stores are masked to real channels.
    unsafe {
        for g in 0..s.full {
            let wv = unsigned_weights!(w, s, g, flip, P);
            for r in 0..R {
                let xb = _mm512_set1_epi32(x.add(r * s.k + g * K_GROUP).cast::<i32>().read_unaligned());
                for p in 0..P {
                    acc[r][p] = _mm512_dpbusd_epi32(acc[r][p], wv[p], xb);
                }
            }
        }
        if s.tail > 0 {
            let g = s.full;
            let wv = unsigned_weights!(w, s, g, flip, P);
            for r in 0..R {
                let xb = _mm512_set1_epi32(tail_word(x.add(r * s.k), g * K_GROUP, s.tail));
                for p in 0..P {
                    acc[r][p] = _mm512_dpbusd_epi32(acc[r][p], wv[p], xb);
                }
            }
        }
        for (r, a) in acc.iter().enumerate() {
            let corr = _mm512_set1_epi32((*sums.add(r)).wrapping_mul(128));
            for (av, q) in a.iter().zip(panels) {
                let v = _mm512_sub_epi32(_mm512_add_epi32(*av, q.bias), corr);
                let at = r * s.out + q.first;
                if ACC {
                    _mm512_mask_storeu_epi32(out.cast::<i32>().add(at).cast(), q.mask, v);
                } else {
                    _mm512_mask_cvtepi32_storeu_epi8(
                        out.cast::<i8>().add(at).cast(),
                        q.mask,
                        requantize16(v, q),
                    );
                }
            }
        }
    }
}

macro_rules! by_rows {
    ($nr:expr, $p:literal, $acc:ident, ($($a:expr),*)) => {
        match $nr {
            1 => tile::<1, $p, $acc>($($a),*),
            2 => tile::<2, $p, $acc>($($a),*),
            3 => tile::<3, $p, $acc>($($a),*),
            4 => tile::<4, $p, $acc>($($a),*),
            5 => tile::<5, $p, $acc>($($a),*),
            6 => tile::<6, $p, $acc>($($a),*),
            7 => tile::<7, $p, $acc>($($a),*),
            8 => tile::<8, $p, $acc>($($a),*),
            9 => tile::<9, $p, $acc>($($a),*),
            10 => tile::<10, $p, $acc>($($a),*),
            11 => tile::<11, $p, $acc>($($a),*),
            _ => tile::<12, $p, $acc>($($a),*),
        }
    };
}

const MAX_ROWS: usize = 12;

#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
unsafe fn run<const ACC: bool>(p: &DenseParams<'_>, input: &[i8], batch: usize, out: *mut u8) {
    let k = p.in_dim;
    let s = Shape {
        k,
        full: k / K_GROUP,
        tail: k % K_GROUP,
        panel_len: k.div_ceil(K_GROUP) * GROUP_BYTES,
        out: p.out_dim,
    };
    let panels = p.out_dim.div_ceil(PANEL_ROWS);
    let mut sums = [0i32; ROW_CHUNK];
    let mut c = 0;
    while c < batch {
        let n = (batch - c).min(ROW_CHUNK);
        let x0 = unsafe { input.as_ptr().add(c * k) };
        for (r, sum) in sums.iter_mut().enumerate().take(n) {
            let row = input.get((c + r) * k..(c + r + 1) * k).unwrap_or(&[]);
            *sum = row.iter().fold(0i32, |a, &v| a.wrapping_add(v as i32));
        }
        let mut pp = 0;
        while pp < panels {
            let np = (panels - pp).min(2);
            let a = unsafe { panel_consts(p, pp, ACC) };
            let b = if np == 2 { unsafe { panel_consts(p, pp + 1, ACC) } } else { a };
            let pair = [a, b];
            let w = unsafe { p.weights.as_ptr().add(pp * s.panel_len) };
            let mut rb = 0;
            while rb < n {
                let nr = (n - rb).min(MAX_ROWS);
                let el = if ACC { 4 } else { 1 };
                // SAFETY: rows c + rb .. c + rb + nr exist in input and output (checked by the caller).
                unsafe {
                    let x = x0.add(rb * k);
                    let sp = sums.as_ptr().add(rb);
                    let o = out.add((c + rb) * s.out * el);
                    if np == 2 {
                        by_rows!(nr, 2, ACC, (&s, x, sp, w, &pair, o));
                    } else {
                        by_rows!(nr, 1, ACC, (&s, x, sp, w, &pair, o));
                    }
                }
                rb += nr;
            }
            pp += np;
        }
        c += n;
    }
}

/// [`dense_s8_scalar`] on AVX-512 VNNI.
///
/// # Safety
/// The CPU must support `avx512f`, `avx512bw`, `avx512vl` and `avx512vnni`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dense_s8_avx512vnni(p: &DenseParams<'_>, input: &[i8], batch: usize, output: &mut [i8]) {
    if !simd_shapes_ok(p, input.len(), batch, output.len(), false) {
        return dense_s8_scalar(p, input, batch, output);
    }
    unsafe { run::<false>(p, input, batch, output.as_mut_ptr().cast()) }
}

/// [`dense_s8_acc_scalar`] on AVX-512 VNNI.
///
/// # Safety
/// The CPU must support `avx512f`, `avx512bw`, `avx512vl` and `avx512vnni`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dense_s8_acc_avx512vnni(p: &DenseParams<'_>, input: &[i8], batch: usize, acc: &mut [i32]) {
    if !simd_shapes_ok(p, input.len(), batch, acc.len(), true) {
        return dense_s8_acc_scalar(p, input, batch, acc);
    }
    unsafe { run::<true>(p, input, batch, acc.as_mut_ptr().cast()) }
}
