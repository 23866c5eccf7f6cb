//! Host-side half of the bundle format: float weights in, a validated int8 bundle out.

pub mod float_model;

pub use float_model::{FloatModel, ModelDims};
