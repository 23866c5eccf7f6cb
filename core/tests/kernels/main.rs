//! Every kernel against an f64 reference, with the tolerance each one is allowed and why: one
//! module per kernel family.

#[path = "../common/mod.rs"]
mod common;

mod argmax_add;
mod dense;
mod gmm;
mod knn;
mod layer_norm;
mod lstm;
mod requantize;
mod tables;

/// The logistic function, the float reference of the sigmoid table and the LSTM gates.
fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}
