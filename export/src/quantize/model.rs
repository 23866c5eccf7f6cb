//! [`quantize`]: every network of a [`FloatModel`] at the scales of its [`Calibration`] (see the
//! [module docs](super) for which scale goes where), the demo bank and the header.

use foresight_core::format::{self, Dims, FORMAT_VERSION, Header};
use foresight_core::kernels::{self, HIDDEN_SCALE, STD_EPS_SCALE, STD_RAW_SCALE};

use crate::bank::DemoBank;
use crate::calibrate::{Calibration, group};
use crate::float_model::FloatModel;
use crate::prepare::{bank_vector, layer_norm_fold, mode_weight_table, pack_with_sums};

use super::QuantizeError;
use super::layers::{QBlock, QDense, QLayerNorm, QLstm};
use super::rule::{POLICY_MEAN_CAP, quantize_dense, quantize_linear, quantize_lstm, requant_params};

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
    /// The tree head (empty: the BiLSTM classifier votes).
    pub failure_trees: super::QTrees,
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
    let prior_mode_table = mode_weight_table(f64::from(prior_logit_scale)).to_vec();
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
        let eps_term = layer_norm_fold(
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
    let policy_mode_table = mode_weight_table(f64::from(policy_logit_scale)).to_vec();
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
        bank_inv_norm.push(bank_vector(v, r));
    }
    let (bank_vectors, bank_sums) = pack_with_sums(&rows, count, e);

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
        failure_trees: super::QTrees::default(),
        header,
    })
}

impl QuantModel {
    /// Lowers the classifier's logit of `class` by `delta` (float logit units) in its last head
    /// layer's int32 bias: `round(delta / t)` accumulator steps, `t` the row's weight step
    /// (`out_scale * multiplier * 2^-(31 + shift)`). The kernels see only another bias, so every
    /// path stays bit-identical. The calibration's knob for how readily a future votes failure
    /// (`FloatModel::lower_class_logit` is the float reference's counterpart). Returns the bias
    /// steps applied; `None` (nothing changed) for a class the head does not have or a `delta`
    /// that is not finite. With a tree head, the failure class's logit is the trees' bias: it is
    /// lowered by `round(delta 2^16)` (its Q16 steps).
    pub fn lower_class_logit(&mut self, class: usize, delta: f32) -> Option<i32> {
        if !self.failure_trees.is_empty() {
            if class != format::FAILURE_CLASS || !delta.is_finite() {
                return None;
            }
            let limit = f64::from(format::MAX_TREE_VALUE);
            let steps = (f64::from(delta) * 65536.0).round().clamp(-limit, limit) as i32;
            let b = &mut self.failure_trees.bias;
            *b = b.saturating_sub(steps).clamp(-format::MAX_TREE_VALUE, format::MAX_TREE_VALUE);
            return Some(steps);
        }
        let last = self.classifier_head.last_mut()?;
        if class >= last.out_dim || !delta.is_finite() {
            return None;
        }
        let m = f64::from(last.multiplier[class]) * (-(31.0 + f64::from(last.shift[class]))).exp2();
        let t = f64::from(last.out_scales[class]) * m;
        let steps = (f64::from(delta) / t).round().clamp(-f64::from(1 << 30), f64::from(1 << 30)) as i32;
        let b = &mut last.bias[class];
        *b = b.saturating_sub(steps).clamp(i32::MIN / 2, i32::MAX / 2);
        Some(steps)
    }
}
