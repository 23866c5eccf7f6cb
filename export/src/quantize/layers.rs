//! The owned quantized layers, each with the scales it was made for (so the parity report can
//! dequantize any layer's output), and their views as the core's format and kernel types.

use foresight_core::format;
use foresight_core::kernels;

use crate::prepare::pack_with_sums;

/// One quantized dense layer, owned, with the scales it was made for.
#[derive(Clone, Debug, PartialEq)]
pub struct QDense {
    pub in_dim: usize,
    pub out_dim: usize,
    /// Packed (`prepare::pack_weights`).
    pub weights: Vec<i8>,
    pub bias: Vec<i32>,
    pub weight_sums: Vec<i32>,
    pub multiplier: Vec<i32>,
    pub shift: Vec<i8>,
    /// `[in_dim]` scale of each input column.
    pub in_scales: Vec<f32>,
    /// `[in_dim]` constant offset of each input column (`x = s q + offset`).
    pub in_offsets: Vec<f32>,
    /// `[out_dim]` scale of each output.
    pub out_scales: Vec<f32>,
    /// ReLU clamp `[0, 127]` (else `[-128, 127]`).
    pub relu: bool,
}

impl QDense {
    /// The layer of int8 row-major weights `[out_dim x in_dim]`, packed with their row sums, and
    /// the given per-channel constants; `relu` selects the `[0, 127]` clamp. Its scales are the
    /// identity (inputs and outputs in integer units), for a caller that has others to set.
    pub fn from_int8(
        row_major: &[i8],
        in_dim: usize,
        out_dim: usize,
        bias: Vec<i32>,
        multiplier: Vec<i32>,
        shift: Vec<i8>,
        relu: bool,
    ) -> Self {
        let (weights, weight_sums) = pack_with_sums(row_major, out_dim, in_dim);
        Self {
            in_dim,
            out_dim,
            weights,
            bias,
            weight_sums,
            multiplier,
            shift,
            in_scales: vec![1.0; in_dim],
            in_offsets: vec![0.0; in_dim],
            out_scales: vec![1.0; out_dim],
            relu,
        }
    }

    pub fn view(&self) -> format::Dense<'_> {
        format::Dense {
            in_dim: self.in_dim as u32,
            out_dim: self.out_dim as u32,
            weights: &self.weights,
            bias: &self.bias,
            weight_sums: &self.weight_sums,
            multiplier: &self.multiplier,
            shift: &self.shift,
        }
    }

    /// The core kernel's parameter view.
    pub fn params(&self) -> kernels::DenseParams<'_> {
        kernels::DenseParams {
            in_dim: self.in_dim,
            out_dim: self.out_dim,
            weights: &self.weights,
            bias: &self.bias,
            weight_sums: &self.weight_sums,
            multiplier: &self.multiplier,
            shift: &self.shift,
            lo: if self.relu { 0 } else { -128 },
            hi: 127,
        }
    }

    /// Float input to int8 at the input scales (round half away, clamp +-127).
    pub fn quantize_input(&self, x: &[f32]) -> Vec<i8> {
        x.iter()
            .zip(&self.in_scales)
            .zip(&self.in_offsets)
            .map(|((v, s), o)| ((v - o) / s).round().clamp(-127.0, 127.0) as i8)
            .collect()
    }

    /// Runs the core kernel (the scalar reference: every path gives the same bits) on one float
    /// input: the dequantized output.
    pub fn run_float(&self, x: &[f32]) -> Vec<f32> {
        let q = self.quantize_input(x);
        let mut y = vec![0i8; self.out_dim];
        kernels::dense_s8_scalar(&self.params(), &q, 1, &mut y);
        y.iter().zip(&self.out_scales).map(|(v, s)| f32::from(*v) * s).collect()
    }

    /// Float parameters in MACs (`in * out`).
    pub fn macs(&self) -> usize {
        self.in_dim * self.out_dim
    }
}

/// One quantized LSTM layer.
#[derive(Clone, Debug, PartialEq)]
pub struct QLstm {
    pub in_dim: usize,
    pub hidden: usize,
    pub gates: QDense,
}

impl QLstm {
    pub fn view(&self) -> format::Lstm<'_> {
        format::Lstm { in_dim: self.in_dim as u32, hidden: self.hidden as u32, gates: self.gates.view() }
    }
}

/// One quantized LayerNorm with its scales.
#[derive(Clone, Debug, PartialEq)]
pub struct QLayerNorm {
    pub dim: usize,
    pub eps_term: u64,
    pub multiplier: Vec<i32>,
    pub shift: Vec<i8>,
    pub bias: Vec<i32>,
    pub in_scale: f32,
    pub out_scale: f32,
}

impl QLayerNorm {
    pub fn params(&self) -> kernels::LayerNormParams<'_> {
        kernels::LayerNormParams {
            dim: self.dim,
            multiplier: &self.multiplier,
            shift: &self.shift,
            bias: &self.bias,
            eps_term: self.eps_term,
            lo: -128,
            hi: 127,
        }
    }
}

/// `x = norm(x + ReLU(second(ReLU(first(x)))))`.
#[derive(Clone, Debug, PartialEq)]
pub struct QBlock {
    pub first: QDense,
    pub second: QDense,
    pub norm: QLayerNorm,
}
