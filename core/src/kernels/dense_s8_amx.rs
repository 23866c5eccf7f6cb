//! Dense layer on AMX-INT8 (`tdpbssd`), bit-identical to [`dense_s8_scalar`]. Hand-written
//! inline asm: stable Rust has no AMX intrinsics and no crate does int8 AMX.
//!
//! `tdpbssd C, A, B` adds to each i32 `C[m][n]` the sum over `k` of the four signed byte
//! products of `A[m][4k..4k+4]` and `B[k][4n..4n+4]` (wrapping, exactly like the scalar
//! reference's sums). Signed x signed: no offset and no weight-sum correction (unlike
//! `vpdpbusd`). The packed weight layout is already the B operand: one column group of a panel is
//! 16 channels x 4 bytes = one 64-byte B row, so 16 consecutive groups (1 KiB) are one B tile.
//! A is 16 activation rows x 64 bytes, loaded straight from the input with the row stride
//! `in_dim`; a chunk past `in_dim` or past the last row goes through a zero-padded copy.
//!
//! Blocking: 32 rows x 32 channels, four C tiles (tmm0..3), two A (tmm4, 5) and two B (tmm6, 7)
//! per 64 inputs, four `tdpbssd`. The epilogue (bias, requantization, clamp) is the AVX-512
//! path's, on the tiles stored to the stack. Batches below 16 rows run the AVX-512 VNNI kernel
//! (same bits; a tile would be mostly padding).

use core::arch::asm;
use core::arch::x86_64::*;

use super::amx::AmxGrant;
use super::dense_s8::{DenseParams, GROUP_BYTES, K_GROUP, PANEL_ROWS, simd_shapes_ok};
use super::dense_s8_avx512vnni::{Panel, panel_consts, requantize16};
use super::{dense_s8_acc_avx512vnni, dense_s8_avx512vnni};

const TILE_ROWS: usize = 16;
/// Bytes per tile row (16 column groups of 4 inputs).
const TILE_COLS: usize = 64;
const TILE_BYTES: usize = TILE_ROWS * TILE_COLS;
/// Smallest batch run on tiles.
pub(crate) const AMX_MIN_BATCH: usize = 16;
/// Activation bytes of one row super-block (kept in L1 across the panel pairs).
const SUPER_BYTES: usize = 24 * 1024;

/// `ldtilecfg` operand: palette 1, tmm0..7 all 16 rows x 64 bytes.
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

static CONFIG: TileConfig = {
    let mut c = [0u8; 64];
    c[0] = 1;
    let mut t = 0;
    while t < 8 {
        c[16 + 2 * t] = TILE_COLS as u8;
        c[48 + t] = TILE_ROWS as u8;
        t += 1;
    }
    TileConfig(c)
};

#[repr(C, align(64))]
struct Staging {
    a: [[u8; TILE_BYTES]; 2],
    b: [[u8; TILE_BYTES]; 2],
    /// Two sets of four C tiles: one being computed, one waiting for its epilogue.
    c: [[[i32; TILE_ROWS * PANEL_ROWS]; 4]; 2],
}

#[derive(Clone, Copy)]
struct Shape {
    k: usize,
    groups: usize,
    chunks: usize,
    panel_len: usize,
    out: usize,
}

/// `tileloadd tmm<T>, [base + stride]`.
#[inline(always)]
unsafe fn load<const T: u8>(base: *const u8, stride: usize) {
    // SAFETY (all arms): the caller guarantees 16 rows of 64 bytes at `base` with `stride`.
    unsafe {
        match T {
            4 => {
                asm!("tileloadd tmm4, [{b} + {s}*1]", b = in(reg) base, s = in(reg) stride, options(nostack, readonly))
            }
            5 => {
                asm!("tileloadd tmm5, [{b} + {s}*1]", b = in(reg) base, s = in(reg) stride, options(nostack, readonly))
            }
            6 => {
                asm!("tileloadd tmm6, [{b} + {s}*1]", b = in(reg) base, s = in(reg) stride, options(nostack, readonly))
            }
            _ => {
                asm!("tileloadd tmm7, [{b} + {s}*1]", b = in(reg) base, s = in(reg) stride, options(nostack, readonly))
            }
        }
    }
}

/// `tdpbssd tmm<2 m + n>, tmm<4 + m>, tmm<6 + n>`.
#[inline(always)]
unsafe fn dot<const M: u8, const N: u8>() {
    // SAFETY: register-only tile instruction; the tile configuration is loaded.
    unsafe {
        match (M, N) {
            (0, 0) => asm!("tdpbssd tmm0, tmm4, tmm6", options(nostack, nomem)),
            (0, _) => asm!("tdpbssd tmm1, tmm4, tmm7", options(nostack, nomem)),
            (_, 0) => asm!("tdpbssd tmm2, tmm5, tmm6", options(nostack, nomem)),
            _ => asm!("tdpbssd tmm3, tmm5, tmm7", options(nostack, nomem)),
        }
    }
}

/// Zeroes the C tiles tmm0..3.
#[inline(always)]
unsafe fn zero_c() {
    // SAFETY: register-only tile instructions; the tile configuration is loaded.
    unsafe {
        asm!("tilezero tmm0", "tilezero tmm1", "tilezero tmm2", "tilezero tmm3", options(nostack, nomem));
    }
}

/// Stores tmm0..3 to `c` (16 rows x 16 i32 each).
#[inline(always)]
unsafe fn store_c(c: &mut [[i32; TILE_ROWS * PANEL_ROWS]; 4]) {
    let s = PANEL_ROWS * 4;
    // SAFETY: each destination is 16 rows of 64 bytes.
    unsafe {
        asm!("tilestored [{b} + {s}*1], tmm0", b = in(reg) c[0].as_mut_ptr(), s = in(reg) s, options(nostack));
        asm!("tilestored [{b} + {s}*1], tmm1", b = in(reg) c[1].as_mut_ptr(), s = in(reg) s, options(nostack));
        asm!("tilestored [{b} + {s}*1], tmm2", b = in(reg) c[2].as_mut_ptr(), s = in(reg) s, options(nostack));
        asm!("tilestored [{b} + {s}*1], tmm3", b = in(reg) c[3].as_mut_ptr(), s = in(reg) s, options(nostack));
    }
}

/// A operand `T` for rows `x .. x + rows` (`rows <= 16`), input bytes `at .. at + 64`: straight
/// from the input when the whole 16 x 64 block is inside it, else through `buf` (zero past
/// `in_dim` and past `rows`).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
unsafe fn load_a<const T: u8>(s: &Shape, x: *const i8, rows: usize, at: usize, buf: &mut [u8; TILE_BYTES]) {
    // SAFETY: the caller guarantees `rows` rows of `in_dim` bytes at `x`; masked loads read only
    // bytes `< in_dim` of real rows.
    unsafe {
        if rows == TILE_ROWS && at + TILE_COLS <= s.k {
            load::<T>(x.add(at).cast(), s.k);
            return;
        }
        let n = (s.k - at).min(TILE_COLS);
        let mask = if n >= 64 { u64::MAX } else { (1u64 << n) - 1 };
        for r in 0..TILE_ROWS {
            let v = if r < rows {
                _mm512_maskz_loadu_epi8(mask, x.add(r * s.k + at))
            } else {
                _mm512_setzero_si512()
            };
            _mm512_store_si512(buf.as_mut_ptr().add(r * TILE_COLS).cast(), v);
        }
        load::<T>(buf.as_ptr(), TILE_COLS);
    }
}

/// B operand `T`: column groups `16 j ..` of the panel at `w`, through `buf` (zero-padded) for a
/// last chunk of fewer than 16 groups.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
unsafe fn load_b<const T: u8>(s: &Shape, w: *const i8, j: usize, buf: &mut [u8; TILE_BYTES]) {
    let g0 = j * TILE_ROWS;
    let n = (s.groups - g0).min(TILE_ROWS);
    // SAFETY: the panel holds `groups` groups of 64 bytes at `w`.
    unsafe {
        let src = w.add(g0 * GROUP_BYTES);
        if n == TILE_ROWS {
            load::<T>(src.cast(), GROUP_BYTES);
            return;
        }
        for r in 0..TILE_ROWS {
            let v = if r < n {
                _mm512_loadu_si512(src.add(r * GROUP_BYTES).cast())
            } else {
                _mm512_setzero_si512()
            };
            _mm512_store_si512(buf.as_mut_ptr().add(r * TILE_COLS).cast(), v);
        }
        load::<T>(buf.as_ptr(), TILE_COLS);
    }
}

/// A computed block whose accumulators wait in `Staging::c[buf]` for their epilogue.
#[derive(Clone, Copy)]
struct Pending {
    rows: [usize; 2],
    nb: usize,
    out: *mut u8,
    panels: [Panel; 2],
    buf: usize,
}

/// `MB` row tiles (rows `x .. x + rows`, `16 (MB - 1) < rows <= 16 MB`) x `NB` panels into the
/// C tiles; then the epilogue of the previous block (`prev`), which the vector units run while
/// the tile unit still works on this one (software pipelining; on this machine the tick is
/// bound by the tile loads rather than the epilogue, so it gained little); then this block's
/// tiles to `Staging::c[buf]`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
unsafe fn block<const MB: usize, const NB: usize, const ACC: bool>(
    s: &Shape,
    x: *const i8,
    rows: usize,
    w: *const i8,
    st: &mut Staging,
    buf: usize,
    prev: Option<Pending>,
) {
    let rows0 = rows.min(TILE_ROWS);
    let rows1 = rows.saturating_sub(TILE_ROWS);
    // SAFETY (whole body): the caller checked the rows, panels and outputs exist; see the loaders.
    unsafe {
        zero_c();
        let [a0, a1] = &mut st.a;
        let [b0, b1] = &mut st.b;
        for j in 0..s.chunks {
            let at = j * TILE_COLS;
            load_a::<4>(s, x, rows0, at, a0);
            load_b::<6>(s, w, j, b0);
            dot::<0, 0>();
            if NB == 2 {
                load_b::<7>(s, w.add(s.panel_len), j, b1);
                dot::<0, 1>();
            }
            if MB == 2 {
                load_a::<5>(s, x.add(TILE_ROWS * s.k), rows1, at, a1);
                dot::<1, 0>();
                if NB == 2 {
                    dot::<1, 1>();
                }
            }
        }
        if let Some(q) = prev {
            epilogue::<ACC>(s, &q, &st.c[q.buf]);
        }
        store_c(&mut st.c[buf]);
    }
}

/// Bias, requantization and clamp of a stored block, written to its output rows.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
unsafe fn epilogue<const ACC: bool>(s: &Shape, b: &Pending, c: &[[i32; TILE_ROWS * PANEL_ROWS]; 4]) {
    // SAFETY: the block's output rows and channels exist (checked by the caller of `run`).
    unsafe {
        for (m, &nr) in b.rows.iter().enumerate() {
            for (n, q) in b.panels.iter().enumerate().take(b.nb) {
                let c = &c[2 * m + n];
                for r in 0..nr {
                    let v =
                        _mm512_add_epi32(_mm512_loadu_si512(c.as_ptr().add(r * PANEL_ROWS).cast()), q.bias);
                    let at = (m * TILE_ROWS + r) * s.out + q.first;
                    if ACC {
                        _mm512_mask_storeu_epi32(b.out.cast::<i32>().add(at).cast(), q.mask, v);
                    } else {
                        _mm512_mask_cvtepi32_storeu_epi8(
                            b.out.cast::<i8>().add(at).cast(),
                            q.mask,
                            requantize16(v, q),
                        );
                    }
                }
            }
        }
    }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
unsafe fn run<const ACC: bool>(p: &DenseParams<'_>, input: &[i8], batch: usize, out: *mut u8) {
    let k = p.in_dim;
    let groups = k.div_ceil(K_GROUP);
    let s = Shape {
        k,
        groups,
        chunks: groups.div_ceil(TILE_ROWS),
        panel_len: groups * GROUP_BYTES,
        out: p.out_dim,
    };
    let panels = p.out_dim.div_ceil(PANEL_ROWS);
    let el = if ACC { 4 } else { 1 };
    let mut st = Staging {
        a: [[0; TILE_BYTES]; 2],
        b: [[0; TILE_BYTES]; 2],
        c: [[[0; TILE_ROWS * PANEL_ROWS]; 4]; 2],
    };
    // SAFETY: the grant (held by the caller) says tile data is enabled; the configuration is a
    // valid palette-1 layout. The tile state is released before returning.
    unsafe { asm!("ldtilecfg [{c}]", c = in(reg) CONFIG.0.as_ptr(), options(nostack, readonly)) };
    // Rows in super-blocks whose activations (about 24 KiB) stay in L1 while every panel pair
    // passes over them; each pair is then read from L2 once per super-block, not once per 32 rows.
    let super_rows =
        (SUPER_BYTES / k.max(1)).clamp(2 * TILE_ROWS, 4 * 2 * TILE_ROWS) / (2 * TILE_ROWS) * (2 * TILE_ROWS);
    let (mut pending, mut buf) = (None::<Pending>, 0usize);
    let mut s0 = 0;
    while s0 < batch {
        let sn = (batch - s0).min(super_rows);
        let mut pp = 0;
        while pp < panels {
            let np = (panels - pp).min(2);
            // SAFETY: panels pp (and pp + 1) exist.
            let a = unsafe { panel_consts(p, pp, ACC) };
            let b = if np == 2 { unsafe { panel_consts(p, pp + 1, ACC) } } else { a };
            let pair = [a, b];
            let w = unsafe { p.weights.as_ptr().add(pp * s.panel_len) };
            let mut r0 = s0;
            while r0 < s0 + sn {
                let nr = (s0 + sn - r0).min(2 * TILE_ROWS);
                // SAFETY: rows r0 .. r0 + nr exist in input and output (checked by the caller).
                unsafe {
                    let x = input.as_ptr().add(r0 * k);
                    let o = out.add(r0 * s.out * el);
                    match (nr > TILE_ROWS, np == 2) {
                        (true, true) => block::<2, 2, ACC>(&s, x, nr, w, &mut st, buf, pending),
                        (true, false) => block::<2, 1, ACC>(&s, x, nr, w, &mut st, buf, pending),
                        (false, true) => block::<1, 2, ACC>(&s, x, nr, w, &mut st, buf, pending),
                        (false, false) => block::<1, 1, ACC>(&s, x, nr, w, &mut st, buf, pending),
                    }
                    let rows = [nr.min(TILE_ROWS), nr.saturating_sub(TILE_ROWS)];
                    pending = Some(Pending { rows, nb: np, out: o, panels: pair, buf });
                    buf ^= 1;
                }
                r0 += nr;
            }
            pp += np;
        }
        s0 += sn;
    }
    if let Some(q) = pending {
        // SAFETY: as for every block's epilogue.
        unsafe { epilogue::<ACC>(&s, &q, &st.c[q.buf]) };
    }
    // SAFETY: returns the tile state to its initial (unused) state.
    unsafe { asm!("tilerelease", options(nostack, nomem)) };
}

/// [`dense_s8_scalar`](super::dense_s8_scalar) on AMX-INT8 (batches of fewer than 16 rows, and
/// inconsistent shapes, on the AVX-512 VNNI kernel). Cost: `ceil(batch / 16) * 16 * out_pad *
/// in_pad` tile MACs (rows padded to 16, inputs to 64 in the last chunk) plus one
/// requantization per output. Safe: the grant proves the CPU and OS support. Never panics.
pub fn dense_s8_amx(grant: AmxGrant, p: &DenseParams<'_>, input: &[i8], batch: usize, output: &mut [i8]) {
    // SAFETY: the grant proves avx512f/bw/vl/vnni and AMX with tile data enabled.
    unsafe { dense_amx::<false>(grant, p, input, batch, output.as_mut_ptr().cast(), output.len()) }
}

/// [`dense_s8_acc_scalar`](super::dense_s8_acc_scalar) on AMX-INT8 (as [`dense_s8_amx`]).
pub fn dense_s8_acc_amx(grant: AmxGrant, p: &DenseParams<'_>, input: &[i8], batch: usize, acc: &mut [i32]) {
    // SAFETY: as in `dense_s8_amx`.
    unsafe { dense_amx::<true>(grant, p, input, batch, acc.as_mut_ptr().cast(), acc.len()) }
}

/// `out` points to `out_len` elements (i8, or i32 for `ACC`).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
unsafe fn dense_amx<const ACC: bool>(
    _grant: AmxGrant,
    p: &DenseParams<'_>,
    input: &[i8],
    batch: usize,
    out: *mut u8,
    out_len: usize,
) {
    // SAFETY: the caller's slice is `out_len` elements at `out`; the features are enabled.
    unsafe {
        if batch < AMX_MIN_BATCH || !simd_shapes_ok(p, input.len(), batch, out_len, ACC) {
            if ACC {
                let acc = core::slice::from_raw_parts_mut(out.cast::<i32>(), out_len);
                return dense_s8_acc_avx512vnni(p, input, batch, acc);
            }
            let y = core::slice::from_raw_parts_mut(out.cast::<i8>(), out_len);
            return dense_s8_avx512vnni(p, input, batch, y);
        }
        run::<ACC>(p, input, batch, out)
    }
}
