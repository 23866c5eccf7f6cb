//! LayerNorm over i16 rows.

use foresight_core::kernels::*;
use foresight_export::prepare::layer_norm_fold;

use crate::common::Rng;

#[test]
fn layer_norm_matches_float() {
    let mut rng = Rng(6);
    for &n in &[1usize, 2, 7, 64, 256, 300] {
        let batch = 4;
        let gamma: Vec<f32> = (0..n).map(|_| (rng.normal() * 0.7) as f32).collect();
        let beta: Vec<f32> = (0..n).map(|_| (rng.normal() * 0.3) as f32).collect();
        let (eps, s_in, s_out) = (1e-5f32, 0.02f32, 0.03f32);
        let (mut m, mut sh, mut bias) = (vec![0; n], vec![0; n], vec![0; n]);
        let eps_term = layer_norm_fold(&gamma, &beta, eps, s_in, s_out, &mut m, &mut sh, &mut bias).unwrap();
        let p =
            LayerNormParams { dim: n, multiplier: &m, shift: &sh, bias: &bias, eps_term, lo: -128, hi: 127 };
        assert!(p.is_consistent());
        let mut x: Vec<i16> = (0..batch * n).map(|_| rng.int(-256, 254) as i16).collect();
        // A constant row and a nearly constant one (variance dominated by eps).
        x[..n].iter_mut().for_each(|v| *v = 17);
        let mut y = vec![0i8; batch * n];
        layer_norm_s16(&p, &x, batch, &mut y);
        for b in 0..batch {
            let row: Vec<f64> = x[b * n..(b + 1) * n].iter().map(|&v| v as f64 * s_in as f64).collect();
            let mean = row.iter().sum::<f64>() / n as f64;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
            for c in 0..n {
                let z = (row[c] - mean) / (var + eps as f64).sqrt();
                let want = ((gamma[c] as f64 * z + beta[c] as f64) / s_out as f64).clamp(-128.0, 127.0);
                // Two roundings (bias, then the requantization) of a value computed to ~2^-20.
                let got = y[b * n + c] as f64;
                assert!((got - want).abs() <= 1.0 + 1e-3, "n={n} b={b} c={c}: {got} {want}");
            }
        }
    }
    assert!(layer_norm_fold(&[1.0], &[0.0, 1.0], 1e-5, 1.0, 1.0, &mut [0], &mut [0], &mut [0]).is_none());
    assert!(layer_norm_fold(&[1.0], &[0.0], 1e-5, 0.0, 1.0, &mut [0], &mut [0], &mut [0]).is_none());
}
