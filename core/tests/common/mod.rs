//! Test support: random-but-valid int8 bundles of tiny sizes. The random layers are built with
//! the exporter's Prepare step (`foresight_export::prepare`) into its owned quantized types, and
//! [`QuantModel::to_bundle`] serializes them, so a test bundle is written exactly as an exported
//! one. Tests mutate the public fields to make inconsistent payloads that still carry a correct
//! CRC.
#![allow(dead_code)]

use foresight_core::config::MonitorConfig;
use foresight_core::format::{Dims, FORMAT_VERSION, Header, InputQuant};
use foresight_core::kernels::{STD_EPS_SCALE, TANH_INPUT_SCALE};
use foresight_export::ModelDims;
use foresight_export::prepare::{
    bank_vector, fold_weight_sums, layer_norm_fold, mode_weight_table, pack_with_sums, quantize_multiplier,
};
use foresight_export::quantize::{QBlock, QDense, QLayerNorm, QLstm, QuantModel};
use rkyv::util::AlignedVec;

/// splitmix64: a tiny deterministic generator (no dependency).
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `lo..=hi`.
    pub fn int(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next_u64() % ((hi - lo + 1) as u64)) as i64
    }
    /// Uniform in `[lo, hi)`.
    pub fn float(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * ((self.next_u64() >> 40) as f32 / (1u64 << 24) as f32)
    }
    /// Any int8 value.
    pub fn i8(&mut self) -> i8 {
        self.next_u64() as i8
    }
    /// Uniform in `[0, 1)`, at f64 precision.
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let (u, v) = (self.f64().max(1e-300), self.f64());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

/// Sizes of a test model.
#[derive(Clone, Copy, Debug)]
pub struct TestDims {
    pub obs: usize,
    pub action: usize,
    pub latent: usize,
    pub history: usize,
    pub z: usize,
    pub prior_modes: usize,
    pub policy_modes: usize,
    pub window: usize,
    pub enc_hidden: usize,
    pub prior_hidden: usize,
    pub dec_hidden: usize,
    pub blocks: usize,
    pub policy_hidden: usize,
    pub policy_layers: usize,
    pub cls_hidden: usize,
    pub cls_layers: usize,
    pub cls_head_hidden: usize,
    pub bank: usize,
}

impl TestDims {
    pub const TINY: Self = Self {
        obs: 6,
        action: 3,
        latent: 8,
        history: 4,
        z: 4,
        prior_modes: 3,
        policy_modes: 2,
        window: 6,
        enc_hidden: 16,
        prior_hidden: 16,
        dec_hidden: 16,
        blocks: 1,
        policy_hidden: 16,
        policy_layers: 1,
        cls_hidden: 8,
        cls_layers: 1,
        cls_head_hidden: 8,
        bank: 24,
    };

    /// Two LSTM layers everywhere, two blocks, no prior hidden layer changes: exercises the
    /// multi-layer paths.
    pub const DEEP: Self = Self {
        obs: 5,
        action: 2,
        latent: 6,
        history: 3,
        z: 3,
        prior_modes: 2,
        policy_modes: 3,
        window: 5,
        enc_hidden: 12,
        prior_hidden: 10,
        dec_hidden: 12,
        blocks: 2,
        policy_hidden: 9,
        policy_layers: 2,
        cls_hidden: 7,
        cls_layers: 3,
        cls_head_hidden: 6,
        bank: 20,
    };

    /// The controller scale: the exporter's (and the benchmarks') sizes, a bank of 4096.
    pub const CONTROLLER: Self = Self::of(&ModelDims::CONTROLLER, 4096);

    /// The exporter's model sizes `m` with a bank of `bank` vectors (a test model's encoder has
    /// two layers whatever `m.encoder_layers` says).
    pub const fn of(m: &ModelDims, bank: usize) -> Self {
        Self {
            obs: m.obs_dim,
            action: m.action_dim,
            latent: m.latent_dim,
            history: m.history,
            z: m.z_dim,
            prior_modes: m.prior_modes,
            policy_modes: m.policy_modes,
            window: m.classifier_window,
            enc_hidden: m.encoder_hidden,
            prior_hidden: m.prior_hidden,
            dec_hidden: m.decoder_hidden,
            blocks: m.decoder_blocks,
            policy_hidden: m.policy_hidden,
            policy_layers: m.policy_layers,
            cls_hidden: m.classifier_hidden,
            cls_layers: m.classifier_layers,
            cls_head_hidden: m.classifier_head_hidden,
            bank,
        }
    }

    /// The sizes a bundle header records.
    pub fn header_dims(&self) -> Dims {
        Dims {
            obs: self.obs as u16,
            action: self.action as u16,
            latent: self.latent as u16,
            history: self.history as u16,
            z: self.z as u16,
            prior_modes: self.prior_modes as u16,
            policy_modes: self.policy_modes as u16,
            classifier_window: self.window as u16,
        }
    }
}

/// A small config for tests: few futures, short horizon.
pub fn test_config(seed: u64) -> MonitorConfig {
    MonitorConfig {
        futures: 5,
        horizon: 4,
        ood_threshold: 0.5,
        failure_threshold: 0.6,
        gate_count: 2,
        gate_window: 3,
        knn_k: 3,
        ood_smoothing: 3,
        classifier_lookahead: 3,
        seed,
    }
}

/// Random int8 weights in `[-40, 40]` and per-channel requantization that keeps a typical output
/// inside the int8 range (shift grows with the fan-in). The float scales are placeholders: the
/// core never reads them.
pub fn random_dense(rng: &mut Rng, in_dim: usize, out_dim: usize) -> QDense {
    let row_major: Vec<i8> = (0..in_dim * out_dim).map(|_| rng.int(-40, 40) as i8).collect();
    let fan = (in_dim as f64).sqrt() * 40.0 * 40.0;
    let (multiplier, shift) =
        (0..out_dim).map(|_| quantize_multiplier(rng.float(0.5, 1.5) as f64 * 60.0 / fan).unwrap()).unzip();
    let bias = (0..out_dim).map(|_| rng.int(-500, 500) as i32).collect();
    QDense::from_int8(&row_major, in_dim, out_dim, bias, multiplier, shift, false)
}

/// Recomputes the row sums after a test edits the weights.
pub fn refold(d: &mut QDense) {
    fold_weight_sums(&d.weights, d.out_dim, d.in_dim, &mut d.weight_sums);
}

/// A LayerNorm folded from random float gamma and beta, input and output at 1/32.
pub fn random_norm(rng: &mut Rng, dim: usize) -> QLayerNorm {
    let gamma: Vec<f32> = (0..dim).map(|_| rng.float(0.5, 1.5)).collect();
    let beta: Vec<f32> = (0..dim).map(|_| rng.float(-0.2, 0.2)).collect();
    let (mut m, mut s, mut b) = (vec![0; dim], vec![0; dim], vec![0; dim]);
    let scale = 1.0 / 32.0;
    let eps_term = layer_norm_fold(&gamma, &beta, 1e-5, scale, scale, &mut m, &mut s, &mut b).unwrap();
    QLayerNorm { dim, eps_term, multiplier: m, shift: s, bias: b, in_scale: scale, out_scale: scale }
}

pub fn random_lstm(rng: &mut Rng, in_dim: usize, hidden: usize) -> QLstm {
    QLstm { in_dim, hidden, gates: random_dense(rng, in_dim + hidden, 4 * hidden) }
}

/// Observation range of the test models: every feature is trusted in `[-2, 2]`.
pub const OBS_RANGE: f32 = 2.0;
/// Action range: `[-1, 1]`.
pub const ACTION_RANGE: f32 = 1.0;
/// Scale of the prior's and the policy's logits.
const LOGIT_SCALE: f64 = 1.0 / 16.0;
/// Scale of the policy's means.
const MEAN_SCALE: f64 = 1.0 / 16.0;

/// A random valid model of sizes `d`: int8 layers from [`random_dense`], a bank of random float
/// latents in their stored form.
pub fn random_model(d: &TestDims, config: MonitorConfig, seed: u64) -> QuantModel {
    let rng = &mut Rng(seed);
    let (e, a, z, m) = (d.latent, d.action, d.z, d.prior_modes);
    let cond = (d.history + 1) * e;
    let latent_scale = 1.0 / 32.0;
    let encoder = vec![random_dense(rng, d.obs, d.enc_hidden), random_dense(rng, d.enc_hidden, e)];
    let blocks = (0..d.blocks)
        .map(|_| QBlock {
            first: random_dense(rng, d.dec_hidden, d.dec_hidden),
            second: random_dense(rng, d.dec_hidden, d.dec_hidden),
            norm: random_norm(rng, d.dec_hidden),
        })
        .collect();
    let policy_lstm = (0..d.policy_layers)
        .map(|i| random_lstm(rng, if i == 0 { e } else { d.policy_hidden }, d.policy_hidden))
        .collect();
    let cls_in = |i: usize| if i == 0 { e + a } else { 2 * d.cls_hidden };
    let cls_forward = (0..d.cls_layers).map(|i| random_lstm(rng, cls_in(i), d.cls_hidden)).collect();
    let cls_backward = (0..d.cls_layers).map(|i| random_lstm(rng, cls_in(i), d.cls_hidden)).collect();
    let (qm, qs) = quantize_multiplier(STD_EPS_SCALE / latent_scale as f64).unwrap();
    let (q11m, q11s) = quantize_multiplier(MEAN_SCALE / TANH_INPUT_SCALE).unwrap();
    let act_scale = ACTION_RANGE as f64 / 127.0;
    let (action_multiplier, action_shift) =
        (0..a).map(|_| quantize_multiplier((1.0 / 32768.0) / act_scale).unwrap()).unzip();
    // Bank: random float latents in their stored form.
    let mut rows = vec![0i8; d.bank * e];
    let mut inv_norm = vec![0u32; d.bank];
    for (row, inv) in rows.chunks_exact_mut(e).zip(inv_norm.iter_mut()) {
        let v: Vec<f32> = (0..e).map(|_| rng.float(-1.0, 1.0)).collect();
        *inv = bank_vector(&v, row);
    }
    let (bank_vectors, bank_sums) = pack_with_sums(&rows, d.bank, e);
    let quant = |range: f32, centre: f32| InputQuant {
        centre,
        inv_scale: 127.0 / range,
        lo: centre - range,
        hi: centre + range,
    };
    let header = Header {
        format_version: FORMAT_VERSION,
        dims: d.header_dims(),
        config,
        bank_size: d.bank as u32,
        payload_len: 0,
        payload_crc: 0,
    };
    QuantModel {
        obs_keys: vec![("robot0_eef_pos".into(), 3), ("object".into(), (d.obs - 3) as u32)],
        observation: (0..d.obs).map(|i| quant(OBS_RANGE, if i % 2 == 0 { 0.0 } else { 0.25 })).collect(),
        action: (0..a).map(|_| quant(ACTION_RANGE, 0.0)).collect(),
        latent_scale,
        encoder,
        action_embed: random_dense(rng, a, e),
        prior: vec![random_dense(rng, cond, d.prior_hidden)],
        prior_head: random_dense(rng, d.prior_hidden, m + 2 * m * z),
        prior_mode_table: mode_weight_table(LOGIT_SCALE).to_vec(),
        prior_logit_scale: LOGIT_SCALE as f32,
        z_multiplier: qm,
        z_shift: qs,
        decoder_in: random_dense(rng, cond + z, d.dec_hidden),
        decoder_blocks: blocks,
        decoder_out: random_dense(rng, d.dec_hidden, e),
        policy_lstm,
        policy_head: random_dense(rng, d.policy_hidden, d.policy_modes * a + d.policy_modes),
        policy_mode_table: mode_weight_table(LOGIT_SCALE).to_vec(),
        policy_mean_scale: MEAN_SCALE as f32,
        policy_logit_scale: LOGIT_SCALE as f32,
        q11_multiplier: q11m,
        q11_shift: q11s,
        action_multiplier,
        action_shift,
        classifier_forward: cls_forward,
        classifier_backward: cls_backward,
        classifier_head: vec![
            random_dense(rng, 2 * d.cls_hidden, d.cls_head_hidden),
            random_dense(rng, d.cls_head_hidden, 3),
        ],
        bank_count: d.bank,
        bank_dim: e,
        bank_vectors,
        bank_sums,
        bank_inv_norm: inv_norm,
        failure_trees: Default::default(),
        header,
    }
}

/// The whole bundle of `m`, 16-aligned.
pub fn bundle(m: &QuantModel) -> AlignedVec {
    aligned(&m.to_bundle().unwrap())
}

/// `bytes` copied into a 16-aligned buffer.
pub fn aligned(bytes: &[u8]) -> AlignedVec {
    let mut v = AlignedVec::with_capacity(bytes.len());
    v.extend_from_slice(bytes);
    v
}

/// A tiny valid model.
pub fn tiny(seed: u64) -> QuantModel {
    random_model(&TestDims::TINY, test_config(seed), seed)
}

/// Deterministic trusted inputs for tick `t`: smooth in time, inside the trusted ranges.
pub fn inputs(d: &Dims, t: usize, phase: f32) -> (Vec<f32>, Vec<f32>) {
    let obs = (0..d.obs as usize)
        .map(|i| {
            let centre = if i % 2 == 0 { 0.0 } else { 0.25 };
            centre + 1.5 * ((t as f32 * 0.37 + i as f32 * 1.3 + phase).sin())
        })
        .collect();
    let act =
        (0..d.action as usize).map(|i| 0.9 * ((t as f32 * 0.21 + i as f32 * 0.7 + phase).cos())).collect();
    (obs, act)
}
