//! [`bank_vector`]: one float demo-bank vector in the stored form of the core's
//! `kernels::KnnBank` (scaled to the full int8 range, with its inverse norm).

/// The stored form of one float bank vector: writes `row` (`v.len()` bytes) as
/// `round(127 v / max_i |v_i|)` and returns `inv_norm = round(2^31 / |row|)`. A zero (or
/// non-finite) vector is stored as zeros with `inv_norm = 0` (cosine 0 to everything). Uses the
/// pure-Rust libm (the same bytes on every host).
pub fn bank_vector(v: &[f32], row: &mut [i8]) -> u32 {
    let max = v.iter().fold(0.0f64, |m, &x| m.max(f64::from(x).abs()));
    if !(max.is_finite() && max > 0.0) {
        row.iter_mut().for_each(|r| *r = 0);
        return 0;
    }
    let mut ss = 0u64;
    for (r, &x) in row.iter_mut().zip(v) {
        let q = libm::round(f64::from(x) * 127.0 / max).clamp(-127.0, 127.0) as i8;
        *r = q;
        ss += (i64::from(q) * i64::from(q)) as u64;
    }
    if ss == 0 {
        return 0;
    }
    libm::round(2147483648.0 / libm::sqrt(ss as f64)) as u32
}
