//! The shape check of a [`FloatModel`]: every layer fits the next and every value is finite, so
//! that a malformed model is rejected before quantization.

use super::{FloatModel, LayerNorm, Linear, LstmLayer};

/// A shape inconsistency in a [`FloatModel`], naming the tensor.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("float model: {tensor}: {problem}")]
pub struct ShapeError {
    pub tensor: String,
    pub problem: String,
}

fn shape_err(tensor: &str, problem: String) -> ShapeError {
    ShapeError { tensor: tensor.to_string(), problem }
}

impl Linear {
    fn check(&self, name: &str, in_dim: usize, out_dim: Option<usize>) -> Result<(), ShapeError> {
        if self.in_dim != in_dim {
            return Err(shape_err(name, format!("in_dim {} != expected {in_dim}", self.in_dim)));
        }
        if let Some(out) = out_dim
            && self.out_dim != out
        {
            return Err(shape_err(name, format!("out_dim {} != expected {out}", self.out_dim)));
        }
        if self.out_dim == 0 || self.in_dim == 0 {
            return Err(shape_err(name, "zero-sized layer".into()));
        }
        if self.weight.len() != self.in_dim * self.out_dim || self.bias.len() != self.out_dim {
            return Err(shape_err(name, "weight/bias length does not match the shape".into()));
        }
        check_finite(name, &self.weight)?;
        check_finite(name, &self.bias)
    }
}

impl LayerNorm {
    fn check(&self, name: &str, dim: usize) -> Result<(), ShapeError> {
        if self.dim != dim || self.gamma.len() != dim || self.beta.len() != dim {
            return Err(shape_err(name, format!("expected width {dim}")));
        }
        if !(self.eps.is_finite() && self.eps >= 0.0) {
            return Err(shape_err(name, "eps must be finite and >= 0".into()));
        }
        check_finite(name, &self.gamma)?;
        check_finite(name, &self.beta)
    }
}

impl LstmLayer {
    fn check(&self, name: &str, in_dim: usize) -> Result<(), ShapeError> {
        let g = 4 * self.hidden;
        if self.in_dim != in_dim {
            return Err(shape_err(name, format!("in_dim {} != expected {in_dim}", self.in_dim)));
        }
        if self.hidden == 0
            || self.w_ih.len() != g * self.in_dim
            || self.w_hh.len() != g * self.hidden
            || self.b_ih.len() != g
            || self.b_hh.len() != g
        {
            return Err(shape_err(name, "tensor lengths do not match hidden/in_dim".into()));
        }
        for t in [&self.w_ih, &self.w_hh, &self.b_ih, &self.b_hh] {
            check_finite(name, t)?;
        }
        Ok(())
    }
}

fn check_finite(name: &str, values: &[f32]) -> Result<(), ShapeError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(shape_err(name, format!("non-finite value at index {i}"))),
        None => Ok(()),
    }
}

fn check_mlp(name: &str, layers: &[Linear], mut in_dim: usize) -> Result<usize, ShapeError> {
    if layers.is_empty() {
        return Err(shape_err(name, "no layers".into()));
    }
    for (i, layer) in layers.iter().enumerate() {
        layer.check(&format!("{name}[{i}]"), in_dim, None)?;
        in_dim = layer.out_dim;
    }
    Ok(in_dim)
}

fn check_lstm_stack(name: &str, layers: &[LstmLayer], in_dim: usize) -> Result<usize, ShapeError> {
    if layers.is_empty() {
        return Err(shape_err(name, "no layers".into()));
    }
    let mut width = in_dim;
    for (i, layer) in layers.iter().enumerate() {
        layer.check(&format!("{name}[{i}]"), width)?;
        width = layer.hidden;
    }
    Ok(width)
}

impl FloatModel {
    /// Checks that every shape fits the next layer and every value is finite.
    pub fn check(&self) -> Result<(), ShapeError> {
        let d = self.obs_dim();
        let (e, a) = (self.latent_dim, self.action_dim);
        if d == 0 || e == 0 || a == 0 {
            return Err(shape_err("model", "observation, latent and action widths must be > 0".into()));
        }
        if self.obs_norm.mean.len() != d || self.obs_norm.std.len() != d {
            return Err(shape_err("obs_norm", format!("expected width {d}")));
        }
        if self.obs_norm.std.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(shape_err("obs_norm.std", "must be finite and > 0".into()));
        }
        check_finite("obs_norm.mean", &self.obs_norm.mean)?;
        let enc_out = check_mlp("encoder", &self.encoder.layers, d)?;
        if enc_out != e {
            return Err(shape_err("encoder", format!("output {enc_out} != latent {e}")));
        }

        let dy = &self.dynamics;
        let (z, m) = (dy.z_dim, dy.prior_modes);
        if dy.history == 0 || z == 0 || m == 0 {
            return Err(shape_err("dynamics", "history, z_dim and prior_modes must be > 0".into()));
        }
        let cond = (dy.history + 1) * e;
        dy.action_embed.check("dynamics.action_embed", a, Some(e))?;
        let prior_out = check_mlp("dynamics.prior", &dy.prior, cond)?;
        dy.prior_head.check("dynamics.prior_head", prior_out, Some(m + 2 * m * z))?;
        dy.decoder_in.check("dynamics.decoder_in", cond + z, None)?;
        let hidden = dy.decoder_in.out_dim;
        for (i, b) in dy.decoder_blocks.iter().enumerate() {
            b.first.check(&format!("dynamics.decoder_blocks[{i}].first"), hidden, None)?;
            b.second.check(&format!("dynamics.decoder_blocks[{i}].second"), b.first.out_dim, Some(hidden))?;
            b.norm.check(&format!("dynamics.decoder_blocks[{i}].norm"), hidden)?;
        }
        dy.decoder_out.check("dynamics.decoder_out", hidden, Some(e))?;

        let p = &self.policy;
        if p.modes == 0 {
            return Err(shape_err("policy", "modes must be > 0".into()));
        }
        let ph = check_lstm_stack("policy.lstm", &p.lstm, e)?;
        p.head.check("policy.head", ph, Some(p.modes * (2 * a + 1)))?;

        let c = &self.classifier;
        let cfg = &self.config;
        if c.window == 0 || c.forward.len() != c.backward.len() {
            return Err(shape_err("classifier", "window > 0 and as many backward as forward layers".into()));
        }
        let lookahead = usize::from(cfg.classifier_lookahead);
        if lookahead == 0 || lookahead > c.window || lookahead > usize::from(cfg.horizon) {
            return Err(shape_err(
                "config.classifier_lookahead",
                format!("{lookahead} must be in 1..=min(window {}, horizon {})", c.window, cfg.horizon),
            ));
        }
        let mut width = e + a;
        for (i, (f, b)) in c.forward.iter().zip(&c.backward).enumerate() {
            f.check(&format!("classifier.forward[{i}]"), width)?;
            b.check(&format!("classifier.backward[{i}]"), width)?;
            if f.hidden != b.hidden {
                return Err(shape_err(
                    "classifier",
                    format!("layer {i}: forward and backward widths differ"),
                ));
            }
            width = 2 * f.hidden;
        }
        let head_out = check_mlp("classifier.head", &c.head, width)?;
        if head_out != 3 {
            return Err(shape_err("classifier.head", format!("output {head_out} != 3 classes")));
        }
        if cfg.futures == 0 || cfg.horizon == 0 || cfg.knn_k == 0 || cfg.ood_smoothing == 0 {
            return Err(shape_err("config", "futures, horizon, knn_k and ood_smoothing must be > 0".into()));
        }
        if cfg.gate_window == 0 || cfg.gate_count == 0 || cfg.gate_count > cfg.gate_window {
            return Err(shape_err("config", "need 0 < gate_count (K) <= gate_window (P)".into()));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::float_model::ModelDims;

    #[test]
    fn random_models_pass_their_own_check() {
        for dims in [ModelDims::TINY, ModelDims::CONTROLLER] {
            FloatModel::random(&dims, 7).check().unwrap();
        }
    }

    #[test]
    fn check_names_the_broken_tensor() {
        let mut m = FloatModel::random(&ModelDims::TINY, 1);
        m.dynamics.decoder_out.in_dim += 1;
        let err = m.check().unwrap_err();
        assert_eq!(err.tensor, "dynamics.decoder_out");
        let mut m = FloatModel::random(&ModelDims::TINY, 1);
        m.policy.head.weight[3] = f32::NAN;
        assert_eq!(m.check().unwrap_err().tensor, "policy.head");
    }
}
