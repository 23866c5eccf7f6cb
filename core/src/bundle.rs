//! Loading a bundle: every check the tick relies on, once, with a precise error.
//!
//! [`Bundle::load`] checks, in order: the file layout (magic, header length, header CRC, format
//! version, header decode, zero padding, exact total length), the alignment of the payload, the
//! payload CRC, rkyv's structural validation (`rkyv::api::low::access`, bytecheck: every offset
//! and length inside the buffer, UTF-8 names), and then every semantic fact of `docs/DESIGN.md`:
//! each layer's shapes against the next, slice lengths against the kernels' packed layouts, row
//! sums, multipliers and shifts in range, finite positive scales, trusted ranges, bank size and
//! `k`, the rollout budget against the caller's [`Limits`] and the fixed capacities of the gate
//! and the OOD smoothing. After `Ok`, the tick cannot fail.
//!
//! ## Byte order and alignment
//! The payload is an rkyv archive with `little_endian` and `pointer_width_32` pinned in the
//! workspace (identical bytes on a 64-bit host and a 32-bit MCU). rkyv needs the payload at a
//! 16-byte aligned address; the layout puts it at a multiple of 16 from the file start, so the
//! *file* must be loaded 16-aligned: use [`AlignedBundle`] (or [`crate::include_bundle!`]) for
//! `include_bytes!` data and a 16-aligned buffer for data read into RAM. A misaligned slice is
//! rejected with [`LoadError::Misaligned`] (never undefined behaviour).
//!
//! The tick reads the archive's little-endian integer slices as native `&[i32]` / `&[u32]`: this
//! crate only builds for little-endian targets (a `compile_error!` below), where rend's
//! `i32_le` (`#[repr(C, align(4))]` around an `i32`) has exactly the layout of `i32`.

use rkyv::rend::{i32_le, u32_le};

use crate::config::MonitorConfig;
use crate::format::{
    ArchivedBank, ArchivedDense, ArchivedInputQuant, ArchivedLayerNorm, ArchivedLstm, ArchivedModel, CLASSES,
    FORMAT_VERSION, Header, MAGIC, MAX_HEADER_LEN, MODE_TABLE_LEN, PAYLOAD_ALIGN, crc32, payload_offset,
};
use crate::kernels::{
    DenseParams, GROUP_BYTES, K_GROUP, KNN_MAX_K, KnnBank, LayerNormParams, LstmParams, MAX_DRAWS,
    MULTIPLIER_MIN, PANEL_ROWS, SHIFT_MAX, SHIFT_MIN, lstm_scratch_len, weights_len,
};
use crate::monitor::{GATE_CAPACITY, SMOOTHING_CAPACITY, ScratchLayout};

#[cfg(not(target_endian = "little"))]
compile_error!(
    "foresight-core reads little-endian bundle archives in place: big-endian targets are not supported"
);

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

/// Caller limits checked at load (on top of the format's own), so a bundle cannot demand more
/// than the caller planned for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Limits {
    /// Largest width of any vector (observation, latent, hidden layer, head).
    pub max_width: u32,
    /// Largest number of futures N.
    pub max_futures: u16,
    /// Largest horizon l.
    pub max_horizon: u16,
    /// Largest demo bank.
    pub max_bank: u32,
    /// Largest [`crate::monitor::Monitor::scratch_bytes`] accepted.
    pub max_scratch_bytes: usize,
}

impl Limits {
    /// Generous limits for a host (the controller-scale configuration needs about 1.2 MB of
    /// scratch).
    pub const HOST: Self = Self {
        max_width: 8192,
        max_futures: 4096,
        max_horizon: 256,
        max_bank: 1 << 20,
        max_scratch_bytes: 1 << 30,
    };
}

impl Default for Limits {
    fn default() -> Self {
        Self::HOST
    }
}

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
    /// A value outside what the format or the caller's [`Limits`] allow.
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
}

/// Why [`Bundle::load`] rejected the bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum LoadError {
    /// Fewer bytes than the layout needs.
    Truncated { needed: u32, found: u32 },
    /// The first four bytes are not `b"FSGT"`.
    BadMagic,
    /// The header length field exceeds [`MAX_HEADER_LEN`].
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
    /// The bytes are not 16-aligned (use [`AlignedBundle`] or an aligned buffer).
    Misaligned { offset: u8 },
    /// The payload bytes do not match the header's CRC.
    PayloadCrc { stored: u32, computed: u32 },
    /// rkyv's structural validation of the payload failed.
    Archive,
    /// A semantic check failed: which part, which layer (or element) of it, and what.
    Invalid { part: Part, index: u32, problem: Problem },
}

fn invalid(part: Part, index: usize, problem: Problem) -> LoadError {
    LoadError::Invalid { part, index: index as u32, problem }
}

fn u32s(v: usize) -> u32 {
    u32::try_from(v).unwrap_or(u32::MAX)
}

/// Sizes derived from a validated bundle (all `usize`, all products known not to overflow).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Shape {
    /// Observation width D.
    pub obs: usize,
    /// Action width A.
    pub action: usize,
    /// Latent width E.
    pub latent: usize,
    /// History H.
    pub history: usize,
    /// z width Z.
    pub z: usize,
    /// Prior modes M.
    pub prior_modes: usize,
    /// Policy modes Mp.
    pub policy_modes: usize,
    /// Classifier window W.
    pub window: usize,
    /// Classifier look-ahead C (`1 <= C <= min(l, W)`).
    pub lookahead: usize,
    /// Futures N.
    pub futures: usize,
    /// Horizon l.
    pub horizon: usize,
    /// kNN k.
    pub knn_k: usize,
    /// OOD smoothing window S.
    pub smoothing: usize,
    /// Gate: K failure ticks of the last P.
    pub gate_count: usize,
    pub gate_window: usize,
    /// Demo bank size.
    pub bank: usize,
    /// Condition width `(H + 1) E`.
    pub cond: usize,
    /// Decoder input width `(H + 1) E + Z`.
    pub dec_in: usize,
    /// Decoder hidden width.
    pub dec_hidden: usize,
    /// Widest intermediate vector of any MLP / head (the temporaries' row width).
    pub tmp_width: usize,
    /// Sum of the policy LSTM layers' hidden widths.
    pub policy_hidden_sum: usize,
    /// Widest classifier LSTM hidden width.
    pub cls_hidden_max: usize,
    /// Classifier LSTM layers per direction.
    pub cls_layers: usize,
    /// Classifier feature width `2 Hc` of the last layer.
    pub feature: usize,
    /// Largest `kernels::lstm_scratch_len(N, in, H)` of any LSTM layer.
    pub lstm_scratch: usize,
    /// Real history capacity `max(H, W - C)`.
    pub history_capacity: usize,
}

/// A validated bundle: the header and the archived payload, read in place (zero copy).
#[derive(Clone, Copy)]
pub struct Bundle<'a> {
    header: Header,
    model: &'a ArchivedModel<'a>,
    shape: Shape,
}

impl core::fmt::Debug for Bundle<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Bundle").field("header", &self.header).field("shape", &self.shape).finish()
    }
}

fn le_u32(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at.checked_add(4)?)?;
    let mut a = [0u8; 4];
    a.copy_from_slice(b);
    Some(u32::from_le_bytes(a))
}

impl<'a> Bundle<'a> {
    /// Validates `bytes` completely with [`Limits::HOST`]. Cost: two CRC passes over the file,
    /// rkyv's validation walk and one pass over every weight (row sums, ranges, padding). Never
    /// panics, never reads outside `bytes`, whatever they contain.
    pub fn load(bytes: &'a [u8]) -> Result<Self, LoadError> {
        Self::load_with_limits(bytes, &Limits::HOST)
    }

    /// [`Bundle::load`] with the caller's limits.
    pub fn load_with_limits(bytes: &'a [u8], limits: &Limits) -> Result<Self, LoadError> {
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
        let model = rkyv::api::low::access::<ArchivedModel<'a>, rkyv::rancor::Failure>(payload)
            .map_err(|_| LoadError::Archive)?;
        let shape = validate(&header, model, limits)?;
        Ok(Self { header, model, shape })
    }

    /// The decoded header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The monitor configuration (N, l, alpha, beta, K, P, ...).
    pub fn config(&self) -> &MonitorConfig {
        &self.header.config
    }

    /// The archived payload, read in place.
    pub fn model(&self) -> &'a ArchivedModel<'a> {
        self.model
    }

    /// Sizes derived at load.
    pub fn shape(&self) -> &Shape {
        &self.shape
    }

    /// The observation keys `(name, width)` in concatenation order.
    pub fn obs_keys(&self) -> impl Iterator<Item = (&'a str, u32)> + 'a {
        self.model.obs_keys.iter().map(|k| (&*k.name, k.width.to_native()))
    }
}

// ---------------------------------------------------------------------------------------------
// Views: archived layers as kernel parameter structs. Infallible; after validation every slice
// has the length the kernels need.

/// The native view of an archived little-endian `i32` slice.
pub(crate) fn native_i32(s: &[i32_le]) -> &[i32] {
    // SAFETY: this crate only compiles for little-endian targets (compile_error above), where
    // `i32_le` is `#[repr(C, align(4))] struct(i32)` holding the value in native byte order: same
    // size, alignment and bit validity as `i32`, so the cast slice covers exactly the same bytes.
    unsafe { core::slice::from_raw_parts(s.as_ptr().cast::<i32>(), s.len()) }
}

/// The native view of an archived little-endian `u32` slice.
pub(crate) fn native_u32(s: &[u32_le]) -> &[u32] {
    // SAFETY: as for `native_i32` (`u32_le` is `#[repr(C, align(4))] struct(u32)`).
    unsafe { core::slice::from_raw_parts(s.as_ptr().cast::<u32>(), s.len()) }
}

/// A dense layer's kernel view; `relu` selects the `[0, 127]` clamp.
pub(crate) fn dense<'a>(d: &'a ArchivedDense<'_>, relu: bool) -> DenseParams<'a> {
    DenseParams {
        in_dim: d.in_dim.to_native() as usize,
        out_dim: d.out_dim.to_native() as usize,
        weights: &d.weights,
        bias: native_i32(&d.bias),
        weight_sums: native_i32(&d.weight_sums),
        multiplier: native_i32(&d.multiplier),
        shift: &d.shift,
        lo: if relu { 0 } else { -128 },
        hi: 127,
    }
}

pub(crate) fn lstm<'a>(l: &'a ArchivedLstm<'_>) -> LstmParams<'a> {
    LstmParams {
        input_dim: l.in_dim.to_native() as usize,
        hidden: l.hidden.to_native() as usize,
        gates: dense(&l.gates, false),
    }
}

pub(crate) fn layer_norm<'a>(n: &'a ArchivedLayerNorm<'_>) -> LayerNormParams<'a> {
    LayerNormParams {
        dim: n.dim.to_native() as usize,
        multiplier: native_i32(&n.multiplier),
        shift: &n.shift,
        bias: native_i32(&n.bias),
        eps_term: n.eps_term.to_native(),
        lo: -128,
        hi: 127,
    }
}

pub(crate) fn knn_bank<'a>(b: &'a ArchivedBank<'_>) -> KnnBank<'a> {
    KnnBank {
        count: b.count.to_native() as usize,
        dim: b.dim.to_native() as usize,
        vectors: &b.vectors,
        sums: native_i32(&b.sums),
        inv_norm: native_u32(&b.inv_norm),
    }
}

static ZERO_TABLE: [u32; MODE_TABLE_LEN] = [0; MODE_TABLE_LEN];

/// A mode-weight table (validated to have 256 entries).
pub(crate) fn mode_table(t: &[u32_le]) -> &[u32; MODE_TABLE_LEN] {
    <&[u32; MODE_TABLE_LEN]>::try_from(native_u32(t)).unwrap_or(&ZERO_TABLE)
}

// ---------------------------------------------------------------------------------------------
// Semantic validation.

fn check_len(
    part: Part,
    index: usize,
    tensor: Tensor,
    found: usize,
    expected: usize,
) -> Result<(), LoadError> {
    if found != expected {
        return Err(invalid(
            part,
            index,
            Problem::Len { tensor, expected: u32s(expected), found: u32s(found) },
        ));
    }
    Ok(())
}

fn check_width(part: Part, index: usize, w: usize, limits: &Limits) -> Result<(), LoadError> {
    if w == 0 {
        return Err(invalid(part, index, Problem::Empty));
    }
    if w > limits.max_width as usize {
        return Err(invalid(part, index, Problem::TooLarge { value: u32s(w), max: limits.max_width }));
    }
    Ok(())
}

fn check_requant(part: Part, index: usize, m: &[i32], s: &[i8]) -> Result<(), LoadError> {
    if let Some(c) = m.iter().position(|&m| m < MULTIPLIER_MIN) {
        return Err(invalid(part, index, Problem::Multiplier { channel: u32s(c) }));
    }
    if let Some(c) = s.iter().position(|s| !(SHIFT_MIN..=SHIFT_MAX).contains(s)) {
        return Err(invalid(part, index, Problem::Shift { channel: u32s(c) }));
    }
    Ok(())
}

/// Zero padding of the packed layout (rows past `out`, columns past `in`) and no `-128`.
fn check_packed(part: Part, index: usize, packed: &[i8], out: usize, inp: usize) -> Result<(), LoadError> {
    if let Some(i) = packed.iter().position(|&w| w == i8::MIN) {
        return Err(invalid(part, index, Problem::WeightValue { index: u32s(i) }));
    }
    let groups = inp.div_ceil(K_GROUP);
    if groups == 0 {
        return Ok(());
    }
    for (p, panel) in packed.chunks_exact(groups * GROUP_BYTES).enumerate() {
        for (g, group) in panel.chunks_exact(GROUP_BYTES).enumerate() {
            for (r, lane) in group.chunks_exact(K_GROUP).enumerate() {
                for (j, &w) in lane.iter().enumerate() {
                    let pad = p * PANEL_ROWS + r >= out || g * K_GROUP + j >= inp;
                    if pad && w != 0 {
                        return Err(invalid(part, index, Problem::Padding));
                    }
                }
            }
        }
    }
    Ok(())
}

/// Checks one dense layer; `inp` is the width the previous stage produces, `out` the width the
/// next stage needs (if fixed). Returns the output width.
fn check_dense(
    part: Part,
    index: usize,
    d: &ArchivedDense<'_>,
    inp: usize,
    out: Option<usize>,
    limits: &Limits,
) -> Result<usize, LoadError> {
    let v = dense(d, false);
    if v.in_dim != inp {
        return Err(invalid(part, index, Problem::InDim { expected: u32s(inp), found: u32s(v.in_dim) }));
    }
    if let Some(o) = out
        && v.out_dim != o
    {
        return Err(invalid(part, index, Problem::OutDim { expected: u32s(o), found: u32s(v.out_dim) }));
    }
    check_width(part, index, v.in_dim, limits)?;
    check_width(part, index, v.out_dim, limits)?;
    let o = v.out_dim;
    check_len(part, index, Tensor::Weights, v.weights.len(), weights_len(o, v.in_dim))?;
    check_len(part, index, Tensor::Bias, v.bias.len(), o)?;
    check_len(part, index, Tensor::WeightSums, v.weight_sums.len(), o)?;
    check_len(part, index, Tensor::Multiplier, v.multiplier.len(), o)?;
    check_len(part, index, Tensor::Shift, v.shift.len(), o)?;
    check_requant(part, index, v.multiplier, v.shift)?;
    check_packed(part, index, v.weights, o, v.in_dim)?;
    // Everything the kernel's own check covers is checked above except the row sums.
    if !v.is_consistent() {
        return Err(invalid(part, index, Problem::WeightSums));
    }
    Ok(o)
}

fn check_mlp(
    part: Part,
    layers: &[ArchivedDense<'_>],
    mut width: usize,
    out: Option<usize>,
    tmp_width: &mut usize,
    limits: &Limits,
) -> Result<usize, LoadError> {
    if layers.is_empty() {
        return Err(invalid(part, 0, Problem::Empty));
    }
    let last = layers.len() - 1;
    for (i, d) in layers.iter().enumerate() {
        width = check_dense(part, i, d, width, if i == last { out } else { None }, limits)?;
        *tmp_width = (*tmp_width).max(width);
    }
    Ok(width)
}

fn check_lstm(
    part: Part,
    index: usize,
    l: &ArchivedLstm<'_>,
    inp: usize,
    limits: &Limits,
) -> Result<usize, LoadError> {
    let v = lstm(l);
    if v.input_dim != inp {
        return Err(invalid(part, index, Problem::InDim { expected: u32s(inp), found: u32s(v.input_dim) }));
    }
    check_width(part, index, v.hidden, limits)?;
    check_dense(part, index, &l.gates, inp + v.hidden, Some(4 * v.hidden), limits)?;
    Ok(v.hidden)
}

fn check_inputs(part: Part, q: &[ArchivedInputQuant], n: usize, symmetric: bool) -> Result<(), LoadError> {
    check_len(part, 0, Tensor::Entries, q.len(), n)?;
    for (i, f) in q.iter().enumerate() {
        let (c, s, lo, hi) =
            (f.centre.to_native(), f.inv_scale.to_native(), f.lo.to_native(), f.hi.to_native());
        if !(c.is_finite() && s.is_finite() && s > 0.0 && lo.is_finite() && hi.is_finite()) {
            return Err(invalid(part, i, Problem::NotFinite { index: u32s(i) }));
        }
        if lo > hi || (symmetric && c != 0.0) {
            return Err(invalid(part, i, Problem::Range { index: u32s(i) }));
        }
    }
    Ok(())
}

fn check_range(part: Part, value: usize, min: usize, max: usize) -> Result<(), LoadError> {
    if value < min {
        return Err(invalid(part, 0, Problem::TooSmall { value: u32s(value), min: u32s(min) }));
    }
    if value > max {
        return Err(invalid(part, 0, Problem::TooLarge { value: u32s(value), max: u32s(max) }));
    }
    Ok(())
}

fn validate(header: &Header, m: &ArchivedModel<'_>, limits: &Limits) -> Result<Shape, LoadError> {
    let d = &header.dims;
    let cfg = &header.config;
    let (obs, action, latent) = (d.obs as usize, d.action as usize, d.latent as usize);
    let (history, z, modes) = (d.history as usize, d.z as usize, d.prior_modes as usize);
    let (pmodes, window) = (d.policy_modes as usize, d.classifier_window as usize);
    for (i, w) in [obs, action, latent, history, z, modes, pmodes, window].into_iter().enumerate() {
        check_width(Part::Dims, i, w, limits)?;
    }
    // Draw counts per (tick, future, step, purpose) are bounded by the PRNG layout.
    check_range(Part::Dims, z, 1, MAX_DRAWS as usize)?;
    let futures = cfg.futures as usize;
    let horizon = cfg.horizon as usize;
    check_range(Part::Futures, futures, 1, limits.max_futures as usize)?;
    // The PRNG counter packs the step in 24 bits; the limits are far below.
    check_range(Part::Horizon, horizon, 1, limits.max_horizon as usize)?;
    // Work units of a tick, N (l + 2), are counted in u32.
    if futures.saturating_mul(horizon.saturating_add(2)) > u32::MAX as usize {
        return Err(invalid(Part::Horizon, 0, Problem::TooLarge { value: u32s(horizon), max: u32::MAX }));
    }
    let lookahead = cfg.classifier_lookahead as usize;
    check_range(Part::Lookahead, lookahead, 1, horizon.min(window))?;
    let bank = header.bank_size as usize;
    check_range(Part::Bank, bank, 1, limits.max_bank as usize)?;
    check_range(Part::KnnK, cfg.knn_k as usize, 1, KNN_MAX_K.min(bank))?;
    check_range(Part::Smoothing, cfg.ood_smoothing as usize, 1, SMOOTHING_CAPACITY)?;
    check_range(Part::Gate, cfg.gate_window as usize, 1, GATE_CAPACITY)?;
    check_range(Part::Gate, cfg.gate_count as usize, 1, cfg.gate_window as usize)?;
    if !(cfg.ood_threshold.is_finite() && cfg.failure_threshold.is_finite()) {
        return Err(invalid(Part::Thresholds, 0, Problem::NotFinite { index: 0 }));
    }

    // Inputs.
    let key_sum = m.obs_keys.iter().fold(0usize, |s, k| s.saturating_add(k.width.to_native() as usize));
    if m.obs_keys.is_empty() || m.obs_keys.iter().any(|k| k.width.to_native() == 0) {
        return Err(invalid(Part::ObsKeys, 0, Problem::Empty));
    }
    if key_sum != obs {
        return Err(invalid(Part::ObsKeys, 0, Problem::OutDim { expected: u32s(obs), found: u32s(key_sum) }));
    }
    check_inputs(Part::Observation, &m.observation, obs, false)?;
    check_inputs(Part::Action, &m.action, action, true)?;
    let ls = m.latent_scale.to_native();
    if !(ls.is_finite() && ls > 0.0) {
        return Err(invalid(Part::LatentScale, 0, Problem::NotFinite { index: 0 }));
    }

    let mut tmp = latent.max(CLASSES);
    // Encoder.
    check_mlp(Part::Encoder, &m.encoder.layers, obs, Some(latent), &mut tmp, limits)?;

    // Dynamics.
    let dy = &m.dynamics;
    let cond = history.checked_add(1).and_then(|h| h.checked_mul(latent)).unwrap_or(usize::MAX);
    let dec_in = cond.saturating_add(z);
    check_width(Part::Dims, 0, dec_in, limits)?;
    check_dense(Part::ActionEmbed, 0, &dy.action_embed, action, Some(latent), limits)?;
    let prior_out = if dy.prior.is_empty() {
        cond
    } else {
        check_mlp(Part::Prior, &dy.prior, cond, None, &mut tmp, limits)?
    };
    let head_out = modes.saturating_add(modes.saturating_mul(z).saturating_mul(2));
    check_dense(Part::PriorHead, 0, &dy.prior_head, prior_out, Some(head_out), limits)?;
    tmp = tmp.max(head_out);
    check_len(Part::PriorModeTable, 0, Tensor::Table, dy.prior_mode_table.len(), MODE_TABLE_LEN)?;
    check_requant(Part::PriorZ, 0, &[dy.z_multiplier.to_native()], &[dy.z_shift])?;
    let dec_hidden = check_dense(Part::DecoderIn, 0, &dy.decoder_in, dec_in, None, limits)?;
    tmp = tmp.max(dec_hidden);
    for (i, b) in dy.decoder_blocks.iter().enumerate() {
        let mid = check_dense(Part::DecoderBlockFirst, i, &b.first, dec_hidden, None, limits)?;
        tmp = tmp.max(mid);
        check_dense(Part::DecoderBlockSecond, i, &b.second, mid, Some(dec_hidden), limits)?;
        let n = layer_norm(&b.norm);
        if n.dim != dec_hidden {
            return Err(invalid(
                Part::DecoderBlockNorm,
                i,
                Problem::InDim { expected: u32s(dec_hidden), found: u32s(n.dim) },
            ));
        }
        check_len(Part::DecoderBlockNorm, i, Tensor::Multiplier, n.multiplier.len(), n.dim)?;
        check_len(Part::DecoderBlockNorm, i, Tensor::Shift, n.shift.len(), n.dim)?;
        check_len(Part::DecoderBlockNorm, i, Tensor::Bias, n.bias.len(), n.dim)?;
        // LayerNorm multipliers may be negative or 0 (the sign and zero of gamma): only shifts.
        if let Some(c) = n.shift.iter().position(|s| !(SHIFT_MIN..=SHIFT_MAX).contains(s)) {
            return Err(invalid(Part::DecoderBlockNorm, i, Problem::Shift { channel: u32s(c) }));
        }
        if !n.is_consistent() {
            return Err(invalid(Part::DecoderBlockNorm, i, Problem::Empty));
        }
    }
    check_dense(Part::DecoderOut, 0, &dy.decoder_out, dec_hidden, Some(latent), limits)?;

    // Policy.
    let p = &m.policy;
    if p.lstm.is_empty() {
        return Err(invalid(Part::PolicyLstm, 0, Problem::Empty));
    }
    let mut width = latent;
    let mut policy_hidden_sum = 0usize;
    let mut lstm_scr = 0usize;
    for (i, l) in p.lstm.iter().enumerate() {
        let h = check_lstm(Part::PolicyLstm, i, l, width, limits)?;
        lstm_scr = lstm_scr.max(lstm_scratch_len(futures, width, h));
        policy_hidden_sum = policy_hidden_sum.saturating_add(h);
        width = h;
    }
    let ph_out = pmodes.saturating_mul(action).saturating_add(pmodes);
    check_dense(Part::PolicyHead, 0, &p.head, width, Some(ph_out), limits)?;
    tmp = tmp.max(ph_out);
    check_len(Part::PolicyModeTable, 0, Tensor::Table, p.mode_table.len(), MODE_TABLE_LEN)?;
    check_requant(Part::PolicyAction, 0, &[p.q11_multiplier.to_native()], &[p.q11_shift])?;
    check_len(Part::PolicyAction, 0, Tensor::Multiplier, p.action_multiplier.len(), action)?;
    check_len(Part::PolicyAction, 0, Tensor::Shift, p.action_shift.len(), action)?;
    check_requant(Part::PolicyAction, 0, native_i32(&p.action_multiplier), &p.action_shift)?;

    // Classifier.
    let c = &m.classifier;
    if c.forward.is_empty() {
        return Err(invalid(Part::ClassifierForward, 0, Problem::Empty));
    }
    if c.forward.len() != c.backward.len() {
        return Err(invalid(Part::ClassifierBackward, 0, Problem::Mismatch));
    }
    let mut width = latent + action;
    let mut cls_hidden_max = 0usize;
    for (i, (f, b)) in c.forward.iter().zip(c.backward.iter()).enumerate() {
        let hf = check_lstm(Part::ClassifierForward, i, f, width, limits)?;
        let hb = check_lstm(Part::ClassifierBackward, i, b, width, limits)?;
        if hf != hb {
            return Err(invalid(Part::ClassifierBackward, i, Problem::Mismatch));
        }
        lstm_scr = lstm_scr.max(lstm_scratch_len(futures, width, hf));
        cls_hidden_max = cls_hidden_max.max(hf);
        width = 2 * hf;
    }
    let feature = width;
    check_mlp(Part::ClassifierHead, &c.head, feature, Some(CLASSES), &mut tmp, limits)?;

    // Bank.
    let b = knn_bank(&m.bank);
    if b.count != bank {
        return Err(invalid(
            Part::Bank,
            0,
            Problem::Len { tensor: Tensor::Entries, expected: u32s(bank), found: u32s(b.count) },
        ));
    }
    if b.dim != latent {
        return Err(invalid(Part::Bank, 0, Problem::InDim { expected: u32s(latent), found: u32s(b.dim) }));
    }
    check_len(Part::Bank, 0, Tensor::Weights, b.vectors.len(), weights_len(bank, latent))?;
    check_len(Part::Bank, 0, Tensor::WeightSums, b.sums.len(), bank)?;
    check_len(Part::Bank, 0, Tensor::InvNorm, b.inv_norm.len(), bank)?;
    check_packed(Part::Bank, 0, b.vectors, bank, latent)?;
    // The stored form's inverse norms are below 2^31 / 127 (every stored row has an entry of
    // +-127); the SIMD kNN multiplies them as signed 32-bit values.
    if let Some(i) = b.inv_norm.iter().position(|&v| v > i32::MAX as u32) {
        return Err(invalid(
            Part::Bank,
            0,
            Problem::TooLarge { value: b.inv_norm.get(i).copied().unwrap_or(0), max: i32::MAX as u32 },
        ));
    }
    if !b.is_consistent() {
        return Err(invalid(Part::Bank, 0, Problem::WeightSums));
    }

    let shape = Shape {
        obs,
        action,
        latent,
        history,
        z,
        prior_modes: modes,
        policy_modes: pmodes,
        window,
        lookahead,
        futures,
        horizon,
        knn_k: cfg.knn_k as usize,
        smoothing: cfg.ood_smoothing as usize,
        gate_count: cfg.gate_count as usize,
        gate_window: cfg.gate_window as usize,
        bank,
        cond,
        dec_in,
        dec_hidden,
        tmp_width: tmp,
        policy_hidden_sum,
        cls_hidden_max,
        cls_layers: c.forward.len(),
        feature,
        lstm_scratch: lstm_scr,
        history_capacity: history.max(window - lookahead),
    };
    match ScratchLayout::new(&shape).map(|l| l.total) {
        Some(total) if total <= limits.max_scratch_bytes => Ok(shape),
        Some(total) => Err(invalid(
            Part::Scratch,
            0,
            Problem::TooLarge { value: u32s(total), max: u32s(limits.max_scratch_bytes) },
        )),
        None => Err(invalid(
            Part::Scratch,
            0,
            Problem::TooLarge { value: u32::MAX, max: u32s(limits.max_scratch_bytes) },
        )),
    }
}
