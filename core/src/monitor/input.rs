//! The trust check and quantization of one observation or action (the first step of a tick).

use crate::format::ArchivedInputQuant;

/// Checks and quantizes `x` with `q` into `out`: `Err(i)` for the first feature that is NaN,
/// infinite or outside `[lo, hi]` (then `out` is partly written, which is scratch, not state).
/// Per element: two comparisons, a subtraction, a multiplication, `floor(v + 0.5)`, no
/// data-dependent branch for trusted inputs.
pub(crate) fn quantize(q: &[ArchivedInputQuant], x: &[f32], out: &mut [i8]) -> Result<(), u16> {
    for (i, ((f, &v), o)) in q.iter().zip(x).zip(out.iter_mut()).enumerate() {
        // `!(lo <= v && v <= hi)` is also true for NaN.
        if !(v.is_finite() && f.lo.to_native() <= v && v <= f.hi.to_native()) {
            return Err(i as u16);
        }
        let scaled = (v - f.centre.to_native()) * f.inv_scale.to_native();
        // floor(scaled + 0.5) clamped to [-127, 127], as truncation plus a correction rather
        // than libm's floorf (which branches on the exponent): the same integer for every input,
        // with the same instructions. Clamping before the floor changes nothing (the bounds are
        // integers). max/min rather than clamp: no assertion, and NaN cannot reach here.
        #[allow(clippy::manual_clamp)]
        let y = (scaled + 0.5).max(-127.0).min(127.0);
        let t = y as i32;
        *o = (t - (y < t as f32) as i32) as i8;
    }
    Ok(())
}
