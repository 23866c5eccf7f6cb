//! Every SIMD path equals the scalar reference bit for bit, on random shapes (tails in rows,
//! channels and inputs) and values including the saturation edges. Paths the CPU lacks are
//! skipped (and say so).

#![cfg(target_arch = "x86_64")]

use foresight_core::kernels::*;
use proptest::prelude::*;
use proptest::strategy::ValueTree;

#[derive(Debug)]
struct Layer {
    in_dim: usize,
    out_dim: usize,
    packed: Vec<i8>,
    bias: Vec<i32>,
    sums: Vec<i32>,
    mult: Vec<i32>,
    shift: Vec<i8>,
    lo: i32,
    hi: i32,
}

impl Layer {
    fn params(&self) -> DenseParams<'_> {
        DenseParams {
            in_dim: self.in_dim,
            out_dim: self.out_dim,
            weights: &self.packed,
            bias: &self.bias,
            weight_sums: &self.sums,
            multiplier: &self.mult,
            shift: &self.shift,
            lo: self.lo,
            hi: self.hi,
        }
    }
}

/// Values biased towards the edges: -128, -127, 127, 0 appear often.
fn edgy_i8() -> impl Strategy<Value = i8> {
    prop_oneof![4 => any::<i8>(), 1 => Just(-128i8), 1 => Just(127i8), 1 => Just(-127i8), 1 => Just(0i8)]
}

fn layer() -> impl Strategy<Value = (Layer, usize, Vec<i8>)> {
    layer_in(1..70, 1..90, 1..20)
}

fn layer_in(
    outs: std::ops::Range<usize>,
    ins: std::ops::Range<usize>,
    batches: std::ops::Range<usize>,
) -> impl Strategy<Value = (Layer, usize, Vec<i8>)> {
    (outs, ins, batches, any::<bool>()).prop_flat_map(|(out_dim, in_dim, batch, relu)| {
        (
            proptest::collection::vec(edgy_i8(), out_dim * in_dim),
            proptest::collection::vec(
                prop_oneof![any::<i32>(), -50_000i32..50_000, Just(i32::MAX), Just(i32::MIN)],
                out_dim,
            ),
            proptest::collection::vec((1i32 << 30)..=i32::MAX, out_dim),
            proptest::collection::vec(-30i8..=31, out_dim),
            proptest::collection::vec(edgy_i8(), batch * in_dim),
        )
            .prop_map(move |(w, bias, mult, shift, x)| {
                let mut packed = vec![0; weights_len(out_dim, in_dim)];
                pack_weights(&w, out_dim, in_dim, &mut packed);
                let mut sums = vec![0; out_dim];
                fold_weight_sums(&packed, out_dim, in_dim, &mut sums);
                let lo = if relu { 0 } else { -128 };
                (Layer { in_dim, out_dim, packed, bias, sums, mult, shift, lo, hi: 127 }, batch, x)
            })
    })
}

fn check_dense(l: &Layer, batch: usize, x: &[i8]) -> Result<(), TestCaseError> {
    let p = l.params();
    let mut want = vec![0i8; batch * l.out_dim];
    dense_s8_scalar(&p, x, batch, &mut want);
    let mut want_acc = vec![0i32; batch * l.out_dim];
    dense_s8_acc_scalar(&p, x, batch, &mut want_acc);
    type Path = unsafe fn(&DenseParams<'_>, &[i8], usize, &mut [i8]);
    type AccPath = unsafe fn(&DenseParams<'_>, &[i8], usize, &mut [i32]);
    let paths: [(&str, bool, Path, AccPath); 3] = [
        ("avx2", std::is_x86_feature_detected!("avx2"), dense_s8_avx2, dense_s8_acc_avx2),
        (
            "avxvnni",
            std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("avxvnni"),
            dense_s8_avxvnni,
            dense_s8_acc_avxvnni,
        ),
        (
            "avx512vnni",
            std::is_x86_feature_detected!("avx512vnni")
                && std::is_x86_feature_detected!("avx512bw")
                && std::is_x86_feature_detected!("avx512vl"),
            dense_s8_avx512vnni,
            dense_s8_acc_avx512vnni,
        ),
    ];
    for (name, supported, path, acc_path) in paths {
        if !supported {
            eprintln!("skipping {name}: not supported here");
            continue;
        }
        let mut got = vec![0i8; batch * l.out_dim];
        // SAFETY: the CPU supports the path's features (checked above).
        unsafe { path(&p, x, batch, &mut got) };
        prop_assert_eq!(&got, &want, "{}", name);
        let mut acc = vec![0i32; batch * l.out_dim];
        unsafe { acc_path(&p, x, batch, &mut acc) };
        prop_assert_eq!(&acc, &want_acc, "{} acc", name);
    }
    if let Some(g) = amx() {
        let mut got = vec![0i8; batch * l.out_dim];
        dense_s8_amx(g, &p, x, batch, &mut got);
        prop_assert_eq!(&got, &want, "amx");
        let mut acc = vec![0i32; batch * l.out_dim];
        dense_s8_acc_amx(g, &p, x, batch, &mut acc);
        prop_assert_eq!(&acc, &want_acc, "amx acc");
        let mut got = vec![0i8; batch * l.out_dim];
        Kernels::Amx(g).dense_s8(&p, x, batch, &mut got);
        prop_assert_eq!(&got, &want, "Kernels::Amx");
    }
    let mut got = vec![0i8; batch * l.out_dim];
    dense_s8(&p, x, batch, &mut got);
    prop_assert_eq!(&got, &want, "dispatch");
    Ok(())
}

/// The AMX grant, if this CPU has AMX-INT8 and the kernel grants tile data (asked once; says so
/// when the AMX checks are skipped).
fn amx() -> Option<AmxGrant> {
    static GRANT: std::sync::OnceLock<Option<AmxGrant>> = std::sync::OnceLock::new();
    *GRANT.get_or_init(|| {
        let g = AmxGrant::request();
        if g.is_none() {
            eprintln!(
                "skipping amx: {}",
                if AmxGrant::cpu_supports() { "the kernel refused tile data" } else { "CPU lacks AMX-INT8" }
            );
        }
        g
    })
}

/// Layers and batches that fill AMX tiles: several 64-input chunks, tails in rows (batch not a
/// multiple of 16 or 32), channels (panels odd and partial) and inputs (not a multiple of 4 or 64).
fn amx_layer() -> impl Strategy<Value = (Layer, usize, Vec<i8>)> {
    layer_in(1..80, 1..300, 16..90)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(40))]

    #[test]
    fn dense_paths_are_bit_identical((l, batch, x) in layer()) {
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
        let mut packed = vec![0; weights_len(o, i)];
        pack_weights(&w, o, i, &mut packed);
        let mut sums = vec![0; o];
        fold_weight_sums(&packed, o, i, &mut sums);
        let l = Layer {
            in_dim: i,
            out_dim: o,
            packed,
            bias: (0..o as i32).map(|v| v * 977 - 3000).collect(),
            sums,
            mult: (0..o as i32).map(|v| (1 << 30) + v * 12345).collect(),
            shift: (0..o).map(|v| (v % 8) as i8 - 2).collect(),
            lo: -128,
            hi: 127,
        };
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
        let mut packed = vec![0; weights_len(count, dim)];
        pack_weights(&rows, count, dim, &mut packed);
        let mut sums = vec![0; count];
        fold_weight_sums(&packed, count, dim, &mut sums);
        let bank = KnnBank { count, dim, vectors: &packed, sums: &sums, inv_norm: &inv };
        prop_assert!(bank.is_consistent());
        let batch = queries.len() / dim;
        let mut want = vec![0u32; batch];
        knn_distance_s8_scalar(&bank, &queries, batch, k, &mut want);
        type Path = unsafe fn(&KnnBank<'_>, &[i8], usize, usize, &mut [u32]);
        let paths: [(&str, bool, Path); 3] = [
            ("avx2", std::is_x86_feature_detected!("avx2"), knn_distance_s8_avx2),
            ("avxvnni", std::is_x86_feature_detected!("avxvnni"), knn_distance_s8_avxvnni),
            ("avx512vnni", std::is_x86_feature_detected!("avx512vnni") && std::is_x86_feature_detected!("avx512bw") && std::is_x86_feature_detected!("avx512vl"), knn_distance_s8_avx512vnni),
        ];
        for (name, supported, path) in paths {
            if !supported {
                eprintln!("skipping {name}: not supported here");
                continue;
            }
            let mut got = vec![0u32; batch];
            // SAFETY: the CPU supports the path's features (checked above).
            unsafe { path(&bank, &queries, batch, k, &mut got) };
            prop_assert_eq!(&got, &want, "{}", name);
        }
        if let Some(g) = amx() {
            let mut got = vec![0u32; batch];
            knn_distance_s8_amx(g, &bank, &queries, batch, k, &mut got);
            prop_assert_eq!(&got, &want, "amx");
        }
        let mut got = vec![0u32; batch];
        knn_distance_s8(&bank, &queries, batch, k, &mut got);
        prop_assert_eq!(&got, &want, "dispatch");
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
        if std::is_x86_feature_detected!("avx2") {
            let (mut h, mut cc) = (vec![0i8; hd], c.clone());
            // SAFETY: the CPU supports avx2 (checked above).
            unsafe { lstm_cells_s8_avx2(&gates, &mut h, &mut cc) };
            prop_assert_eq!(&h, &h_want);
            prop_assert_eq!(&cc, &c_want);
        } else {
            eprintln!("skipping avx2: not supported here");
        }
        if avx512bw() {
            let (mut h, mut cc) = (vec![0i8; hd], c.clone());
            // SAFETY: the CPU supports avx512f and avx512bw (checked above).
            unsafe { lstm_cells_s8_avx512(&gates, &mut h, &mut cc) };
            prop_assert_eq!(&h, &h_want);
            prop_assert_eq!(&cc, &c_want);
        }
        let (mut h, mut cc) = (vec![0i8; hd], c.clone());
        lstm_cells_s8(&gates, &mut h, &mut cc);
        prop_assert_eq!(&h, &h_want);
        prop_assert_eq!(&cc, &c_want);
    }
}

/// Every gate value against every cell-state value of a coarse grid, through the vector cell.
#[test]
fn lstm_cell_exhaustive_gates() {
    if !std::is_x86_feature_detected!("avx2") {
        eprintln!("skipping avx2: not supported here");
        return;
    }
    let hd = 256;
    for c0 in (i16::MIN as i32..=i16::MAX as i32).step_by(4099) {
        let c: Vec<i16> = (0..hd).map(|u| (c0 + u as i32 * 7).clamp(-32768, 32767) as i16).collect();
        let gates: Vec<i8> = (0..4 * hd as i32).map(|v| (v * 37 + c0).rem_euclid(256) as u8 as i8).collect();
        let (mut hw, mut cw) = (vec![0i8; hd], c.clone());
        lstm_cells_s8_scalar(&gates, &mut hw, &mut cw);
        let (mut h, mut cc) = (vec![0i8; hd], c.clone());
        // SAFETY: the CPU supports avx2 (checked above).
        unsafe { lstm_cells_s8_avx2(&gates, &mut h, &mut cc) };
        assert_eq!((&h, &cc), (&hw, &cw), "avx2, c0 = {c0}");
        if avx512bw() {
            let (mut h, mut cc) = (vec![0i8; hd], c.clone());
            // SAFETY: the CPU supports avx512f and avx512bw (checked above).
            unsafe { lstm_cells_s8_avx512(&gates, &mut h, &mut cc) };
            assert_eq!((h, cc), (hw, cw), "avx512, c0 = {c0}");
        }
    }
}

fn avx512bw() -> bool {
    std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512bw")
}
