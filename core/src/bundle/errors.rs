//! Why a bundle was rejected: the layout errors and, for semantic checks, which part, which layer
//! and what was wrong. Every variant is `Copy` and carries only numbers, for firmware logs.

/// Which part of the bundle a semantic check failed in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Part {
    /// The header's `dims` against each other or the payload.
    Dims,
    /// `config.futures` (N).
    Futures,
    /// `config.horizon` (l).
    Horizon,
    /// `config.classifier_lookahead`.
    Lookahead,
    /// `config.knn_k` against the bank and the kernel's maximum.
    KnnK,
    /// `config.ood_smoothing`.
    Smoothing,
    /// `config.gate_count` (K) / `gate_window` (P).
    Gate,
    /// `config.ood_threshold` / `failure_threshold` (alpha, beta).
    Thresholds,
    /// The observation key list.
    ObsKeys,
    /// Per-feature observation quantization / trusted range.
    Observation,
    /// Per-dimension action quantization / trusted range.
    Action,
    /// The latent scale.
    LatentScale,
    Encoder,
    ActionEmbed,
    Prior,
    PriorHead,
    PriorModeTable,
    /// The `z` requantization (`z_multiplier`, `z_shift`).
    PriorZ,
    DecoderIn,
    DecoderBlockFirst,
    DecoderBlockSecond,
    DecoderBlockNorm,
    DecoderOut,
    PolicyLstm,
    PolicyHead,
    PolicyModeTable,
    /// The policy's tanh / action requantization.
    PolicyAction,
    ClassifierForward,
    ClassifierBackward,
    ClassifierHead,
    Bank,
    /// The tree head ([`crate::format::FailureTrees`]).
    FailureTrees,
    /// The scratch memory the configuration needs.
    Scratch,
}

/// What was wrong with the part.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Problem {
    /// An input width differs from the width the previous stage produces.
    InDim { expected: u32, found: u32 },
    /// An output width differs from the width the next stage needs.
    OutDim { expected: u32, found: u32 },
    /// A slice has the wrong length.
    Len { tensor: Tensor, expected: u32, found: u32 },
    /// A requantization multiplier outside `[2^30, 2^31)`.
    Multiplier { channel: u32 },
    /// A shift outside `[-30, 31]`.
    Shift { channel: u32 },
    /// A weight of -128 (symmetric quantization never produces it; the AVX2 path needs |w| <= 127).
    WeightValue { index: u32 },
    /// Non-zero bytes in the packed layout's padding.
    Padding,
    /// The stored row sums differ from the weights' row sums.
    WeightSums,
    /// A value that must be finite is not (or a scale that must be > 0 is not).
    NotFinite { index: u32 },
    /// A trusted range with `lo > hi`, or an action centre that is not 0.
    Range { index: u32 },
    /// A required list is empty or a size is zero.
    Empty,
    /// A value outside what the format or the caller's [`super::Limits`] allow.
    TooLarge { value: u32, max: u32 },
    /// A value below its minimum.
    TooSmall { value: u32, min: u32 },
    /// Forward and backward classifier stacks differ in length or width.
    Mismatch,
}

/// The slice a [`Problem::Len`] is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Tensor {
    Weights,
    Bias,
    WeightSums,
    Multiplier,
    Shift,
    Table,
    Entries,
    InvNorm,
    /// A tree head's split cells.
    Cells,
    /// A tree head's split thresholds.
    Thresholds,
    /// A tree head's leaf values.
    Leaves,
}

/// Why [`super::Bundle::load`] rejected the bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum LoadError {
    /// Fewer bytes than the layout needs.
    Truncated { needed: u32, found: u32 },
    /// The first four bytes are not `b"FSGT"`.
    BadMagic,
    /// The header length field exceeds [`crate::format::MAX_HEADER_LEN`].
    HeaderTooLong { len: u32 },
    /// The header bytes do not match their CRC.
    HeaderCrc { stored: u32, computed: u32 },
    /// A format version this build does not read.
    Version { found: u16, expected: u16 },
    /// The header did not decode (postcard) or has trailing bytes.
    HeaderDecode,
    /// Padding between the header CRC and the payload is not zero.
    Padding,
    /// The file is longer than header + payload.
    TrailingBytes { expected: u32, found: u32 },
    /// The bytes are not 16-aligned (use [`super::AlignedBundle`] or an aligned buffer).
    Misaligned { offset: u8 },
    /// The payload bytes do not match the header's CRC.
    PayloadCrc { stored: u32, computed: u32 },
    /// rkyv's structural validation of the payload failed.
    Archive,
    /// A semantic check failed: which part, which layer (or element) of it, and what.
    Invalid { part: Part, index: u32, problem: Problem },
}

pub(crate) fn invalid(part: Part, index: usize, problem: Problem) -> LoadError {
    LoadError::Invalid { part, index: index as u32, problem }
}

/// A size for an error field (saturating at `u32::MAX`).
pub(crate) fn u32s(v: usize) -> u32 {
    u32::try_from(v).unwrap_or(u32::MAX)
}
