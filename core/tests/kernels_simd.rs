//! Every SIMD path equals the scalar reference bit for bit, on random shapes (tails in rows,
//! channels and inputs) and values including the saturation edges. The path is chosen at run
//! time, so this one binary compares every path this CPU runs ([`paths`]); the ones it lacks are
//! skipped (and say so).

mod common;

use foresight_core::kernels::*;
use foresight_export::prepare::{bank_vector, layer_norm_fold};
use foresight_export::quantize::QDense;
use proptest::prelude::*;
use proptest::strategy::ValueTree;

/// Values biased towards the edges: -128, -127, 127, 0 appear often.
fn edgy_i8() -> impl Strategy<Value = i8> {
    prop_oneof![4 => any::<i8>(), 1 => Just(-128i8), 1 => Just(127i8), 1 => Just(-127i8), 1 => Just(0i8)]
}

fn layer() -> impl Strategy<Value = (QDense, usize, Vec<i8>)> {
    layer_in(1..70, 1..90, 1..20)
}

fn layer_in(
    outs: std::ops::Range<usize>,
    ins: std::ops::Range<usize>,
    batches: std::ops::Range<usize>,
) -> impl Strategy<Value = (QDense, usize, Vec<i8>)> {
    layer_with(outs, ins, batches, (1i32 << 30)..=i32::MAX, -30i8..=31)
}

/// A layer whose multipliers and shifts come from `mults` and `shifts`.
fn layer_with<M, S>(
    outs: std::ops::Range<usize>,
    ins: std::ops::Range<usize>,
    batches: std::ops::Range<usize>,
    mults: M,
    shifts: S,
) -> impl Strategy<Value = (QDense, usize, Vec<i8>)>
where
    M: Strategy<Value = i32> + Clone,
    S: Strategy<Value = i8> + Clone,
{
    (outs, ins, batches, any::<bool>()).prop_flat_map(move |(out_dim, in_dim, batch, relu)| {
        (
            proptest::collection::vec(edgy_i8(), out_dim * in_dim),
            proptest::collection::vec(
                prop_oneof![any::<i32>(), -50_000i32..50_000, Just(i32::MAX), Just(i32::MIN)],
                out_dim,
            ),
            proptest::collection::vec(mults.clone(), out_dim),
            proptest::collection::vec(shifts.clone(), out_dim),
            proptest::collection::vec(edgy_i8(), batch * in_dim),
        )
            .prop_map(move |(w, bias, mult, shift, x)| {
                (QDense::from_int8(&w, in_dim, out_dim, bias, mult, shift, relu), batch, x)
            })
    })
}

/// Shifts of at least 0, where the 256-bit paths clamp on 32-bit lanes, with any i32 multiplier
/// (negative ones, and `i32::MIN`, which at shift 0 sends a panel back to the 64-bit clamp) and
/// extreme biases, so the accumulators reach both ends of the i32 range.
fn narrow_layer() -> impl Strategy<Value = (QDense, usize, Vec<i8>)> {
    let mults = prop_oneof![any::<i32>(), Just(i32::MIN), Just(i32::MAX), Just(-(1i32 << 30))];
    let shifts = prop_oneof![0i8..=31, Just(0i8), Just(1i8), Just(31i8)];
    layer_with(1..40, 1..40, 1..14, mults, shifts)
}

fn check_dense(l: &QDense, batch: usize, x: &[i8]) -> Result<(), TestCaseError> {
    let p = l.params();
    let mut want = vec![0i8; batch * l.out_dim];
    dense_s8_scalar(&p, x, batch, &mut want);
    let mut want_acc = vec![0i32; batch * l.out_dim];
    dense_s8_acc_scalar(&p, x, batch, &mut want_acc);
    for kx in paths() {
        let mut got = vec![0i8; batch * l.out_dim];
        kx.dense_s8(&p, x, batch, &mut got);
        prop_assert_eq!(&got, &want, "{}", kx.name());
        let mut acc = vec![0i32; batch * l.out_dim];
        kx.dense_s8_acc(&p, x, batch, &mut acc);
        prop_assert_eq!(&acc, &want_acc, "{} acc", kx.name());
    }
    Ok(())
}

/// Every path this CPU runs (AMX where the kernel grants tile data), each compared with the
/// scalar reference. Says once which paths are skipped.
fn paths() -> Vec<Kernels> {
    static PATHS: std::sync::OnceLock<Vec<Kernels>> = std::sync::OnceLock::new();
    PATHS
        .get_or_init(|| {
            let mut v: Vec<Kernels> = Kernels::available().collect();
            v.extend(amx().map(Kernels::Amx));
            let names: Vec<&str> = v.iter().map(|k| k.name()).collect();
            let skipped: Vec<&str> = ["scalar", "avx2", "avx-vnni-256", "avx512-vnni", "amx"]
                .into_iter()
                .filter(|n| !names.contains(n))
                .collect();
            eprintln!("comparing paths {names:?}; skipping {skipped:?} (not supported here)");
            v
        })
        .clone()
}

/// The AMX grant, if this CPU has AMX-INT8 and the kernel grants tile data (asked once; says so
/// when the AMX checks are skipped).
fn amx() -> Option<AmxGrant> {
    let g = AmxGrant::request();
    if g.is_none() {
        eprintln!(
            "skipping amx: {}",
            if AmxGrant::cpu_supports() { "the kernel refused tile data" } else { "CPU lacks AMX-INT8" }
        );
    }
    g
}

/// Layers and batches that fill AMX tiles: several 64-input chunks, tails in rows (batch not a
/// multiple of 16 or 32), channels (panels odd and partial) and inputs (not a multiple of 4 or 64).
fn amx_layer() -> impl Strategy<Value = (QDense, usize, Vec<i8>)> {
    layer_in(1..80, 1..300, 16..90)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(40))]

    #[test]
    fn dense_paths_are_bit_identical((l, batch, x) in layer()) {
        check_dense(&l, batch, &x)?;
    }

    #[test]
    fn dense_paths_are_bit_identical_at_narrow_shifts((l, batch, x) in narrow_layer()) {
        check_dense(&l, batch, &x)?;
    }

    #[test]
    fn dense_paths_are_bit_identical_at_tile_batches((l, batch, x) in amx_layer()) {
        check_dense(&l, batch, &x)?;
    }
}

/// A large batch crosses the row-chunk boundary of the SIMD paths.
#[test]
fn dense_paths_large_batch() {
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let strat = (1usize..40, 1usize..40).prop_flat_map(|(o, i)| {
        (
            Just(o),
            Just(i),
            proptest::collection::vec(edgy_i8(), o * i),
            proptest::collection::vec(edgy_i8(), 203 * i),
        )
    });
    for _ in 0..3 {
        let (o, i, w, x) = strat.new_tree(&mut runner).unwrap().current();
        let l = QDense::from_int8(
            &w,
            i,
            o,
            (0..o as i32).map(|v| v * 977 - 3000).collect(),
            (0..o as i32).map(|v| (1 << 30) + v * 12345).collect(),
            (0..o).map(|v| (v % 8) as i8 - 2).collect(),
            false,
        );
        check_dense(&l, 203, &x).unwrap();
    }
}

fn knn_case() -> impl Strategy<Value = (usize, usize, usize, Vec<f32>, Vec<i8>)> {
    (1usize..200, 1usize..70, 1usize..70, 1usize..=16).prop_flat_map(|(count, dim, batch, k)| {
        (
            Just(count),
            Just(dim),
            Just(k),
            proptest::collection::vec(-1.0f32..1.0, count * dim),
            proptest::collection::vec(edgy_i8(), batch * dim),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]

    #[test]
    fn knn_paths_are_bit_identical((count, dim, k, v, queries) in knn_case()) {
        let mut rows = vec![0i8; count * dim];
        let inv: Vec<u32> = v.chunks(dim).zip(rows.chunks_mut(dim)).map(|(v, r)| bank_vector(v, r)).collect();
        let (packed, sums) = foresight_export::prepare::pack_with_sums(&rows, count, dim);
        let bank = KnnBank { count, dim, vectors: &packed, sums: &sums, inv_norm: &inv };
        prop_assert!(bank.is_consistent());
        let batch = queries.len() / dim;
        let mut want = vec![0u32; batch];
        knn_distance_s8_scalar(&bank, &queries, batch, k, &mut want);
        for kx in paths() {
            let mut got = vec![0u32; batch];
            kx.knn_distance_s8(&bank, &queries, batch, k, &mut got);
            prop_assert_eq!(&got, &want, "{}", kx.name());
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// The vector LSTM cell equals the scalar one on any gates and any cell state (including
    /// the i16 extremes, where the cell saturates).
    #[test]
    fn lstm_cell_paths_are_bit_identical(
        (gates, c) in (1usize..70).prop_flat_map(|hd| (
            proptest::collection::vec(any::<i8>(), 4 * hd),
            proptest::collection::vec(prop_oneof![any::<i16>(), Just(i16::MIN), Just(i16::MAX)], hd),
        ))
    ) {
        let hd = c.len();
        let (mut h_want, mut c_want) = (vec![0i8; hd], c.clone());
        lstm_cells_s8_scalar(&gates, &mut h_want, &mut c_want);
        for kx in paths() {
            let (mut h, mut cc) = (vec![0i8; hd], c.clone());
            kx.lstm_cells_s8(&gates, &mut h, &mut cc);
            prop_assert_eq!(&h, &h_want, "{}", kx.name());
            prop_assert_eq!(&cc, &c_want, "{}", kx.name());
        }
    }
}

/// Every gate value against every cell-state value of a coarse grid, through every cell path.
#[test]
fn lstm_cell_exhaustive_gates() {
    let hd = 256;
    for c0 in (i16::MIN as i32..=i16::MAX as i32).step_by(4099) {
        let c: Vec<i16> = (0..hd).map(|u| (c0 + u as i32 * 7).clamp(-32768, 32767) as i16).collect();
        let gates: Vec<i8> = (0..4 * hd as i32).map(|v| (v * 37 + c0).rem_euclid(256) as u8 as i8).collect();
        let (mut hw, mut cw) = (vec![0i8; hd], c.clone());
        lstm_cells_s8_scalar(&gates, &mut hw, &mut cw);
        for kx in paths() {
            let (mut h, mut cc) = (vec![0i8; hd], c.clone());
            kx.lstm_cells_s8(&gates, &mut h, &mut cc);
            assert_eq!((&h, &cc), (&hw, &cw), "{}, c0 = {c0}", kx.name());
        }
    }
}

/// The one case at shift 0 whose shifted value leaves the i32 range: `i32::MIN x i32::MIN`
/// (`2^62 >> 31 = 2^31`) must clamp to the top, not wrap to the bottom, on every path.
#[test]
fn dense_paths_at_the_product_edge() {
    let (o, i) = (16, 4);
    let l = QDense::from_int8(
        &vec![0i8; o * i],
        i,
        o,
        vec![i32::MIN; o],
        (0..o).map(|c| if c == 3 { i32::MIN } else { i32::MAX - c as i32 }).collect(),
        vec![0; o],
        false,
    );
    let x = vec![1i8; 2 * i];
    check_dense(&l, 2, &x).unwrap();
    let mut y = vec![0i8; 2 * o];
    dense_s8_scalar(&l.params(), &x, 2, &mut y);
    assert_eq!((y[3], y[0]), (127, -128), "i32::MIN^2 clamps to 127; MIN x MAX to -128");
}

/// A LayerNorm's parameters and `batch` input rows of `n`.
#[derive(Debug, Clone)]
struct LayerNormCase {
    n: usize,
    batch: usize,
    m: Vec<i32>,
    sh: Vec<i8>,
    b: Vec<i32>,
    eps_term: u64,
    lo: i32,
    hi: i32,
    x: Vec<i16>,
}

/// A LayerNorm's per-channel parameters and input rows: residual sums or any i16 (garbage the
/// kernel must still agree on), any multiplier, shifts and biases inside the 256-bit paths'
/// fast range or anywhere (the portable fallback), any clamp.
fn layer_norm_case() -> impl Strategy<Value = LayerNormCase> {
    let flags = (any::<bool>(), any::<bool>(), any::<bool>());
    (1usize..300, 1usize..20, flags).prop_flat_map(|(n, batch, (narrow_shifts, small_biases, residual))| {
        let shifts = if narrow_shifts { (1i8..=31).boxed() } else { (-30i8..=31).boxed() };
        let biases = if small_biases {
            (-(1i32 << 28)..=(1 << 28)).boxed()
        } else {
            prop_oneof![any::<i32>(), Just(i32::MAX), Just(i32::MIN)].boxed()
        };
        let xs = if residual { (-256i16..=254).boxed() } else { any::<i16>().boxed() };
        (
            Just(n),
            Just(batch),
            proptest::collection::vec(prop_oneof![any::<i32>(), Just(i32::MIN), Just(i32::MAX)], n),
            proptest::collection::vec(shifts, n),
            proptest::collection::vec(biases, n),
            prop_oneof![Just(0u64), 0u64..1 << 20, any::<u64>()],
            prop_oneof![Just((-128, 127)), Just((0, 127)), (-128i32..=127, -128i32..=127)],
            proptest::collection::vec(xs, n * batch),
        )
            .prop_map(|(n, batch, m, sh, b, eps_term, (lo, hi), x)| LayerNormCase {
                n,
                batch,
                m,
                sh,
                b,
                eps_term,
                lo,
                hi,
                x,
            })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn layer_norm_paths_are_bit_identical(c in layer_norm_case()) {
        let LayerNormCase { n, batch, ref m, ref sh, ref b, eps_term, lo, hi, ref x } = c;
        let p = LayerNormParams { dim: n, multiplier: m, shift: sh, bias: b, eps_term, lo, hi };
        let mut want = vec![0i8; n * batch];
        layer_norm_s16(&p, x, batch, &mut want);
        for kx in paths() {
            let mut got = vec![0i8; n * batch];
            kx.layer_norm_s16(&p, x, batch, &mut got);
            prop_assert_eq!(&got, &want, "{}", kx.name());
        }
    }
}

/// Folded from float parameters as the exporter folds them, on residual sums: the outputs use
/// the int8 range, so an off-by-one anywhere in the normalisation shows.
fn folded_layer_norm() -> impl Strategy<Value = (Vec<i32>, Vec<i8>, Vec<i32>, u64, usize, Vec<i16>)> {
    (8usize..300, 1usize..12).prop_flat_map(|(n, batch)| {
        (
            proptest::collection::vec(-2.0f32..2.0, n),
            proptest::collection::vec(-1.0f32..1.0, n),
            0.005f32..0.05,
            0.01f32..0.05,
            Just(batch),
            proptest::collection::vec(-256i16..=254, n * batch),
        )
            .prop_map(move |(gamma, beta, s_in, s_out, batch, x)| {
                let (mut m, mut sh, mut b) = (vec![0; n], vec![0; n], vec![0; n]);
                let eps = layer_norm_fold(&gamma, &beta, 1e-5, s_in, s_out, &mut m, &mut sh, &mut b)
                    .expect("foldable");
                (m, sh, b, eps, batch, x)
            })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(100))]

    #[test]
    fn layer_norm_paths_agree_on_folded_parameters((m, sh, b, eps_term, batch, x) in folded_layer_norm()) {
        let n = m.len();
        let p = LayerNormParams { dim: n, multiplier: &m, shift: &sh, bias: &b, eps_term, lo: -128, hi: 127 };
        let mut want = vec![0i8; n * batch];
        layer_norm_s16(&p, &x, batch, &mut want);
        prop_assert!(want.iter().any(|&v| v != 0 && v.unsigned_abs() < 127), "outputs inside the range");
        for kx in paths() {
            let mut got = vec![0i8; n * batch];
            kx.layer_norm_s16(&p, &x, batch, &mut got);
            prop_assert_eq!(&got, &want, "{}", kx.name());
        }
    }
}
