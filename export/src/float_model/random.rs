//! Models with random weights (PyTorch's default initialisation) of given sizes.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use foresight_core::config::MonitorConfig;

use super::{
    Classifier, Dynamics, Encoder, FloatModel, LayerNorm, Linear, LstmLayer, ModelDims, Normalization,
    ObsKey, Policy, ResidualBlock,
};

impl FloatModel {
    /// A model with random weights of the given sizes (benchmarks, tests).
    pub fn random(dims: &ModelDims, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let r = &mut rng;
        let (e, a, z, m) = (dims.latent_dim, dims.action_dim, dims.z_dim, dims.prior_modes);
        let cond = (dims.history + 1) * e;
        let mut encoder = Vec::new();
        let mut width = dims.obs_dim;
        for _ in 1..dims.encoder_layers.max(1) {
            encoder.push(Linear::random(width, dims.encoder_hidden, r));
            width = dims.encoder_hidden;
        }
        encoder.push(Linear::random(width, e, r));
        let blocks = (0..dims.decoder_blocks)
            .map(|_| ResidualBlock {
                first: Linear::random(dims.decoder_hidden, dims.decoder_hidden, r),
                second: Linear::random(dims.decoder_hidden, dims.decoder_hidden, r),
                norm: LayerNorm::identity(dims.decoder_hidden),
            })
            .collect();
        let policy_lstm = (0..dims.policy_layers.max(1))
            .map(|i| LstmLayer::random(if i == 0 { e } else { dims.policy_hidden }, dims.policy_hidden, r))
            .collect();
        let cls_in = |i: usize| if i == 0 { e + a } else { 2 * dims.classifier_hidden };
        let forward = (0..dims.classifier_layers.max(1))
            .map(|i| LstmLayer::random(cls_in(i), dims.classifier_hidden, r))
            .collect();
        let backward = (0..dims.classifier_layers.max(1))
            .map(|i| LstmLayer::random(cls_in(i), dims.classifier_hidden, r))
            .collect();
        let mut config = MonitorConfig::default();
        config.seed = seed;
        Self {
            obs_keys: vec![ObsKey { name: "obs".into(), width: dims.obs_dim }],
            obs_norm: Normalization { mean: vec![0.0; dims.obs_dim], std: vec![1.0; dims.obs_dim] },
            action_dim: a,
            latent_dim: e,
            encoder: Encoder { layers: encoder },
            dynamics: Dynamics {
                history: dims.history,
                z_dim: z,
                prior_modes: m,
                action_embed: Linear::random(a, e, r),
                prior: vec![Linear::random(cond, dims.prior_hidden, r)],
                prior_head: Linear::random(dims.prior_hidden, m + 2 * m * z, r),
                decoder_in: Linear::random(cond + z, dims.decoder_hidden, r),
                decoder_blocks: blocks,
                decoder_out: Linear::random(dims.decoder_hidden, e, r),
            },
            policy: Policy {
                modes: dims.policy_modes,
                lstm: policy_lstm,
                head: Linear::random(dims.policy_hidden, dims.policy_modes * (2 * a + 1), r),
            },
            classifier: Classifier {
                window: dims.classifier_window,
                forward,
                backward,
                head: vec![
                    Linear::random(2 * dims.classifier_hidden, dims.classifier_head_hidden, r),
                    Linear::random(dims.classifier_head_hidden, 3, r),
                ],
            },
            config,
        }
    }
}
