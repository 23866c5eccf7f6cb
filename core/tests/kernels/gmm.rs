//! The Gaussian-mixture heads: the mode pick, the prior's `z` and the policy's mode action.

use foresight_core::kernels::*;
use foresight_export::prepare::{mode_weight_table, quantize_multiplier};

use crate::common::Rng;

#[test]
fn pick_mode_follows_the_softmax() {
    let mut rng = Rng(7);
    for trial in 0..200 {
        let m = 1 + trial % 10;
        let scale = 0.01 + 0.2 * rng.f64();
        let table = mode_weight_table(scale);
        let logits: Vec<i8> = (0..m).map(|_| rng.i8()).collect();
        let max = *logits.iter().max().unwrap() as f64;
        let w: Vec<f64> = logits.iter().map(|&l| ((l as f64 - max) * scale).exp()).collect();
        let total: f64 = w.iter().sum();
        let mut cdf = vec![0.0];
        for v in &w {
            cdf.push(cdf.last().unwrap() + v / total);
        }
        for k in 0..512u32 {
            let draw = rng.next_u64() as u32;
            let u = uniform_f32(draw) as f64;
            let j = pick_mode(&logits, &table, draw);
            // The pick's interval contains u, up to the table's 2^-24 rounding per mode.
            let tol = 1e-6;
            assert!(cdf[j] - tol <= u && u < cdf[j + 1] + tol, "{trial} {k}: {j} {u} {cdf:?}");
        }
    }
    assert_eq!(pick_mode(&[], &mode_weight_table(0.1), 123), 0);
    // A dominant mode is always picked; a mode at weight 0 never.
    assert_eq!(pick_mode(&[-128, 127], &mode_weight_table(1.0), u32::MAX), 1);
    assert_eq!(pick_mode(&[127, -128], &mode_weight_table(1.0), u32::MAX), 0);
}

#[test]
fn sample_z_matches_float() {
    let mut rng = Rng(8);
    let s_z = 1.0 / 32.0;
    let (m, sh) = quantize_multiplier(STD_EPS_SCALE / s_z).unwrap();
    let n = 4096;
    let means: Vec<i8> = (0..n).map(|_| rng.i8()).collect();
    let raw: Vec<i8> = (0..n).map(|_| rng.i8()).collect();
    let d: Vec<u32> = (0..n).map(|_| rng.next_u64() as u32).collect();
    let mut z = vec![0i8; n];
    sample_z_s8(&means, &raw, &d, m, sh, &mut z);
    for k in 0..n {
        let std = (1.0 + (raw[k] as f64 / 16.0).exp()).ln() + 1e-4;
        let want = (means[k] as f64 * s_z + std * gaussian_f32(d[k]) as f64) / s_z;
        // The Q12 softplus table (0.5/4096 * |eps| <= 5e-4, i.e. 0.016 in z units) and one
        // rounding, then the int8 clamp.
        assert!((z[k] as f64 - want.clamp(-128.0, 127.0)).abs() <= 0.52, "{k}");
    }
}

#[test]
fn mode_action_matches_float() {
    let s_mean = 1.0 / 40.0;
    let s_act: Vec<f64> = vec![1.0 / 127.0, 0.9 / 127.0, 1.1 / 127.0];
    let (qm, qs) = quantize_multiplier(s_mean * 2048.0).unwrap();
    let (mult, shift): (Vec<i32>, Vec<i8>) =
        s_act.iter().map(|s| quantize_multiplier(Q15_SCALE / s).unwrap()).unzip();
    let p = ModeActionParams { q11_multiplier: qm, q11_shift: qs, multiplier: &mult, shift: &shift };
    for q in -128i32..=127 {
        let means = [q as i8; 3];
        let mut a = [0i8; 3];
        mode_action_s8(&p, &means, &mut a);
        for d in 0..3 {
            let want = ((q as f64 * s_mean).tanh() / s_act[d]).clamp(-127.0, 127.0);
            // Q11 rounding and the interpolated table (< 5e-4), times 1/s_act, plus the rounding.
            assert!((a[d] as f64 - want).abs() <= 0.5 + 5e-4 / s_act[d], "{q} {d}: {} {want}", a[d]);
        }
    }
}
