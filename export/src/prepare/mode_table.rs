//! [`mode_weight_table`]: the table the core's `kernels::pick_mode` weighs int8 logits with.

/// The mode-weight table of a logit scale: `table[d] = round(2^24 exp(-d * logit_scale))`, so
/// `table[0] = 2^24`. Uses the pure-Rust libm (the same table on every host). A non-finite or
/// non-positive scale gives the all-equal table.
pub fn mode_weight_table(logit_scale: f64) -> [u32; 256] {
    let mut t = [1u32 << 24; 256];
    if logit_scale.is_finite() && logit_scale > 0.0 {
        for (d, v) in t.iter_mut().enumerate() {
            *v = libm::round(16_777_216.0 * libm::exp(-(d as f64) * logit_scale)) as u32;
        }
    }
    t
}
