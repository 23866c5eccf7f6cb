//! Integer square root: exact, deterministic, no libm, and the same instruction count for every
//! input (the tick's instruction count does not depend on its inputs).

/// `floor(sqrt(n))`.
///
/// On x86-64 the hardware's correctly rounded `sqrtsd` (SSE2, in every x86-64 CPU) gives a root
/// within one of the answer, and two branch-free integer corrections make it exact: about a
/// tenth of the bit-by-bit loop's time, the LayerNorm's per-row cost. Elsewhere
/// [`isqrt_u64_bitwise`].
#[inline]
pub fn isqrt_u64(n: u64) -> u64 {
    #[cfg(target_arch = "x86_64")]
    {
        use core::arch::x86_64::{_mm_cvtsd_f64, _mm_set_sd, _mm_sqrt_sd};
        // n as f64 is within 2^-53 of n, so its rounded root is within 2^-20 of sqrt(n): the
        // truncation is floor(sqrt(n)) or one off either way. floor(sqrt(2^64 - 1)) = 2^32 - 1.
        // SAFETY: SSE2 is part of x86-64 itself.
        let root = unsafe {
            let x = _mm_set_sd(n as f64);
            _mm_cvtsd_f64(_mm_sqrt_sd(x, x))
        };
        let r0 = (root as u64).min((1 << 32) - 1);
        // Either correction alone covers one side; the upward one is not needed for any input
        // the tests found, and is kept so that exactness does not rest on a rounding argument.
        let r1 = r0 - u64::from(r0 * r0 > n);
        let next = u128::from(r1 + 1);
        r1 + u64::from(next * next <= u128::from(n))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        isqrt_u64_bitwise(n)
    }
}

/// `floor(sqrt(n))`, bit by bit: always 32 iterations of a compare, a masked subtract and two
/// shifts, with no data-dependent branch.
pub const fn isqrt_u64_bitwise(n: u64) -> u64 {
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
    use super::{isqrt_u64, isqrt_u64_bitwise};

    fn is_floor_root(n: u64, r: u64) -> bool {
        let (r, n) = (u128::from(r), u128::from(n));
        r * r <= n && (r + 1) * (r + 1) > n
    }

    #[test]
    fn exact_floor() {
        // Large roots too, whose squares are beyond f64's 53 bits (n as f64 rounds below k^2,
        // so the float root falls short and the upward correction is needed).
        let large = (0..2_000u64).map(|j| 0xFFFF_FFFF - j * 7_919);
        let squares = (1u64..=0xFFFF_FFFF)
            .step_by(65_521)
            .chain([0xFFFF_FFFF, 1 << 31, (1 << 31) - 1, (1 << 31) + 1])
            .chain(large);
        // Around every tested square k^2: k^2 - 1, k^2, k^2 + 1 (where the float root rounds
        // across an integer), and the ends of the range.
        let near = squares.flat_map(|k| {
            let s = k * k;
            [s.wrapping_sub(1), s, s.wrapping_add(1)]
        });
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let random = (0..100_000).map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x >> (x % 64)
        });
        for n in (0u64..10_000).chain([u64::MAX, (1 << 62) - 1, 1 << 62, 1 << 60]).chain(near).chain(random) {
            let r = isqrt_u64(n);
            assert!(is_floor_root(n, r), "{n}: {r}");
            assert_eq!(r, isqrt_u64_bitwise(n), "{n}");
        }
    }
}
