//! Quantization: a [`FloatModel`](crate::FloatModel) and its [`Calibration`](crate::Calibration)
//! to the core's int8 payload, by the one rule of `docs/DESIGN.md` ("Quantization").
//!
//! Every dense layer goes through [`quantize_dense`]: each input column's scale (and constant
//! offset) is folded into the float weights (`W'_oi = W_oi s_in_i`, `b'_o = b_o + sum_i W_oi
//! c_i`), then per output row `t_o = max_i |W'_oi| / 127`, `q = round(W' / t_o)`, bias
//! `round(b' / t_o)` in accumulator units and the requantization `(m_o, shift_o)` of `t_o / s_out_o`
//! via [`prepare::quantize_multiplier`](crate::prepare::quantize_multiplier). The owned result ([`QDense`]) keeps the scales it was
//! made for, so the parity report can dequantize any layer's output.
//!
//! Scales (`s` = activation scale, range / 127 from calibration unless fixed):
//! - observation feature `i`: centre and half-width of the trusted range (`s_i = half / 127`);
//!   the encoder's first layer folds `s_i / std_i` and `(centre_i - mean_i) / std_i`;
//! - action dimension `d`: symmetric, `max(|trusted|, imagined) / 127`;
//! - one latent scale for encoder outputs, action embedding, prior means (so `z`) and decoder
//!   outputs;
//! - the decoder's residual stream has one scale per block boundary; block `i`'s `second` writes at
//!   the stream scale of its input, its LayerNorm at the next one;
//! - LSTM gates at `kernels::GATE_SCALE`, `h` at `kernels::HIDDEN_SCALE` (fixed);
//! - prior `std_raw` at `kernels::STD_RAW_SCALE` (fixed), prior and policy logits at their
//!   calibrated scales with the matching `prepare::mode_weight_table`;
//! - policy means at their calibrated scale (capped at 8: `tanh(8) = 1 - 2e-7`).
//!
//! - [`rule`]: the rule itself, one dense layer (or LSTM gate layer) at a time.
//! - [`layers`]: the owned quantized layers ([`QDense`], [`QLstm`], [`QLayerNorm`], [`QBlock`]).
//! - [`model`]: [`quantize`], every network of a [`FloatModel`](crate::FloatModel) at its scales, into a
//!   [`QuantModel`].
//! - [`serialize`]: [`QuantModel`] to the rkyv payload and the bundle file.
//! - [`trees`]: the tree head, trained trees frozen into the core's fixed-depth form.

pub mod layers;
pub mod model;
pub mod rule;
pub mod serialize;
pub mod trees;

use foresight_core::format;

pub use crate::aligned::AlignedBytes;
pub use layers::{QBlock, QDense, QLayerNorm, QLstm};
pub use model::{QuantModel, quantize};
pub use rule::{POLICY_MEAN_CAP, quantize_dense, requant_params};
pub use trees::{QTrees, TreeNode, freeze_trees};

/// Why quantization failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QuantizeError {
    #[error(transparent)]
    Shape(#[from] crate::float_model::ShapeError),
    #[error("{0} does not fit the bundle format (u16 dimension or u32 size)")]
    TooLarge(&'static str),
    #[error("layer norm {0}: could not fold the parameters")]
    LayerNorm(usize),
    #[error("demo bank is empty or has the wrong width")]
    Bank,
    #[error("serialization: {0}")]
    Serialize(String),
    #[error("bundle: {0:?}")]
    Write(format::WriteError),
}
