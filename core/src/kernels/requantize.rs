//! The one rounding rule of the core (DESIGN.md, "Quantization").
//!
//! `y = clamp((acc * m + 2^(r-1)) >> r, lo, hi)` in i64, `r = 31 + shift`: a Q31 multiplier
//! followed by a rounding right shift, rounding half up (towards +inf). Every integer kernel that
//! rescales uses this rule or [`rounding_shift`], which is the same rule with `m = 2^30`.

/// Smallest accepted `shift` (`r = 1`).
pub const SHIFT_MIN: i8 = -30;
/// Largest accepted `shift` (`r = 62`).
pub const SHIFT_MAX: i8 = 31;
/// Smallest multiplier [`quantize_multiplier`] produces (`2^30`).
pub const MULTIPLIER_MIN: i32 = 1 << 30;

/// Rescales an i32 accumulator: `clamp((acc * multiplier + 2^(r-1)) >> r, lo, hi)`, `r = 31 +
/// shift`, computed in i64 (it cannot overflow for any i32 `acc` and `multiplier`).
///
/// The exporter emits `multiplier` in `[2^30, 2^31)` and `shift` in `[-30, 31]`; a `shift` outside
/// that range is clamped into it (so the call is total). Any i32 multiplier is exact, including
/// negative ones (LayerNorm uses a negative multiplier for a negative gamma). A few integer ops;
/// never panics.
#[inline(always)]
pub fn requantize(acc: i32, multiplier: i32, shift: i8, lo: i32, hi: i32) -> i32 {
    let r = (31 + shift.clamp(SHIFT_MIN, SHIFT_MAX) as i32) as u32;
    let prod = acc as i64 * multiplier as i64;
    let y = (prod + (1i64 << (r - 1))) >> r;
    // max/min instead of clamp: clamp panics when lo > hi.
    y.max(lo as i64).min(hi as i64) as i32
}

/// Round-half-up right shift by `n` (`n` in `1..=62`; 0 returns `x`, larger is treated as 62):
/// `(x + 2^(n-1)) >> n`. The rule of [`requantize`] for a power-of-two scale; used for the fixed
/// Q-format steps of the LSTM cell and LayerNorm. Wrapping add: callers keep `|x| < 2^62`.
#[inline(always)]
pub fn rounding_shift(x: i64, n: u32) -> i64 {
    if n == 0 {
        return x;
    }
    let n = n.min(62);
    x.wrapping_add(1i64 << (n - 1)) >> n
}

/// Host side (exporter, test builders): the `(multiplier, shift)` with
/// `multiplier * 2^-(31 + shift) ~= real`, `multiplier` in `[2^30, 2^31)`, `shift` in `[-30, 31]`.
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
    if !(SHIFT_MIN as i32..=SHIFT_MAX as i32).contains(&shift) {
        return None;
    }
    Some((m as i32, shift as i8))
}

/// The real value a `(multiplier, shift)` pair stands for: `multiplier * 2^-(31 + shift)`.
pub fn multiplier_value(multiplier: i32, shift: i8) -> f64 {
    let r = 31 + shift.clamp(SHIFT_MIN, SHIFT_MAX) as i32;
    let mut v = multiplier as f64;
    for _ in 0..r {
        v *= 0.5;
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounds_half_up_and_clamps() {
        // m = 2^30, shift 0 -> divide by 2.
        let m = 1 << 30;
        assert_eq!(requantize(3, m, 0, -128, 127), 2); // 1.5 -> 2
        assert_eq!(requantize(-3, m, 0, -128, 127), -1); // -1.5 -> -1 (half up)
        assert_eq!(requantize(-5, m, 0, -128, 127), -2); // -2.5 -> -2
        assert_eq!(requantize(1000, m, 0, -128, 127), 127);
        assert_eq!(requantize(-1000, m, 0, -128, 127), -128);
        assert_eq!(requantize(-1000, m, 0, 0, 127), 0);
        assert_eq!(requantize(i32::MAX, i32::MAX, SHIFT_MIN, i32::MIN, i32::MAX), i32::MAX);
        assert_eq!(requantize(i32::MIN, i32::MAX, SHIFT_MAX, i32::MIN, i32::MAX), -1);
        // lo > hi does not panic.
        let _ = requantize(5, m, 0, 10, -10);
    }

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
