//! The monitor's random draws as the float reference monitor uses them.
//!
//! Every random number of a tick is a pure function of `(seed, tick, future, step, purpose,
//! index)` defined by the core (`foresight_core::kernels::{draw, gaussian_f32, uniform_f32}`): the
//! float monitor makes exactly the core's draws. The one float-side rule is [`pick_mode`], the
//! core's mode pick with float softmax weights in place of the int8 exp-table weights.

use foresight_core::kernels;

pub use foresight_core::kernels::{POLICY_MODE, PRIOR_EPS, PRIOR_MODE};

/// Draw `index` of `(tick, future, step, purpose)` under a bundle seed.
pub fn draw(seed: u64, tick: u64, future: u32, step: u32, purpose: u8, index: u32) -> u32 {
    kernels::draw(kernels::seed_key(seed), tick, future, step, purpose, index)
}

/// The `z` standard-normal `eps` values of one imagination step: the core's gaussian table
/// values (`gaussian_q12 / 4096`, exact in f32) of draws `0..z` with purpose `PRIOR_EPS`.
pub fn gaussians(seed: u64, tick: u64, future: u32, step: u32, z: usize) -> Vec<f32> {
    (0..z as u32).map(|i| kernels::gaussian_f32(draw(seed, tick, future, step, PRIOR_EPS, i))).collect()
}

/// Picks a mode from float logits with the core's rule (`kernels::pick_mode`): with the 24-bit
/// uniform `u = (draw >> 8) / 2^24`, the first mode whose cumulative softmax weight exceeds
/// `u * total` (ties to the lower index; the last mode if rounding leaves none).
pub fn pick_mode(logits: &[f32], draw: u32) -> usize {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let w: Vec<f64> = logits.iter().map(|l| f64::from(l - max).exp()).collect();
    let total: f64 = w.iter().sum();
    let target = f64::from(kernels::uniform_f32(draw)) * total;
    let mut cum = 0.0;
    for (i, wi) in w.iter().enumerate() {
        cum += wi;
        if cum > target {
            return i;
        }
    }
    logits.len().saturating_sub(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pick_mode_follows_the_cumulative_weights() {
        let logits = [0.0f32, 0.0, 0.0, 0.0];
        // u = 0.3 of the total falls in mode 1 of four equal modes.
        let d = ((0.3f64 * 16_777_216.0) as u32) << 8;
        assert_eq!(pick_mode(&logits, d), 1);
        assert_eq!(pick_mode(&logits, 0), 0);
        assert_eq!(pick_mode(&logits, u32::MAX), 3);
        assert_eq!(pick_mode(&[10.0, -10.0], u32::MAX / 2), 0);
    }
}
