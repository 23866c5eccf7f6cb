//! The one rounding rule.

use foresight_core::kernels::*;

use crate::common::Rng;

#[test]
fn requantize_equals_exact_rounding() {
    let mut rng = Rng(1);
    for _ in 0..200_000 {
        let acc = rng.next_u64() as i32;
        let m = rng.int(1 << 30, (1 << 31) - 1) as i32;
        let shift = rng.int(-30, 31) as i8;
        let r = 31 + shift as i32;
        // floor(acc * m / 2^r + 1/2), exactly, in i128.
        let num = acc as i128 * m as i128 * 2 + (1i128 << r);
        let want = num.div_euclid(1i128 << (r + 1));
        let want = want.clamp(i32::MIN as i128, i32::MAX as i128) as i32;
        assert_eq!(requantize(acc, m, shift, i32::MIN, i32::MAX), want, "{acc} {m} {shift}");
    }
    // Ties go up, also for negative values.
    let half = 1 << 30; // multiplier 0.5 with shift 0
    for acc in -9..=9 {
        let want = (acc as f64 / 2.0 + 0.5).floor() as i32;
        assert_eq!(requantize(acc, half, 0, -128, 127), want);
    }
    assert_eq!(requantize(1 << 20, i32::MAX, -30, -128, 127), 127);
    assert_eq!(requantize(-(1 << 20), i32::MAX, -30, -128, 127), -128);
    assert_eq!(rounding_shift(-3, 1), -1);
    assert_eq!(rounding_shift(5, 1), 3);
}
