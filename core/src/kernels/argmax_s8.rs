//! Argmax over int8 logits.

/// Index of the largest value; ties go to the lowest index; an empty slice gives 0. One pass.
pub fn argmax_s8(values: &[i8]) -> usize {
    let mut best = 0usize;
    let mut best_v = i8::MIN;
    for (i, &v) in values.iter().enumerate() {
        if i == 0 || v > best_v {
            best = i;
            best_v = v;
        }
    }
    best
}
