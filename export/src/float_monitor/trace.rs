//! Tracing: every layer application of the float monitor, by layer name, for the parity report
//! and calibration statistics.

use std::collections::BTreeMap;

/// One traced tensor: every application of a layer during the traced ticks, concatenated.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TraceEntry {
    pub in_width: usize,
    pub out_width: usize,
    /// `[applications x in_width]`.
    pub input: Vec<f32>,
    /// `[applications x out_width]`.
    pub output: Vec<f32>,
}

impl TraceEntry {
    pub fn applications(&self) -> usize {
        self.output.len().checked_div(self.out_width).unwrap_or(0)
    }
}

/// Receives every layer application of the float monitor (tracing, calibration statistics).
pub trait Recorder {
    /// Whether `record` wants calls (names are formatted only if so).
    fn enabled(&self) -> bool {
        true
    }
    /// One application of the layer `name`: its input (may be empty) and output.
    fn record(&mut self, name: &str, input: &[f32], output: &[f32]);
}

/// Records nothing.
pub struct NoRecord;

impl Recorder for NoRecord {
    fn enabled(&self) -> bool {
        false
    }
    fn record(&mut self, _: &str, _: &[f32], _: &[f32]) {}
}

/// Per-layer intermediate values, by layer name (`encoder.0`, `dynamics.prior_head`, ...).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trace {
    pub layers: BTreeMap<String, TraceEntry>,
}

impl Recorder for Trace {
    fn record(&mut self, name: &str, input: &[f32], output: &[f32]) {
        let e = self.layers.entry(name.to_string()).or_default();
        e.in_width = input.len();
        e.out_width = output.len();
        e.input.extend_from_slice(input);
        e.output.extend_from_slice(output);
    }
}

/// Hands every row of a batched layer application to `rec`.
pub(crate) fn record_rows(rec: &mut dyn Recorder, name: &str, x: &[f32], y: &[f32], rows: usize) {
    if !rec.enabled() || rows == 0 {
        return;
    }
    let (iw, ow) = (x.len() / rows, y.len() / rows);
    for r in 0..rows {
        rec.record(name, &x[r * iw..(r + 1) * iw], &y[r * ow..(r + 1) * ow]);
    }
}
