//! The four networks (and the training-only posterior) as burn modules.
//!
//! Every module is built *from* its float form (`foresight_export::float_model`) and extracted
//! back *to* it, so the two directions are one mapping each: random initialisation draws a float
//! model and loads it, a checkpoint reloads it, and the exporter receives exactly what trained.
//! burn's `Linear.weight` is `[d_in, d_out]` (`y = x W + b`); the float form is PyTorch's
//! `[out x in]`, so both directions transpose.
//!
//! The LSTM is our own cell made of two `Linear` layers (`input: in -> 4H`, `hidden: H -> 4H`,
//! gate blocks `i, f, g, o`), so its layout is PyTorch's by construction rather than by
//! reverse-engineering `burn::nn::Lstm`'s four gate controllers.
//!
//! Parameter ids are assigned by a counter in construction order, so that a module rebuilt from
//! a checkpoint has the same ids and the optimizer state saved with it applies again.

use burn::module::{Module, Param, ParamId};
use burn::nn::{LayerNorm, LayerNormConfig, Linear};
use burn::tensor::activation::{relu, sigmoid, tanh};
use burn::tensor::{Device, Tensor, TensorData};
use foresight_export::float_model as fm;
use serde::{Deserialize, Serialize};

/// Hands out parameter ids in construction order and creates parameters on one device.
pub(crate) struct ParamFactory<'a> {
    device: &'a Device,
    next_id: u64,
}

impl<'a> ParamFactory<'a> {
    pub fn new(device: &'a Device, first_id: u64) -> Self {
        Self { device, next_id: first_id }
    }

    fn param<const D: usize>(&mut self, values: Vec<f32>, shape: [usize; D]) -> Param<Tensor<D>> {
        let id = ParamId::from(self.next_id);
        self.next_id += 1;
        let tensor = Tensor::<D>::from_data(TensorData::new(values, shape), self.device);
        Param::initialized(id, tensor).set_require_grad(true)
    }

    pub fn linear(&mut self, l: &fm::Linear) -> Linear {
        let weight = transpose(&l.weight, l.out_dim, l.in_dim);
        Linear {
            weight: self.param(weight, [l.in_dim, l.out_dim]),
            bias: Some(self.param(l.bias.clone(), [l.out_dim])),
        }
    }

    fn layer_norm(&mut self, n: &fm::LayerNorm) -> LayerNorm {
        let mut norm = LayerNormConfig::new(n.dim).with_epsilon(f64::from(n.eps)).init(self.device);
        norm.gamma = self.param(n.gamma.clone(), [n.dim]);
        norm.beta = Some(self.param(n.beta.clone(), [n.dim]));
        norm
    }

    pub fn lstm(&mut self, l: &fm::LstmLayer) -> LstmCell {
        let g = 4 * l.hidden;
        let input = fm::Linear { in_dim: l.in_dim, out_dim: g, weight: l.w_ih.clone(), bias: l.b_ih.clone() };
        let hidden =
            fm::Linear { in_dim: l.hidden, out_dim: g, weight: l.w_hh.clone(), bias: l.b_hh.clone() };
        LstmCell { input: self.linear(&input), hidden: self.linear(&hidden) }
    }
}

/// `[rows x cols]` row-major -> `[cols x rows]` row-major.
fn transpose(values: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0.0; values.len()];
    for r in 0..rows {
        for c in 0..cols {
            out[c * rows + r] = values[r * cols + c];
        }
    }
    out
}

fn values<const D: usize>(p: &Param<Tensor<D>>) -> Vec<f32> {
    p.val().to_data().try_to_vec::<f32>().expect("float parameter")
}

pub fn linear_to_float(l: &Linear) -> fm::Linear {
    let [in_dim, out_dim] = l.weight.val().dims();
    let bias = l.bias.as_ref().map(values).unwrap_or_else(|| vec![0.0; out_dim]);
    fm::Linear { in_dim, out_dim, weight: transpose(&values(&l.weight), in_dim, out_dim), bias }
}

fn layer_norm_to_float(n: &LayerNorm) -> fm::LayerNorm {
    let gamma = values(&n.gamma);
    let dim = gamma.len();
    let beta = n.beta.as_ref().map(values).unwrap_or_else(|| vec![0.0; dim]);
    fm::LayerNorm { dim, gamma, beta, eps: LAYER_NORM_EPS }
}

/// burn's and PyTorch's LayerNorm default; the only epsilon our modules are built with.
pub(crate) const LAYER_NORM_EPS: f32 = 1e-5;

/// `Linear -> ReLU -> ... -> Linear` (no activation after the last layer).
#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
}

impl Mlp {
    pub(crate) fn from_float(f: &mut ParamFactory, layers: &[fm::Linear]) -> Self {
        Self { layers: layers.iter().map(|l| f.linear(l)).collect() }
    }

    pub fn to_float(&self) -> Vec<fm::Linear> {
        self.layers.iter().map(linear_to_float).collect()
    }

    pub fn forward<const D: usize>(&self, mut x: Tensor<D>) -> Tensor<D> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = relu(x);
            }
        }
        x
    }
}

/// `x = LayerNorm(x + ReLU(second(ReLU(first(x)))))`.
#[derive(Module, Debug)]
pub struct ResidualBlock {
    pub first: Linear,
    pub second: Linear,
    pub norm: LayerNorm,
}

/// `Linear(in -> hidden)`, B residual blocks, `Linear(hidden -> out)` (DESIGN.md decoder).
#[derive(Module, Debug)]
pub struct ResidualMlp {
    pub input: Linear,
    pub blocks: Vec<ResidualBlock>,
    pub output: Linear,
}

/// Float form of a [`ResidualMlp`] that is not part of the bundle (the posterior).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualMlpWeights {
    pub input: fm::Linear,
    pub blocks: Vec<fm::ResidualBlock>,
    pub output: fm::Linear,
}

impl ResidualMlp {
    pub(crate) fn from_float(f: &mut ParamFactory, w: &ResidualMlpWeights) -> Self {
        Self {
            input: f.linear(&w.input),
            blocks: w
                .blocks
                .iter()
                .map(|b| ResidualBlock {
                    first: f.linear(&b.first),
                    second: f.linear(&b.second),
                    norm: f.layer_norm(&b.norm),
                })
                .collect(),
            output: f.linear(&w.output),
        }
    }

    pub fn to_float(&self) -> ResidualMlpWeights {
        ResidualMlpWeights {
            input: linear_to_float(&self.input),
            blocks: self
                .blocks
                .iter()
                .map(|b| fm::ResidualBlock {
                    first: linear_to_float(&b.first),
                    second: linear_to_float(&b.second),
                    norm: layer_norm_to_float(&b.norm),
                })
                .collect(),
            output: linear_to_float(&self.output),
        }
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let mut x = self.input.forward(x);
        for b in &self.blocks {
            let r = relu(b.second.forward(relu(b.first.forward(x.clone()))));
            x = b.norm.forward(x + r);
        }
        self.output.forward(x)
    }
}

/// One LSTM layer in one direction, PyTorch gate order `i, f, g, o`.
#[derive(Module, Debug)]
pub struct LstmCell {
    /// `in -> 4H`, weight and bias are `w_ih`, `b_ih`.
    pub input: Linear,
    /// `H -> 4H`, weight and bias are `w_hh`, `b_hh`.
    pub hidden: Linear,
}

impl LstmCell {
    pub fn hidden_size(&self) -> usize {
        self.hidden.weight.val().dims()[0]
    }

    pub fn to_float(&self) -> fm::LstmLayer {
        let i = linear_to_float(&self.input);
        let h = linear_to_float(&self.hidden);
        fm::LstmLayer {
            in_dim: i.in_dim,
            hidden: h.in_dim,
            w_ih: i.weight,
            w_hh: h.weight,
            b_ih: i.bias,
            b_hh: h.bias,
        }
    }

    /// Runs over `x: [batch, time, in]` from a zero state, in time order or reversed; returns the
    /// outputs `[batch, time, H]` indexed by time position (so a reversed run's output at 0 is its
    /// last step).
    pub fn sequence(&self, x: Tensor<3>, reverse: bool) -> Tensor<3> {
        let [batch, time, _] = x.dims();
        let hs = self.hidden_size();
        let device = x.device();
        let projected = self.input.forward(x);
        let mut h = Tensor::<2>::zeros([batch, hs], &device);
        let mut c = Tensor::<2>::zeros([batch, hs], &device);
        let mut outputs: Vec<Option<Tensor<2>>> = vec![None; time];
        for step in 0..time {
            let t = if reverse { time - 1 - step } else { step };
            let gates = projected.clone().narrow(1, t, 1).reshape([batch, 4 * hs]) + self.hidden.forward(h);
            let i = sigmoid(gates.clone().narrow(1, 0, hs));
            let f = sigmoid(gates.clone().narrow(1, hs, hs));
            let g = tanh(gates.clone().narrow(1, 2 * hs, hs));
            let o = sigmoid(gates.narrow(1, 3 * hs, hs));
            c = f * c + i * g;
            h = o * tanh(c.clone());
            outputs[t] = Some(h.clone());
        }
        Tensor::stack(outputs.into_iter().map(|o| o.expect("every step ran")).collect(), 1)
    }
}

/// The encoder, the dynamics, the posterior and the policy: what the first stage trains.
#[derive(Module, Debug)]
pub struct WorldModel {
    pub encoder: Mlp,
    pub action_embed: Linear,
    pub prior: Mlp,
    pub prior_head: Linear,
    pub decoder: ResidualMlp,
    pub posterior: ResidualMlp,
    pub policy_lstm: Vec<LstmCell>,
    pub policy_head: Linear,
}

impl WorldModel {
    /// Builds the trainable form of a float model's encoder, dynamics and policy plus a posterior.
    pub fn from_float(device: &Device, m: &fm::FloatModel, posterior: &ResidualMlpWeights) -> Self {
        let mut f = ParamFactory::new(device, 1);
        let d = &m.dynamics;
        Self {
            encoder: Mlp::from_float(&mut f, &m.encoder.layers),
            action_embed: f.linear(&d.action_embed),
            prior: Mlp::from_float(&mut f, &d.prior),
            prior_head: f.linear(&d.prior_head),
            decoder: ResidualMlp::from_float(
                &mut f,
                &ResidualMlpWeights {
                    input: d.decoder_in.clone(),
                    blocks: d.decoder_blocks.clone(),
                    output: d.decoder_out.clone(),
                },
            ),
            posterior: ResidualMlp::from_float(&mut f, posterior),
            policy_lstm: m.policy.lstm.iter().map(|l| f.lstm(l)).collect(),
            policy_head: f.linear(&m.policy.head),
        }
    }

    /// Writes the trained encoder, dynamics and policy weights into `m` (shapes unchanged).
    pub fn write_into(&self, m: &mut fm::FloatModel) {
        m.encoder.layers = self.encoder.to_float();
        let d = &mut m.dynamics;
        d.action_embed = linear_to_float(&self.action_embed);
        d.prior = self.prior.to_float();
        d.prior_head = linear_to_float(&self.prior_head);
        let dec = self.decoder.to_float();
        d.decoder_in = dec.input;
        d.decoder_blocks = dec.blocks;
        d.decoder_out = dec.output;
        m.policy.lstm = self.policy_lstm.iter().map(LstmCell::to_float).collect();
        m.policy.head = linear_to_float(&self.policy_head);
    }

    /// The encoder: normalised observations `[..., D]` -> latents `[..., E]`.
    pub fn encode<const D: usize>(&self, obs: Tensor<D>) -> Tensor<D> {
        self.encoder.forward(obs)
    }

    /// The prior head's raw output `[logits | means | std_raw]` for conditions `c: [N, (H+1)E]`.
    pub fn prior_raw(&self, cond: Tensor<2>) -> Tensor<2> {
        // The format's prior MLP has a ReLU after every layer, the last one included.
        self.prior_head.forward(relu(self.prior.forward(cond)))
    }

    /// The decoder: `[c, z]` -> next latent.
    pub fn decode(&self, cond: Tensor<2>, z: Tensor<2>) -> Tensor<2> {
        self.decoder.forward(Tensor::cat(vec![cond, z], 1))
    }

    /// The posterior's raw output `[mean (Z) | std_raw (Z)]` for `[e_next, c]`.
    pub fn posterior_raw(&self, next: Tensor<2>, cond: Tensor<2>) -> Tensor<2> {
        self.posterior.forward(Tensor::cat(vec![next, cond], 1))
    }

    /// The policy head's raw output `[means | scales_raw | logits]` for latent sequences
    /// `[batch, time, E]`, from a zero LSTM state.
    pub fn policy_raw(&self, latents: Tensor<3>) -> Tensor<3> {
        let mut x = latents;
        for cell in &self.policy_lstm {
            x = cell.sequence(x, false);
        }
        self.policy_head.forward(x)
    }
}

/// The bidirectional LSTM failure classifier.
#[derive(Module, Debug)]
pub struct ClassifierNet {
    pub forward_lstm: Vec<LstmCell>,
    pub backward_lstm: Vec<LstmCell>,
    pub head: Mlp,
}

impl ClassifierNet {
    pub fn from_float(device: &Device, c: &fm::Classifier) -> Self {
        let mut f = ParamFactory::new(device, 1);
        Self {
            forward_lstm: c.forward.iter().map(|l| f.lstm(l)).collect(),
            backward_lstm: c.backward.iter().map(|l| f.lstm(l)).collect(),
            head: Mlp::from_float(&mut f, &c.head),
        }
    }

    pub fn to_float(&self, window: usize) -> fm::Classifier {
        fm::Classifier {
            window,
            forward: self.forward_lstm.iter().map(LstmCell::to_float).collect(),
            backward: self.backward_lstm.iter().map(LstmCell::to_float).collect(),
            head: self.head.to_float(),
        }
    }

    /// Class logits `[batch, 3]` for windows `[batch, W, E + A]`.
    pub fn forward(&self, windows: Tensor<3>) -> Tensor<2> {
        let [batch, time, _] = windows.dims();
        let mut x = windows;
        let mut last = None;
        for (fwd, bwd) in self.forward_lstm.iter().zip(&self.backward_lstm) {
            let f = fwd.sequence(x.clone(), false);
            let b = bwd.sequence(x, true);
            last = Some((f.clone(), b.clone()));
            x = Tensor::cat(vec![f, b], 2);
        }
        let (f, b) = last.expect("at least one layer");
        let hf = f.dims()[2];
        let hb = b.dims()[2];
        let feature = Tensor::cat(
            vec![f.narrow(1, time - 1, 1).reshape([batch, hf]), b.narrow(1, 0, 1).reshape([batch, hb])],
            1,
        );
        self.head.forward(feature)
    }
}
