//! The building blocks of every network: dense layers, LayerNorms, LSTM layers and the
//! decoder's residual block, with their initialisations.

use rand::Rng;
use serde::{Deserialize, Serialize};

/// A fully connected layer, `y = W x + b`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Linear {
    pub in_dim: usize,
    pub out_dim: usize,
    /// `[out_dim x in_dim]`, row-major.
    pub weight: Vec<f32>,
    /// `[out_dim]`.
    pub bias: Vec<f32>,
}

/// A LayerNorm over the last dimension, `y = (x - mean) / sqrt(var + eps) * gamma + beta`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LayerNorm {
    pub dim: usize,
    pub gamma: Vec<f32>,
    pub beta: Vec<f32>,
    pub eps: f32,
}

/// One LSTM layer in one direction, PyTorch gate order `i, f, g, o`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LstmLayer {
    pub in_dim: usize,
    pub hidden: usize,
    /// `[4 * hidden x in_dim]`.
    pub w_ih: Vec<f32>,
    /// `[4 * hidden x hidden]`.
    pub w_hh: Vec<f32>,
    /// `[4 * hidden]`.
    pub b_ih: Vec<f32>,
    /// `[4 * hidden]`.
    pub b_hh: Vec<f32>,
}

/// `x = LayerNorm(x + ReLU(second(ReLU(first(x)))))`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualBlock {
    pub first: Linear,
    pub second: Linear,
    pub norm: LayerNorm,
}

impl Linear {
    /// Uniform(-1/sqrt(in), 1/sqrt(in)) initialisation, as PyTorch's default.
    pub fn random(in_dim: usize, out_dim: usize, rng: &mut impl Rng) -> Self {
        let bound = 1.0 / (in_dim.max(1) as f32).sqrt();
        Self {
            in_dim,
            out_dim,
            weight: (0..in_dim * out_dim).map(|_| rng.random_range(-bound..bound)).collect(),
            bias: (0..out_dim).map(|_| rng.random_range(-bound..bound)).collect(),
        }
    }

    /// `y = W x + b` for one input vector (the float monitor's batched layer with one row).
    pub fn forward(&self, x: &[f32], y: &mut [f32]) {
        y.copy_from_slice(&self.bias);
        crate::float_monitor::layers::accumulate(x, 1, self.in_dim, &self.weight, self.out_dim, y);
    }
}

impl LayerNorm {
    pub fn identity(dim: usize) -> Self {
        Self { dim, gamma: vec![1.0; dim], beta: vec![0.0; dim], eps: 1e-5 }
    }
}

impl LstmLayer {
    pub fn random(in_dim: usize, hidden: usize, rng: &mut impl Rng) -> Self {
        let bound = 1.0 / (hidden.max(1) as f32).sqrt();
        let mut v = |n: usize| (0..n).map(|_| rng.random_range(-bound..bound)).collect::<Vec<f32>>();
        Self {
            in_dim,
            hidden,
            w_ih: v(4 * hidden * in_dim),
            w_hh: v(4 * hidden * hidden),
            b_ih: v(4 * hidden),
            b_hh: v(4 * hidden),
        }
    }
}
