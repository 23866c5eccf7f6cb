//! `foresight inspect BUNDLE`: what a bundle holds and whether it loads. The CLI (host-tools)
//! prints [`InspectReport`] or [`InspectError`] (both `Display`) and exits non-zero on the error.
//! Any bytes are accepted: a corrupt or truncated file gives an error naming what failed, never a
//! panic (the core's `Bundle::load` validates completely; this module only reads what it
//! accepted, plus the header of a rejected file when that much is intact).

use std::fmt;

use foresight_core::bundle::{Bundle, LoadError, Part, Problem};
use foresight_core::format::{ArchivedDense, ArchivedLstm, Header, MAGIC, MAX_HEADER_LEN, crc32};
use foresight_core::monitor::Monitor;

use crate::quantize::AlignedBytes;

/// One layer: name, input and output width.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct LayerShape {
    pub name: String,
    pub in_dim: usize,
    pub out_dim: usize,
}

/// What `foresight inspect` prints for a bundle that loads.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct InspectReport {
    #[serde(skip)]
    pub header: Header,
    pub obs_keys: Vec<(String, u32)>,
    pub layers: Vec<LayerShape>,
    /// Weights and biases (unpadded), LayerNorm parameters, bank values.
    pub parameters: usize,
    pub bank_size: usize,
    pub bundle_bytes: usize,
    pub scratch_bytes: usize,
    /// Multiply-adds of one full tick (unpadded layer shapes).
    pub macs_per_tick: u64,
    pub latent_scale: f32,
    /// Both CRCs matched (header and payload).
    pub checksum_ok: bool,
    /// The core's structural and semantic validation passed.
    pub validation_ok: bool,
}

/// Why a bundle does not load, with its header if that much of the file is intact.
#[derive(Clone, Debug, PartialEq)]
pub struct InspectError {
    pub error: LoadError,
    pub header: Option<Header>,
    pub bundle_bytes: usize,
}

impl std::error::Error for InspectError {}

/// A sentence for each load error.
pub fn describe(e: &LoadError) -> String {
    match *e {
        LoadError::Truncated { needed, found } => {
            format!("truncated: needs at least {needed} bytes, file has {found}")
        }
        LoadError::BadMagic => "not a Foresight bundle (bad magic, expected \"FSGT\")".into(),
        LoadError::HeaderTooLong { len } => {
            format!("header length {len} exceeds the maximum {MAX_HEADER_LEN}")
        }
        LoadError::HeaderCrc { stored, computed } => {
            format!("checksum FAILED: header CRC32 stored {stored:#010x}, computed {computed:#010x}")
        }
        LoadError::Version { found, expected } => {
            format!("format version {found}, this build reads version {expected}")
        }
        LoadError::HeaderDecode => "header does not decode".into(),
        LoadError::Padding => "non-zero padding between header and payload".into(),
        LoadError::TrailingBytes { expected, found } => {
            format!("{found} bytes, but the bundle ends at {expected}")
        }
        LoadError::Misaligned { offset } => format!("buffer misaligned by {offset} bytes (needs 16)"),
        LoadError::PayloadCrc { stored, computed } => {
            format!("checksum FAILED: payload CRC32 stored {stored:#010x}, computed {computed:#010x}")
        }
        LoadError::Archive => "checksum ok; validation FAILED: the payload is not a valid archive".into(),
        LoadError::Invalid { part, index, problem } => {
            format!(
                "checksum ok; validation FAILED: {} [{index}]: {}",
                part_name(part),
                problem_text(problem)
            )
        }
    }
}

fn part_name(p: Part) -> String {
    format!("{p:?}")
}

fn problem_text(p: Problem) -> String {
    match p {
        Problem::InDim { expected, found } => format!("input width {found}, expected {expected}"),
        Problem::OutDim { expected, found } => format!("output width {found}, expected {expected}"),
        Problem::Len { tensor, expected, found } => format!("{tensor:?} length {found}, expected {expected}"),
        other => format!("{other:?}"),
    }
}

impl fmt::Display for InspectError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "bundle rejected ({} bytes): {}", self.bundle_bytes, describe(&self.error))?;
        match &self.header {
            Some(h) => write!(f, "header (intact): {}", header_line(h)),
            None => write!(f, "header: unreadable"),
        }
    }
}

fn header_line(h: &Header) -> String {
    let d = &h.dims;
    format!(
        "version {}, D={} A={} E={} H={} Z={} M={} Mp={} W={}, bank {}, payload {} bytes (crc {:#010x})",
        h.format_version,
        d.obs,
        d.action,
        d.latent,
        d.history,
        d.z,
        d.prior_modes,
        d.policy_modes,
        d.classifier_window,
        h.bank_size,
        h.payload_len,
        h.payload_crc
    )
}

/// The header of a file whose magic, header length and header CRC are intact.
fn intact_header(bytes: &[u8]) -> Option<Header> {
    if bytes.get(..4)? != MAGIC {
        return None;
    }
    let hlen = u32::from_le_bytes(bytes.get(4..8)?.try_into().ok()?) as usize;
    if hlen > MAX_HEADER_LEN {
        return None;
    }
    let hb = bytes.get(8..8 + hlen)?;
    let crc = u32::from_le_bytes(bytes.get(8 + hlen..12 + hlen)?.try_into().ok()?);
    if crc != crc32(hb) {
        return None;
    }
    postcard::from_bytes::<Header>(hb).ok()
}

fn dense_shape(name: String, d: &ArchivedDense<'_>) -> LayerShape {
    LayerShape { name, in_dim: d.in_dim.to_native() as usize, out_dim: d.out_dim.to_native() as usize }
}

fn lstm_shape(name: String, l: &ArchivedLstm<'_>) -> LayerShape {
    dense_shape(name, &l.gates)
}

/// Inspects any bytes (copied to an aligned buffer first, so any slice works).
pub fn inspect(bytes: &[u8]) -> Result<InspectReport, InspectError> {
    let aligned = AlignedBytes::new(bytes);
    let b = Bundle::load(aligned.as_slice()).map_err(|error| InspectError {
        error,
        header: intact_header(bytes),
        bundle_bytes: bytes.len(),
    })?;
    let m = b.model();
    let h = *b.header();
    let cfg = b.config();
    let mut layers = Vec::new();
    for (i, d) in m.encoder.layers.iter().enumerate() {
        layers.push(dense_shape(format!("encoder.{i}"), d));
    }
    let dy = &m.dynamics;
    layers.push(dense_shape("dynamics.action_embed".into(), &dy.action_embed));
    for (i, d) in dy.prior.iter().enumerate() {
        layers.push(dense_shape(format!("dynamics.prior.{i}"), d));
    }
    layers.push(dense_shape("dynamics.prior_head".into(), &dy.prior_head));
    layers.push(dense_shape("dynamics.decoder_in".into(), &dy.decoder_in));
    for (i, blk) in dy.decoder_blocks.iter().enumerate() {
        layers.push(dense_shape(format!("dynamics.decoder_blocks.{i}.first"), &blk.first));
        layers.push(dense_shape(format!("dynamics.decoder_blocks.{i}.second"), &blk.second));
    }
    layers.push(dense_shape("dynamics.decoder_out".into(), &dy.decoder_out));
    for (i, l) in m.policy.lstm.iter().enumerate() {
        layers.push(lstm_shape(format!("policy.lstm.{i} (gates over [x, h])"), l));
    }
    layers.push(dense_shape("policy.head".into(), &m.policy.head));
    for (i, l) in m.classifier.forward.iter().enumerate() {
        layers.push(lstm_shape(format!("classifier.forward.{i} (gates)"), l));
    }
    for (i, l) in m.classifier.backward.iter().enumerate() {
        layers.push(lstm_shape(format!("classifier.backward.{i} (gates)"), l));
    }
    for (i, d) in m.classifier.head.iter().enumerate() {
        layers.push(dense_shape(format!("classifier.head.{i}"), d));
    }
    let norms: usize = dy.decoder_blocks.iter().map(|b| 2 * b.norm.dim.to_native() as usize).sum();
    let bank = h.bank_size as usize;
    let e = h.dims.latent as usize;
    let parameters =
        layers.iter().map(|l| l.in_dim * l.out_dim + l.out_dim).sum::<usize>() + norms + bank * e;

    // MACs per tick.
    let sh = b.shape();
    let macs = |name: &str| {
        layers.iter().filter(|l| l.name.starts_with(name)).map(|l| (l.in_dim * l.out_dim) as u64).sum::<u64>()
    };
    let (n, l, la) = (sh.futures as u64, sh.horizon as u64, sh.lookahead as u64);
    let dynamics = macs("dynamics.");
    let policy = macs("policy.");
    let policy_steps = if la == l { l } else { l - 1 };
    let classifier_lstm = macs("classifier.forward") + macs("classifier.backward");
    let macs_per_tick = macs("encoder.")
        + n * l * dynamics
        + n * policy_steps * policy
        + n * (bank * e) as u64
        + n * (sh.window as u64 * classifier_lstm + macs("classifier.head"));

    let _ = cfg;
    Ok(InspectReport {
        header: h,
        obs_keys: b.obs_keys().map(|(n, w)| (n.to_string(), w)).collect(),
        layers,
        parameters,
        bank_size: bank,
        bundle_bytes: bytes.len(),
        scratch_bytes: Monitor::scratch_bytes(&b),
        macs_per_tick,
        latent_scale: m.latent_scale.to_native(),
        checksum_ok: true,
        validation_ok: true,
    })
}

impl fmt::Display for InspectReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let h = &self.header;
        let c = &h.config;
        writeln!(f, "Foresight bundle, {} bytes", self.bundle_bytes)?;
        writeln!(f, "header      {}", header_line(h))?;
        writeln!(
            f,
            "monitor     N={} l={} alpha={} beta={} K={} P={} knn_k={} smoothing={} lookahead={} seed={:#x}",
            c.futures,
            c.horizon,
            c.ood_threshold,
            c.failure_threshold,
            c.gate_count,
            c.gate_window,
            c.knn_k,
            c.ood_smoothing,
            c.classifier_lookahead,
            c.seed
        )?;
        let keys: Vec<String> = self.obs_keys.iter().map(|(n, w)| format!("{n}[{w}]")).collect();
        writeln!(f, "obs keys    {}", keys.join(", "))?;
        writeln!(f, "layers")?;
        for l in &self.layers {
            writeln!(f, "  {:<44} {:>5} -> {:<5}", l.name, l.in_dim, l.out_dim)?;
        }
        writeln!(f, "parameters  {} (bank {} x {})", self.parameters, self.bank_size, h.dims.latent)?;
        writeln!(f, "scratch     {} bytes (the controller must provide them)", self.scratch_bytes)?;
        writeln!(f, "MACs/tick   {} ({:.1} M)", self.macs_per_tick, self.macs_per_tick as f64 / 1e6)?;
        writeln!(f, "latent scale {}", self.latent_scale)?;
        write!(
            f,
            "checksum    {}\nvalidation  {}",
            if self.checksum_ok { "ok" } else { "FAILED" },
            if self.validation_ok { "ok" } else { "FAILED" }
        )
    }
}
