//! Element-wise residual sum.

/// `out[i] = a[i] + b[i]` widened to i16 (exact: the residual sum before LayerNorm, both inputs
/// at one scale). Writes `min` of the three lengths; one add per element. Like
/// [`layer_norm_s16`](super::layer_norm_s16), run per path by [`Kernels`](super::Kernels).
#[inline(always)]
pub fn add_s8_to_s16(a: &[i8], b: &[i8], out: &mut [i16]) {
    for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
        *o = x as i16 + y as i16;
    }
}
