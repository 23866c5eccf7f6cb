//! The benchmark configuration: the controller-scale model (`ModelDims::CONTROLLER`) with random
//! weights, its bundle, and the input streams the ticks are fed.

use foresight_core::config::MonitorConfig;
use foresight_core::kernels::KnnBank;
use foresight_export::{ModelDims, prepare};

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
        KnnBank {
            count: self.count,
            dim: self.dim,
            vectors: &self.vectors,
            sums: &self.sums,
            inv_norm: &self.inv_norm,
        }
    }
}

/// `count` random unit directions of width `dim`, stored as the kNN kernel expects.
pub fn random_bank(count: usize, dim: usize, rng: &mut Lcg) -> StoredBank {
    let mut rows = vec![0i8; count * dim];
    let mut inv_norm = vec![0u32; count];
    for (row, inv) in rows.chunks_exact_mut(dim).zip(inv_norm.iter_mut()) {
        let v: Vec<f32> = (0..dim).map(|_| rng.unit()).collect();
        *inv = prepare::bank_vector(&v, row);
    }
    let (vectors, sums) = prepare::pack_with_sums(&rows, count, dim);
    StoredBank { count, dim, vectors, sums, inv_norm }
}

/// Calibration episodes and their length: smooth signals covering `[-1, 1]` per component.
const CAL_EPISODES: u64 = 8;
const CAL_STEPS: usize = 64;
/// Random demo latents k-center selection reduces to the bank.
const DEMO_LATENTS: usize = 2 * BANK;
/// Calibration ticks that run the float imagination (ranges only; more adds export time, not
/// realism the benchmark needs).
const CAL_IMAGINED_TICKS: usize = 16;

/// Observation `o` and action `a` of input stream `stream` at tick `t`: each component a sinusoid
/// with a stream-dependent phase and frequency. Calibration uses amplitude 1; the benchmark
/// ticks 0.9, so every tick input lies inside the bundle's trusted range.
pub fn input(stream: u64, t: usize, amplitude: f32, obs: &mut [f32], act: &mut [f32]) {
    let mut rng = Lcg::new(stream.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x1234_5678);
    for v in obs.iter_mut().chain(act.iter_mut()) {
        let phase = rng.unit() * std::f32::consts::PI;
        let freq = 0.05 + 0.1 * (rng.unit() + 1.0);
        *v = amplitude * (phase + freq * t as f32).sin();
    }
}

/// Generates the controller-scale bundle through the exporter: random float weights
/// (`FloatModel::random(&DIMS, SEED)`), synthetic calibration episodes, random demo latents
/// reduced to a `BANK`-vector bank by k-center; no parity run. Deterministic. Takes a few
/// seconds.
pub fn controller_bundle() -> Vec<u8> {
    use foresight_core::format;
    use foresight_export::{
        CalibrationData, CalibrationEpisode, CalibrationOptions, FloatModel, build_bank, calibrate, quantize,
    };
    let mut model = FloatModel::random(&DIMS, SEED);
    model.config = config();
    let (d, a) = (DIMS.obs_dim, DIMS.action_dim);
    let episodes = (0..CAL_EPISODES)
        .map(|s| {
            let (mut obs, mut actions) = (vec![0.0; CAL_STEPS * d], vec![0.0; CAL_STEPS * a]);
            for (t, (o, ac)) in obs.chunks_exact_mut(d).zip(actions.chunks_exact_mut(a)).enumerate() {
                input(1000 + s, t, 1.0, o, ac);
            }
            CalibrationEpisode { obs, actions }
        })
        .collect();
    let mut rng = Lcg::new(SEED ^ 0xBA4C);
    let latents: Vec<f32> = (0..DEMO_LATENTS * DIMS.latent_dim).map(|_| rng.unit() + rng.unit()).collect();
    let options =
        CalibrationOptions { max_imagined_ticks: CAL_IMAGINED_TICKS, ..CalibrationOptions::default() };
    // The exporter's own steps (`foresight_export::export` minus the parity run), so that the
    // bundle is written with the header sized for the real payload length and CRC: postcard
    // encodes those as varints, and `QuantModel::to_bundle` currently sizes its buffer before
    // filling them in (OutputTooSmall at this scale).
    let cal = calibrate(&model, &CalibrationData { episodes, ..Default::default() }, &options)
        .expect("calibration");
    let bank = build_bank(&latents, DIMS.latent_dim, BANK);
    let q = quantize(&model, &cal, &bank).expect("quantization");
    let payload = q.payload().expect("payload");
    let mut header = q.header;
    header.payload_len = payload.len() as u32;
    header.payload_crc = format::crc32(&payload);
    let mut out = vec![0u8; format::bundle_len(&header, &payload).expect("header encodes")];
    let n = format::write_bundle(&header, &payload, &mut out).expect("bundle writes");
    out.truncate(n);
    out
}

/// Where benches share the generated bundle: `<target>/foresight-bench/controller.bundle`, found
/// from the running bench executable (`<target>/<profile>/deps/<bench>`).
pub fn bundle_path() -> std::path::PathBuf {
    work_dir().join("controller.bundle")
}

/// `<target>/foresight-bench`, the benches' scratch directory.
pub fn work_dir() -> std::path::PathBuf {
    let target = match std::env::var_os("CARGO_TARGET_DIR") {
        Some(dir) => std::path::PathBuf::from(dir),
        None => {
            let exe = std::env::current_exe().expect("current exe");
            exe.ancestors().nth(3).expect("bench exe lives in <target>/<profile>/deps").to_path_buf()
        }
    };
    target.join("foresight-bench")
}

/// Generates the bundle and writes it to [`bundle_path`]; returns its size.
pub fn write_bundle() -> usize {
    let bytes = controller_bundle();
    let path = bundle_path();
    std::fs::create_dir_all(path.parent().expect("has a parent")).expect("create the bench work directory");
    std::fs::write(&path, &bytes).expect("write the bundle");
    bytes.len()
}

/// Name of the probe's one-tick function, the callgrind toggle.
pub const MEASURED_TICK_SYMBOL: &str = "foresight_bench_measured_tick";

/// Input amplitude of the benchmark ticks (the calibration data spans 1.0).
pub const AMPLITUDE: f32 = 0.9;

/// Feeds stream `stream` through the warm-up ticks (DESIGN: a tick scores once the history holds
/// `max(H, W - C)` pairs), asserting each is a warming-up verdict; returns the index of the next
/// tick, the first full one. Warm-up ticks only encode and push the history, so under callgrind
/// they are cheap.
pub fn warm_up(
    monitor: &mut foresight_core::monitor::Monitor<'_, '_>,
    stream: u64,
    obs: &mut [f32],
    act: &mut [f32],
) -> usize {
    let cfg = config();
    let needed = DIMS.history.max(DIMS.classifier_window - usize::from(cfg.classifier_lookahead));
    for t in 0..needed - 1 {
        input(stream, t, AMPLITUDE, obs, act);
        let v = monitor.step(obs, act);
        assert!(
            v.reason == foresight_core::monitor::Reason::WarmingUp,
            "warm-up tick {t}: expected WarmingUp, got {:?} (inputs outside the trusted range?)",
            v.reason
        );
    }
    needed - 1
}

/// Checks that a tick was a full, scored one (neither warming up nor untrusted).
pub fn full(v: foresight_core::monitor::Verdict) -> foresight_core::monitor::Verdict {
    assert!(
        !matches!(
            v.reason,
            foresight_core::monitor::Reason::WarmingUp | foresight_core::monitor::Reason::UntrustedInput
        ),
        "expected a scored tick, got {:?}",
        v.reason
    );
    v
}
