//! [`Bundle::load`]: the layout, rkyv's structural validation and the semantic checks, once.

use crate::config::MonitorConfig;
use crate::format::{ArchivedModel, Header};

use super::errors::LoadError;
use super::layout;
use super::shapes::Shape;
use super::validate::validate;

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

impl<'a> Bundle<'a> {
    /// Validates `bytes` completely with [`Limits::HOST`]. Cost: two CRC passes over the file,
    /// rkyv's validation walk and one pass over every weight (row sums, ranges, padding). Never
    /// panics, never reads outside `bytes`, whatever they contain.
    pub fn load(bytes: &'a [u8]) -> Result<Self, LoadError> {
        Self::load_with_limits(bytes, &Limits::HOST)
    }

    /// [`Bundle::load`] with the caller's limits. With the `defmt` feature a rejection is logged
    /// at `error` with its [`LoadError`].
    pub fn load_with_limits(bytes: &'a [u8], limits: &Limits) -> Result<Self, LoadError> {
        let loaded = Self::check(bytes, limits);
        #[cfg(feature = "defmt")]
        if let Err(e) = &loaded {
            defmt::error!("foresight: bundle rejected: {}", e);
        }
        loaded
    }

    fn check(bytes: &'a [u8], limits: &Limits) -> Result<Self, LoadError> {
        let (header, payload) = layout::split(bytes)?;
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
