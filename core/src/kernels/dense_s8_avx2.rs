//! Dense layer on 256-bit vectors: AVX-VNNI (`vpdpbusd` ymm, desktop Intel Core) and plain AVX2,
//! both bit-identical to [`dense_s8_scalar`].
//!
//! - AVX-VNNI: weights made unsigned in registers (`w ^ 0x80`), activations signed, the per-row
//!   `128 * sum x` subtracted in the epilogue (as in the AVX-512 path). 6 rows x 16 channels.
//! - AVX2: `vpmaddubsw(|x|, sign(w, x))` then `vpmaddwd` with ones. Exact because `|w| <= 127`
//!   (the packed form never holds -128) and `|x| <= 128`, so a pair sum is at most 32512 and the
//!   16-bit step never saturates. 4 rows x 16 channels.
//!
//! The requantization is the scalar rule in i64 lanes. AVX2 has no 64-bit arithmetic shift or
//! min/max: the shift is a logical one on a biased sum (exact, see `round_shift`), and the clamp
//! runs on 32-bit lanes where the layer's shifts guarantee the values fit (compares and blends
//! on 64-bit lanes otherwise).

use super::dense_s8::{
    DenseParams, GROUP_BYTES, K_GROUP, PANEL_ROWS, dense_s8_acc_scalar, dense_s8_scalar, simd_shapes_ok,
};

const ROW_CHUNK: usize = 64;

macro_rules! dense_256 {
    ($module:ident, $features:literal, $vnni:expr, $max_rows:literal, $dp:ident) => {
        mod $module {
            use core::arch::x86_64::*;

            use super::{DenseParams, GROUP_BYTES, K_GROUP, PANEL_ROWS, ROW_CHUNK};

            const VNNI: bool = $vnni;
            const MAX_ROWS: usize = $max_rows;

            #[derive(Clone, Copy)]
            pub(super) struct Shape {
                k: usize,
                full: usize,
                tail: usize,
                panel_len: usize,
                out: usize,
            }

            /// Requantization constants of one panel, per 8-channel half.
            #[derive(Clone, Copy)]
            struct Panel {
                bias: [__m256i; 2],
                m_even: [__m256i; 2],
                m_odd: [__m256i; 2],
                r_even: [__m256i; 2],
                r_odd: [__m256i; 2],
                /// `2^(r-1) + 2^62`: the rounding term and the bias that makes the sum
                /// non-negative (see [`requantize8`]).
                round_even: [__m256i; 2],
                round_odd: [__m256i; 2],
                /// `2^(62-r)`, the biased shift's excess.
                excess_even: [__m256i; 2],
                excess_odd: [__m256i; 2],
                lo: __m256i,
                hi: __m256i,
                lo32: __m256i,
                hi32: __m256i,
                /// Every channel's shifted value fits in an i32, so the clamp can run on 32-bit
                /// lanes.
                narrow: bool,
                n: usize,
                first: usize,
            }

            #[target_feature(enable = $features)]
            fn panel_consts(p: &DenseParams<'_>, panel: usize, acc: bool) -> Panel {
                let first = panel * PANEL_ROWS;
                let n = p.out_dim.saturating_sub(first).min(PANEL_ROWS);
                // Copies so a short last panel never reads past the channel slices.
                let (mut b, mut m, mut sh) = ([0i32; 16], [0i32; 16], [0i32; 16]);
                let ch = first..first + n;
                b.iter_mut().zip(p.bias.get(ch.clone()).unwrap_or(&[])).for_each(|(d, s)| *d = *s);
                if !acc {
                    m.iter_mut().zip(p.multiplier.get(ch.clone()).unwrap_or(&[])).for_each(|(d, s)| *d = *s);
                    sh.iter_mut()
                        .zip(p.shift.get(ch).unwrap_or(&[]))
                        .for_each(|(d, s)| *d = (*s).clamp(-30, 31) as i32);
                }
                // (acc * m + 2^(r-1)) >> r fits in an i32 for every i32 acc when r >= 32, and
                // when r = 31 unless m = i32::MIN (|acc * m| <= 2^62 - 2^31 then).
                let narrow = m.iter().zip(&sh).all(|(&m, &s)| s >= 1 || (s == 0 && m != i32::MIN));
                let ld = |a: &[i32; 16], h: usize| {
                    // SAFETY: 8 values from a 16-value array, h in 0..2.
                    unsafe { _mm256_loadu_si256(a.as_ptr().add(8 * h).cast()) }
                };
                let zero = _mm256_setzero_si256();
                let one = _mm256_set1_epi64x(1);
                let lo32 = _mm256_set1_epi64x(0xFFFF_FFFF);
                let bias62 = _mm256_set1_epi64x(1 << 62);
                let mut q = Panel {
                    bias: [ld(&b, 0), ld(&b, 1)],
                    m_even: [zero; 2],
                    m_odd: [zero; 2],
                    r_even: [zero; 2],
                    r_odd: [zero; 2],
                    round_even: [zero; 2],
                    round_odd: [zero; 2],
                    excess_even: [zero; 2],
                    excess_odd: [zero; 2],
                    lo: _mm256_set1_epi64x(p.lo as i64),
                    hi: _mm256_set1_epi64x(p.hi as i64),
                    lo32: _mm256_set1_epi32(p.lo),
                    hi32: _mm256_set1_epi32(p.hi),
                    narrow,
                    n,
                    first,
                };
                let round =
                    |r: __m256i| _mm256_add_epi64(_mm256_sllv_epi64(one, _mm256_sub_epi64(r, one)), bias62);
                let excess = |r: __m256i| _mm256_srlv_epi64(bias62, r);
                for h in 0..2 {
                    let mv = ld(&m, h);
                    let r = _mm256_add_epi32(ld(&sh, h), _mm256_set1_epi32(31));
                    q.m_even[h] = mv;
                    q.m_odd[h] = _mm256_srli_epi64(mv, 32);
                    q.r_even[h] = _mm256_and_si256(r, lo32);
                    q.r_odd[h] = _mm256_srli_epi64(r, 32);
                    q.round_even[h] = round(q.r_even[h]);
                    q.round_odd[h] = round(q.r_odd[h]);
                    q.excess_even[h] = excess(q.r_even[h]);
                    q.excess_odd[h] = excess(q.r_odd[h]);
                }
                q
            }

            /// `(prod + 2^(r-1)) >> r` (arithmetic) on 64-bit lanes, `r` in `1..=62`. AVX2 has
            /// no 64-bit arithmetic shift; a logical one is exact on the biased sum instead:
            /// `prod + 2^62 >= 2^31` for every i32 x i32 product, and `2^62` is a multiple of
            /// `2^r`, so `(prod + 2^(r-1) + 2^62) >> r = ((prod + 2^(r-1)) >> r) + 2^(62-r)`
            /// (the sum stays below 2^64).
            #[target_feature(enable = $features)]
            #[inline]
            fn round_shift(prod: __m256i, round: __m256i, r: __m256i, excess: __m256i) -> __m256i {
                _mm256_sub_epi64(_mm256_srlv_epi64(_mm256_add_epi64(prod, round), r), excess)
            }

            #[target_feature(enable = $features)]
            #[inline]
            fn clamp64(y: __m256i, lo: __m256i, hi: __m256i) -> __m256i {
                let y = _mm256_blendv_epi8(y, lo, _mm256_cmpgt_epi64(lo, y));
                _mm256_blendv_epi8(y, hi, _mm256_cmpgt_epi64(y, hi))
            }

            /// The scalar requantization on 8 lanes. Where every shifted value fits in an i32
            /// (the usual case: `shift >= 0`), the clamp runs on the packed 32-bit lanes.
            #[target_feature(enable = $features)]
            #[inline]
            fn requantize8(v: __m256i, q: &Panel, h: usize) -> __m256i {
                let pe = _mm256_mul_epi32(v, q.m_even[h]);
                let po = _mm256_mul_epi32(_mm256_srli_epi64(v, 32), q.m_odd[h]);
                let ye = round_shift(pe, q.round_even[h], q.r_even[h], q.excess_even[h]);
                let yo = round_shift(po, q.round_odd[h], q.r_odd[h], q.excess_odd[h]);
                if q.narrow {
                    let y = _mm256_blend_epi32(ye, _mm256_slli_epi64(yo, 32), 0b1010_1010);
                    _mm256_min_epi32(_mm256_max_epi32(y, q.lo32), q.hi32)
                } else {
                    let ye = clamp64(ye, q.lo, q.hi);
                    let yo = clamp64(yo, q.lo, q.hi);
                    _mm256_blend_epi32(ye, _mm256_slli_epi64(yo, 32), 0b1010_1010)
                }
            }

            #[inline(always)]
            unsafe fn tail_word(row: *const i8, start: usize, n: usize) -> i32 {
                let mut v = 0u32;
                for j in 0..n {
                    // SAFETY: start + j < in_dim, inside the row.
                    v |= (unsafe { *row.add(start + j) } as u8 as u32) << (8 * j);
                }
                v as i32
            }

            /// One group of 4 inputs of `R` rows (row `r`'s word at `x + r * stride`) against the
            /// two halves of a panel. Each word is broadcast straight from memory: staging the
            /// words in an array first made the compiler copy them through the stack.
            ///
            /// # Safety
            /// `R` words of 4 bytes must be readable at `x + r * stride`.
            #[target_feature(enable = $features)]
            #[inline]
            #[allow(clippy::needless_range_loop)] // constant indices keep the accumulators in registers
            unsafe fn step<const R: usize>(
                acc: &mut [[__m256i; 2]; R],
                wv: [__m256i; 2],
                x: *const i8,
                stride: usize,
            ) {
                // SAFETY: the caller's contract.
                let word = |r: usize| unsafe { x.add(r * stride).cast::<i32>().read_unaligned() };
                if VNNI {
                    let flip = _mm256_set1_epi8(-128);
                    let wu = [_mm256_xor_si256(wv[0], flip), _mm256_xor_si256(wv[1], flip)];
                    for r in 0..R {
                        let xb = _mm256_set1_epi32(word(r));
                        for h in 0..2 {
                            acc[r][h] = dpbusd(acc[r][h], wu[h], xb);
                        }
                    }
                } else {
                    let ones = _mm256_set1_epi16(1);
                    for r in 0..R {
                        let xb = _mm256_set1_epi32(word(r));
                        let ax = _mm256_abs_epi8(xb);
                        for h in 0..2 {
                            let p16 = _mm256_maddubs_epi16(ax, _mm256_sign_epi8(wv[h], xb));
                            acc[r][h] = _mm256_add_epi32(acc[r][h], _mm256_madd_epi16(p16, ones));
                        }
                    }
                }
            }

            #[target_feature(enable = $features)]
            #[inline]
            fn dpbusd(acc: __m256i, a: __m256i, b: __m256i) -> __m256i {
                $dp(acc, a, b)
            }

            /// Stand-in for `vpdpbusd` in the instance without VNNI (never called there).
            #[allow(dead_code)]
            #[inline(always)]
            fn no_vnni(acc: __m256i, _: __m256i, _: __m256i) -> __m256i {
                acc
            }

            /// `R` rows x one panel: accumulate, then store accumulators (`ACC`) or bytes.
            #[target_feature(enable = $features)]
            #[inline]
            #[allow(clippy::needless_range_loop)]
            unsafe fn tile<const R: usize, const ACC: bool>(
                s: &Shape,
                x: *const i8,
                sums: *const i32,
                w: *const i8,
                q: &Panel,
                out: *mut u8,
            ) {
                let mut acc = [[_mm256_setzero_si256(); 2]; R];
                // SAFETY (whole body): the caller checked that R rows of `in_dim` inputs start at
                // `x`, a panel of `panel_len` bytes at `w`, and that the output rows exist; input
                // loads stay in full groups (the tail is read byte by byte) and partial output
                // panels go through a stack buffer.
                unsafe {
                    for g in 0..s.full {
                        let wp = w.add(g * GROUP_BYTES);
                        let wv = [_mm256_loadu_si256(wp.cast()), _mm256_loadu_si256(wp.add(32).cast())];
                        step::<R>(&mut acc, wv, x.add(g * K_GROUP), s.k);
                    }
                    if s.tail > 0 {
                        let g = s.full;
                        let wp = w.add(g * GROUP_BYTES);
                        let wv = [_mm256_loadu_si256(wp.cast()), _mm256_loadu_si256(wp.add(32).cast())];
                        let mut xw = [0i32; R];
                        for r in 0..R {
                            xw[r] = tail_word(x.add(r * s.k), g * K_GROUP, s.tail);
                        }
                        step::<R>(&mut acc, wv, xw.as_ptr().cast(), 4);
                    }
                    for r in 0..R {
                        let corr = _mm256_set1_epi32(if VNNI { (*sums.add(r)).wrapping_mul(128) } else { 0 });
                        let v0 = _mm256_sub_epi32(_mm256_add_epi32(acc[r][0], q.bias[0]), corr);
                        let v1 = _mm256_sub_epi32(_mm256_add_epi32(acc[r][1], q.bias[1]), corr);
                        let at = r * s.out + q.first;
                        if ACC {
                            let dst = out.cast::<i32>().add(at);
                            if q.n == PANEL_ROWS {
                                _mm256_storeu_si256(dst.cast(), v0);
                                _mm256_storeu_si256(dst.add(8).cast(), v1);
                            } else {
                                let mut buf = [0i32; 16];
                                _mm256_storeu_si256(buf.as_mut_ptr().cast(), v0);
                                _mm256_storeu_si256(buf.as_mut_ptr().add(8).cast(), v1);
                                core::ptr::copy_nonoverlapping(buf.as_ptr(), dst, q.n);
                            }
                        } else {
                            let y0 = requantize8(v0, q, 0);
                            let y1 = requantize8(v1, q, 1);
                            // Values are already within [lo, hi] (int8), so packing is exact.
                            let t = _mm256_permute4x64_epi64(_mm256_packs_epi32(y0, y1), 0b11_01_10_00);
                            let b =
                                _mm_packs_epi16(_mm256_castsi256_si128(t), _mm256_extracti128_si256(t, 1));
                            let dst = out.cast::<i8>().add(at);
                            if q.n == PANEL_ROWS {
                                _mm_storeu_si128(dst.cast(), b);
                            } else {
                                let mut buf = [0i8; 16];
                                _mm_storeu_si128(buf.as_mut_ptr().cast(), b);
                                core::ptr::copy_nonoverlapping(buf.as_ptr(), dst, q.n);
                            }
                        }
                    }
                }
            }

            #[target_feature(enable = $features)]
            pub(super) unsafe fn run<const ACC: bool>(
                p: &DenseParams<'_>,
                input: &[i8],
                batch: usize,
                out: *mut u8,
            ) {
                let k = p.in_dim;
                let s = Shape {
                    k,
                    full: k / K_GROUP,
                    tail: k % K_GROUP,
                    panel_len: k.div_ceil(K_GROUP) * GROUP_BYTES,
                    out: p.out_dim,
                };
                let panels = p.out_dim.div_ceil(PANEL_ROWS);
                let el = if ACC { 4 } else { 1 };
                let mut sums = [0i32; ROW_CHUNK];
                let mut c = 0;
                while c < batch {
                    let n = (batch - c).min(ROW_CHUNK);
                    if VNNI {
                        for (r, sum) in sums.iter_mut().enumerate().take(n) {
                            let row = input.get((c + r) * k..(c + r + 1) * k).unwrap_or(&[]);
                            *sum = row.iter().fold(0i32, |a, &v| a.wrapping_add(v as i32));
                        }
                    }
                    for pi in 0..panels {
                        let q = panel_consts(p, pi, ACC);
                        let mut rb = 0;
                        while rb < n {
                            let nr = (n - rb).min(MAX_ROWS);
                            // SAFETY: rows c + rb .. c + rb + nr exist in input and output, and
                            // panel pi in the weights (checked by the caller).
                            unsafe {
                                let x = input.as_ptr().add((c + rb) * k);
                                let w = p.weights.as_ptr().add(pi * s.panel_len);
                                let sp = sums.as_ptr().add(rb);
                                let o = out.add((c + rb) * s.out * el);
                                match nr {
                                    1 => tile::<1, ACC>(&s, x, sp, w, &q, o),
                                    2 => tile::<2, ACC>(&s, x, sp, w, &q, o),
                                    3 => tile::<3, ACC>(&s, x, sp, w, &q, o),
                                    4 => tile::<4, ACC>(&s, x, sp, w, &q, o),
                                    5 if MAX_ROWS >= 5 => tile::<5, ACC>(&s, x, sp, w, &q, o),
                                    _ if MAX_ROWS >= 6 => tile::<6, ACC>(&s, x, sp, w, &q, o),
                                    _ => tile::<4, ACC>(&s, x, sp, w, &q, o),
                                }
                            }
                            rb += nr;
                        }
                    }
                    c += n;
                }
            }
        }
    };
}

dense_256!(vnni256, "avx2,avxvnni", true, 6, _mm256_dpbusd_avx_epi32);
dense_256!(plain256, "avx2", false, 4, no_vnni);

/// [`dense_s8_scalar`] on AVX-VNNI (256-bit).
///
/// # Safety
/// The CPU must support `avx2` and `avxvnni`.
#[target_feature(enable = "avx2,avxvnni")]
pub unsafe fn dense_s8_avxvnni(p: &DenseParams<'_>, input: &[i8], batch: usize, output: &mut [i8]) {
    if !simd_shapes_ok(p, input.len(), batch, output.len(), false) {
        return dense_s8_scalar(p, input, batch, output);
    }
    unsafe { vnni256::run::<false>(p, input, batch, output.as_mut_ptr().cast()) }
}

/// [`dense_s8_acc_scalar`] on AVX-VNNI (256-bit).
///
/// # Safety
/// The CPU must support `avx2` and `avxvnni`.
#[target_feature(enable = "avx2,avxvnni")]
pub unsafe fn dense_s8_acc_avxvnni(p: &DenseParams<'_>, input: &[i8], batch: usize, acc: &mut [i32]) {
    if !simd_shapes_ok(p, input.len(), batch, acc.len(), true) {
        return dense_s8_acc_scalar(p, input, batch, acc);
    }
    unsafe { vnni256::run::<true>(p, input, batch, acc.as_mut_ptr().cast()) }
}

/// [`dense_s8_scalar`] on AVX2.
///
/// # Safety
/// The CPU must support `avx2`.
#[target_feature(enable = "avx2")]
pub unsafe fn dense_s8_avx2(p: &DenseParams<'_>, input: &[i8], batch: usize, output: &mut [i8]) {
    if !simd_shapes_ok(p, input.len(), batch, output.len(), false) {
        return dense_s8_scalar(p, input, batch, output);
    }
    unsafe { plain256::run::<false>(p, input, batch, output.as_mut_ptr().cast()) }
}

/// [`dense_s8_acc_scalar`] on AVX2.
///
/// # Safety
/// The CPU must support `avx2`.
#[target_feature(enable = "avx2")]
pub unsafe fn dense_s8_acc_avx2(p: &DenseParams<'_>, input: &[i8], batch: usize, acc: &mut [i32]) {
    if !simd_shapes_ok(p, input.len(), batch, acc.len(), true) {
        return dense_s8_acc_scalar(p, input, batch, acc);
    }
    unsafe { plain256::run::<true>(p, input, batch, acc.as_mut_ptr().cast()) }
}
