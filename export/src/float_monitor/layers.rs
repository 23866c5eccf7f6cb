//! The f32 layers, over batches of `rows` row-major rows: what every float network is built from.

use nalgebra::{DMatrixView, DMatrixViewMut, DVectorView, DVectorViewMut};

use crate::float_model::{LayerNorm, Linear, LstmLayer};

use super::trace::{Recorder, record_rows};

pub(crate) fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `ln(1 + e^x)` without overflow.
pub fn softplus(x: f32) -> f32 {
    if x > 20.0 { x } else { x.exp().ln_1p() }
}

/// Dot product with eight partial sums (vectorises; the order differs from a plain sum by f32
/// rounding only).
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    (acc[0] + acc[4]) + (acc[1] + acc[5]) + (acc[2] + acc[6]) + (acc[3] + acc[7]) + tail
}

/// `y = x W^T + b` for `rows` inputs (`x` is `rows x in_dim` row-major; `y` `rows x out_dim`).
///
/// One batched product ([`accumulate`]): the reference must be fast enough to shadow whole
/// episodes, and a batched product is what makes it so.
pub(crate) fn linear_rows(l: &Linear, x: &[f32], rows: usize) -> Vec<f32> {
    let mut y: Vec<f32> = Vec::with_capacity(rows * l.out_dim);
    for _ in 0..rows {
        y.extend_from_slice(&l.bias);
    }
    accumulate(x, rows, l.in_dim, &l.weight, l.out_dim, &mut y);
    y
}

/// Below this size in any dimension nalgebra's `gemm` leaves `matrixmultiply` for its own
/// column-by-column `gemv`, which on strided views like ours reads and writes out of bounds
/// (nalgebra 0.35.0, dimforge/nalgebra#1616: `axcpy` loops over the views' bounding-box length).
const GEMM_MIN_DIM: usize = 6;

/// `y += x W^T` with `x` `rows x k`, `W` `n x k`, `y` `rows x n`, all row-major.
///
/// Batches of at least `GEMM_MIN_DIM` in every dimension: one nalgebra `gemm` over strided
/// views of the row-major slices (no copies), which runs `matrixmultiply::sgemm`. Smaller ones:
/// one `gemv_tr` a row over contiguous views (`W` row-major is `W^T` column-major), dot
/// products only.
pub fn accumulate(x: &[f32], rows: usize, k: usize, w: &[f32], n: usize, y: &mut [f32]) {
    assert!(x.len() == rows * k && w.len() == n * k && y.len() == rows * n, "matrix shapes");
    if rows == 0 || k == 0 || n == 0 {
        return;
    }
    if rows >= GEMM_MIN_DIM && k >= GEMM_MIN_DIM && n >= GEMM_MIN_DIM {
        let x = DMatrixView::from_slice_with_strides(x, rows, k, k, 1);
        let wt = DMatrixView::from_slice_with_strides(w, k, n, 1, k);
        let mut y = DMatrixViewMut::from_slice_with_strides_mut(y, rows, n, n, 1);
        y.gemm(1.0, &x, &wt, 1.0);
    } else {
        let wt = DMatrixView::from_slice(w, k, n);
        for (xr, yr) in x.chunks_exact(k).zip(y.chunks_exact_mut(n)) {
            DVectorViewMut::from_slice(yr, n).gemv_tr(1.0, &wt, &DVectorView::from_slice(xr, k), 1.0);
        }
    }
}

/// Row-wise concatenation `[a_r | b_r]` of two batches of `rows` rows.
pub(crate) fn concat_rows(a: &[f32], b: &[f32], rows: usize) -> Vec<f32> {
    let (aw, bw) = (a.len() / rows.max(1), b.len() / rows.max(1));
    let mut out = Vec::with_capacity(a.len() + b.len());
    for r in 0..rows {
        out.extend_from_slice(&a[r * aw..(r + 1) * aw]);
        out.extend_from_slice(&b[r * bw..(r + 1) * bw]);
    }
    out
}

pub(crate) fn layer_norm(n: &LayerNorm, x: &mut [f32]) {
    let d = x.len() as f32;
    let mean = x.iter().sum::<f32>() / d;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d;
    let inv = 1.0 / (var + n.eps).sqrt();
    for (i, v) in x.iter_mut().enumerate() {
        *v = (*v - mean) * inv * n.gamma[i] + n.beta[i];
    }
}

/// The states of one LSTM layer for a batch of rows (`rows x hidden` each).
#[derive(Clone, Debug)]
pub(crate) struct LstmRows {
    pub(crate) h: Vec<f32>,
    pub(crate) c: Vec<f32>,
}

impl LstmRows {
    pub(crate) fn zero(rows: usize, hidden: usize) -> Self {
        Self { h: vec![0.0; rows * hidden], c: vec![0.0; rows * hidden] }
    }
}

/// The element-wise LSTM cell of one row: gate pre-activations `[i, f, g, o]` (`4H`) update `h`
/// and `c` (`H` each) in place.
pub fn lstm_cells(gates: &[f32], h: &mut [f32], c: &mut [f32]) {
    let hs = h.len();
    for j in 0..hs {
        let i = sigmoid(gates[j]);
        let f = sigmoid(gates[hs + j]);
        let g = gates[2 * hs + j].tanh();
        let o = sigmoid(gates[3 * hs + j]);
        c[j] = f * c[j] + i * g;
        h[j] = o * c[j].tanh();
    }
}

/// The gate pre-activations `[i, f, g, o]` (`rows x 4H`) of one LSTM layer for inputs `x` and
/// states `h` (`rows x in` and `rows x H`): `b_ih + b_hh + x W_ih^T + h W_hh^T`.
fn lstm_gates(l: &LstmLayer, x: &[f32], h: &[f32], rows: usize) -> Vec<f32> {
    let g = 4 * l.hidden;
    let mut gates: Vec<f32> = Vec::with_capacity(rows * g);
    let bias: Vec<f32> = l.b_ih.iter().zip(&l.b_hh).map(|(a, b)| a + b).collect();
    for _ in 0..rows {
        gates.extend_from_slice(&bias);
    }
    accumulate(x, rows, l.in_dim, &l.w_ih, g, &mut gates);
    accumulate(h, rows, l.hidden, &l.w_hh, g, &mut gates);
    gates
}

/// One LSTM step of one row: updates `h` and `c` (`H` each) in place.
pub fn lstm_step(l: &LstmLayer, x: &[f32], h: &mut [f32], c: &mut [f32]) {
    let gates = lstm_gates(l, x, h, 1);
    lstm_cells(&gates, h, c);
}

/// One LSTM step for `rows` inputs; returns the gate pre-activations (`[i, f, g, o]` per row,
/// for tracing) and records them with their input `[x, h]` and the new `h` when `rec` wants.
pub(crate) fn lstm_rows(
    l: &LstmLayer,
    x: &[f32],
    rows: usize,
    s: &mut LstmRows,
    name: &str,
    rec: &mut dyn Recorder,
) {
    let hs = l.hidden;
    let gates = lstm_gates(l, x, &s.h, rows);
    let xin = if rec.enabled() { concat_rows(x, &s.h, rows) } else { Vec::new() };
    for (g, (h, c)) in gates.chunks_exact(4 * hs).zip(s.h.chunks_exact_mut(hs).zip(s.c.chunks_exact_mut(hs)))
    {
        lstm_cells(g, h, c);
    }
    if rec.enabled() {
        record_rows(rec, &format!("{name}.gates"), &xin, &gates, rows);
        for r in 0..rows {
            rec.record(&format!("{name}.h"), &[], &s.h[r * hs..(r + 1) * hs]);
        }
    }
}

/// Index of the first largest value.
pub fn argmax(x: &[f32]) -> usize {
    let mut best = 0;
    for (i, v) in x.iter().enumerate() {
        if *v > x[best] {
            best = i;
        }
    }
    best
}

/// Unit-length copy (a zero vector stays zero).
pub fn l2_normalised(x: &[f32]) -> Vec<f32> {
    let n = x.iter().map(|v| v * v).sum::<f32>().sqrt();
    if n > 0.0 { x.iter().map(|v| v / n).collect() } else { x.to_vec() }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both routes of [`accumulate`] (gemm, per-row gemv) against the plain triple loop.
    #[test]
    fn accumulate_matches_the_plain_product_on_both_routes() {
        for (rows, k, n) in [(1, 3, 4), (2, 9, 7), (8, 5, 12), (7, 11, 3), (16, 23, 9)] {
            let x: Vec<f32> = (0..rows * k).map(|i| ((i * 7 % 13) as f32 - 6.0) * 0.25).collect();
            let w: Vec<f32> = (0..n * k).map(|i| ((i * 5 % 11) as f32 - 5.0) * 0.125).collect();
            let mut y: Vec<f32> = (0..rows * n).map(|i| i as f32).collect();
            let mut want = y.clone();
            for r in 0..rows {
                for o in 0..n {
                    want[r * n + o] += (0..k).map(|i| x[r * k + i] * w[o * k + i]).sum::<f32>();
                }
            }
            accumulate(&x, rows, k, &w, n, &mut y);
            for (a, b) in y.iter().zip(&want) {
                assert!((a - b).abs() <= 1e-4 * b.abs().max(1.0), "{rows}x{k}x{n}: {a} vs {b}");
            }
        }
    }
}
