//! The monitor's working memory: the region sizes a bundle's [`Shape`] implies
//! ([`ScratchLayout`]), carved from one caller `&mut [u8]` of any alignment into typed slices
//! ([`Scratch`]), and the row views the tick reads and writes them through.

use crate::bundle::Shape;

/// Element types the scratch arena hands out: plain integers, valid for every bit pattern.
trait Plain: Copy {}
impl Plain for i8 {}
impl Plain for i16 {}
impl Plain for u32 {}

/// Region sizes (in elements) of the scratch arena, from a [`Shape`], in carving order (widest
/// alignment first, so an aligned base needs no padding between regions).
#[derive(Clone, Copy, Debug)]
pub(crate) struct ScratchLayout {
    u32s: [usize; 2],
    i16s: [usize; 3],
    i8s: [usize; 21],
    /// Bytes [`Monitor::scratch_bytes`](super::Monitor::scratch_bytes) reports (includes up to 3 bytes of base alignment).
    pub total: usize,
}

impl ScratchLayout {
    /// `None` if a size overflows `usize` (the loader rejects such bundles).
    pub(crate) fn new(s: &Shape) -> Option<Self> {
        let n = s.futures;
        let m = |a: usize, b: usize| a.checked_mul(b);
        let pair = s.latent.checked_add(s.action)?;
        let seq = if s.cls_layers > 1 { m(m(s.window, n)?, m(2, s.cls_hidden_max)?)? } else { 0 };
        let u32s = [s.z, n];
        let i16s = [m(n, s.dec_hidden)?, m(n, s.policy_hidden_sum)?, m(n, s.cls_hidden_max)?];
        let i8s = [
            m(s.history_capacity, s.latent)?, // history latents
            m(s.history_capacity, s.action)?, // history actions
            s.obs,                            // quantized observation
            s.action,                         // quantized action
            m(n, s.cond)?,                    // per-future condition [window | embed]
            m(n, s.dec_in)?,                  // per-future decoder input [condition | z]
            m(n, s.action)?,                  // per-future conditioning action
            m(n, s.tmp_width)?,               // temporaries
            m(n, s.tmp_width)?,
            m(n, s.tmp_width)?,
            m(n, s.policy_hidden_sum)?,    // policy h
            s.lstm_scratch,                // LSTM gate scratch
            m(n, s.latent)?,               // e_{t+l} per future (OOD queries)
            m(m(s.lookahead, n)?, pair)?,  // imagined classifier pairs, time-major
            m(n, pair)?,                   // broadcast real pairs
            seq,                           // classifier layer outputs (ping)
            seq,                           // (pong)
            m(n, s.cls_hidden_max)?,       // classifier h
            m(n, s.feature)?,              // classifier features
            m(s.history_capacity, s.obs)?, // history observations (the tree view's)
            0,
        ];
        let mut total = 3usize;
        for v in u32s {
            total = total.checked_add(m(v, 4)?)?;
        }
        for v in i16s {
            total = total.checked_add(m(v, 2)?)?;
        }
        for v in i8s {
            total = total.checked_add(v)?;
        }
        // Every index the tick computes is below `total`; keep it comfortably inside `isize`.
        if total > isize::MAX as usize / 2 {
            return None;
        }
        Some(Self { u32s, i16s, i8s, total })
    }
}

struct Arena<'s> {
    rest: &'s mut [u8],
}

impl<'s> Arena<'s> {
    fn take<T: Plain>(&mut self, n: usize) -> &'s mut [T] {
        let rest = core::mem::take(&mut self.rest);
        let pad = rest.as_ptr().align_offset(core::mem::align_of::<T>());
        let bytes = n.saturating_mul(core::mem::size_of::<T>());
        let Some((_, rest)) = rest.split_at_mut_checked(pad) else { return &mut [] };
        let Some((region, rest)) = rest.split_at_mut_checked(bytes) else { return &mut [] };
        self.rest = rest;
        // SAFETY: `region` is `n * size_of::<T>()` bytes at an address aligned for `T` (we skipped
        // `pad` bytes to it), exclusively borrowed for `'s`, and `T` is a plain integer for which
        // every bit pattern is a valid value.
        unsafe { core::slice::from_raw_parts_mut(region.as_mut_ptr().cast::<T>(), n) }
    }
}

/// The carved scratch regions (see [`ScratchLayout::new`] for what each holds).
pub(crate) struct Scratch<'s> {
    pub zdraws: &'s mut [u32],
    pub knn: &'s mut [u32],
    pub resid: &'s mut [i16],
    pub pol_c: &'s mut [i16],
    pub cls_c: &'s mut [i16],
    pub hist_e: &'s mut [i8],
    pub hist_a: &'s mut [i8],
    pub obs_q: &'s mut [i8],
    pub act_q: &'s mut [i8],
    pub cond: &'s mut [i8],
    pub dec_in: &'s mut [i8],
    pub a_cond: &'s mut [i8],
    pub tmp0: &'s mut [i8],
    pub tmp1: &'s mut [i8],
    pub tmp2: &'s mut [i8],
    pub pol_h: &'s mut [i8],
    pub lstm: &'s mut [i8],
    pub e_last: &'s mut [i8],
    pub x_imag: &'s mut [i8],
    pub real_rows: &'s mut [i8],
    pub seq_a: &'s mut [i8],
    pub seq_b: &'s mut [i8],
    pub cls_h: &'s mut [i8],
    pub feature: &'s mut [i8],
    pub hist_o: &'s mut [i8],
}

impl<'s> Scratch<'s> {
    pub(crate) fn carve(l: &ScratchLayout, mem: &'s mut [u8]) -> Self {
        let mut a = Arena { rest: mem };
        let [z, k] = l.u32s;
        let [r, pc, cc] = l.i16s;
        let [he, ha, oq, aq, co, di, ac, t0, t1, t2, ph, ls, el, xi, rr, sa, sb, ch, fe, ho, _] = l.i8s;
        Self {
            zdraws: a.take(z),
            knn: a.take(k),
            resid: a.take(r),
            pol_c: a.take(pc),
            cls_c: a.take(cc),
            hist_e: a.take(he),
            hist_a: a.take(ha),
            obs_q: a.take(oq),
            act_q: a.take(aq),
            cond: a.take(co),
            dec_in: a.take(di),
            a_cond: a.take(ac),
            tmp0: a.take(t0),
            tmp1: a.take(t1),
            tmp2: a.take(t2),
            pol_h: a.take(ph),
            lstm: a.take(ls),
            e_last: a.take(el),
            x_imag: a.take(xi),
            real_rows: a.take(rr),
            seq_a: a.take(sa),
            seq_b: a.take(sb),
            cls_h: a.take(ch),
            feature: a.take(fe),
            hist_o: a.take(ho),
        }
    }
}

/// Rows `first .. first + n` of a `width`-wide row-major buffer (empty if out of range, which a
/// validated bundle never produces).
#[inline(always)]
pub(crate) fn rows<T>(s: &[T], first: usize, n: usize, width: usize) -> &[T] {
    let a = first.wrapping_mul(width);
    s.get(a..a.wrapping_add(n.wrapping_mul(width))).unwrap_or(&[])
}

/// Mutable [`rows`].
#[inline(always)]
pub(crate) fn rows_mut<T>(s: &mut [T], first: usize, n: usize, width: usize) -> &mut [T] {
    let a = first.wrapping_mul(width);
    s.get_mut(a..a.wrapping_add(n.wrapping_mul(width))).unwrap_or(&mut [])
}

/// Copies `min(len)` elements.
#[inline(always)]
pub(crate) fn copy<T: Copy>(dst: &mut [T], src: &[T]) {
    dst.iter_mut().zip(src).for_each(|(d, s)| *d = *s);
}
