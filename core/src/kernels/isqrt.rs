//! Integer square root (deterministic, no libm).

/// `floor(sqrt(n))`, bit by bit: always 32 iterations of a compare, a masked subtract and two
/// shifts, with no data-dependent branch, so its instruction count is the same for every `n`
/// (the tick's instruction count does not depend on its inputs).
pub const fn isqrt_u64(n: u64) -> u64 {
    let mut rem = n;
    let mut root = 0u64;
    let mut bit = 1u64 << 62;
    while bit != 0 {
        let t = root + bit;
        // All ones when `rem >= t`, else zero.
        let take = ((rem >= t) as u64).wrapping_neg();
        rem -= t & take;
        root = (root >> 1) + (bit & take);
        bit >>= 2;
    }
    root
}

#[cfg(test)]
mod tests {
    use super::isqrt_u64;

    #[test]
    fn exact_floor() {
        for n in (0u64..10_000).chain([u64::MAX, (1 << 62) - 1, 1 << 62, 4_294_967_295 * 4_294_967_295]) {
            let r = isqrt_u64(n);
            assert!(r * r <= n && (r + 1).checked_mul(r + 1).is_none_or(|s| s > n), "{n}");
        }
    }
}
