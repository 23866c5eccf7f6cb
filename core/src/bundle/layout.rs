//! The file layout (`docs/DESIGN.md`, "Bundle file"): magic, header length, header, header CRC,
//! zero padding to a multiple of 16, payload. [`split`] checks all of it and hands back the decoded
//! header and the payload, 16-aligned and matching its CRC.

use crate::format::{FORMAT_VERSION, Header, MAGIC, MAX_HEADER_LEN, PAYLOAD_ALIGN, crc32, payload_offset};

use super::errors::{LoadError, u32s};

/// A bundle embedded at a 16-byte aligned address (for `include_bytes!`).
///
/// ```ignore
/// static BUNDLE: AlignedBundle<{ include_bytes!("m.fsgt").len() }> =
///     AlignedBundle(*include_bytes!("m.fsgt"));
/// let bundle = Bundle::load(BUNDLE.bytes())?;
/// ```
#[repr(C, align(16))]
pub struct AlignedBundle<const N: usize>(pub [u8; N]);

impl<const N: usize> AlignedBundle<N> {
    /// The bundle bytes (16-aligned).
    pub const fn bytes(&self) -> &[u8] {
        &self.0
    }
}

/// `include_bundle!("path")`: a `&'static AlignedBundle<_>` of the file, like `include_bytes!`.
#[macro_export]
macro_rules! include_bundle {
    ($path:expr) => {{
        const LEN: usize = include_bytes!($path).len();
        static B: $crate::bundle::AlignedBundle<LEN> = $crate::bundle::AlignedBundle(*include_bytes!($path));
        &B
    }};
}

fn le_u32(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at.checked_add(4)?)?;
    let mut a = [0u8; 4];
    a.copy_from_slice(b);
    Some(u32::from_le_bytes(a))
}

/// The header and the payload of a bundle file, in the order of checks of the module docs:
/// magic, header length, header CRC, version, header decode, zero padding, exact total length,
/// payload alignment, payload CRC. Cost: two CRC passes. Never panics.
pub fn split(bytes: &[u8]) -> Result<(Header, &[u8]), LoadError> {
    let found = u32s(bytes.len());
    if bytes.len() < 8 {
        return Err(LoadError::Truncated { needed: 8, found });
    }
    if bytes.get(..4) != Some(&MAGIC[..]) {
        return Err(LoadError::BadMagic);
    }
    let hlen = le_u32(bytes, 4).unwrap_or(u32::MAX);
    if hlen as usize > MAX_HEADER_LEN {
        return Err(LoadError::HeaderTooLong { len: hlen });
    }
    let hlen = hlen as usize;
    let start = payload_offset(hlen);
    if bytes.len() < start {
        return Err(LoadError::Truncated { needed: u32s(start), found });
    }
    let hbytes = bytes.get(8..8 + hlen).unwrap_or(&[]);
    let stored = le_u32(bytes, 8 + hlen).unwrap_or(0);
    let computed = crc32(hbytes);
    if stored != computed {
        return Err(LoadError::HeaderCrc { stored, computed });
    }
    // The version first, alone: a later header layout still yields a precise error.
    let version = postcard::take_from_bytes::<u16>(hbytes).map_err(|_| LoadError::HeaderDecode)?.0;
    if version != FORMAT_VERSION {
        return Err(LoadError::Version { found: version, expected: FORMAT_VERSION });
    }
    let header = match postcard::take_from_bytes::<Header>(hbytes) {
        Ok((h, [])) => h,
        _ => return Err(LoadError::HeaderDecode),
    };
    if bytes.get(12 + hlen..start).unwrap_or(&[]).iter().any(|&b| b != 0) {
        return Err(LoadError::Padding);
    }
    let total = start.saturating_add(header.payload_len as usize);
    if bytes.len() < total {
        return Err(LoadError::Truncated { needed: u32s(total), found });
    }
    if bytes.len() > total {
        return Err(LoadError::TrailingBytes { expected: u32s(total), found });
    }
    let payload = bytes.get(start..total).unwrap_or(&[]);
    let misalign = (payload.as_ptr() as usize) % PAYLOAD_ALIGN;
    if misalign != 0 {
        return Err(LoadError::Misaligned { offset: misalign as u8 });
    }
    let computed = crc32(payload);
    if computed != header.payload_crc {
        return Err(LoadError::PayloadCrc { stored: header.payload_crc, computed });
    }
    Ok((header, payload))
}
