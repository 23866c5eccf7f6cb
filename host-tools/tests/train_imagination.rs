//! The world model's optional imagination term (`world_model.imagination_weight`): off, it
//! leaves training as it was; on, it is reported, reproducible, and it trains the prior that the
//! monitor samples from, so imagination on the validation windows gets better.

use foresight_host::train::synthetic::{self, SyntheticSpec};
use foresight_host::train::{TrainConfig, train};

fn config(weight: f64) -> TrainConfig {
    let mut c = TrainConfig::tiny();
    c.world_model.epochs = 4;
    c.world_model.imagination_weight = weight;
    c.classifier.epochs = 0;
    c
}

#[test]
fn the_term_is_off_by_default_and_reported_when_on() {
    assert_eq!(TrainConfig::controller().world_model.imagination_weight, 0.0);
    assert_eq!(TrainConfig::tiny().world_model.imagination_weight, 0.0);
    let data = synthetic::dataset(&SyntheticSpec::SMALL);
    let off = train(&data, &config(0.0)).unwrap();
    assert!(off.report.world_model.iter().all(|e| e.train.imagination_mse == 0.0));
    let on = train(&data, &config(1.0)).unwrap();
    for e in &on.report.world_model {
        let m = e.train.imagination_mse;
        assert!(m.is_finite() && m > 0.0, "epoch {}: {m}", e.epoch);
    }
    assert_ne!(on.model.dynamics, off.model.dynamics);
    // Bit-reproducible like every other term: the mode draws come from the epoch's stream.
    let again = train(&data, &config(1.0)).unwrap();
    assert_eq!(again.model, on.model);
}

#[test]
fn training_the_prior_lowers_the_validation_imagination_error() {
    let data = synthetic::dataset(&SyntheticSpec::SMALL);
    let last = |w: f64| {
        let out = train(&data, &config(w)).unwrap();
        out.report.world_model.last().unwrap().val.unwrap().prior_rollout_mse
    };
    let (off, on) = (last(0.0), last(10.0));
    eprintln!("validation prior-rollout MSE after 4 epochs: {on:.4} with the term at 10, {off:.4} without");
    assert!(on < off, "validation prior-rollout MSE: {on} with the term, {off} without");
}
