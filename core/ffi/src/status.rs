//! [`FsStatus`], the result of every call, its names, and the bundle load errors it carries.

use core::ffi::c_char;

use foresight_core::bundle::LoadError;

/// Result of every call. `FS_STATUS_OK` (0) and `FS_STATUS_PENDING` (1) are successes; every
/// failure is negative.
#[repr(i32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FsStatus {
    /// Done; any output was written.
    Ok = 0,
    /// `fs_monitor_advance`: the tick is not finished yet, no verdict written.
    Pending = 1,
    /// A required pointer is null.
    NullPointer = -1,
    /// A pointer is not aligned for its type (bundle and memory: 16 bytes).
    MisalignedPointer = -2,
    /// The monitor memory is shorter than `fs_monitor_memory_bytes`.
    MemoryTooSmall = -3,
    /// The observation length differs from the bundle's observation width (verdict asks for help).
    ObservationLength = -4,
    /// The action length differs from the bundle's action width (verdict asks for help).
    ActionLength = -5,
    /// The monitor pointer does not point to a monitor made by `fs_monitor_init`.
    NotInitialized = -6,
    /// `fs_monitor_advance` without a tick in progress (call `fs_monitor_begin` first).
    NoTick = -7,
    /// An index or selector out of range.
    OutOfRange = -8,
    /// A length larger than any object can be (`> PTRDIFF_MAX` bytes).
    InvalidLength = -9,
    /// A panic was caught at the boundary (a bug; none is reachable from any input). Make the
    /// monitor again with `fs_monitor_init` before using it.
    Panic = -10,
    /// `fs_monitor_set_kernels`: this CPU (or OS) cannot run the requested kernel path.
    KernelsUnavailable = -11,
    /// Bundle: fewer bytes than its layout needs.
    BundleTruncated = -20,
    /// Bundle: the first four bytes are not "FSGT".
    BundleBadMagic = -21,
    /// Bundle: the header length field is too large.
    BundleHeaderTooLong = -22,
    /// Bundle: the header bytes do not match their CRC.
    BundleHeaderCrc = -23,
    /// Bundle: a format version this build does not read.
    BundleVersion = -24,
    /// Bundle: the header does not decode.
    BundleHeaderDecode = -25,
    /// Bundle: non-zero padding before the payload.
    BundlePadding = -26,
    /// Bundle: bytes after the payload (the length passed is larger than the bundle).
    BundleTrailingBytes = -27,
    /// Bundle: the payload does not match its CRC.
    BundlePayloadCrc = -28,
    /// Bundle: the payload archive fails structural validation.
    BundleArchive = -29,
    /// Bundle: a semantic check failed (shapes, quantization parameters, ranges, limits).
    BundleInvalid = -30,
}

/// A static, NUL-terminated name for a status code (`"FS_STATUS_OK"`, ...; `"FS_STATUS_UNKNOWN"`
/// for a value that is no status).
#[unsafe(no_mangle)]
pub extern "C" fn fs_status_name(status: i32) -> *const c_char {
    let name: &'static core::ffi::CStr = match status {
        0 => c"FS_STATUS_OK",
        1 => c"FS_STATUS_PENDING",
        -1 => c"FS_STATUS_NULL_POINTER",
        -2 => c"FS_STATUS_MISALIGNED_POINTER",
        -3 => c"FS_STATUS_MEMORY_TOO_SMALL",
        -4 => c"FS_STATUS_OBSERVATION_LENGTH",
        -5 => c"FS_STATUS_ACTION_LENGTH",
        -6 => c"FS_STATUS_NOT_INITIALIZED",
        -7 => c"FS_STATUS_NO_TICK",
        -8 => c"FS_STATUS_OUT_OF_RANGE",
        -9 => c"FS_STATUS_INVALID_LENGTH",
        -10 => c"FS_STATUS_PANIC",
        -11 => c"FS_STATUS_KERNELS_UNAVAILABLE",
        -20 => c"FS_STATUS_BUNDLE_TRUNCATED",
        -21 => c"FS_STATUS_BUNDLE_BAD_MAGIC",
        -22 => c"FS_STATUS_BUNDLE_HEADER_TOO_LONG",
        -23 => c"FS_STATUS_BUNDLE_HEADER_CRC",
        -24 => c"FS_STATUS_BUNDLE_VERSION",
        -25 => c"FS_STATUS_BUNDLE_HEADER_DECODE",
        -26 => c"FS_STATUS_BUNDLE_PADDING",
        -27 => c"FS_STATUS_BUNDLE_TRAILING_BYTES",
        -28 => c"FS_STATUS_BUNDLE_PAYLOAD_CRC",
        -29 => c"FS_STATUS_BUNDLE_ARCHIVE",
        -30 => c"FS_STATUS_BUNDLE_INVALID",
        _ => c"FS_STATUS_UNKNOWN",
    };
    name.as_ptr()
}

/// The status a bundle load error maps to.
pub(crate) fn load_status(e: LoadError) -> FsStatus {
    match e {
        LoadError::Truncated { .. } => FsStatus::BundleTruncated,
        LoadError::BadMagic => FsStatus::BundleBadMagic,
        LoadError::HeaderTooLong { .. } => FsStatus::BundleHeaderTooLong,
        LoadError::HeaderCrc { .. } => FsStatus::BundleHeaderCrc,
        LoadError::Version { .. } => FsStatus::BundleVersion,
        LoadError::HeaderDecode => FsStatus::BundleHeaderDecode,
        LoadError::Padding => FsStatus::BundlePadding,
        LoadError::TrailingBytes { .. } => FsStatus::BundleTrailingBytes,
        LoadError::Misaligned { .. } => FsStatus::MisalignedPointer,
        LoadError::PayloadCrc { .. } => FsStatus::BundlePayloadCrc,
        LoadError::Archive => FsStatus::BundleArchive,
        LoadError::Invalid { .. } => FsStatus::BundleInvalid,
    }
}
