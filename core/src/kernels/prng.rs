//! Philox4x32-10 (Salmon et al., "Parallel random numbers: as easy as 1, 2, 3", SC'11) and the
//! monitor's draw layout.
//!
//! Every draw of a tick is a pure function of `(key, tick, future, step, purpose, index)`, so the
//! work can be done in any order and the host's float reference makes exactly the same draws.
//! Counter words: `[tick lo, tick hi, future, step << 8 | block << 2 | purpose]`, where `purpose`
//! is 2 bits, and draw `index` comes from lane `index % 4` of block `index / 4` (`block < 64`, so
//! up to 256 draws per `(tick, future, step, purpose)`).

/// Draw purpose: the prior's mixture mode (index 0).
pub const PRIOR_MODE: u8 = 0;
/// Draw purpose: the prior's Gaussian `eps`, index = z component.
pub const PRIOR_EPS: u8 = 1;
/// Draw purpose: the policy's mixture mode (index 0).
pub const POLICY_MODE: u8 = 2;
/// Draws available per `(tick, future, step, purpose)`.
pub const MAX_DRAWS: u32 = 256;

const M0: u32 = 0xD251_1F53;
const M1: u32 = 0xCD9E_8D57;
const W0: u32 = 0x9E37_79B9;
const W1: u32 = 0xBB67_AE85;

/// One Philox4x32-10 block: 10 rounds of the published constants. Pure, about 40 integer ops.
pub fn philox4x32(key: [u32; 2], counter: [u32; 4]) -> [u32; 4] {
    let [mut k0, mut k1] = key;
    let [mut c0, mut c1, mut c2, mut c3] = counter;
    for round in 0..10 {
        if round > 0 {
            k0 = k0.wrapping_add(W0);
            k1 = k1.wrapping_add(W1);
        }
        let p0 = M0 as u64 * c0 as u64;
        let p1 = M1 as u64 * c2 as u64;
        let (hi0, lo0) = ((p0 >> 32) as u32, p0 as u32);
        let (hi1, lo1) = ((p1 >> 32) as u32, p1 as u32);
        c0 = hi1 ^ c1 ^ k0;
        c1 = lo1;
        c2 = hi0 ^ c3 ^ k1;
        c3 = lo0;
    }
    [c0, c1, c2, c3]
}

/// The PRNG key of a bundle seed: `[seed lo, seed hi]`.
pub const fn seed_key(seed: u64) -> [u32; 2] {
    [seed as u32, (seed >> 32) as u32]
}

/// The counter of block `block` (`index / 4`) of a draw.
pub const fn draw_counter(tick: u64, future: u32, step: u32, purpose: u8, block: u32) -> [u32; 4] {
    [tick as u32, (tick >> 32) as u32, future, (step << 8) | ((block & 63) << 2) | (purpose as u32 & 3)]
}

/// Draw `index` (`< 256`) of `(tick, future, step, purpose)`: one Philox block.
pub fn draw(key: [u32; 2], tick: u64, future: u32, step: u32, purpose: u8, index: u32) -> u32 {
    let block = philox4x32(key, draw_counter(tick, future, step, purpose, index / 4));
    block.get((index % 4) as usize).copied().unwrap_or(0)
}

/// Draws `0..out.len()` of `(tick, future, step, purpose)` (one Philox block per 4 draws; at most
/// 256, the rest of `out` is left as is).
pub fn draws(key: [u32; 2], tick: u64, future: u32, step: u32, purpose: u8, out: &mut [u32]) {
    for (block, chunk) in out.chunks_mut(4).take((MAX_DRAWS / 4) as usize).enumerate() {
        let b = philox4x32(key, draw_counter(tick, future, step, purpose, block as u32));
        for (o, v) in chunk.iter_mut().zip(b) {
            *o = v;
        }
    }
}

/// The uniform in `[0, 1)` of a mode draw: `(draw >> 8) / 2^24`, exact in f32. The integer
/// [`crate::kernels::pick_mode`] uses the same 24 bits.
#[inline(always)]
pub fn uniform_f32(draw: u32) -> f32 {
    (draw >> 8) as f32 / 16_777_216.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_answers() {
        // Random123 kat_vectors, philox4x32_10.
        assert_eq!(philox4x32([0, 0], [0; 4]), [0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8]);
        assert_eq!(
            philox4x32([u32::MAX; 2], [u32::MAX; 4]),
            [0x408f276d, 0x41c83b0e, 0xa20bc7c6, 0x6d5451fd]
        );
        assert_eq!(
            philox4x32([0xa4093822, 0x299f31d0], [0x243f6a88, 0x85a308d3, 0x13198a2e, 0x03707344]),
            [0xd16cfe09, 0x94fdcceb, 0x5001e420, 0x24126ea1]
        );
    }

    #[test]
    fn draws_match_draw() {
        let key = seed_key(0x1234_5678_9abc_def0);
        let mut out = [0u32; 19];
        draws(key, 77, 3, 9, PRIOR_EPS, &mut out);
        for (i, v) in out.iter().enumerate() {
            assert_eq!(*v, draw(key, 77, 3, 9, PRIOR_EPS, i as u32));
        }
        assert_ne!(draw(key, 77, 3, 9, PRIOR_MODE, 0), draw(key, 77, 3, 9, POLICY_MODE, 0));
    }
}
