//! [`quantize_multiplier`]: a positive real scale as the `(multiplier, shift)` pair of the core's
//! rounding rule (`kernels::requantize`).

use foresight_core::kernels::{SHIFT_MAX, SHIFT_MIN};

/// The `(multiplier, shift)` with `multiplier * 2^-(31 + shift) ~= real`, `multiplier` in
/// `[2^30, 2^31)`, `shift` in `[-30, 31]`.
///
/// Representable: `real` finite and in about `[2^-32, 2^30)`. Returns `None` otherwise (zero,
/// negative, NaN, too small or too large): the caller decides what such a channel means. The
/// relative error of the representation is at most `2^-31`. Pure (only exact f64 scaling and
/// one rounding), so it gives the same answer on every target.
pub fn quantize_multiplier(real: f64) -> Option<(i32, i8)> {
    if !(real.is_finite() && real > 0.0) {
        return None;
    }
    // real = frac * 2^e with frac in [0.5, 1); every step is an exact power-of-two scaling.
    let mut frac = real;
    let mut e: i32 = 0;
    while frac >= 1.0 {
        frac *= 0.5;
        e += 1;
        if e > 64 {
            return None;
        }
    }
    while frac < 0.5 {
        frac *= 2.0;
        e -= 1;
        if e < -64 {
            return None;
        }
    }
    // frac * 2^31 is in [2^30, 2^31); round half up (positive, so truncation of +0.5 is floor).
    let mut m = (frac * 2147483648.0 + 0.5) as i64;
    if m == 1i64 << 31 {
        m = 1i64 << 30;
        e += 1;
    }
    let shift = -e;
    if !(i32::from(SHIFT_MIN)..=i32::from(SHIFT_MAX)).contains(&shift) {
        return None;
    }
    Some((m as i32, shift as i8))
}

#[cfg(test)]
mod tests {
    use super::*;
    use foresight_core::kernels::{MULTIPLIER_MIN, multiplier_value};

    #[test]
    fn quantize_multiplier_roundtrips() {
        for &real in &[1.0, 0.5, 0.75, 1e-3, 3.3e-9, 123.456, 0.999999999, 2.5e8] {
            let (m, s) = quantize_multiplier(real).unwrap();
            assert!((MULTIPLIER_MIN..=i32::MAX).contains(&m));
            let back = multiplier_value(m, s);
            assert!(((back - real) / real).abs() <= 1.0 / 2147483648.0, "{real} {back}");
        }
        assert_eq!(quantize_multiplier(0.0), None);
        assert_eq!(quantize_multiplier(-1.0), None);
        assert_eq!(quantize_multiplier(f64::NAN), None);
        assert_eq!(quantize_multiplier(f64::INFINITY), None);
        assert_eq!(quantize_multiplier(1e-12), None);
        assert_eq!(quantize_multiplier(2.0e9), None);
    }
}
