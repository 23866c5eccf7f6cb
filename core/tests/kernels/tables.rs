//! The fixed lookup tables.

use foresight_core::kernels::*;

use crate::sigmoid;

#[test]
fn tables_are_monotone_and_accurate() {
    for q in -128i32..=127 {
        let x = q as f64 / 16.0;
        assert!((sigmoid_q15(q as i8) as f64 - (sigmoid(x) * 32768.0).min(32767.0)).abs() <= 0.5);
        assert!((tanh_q15(q as i8) as f64 - (x.tanh() * 32768.0).clamp(-32767.0, 32767.0)).abs() <= 0.5);
        let sp = (1.0 + x.exp()).ln() + 1e-4;
        assert!((softplus_q12(q as i8) as f64 - sp * 4096.0).abs() <= 0.5);
        if q > -128 {
            let p = (q - 1) as i8;
            assert!(sigmoid_q15(q as i8) >= sigmoid_q15(p));
            assert!(tanh_q15(q as i8) >= tanh_q15(p));
            assert!(softplus_q12(q as i8) >= softplus_q12(p));
        }
    }
    // Interpolated tanh: monotone over every Q11 input, within 2e-4 of tanh.
    let mut prev = i16::MIN;
    for c in i16::MIN..=i16::MAX {
        let t = tanh_q11_to_q15(c);
        assert!(t >= prev, "{c}");
        prev = t;
        let want = (c as f64 / 2048.0).tanh();
        assert!((t as f64 / 32768.0 - want).abs() < 2e-4, "{c} {t} {want}");
    }
}

fn normal_cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
}

#[test]
fn gaussian_table_is_the_normal_quantile() {
    let t = &tables::INV_NORMAL_Q12;
    for i in 0..4096 {
        let p = (i as f64 + 0.5) / 4096.0;
        let v = t[i] as f64 / 4096.0;
        // The exact quantile lies within half a Q12 step of the entry.
        assert!(normal_cdf(v - 0.5 / 4096.0) <= p && p <= normal_cdf(v + 0.5 / 4096.0), "{i}");
        assert_eq!(t[i], -t[4095 - i]);
        if i > 0 {
            assert!(t[i] > t[i - 1]);
        }
    }
    let var: f64 = t.iter().map(|&v| (v as f64 / 4096.0).powi(2)).sum::<f64>() / 4096.0;
    assert!((var - 1.0).abs() < 0.01, "{var}");
    assert_eq!(gaussian_q12(0x8000_0000), t[2048]);
    assert_eq!(gaussian_f32(0xFFFF_FFFF), t[4095] as f32 / 4096.0);
}
