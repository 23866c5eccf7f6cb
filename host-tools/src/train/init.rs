//! Random initial weights, drawn as a float model (PyTorch's default uniform init) and then loaded
//! into burn, so that initialisation depends only on our seed and never on burn's global RNG.

use foresight_core::config::MonitorConfig;
use foresight_export::float_model::{
    Classifier, Dynamics, Encoder, FloatModel, LayerNorm, Linear, LstmLayer, Normalization, ObsKey, Policy,
    ResidualBlock,
};
use rand::Rng;

use super::config::NetworkSizes;
use super::nets::{LAYER_NORM_EPS, ResidualMlpWeights};

fn mlp(widths: &[usize], rng: &mut impl Rng) -> Vec<Linear> {
    widths.windows(2).map(|w| Linear::random(w[0], w[1], rng)).collect()
}

fn residual(
    input: usize,
    hidden: usize,
    blocks: usize,
    output: usize,
    rng: &mut impl Rng,
) -> ResidualMlpWeights {
    let mut norm = LayerNorm::identity(hidden);
    norm.eps = LAYER_NORM_EPS;
    ResidualMlpWeights {
        input: Linear::random(input, hidden, rng),
        blocks: (0..blocks)
            .map(|_| ResidualBlock {
                first: Linear::random(hidden, hidden, rng),
                second: Linear::random(hidden, hidden, rng),
                norm: norm.clone(),
            })
            .collect(),
        output: Linear::random(hidden, output, rng),
    }
}

/// A float model with fresh random weights for the given data layout, identity normalisation
/// and the default monitor configuration; and the matching posterior.
pub fn random_model(
    sizes: &NetworkSizes,
    obs_keys: &[ObsKey],
    action_dim: usize,
    rng: &mut impl Rng,
) -> (FloatModel, ResidualMlpWeights) {
    let obs_dim: usize = obs_keys.iter().map(|k| k.width).sum();
    let (e, a, z, m) = (sizes.latent_dim, action_dim, sizes.z_dim, sizes.prior_modes);
    let cond = (sizes.history + 1) * e;

    let mut enc = vec![obs_dim];
    enc.extend(&sizes.encoder_hidden);
    enc.push(e);
    let mut prior = vec![cond];
    prior.extend(&sizes.prior_hidden);
    let prior_out = *prior.last().expect("validated: prior_hidden is not empty");

    let encoder = Encoder { layers: mlp(&enc, rng) };
    let action_embed = Linear::random(a, e, rng);
    let prior = mlp(&prior, rng);
    let prior_head = Linear::random(prior_out, m + 2 * m * z, rng);
    let decoder = residual(cond + z, sizes.decoder_hidden, sizes.decoder_blocks, e, rng);
    let posterior = residual(e + cond, sizes.posterior_hidden, sizes.posterior_blocks, 2 * z, rng);

    let policy_lstm = (0..sizes.policy_layers)
        .map(|i| LstmLayer::random(if i == 0 { e } else { sizes.policy_hidden }, sizes.policy_hidden, rng))
        .collect();
    let policy_head = Linear::random(sizes.policy_hidden, sizes.policy_modes * (2 * a + 1), rng);

    let hc = sizes.classifier_hidden;
    let cls_in = |i: usize| if i == 0 { e + a } else { 2 * hc };
    let mut forward = Vec::new();
    let mut backward = Vec::new();
    for i in 0..sizes.classifier_layers {
        forward.push(LstmLayer::random(cls_in(i), hc, rng));
        backward.push(LstmLayer::random(cls_in(i), hc, rng));
    }
    let mut head = vec![2 * hc];
    head.extend(&sizes.classifier_head_hidden);
    head.push(3);

    let model = FloatModel {
        obs_keys: obs_keys.to_vec(),
        obs_norm: Normalization { mean: vec![0.0; obs_dim], std: vec![1.0; obs_dim] },
        action_dim: a,
        latent_dim: e,
        encoder,
        dynamics: Dynamics {
            history: sizes.history,
            z_dim: z,
            prior_modes: m,
            action_embed,
            prior,
            prior_head,
            decoder_in: decoder.input,
            decoder_blocks: decoder.blocks,
            decoder_out: decoder.output,
        },
        policy: Policy { modes: sizes.policy_modes, lstm: policy_lstm, head: policy_head },
        classifier: Classifier { window: sizes.classifier_window, forward, backward, head: mlp(&head, rng) },
        config: MonitorConfig::default(),
    };
    (model, posterior)
}
