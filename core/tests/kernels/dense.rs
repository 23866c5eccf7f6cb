//! The dense layer on every path, its packed layout and its totality on bad shapes.

use foresight_core::kernels::*;
use foresight_export::prepare::quantize_multiplier;
use foresight_export::quantize::QDense;
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

use crate::common::Rng;

/// A random dense layer, with the row-major weights it was packed from.
pub struct Dense {
    pub row_major: Vec<i8>,
    pub layer: QDense,
}

impl Dense {
    pub fn random(rng: &mut Rng, out_dim: usize, in_dim: usize, relu: bool) -> Self {
        let row_major: Vec<i8> = (0..out_dim * in_dim).map(|_| rng.i8().max(-127)).collect();
        let bias = (0..out_dim).map(|_| rng.int(-20_000, 20_000) as i32).collect();
        // Multipliers around 1 / (127 * sqrt(in)) so outputs use the int8 range and saturate.
        let (mult, shift) = (0..out_dim)
            .map(|_| {
                let real = (0.3 + 2.0 * rng.f64()) / (127.0 * (in_dim as f64).sqrt());
                quantize_multiplier(real).unwrap()
            })
            .unzip();
        let layer = QDense::from_int8(&row_major, in_dim, out_dim, bias, mult, shift, relu);
        Self { row_major, layer }
    }
    pub fn params(&self) -> DenseParams<'_> {
        self.layer.params()
    }
    /// Accumulators from the row-major weights (independent of the packed layout): the exact
    /// product by nalgebra, in i64 (nalgebra multiplies in the element type: widen first).
    fn acc_ref(&self, x: &[i8], batch: usize) -> Vec<i64> {
        let l = &self.layer;
        let w = DMatrix::from_row_iterator(l.out_dim, l.in_dim, self.row_major.iter().map(|&v| i64::from(v)));
        // Column b of the input matrix is batch row b.
        let x = DMatrix::from_iterator(l.in_dim, batch, x.iter().map(|&v| i64::from(v)));
        let bias = DVector::from_iterator(l.out_dim, l.bias.iter().map(|&b| i64::from(b)));
        let acc = w * x;
        acc.column_iter().flat_map(|col| (col + &bias).iter().copied().collect::<Vec<_>>()).collect()
    }
}

#[test]
fn dense_matches_reference() {
    let mut rng = Rng(2);
    for &(out_dim, in_dim, batch) in
        &[(1, 1, 1), (16, 4, 3), (17, 5, 2), (33, 63, 4), (40, 130, 5), (3, 257, 1)]
    {
        for relu in [false, true] {
            let d = Dense::random(&mut rng, out_dim, in_dim, relu);
            let lo = if relu { 0.0 } else { -128.0 };
            assert!(d.params().is_consistent());
            let x: Vec<i8> = (0..batch * in_dim).map(|_| rng.i8()).collect();
            let acc_ref = d.acc_ref(&x, batch);
            for kx in Kernels::available() {
                let mut acc = vec![0; batch * out_dim];
                kx.dense_s8_acc(&d.params(), &x, batch, &mut acc);
                let mut y = vec![0; batch * out_dim];
                kx.dense_s8(&d.params(), &x, batch, &mut y);
                for (k, (&a, &yv)) in acc_ref.iter().zip(&y).enumerate() {
                    assert_eq!(acc[k] as i64, a, "{}", kx.name());
                    let o = k % out_dim;
                    let real = a as f64 * multiplier_value(d.layer.multiplier[o], d.layer.shift[o]);
                    let want = real.clamp(lo, 127.0);
                    // One rounding (half up) of the exact product, then the clamp.
                    let at = format!("{} {out_dim}x{in_dim} {k}: {yv} {want}", kx.name());
                    assert!((yv as f64 - want).abs() <= 0.5 + 1e-9, "{at}");
                }
            }
        }
    }
}

#[test]
fn dense_is_total_on_inconsistent_shapes() {
    let mut rng = Rng(3);
    let d = Dense::random(&mut rng, 20, 9, false);
    let x = vec![1i8; 9 * 3];
    let short = DenseParams { weights: &d.layer.weights[..100], bias: &d.layer.bias[..3], ..d.params() };
    assert!(!short.is_consistent());
    let zero = DenseParams { in_dim: 0, ..d.params() };
    for kx in Kernels::available() {
        let mut y = vec![0i8; 5];
        kx.dense_s8(&d.params(), &x, 3, &mut y); // output too short
        let mut y = vec![0i8; 200];
        kx.dense_s8(&d.params(), &x[..7], 3, &mut y); // input too short
        kx.dense_s8(&short, &x, 3, &mut y);
        kx.dense_s8(&zero, &x, 3, &mut y);
        let mut acc = vec![0i32; 7];
        kx.dense_s8_acc(&short, &x, 3, &mut acc);
    }
    // A wrong weight sum is caught by the loader check.
    let mut bad = d.layer.weight_sums.clone();
    bad[4] += 1;
    assert!(!DenseParams { weight_sums: &bad, ..d.params() }.is_consistent());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Packing is a bijection on the valid region: the accumulators equal the row-major ones for
    /// any shape, and the weight sums are the row sums.
    #[test]
    fn packing_preserves_the_matrix(out_dim in 1usize..40, in_dim in 1usize..40, seed in any::<u64>()) {
        let mut rng = Rng(seed);
        let d = Dense::random(&mut rng, out_dim, in_dim, false);
        for o in 0..out_dim {
            let s: i32 = d.row_major[o * in_dim..(o + 1) * in_dim].iter().map(|&w| w as i32).sum();
            prop_assert_eq!(d.layer.weight_sums[o], s);
        }
        let x: Vec<i8> = (0..2 * in_dim).map(|_| rng.i8()).collect();
        let mut acc = vec![0; 2 * out_dim];
        dense_s8_acc_scalar(&d.params(), &x, 2, &mut acc);
        let want: Vec<i32> = d.acc_ref(&x, 2).into_iter().map(|a| a as i32).collect();
        prop_assert_eq!(acc, want);
    }
}
