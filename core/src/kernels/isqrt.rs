//! Integer square root (deterministic, no libm).

/// `floor(sqrt(n))`, bit by bit: at most 32 iterations of a compare, subtract and two shifts.
pub const fn isqrt_u64(n: u64) -> u64 {
    let mut rem = n;
    let mut root = 0u64;
    let mut bit = 1u64 << 62;
    while bit > n {
        bit >>= 2;
    }
    while bit != 0 {
        if rem >= root + bit {
            rem -= root + bit;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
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
