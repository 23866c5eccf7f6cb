//! Gaussian-mixture heads: picking a mode from int8 logits, sampling the prior's `z`, and the
//! policy's mode action `tanh(mean)`.
//!
//! Mode pick: `w_j = table[max_l - l_j]` with `table[d] = round(2^24 exp(-d s_logit))`
//! (computed at export for the head's logit scale and stored: the exporter's
//! `prepare::mode_weight_table`); with
//! `u = draw >> 8` (24 bits, [`uniform_f32`](super::uniform_f32) is the same number as a float)
//! the mode is the first `j` with `cum_j > floor(u * total / 2^24)`.

use super::requantize::requantize;
use super::tables::{gaussian_q12, softplus_q12, tanh_q11_to_q15};

/// Scale of `softplus_q12(std_raw) * gaussian_q12(draw)`, the product [`sample_z_s8`]
/// requantizes: `2^-24`. The exporter's `z` multiplier is `2^-24 / latent_scale`.
pub const STD_EPS_SCALE: f64 = 1.0 / 16_777_216.0;
/// Scale of the value [`mode_action_s8`] feeds to `tanh`: Q11 (`2^-11`). The exporter's
/// `q11` multiplier is `mean_scale * 2^11`.
pub const TANH_INPUT_SCALE: f64 = 1.0 / 2048.0;

/// Picks a mixture mode from int8 logits with a 32-bit draw (ties of the cumulative sum go to
/// the lower index; an empty `logits` gives 0). Cost: two full passes over `logits` whatever the
/// draw (the mode is the count of cumulative sums at or below the target, not an early exit), so
/// the instruction count does not depend on the data.
pub fn pick_mode(logits: &[i8], table: &[u32; 256], draw: u32) -> usize {
    let max = logits.iter().copied().max().unwrap_or(0) as i32;
    let w = |l: i8| table.get((max - l as i32) as usize).copied().unwrap_or(0) as u64;
    let total: u64 = logits.iter().map(|&l| w(l)).sum();
    let target = ((draw >> 8) as u64 * total) >> 24;
    let mut cum = 0u64;
    let mut below = 0usize;
    for &l in logits {
        cum += w(l);
        below += (cum <= target) as usize;
    }
    below.min(logits.len().saturating_sub(1))
}

/// Samples the prior's `z` for one future from its picked mode:
/// `z_i = clamp(mean_i + requantize(softplus_q12(std_raw_i) * gaussian_q12(draw_i), m, shift))`.
///
/// `means` are int8 at the latent scale, `std_raw` int8 at [`STD_RAW_SCALE`](super::STD_RAW_SCALE), `draws` one per
/// component (purpose `PRIOR_EPS`, index = component), `(multiplier, shift)` stand for
/// `STD_EPS_SCALE / latent_scale`. Writes `min` of the lengths. A multiply and a requantization
/// per component.
pub fn sample_z_s8(means: &[i8], std_raw: &[i8], draws: &[u32], multiplier: i32, shift: i8, z: &mut [i8]) {
    for (((o, &m), &s), &d) in z.iter_mut().zip(means).zip(std_raw).zip(draws) {
        let noise = softplus_q12(s) as i32 * gaussian_q12(d) as i32;
        let v = requantize(noise, multiplier, shift, -256, 256) + m as i32;
        *o = v.clamp(-128, 127) as i8;
    }
}

/// Parameters of the policy's mode action.
#[derive(Clone, Copy, Debug)]
pub struct ModeActionParams<'a> {
    /// `mean_scale * 2^11` as a multiplier (the head's means to Q11).
    pub q11_multiplier: i32,
    /// Its shift.
    pub q11_shift: i8,
    /// Per action dimension: `2^-15 / action_scale_d` (Q15 tanh to the action's int8).
    pub multiplier: &'a [i32],
    /// Per action dimension shift.
    pub shift: &'a [i8],
}

/// The action of a picked policy mode: `a_d = requantize(tanh(mean_d), m_d, shift_d)` with
/// `tanh` the interpolated Q11 table (`means` int8 at the head's mean scale, one mode's `A`
/// values). Writes `min` of the lengths; output clamp `[-127, 127]`.
pub fn mode_action_s8(p: &ModeActionParams<'_>, means: &[i8], action: &mut [i8]) {
    for (((a, &m), &mul), &sh) in action.iter_mut().zip(means).zip(p.multiplier).zip(p.shift) {
        let x = requantize(m as i32, p.q11_multiplier, p.q11_shift, i16::MIN as i32, i16::MAX as i32);
        *a = requantize(tanh_q11_to_q15(x as i16) as i32, mul, sh, -127, 127) as i8;
    }
}
