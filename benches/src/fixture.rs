//! The benchmark configuration: issue 2's controller-scale model with random weights, its bundle,
//! and the input streams the ticks are fed.

use foresight_core::config::MonitorConfig;
use foresight_core::kernels::{self, KnnBank};
use foresight_export::ModelDims;

use crate::workload::{self, KernelCall};

/// Model sizes: latent 64, policy LSTM 1 x 256 with 5 modes, dynamics hidden 256 with 2 residual
/// blocks, z 16 with 10 prior modes, history 10, classifier bi-LSTM 1 x 128.
pub const DIMS: ModelDims = ModelDims::CONTROLLER;
/// Demo bank size.
pub const BANK: usize = 4096;
/// Seed of the random weights (and of the monitor's PRNG).
pub const SEED: u64 = 0xF0E5_1647;

/// The rollout budget and thresholds: the paper's (N = 200 futures, l = 10 steps).
pub fn config() -> MonitorConfig {
    MonitorConfig { seed: SEED, ..MonitorConfig::PAPER }
}

/// The kernel calls of one tick of this configuration.
pub fn tick_calls() -> Vec<KernelCall> {
    workload::tick_calls(&DIMS, &config(), BANK)
}

/// One line describing the configuration, for table headers.
pub fn describe() -> String {
    let (d, c) = (DIMS, config());
    format!(
        "E={} policy LSTM {}x{} ({} modes), dynamics hidden {} x{} blocks, z={} ({} modes), H={}, \
         classifier bi-LSTM {}x{}, bank {}, N={}, l={}",
        d.latent_dim,
        d.policy_layers,
        d.policy_hidden,
        d.policy_modes,
        d.decoder_hidden,
        d.decoder_blocks,
        d.z_dim,
        d.prior_modes,
        d.history,
        d.classifier_layers,
        d.classifier_hidden,
        BANK,
        c.futures,
        c.horizon
    )
}

/// A small deterministic generator for benchmark data (SplitMix64).
pub struct Lcg(u64);

impl Lcg {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[-1, 1)`.
    pub fn unit(&mut self) -> f32 {
        ((self.next() >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }

    /// A weight in `[-127, 127]`.
    pub fn weight(&mut self) -> i8 {
        ((self.next() % 255) as i16 - 127) as i8
    }

    /// An activation in `[-128, 127]`.
    pub fn activation(&mut self) -> i8 {
        self.next() as i8
    }
}

/// Owned storage of a demo bank in the kNN kernel's stored form.
pub struct StoredBank {
    count: usize,
    dim: usize,
    vectors: Vec<i8>,
    sums: Vec<i32>,
    inv_norm: Vec<u32>,
}

impl StoredBank {
    pub fn params(&self) -> KnnBank<'_> {
        KnnBank { count: self.count, dim: self.dim, vectors: &self.vectors, sums: &self.sums, inv_norm: &self.inv_norm }
    }
}

/// `count` random unit directions of width `dim`, stored as the kNN kernel expects.
pub fn random_bank(count: usize, dim: usize, rng: &mut Lcg) -> StoredBank {
    let mut rows = vec![0i8; count * dim];
    let mut inv_norm = vec![0u32; count];
    for (row, inv) in rows.chunks_exact_mut(dim).zip(inv_norm.iter_mut()) {
        let v: Vec<f32> = (0..dim).map(|_| rng.unit()).collect();
        *inv = kernels::bank_vector(&v, row);
    }
    let mut vectors = vec![0i8; kernels::weights_len(count, dim)];
    kernels::pack_weights(&rows, count, dim, &mut vectors);
    let mut sums = vec![0i32; count];
    kernels::fold_weight_sums(&vectors, count, dim, &mut sums);
    StoredBank { count, dim, vectors, sums, inv_norm }
}
