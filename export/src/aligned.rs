//! [`AlignedBytes`]: a bundle copied to a 16-aligned address, what `Bundle::load` needs.

use foresight_core::format::PAYLOAD_ALIGN;
use rkyv::util::AlignedVec;

/// A copy of `bytes` at a 16-aligned address: rkyv's [`AlignedVec`] with a constructor from a
/// slice. Cost: one allocation and one copy.
#[derive(Clone, Debug, Default)]
pub struct AlignedBytes(AlignedVec<PAYLOAD_ALIGN>);

impl AlignedBytes {
    pub fn new(bytes: &[u8]) -> Self {
        // At least one byte of capacity: an empty `AlignedVec` has a dangling, unaligned pointer.
        let mut v = AlignedVec::with_capacity(bytes.len().max(1));
        v.extend_from_slice(bytes);
        Self(v)
    }

    pub fn as_slice(&self) -> &[u8] {
        self.0.as_slice()
    }
}

impl core::ops::Deref for AlignedBytes {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        self.0.as_slice()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn copies_to_a_16_aligned_address() {
        for len in [0, 1, 15, 16, 17, 1000] {
            let src: Vec<u8> = (0..len).map(|i| i as u8).collect();
            // From every misalignment of the source.
            for skip in 0..4 {
                let s = &src[skip.min(len)..];
                let a = AlignedBytes::new(s);
                assert_eq!(a.as_slice(), s);
                assert_eq!(a.as_slice().as_ptr() as usize % PAYLOAD_ALIGN, 0);
            }
        }
    }
}
