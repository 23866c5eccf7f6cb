//! A tiny train end to end: it learns, it is reproducible from its seed, and an interrupted run
//! resumed from its checkpoint ends exactly where an uninterrupted one does.

use foresight_host::train::synthetic::{self, SyntheticSpec};
use foresight_host::train::{
    Interrupted, TrainConfig, TrainOptions, TrainOutput, TrainReport, checkpoint, encode_demo_frames,
    encode_latents, train, train_with,
};

fn losses(r: &TrainReport) -> Vec<f64> {
    // Everything but the wall-clock seconds.
    let mut v = Vec::new();
    for e in &r.world_model {
        let t = e.train;
        v.extend([t.total, t.dynamics_mse, t.kl, t.policy_nll, t.latent_anchor]);
        if let Some(val) = e.val {
            v.extend([val.total, val.prior_rollout_mse]);
        }
    }
    for e in &r.classifier {
        v.extend([e.train.cross_entropy, e.train.accuracy]);
        if let Some(val) = e.val {
            v.extend([val.cross_entropy, val.balanced_accuracy]);
        }
    }
    v
}

fn tiny() -> TrainConfig {
    let mut c = TrainConfig::tiny();
    c.world_model.epochs = 3;
    c.classifier.epochs = 2;
    c
}

fn run(cfg: &TrainConfig) -> TrainOutput {
    train(&synthetic::dataset(&SyntheticSpec::SMALL), cfg).unwrap()
}

#[test]
fn same_seed_gives_identical_losses_and_weights_and_another_seed_does_not() {
    let a = run(&tiny());
    let b = run(&tiny());
    assert_eq!(losses(&a.report), losses(&b.report));
    assert_eq!(a.model, b.model);
    let mut other = tiny();
    other.seed += 1;
    let c = run(&other);
    assert_ne!(a.model.encoder, c.model.encoder);
}

#[test]
fn training_learns_and_reports_every_epoch() {
    let cfg = tiny();
    let out = run(&cfg);
    let r = &out.report;
    out.model.check().unwrap();
    assert_eq!(r.world_model.len(), cfg.world_model.epochs);
    assert_eq!(r.classifier.len(), cfg.classifier.epochs);
    let split = r.split.as_ref().unwrap();
    assert!(!split.val.is_empty() && !split.train.is_empty());
    assert!(split.val.iter().all(|v| !split.train.contains(v)), "validation episodes leak into training");
    // Every world-model epoch has validation losses, and the training loss went down.
    assert!(r.world_model.iter().all(|e| e.val.is_some()));
    let first = r.world_model.first().unwrap().train.total;
    let last = r.world_model.last().unwrap().train.total;
    assert!(last < first, "world-model loss did not decrease: {first} -> {last}");
    // The synthetic data has all three classes, and they reach the classifier.
    assert!(r.classifier_train_counts.iter().all(|&n| n > 0), "{:?}", r.classifier_train_counts);
    // The latent anchor keeps the latents from collapsing.
    let lat = r.latents.unwrap();
    assert!(lat.min_std > 0.05, "latent collapse: {lat:?}");
    assert!(lat.max_abs < 50.0, "unbounded latents: {lat:?}");
    // The report keeps the machine it ran on, since another CPU may train other last bits.
    assert_eq!(r.machine.as_ref(), Some(&foresight_host::train::machine::Machine::this()));
    // The trained weights are not the initial ones.
    let mut zero = cfg.clone();
    zero.world_model.epochs = 0;
    zero.classifier.epochs = 0;
    let init = run(&zero);
    assert_ne!(init.model.encoder, out.model.encoder);
    assert_ne!(init.model.classifier, out.model.classifier);
    assert_eq!(init.model.obs_norm, out.model.obs_norm);
}

#[test]
fn an_interrupted_run_resumes_to_the_same_result() {
    let data = synthetic::dataset(&SyntheticSpec::SMALL);
    let cfg = tiny();
    let straight = train(&data, &cfg).unwrap();

    let dir = std::env::temp_dir().join(format!("foresight-train-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let opts = |budget| TrainOptions::resumable(&dir, budget);
    // Stop once mid world model, once mid classifier, then finish.
    let err = train_with(&data, &cfg, &opts(Some(2))).unwrap_err();
    assert!(err.downcast_ref::<Interrupted>().is_some(), "{err}");
    let saved = checkpoint::load(&dir).unwrap().unwrap();
    assert_eq!(saved.state.stage, foresight_host::train::Stage::WorldModel);
    assert_eq!(saved.state.report.world_model.len(), 2);
    // A checkpoint's model is a valid float model at any point.
    checkpoint::load_model(&dir).unwrap();
    let err = train_with(&data, &cfg, &opts(Some(2))).unwrap_err();
    assert!(err.downcast_ref::<Interrupted>().is_some(), "{err}");
    assert_eq!(
        checkpoint::load(&dir).unwrap().unwrap().state.stage,
        foresight_host::train::Stage::Classifier
    );
    let resumed = train_with(&data, &cfg, &opts(None)).unwrap();
    // The report rows of earlier epochs come back from state.json, and serde_json's default f64
    // parsing may be one ulp off; the weights (f32) and the later rows are exact.
    for (a, b) in losses(&resumed.report).iter().zip(losses(&straight.report)) {
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{a} vs {b}");
    }
    assert_eq!(resumed.model, straight.model);
    assert_eq!(checkpoint::load_model(&dir).unwrap(), straight.model);

    // A different configuration does not silently continue someone else's run.
    let mut other = cfg.clone();
    other.seed += 1;
    assert!(train_with(&data, &other, &opts(None)).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn latents_cover_every_frame() {
    let data = synthetic::dataset(&SyntheticSpec::SMALL);
    let out = train(&data, &TrainConfig::tiny()).unwrap();
    let e = out.model.latent_dim;
    let lat = encode_latents(&out.model, &data);
    assert_eq!(lat.len(), data.episodes.len());
    for (l, ep) in lat.iter().zip(&data.episodes) {
        assert_eq!(l.len(), ep.len() * e);
    }
    // The batched burn encoder agrees with the plain float forward.
    let frame = &data.episodes[0].obs[..data.obs_dim()];
    let one = foresight_host::train::float_forward::encode(&out.model, frame);
    for (a, b) in one.iter().zip(&lat[0][..e]) {
        assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()));
    }
    // Demo frames: every step of every all-demo episode, one vector each.
    let demo_steps: usize = data
        .episodes
        .iter()
        .filter(|ep| ep.action_modes.iter().all(|&m| m == foresight_host::data::action_mode::DEMO))
        .map(|ep| ep.len())
        .sum();
    let bank = encode_demo_frames(&out.model, &data);
    assert_eq!(bank.len(), demo_steps);
    assert!(bank.iter().all(|v| v.len() == e));
}
