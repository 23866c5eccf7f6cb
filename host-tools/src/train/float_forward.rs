//! Plain-Rust f32 forwards over a [`FloatModel`]: the meaning of the extracted weights, written
//! once without burn. The parity tests hold burn's forwards to these (so a transposition or a
//! gate-order slip in extraction fails a test), and they are what a reader checks the exporter
//! against. One vector at a time, allocation per call: for tests and small jobs, not speed.

use foresight_export::float_model::{FloatModel, LayerNorm, Linear, LstmLayer};

fn linear(l: &Linear, x: &[f32]) -> Vec<f32> {
    let mut y = vec![0.0; l.out_dim];
    l.forward(x, &mut y);
    y
}

fn relu(mut x: Vec<f32>) -> Vec<f32> {
    x.iter_mut().for_each(|v| *v = v.max(0.0));
    x
}

fn mlp(layers: &[Linear], x: &[f32]) -> Vec<f32> {
    let mut x = x.to_vec();
    for (i, l) in layers.iter().enumerate() {
        x = linear(l, &x);
        if i + 1 < layers.len() {
            x = relu(x);
        }
    }
    x
}

fn layer_norm(n: &LayerNorm, x: &[f32]) -> Vec<f32> {
    let d = x.len() as f32;
    let mean = x.iter().sum::<f32>() / d;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d;
    let inv = 1.0 / (var + n.eps).sqrt();
    x.iter().zip(n.gamma.iter().zip(&n.beta)).map(|(v, (g, b))| (v - mean) * inv * g + b).collect()
}

/// One LSTM step: updates `h` and `c` in place.
pub fn lstm_step(l: &LstmLayer, x: &[f32], h: &mut [f32], c: &mut [f32]) {
    let hs = l.hidden;
    let mut gates = vec![0.0f32; 4 * hs];
    for (r, g) in gates.iter_mut().enumerate() {
        let wi = &l.w_ih[r * l.in_dim..(r + 1) * l.in_dim];
        let wh = &l.w_hh[r * hs..(r + 1) * hs];
        *g = l.b_ih[r]
            + l.b_hh[r]
            + wi.iter().zip(x).map(|(w, v)| w * v).sum::<f32>()
            + wh.iter().zip(h.iter()).map(|(w, v)| w * v).sum::<f32>();
    }
    foresight_export::float_monitor::lstm_cells(&gates, h, c);
}

/// Runs an LSTM stack over a sequence from a zero state; returns the top layer's outputs.
fn lstm_stack(layers: &[LstmLayer], seq: &[Vec<f32>]) -> Vec<Vec<f32>> {
    let mut xs = seq.to_vec();
    for l in layers {
        let (mut h, mut c) = (vec![0.0; l.hidden], vec![0.0; l.hidden]);
        xs = xs
            .iter()
            .map(|x| {
                lstm_step(l, x, &mut h, &mut c);
                h.clone()
            })
            .collect();
    }
    xs
}

/// The latent of one raw (unnormalised) observation.
pub fn encode(m: &FloatModel, obs: &[f32]) -> Vec<f32> {
    let x: Vec<f32> = obs
        .iter()
        .zip(m.obs_norm.mean.iter().zip(&m.obs_norm.std))
        .map(|(v, (mu, s))| (v - mu) / s)
        .collect();
    mlp(&m.encoder.layers, &x)
}

/// `action_embed(a)`.
pub fn action_embed(m: &FloatModel, action: &[f32]) -> Vec<f32> {
    linear(&m.dynamics.action_embed, action)
}

/// The prior head's raw output `[logits | means | std_raw]` for a condition `c`.
pub fn prior_raw(m: &FloatModel, cond: &[f32]) -> Vec<f32> {
    let mut x = cond.to_vec();
    for l in &m.dynamics.prior {
        x = relu(linear(l, &x));
    }
    linear(&m.dynamics.prior_head, &x)
}

/// The decoder: `[c, z]` -> next latent.
pub fn decode(m: &FloatModel, cond: &[f32], z: &[f32]) -> Vec<f32> {
    let d = &m.dynamics;
    let input: Vec<f32> = cond.iter().chain(z).copied().collect();
    let mut x = linear(&d.decoder_in, &input);
    for b in &d.decoder_blocks {
        let r = relu(linear(&b.second, &relu(linear(&b.first, &x))));
        let sum: Vec<f32> = x.iter().zip(&r).map(|(a, b)| a + b).collect();
        x = layer_norm(&b.norm, &sum);
    }
    linear(&d.decoder_out, &x)
}

/// The policy head's raw outputs `[means | scales_raw | logits]` over a latent sequence from a
/// zero LSTM state, one per step.
pub fn policy_raw(m: &FloatModel, latents: &[Vec<f32>]) -> Vec<Vec<f32>> {
    lstm_stack(&m.policy.lstm, latents).iter().map(|h| linear(&m.policy.head, h)).collect()
}

/// Class logits of one window of `(latent, action)` pairs, each `[e_j, a_j]`.
pub fn classifier_logits(m: &FloatModel, pairs: &[Vec<f32>]) -> Vec<f32> {
    let c = &m.classifier;
    let mut xs = pairs.to_vec();
    let mut feature = Vec::new();
    for (fwd, bwd) in c.forward.iter().zip(&c.backward) {
        let f = lstm_stack(std::slice::from_ref(fwd), &xs);
        let rev: Vec<Vec<f32>> = xs.iter().rev().cloned().collect();
        let mut b = lstm_stack(std::slice::from_ref(bwd), &rev);
        b.reverse();
        feature = f.last().expect("window > 0").iter().chain(&b[0]).copied().collect();
        xs = f.iter().zip(&b).map(|(f, b)| f.iter().chain(b).copied().collect()).collect();
    }
    mlp(&c.head, &feature)
}
