//! [`layer_norm_fold`]: float LayerNorm parameters as the integer ones of the core's
//! `kernels::layer_norm_s16` (whose docs derive the fold).

use foresight_core::kernels::NORMALIZED_SHIFT;

use super::quantize_multiplier;

/// Folds float LayerNorm parameters into integer ones. Writes `multiplier`, `shift`, `bias`
/// (each `gamma.len()`) and returns `eps_term`; `None` if a slice length differs, a scale is not
/// positive and finite, or `eps` is negative. A `|gamma|` too small to represent becomes
/// multiplier 0 (its contribution would be below `2^-8` output units). Uses the pure-Rust libm
/// (the same values on every host).
// Called once per LayerNorm: plain slices keep it usable without owned types.
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_fold(
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    in_scale: f32,
    out_scale: f32,
    multiplier: &mut [i32],
    shift: &mut [i8],
    bias: &mut [i32],
) -> Option<u64> {
    let n = gamma.len();
    let ok_scale = |s: f32| s.is_finite() && s > 0.0;
    if beta.len() != n || multiplier.len() != n || shift.len() != n || bias.len() != n || n == 0 {
        return None;
    }
    if !(ok_scale(in_scale) && ok_scale(out_scale) && eps.is_finite() && eps >= 0.0) {
        return None;
    }
    let nf = n as f64;
    let unit = libm::sqrt(nf) / (f64::from(out_scale) * (1u64 << NORMALIZED_SHIFT) as f64);
    for ((((g, b), m), s), o) in
        gamma.iter().zip(beta).zip(multiplier.iter_mut()).zip(shift.iter_mut()).zip(bias.iter_mut())
    {
        let real = f64::from(*g) * unit;
        let (mm, ss) = quantize_multiplier(real.abs()).unwrap_or((0, 0));
        *m = if real < 0.0 { -mm } else { mm };
        *s = ss;
        *o = libm::round(f64::from(*b) / f64::from(out_scale)).clamp(f64::from(i32::MIN), f64::from(i32::MAX))
            as i32;
    }
    let is = f64::from(in_scale);
    let e = libm::round(nf * nf * nf * f64::from(eps) / (is * is));
    Some(if e >= u64::MAX as f64 { u64::MAX } else { e as u64 })
}
