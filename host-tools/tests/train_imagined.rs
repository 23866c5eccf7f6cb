//! The classifier fitted to imagined windows (`[classifier] imagined_fraction`): the windows the
//! monitor will classify, imagined by the trained world model from each training step.

use foresight_host::train::synthetic::{self, SyntheticSpec};
use foresight_host::train::{TrainConfig, train};

#[test]
fn imagined_windows_train_the_classifier_reproducibly_and_leave_the_world_model_alone() {
    let data = synthetic::dataset(&SyntheticSpec::SMALL);
    let real = train(&data, &TrainConfig::tiny()).unwrap();
    let mut cfg = TrainConfig::tiny();
    cfg.classifier.imagined_fraction = 1.0;
    let a = train(&data, &cfg).unwrap();
    let b = train(&data, &cfg).unwrap();
    assert_eq!(a.model.classifier, b.model.classifier, "same seed, same classifier");
    assert_eq!(a.model.encoder, real.model.encoder);
    assert_eq!(a.model.dynamics, real.model.dynamics);
    assert_ne!(a.model.classifier, real.model.classifier, "the imagined windows changed nothing");
    // Validation ran on imagined windows of every class the validation episodes hold.
    let val = a.report.classifier.last().and_then(|e| e.val).expect("a validation row");
    let real_val = real.report.classifier.last().and_then(|e| e.val).expect("a validation row");
    assert!(val.counts.iter().sum::<usize>() > 0);
    for c in 0..3 {
        assert_eq!(
            val.counts[c] > 0,
            real_val.counts[c] > 0,
            "class {c}: {:?} vs {:?}",
            val.counts,
            real_val.counts
        );
    }
}

/// Asserts that `[classifier] key = v` is refused, naming the key, for every `v` of `bad`.
fn refused(key: &str, bad: &[&str]) {
    for v in bad {
        let text = format!("[classifier]\n{key} = {v}\n");
        let err = TrainConfig::from_toml_str(&text).unwrap_err();
        assert!(format!("{err:#}").contains(key), "{err:#}");
    }
}

#[test]
fn an_imagined_fraction_outside_zero_to_one_is_refused() {
    refused("imagined_fraction", &["1.5", "-0.1"]);
}

#[test]
fn the_look_ahead_is_the_models_and_must_fit_the_horizon_and_the_window() {
    refused("lookahead", &["0", "11"]);
    let mut cfg =
        TrainConfig::from_toml_str("preset = \"tiny\"\n[classifier]\nlookahead = 3\nlabel_shift = 3\n")
            .unwrap();
    cfg.world_model.epochs = 1;
    cfg.classifier.epochs = 1;
    let out = train(&synthetic::dataset(&SyntheticSpec::SMALL), &cfg).unwrap();
    assert_eq!(out.model.config.classifier_lookahead, 3);
    assert_eq!(TrainConfig::tiny().classifier.lookahead, 5, "the paper's C by default");
}
