//! Quantization: a [`FloatModel`] and its [`Calibration`] to the core's int8 payload, by the one
//! rule of `docs/DESIGN.md` ("Quantization").
//!
//! Every dense layer goes through [`quantize_dense`]: each input column's scale (and constant
//! offset) is folded into the float weights (`W'_oi = W_oi s_in_i`, `b'_o = b_o + sum_i W_oi
//! c_i`), then per output row `t_o = max_i |W'_oi| / 127`, `q = round(W' / t_o)`, bias
//! `round(b' / t_o)` in accumulator units and the requantization `(m_o, shift_o)` of `t_o / s_out_o`
//! via the core's `quantize_multiplier`. The owned result ([`QDense`]) keeps the scales it was
//! made for, so the parity report can dequantize any layer's output.
//!
//! Scales (`s` = activation scale, range / 127 from calibration unless fixed):
//! - observation feature `i`: centre and half-width of the trusted range (`s_i = half / 127`);
//!   the encoder's first layer folds `s_i / std_i` and `(centre_i - mean_i) / std_i`;
//! - action dimension `d`: symmetric, `max(|trusted|, imagined) / 127`;
//! - one latent scale for encoder outputs, action embedding, prior means (so `z`) and decoder
//!   outputs;
//! - the decoder's residual stream has one scale per block boundary; block `i`'s `second` writes at
//!   the stream scale of its input, its LayerNorm at the next one;
//! - LSTM gates at `kernels::GATE_SCALE`, `h` at `kernels::HIDDEN_SCALE` (fixed);
//! - prior `std_raw` at `kernels::STD_RAW_SCALE` (fixed), prior and policy logits at their
//!   calibrated scales with the matching `kernels::mode_weight_table`;
//! - policy means at their calibrated scale (capped at 8: `tanh(8) = 1 - 2e-7`).

use foresight_core::format::{self, Dims, FORMAT_VERSION, Header};
use foresight_core::kernels::{
    self, GATE_SCALE, HIDDEN_SCALE, STD_EPS_SCALE, STD_RAW_SCALE, fold_weight_sums, pack_weights,
    quantize_multiplier, weights_len,
};

use crate::bank::DemoBank;
use crate::calibrate::{Calibration, group};
use crate::float_model::{FloatModel, Linear, LstmLayer};

/// Largest |policy mean| represented (beyond it `tanh` is 1 to within 2e-7).
pub const POLICY_MEAN_CAP: f32 = 8.0;

/// Why quantization failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QuantizeError {
    #[error(transparent)]
    Shape(#[from] crate::float_model::ShapeError),
    #[error("{0} does not fit the bundle format (u16 dimension or u32 size)")]
    TooLarge(&'static str),
    #[error("layer norm {0}: could not fold the parameters")]
    LayerNorm(usize),
    #[error("demo bank is empty or has the wrong width")]
    Bank,
    #[error("serialization: {0}")]
    Serialize(String),
    #[error("bundle: {0:?}")]
    Write(format::WriteError),
}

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

/// One quantized dense layer, owned, with the scales it was made for.
#[derive(Clone, Debug, PartialEq)]
pub struct QDense {
    pub in_dim: usize,
    pub out_dim: usize,
    /// Packed (`kernels::pack_weights`).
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

    /// Runs the core kernel on one float input: the dequantized output.
    pub fn run_float(&self, x: &[f32]) -> Vec<f32> {
        let q = self.quantize_input(x);
        let mut y = vec![0i8; self.out_dim];
        kernels::dense_s8(&self.params(), &q, 1, &mut y);
        y.iter().zip(&self.out_scales).map(|(v, s)| f32::from(*v) * s).collect()
    }

    /// Float parameters in MACs (`in * out`).
    pub fn macs(&self) -> usize {
        self.in_dim * self.out_dim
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
    let mut weights = vec![0i8; weights_len(out_dim, in_dim)];
    pack_weights(&q, out_dim, in_dim, &mut weights);
    let mut weight_sums = vec![0i32; out_dim];
    fold_weight_sums(&weights, out_dim, in_dim, &mut weight_sums);
    QDense {
        in_dim,
        out_dim,
        weights,
        bias,
        weight_sums,
        multiplier,
        shift,
        in_scales: in_scales.to_vec(),
        in_offsets: offsets.to_vec(),
        out_scales: out_scales.to_vec(),
        relu,
    }
}

fn quantize_linear(l: &Linear, in_scales: &[f32], out_scale: f32, relu: bool) -> QDense {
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
fn quantize_lstm(l: &LstmLayer, x_scales: &[f32]) -> QLstm {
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

/// One quantized LSTM layer.
#[derive(Clone, Debug, PartialEq)]
pub struct QLstm {
    pub in_dim: usize,
    pub hidden: usize,
    pub gates: QDense,
}

impl QLstm {
    fn view(&self) -> format::Lstm<'_> {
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

/// The whole quantized payload, owned; [`QuantModel::to_bundle`] serializes it.
#[derive(Clone, Debug, PartialEq)]
pub struct QuantModel {
    pub obs_keys: Vec<(String, u32)>,
    pub observation: Vec<format::InputQuant>,
    pub action: Vec<format::InputQuant>,
    pub latent_scale: f32,
    pub encoder: Vec<QDense>,
    pub action_embed: QDense,
    pub prior: Vec<QDense>,
    pub prior_head: QDense,
    pub prior_mode_table: Vec<u32>,
    pub prior_logit_scale: f32,
    pub z_multiplier: i32,
    pub z_shift: i8,
    pub decoder_in: QDense,
    pub decoder_blocks: Vec<QBlock>,
    pub decoder_out: QDense,
    pub policy_lstm: Vec<QLstm>,
    pub policy_head: QDense,
    pub policy_mode_table: Vec<u32>,
    pub policy_mean_scale: f32,
    pub policy_logit_scale: f32,
    pub q11_multiplier: i32,
    pub q11_shift: i8,
    pub action_multiplier: Vec<i32>,
    pub action_shift: Vec<i8>,
    pub classifier_forward: Vec<QLstm>,
    pub classifier_backward: Vec<QLstm>,
    pub classifier_head: Vec<QDense>,
    pub bank_count: usize,
    pub bank_dim: usize,
    pub bank_vectors: Vec<i8>,
    pub bank_sums: Vec<i32>,
    pub bank_inv_norm: Vec<u32>,
    pub header: Header,
}

fn u16_dim(v: usize, what: &'static str) -> Result<u16, QuantizeError> {
    u16::try_from(v).map_err(|_| QuantizeError::TooLarge(what))
}

/// Quantizes `model` with the measured `cal` ranges and the demo `bank`.
pub fn quantize(model: &FloatModel, cal: &Calibration, bank: &DemoBank) -> Result<QuantModel, QuantizeError> {
    model.check()?;
    let (d, a, e) = (model.obs_dim(), model.action_dim, model.latent_dim);
    if bank.count() == 0 || bank.dim != e {
        return Err(QuantizeError::Bank);
    }
    let s = |key: &str, fallback: f32| cal.range(key, fallback) / 127.0;

    // Inputs.
    let mut observation = Vec::with_capacity(d);
    let (mut obs_scales, mut obs_offsets) = (Vec::with_capacity(d), Vec::with_capacity(d));
    for i in 0..d {
        let (lo, hi) = (cal.trusted.obs_lo[i], cal.trusted.obs_hi[i]);
        let centre = 0.5 * (lo + hi);
        let half = (0.5 * (hi - lo)).max(f32::MIN_POSITIVE);
        let inv_scale = 127.0 / half;
        let scale = 1.0 / inv_scale;
        observation.push(format::InputQuant { centre, inv_scale, lo, hi });
        let std = model.obs_norm.std[i];
        obs_scales.push(scale / std);
        obs_offsets.push((centre - model.obs_norm.mean[i]) / std);
    }
    let mut action = Vec::with_capacity(a);
    let mut act_scales = Vec::with_capacity(a);
    for dim in 0..a {
        let inv_scale = 127.0 / cal.action_range(dim);
        act_scales.push(1.0 / inv_scale);
        action.push(format::InputQuant {
            centre: 0.0,
            inv_scale,
            lo: cal.trusted.act_lo[dim],
            hi: cal.trusted.act_hi[dim],
        });
    }
    let latent_scale = s(group::LATENT, 1.0);

    // Encoder.
    let n_enc = model.encoder.layers.len();
    let mut encoder = Vec::with_capacity(n_enc);
    let mut in_scales = obs_scales.clone();
    for (i, l) in model.encoder.layers.iter().enumerate() {
        let last = i + 1 == n_enc;
        let out = if last { latent_scale } else { s(&group::encoder_hidden(i), 1.0) };
        let q = if i == 0 {
            quantize_dense(
                &l.weight,
                &l.bias,
                l.in_dim,
                l.out_dim,
                &in_scales,
                Some(&obs_offsets),
                &vec![out; l.out_dim],
                !last,
            )
        } else {
            quantize_linear(l, &in_scales, out, !last)
        };
        in_scales = vec![out; l.out_dim];
        encoder.push(q);
    }

    // Dynamics.
    let dy = &model.dynamics;
    let (z, modes, h) = (dy.z_dim, dy.prior_modes, dy.history);
    let cond = (h + 1) * e;
    let action_embed = quantize_linear(&dy.action_embed, &act_scales, latent_scale, false);
    let mut prior = Vec::new();
    let mut in_scales = vec![latent_scale; cond];
    for (i, l) in dy.prior.iter().enumerate() {
        let out = s(&group::prior_hidden(i), 1.0);
        prior.push(quantize_linear(l, &in_scales, out, true));
        in_scales = vec![out; l.out_dim];
    }
    let prior_logit_scale = s(group::PRIOR_LOGITS, 1.0);
    let mut head_scales = vec![prior_logit_scale; modes];
    head_scales.extend(std::iter::repeat_n(latent_scale, modes * z));
    head_scales.extend(std::iter::repeat_n(STD_RAW_SCALE as f32, modes * z));
    let ph = &dy.prior_head;
    let prior_head =
        quantize_dense(&ph.weight, &ph.bias, ph.in_dim, ph.out_dim, &in_scales, None, &head_scales, false);
    let prior_mode_table = kernels::mode_weight_table(f64::from(prior_logit_scale)).to_vec();
    let (z_multiplier, z_shift) = requant_params(STD_EPS_SCALE / f64::from(latent_scale));

    let nb = dy.decoder_blocks.len();
    let stream: Vec<f32> = (0..=nb).map(|i| s(&group::decoder_stream(i), 1.0)).collect();
    let decoder_in = quantize_linear(&dy.decoder_in, &vec![latent_scale; cond + z], stream[0], false);
    let mut decoder_blocks = Vec::with_capacity(nb);
    for (i, b) in dy.decoder_blocks.iter().enumerate() {
        let mid = s(&group::decoder_first(i), 1.0);
        let first = quantize_linear(&b.first, &vec![stream[i]; b.first.in_dim], mid, true);
        let second = quantize_linear(&b.second, &vec![mid; b.second.in_dim], stream[i], true);
        let n = b.norm.dim;
        let (mut m, mut sh, mut bias) = (vec![0i32; n], vec![0i8; n], vec![0i32; n]);
        let eps_term = kernels::layer_norm_fold(
            &b.norm.gamma,
            &b.norm.beta,
            b.norm.eps,
            stream[i],
            stream[i + 1],
            &mut m,
            &mut sh,
            &mut bias,
        )
        .ok_or(QuantizeError::LayerNorm(i))?;
        let norm = QLayerNorm {
            dim: n,
            eps_term,
            multiplier: m,
            shift: sh,
            bias,
            in_scale: stream[i],
            out_scale: stream[i + 1],
        };
        decoder_blocks.push(QBlock { first, second, norm });
    }
    let decoder_out =
        quantize_linear(&dy.decoder_out, &vec![stream[nb]; dy.decoder_out.in_dim], latent_scale, false);

    // Policy.
    let p = &model.policy;
    let mut policy_lstm = Vec::with_capacity(p.lstm.len());
    let mut x_scales = vec![latent_scale; e];
    for l in &p.lstm {
        policy_lstm.push(quantize_lstm(l, &x_scales));
        x_scales = vec![HIDDEN_SCALE as f32; l.hidden];
    }
    let pm = p.modes;
    let policy_mean_scale = cal.range(group::POLICY_MEANS, 1.0).min(POLICY_MEAN_CAP) / 127.0;
    let policy_logit_scale = s(group::POLICY_LOGITS, 1.0);
    // Keep the rows [means (Mp A) | logits (Mp)]; the trained `scales_raw` rows are not needed.
    let hd = &p.head;
    let rows: Vec<usize> = (0..pm * a).chain(2 * pm * a..2 * pm * a + pm).collect();
    let w: Vec<f32> =
        rows.iter().flat_map(|&r| hd.weight[r * hd.in_dim..(r + 1) * hd.in_dim].iter().copied()).collect();
    let b: Vec<f32> = rows.iter().map(|&r| hd.bias[r]).collect();
    let mut out_scales = vec![policy_mean_scale; pm * a];
    out_scales.extend(std::iter::repeat_n(policy_logit_scale, pm));
    let policy_head = quantize_dense(&w, &b, hd.in_dim, rows.len(), &x_scales, None, &out_scales, false);
    let policy_mode_table = kernels::mode_weight_table(f64::from(policy_logit_scale)).to_vec();
    let (q11_multiplier, q11_shift) = requant_params(f64::from(policy_mean_scale) * 2048.0);
    let (mut action_multiplier, mut action_shift) = (Vec::with_capacity(a), Vec::with_capacity(a));
    for sc in &act_scales {
        let (m, sh) = requant_params(kernels::Q15_SCALE / f64::from(*sc));
        action_multiplier.push(m);
        action_shift.push(sh);
    }

    // Classifier.
    let c = &model.classifier;
    let mut x_scales: Vec<f32> =
        std::iter::repeat_n(latent_scale, e).chain(act_scales.iter().copied()).collect();
    let (mut classifier_forward, mut classifier_backward) = (Vec::new(), Vec::new());
    for (f, b) in c.forward.iter().zip(&c.backward) {
        classifier_forward.push(quantize_lstm(f, &x_scales));
        classifier_backward.push(quantize_lstm(b, &x_scales));
        x_scales = vec![HIDDEN_SCALE as f32; f.hidden + b.hidden];
    }
    let mut classifier_head = Vec::new();
    let nh = c.head.len();
    for (i, l) in c.head.iter().enumerate() {
        let out = s(&group::classifier_head(i), 1.0);
        classifier_head.push(quantize_linear(l, &x_scales, out, i + 1 < nh));
        x_scales = vec![out; l.out_dim];
    }

    // Bank.
    let count = bank.count();
    let mut rows = vec![0i8; count * e];
    let mut bank_inv_norm = Vec::with_capacity(count);
    for (v, r) in bank.vectors.chunks_exact(e).zip(rows.chunks_exact_mut(e)) {
        bank_inv_norm.push(kernels::bank_vector(v, r));
    }
    let mut bank_vectors = vec![0i8; weights_len(count, e)];
    pack_weights(&rows, count, e, &mut bank_vectors);
    let mut bank_sums = vec![0i32; count];
    fold_weight_sums(&bank_vectors, count, e, &mut bank_sums);

    let cfg = model.config;
    let mut monitor_config = cfg;
    monitor_config.knn_k = cfg.knn_k.min(u16::try_from(count).unwrap_or(u16::MAX));
    let header = Header {
        format_version: FORMAT_VERSION,
        dims: Dims {
            obs: u16_dim(d, "observation width")?,
            action: u16_dim(a, "action width")?,
            latent: u16_dim(e, "latent width")?,
            history: u16_dim(h, "history")?,
            z: u16_dim(z, "z width")?,
            prior_modes: u16_dim(modes, "prior modes")?,
            policy_modes: u16_dim(pm, "policy modes")?,
            classifier_window: u16_dim(c.window, "classifier window")?,
        },
        config: monitor_config,
        bank_size: u32::try_from(count).map_err(|_| QuantizeError::TooLarge("bank"))?,
        payload_len: 0,
        payload_crc: 0,
    };

    Ok(QuantModel {
        obs_keys: model.obs_keys.iter().map(|k| (k.name.clone(), k.width as u32)).collect(),
        observation,
        action,
        latent_scale,
        encoder,
        action_embed,
        prior,
        prior_head,
        prior_mode_table,
        prior_logit_scale,
        z_multiplier,
        z_shift,
        decoder_in,
        decoder_blocks,
        decoder_out,
        policy_lstm,
        policy_head,
        policy_mode_table,
        policy_mean_scale,
        policy_logit_scale,
        q11_multiplier,
        q11_shift,
        action_multiplier,
        action_shift,
        classifier_forward,
        classifier_backward,
        classifier_head,
        bank_count: count,
        bank_dim: e,
        bank_vectors,
        bank_sums,
        bank_inv_norm,
        header,
    })
}

impl QuantModel {
    /// The rkyv payload (the core's `format::Model`).
    pub fn payload(&self) -> Result<rkyv::util::AlignedVec, QuantizeError> {
        let keys: Vec<format::ObsKey<'_>> =
            self.obs_keys.iter().map(|(n, w)| format::ObsKey { name: n, width: *w }).collect();
        let enc: Vec<format::Dense<'_>> = self.encoder.iter().map(QDense::view).collect();
        let prior: Vec<format::Dense<'_>> = self.prior.iter().map(QDense::view).collect();
        let blocks: Vec<format::ResidualBlock<'_>> = self
            .decoder_blocks
            .iter()
            .map(|b| format::ResidualBlock {
                first: b.first.view(),
                second: b.second.view(),
                norm: format::LayerNorm {
                    dim: b.norm.dim as u32,
                    eps_term: b.norm.eps_term,
                    multiplier: &b.norm.multiplier,
                    shift: &b.norm.shift,
                    bias: &b.norm.bias,
                },
            })
            .collect();
        let plstm: Vec<format::Lstm<'_>> = self.policy_lstm.iter().map(QLstm::view).collect();
        let fwd: Vec<format::Lstm<'_>> = self.classifier_forward.iter().map(QLstm::view).collect();
        let bwd: Vec<format::Lstm<'_>> = self.classifier_backward.iter().map(QLstm::view).collect();
        let head: Vec<format::Dense<'_>> = self.classifier_head.iter().map(QDense::view).collect();
        let model = format::Model {
            obs_keys: &keys,
            observation: &self.observation,
            action: &self.action,
            latent_scale: self.latent_scale,
            encoder: format::Encoder { layers: &enc },
            dynamics: format::Dynamics {
                action_embed: self.action_embed.view(),
                prior: &prior,
                prior_head: self.prior_head.view(),
                prior_mode_table: &self.prior_mode_table,
                z_multiplier: self.z_multiplier,
                z_shift: self.z_shift,
                decoder_in: self.decoder_in.view(),
                decoder_blocks: &blocks,
                decoder_out: self.decoder_out.view(),
            },
            policy: format::Policy {
                lstm: &plstm,
                head: self.policy_head.view(),
                mode_table: &self.policy_mode_table,
                q11_multiplier: self.q11_multiplier,
                q11_shift: self.q11_shift,
                action_multiplier: &self.action_multiplier,
                action_shift: &self.action_shift,
            },
            classifier: format::Classifier { forward: &fwd, backward: &bwd, head: &head },
            bank: format::Bank {
                count: self.bank_count as u32,
                dim: self.bank_dim as u32,
                vectors: &self.bank_vectors,
                sums: &self.bank_sums,
                inv_norm: &self.bank_inv_norm,
            },
        };
        rkyv::to_bytes::<rkyv::rancor::Error>(&model).map_err(|e| QuantizeError::Serialize(e.to_string()))
    }

    /// The complete bundle file (magic, header, CRCs, payload) via the core's writer.
    pub fn to_bundle(&self) -> Result<Vec<u8>, QuantizeError> {
        let payload = self.payload()?;
        let len = format::bundle_len(&self.header, &payload).map_err(QuantizeError::Write)?;
        let mut out = vec![0u8; len];
        let n = format::write_bundle(&self.header, &payload, &mut out).map_err(QuantizeError::Write)?;
        out.truncate(n);
        Ok(out)
    }

    /// Every dense layer with its name (for reports).
    pub fn dense_layers(&self) -> Vec<(String, &QDense)> {
        let mut v: Vec<(String, &QDense)> = Vec::new();
        for (i, d) in self.encoder.iter().enumerate() {
            v.push((format!("encoder.{i}"), d));
        }
        v.push(("dynamics.action_embed".into(), &self.action_embed));
        for (i, d) in self.prior.iter().enumerate() {
            v.push((format!("dynamics.prior.{i}"), d));
        }
        v.push(("dynamics.prior_head".into(), &self.prior_head));
        v.push(("dynamics.decoder_in".into(), &self.decoder_in));
        for (i, b) in self.decoder_blocks.iter().enumerate() {
            v.push((format!("dynamics.decoder_blocks.{i}.first"), &b.first));
            v.push((format!("dynamics.decoder_blocks.{i}.second"), &b.second));
        }
        v.push(("dynamics.decoder_out".into(), &self.decoder_out));
        for (i, l) in self.policy_lstm.iter().enumerate() {
            v.push((format!("policy.lstm.{i}.gates"), &l.gates));
        }
        v.push(("policy.head".into(), &self.policy_head));
        for (i, l) in self.classifier_forward.iter().enumerate() {
            v.push((format!("classifier.forward.{i}.gates"), &l.gates));
        }
        for (i, l) in self.classifier_backward.iter().enumerate() {
            v.push((format!("classifier.backward.{i}.gates"), &l.gates));
        }
        for (i, d) in self.classifier_head.iter().enumerate() {
            v.push((format!("classifier.head.{i}"), d));
        }
        v
    }
}

/// A copy of `bytes` at a 16-aligned address (what `Bundle::load` needs).
pub struct AlignedBytes {
    buf: Vec<u128>,
    len: usize,
}

impl AlignedBytes {
    pub fn new(bytes: &[u8]) -> Self {
        let mut buf = vec![0u128; bytes.len().div_ceil(16)];
        // SAFETY: `buf` owns at least `bytes.len()` initialised bytes; u8 has no invalid values.
        let dst = unsafe { std::slice::from_raw_parts_mut(buf.as_mut_ptr().cast::<u8>(), buf.len() * 16) };
        dst[..bytes.len()].copy_from_slice(bytes);
        Self { buf, len: bytes.len() }
    }

    pub fn as_slice(&self) -> &[u8] {
        // SAFETY: as in `new`; `len <= buf.len() * 16`.
        unsafe { std::slice::from_raw_parts(self.buf.as_ptr().cast::<u8>(), self.len) }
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
