//! Per-kernel wall-clock (thread CPU time) at the shapes of one controller-scale tick, every
//! instruction-set path side by side.
//!
//! The kernels and their shapes come from `workload::tick_calls`, so the summary can multiply each
//! median by the kernel's calls per tick. A path is benchmarked where this CPU runs it. Criterion group = `KernelCall::bench_id`, function = path name;
//! throughput in int8 GMAC/s.
//!
//! `FORESIGHT_BENCH_QUICK=1` shortens the sampling.

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkGroup, Criterion, Throughput};
use foresight_benches::fixture::{self, Lcg};
use foresight_benches::paths;
use foresight_benches::workload::{KernelCall, Op};
use foresight_core::kernels::{self, DenseParams, Kernels};
use foresight_export::prepare;

#[path = "support/cpu_time.rs"]
mod cpu_time;
use cpu_time::ThreadCpu;

/// Owned storage behind a `DenseParams`.
struct DenseLayer {
    in_dim: usize,
    out_dim: usize,
    weights: Vec<i8>,
    bias: Vec<i32>,
    sums: Vec<i32>,
    multiplier: Vec<i32>,
    shift: Vec<i8>,
    lo: i32,
}

impl DenseLayer {
    fn random(in_dim: usize, out_dim: usize, relu: bool, rng: &mut Lcg) -> Self {
        let row_major: Vec<i8> = (0..in_dim * out_dim).map(|_| rng.weight()).collect();
        let (weights, sums) = prepare::pack_with_sums(&row_major, out_dim, in_dim);
        // A requantization scale that keeps typical outputs inside int8 (not all saturated).
        let (m, s) = prepare::quantize_multiplier(1.0 / (in_dim as f64 * 64.0)).expect("representable scale");
        Self {
            in_dim,
            out_dim,
            weights,
            bias: (0..out_dim).map(|_| rng.next() as i32 % 4096).collect(),
            sums,
            multiplier: vec![m; out_dim],
            shift: vec![s; out_dim],
            lo: if relu { 0 } else { -128 },
        }
    }

    fn params(&self) -> DenseParams<'_> {
        DenseParams {
            in_dim: self.in_dim,
            out_dim: self.out_dim,
            weights: &self.weights,
            bias: &self.bias,
            weight_sums: &self.sums,
            multiplier: &self.multiplier,
            shift: &self.shift,
            lo: self.lo,
            hi: 127,
        }
    }
}

/// The kernel paths this CPU (and, for AMX, the OS) runs, named as in `paths::ALL`: the core
/// picks its kernels at run time, so every path is benchmarked from this one binary.
fn kernel_paths() -> Vec<Kernels> {
    paths::ALL.iter().filter_map(|p| p.kernels()).collect()
}

fn bench_call(c: &mut Criterion<ThreadCpu>, call: &KernelCall, quick: bool, rng: &mut Lcg) {
    let mut g = c.benchmark_group(call.bench_id());
    configure(&mut g, quick, call.macs_per_call());
    let batch = call.batch;
    match call.op {
        Op::Dense { in_dim, out_dim, relu } => {
            let layer = DenseLayer::random(in_dim, out_dim, relu, rng);
            let p = layer.params();
            let input: Vec<i8> = (0..batch * in_dim).map(|_| rng.activation()).collect();
            let mut out = vec![0i8; batch * out_dim];
            for kx in kernel_paths() {
                g.bench_function(kx.name(), |b| {
                    b.iter(|| kx.dense_s8(black_box(&p), black_box(&input), batch, &mut out))
                });
            }
        }
        Op::LstmCell { hidden } => {
            // Row layout of `Kernels::lstm_step_s8`: per batch row `4H` gates (i, f, g, o) and `H` units.
            let gates: Vec<i8> = (0..batch * 4 * hidden).map(|_| rng.activation()).collect();
            let mut c_state: Vec<i16> =
                (0..batch * hidden).map(|_| (rng.next() % 8192) as i16 - 4096).collect();
            let mut h = vec![0i8; batch * hidden];
            for kx in kernel_paths() {
                g.bench_function(kx.name(), |b| {
                    b.iter(|| {
                        for ((gr, hr), cr) in gates
                            .chunks_exact(4 * hidden)
                            .zip(h.chunks_exact_mut(hidden))
                            .zip(c_state.chunks_exact_mut(hidden))
                        {
                            kx.lstm_cells_s8(black_box(gr), hr, cr);
                        }
                        black_box(&h);
                    })
                });
            }
        }
        Op::ResidualAdd { dim } => {
            let a: Vec<i8> = (0..batch * dim).map(|_| rng.activation()).collect();
            let r: Vec<i8> = (0..batch * dim).map(|_| rng.activation()).collect();
            let mut out = vec![0i16; batch * dim];
            for kx in kernel_paths() {
                g.bench_function(kx.name(), |b| {
                    b.iter(|| kx.add_s8_to_s16(black_box(&a), black_box(&r), &mut out))
                });
            }
        }
        Op::LayerNorm { dim } => {
            let gamma = vec![1.0f32; dim];
            let beta = vec![0.0f32; dim];
            let (mut m, mut s, mut bias) = (vec![0i32; dim], vec![0i8; dim], vec![0i32; dim]);
            let eps_term = prepare::layer_norm_fold(
                &gamma,
                &beta,
                1e-5,
                1.0 / 64.0,
                1.0 / 32.0,
                &mut m,
                &mut s,
                &mut bias,
            )
            .expect("foldable LayerNorm");
            let p = kernels::LayerNormParams {
                dim,
                multiplier: &m,
                shift: &s,
                bias: &bias,
                eps_term,
                lo: -128,
                hi: 127,
            };
            let input: Vec<i16> =
                (0..batch * dim).map(|_| i16::from(rng.activation()) + i16::from(rng.activation())).collect();
            let mut out = vec![0i8; batch * dim];
            for kx in kernel_paths() {
                g.bench_function(kx.name(), |b| {
                    b.iter(|| kx.layer_norm_s16(black_box(&p), black_box(&input), batch, &mut out))
                });
            }
        }
        Op::Knn { bank, dim, k } => {
            let stored = fixture::random_bank(bank, dim, rng);
            let b_params = stored.params();
            let queries: Vec<i8> = (0..batch * dim).map(|_| rng.activation()).collect();
            let mut out = vec![0u32; batch];
            for kx in kernel_paths() {
                g.bench_function(kx.name(), |b| {
                    b.iter(|| {
                        kx.knn_distance_s8(black_box(&b_params), black_box(&queries), batch, k, &mut out)
                    })
                });
            }
        }
    }
    g.finish();
}

fn configure(g: &mut BenchmarkGroup<'_, ThreadCpu>, quick: bool, macs: u64) {
    g.sample_size(10);
    g.warm_up_time(Duration::from_millis(if quick { 100 } else { 300 }));
    g.measurement_time(Duration::from_millis(if quick { 300 } else { 1500 }));
    if macs > 0 {
        g.throughput(Throughput::Elements(macs));
    }
}

fn main() {
    let quick = std::env::var_os("FORESIGHT_BENCH_QUICK").is_some();
    let mut c = Criterion::default().with_measurement(ThreadCpu).configure_from_args();
    let calls = fixture::tick_calls();
    let mut rng = Lcg::new(0x6b65_726e_656c);
    let mut done: Vec<String> = Vec::new();
    for call in &calls {
        if !done.contains(&call.bench_id()) {
            done.push(call.bench_id());
            bench_call(&mut c, call, quick, &mut rng);
        }
    }
    c.final_summary();
}
