//! The one rounding rule of the core (DESIGN.md, "Quantization").
//!
//! `y = clamp((acc * m + 2^(r-1)) >> r, lo, hi)` in i64, `r = 31 + shift`: a Q31 multiplier
//! followed by a rounding right shift, rounding half up (towards +inf). Every integer kernel that
//! rescales uses this rule or [`rounding_shift`], which is the same rule with `m = 2^30`.

/// Smallest accepted `shift` (`r = 1`).
pub const SHIFT_MIN: i8 = -30;
/// Largest accepted `shift` (`r = 62`).
pub const SHIFT_MAX: i8 = 31;
/// Smallest multiplier the exporter produces (`2^30`; its `prepare::quantize_multiplier`).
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
}
