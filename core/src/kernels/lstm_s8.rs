//! One LSTM time step for a batch, int8 in and out (PyTorch gate order `i, f, g, o`).
//!
//! The four gates are one dense layer over the concatenated `[x, h]` (`4H x (in + H)`, rows
//! `i` then `f`, `g`, `o`), requantized to int8 at [`GATE_SCALE`](super::GATE_SCALE) (1/16). Then, per unit:
//! `i, f, o = sigmoid` and `g = tanh` from 256-entry Q15 tables; `c' = f*c + i*g` in Q30, rounded
//! once to the i16 Q11 cell state (saturating, range +-16); `h' = round(127 * o * tanh(c'))`
//! with `tanh(c')` from the interpolated Q11 table, int8 at [`HIDDEN_SCALE`](super::HIDDEN_SCALE) (1/127).
//!
//! The exporter folds the scales of `x` and of `h` (1/127) into the gate weights' columns and
//! `GATE_SCALE` into the gate multipliers (DESIGN.md's one quantization rule).

use super::dense_s8::DenseParams;
use super::requantize::rounding_shift;
use super::tables::{sigmoid_q15, tanh_q11_to_q15, tanh_q15};

/// One LSTM layer (one direction).
#[derive(Clone, Copy, Debug)]
pub struct LstmParams<'a> {
    /// Input width `in`.
    pub input_dim: usize,
    /// Hidden width `H`.
    pub hidden: usize,
    /// The gate layer: `out_dim = 4H`, `in_dim = in + H`, output clamp `[-128, 127]`.
    pub gates: DenseParams<'a>,
}

impl LstmParams<'_> {
    /// Shapes agree with each other and the gate layer is consistent (for the loader, once).
    pub fn is_consistent(&self) -> bool {
        self.gates.out_dim == 4 * self.hidden
            && self.gates.in_dim == self.input_dim + self.hidden
            && self.hidden > 0
            && self.gates.is_consistent()
    }
}

/// Scratch bytes [`Kernels::lstm_step_s8`](super::Kernels::lstm_step_s8) needs: `batch * ((in + H) + 4H)`.
pub const fn lstm_scratch_len(batch: usize, input_dim: usize, hidden: usize) -> usize {
    batch.saturating_mul(input_dim.saturating_add(hidden).saturating_add(hidden.saturating_mul(4)))
}

/// The operands of one LSTM step: `x` (`batch x in`) read, `h` (`batch x H`, int8 1/127) and
/// `c` (`batch x H`, i16 Q11) updated in place, `scratch` of [`lstm_scratch_len`] bytes.
pub(crate) struct LstmStep<'x> {
    pub x: &'x [i8],
    pub batch: usize,
    pub h: &'x mut [i8],
    pub c: &'x mut [i16],
    pub scratch: &'x mut [i8],
}

/// One step over `io`, with the gate layer computed by `gates_dense` (a dense kernel
/// bit-identical to [`dense_s8_scalar`](super::dense_s8_scalar)) and the cells by `cells` (one
/// batch row, bit-identical to [`lstm_cells_s8_scalar`]). [`Kernels::lstm_step_s8`] is this with
/// one path's kernels. With less scratch than [`lstm_scratch_len`] the call does nothing. Cost:
/// the gate layer (`batch * 4H * (in + H)` MACs) plus a few table loads per unit. Never
/// allocates or panics.
///
/// [`Kernels::lstm_step_s8`]: super::Kernels::lstm_step_s8
#[inline(always)]
pub(crate) fn lstm_step_with(
    p: &LstmParams<'_>,
    io: LstmStep<'_>,
    gates_dense: impl FnOnce(&DenseParams<'_>, &[i8], usize, &mut [i8]),
    mut cells: impl FnMut(&[i8], &mut [i8], &mut [i16]),
) {
    let LstmStep { x, batch, h, c, scratch } = io;
    let (n_in, hd) = (p.input_dim, p.hidden);
    let cat_w = n_in + hd;
    let gates_w = hd.wrapping_mul(4);
    if hd == 0 || cat_w == 0 || gates_w == 0 || scratch.len() < lstm_scratch_len(batch, n_in, hd) {
        return;
    }
    // Checked split: the sizes are validated at load, but the firmware link check needs the
    // kernel itself to be provably panic-free.
    let Some((cat, rest)) = scratch.split_at_mut_checked(batch.wrapping_mul(cat_w)) else {
        return;
    };
    let gates = rest.get_mut(..batch.wrapping_mul(gates_w)).unwrap_or(&mut []);
    // [x, h] per row.
    for ((row, xr), hr) in cat.chunks_exact_mut(cat_w).zip(x.chunks(n_in.max(1))).zip(h.chunks_exact(hd)) {
        let (a, b) = row.split_at_mut(n_in.min(row.len()));
        a.iter_mut().zip(xr).for_each(|(d, s)| *d = *s);
        b.iter_mut().zip(hr).for_each(|(d, s)| *d = *s);
    }
    gates_dense(&p.gates, cat, batch, gates);
    for ((g, hr), cr) in gates.chunks_exact(gates_w).zip(h.chunks_exact_mut(hd)).zip(c.chunks_exact_mut(hd)) {
        cells(g, hr, cr);
    }
}

/// Scalar reference of the cell update of one batch row: `gates` is `4H` int8 (i, f, g, o
/// blocks), `h` and `c` the row's `H` units, updated in place with [`lstm_cell`].
pub fn lstm_cells_s8_scalar(gates: &[i8], h: &mut [i8], c: &mut [i16]) {
    let hd = h.len().min(c.len());
    if hd == 0 {
        return;
    }
    let mut parts = gates.chunks_exact(hd);
    let (Some(gi), Some(gf), Some(gg), Some(go)) = (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return;
    };
    for (((((hv, cv), &i), &f), &g), &o) in h.iter_mut().zip(c.iter_mut()).zip(gi).zip(gf).zip(gg).zip(go) {
        let (nc, nh) = lstm_cell(i, f, g, o, *cv);
        *cv = nc;
        *hv = nh;
    }
}

/// The element-wise LSTM cell on int8 gate pre-activations (scale 1/16) and the Q11 cell state:
/// returns `(c', h')`. Exposed so the float reference and tests can check it in isolation.
#[inline(always)]
pub fn lstm_cell(i: i8, f: i8, g: i8, o: i8, c: i16) -> (i16, i8) {
    let (i, f, g, o) =
        (sigmoid_q15(i) as i64, sigmoid_q15(f) as i64, tanh_q15(g) as i64, sigmoid_q15(o) as i64);
    // f (Q15) * c (Q11) is Q26; i * g is Q30: sum in Q30, round once to Q11.
    let q30 = ((f * c as i64) << 4) + i * g;
    let nc = rounding_shift(q30, 19).clamp(i16::MIN as i64, i16::MAX as i64) as i16;
    let t = tanh_q11_to_q15(nc) as i64;
    let nh = rounding_shift(o * t * 127, 30).clamp(-127, 127) as i8;
    (nc, nh)
}
