//! Test support: random-but-valid int8 bundles of tiny sizes, built without the exporter (core
//! cannot depend on it). Every tensor is owned here; [`OwnedModel::payload`] borrows them into a
//! `foresight_core::format::Model` and serializes it with rkyv (std), [`OwnedModel::bundle`]
//! wraps it with `format::write_bundle`. Tests mutate the public fields to make inconsistent
//! payloads that still carry a correct CRC.
#![allow(dead_code)]

use foresight_core::config::MonitorConfig;
use foresight_core::format::{
    Bank, Classifier, Dense, Dims, Dynamics, Encoder, FORMAT_VERSION, Header, InputQuant, LayerNorm, Lstm,
    Model, ObsKey, Policy, ResidualBlock, bundle_len, write_bundle,
};
use foresight_core::kernels::{
    STD_EPS_SCALE, bank_vector, fold_weight_sums, layer_norm_fold, mode_weight_table, pack_weights,
    quantize_multiplier, weights_len,
};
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

#[derive(Clone, Debug)]
pub struct OwnedDense {
    pub in_dim: u32,
    pub out_dim: u32,
    pub weights: Vec<i8>,
    pub bias: Vec<i32>,
    pub weight_sums: Vec<i32>,
    pub multiplier: Vec<i32>,
    pub shift: Vec<i8>,
}

impl OwnedDense {
    /// Random weights in `[-40, 40]` and per-channel requantization that keeps a typical output
    /// inside the int8 range (shift grows with the fan-in).
    pub fn random(rng: &mut Rng, in_dim: usize, out_dim: usize) -> Self {
        let row_major: Vec<i8> = (0..in_dim * out_dim).map(|_| rng.int(-40, 40) as i8).collect();
        let mut weights = vec![0i8; weights_len(out_dim, in_dim)];
        pack_weights(&row_major, out_dim, in_dim, &mut weights);
        let mut weight_sums = vec![0i32; out_dim];
        fold_weight_sums(&weights, out_dim, in_dim, &mut weight_sums);
        let fan = (in_dim as f64).sqrt() * 40.0 * 40.0;
        let (multiplier, shift) = (0..out_dim)
            .map(|_| quantize_multiplier(rng.float(0.5, 1.5) as f64 * 60.0 / fan).unwrap())
            .unzip();
        Self {
            in_dim: in_dim as u32,
            out_dim: out_dim as u32,
            weights,
            bias: (0..out_dim).map(|_| rng.int(-500, 500) as i32).collect(),
            weight_sums,
            multiplier,
            shift,
        }
    }

    /// Recomputes the row sums after a test edits the weights.
    pub fn refold(&mut self) {
        fold_weight_sums(&self.weights, self.out_dim as usize, self.in_dim as usize, &mut self.weight_sums);
    }

    fn view(&self) -> Dense<'_> {
        Dense {
            in_dim: self.in_dim,
            out_dim: self.out_dim,
            weights: &self.weights,
            bias: &self.bias,
            weight_sums: &self.weight_sums,
            multiplier: &self.multiplier,
            shift: &self.shift,
        }
    }
}

#[derive(Clone, Debug)]
pub struct OwnedNorm {
    pub dim: u32,
    pub eps_term: u64,
    pub multiplier: Vec<i32>,
    pub shift: Vec<i8>,
    pub bias: Vec<i32>,
}

impl OwnedNorm {
    pub fn random(rng: &mut Rng, dim: usize) -> Self {
        let gamma: Vec<f32> = (0..dim).map(|_| rng.float(0.5, 1.5)).collect();
        let beta: Vec<f32> = (0..dim).map(|_| rng.float(-0.2, 0.2)).collect();
        let (mut m, mut s, mut b) = (vec![0; dim], vec![0; dim], vec![0; dim]);
        let eps_term =
            layer_norm_fold(&gamma, &beta, 1e-5, 1.0 / 32.0, 1.0 / 32.0, &mut m, &mut s, &mut b).unwrap();
        Self { dim: dim as u32, eps_term, multiplier: m, shift: s, bias: b }
    }
    fn view(&self) -> LayerNorm<'_> {
        LayerNorm {
            dim: self.dim,
            eps_term: self.eps_term,
            multiplier: &self.multiplier,
            shift: &self.shift,
            bias: &self.bias,
        }
    }
}

#[derive(Clone, Debug)]
pub struct OwnedLstm {
    pub in_dim: u32,
    pub hidden: u32,
    pub gates: OwnedDense,
}

impl OwnedLstm {
    pub fn random(rng: &mut Rng, in_dim: usize, hidden: usize) -> Self {
        Self {
            in_dim: in_dim as u32,
            hidden: hidden as u32,
            gates: OwnedDense::random(rng, in_dim + hidden, 4 * hidden),
        }
    }
    fn view(&self) -> Lstm<'_> {
        Lstm { in_dim: self.in_dim, hidden: self.hidden, gates: self.gates.view() }
    }
}

#[derive(Clone, Debug)]
pub struct OwnedBlock {
    pub first: OwnedDense,
    pub second: OwnedDense,
    pub norm: OwnedNorm,
}

/// Every tensor of a bundle, owned.
#[derive(Clone, Debug)]
pub struct OwnedModel {
    pub dims: Dims,
    pub config: MonitorConfig,
    pub format_version: u16,
    pub obs_keys: Vec<(String, u32)>,
    pub observation: Vec<InputQuant>,
    pub action: Vec<InputQuant>,
    pub latent_scale: f32,
    pub encoder: Vec<OwnedDense>,
    pub action_embed: OwnedDense,
    pub prior: Vec<OwnedDense>,
    pub prior_head: OwnedDense,
    pub prior_mode_table: Vec<u32>,
    pub z_multiplier: i32,
    pub z_shift: i8,
    pub decoder_in: OwnedDense,
    pub blocks: Vec<OwnedBlock>,
    pub decoder_out: OwnedDense,
    pub policy_lstm: Vec<OwnedLstm>,
    pub policy_head: OwnedDense,
    pub policy_mode_table: Vec<u32>,
    pub q11_multiplier: i32,
    pub q11_shift: i8,
    pub action_multiplier: Vec<i32>,
    pub action_shift: Vec<i8>,
    pub cls_forward: Vec<OwnedLstm>,
    pub cls_backward: Vec<OwnedLstm>,
    pub cls_head: Vec<OwnedDense>,
    pub bank_count: u32,
    pub bank_dim: u32,
    pub bank_vectors: Vec<i8>,
    pub bank_sums: Vec<i32>,
    pub bank_inv_norm: Vec<u32>,
    /// Header `bank_size` (normally `bank_count`).
    pub header_bank_size: u32,
}

/// Observation range of the test models: every feature is trusted in `[-2, 2]`.
pub const OBS_RANGE: f32 = 2.0;
/// Action range: `[-1, 1]`.
pub const ACTION_RANGE: f32 = 1.0;

impl OwnedModel {
    pub fn random(d: &TestDims, config: MonitorConfig, seed: u64) -> Self {
        let rng = &mut Rng(seed);
        let (e, a, z, m) = (d.latent, d.action, d.z, d.prior_modes);
        let cond = (d.history + 1) * e;
        let latent_scale = 1.0 / 32.0;
        let encoder =
            vec![OwnedDense::random(rng, d.obs, d.enc_hidden), OwnedDense::random(rng, d.enc_hidden, e)];
        let blocks = (0..d.blocks)
            .map(|_| OwnedBlock {
                first: OwnedDense::random(rng, d.dec_hidden, d.dec_hidden),
                second: OwnedDense::random(rng, d.dec_hidden, d.dec_hidden),
                norm: OwnedNorm::random(rng, d.dec_hidden),
            })
            .collect();
        let policy_lstm = (0..d.policy_layers)
            .map(|i| OwnedLstm::random(rng, if i == 0 { e } else { d.policy_hidden }, d.policy_hidden))
            .collect();
        let cls_in = |i: usize| if i == 0 { e + a } else { 2 * d.cls_hidden };
        let cls_forward =
            (0..d.cls_layers).map(|i| OwnedLstm::random(rng, cls_in(i), d.cls_hidden)).collect();
        let cls_backward =
            (0..d.cls_layers).map(|i| OwnedLstm::random(rng, cls_in(i), d.cls_hidden)).collect();
        let (qm, qs) = quantize_multiplier(STD_EPS_SCALE / latent_scale as f64).unwrap();
        let (q11m, q11s) = quantize_multiplier(2048.0 / 16.0).unwrap();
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
        let mut bank_vectors = vec![0i8; weights_len(d.bank, e)];
        pack_weights(&rows, d.bank, e, &mut bank_vectors);
        let mut bank_sums = vec![0i32; d.bank];
        fold_weight_sums(&bank_vectors, d.bank, e, &mut bank_sums);
        let quant = |range: f32, centre: f32| InputQuant {
            centre,
            inv_scale: 127.0 / range,
            lo: centre - range,
            hi: centre + range,
        };
        Self {
            dims: Dims {
                obs: d.obs as u16,
                action: a as u16,
                latent: e as u16,
                history: d.history as u16,
                z: z as u16,
                prior_modes: m as u16,
                policy_modes: d.policy_modes as u16,
                classifier_window: d.window as u16,
            },
            config,
            format_version: FORMAT_VERSION,
            obs_keys: vec![("robot0_eef_pos".into(), 3), ("object".into(), (d.obs - 3) as u32)],
            observation: (0..d.obs).map(|i| quant(OBS_RANGE, if i % 2 == 0 { 0.0 } else { 0.25 })).collect(),
            action: (0..a).map(|_| quant(ACTION_RANGE, 0.0)).collect(),
            latent_scale,
            encoder,
            action_embed: OwnedDense::random(rng, a, e),
            prior: vec![OwnedDense::random(rng, cond, d.prior_hidden)],
            prior_head: OwnedDense::random(rng, d.prior_hidden, m + 2 * m * z),
            prior_mode_table: mode_weight_table(1.0 / 16.0).to_vec(),
            z_multiplier: qm,
            z_shift: qs,
            decoder_in: OwnedDense::random(rng, cond + z, d.dec_hidden),
            blocks,
            decoder_out: OwnedDense::random(rng, d.dec_hidden, e),
            policy_lstm,
            policy_head: OwnedDense::random(rng, d.policy_hidden, d.policy_modes * a + d.policy_modes),
            policy_mode_table: mode_weight_table(1.0 / 16.0).to_vec(),
            q11_multiplier: q11m,
            q11_shift: q11s,
            action_multiplier,
            action_shift,
            cls_forward,
            cls_backward,
            cls_head: vec![
                OwnedDense::random(rng, 2 * d.cls_hidden, d.cls_head_hidden),
                OwnedDense::random(rng, d.cls_head_hidden, 3),
            ],
            bank_count: d.bank as u32,
            bank_dim: e as u32,
            bank_vectors,
            bank_sums,
            bank_inv_norm: inv_norm,
            header_bank_size: d.bank as u32,
        }
    }

    /// The rkyv payload bytes.
    pub fn payload(&self) -> AlignedVec {
        let keys: Vec<ObsKey<'_>> =
            self.obs_keys.iter().map(|(n, w)| ObsKey { name: n, width: *w }).collect();
        let encoder: Vec<Dense<'_>> = self.encoder.iter().map(OwnedDense::view).collect();
        let prior: Vec<Dense<'_>> = self.prior.iter().map(OwnedDense::view).collect();
        let blocks: Vec<ResidualBlock<'_>> = self
            .blocks
            .iter()
            .map(|b| ResidualBlock { first: b.first.view(), second: b.second.view(), norm: b.norm.view() })
            .collect();
        let pol: Vec<Lstm<'_>> = self.policy_lstm.iter().map(OwnedLstm::view).collect();
        let fwd: Vec<Lstm<'_>> = self.cls_forward.iter().map(OwnedLstm::view).collect();
        let bwd: Vec<Lstm<'_>> = self.cls_backward.iter().map(OwnedLstm::view).collect();
        let head: Vec<Dense<'_>> = self.cls_head.iter().map(OwnedDense::view).collect();
        let model = Model {
            obs_keys: &keys,
            observation: &self.observation,
            action: &self.action,
            latent_scale: self.latent_scale,
            encoder: Encoder { layers: &encoder },
            dynamics: Dynamics {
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
            policy: Policy {
                lstm: &pol,
                head: self.policy_head.view(),
                mode_table: &self.policy_mode_table,
                q11_multiplier: self.q11_multiplier,
                q11_shift: self.q11_shift,
                action_multiplier: &self.action_multiplier,
                action_shift: &self.action_shift,
            },
            classifier: Classifier { forward: &fwd, backward: &bwd, head: &head },
            bank: Bank {
                count: self.bank_count,
                dim: self.bank_dim,
                vectors: &self.bank_vectors,
                sums: &self.bank_sums,
                inv_norm: &self.bank_inv_norm,
            },
        };
        rkyv::to_bytes::<rkyv::rancor::Error>(&model).expect("serialize payload")
    }

    pub fn header(&self) -> Header {
        Header {
            format_version: self.format_version,
            dims: self.dims,
            config: self.config,
            bank_size: self.header_bank_size,
            payload_len: 0,
            payload_crc: 0,
        }
    }

    /// The whole bundle, 16-aligned.
    pub fn bundle(&self) -> AlignedVec {
        let payload = self.payload();
        let header = self.header();
        let len = bundle_len(&header, &payload).unwrap();
        let mut out = vec![0u8; len];
        let n = write_bundle(&header, &payload, &mut out).unwrap();
        assert_eq!(n, len);
        aligned(&out)
    }
}

/// `bytes` copied into a 16-aligned buffer.
pub fn aligned(bytes: &[u8]) -> AlignedVec {
    let mut v = AlignedVec::with_capacity(bytes.len());
    v.extend_from_slice(bytes);
    v
}

/// A tiny valid model.
pub fn tiny(seed: u64) -> OwnedModel {
    OwnedModel::random(&TestDims::TINY, test_config(seed), seed)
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
