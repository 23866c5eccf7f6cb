//! The model's four networks as float functions over batches of rows.

use crate::float_model::FloatModel;

use super::layers::{LstmRows, concat_rows, layer_norm, linear_rows, lstm_rows, relu};
use super::trace::{Recorder, record_rows};

/// The model's networks as float functions over batches of rows (`rows x width` row-major),
/// with optional tracing (one record per row).
pub struct FloatNets<'m> {
    pub model: &'m FloatModel,
}

impl<'m> FloatNets<'m> {
    /// `e = E((o - mean) / std)` for one observation.
    pub fn encode(&self, obs: &[f32], rec: &mut dyn Recorder) -> Vec<f32> {
        let n = &self.model.obs_norm;
        let mut x: Vec<f32> = obs.iter().zip(&n.mean).zip(&n.std).map(|((o, m), s)| (o - m) / s).collect();
        let layers = &self.model.encoder.layers;
        for (i, l) in layers.iter().enumerate() {
            let mut y = linear_rows(l, &x, 1);
            if i + 1 < layers.len() {
                relu(&mut y);
            }
            record_rows(rec, &format!("encoder.{i}"), &x, &y, 1);
            x = y;
        }
        x
    }

    pub fn action_embed(&self, a: &[f32], rows: usize, rec: &mut dyn Recorder) -> Vec<f32> {
        let y = linear_rows(&self.model.dynamics.action_embed, a, rows);
        record_rows(rec, "dynamics.action_embed", a, &y, rows);
        y
    }

    /// The prior head's raw output `[logits (M) | means (M Z) | std_raw (M Z)]` per row.
    pub fn prior(&self, cond: &[f32], rows: usize, rec: &mut dyn Recorder) -> Vec<f32> {
        let dy = &self.model.dynamics;
        let mut x = cond.to_vec();
        for (i, l) in dy.prior.iter().enumerate() {
            let mut y = linear_rows(l, &x, rows);
            relu(&mut y);
            record_rows(rec, &format!("dynamics.prior.{i}"), &x, &y, rows);
            x = y;
        }
        let y = linear_rows(&dy.prior_head, &x, rows);
        record_rows(rec, "dynamics.prior_head", &x, &y, rows);
        y
    }

    /// The next latents from `[cond, z]` rows.
    pub fn decode(&self, cond_z: &[f32], rows: usize, rec: &mut dyn Recorder) -> Vec<f32> {
        let dy = &self.model.dynamics;
        let mut x = linear_rows(&dy.decoder_in, cond_z, rows);
        record_rows(rec, "dynamics.decoder_in", cond_z, &x, rows);
        for (i, b) in dy.decoder_blocks.iter().enumerate() {
            let mut r = linear_rows(&b.first, &x, rows);
            relu(&mut r);
            record_rows(rec, &format!("dynamics.decoder_blocks.{i}.first"), &x, &r, rows);
            let mut r2 = linear_rows(&b.second, &r, rows);
            relu(&mut r2);
            record_rows(rec, &format!("dynamics.decoder_blocks.{i}.second"), &r, &r2, rows);
            let mut y: Vec<f32> = x.iter().zip(&r2).map(|(a, b)| a + b).collect();
            let sum = if rec.enabled() { y.clone() } else { Vec::new() };
            for row in y.chunks_exact_mut(b.norm.gamma.len().max(1)) {
                layer_norm(&b.norm, row);
            }
            record_rows(rec, &format!("dynamics.decoder_blocks.{i}.norm"), &sum, &y, rows);
            x = y;
        }
        let y = linear_rows(&dy.decoder_out, &x, rows);
        record_rows(rec, "dynamics.decoder_out", &x, &y, rows);
        y
    }

    /// One policy step on latent rows; returns the head's raw output `[means | scales_raw |
    /// logits]` per row.
    pub(crate) fn policy_step(
        &self,
        e: &[f32],
        rows: usize,
        state: &mut [LstmRows],
        rec: &mut dyn Recorder,
    ) -> Vec<f32> {
        let p = &self.model.policy;
        let mut x = e.to_vec();
        for (i, (l, s)) in p.lstm.iter().zip(state.iter_mut()).enumerate() {
            lstm_rows(l, &x, rows, s, &format!("policy.lstm.{i}"), rec);
            x = s.h.clone();
        }
        let y = linear_rows(&p.head, &x, rows);
        record_rows(rec, "policy.head", &x, &y, rows);
        y
    }

    /// The policy head's raw outputs `[means | scales_raw | logits]` over a sequence of latents
    /// from a zero LSTM state, one per step.
    pub fn policy_sequence(&self, latents: &[Vec<f32>], rec: &mut dyn Recorder) -> Vec<Vec<f32>> {
        let mut state: Vec<LstmRows> =
            self.model.policy.lstm.iter().map(|l| LstmRows::zero(1, l.hidden)).collect();
        latents.iter().map(|e| self.policy_step(e, 1, &mut state, rec)).collect()
    }

    /// Classifier logits for `rows` windows; `steps[j]` is the `rows x (E + A)` batch of pair `j`
    /// of every window (`W` of them).
    pub fn classify(&self, steps: &[Vec<f32>], rows: usize, rec: &mut dyn Recorder) -> Vec<f32> {
        let c = &self.model.classifier;
        let w = steps.len();
        let mut xs: Vec<Vec<f32>> = steps.to_vec();
        for (li, (fl, bl)) in c.forward.iter().zip(&c.backward).enumerate() {
            let mut fwd = vec![Vec::new(); w];
            let mut s = LstmRows::zero(rows, fl.hidden);
            for j in 0..w {
                lstm_rows(fl, &xs[j], rows, &mut s, &format!("classifier.forward.{li}"), rec);
                fwd[j] = s.h.clone();
            }
            let mut bwd = vec![Vec::new(); w];
            let mut s = LstmRows::zero(rows, bl.hidden);
            for j in (0..w).rev() {
                lstm_rows(bl, &xs[j], rows, &mut s, &format!("classifier.backward.{li}"), rec);
                bwd[j] = s.h.clone();
            }
            xs = (0..w).map(|j| concat_rows(&fwd[j], &bwd[j], rows)).collect();
        }
        // Feature: [fwd_out_{W-1}, bwd_out_0] of the last layer.
        let hf = c.forward.last().map_or(0, |l| l.hidden);
        let hb = c.backward.last().map_or(0, |l| l.hidden);
        let (last, first) = (&xs[w - 1], &xs[0]);
        let width = hf + hb;
        let mut x = Vec::with_capacity(rows * width);
        for r in 0..rows {
            x.extend_from_slice(&last[r * width..r * width + hf]);
            x.extend_from_slice(&first[r * width + hf..(r + 1) * width]);
        }
        for (i, l) in c.head.iter().enumerate() {
            let mut y = linear_rows(l, &x, rows);
            if i + 1 < c.head.len() {
                relu(&mut y);
            }
            record_rows(rec, &format!("classifier.head.{i}"), &x, &y, rows);
            x = y;
        }
        x
    }
}
