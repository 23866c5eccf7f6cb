//! The float forwards of a [`FloatModel`] one vector at a time, as the trainer's checks and the
//! policy use them: a thin layer over export's float reference ([`FloatNets`], the networks the
//! float monitor runs), so the trainer, the exporter and the parity report share one meaning of
//! the extracted weights. The parity tests hold burn's forwards to these (so a transposition or a
//! gate-order slip in extraction fails a test). Allocation per call: for tests and small jobs.

use foresight_export::float_model::{FloatModel, LstmLayer};
use foresight_export::float_monitor::{FloatNets, NoRecord};

fn nets(m: &FloatModel) -> FloatNets<'_> {
    FloatNets { model: m }
}

/// One LSTM step: updates `h` and `c` in place.
pub fn lstm_step(l: &LstmLayer, x: &[f32], h: &mut [f32], c: &mut [f32]) {
    foresight_export::float_monitor::lstm_step(l, x, h, c);
}

/// The latent of one raw (unnormalised) observation.
pub fn encode(m: &FloatModel, obs: &[f32]) -> Vec<f32> {
    nets(m).encode(obs, &mut NoRecord)
}

/// `action_embed(a)`.
pub fn action_embed(m: &FloatModel, action: &[f32]) -> Vec<f32> {
    nets(m).action_embed(action, 1, &mut NoRecord)
}

/// The prior head's raw output `[logits | means | std_raw]` for a condition `c`.
pub fn prior_raw(m: &FloatModel, cond: &[f32]) -> Vec<f32> {
    nets(m).prior(cond, 1, &mut NoRecord)
}

/// The decoder: `[c, z]` -> next latent.
pub fn decode(m: &FloatModel, cond: &[f32], z: &[f32]) -> Vec<f32> {
    nets(m).decode(&[cond, z].concat(), 1, &mut NoRecord)
}

/// The policy head's raw outputs `[means | scales_raw | logits]` over a latent sequence from a
/// zero LSTM state, one per step.
pub fn policy_raw(m: &FloatModel, latents: &[Vec<f32>]) -> Vec<Vec<f32>> {
    nets(m).policy_sequence(latents, &mut NoRecord)
}

/// Class logits of one window of `(latent, action)` pairs, each `[e_j, a_j]`.
pub fn classifier_logits(m: &FloatModel, pairs: &[Vec<f32>]) -> Vec<f32> {
    nets(m).classify(pairs, 1, &mut NoRecord)
}
