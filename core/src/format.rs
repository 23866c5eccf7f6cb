//! The bundle format: the one definition shared by the exporter (writes) and the controller
//! (reads). See `docs/DESIGN.md`, "Bundle file layout".
//!
//! ```text
//! offset 0   magic  b"FSGT"
//!        4   u32 LE header length Lh            (Lh <= MAX_HEADER_LEN)
//!        8   header: postcard(Header), Lh bytes
//!     8+Lh   u32 LE CRC32 (ISO-HDLC) of the header bytes
//!            zero padding to the next multiple of 16
//!     P      payload: rkyv 0.8 archive of `Model`, exactly `payload_len` bytes, CRC32 in the header
//! ```
//!
//! The file ends exactly at the end of the payload. The payload is an rkyv archive built with the
//! workspace-pinned features `little_endian` and `pointer_width_32` on both sides, so the same
//! bytes are read on a 64-bit host and a 32-bit little-endian MCU (rkyv's `unaligned` feature is
//! *not* enabled: the archive needs 16-byte alignment, which the layout guarantees relative to the
//! file start; see [`crate::bundle::AlignedBundle`]).
//!
//! The payload types borrow their tensors (`&'a [T]` archived via
//! [`rkyv::with::InlineAsBox`]) so the exporter builds a [`Model`] over its own `Vec`s and
//! serializes it with std (`rkyv::to_bytes::<rkyv::rancor::Error>(&model)`), then calls
//! [`write_bundle`]. The controller reads the archived form (`ArchivedModel`) in place.
//!
//! ## Quantized conventions the exporter must follow (the tick relies on them)
//! - Every [`Dense`] layer: `y_o = clamp(requantize(b_o + sum_i W_oi x_i, m_o, shift_o))` with the
//!   weights in the kernels' stored form (`kernels::weights_len` bytes, written by the
//!   exporter's `prepare::pack_weights`; `prepare::` below is `foresight_export::prepare`), the
//!   output clamped to `[0, 127]` after a ReLU and `[-128, 127]` otherwise. Which layers have a
//!   ReLU is fixed by the structure (documented on each field), not stored.
//! - Observation feature `i`: trusted iff finite and `lo_i <= x <= hi_i`; quantized as
//!   `q = clamp(floor((x - centre_i) * inv_scale_i + 0.5), -127, 127)` (each f32 operation rounded
//!   to nearest, no fused multiply-add): the encoder's first layer has the per-feature scales and
//!   the centres folded in. Actions likewise with centre 0 (symmetric).
//! - All latents (encoder output, decoder output, action embedding, `z`) are int8 at the one
//!   latent scale [`Model::latent_scale`].

use rkyv::with::InlineAsBox;
use rkyv::{Archive, Serialize as RkyvSerialize};
use serde::{Deserialize, Serialize};

use crate::config::MonitorConfig;

/// The first four bytes of every bundle.
pub const MAGIC: [u8; 4] = *b"FSGT";
/// The format version this build reads and writes. Bump on any change to [`Header`] or [`Model`].
pub const FORMAT_VERSION: u16 = 5;
/// Alignment of the payload inside the file, and the alignment the whole file must be loaded at.
pub const PAYLOAD_ALIGN: usize = 16;
/// Upper bound on the encoded header length (the real header is well under 100 bytes).
pub const MAX_HEADER_LEN: usize = 256;
/// Entries of a mode-weight table (`prepare::mode_weight_table`).
pub const MODE_TABLE_LEN: usize = 256;
/// Classes of the failure classifier: normal, failure (pre-intervention), intervention.
pub const CLASSES: usize = 3;
/// The classifier class whose argmax counts as a failure vote.
pub const FAILURE_CLASS: usize = 1;
/// Deepest tree of a [`FailureTrees`] head.
pub const MAX_TREE_DEPTH: u32 = 10;
/// Most trees of a [`FailureTrees`] head.
pub const MAX_TREES: u32 = 4096;
/// Most real pairs a [`FailureTrees`] view may ask the history to hold
/// ([`FailureTrees::history`]).
pub const MAX_VIEW_HISTORY: u32 = 256;
/// Largest `|leaf|` and `|bias|` of a [`FailureTrees`] head (Q16): with [`MAX_TREES`] trees the
/// sum stays far inside `i64`, and inside `i32` for any head of up to 64 trees.
pub const MAX_TREE_VALUE: i32 = 1 << 24;
/// A split's second cell when its value is the first cell alone.
pub const NO_CELL: u32 = u32::MAX;

/// Network sizes recorded in the header (and checked against the payload at load).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Dims {
    /// Observation width `D` (sum of the observation key widths).
    pub obs: u16,
    /// Action width `A`.
    pub action: u16,
    /// Latent width `E`.
    pub latent: u16,
    /// Latent history length `H` of the dynamics condition.
    pub history: u16,
    /// Width `Z` of the dynamics noise `z`.
    pub z: u16,
    /// Modes `M` of the dynamics prior.
    pub prior_modes: u16,
    /// Modes `Mp` of the policy head.
    pub policy_modes: u16,
    /// Classifier window `W`.
    pub classifier_window: u16,
}

/// The postcard-encoded bundle header. `format_version` must stay the first field: the loader
/// decodes it alone before the rest, so a future header change still reports a version error.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Header {
    pub format_version: u16,
    pub dims: Dims,
    pub config: MonitorConfig,
    /// Number of vectors in the demo bank.
    pub bank_size: u32,
    /// Exact payload length in bytes.
    pub payload_len: u32,
    /// CRC32 (ISO-HDLC) of the payload bytes.
    pub payload_crc: u32,
}

/// Why [`encode_header`] or [`write_bundle`] could not write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum WriteError {
    /// The header does not encode into [`MAX_HEADER_LEN`] bytes.
    HeaderTooLong,
    /// The output slice is shorter than [`bundle_len`].
    OutputTooSmall { needed: u32 },
    /// The payload is longer than `u32::MAX` bytes.
    PayloadTooLong,
}

/// CRC32 with the ISO-HDLC parameters (the zlib / PNG CRC). Cost: one table lookup per byte.
pub fn crc32(bytes: &[u8]) -> u32 {
    const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);
    CRC.checksum(bytes)
}

/// Encodes `header` with postcard into `out`, returning the number of bytes written.
pub fn encode_header(header: &Header, out: &mut [u8]) -> Result<usize, WriteError> {
    let mut buf = [0u8; MAX_HEADER_LEN];
    let n = postcard::to_slice(header, &mut buf).map_err(|_| WriteError::HeaderTooLong)?.len();
    let dst = out.get_mut(..n).ok_or(WriteError::OutputTooSmall { needed: n as u32 })?;
    dst.copy_from_slice(buf.get(..n).unwrap_or(&[]));
    Ok(n)
}

/// Offset of the payload in a bundle whose encoded header is `header_len` bytes.
pub const fn payload_offset(header_len: usize) -> usize {
    (12 + header_len).div_ceil(PAYLOAD_ALIGN) * PAYLOAD_ALIGN
}

/// Exact length of the bundle [`write_bundle`] writes for `header` and `payload`. Like
/// `write_bundle` it fills in the payload's length and CRC first: postcard encodes both as
/// varints, so the header's length (and the padding after it) depends on their values.
pub fn bundle_len(header: &Header, payload: &[u8]) -> Result<usize, WriteError> {
    let mut header = *header;
    header.payload_len = u32::try_from(payload.len()).map_err(|_| WriteError::PayloadTooLong)?;
    header.payload_crc = crc32(payload);
    let mut buf = [0u8; MAX_HEADER_LEN];
    let n = encode_header(&header, &mut buf)?;
    Ok(payload_offset(n) + payload.len())
}

/// Writes a complete bundle (magic, header, header CRC, padding, payload) into `out` and returns
/// its length. `header.payload_len` and `header.payload_crc` are overwritten from `payload`, so a
/// written bundle is always self-consistent. The payload is copied to offset
/// [`payload_offset`], a multiple of 16: load the result at a 16-aligned address.
pub fn write_bundle(header: &Header, payload: &[u8], out: &mut [u8]) -> Result<usize, WriteError> {
    let mut header = *header;
    header.payload_len = u32::try_from(payload.len()).map_err(|_| WriteError::PayloadTooLong)?;
    header.payload_crc = crc32(payload);
    let mut hbuf = [0u8; MAX_HEADER_LEN];
    let hlen = encode_header(&header, &mut hbuf)?;
    let hbytes = hbuf.get(..hlen).unwrap_or(&[]);
    let start = payload_offset(hlen);
    let total = start + payload.len();
    let needed = u32::try_from(total).unwrap_or(u32::MAX);
    let out = out.get_mut(..total).ok_or(WriteError::OutputTooSmall { needed })?;
    out.fill(0);
    let (prefix, body) = out.split_at_mut(start);
    let mut w = Cursor { buf: prefix, at: 0 };
    w.put(&MAGIC);
    w.put(&(hlen as u32).to_le_bytes());
    w.put(hbytes);
    w.put(&crc32(hbytes).to_le_bytes());
    body.copy_from_slice(payload);
    Ok(total)
}

struct Cursor<'b> {
    buf: &'b mut [u8],
    at: usize,
}

impl Cursor<'_> {
    fn put(&mut self, bytes: &[u8]) {
        let end = self.at + bytes.len();
        if let Some(dst) = self.buf.get_mut(self.at..end) {
            dst.copy_from_slice(bytes);
        }
        self.at = end;
    }
}

// ---------------------------------------------------------------------------------------------
// Payload (rkyv). Field order is part of the format.

/// A fully connected int8 layer, `y = requantize(W x + b)` per output channel.
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug)]
pub struct Dense<'a> {
    pub in_dim: u32,
    pub out_dim: u32,
    /// The weights in the kernels' packed form, `kernels::weights_len(out_dim, in_dim)` bytes
    /// (`prepare::pack_weights`), values in `[-127, 127]`.
    #[rkyv(with = InlineAsBox)]
    pub weights: &'a [i8],
    /// `[out_dim]`, accumulator units (`round(b / t_o)`, observation centres folded in).
    #[rkyv(with = InlineAsBox)]
    pub bias: &'a [i32],
    /// `[out_dim]` row sums of the weights (`prepare::fold_weight_sums`), used by the VNNI paths.
    #[rkyv(with = InlineAsBox)]
    pub weight_sums: &'a [i32],
    /// `[out_dim]` Q31 multipliers in `[2^30, 2^31)`.
    #[rkyv(with = InlineAsBox)]
    pub multiplier: &'a [i32],
    /// `[out_dim]` shifts in `[-30, 31]` (see `kernels::requantize`).
    #[rkyv(with = InlineAsBox)]
    pub shift: &'a [i8],
}

/// An integer LayerNorm over `dim` channels: per-channel gamma/beta folded into a multiplier,
/// shift and output bias by `prepare::layer_norm_fold` (see `kernels::layer_norm_s16`).
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug)]
pub struct LayerNorm<'a> {
    pub dim: u32,
    /// `round(n^3 eps / s_in^2)` (from `prepare::layer_norm_fold`).
    pub eps_term: u64,
    #[rkyv(with = InlineAsBox)]
    pub multiplier: &'a [i32],
    #[rkyv(with = InlineAsBox)]
    pub shift: &'a [i8],
    #[rkyv(with = InlineAsBox)]
    pub bias: &'a [i32],
}

/// One LSTM layer in one direction (gate order `i, f, g, o`): the four gates are one dense layer
/// over `[x, h]` (`4 hidden x (in_dim + hidden)`) requantized to `kernels::GATE_SCALE`, `h` at
/// `kernels::HIDDEN_SCALE` (see `kernels::Kernels::lstm_step_s8`). The exporter folds the input
/// and hidden scales into the gate weights' columns and `b_ih + b_hh` into the bias.
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug)]
pub struct Lstm<'a> {
    pub in_dim: u32,
    pub hidden: u32,
    /// `Linear(in_dim + hidden -> 4 hidden)`, no activation.
    pub gates: Dense<'a>,
}

/// `x = norm(x + ReLU(second(ReLU(first(x)))))`; `second`'s output scale is `x`'s scale.
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug)]
pub struct ResidualBlock<'a> {
    pub first: Dense<'a>,
    pub second: Dense<'a>,
    pub norm: LayerNorm<'a>,
}

/// One observation key of the low-dim vector, in concatenation order.
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug)]
pub struct ObsKey<'a> {
    #[rkyv(with = InlineAsBox)]
    pub name: &'a str,
    pub width: u32,
}

/// Trusted range and quantization of one scalar input (observation feature or action dim).
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug, PartialEq)]
pub struct InputQuant {
    /// Subtracted before scaling (always 0 for actions).
    pub centre: f32,
    /// `1 / scale` of the int8 representation.
    pub inv_scale: f32,
    /// Smallest trusted value (inclusive).
    pub lo: f32,
    /// Largest trusted value (inclusive).
    pub hi: f32,
}

/// Encoder: `layers[0..n-1]` are followed by ReLU, the last is not; output at the latent scale.
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug)]
pub struct Encoder<'a> {
    #[rkyv(with = InlineAsBox)]
    pub layers: &'a [Dense<'a>],
}

/// The dynamics parts used at run time.
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug)]
pub struct Dynamics<'a> {
    /// `Linear(A -> E)`, no activation, output at the latent scale.
    pub action_embed: Dense<'a>,
    /// Prior MLP over the condition `[e_{t-H+1} .. e_t, embed(a)]`, every layer followed by ReLU.
    #[rkyv(with = InlineAsBox)]
    pub prior: &'a [Dense<'a>],
    /// `Linear(-> M + 2 M Z)`, rows `[logits (M) | means (M Z) | std_raw (M Z)]`, no activation.
    /// Logit rows requantize to the scale `prior_mode_table` was made for, mean rows to the
    /// latent scale, std_raw rows to `kernels::STD_RAW_SCALE`.
    pub prior_head: Dense<'a>,
    /// `[256]`, `prepare::mode_weight_table(prior logit scale)`.
    #[rkyv(with = InlineAsBox)]
    pub prior_mode_table: &'a [u32],
    /// `(multiplier, shift)` of `kernels::STD_EPS_SCALE / latent_scale` (`kernels::sample_z_s8`).
    pub z_multiplier: i32,
    pub z_shift: i8,
    /// `Linear([c, z] -> hidden)`, no activation.
    pub decoder_in: Dense<'a>,
    #[rkyv(with = InlineAsBox)]
    pub decoder_blocks: &'a [ResidualBlock<'a>],
    /// `Linear(hidden -> E)`, no activation, output at the latent scale.
    pub decoder_out: Dense<'a>,
}

/// The policy: LSTM stack over latents and the GMM head rows imagination needs.
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug)]
pub struct Policy<'a> {
    #[rkyv(with = InlineAsBox)]
    pub lstm: &'a [Lstm<'a>],
    /// `Linear(Hp -> Mp A + Mp)`, rows `[means (Mp A, mode-major) | logits (Mp)]` (the trained
    /// head's `scales_raw` rows are dropped at export). Mean rows requantize to the kernels' tanh
    /// input scale, logit rows to the scale `mode_table` was made for. No activation.
    pub head: Dense<'a>,
    /// `[256]`, `prepare::mode_weight_table(policy logit scale)`.
    #[rkyv(with = InlineAsBox)]
    pub mode_table: &'a [u32],
    /// `(multiplier, shift)` of `mean_scale * 2^11` (head means to the Q11 tanh input,
    /// `kernels::ModeActionParams`).
    pub q11_multiplier: i32,
    pub q11_shift: i8,
    /// `[A]` requantization of `tanh(mean)` (Q15) into the action int8 representation
    /// (`2^-15 / action_scale_d`).
    #[rkyv(with = InlineAsBox)]
    pub action_multiplier: &'a [i32],
    #[rkyv(with = InlineAsBox)]
    pub action_shift: &'a [i8],
}

/// The bidirectional LSTM classifier and its head.
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug)]
pub struct Classifier<'a> {
    #[rkyv(with = InlineAsBox)]
    pub forward: &'a [Lstm<'a>],
    #[rkyv(with = InlineAsBox)]
    pub backward: &'a [Lstm<'a>],
    /// MLP over `[fwd_out_{W-1}, bwd_out_0]`, ReLU after all but the last layer, last out = 3.
    #[rkyv(with = InlineAsBox)]
    pub head: &'a [Dense<'a>],
}

/// The demo latent bank in the kNN kernel's stored form (`kernels::KnnBank`,
/// `prepare::bank_vector`): each vector scaled to the full int8 range and packed like dense
/// weights (`out_dim = count`, `in_dim = dim`), with row sums and inverse norms.
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug)]
pub struct Bank<'a> {
    pub count: u32,
    pub dim: u32,
    /// `kernels::weights_len(count, dim)` bytes.
    #[rkyv(with = InlineAsBox)]
    pub vectors: &'a [i8],
    /// `[count]` row sums (`prepare::fold_weight_sums`).
    #[rkyv(with = InlineAsBox)]
    pub sums: &'a [i32],
    /// `[count]` `round(2^31 / |stored row|)`.
    #[rkyv(with = InlineAsBox)]
    pub inv_norm: &'a [u32],
}

/// The failure head as boosted trees over a future's view (when `count > 0` it votes in place of
/// the BiLSTM [`Classifier`], which stays in the payload unused).
///
/// A future's view is the whole real history, `R = max(H, W - C, history)` pairs (oldest first,
/// the present last), then the future's imagined pairs `1..=C` of the classifier's window, each
/// `E + A` int8 cells (latent, then action); cell `j (E + A) + c` is column `c` of pair `j`. The
/// view reaches as far back as the history does (format 3; format 2's head read the classifier's
/// `W - C` real pairs only), so the trees can compare the present with any lag the history holds;
/// [`FailureTrees::history`] makes the history longer than the networks need (format 4), so that
/// the trees can see a stop that lasts longer than the dynamics' condition. While the episode has
/// fewer than `R` pairs, the older pairs of the view read the episode's first pair (a lag
/// reaching before the start compares the present with where the episode began).
/// After the `(R + C) (E + A)` pair cells, the view holds the same `R` real steps' quantized
/// observations, `D` int8 cells each (format 5): cell `(R + C) (E + A) + j D + c` is feature `c`
/// of the observation of real pair `j`, read the same way (oldest first, the first observation
/// for steps before the episode's start). The encoder compresses an observation into `E` cells;
/// a hand or an object that has stopped moving shows in its own coordinates.
/// Every tree is complete, of depth [`FailureTrees::depth`] `D`: `2^D - 1` splits in heap order (the
/// children of split `i` are `2 i + 1` and `2 i + 2`), then `2^D` leaves. A split's value is
/// `cell[a] - cell[b]` (or `cell[a]` when `b` is [`NO_CELL`]), an exact integer in `[-255, 255]`;
/// the walk goes right iff the value is above the split's threshold. A future votes failure iff
/// `bias + sum of its leaves > 0` (Q16 logit). The walk is branch-free and always `D` splits deep,
/// so every tick compares the same number of cells. Padding splits compare a cell with itself
/// (value 0) against threshold 0 and always go left; the exporter fills both subtrees' leaves.
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug)]
pub struct FailureTrees<'a> {
    /// Trees (0: no tree head).
    pub count: u32,
    /// Real pairs the history holds at least, `0..=MAX_VIEW_HISTORY` (0, or anything up to
    /// `max(H, W - C)`: what the networks need). Kept with `count == 0` too, so that the views a
    /// head is fitted on come from the bundle that will carry it.
    pub history: u32,
    /// `D`, `1..=MAX_TREE_DEPTH` when `count > 0`.
    pub depth: u32,
    /// `[count x (2^D - 1) x 2]` the cells `a, b` of each split.
    #[rkyv(with = InlineAsBox)]
    pub cells: &'a [u32],
    /// `[count x (2^D - 1)]` thresholds.
    #[rkyv(with = InlineAsBox)]
    pub thresholds: &'a [i32],
    /// `[count x 2^D]` leaf values, Q16 logit.
    #[rkyv(with = InlineAsBox)]
    pub leaves: &'a [i32],
    /// The ensemble's base logit (Q16), the calibration's offset included.
    pub bias: i32,
}

impl FailureTrees<'_> {
    /// The Q16 logit of one window, `cell(k)` reading its cell `k` ([`NO_CELL`] reads 0): the
    /// bias plus the leaf each tree's `depth`-split walk reaches, with no branch on the values
    /// (`i = 2 i + 1 + (value > threshold)`). The core's vote and the exporter's reference both
    /// sum with this one walk. An index past a slice (a head the loader refuses) reads 0, so it
    /// never panics. O(count x depth).
    pub fn logit_q16(&self, cell: impl Fn(u32) -> i32) -> i64 {
        let depth = self.depth.min(31);
        let splits = (1usize << depth) - 1;
        let value = |k: u32| if k == NO_CELL { 0 } else { cell(k) };
        let at = |k: usize| self.cells.get(k).copied().unwrap_or(NO_CELL);
        let mut sum = i64::from(self.bias);
        for tree in 0..self.count as usize {
            let base = tree * splits;
            let mut i = 0usize;
            for _ in 0..depth {
                let n = base + i;
                let v = value(at(2 * n)) - value(at(2 * n + 1));
                i = 2 * i + 1 + usize::from(v > self.thresholds.get(n).copied().unwrap_or(0));
            }
            sum += i64::from(self.leaves.get(tree * (splits + 1) + i - splits).copied().unwrap_or(0));
        }
        sum
    }
}

/// The bundle payload: every weight, quantization parameter, trusted range and the demo bank.
#[derive(Archive, RkyvSerialize, Clone, Copy, Debug)]
pub struct Model<'a> {
    #[rkyv(with = InlineAsBox)]
    pub obs_keys: &'a [ObsKey<'a>],
    /// `[D]`, one per observation feature, in key order.
    #[rkyv(with = InlineAsBox)]
    pub observation: &'a [InputQuant],
    /// `[A]`, `centre` must be 0.
    #[rkyv(with = InlineAsBox)]
    pub action: &'a [InputQuant],
    /// The one scale of every int8 latent.
    pub latent_scale: f32,
    pub encoder: Encoder<'a>,
    pub dynamics: Dynamics<'a>,
    pub policy: Policy<'a>,
    pub classifier: Classifier<'a>,
    pub bank: Bank<'a>,
    /// The tree head (`count == 0`: the [`Classifier`] votes).
    pub failure_trees: FailureTrees<'a>,
}
