//! Serialisation: a [`QuantModel`] as the core's `format::Model` archive (rkyv) and as a complete
//! bundle file through the core's writer.

use foresight_core::format;

use super::QuantizeError;
use super::layers::{QDense, QLstm};
use super::model::QuantModel;

impl QuantModel {
    /// The rkyv payload (the core's `format::Model`).
    pub fn payload(&self) -> Result<rkyv::util::AlignedVec, QuantizeError> {
        let keys: Vec<format::ObsKey<'_>> =
            self.obs_keys.iter().map(|(n, w)| format::ObsKey { name: n, width: *w }).collect();
        let enc: Vec<format::Dense<'_>> = self.encoder.iter().map(QDense::view).collect();
        let prior: Vec<format::Dense<'_>> = self.prior.iter().map(QDense::view).collect();
        let blocks: Vec<format::ResidualBlock<'_>> = self
            .decoder_blocks
            .iter()
            .map(|b| format::ResidualBlock {
                first: b.first.view(),
                second: b.second.view(),
                norm: format::LayerNorm {
                    dim: b.norm.dim as u32,
                    eps_term: b.norm.eps_term,
                    multiplier: &b.norm.multiplier,
                    shift: &b.norm.shift,
                    bias: &b.norm.bias,
                },
            })
            .collect();
        let plstm: Vec<format::Lstm<'_>> = self.policy_lstm.iter().map(QLstm::view).collect();
        let fwd: Vec<format::Lstm<'_>> = self.classifier_forward.iter().map(QLstm::view).collect();
        let bwd: Vec<format::Lstm<'_>> = self.classifier_backward.iter().map(QLstm::view).collect();
        let head: Vec<format::Dense<'_>> = self.classifier_head.iter().map(QDense::view).collect();
        let model = format::Model {
            obs_keys: &keys,
            observation: &self.observation,
            action: &self.action,
            latent_scale: self.latent_scale,
            encoder: format::Encoder { layers: &enc },
            dynamics: format::Dynamics {
                action_embed: self.action_embed.view(),
                prior: &prior,
                prior_head: self.prior_head.view(),
                prior_mode_table: &self.prior_mode_table,
                z_multiplier: self.z_multiplier,
                z_shift: self.z_shift,
                decoder_in: self.decoder_in.view(),
                decoder_blocks: &blocks,
                decoder_out: self.decoder_out.view(),
            },
            policy: format::Policy {
                lstm: &plstm,
                head: self.policy_head.view(),
                mode_table: &self.policy_mode_table,
                q11_multiplier: self.q11_multiplier,
                q11_shift: self.q11_shift,
                action_multiplier: &self.action_multiplier,
                action_shift: &self.action_shift,
            },
            classifier: format::Classifier { forward: &fwd, backward: &bwd, head: &head },
            bank: format::Bank {
                count: self.bank_count as u32,
                dim: self.bank_dim as u32,
                vectors: &self.bank_vectors,
                sums: &self.bank_sums,
                inv_norm: &self.bank_inv_norm,
            },
            failure_trees: self.failure_trees.view(),
        };
        rkyv::to_bytes::<rkyv::rancor::Error>(&model).map_err(|e| QuantizeError::Serialize(e.to_string()))
    }

    /// The complete bundle file (magic, header, CRCs, payload) via the core's writer.
    pub fn to_bundle(&self) -> Result<Vec<u8>, QuantizeError> {
        let payload = self.payload()?;
        let len = format::bundle_len(&self.header, &payload).map_err(QuantizeError::Write)?;
        let mut out = vec![0u8; len];
        let n = format::write_bundle(&self.header, &payload, &mut out).map_err(QuantizeError::Write)?;
        out.truncate(n);
        Ok(out)
    }

    /// Every dense layer with its name (for reports).
    pub fn dense_layers(&self) -> Vec<(String, &QDense)> {
        let mut v: Vec<(String, &QDense)> = Vec::new();
        for (i, d) in self.encoder.iter().enumerate() {
            v.push((format!("encoder.{i}"), d));
        }
        v.push(("dynamics.action_embed".into(), &self.action_embed));
        for (i, d) in self.prior.iter().enumerate() {
            v.push((format!("dynamics.prior.{i}"), d));
        }
        v.push(("dynamics.prior_head".into(), &self.prior_head));
        v.push(("dynamics.decoder_in".into(), &self.decoder_in));
        for (i, b) in self.decoder_blocks.iter().enumerate() {
            v.push((format!("dynamics.decoder_blocks.{i}.first"), &b.first));
            v.push((format!("dynamics.decoder_blocks.{i}.second"), &b.second));
        }
        v.push(("dynamics.decoder_out".into(), &self.decoder_out));
        for (i, l) in self.policy_lstm.iter().enumerate() {
            v.push((format!("policy.lstm.{i}.gates"), &l.gates));
        }
        v.push(("policy.head".into(), &self.policy_head));
        for (i, l) in self.classifier_forward.iter().enumerate() {
            v.push((format!("classifier.forward.{i}.gates"), &l.gates));
        }
        for (i, l) in self.classifier_backward.iter().enumerate() {
            v.push((format!("classifier.backward.{i}.gates"), &l.gates));
        }
        for (i, d) in self.classifier_head.iter().enumerate() {
            v.push((format!("classifier.head.{i}"), d));
        }
        v
    }
}
