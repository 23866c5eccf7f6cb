//! Extraction parity: burn's forward of every network equals the plain-Rust forward over the
//! extracted `FloatModel` (`train::float_forward`), and load -> extract is the identity. A
//! transposed weight, a swapped gate block or a bias that goes astray fails these.

use burn::tensor::{Device, Tensor, TensorData};
use foresight_export::FloatModel;
use foresight_host::train::nets::{ClassifierNet, WorldModel};
use foresight_host::train::synthetic::{self, SyntheticSpec};
use foresight_host::train::{
    NetworkSizes, ResidualMlpWeights, TrainConfig, float_forward, random_model, train,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TOL: f32 = 1e-4;

fn close(what: &str, burn: &[f32], float: &[f32]) {
    assert_eq!(burn.len(), float.len(), "{what}: lengths");
    for (i, (a, b)) in burn.iter().zip(float).enumerate() {
        let tol = TOL * (1.0 + b.abs());
        assert!((a - b).abs() <= tol, "{what}[{i}]: burn {a} vs float {b}");
    }
}

fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.to_data().try_to_vec::<f32>().unwrap()
}

fn randn(rng: &mut impl Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.5f32..1.5)).collect()
}

/// A random model whose LayerNorm gains/offsets and normalisation are not the identity (so that
/// a mix-up of gamma and beta, or of mean and std, shows).
fn perturbed_model(sizes: &NetworkSizes, seed: u64) -> (FloatModel, ResidualMlpWeights) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let keys = vec![
        foresight_export::float_model::ObsKey { name: "a".into(), width: 4 },
        foresight_export::float_model::ObsKey { name: "b".into(), width: 3 },
    ];
    let (mut m, p) = random_model(sizes, &keys, 3, &mut rng);
    for b in &mut m.dynamics.decoder_blocks {
        b.norm.gamma.iter_mut().for_each(|g| *g = rng.random_range(0.5..1.5));
        b.norm.beta.iter_mut().for_each(|g| *g = rng.random_range(-0.5..0.5));
    }
    m.obs_norm.mean = randn(&mut rng, 7);
    m.obs_norm.std = (0..7).map(|_| rng.random_range(0.5..2.0)).collect();
    m.check().unwrap();
    (m, p)
}

fn check_parity(m: &FloatModel, posterior: &ResidualMlpWeights, seed: u64) {
    let device = Device::flex();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let wm = WorldModel::from_float(&device, m, posterior);
    let (d, e, a) = (m.obs_dim(), m.latent_dim, m.action_dim);
    let h = m.dynamics.history;
    let n = 5;

    // Encoder (burn takes normalised observations; the float forward normalises itself).
    let obs = randn(&mut rng, n * d);
    let normed: Vec<f32> = obs
        .chunks(d)
        .flat_map(|f| {
            f.iter().zip(m.obs_norm.mean.iter().zip(&m.obs_norm.std)).map(|(v, (mu, s))| (v - mu) / s)
        })
        .collect();
    let burn_e = vals(wm.encode(Tensor::<2>::from_data(TensorData::new(normed, [n, d]), &device)));
    let float_e: Vec<f32> = obs.chunks(d).flat_map(|f| float_forward::encode(m, f)).collect();
    close("encoder", &burn_e, &float_e);

    // Action embedding, prior, decoder on random conditions.
    let acts = randn(&mut rng, n * a);
    let burn_ae =
        vals(wm.action_embed.forward(Tensor::<2>::from_data(TensorData::new(acts.clone(), [n, a]), &device)));
    let float_ae: Vec<f32> = acts.chunks(a).flat_map(|x| float_forward::action_embed(m, x)).collect();
    close("action_embed", &burn_ae, &float_ae);
    let cw = (h + 1) * e;
    let cond = randn(&mut rng, n * cw);
    let z = randn(&mut rng, n * m.dynamics.z_dim);
    let ct = || Tensor::<2>::from_data(TensorData::new(cond.clone(), [n, cw]), &device);
    let burn_p = vals(wm.prior_raw(ct()));
    let float_p: Vec<f32> = cond.chunks(cw).flat_map(|c| float_forward::prior_raw(m, c)).collect();
    close("prior", &burn_p, &float_p);
    let zt = Tensor::<2>::from_data(TensorData::new(z.clone(), [n, m.dynamics.z_dim]), &device);
    let burn_d = vals(wm.decode(ct(), zt));
    let float_d: Vec<f32> = cond
        .chunks(cw)
        .zip(z.chunks(m.dynamics.z_dim))
        .flat_map(|(c, z)| float_forward::decode(m, c, z))
        .collect();
    close("decoder", &burn_d, &float_d);

    // Policy over a 7-step sequence from a zero state.
    let t = 7;
    let seq = randn(&mut rng, n * t * e);
    let burn_pol =
        vals(wm.policy_raw(Tensor::<3>::from_data(TensorData::new(seq.clone(), [n, t, e]), &device)));
    let float_pol: Vec<f32> = seq
        .chunks(t * e)
        .flat_map(|s| {
            let steps: Vec<Vec<f32>> = s.chunks(e).map(<[f32]>::to_vec).collect();
            float_forward::policy_raw(m, &steps).concat()
        })
        .collect();
    close("policy", &burn_pol, &float_pol);

    // Classifier over windows of W pairs.
    let cls = ClassifierNet::from_float(&device, &m.classifier);
    let w = m.classifier.window;
    let win = randn(&mut rng, n * w * (e + a));
    let burn_c =
        vals(cls.forward(Tensor::<3>::from_data(TensorData::new(win.clone(), [n, w, e + a]), &device)));
    let float_c: Vec<f32> = win
        .chunks(w * (e + a))
        .flat_map(|s| {
            let pairs: Vec<Vec<f32>> = s.chunks(e + a).map(<[f32]>::to_vec).collect();
            float_forward::classifier_logits(m, &pairs)
        })
        .collect();
    close("classifier", &burn_c, &float_c);

    // Load -> extract is the identity, bit for bit.
    let mut back = m.clone();
    wm.write_into(&mut back);
    back.classifier = cls.to_float(w);
    assert_eq!(&back, m, "extraction does not invert loading");
    assert_eq!(&wm.posterior.to_float(), posterior);
}

#[test]
fn burn_and_float_forwards_agree_on_random_weights() {
    // Two-layer LSTMs and a multi-layer head exercise the stacking rules (layer 2+ input of the
    // bi-LSTM is [fwd_j, bwd_j]).
    let mut sizes = TrainConfig::tiny().sizes;
    sizes.policy_layers = 2;
    sizes.classifier_layers = 2;
    sizes.classifier_head_hidden = vec![8, 6];
    sizes.prior_hidden = vec![12, 10];
    sizes.decoder_blocks = 2;
    let (m, p) = perturbed_model(&sizes, 3);
    check_parity(&m, &p, 4);
}

#[test]
fn burn_and_float_forwards_agree_after_training() {
    let data = synthetic::dataset(&SyntheticSpec::SMALL);
    let out = train(&data, &TrainConfig::tiny()).unwrap();
    // The posterior is not part of the bundle's networks; any one of the right shape will do.
    let mut rng = ChaCha8Rng::seed_from_u64(TrainConfig::tiny().seed);
    let (_, posterior) = random_model(&TrainConfig::tiny().sizes, &data.obs_keys, data.action_dim, &mut rng);
    check_parity(&out.model, &posterior, 9);
}
