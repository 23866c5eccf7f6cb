//! Argmax over int8 logits and the element-wise residual sum.

use foresight_core::kernels::*;

#[test]
fn argmax_and_residual_sum() {
    assert_eq!(argmax_s8(&[]), 0);
    assert_eq!(argmax_s8(&[-128, -128]), 0);
    assert_eq!(argmax_s8(&[1, 5, 5, 2]), 1);
    assert_eq!(argmax_s8(&[-3, -1, -2]), 1);
    let mut out = [0i16; 3];
    add_s8_to_s16(&[127, -128, 5], &[127, -128, -6], &mut out);
    assert_eq!(out, [254, -256, -1]);
}
