//! The neutral float form of the four networks: what the trainer hands to export.
//!
//! Plain `Vec<f32>` tensors with explicit shapes and PyTorch conventions (`Linear` weights are
//! `[out x in]` row-major, `y = W x + b`; LSTM gates in the order `i, f, g, o`). The layout of
//! every network is described in `docs/DESIGN.md`; [`FloatModel::check`] verifies that the shapes
//! fit together so that a malformed model is rejected before quantization.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use foresight_core::config::MonitorConfig;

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

/// Observation normalisation applied before the encoder: `(x - mean) / std`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// One observation key of the low-dim vector, in concatenation order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsKey {
    pub name: String,
    pub width: usize,
}

/// Encoder: `Linear -> ReLU -> ... -> Linear` (no activation after the last layer).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Encoder {
    pub layers: Vec<Linear>,
}

/// Dynamics cVAE, the parts used at run time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dynamics {
    /// Latent history length H.
    pub history: usize,
    /// z width.
    pub z_dim: usize,
    /// Modes of the GMM prior.
    pub prior_modes: usize,
    /// `Linear(A -> E)`.
    pub action_embed: Linear,
    /// Prior MLP layers, each followed by ReLU.
    pub prior: Vec<Linear>,
    /// `Linear(-> M + 2 M Z)`: `[logits | means | std_raw]`, `std = softplus(std_raw) + 1e-4`.
    pub prior_head: Linear,
    /// `Linear((H+1)E + Z -> hidden)`, no activation.
    pub decoder_in: Linear,
    pub decoder_blocks: Vec<ResidualBlock>,
    /// `Linear(hidden -> E)`.
    pub decoder_out: Linear,
}

/// BC-RNN policy with a GMM head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Policy {
    pub modes: usize,
    pub lstm: Vec<LstmLayer>,
    /// `Linear(Hp -> 2 Mp A + Mp)`: `[means | scales_raw | logits]`; action = `tanh(mean)`.
    pub head: Linear,
}

/// Bidirectional LSTM failure classifier with an MLP head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Classifier {
    /// Window length W.
    pub window: usize,
    pub forward: Vec<LstmLayer>,
    pub backward: Vec<LstmLayer>,
    /// `Linear -> ReLU -> ... -> Linear(-> 3)`.
    pub head: Vec<Linear>,
}

/// The four networks and what the monitor needs around them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FloatModel {
    pub obs_keys: Vec<ObsKey>,
    pub obs_norm: Normalization,
    pub action_dim: usize,
    pub latent_dim: usize,
    pub encoder: Encoder,
    pub dynamics: Dynamics,
    pub policy: Policy,
    pub classifier: Classifier,
    pub config: MonitorConfig,
}

/// Sizes of a model, for building random or fresh models.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelDims {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub latent_dim: usize,
    pub encoder_hidden: usize,
    pub encoder_layers: usize,
    pub history: usize,
    pub z_dim: usize,
    pub prior_modes: usize,
    pub prior_hidden: usize,
    pub decoder_hidden: usize,
    pub decoder_blocks: usize,
    pub policy_hidden: usize,
    pub policy_layers: usize,
    pub policy_modes: usize,
    pub classifier_hidden: usize,
    pub classifier_layers: usize,
    pub classifier_head_hidden: usize,
    pub classifier_window: usize,
}

impl ModelDims {
    /// The controller-scale configuration (the core's benchmark sizes).
    pub const CONTROLLER: Self = Self {
        obs_dim: 32,
        action_dim: 7,
        latent_dim: 64,
        encoder_hidden: 256,
        encoder_layers: 2,
        history: 10,
        z_dim: 16,
        prior_modes: 10,
        prior_hidden: 256,
        decoder_hidden: 256,
        decoder_blocks: 2,
        policy_hidden: 256,
        policy_layers: 1,
        policy_modes: 5,
        classifier_hidden: 128,
        classifier_layers: 1,
        classifier_head_hidden: 128,
        classifier_window: 10,
    };

    /// A tiny configuration for fast tests.
    pub const TINY: Self = Self {
        obs_dim: 6,
        action_dim: 3,
        latent_dim: 8,
        encoder_hidden: 16,
        encoder_layers: 2,
        history: 10,
        z_dim: 4,
        prior_modes: 3,
        prior_hidden: 16,
        decoder_hidden: 16,
        decoder_blocks: 1,
        policy_hidden: 16,
        policy_layers: 1,
        policy_modes: 2,
        classifier_hidden: 8,
        classifier_layers: 1,
        classifier_head_hidden: 8,
        classifier_window: 10,
    };
}

/// A shape inconsistency in a [`FloatModel`], naming the tensor.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("float model: {tensor}: {problem}")]
pub struct ShapeError {
    pub tensor: String,
    pub problem: String,
}

fn shape_err(tensor: &str, problem: String) -> ShapeError {
    ShapeError { tensor: tensor.to_string(), problem }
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

    fn check(&self, name: &str, in_dim: usize, out_dim: Option<usize>) -> Result<(), ShapeError> {
        if self.in_dim != in_dim {
            return Err(shape_err(name, format!("in_dim {} != expected {in_dim}", self.in_dim)));
        }
        if let Some(out) = out_dim
            && self.out_dim != out
        {
            return Err(shape_err(name, format!("out_dim {} != expected {out}", self.out_dim)));
        }
        if self.out_dim == 0 || self.in_dim == 0 {
            return Err(shape_err(name, "zero-sized layer".into()));
        }
        if self.weight.len() != self.in_dim * self.out_dim || self.bias.len() != self.out_dim {
            return Err(shape_err(name, "weight/bias length does not match the shape".into()));
        }
        check_finite(name, &self.weight)?;
        check_finite(name, &self.bias)
    }
}

impl LayerNorm {
    pub fn identity(dim: usize) -> Self {
        Self { dim, gamma: vec![1.0; dim], beta: vec![0.0; dim], eps: 1e-5 }
    }

    fn check(&self, name: &str, dim: usize) -> Result<(), ShapeError> {
        if self.dim != dim || self.gamma.len() != dim || self.beta.len() != dim {
            return Err(shape_err(name, format!("expected width {dim}")));
        }
        if !(self.eps.is_finite() && self.eps >= 0.0) {
            return Err(shape_err(name, "eps must be finite and >= 0".into()));
        }
        check_finite(name, &self.gamma)?;
        check_finite(name, &self.beta)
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

    fn check(&self, name: &str, in_dim: usize) -> Result<(), ShapeError> {
        let g = 4 * self.hidden;
        if self.in_dim != in_dim {
            return Err(shape_err(name, format!("in_dim {} != expected {in_dim}", self.in_dim)));
        }
        if self.hidden == 0
            || self.w_ih.len() != g * self.in_dim
            || self.w_hh.len() != g * self.hidden
            || self.b_ih.len() != g
            || self.b_hh.len() != g
        {
            return Err(shape_err(name, "tensor lengths do not match hidden/in_dim".into()));
        }
        for t in [&self.w_ih, &self.w_hh, &self.b_ih, &self.b_hh] {
            check_finite(name, t)?;
        }
        Ok(())
    }
}

fn check_finite(name: &str, values: &[f32]) -> Result<(), ShapeError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(shape_err(name, format!("non-finite value at index {i}"))),
        None => Ok(()),
    }
}

fn check_mlp(name: &str, layers: &[Linear], mut in_dim: usize) -> Result<usize, ShapeError> {
    if layers.is_empty() {
        return Err(shape_err(name, "no layers".into()));
    }
    for (i, layer) in layers.iter().enumerate() {
        layer.check(&format!("{name}[{i}]"), in_dim, None)?;
        in_dim = layer.out_dim;
    }
    Ok(in_dim)
}

fn check_lstm_stack(name: &str, layers: &[LstmLayer], in_dim: usize) -> Result<usize, ShapeError> {
    if layers.is_empty() {
        return Err(shape_err(name, "no layers".into()));
    }
    let mut width = in_dim;
    for (i, layer) in layers.iter().enumerate() {
        layer.check(&format!("{name}[{i}]"), width)?;
        width = layer.hidden;
    }
    Ok(width)
}

impl FloatModel {
    /// Observation width (sum of the key widths).
    pub fn obs_dim(&self) -> usize {
        self.obs_keys.iter().map(|k| k.width).sum()
    }

    /// A model with random weights of the given sizes (benchmarks, tests).
    pub fn random(dims: &ModelDims, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let r = &mut rng;
        let (e, a, z, m) = (dims.latent_dim, dims.action_dim, dims.z_dim, dims.prior_modes);
        let cond = (dims.history + 1) * e;
        let mut encoder = Vec::new();
        let mut width = dims.obs_dim;
        for _ in 1..dims.encoder_layers.max(1) {
            encoder.push(Linear::random(width, dims.encoder_hidden, r));
            width = dims.encoder_hidden;
        }
        encoder.push(Linear::random(width, e, r));
        let blocks = (0..dims.decoder_blocks)
            .map(|_| ResidualBlock {
                first: Linear::random(dims.decoder_hidden, dims.decoder_hidden, r),
                second: Linear::random(dims.decoder_hidden, dims.decoder_hidden, r),
                norm: LayerNorm::identity(dims.decoder_hidden),
            })
            .collect();
        let policy_lstm = (0..dims.policy_layers.max(1))
            .map(|i| LstmLayer::random(if i == 0 { e } else { dims.policy_hidden }, dims.policy_hidden, r))
            .collect();
        let cls_in = |i: usize| if i == 0 { e + a } else { 2 * dims.classifier_hidden };
        let forward = (0..dims.classifier_layers.max(1))
            .map(|i| LstmLayer::random(cls_in(i), dims.classifier_hidden, r))
            .collect();
        let backward = (0..dims.classifier_layers.max(1))
            .map(|i| LstmLayer::random(cls_in(i), dims.classifier_hidden, r))
            .collect();
        let mut config = MonitorConfig::default();
        config.seed = seed;
        Self {
            obs_keys: vec![ObsKey { name: "obs".into(), width: dims.obs_dim }],
            obs_norm: Normalization { mean: vec![0.0; dims.obs_dim], std: vec![1.0; dims.obs_dim] },
            action_dim: a,
            latent_dim: e,
            encoder: Encoder { layers: encoder },
            dynamics: Dynamics {
                history: dims.history,
                z_dim: z,
                prior_modes: m,
                action_embed: Linear::random(a, e, r),
                prior: vec![Linear::random(cond, dims.prior_hidden, r)],
                prior_head: Linear::random(dims.prior_hidden, m + 2 * m * z, r),
                decoder_in: Linear::random(cond + z, dims.decoder_hidden, r),
                decoder_blocks: blocks,
                decoder_out: Linear::random(dims.decoder_hidden, e, r),
            },
            policy: Policy {
                modes: dims.policy_modes,
                lstm: policy_lstm,
                head: Linear::random(dims.policy_hidden, dims.policy_modes * (2 * a + 1), r),
            },
            classifier: Classifier {
                window: dims.classifier_window,
                forward,
                backward,
                head: vec![
                    Linear::random(2 * dims.classifier_hidden, dims.classifier_head_hidden, r),
                    Linear::random(dims.classifier_head_hidden, 3, r),
                ],
            },
            config,
        }
    }

    /// Checks that every shape fits the next layer and every value is finite.
    pub fn check(&self) -> Result<(), ShapeError> {
        let d = self.obs_dim();
        let (e, a) = (self.latent_dim, self.action_dim);
        if d == 0 || e == 0 || a == 0 {
            return Err(shape_err("model", "observation, latent and action widths must be > 0".into()));
        }
        if self.obs_norm.mean.len() != d || self.obs_norm.std.len() != d {
            return Err(shape_err("obs_norm", format!("expected width {d}")));
        }
        if self.obs_norm.std.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(shape_err("obs_norm.std", "must be finite and > 0".into()));
        }
        check_finite("obs_norm.mean", &self.obs_norm.mean)?;
        let enc_out = check_mlp("encoder", &self.encoder.layers, d)?;
        if enc_out != e {
            return Err(shape_err("encoder", format!("output {enc_out} != latent {e}")));
        }

        let dy = &self.dynamics;
        let (z, m) = (dy.z_dim, dy.prior_modes);
        if dy.history == 0 || z == 0 || m == 0 {
            return Err(shape_err("dynamics", "history, z_dim and prior_modes must be > 0".into()));
        }
        let cond = (dy.history + 1) * e;
        dy.action_embed.check("dynamics.action_embed", a, Some(e))?;
        let prior_out = check_mlp("dynamics.prior", &dy.prior, cond)?;
        dy.prior_head.check("dynamics.prior_head", prior_out, Some(m + 2 * m * z))?;
        dy.decoder_in.check("dynamics.decoder_in", cond + z, None)?;
        let hidden = dy.decoder_in.out_dim;
        for (i, b) in dy.decoder_blocks.iter().enumerate() {
            b.first.check(&format!("dynamics.decoder_blocks[{i}].first"), hidden, None)?;
            b.second.check(&format!("dynamics.decoder_blocks[{i}].second"), b.first.out_dim, Some(hidden))?;
            b.norm.check(&format!("dynamics.decoder_blocks[{i}].norm"), hidden)?;
        }
        dy.decoder_out.check("dynamics.decoder_out", hidden, Some(e))?;

        let p = &self.policy;
        if p.modes == 0 {
            return Err(shape_err("policy", "modes must be > 0".into()));
        }
        let ph = check_lstm_stack("policy.lstm", &p.lstm, e)?;
        p.head.check("policy.head", ph, Some(p.modes * (2 * a + 1)))?;

        let c = &self.classifier;
        let cfg = &self.config;
        if c.window == 0 || c.forward.len() != c.backward.len() {
            return Err(shape_err("classifier", "window > 0 and as many backward as forward layers".into()));
        }
        let lookahead = usize::from(cfg.classifier_lookahead);
        if lookahead == 0 || lookahead > c.window || lookahead > usize::from(cfg.horizon) {
            return Err(shape_err(
                "config.classifier_lookahead",
                format!("{lookahead} must be in 1..=min(window {}, horizon {})", c.window, cfg.horizon),
            ));
        }
        let mut width = e + a;
        for (i, (f, b)) in c.forward.iter().zip(&c.backward).enumerate() {
            f.check(&format!("classifier.forward[{i}]"), width)?;
            b.check(&format!("classifier.backward[{i}]"), width)?;
            if f.hidden != b.hidden {
                return Err(shape_err(
                    "classifier",
                    format!("layer {i}: forward and backward widths differ"),
                ));
            }
            width = 2 * f.hidden;
        }
        let head_out = check_mlp("classifier.head", &c.head, width)?;
        if head_out != 3 {
            return Err(shape_err("classifier.head", format!("output {head_out} != 3 classes")));
        }
        if cfg.futures == 0 || cfg.horizon == 0 || cfg.knn_k == 0 || cfg.ood_smoothing == 0 {
            return Err(shape_err("config", "futures, horizon, knn_k and ood_smoothing must be > 0".into()));
        }
        if cfg.gate_window == 0 || cfg.gate_count == 0 || cfg.gate_count > cfg.gate_window {
            return Err(shape_err("config", "need 0 < gate_count (K) <= gate_window (P)".into()));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_models_pass_their_own_check() {
        for dims in [ModelDims::TINY, ModelDims::CONTROLLER] {
            FloatModel::random(&dims, 7).check().unwrap();
        }
    }

    #[test]
    fn check_names_the_broken_tensor() {
        let mut m = FloatModel::random(&ModelDims::TINY, 1);
        m.dynamics.decoder_out.in_dim += 1;
        let err = m.check().unwrap_err();
        assert_eq!(err.tensor, "dynamics.decoder_out");
        let mut m = FloatModel::random(&ModelDims::TINY, 1);
        m.policy.head.weight[3] = f32::NAN;
        assert_eq!(m.check().unwrap_err().tensor, "policy.head");
    }
}
