//! The one quantization rule: per-row symmetric int8 weights with the input scales and offsets
//! folded in, accumulator-unit biases and a requantization per output row.

use foresight_core::kernels::{self, GATE_SCALE, HIDDEN_SCALE};

use crate::float_model::{Linear, LstmLayer};
use crate::prepare::quantize_multiplier;

use super::layers::{QDense, QLstm};

/// Largest |policy mean| represented (beyond it `tanh` is 1 to within 2e-7).
pub const POLICY_MEAN_CAP: f32 = 8.0;

/// `(multiplier, shift)` of a positive real, clamped into the representable range.
pub fn requant_params(real: f64) -> (i32, i8) {
    if let Some(p) = quantize_multiplier(real) {
        return p;
    }
    if !(real.is_finite() && real > 0.0) || real < 1.0 {
        // Too small: the smallest representable value (2^-32), outputs round to ~0.
        (1 << 30, kernels::SHIFT_MAX)
    } else {
        // Too large: the largest representable value (just below 2^30).
        (i32::MAX, kernels::SHIFT_MIN)
    }
}

/// Quantizes `y = W x + b` (`w` `[out x in]` row-major) for inputs `x_i = s_i q_i + c_i` and
/// outputs at `out_scales` (see the module docs).
pub fn quantize_dense(
    w: &[f32],
    b: &[f32],
    in_dim: usize,
    out_dim: usize,
    in_scales: &[f32],
    in_offsets: Option<&[f32]>,
    out_scales: &[f32],
    relu: bool,
) -> QDense {
    let zeros = vec![0.0f32; in_dim];
    let offsets = in_offsets.unwrap_or(&zeros);
    let mut q = vec![0i8; in_dim * out_dim];
    let mut bias = vec![0i32; out_dim];
    let mut multiplier = vec![0i32; out_dim];
    let mut shift = vec![0i8; out_dim];
    for o in 0..out_dim {
        let row = &w[o * in_dim..(o + 1) * in_dim];
        let folded: Vec<f64> =
            row.iter().zip(in_scales).map(|(w, s)| f64::from(*w) * f64::from(*s)).collect();
        let b_f = f64::from(b[o])
            + row.iter().zip(offsets).map(|(w, c)| f64::from(*w) * f64::from(*c)).sum::<f64>();
        let max = folded.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        // An all-zero row still needs a positive step: take the one that represents the bias.
        let t = if max > 0.0 { max / 127.0 } else { (b_f.abs() / 1e6).max(1e-12) };
        for (i, v) in folded.iter().enumerate() {
            q[o * in_dim + i] = (v / t).round().clamp(-127.0, 127.0) as i8;
        }
        bias[o] = (b_f / t).round().clamp(f64::from(i32::MIN / 2), f64::from(i32::MAX / 2)) as i32;
        let (m, s) = requant_params(t / f64::from(out_scales[o]));
        multiplier[o] = m;
        shift[o] = s;
    }
    QDense {
        in_scales: in_scales.to_vec(),
        in_offsets: offsets.to_vec(),
        out_scales: out_scales.to_vec(),
        ..QDense::from_int8(&q, in_dim, out_dim, bias, multiplier, shift, relu)
    }
}

pub(crate) fn quantize_linear(l: &Linear, in_scales: &[f32], out_scale: f32, relu: bool) -> QDense {
    quantize_dense(
        &l.weight,
        &l.bias,
        l.in_dim,
        l.out_dim,
        in_scales,
        None,
        &vec![out_scale; l.out_dim],
        relu,
    )
}

/// An LSTM layer as one gate dense over `[x, h]`, outputs at `GATE_SCALE`.
pub(crate) fn quantize_lstm(l: &LstmLayer, x_scales: &[f32]) -> QLstm {
    let (i, h) = (l.in_dim, l.hidden);
    let cat = i + h;
    let mut w = vec![0.0f32; 4 * h * cat];
    for r in 0..4 * h {
        w[r * cat..r * cat + i].copy_from_slice(&l.w_ih[r * i..(r + 1) * i]);
        w[r * cat + i..(r + 1) * cat].copy_from_slice(&l.w_hh[r * h..(r + 1) * h]);
    }
    let b: Vec<f32> = l.b_ih.iter().zip(&l.b_hh).map(|(a, b)| a + b).collect();
    let mut scales = x_scales.to_vec();
    scales.extend(std::iter::repeat_n(HIDDEN_SCALE as f32, h));
    QLstm {
        in_dim: i,
        hidden: h,
        gates: quantize_dense(&w, &b, cat, 4 * h, &scales, None, &vec![GATE_SCALE as f32; 4 * h], false),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_folding_matches_float() {
        // y = W x + b with per-column scales and offsets; compare the int8 kernel to float.
        let (i, o) = (5, 3);
        let w: Vec<f32> = (0..i * o).map(|k| ((k * 7 % 11) as f32 - 5.0) * 0.1).collect();
        let b = vec![0.1, -0.2, 0.3];
        let in_scales = [0.01, 0.02, 0.05, 0.1, 0.2];
        let offsets = [1.0, -1.0, 0.5, 0.0, 2.0];
        let out_scale = 0.05;
        let q = quantize_dense(&w, &b, i, o, &in_scales, Some(&offsets), &[out_scale; 3], false);
        let x: Vec<f32> = (0..i).map(|k| offsets[k] + in_scales[k] * (k as f32 * 20.0 - 40.0)).collect();
        let y = q.run_float(&x);
        for r in 0..o {
            let f = b[r] + (0..i).map(|k| w[r * i + k] * x[k]).sum::<f32>();
            assert!((y[r] - f).abs() <= out_scale * 1.5, "row {r}: {} vs {f}", y[r]);
        }
    }

    #[test]
    fn requant_params_always_valid() {
        for r in [0.0, -1.0, f64::NAN, 1e-20, 1e-3, 1.0, 1e12] {
            let (m, s) = requant_params(r);
            assert!(
                m >= kernels::MULTIPLIER_MIN && (kernels::SHIFT_MIN..=kernels::SHIFT_MAX).contains(&s),
                "{r}"
            );
        }
    }
}
