//! Model selection and early stopping of the world-model and classifier stages: each keeps the
//! epoch with the best validation score, stops when patience runs out, and a run resumed from a
//! checkpoint keeps the same epoch as an uninterrupted one.

use foresight_host::train::synthetic::{self, SyntheticSpec};
use foresight_host::train::{
    ClassifierSelect, Interrupted, TrainConfig, TrainOptions, WorldSelect, train, train_with,
};

fn config() -> TrainConfig {
    let mut c = TrainConfig::tiny();
    c.world_model.epochs = 4;
    c.world_model.select = WorldSelect::PriorRolloutMse;
    c.world_model.patience = Some(1);
    c.classifier.epochs = 4;
    c.classifier.select = ClassifierSelect::BalancedAccuracy;
    c.classifier.patience = Some(1);
    c
}

fn argmin(v: &[f64]) -> usize {
    (0..v.len()).fold(0, |b, i| if v[i] < v[b] { i } else { b })
}

#[test]
fn each_stage_keeps_its_best_validation_epoch_and_stops_after_patience() {
    let data = synthetic::dataset(&SyntheticSpec::SMALL);
    let cfg = config();
    let out = train(&data, &cfg).unwrap();
    let r = &out.report;
    let world: Vec<f64> = r.world_model.iter().map(|e| e.val.unwrap().prior_rollout_mse).collect();
    let best = argmin(&world);
    assert_eq!(r.world_model_best_epoch, Some(best));
    // Either every epoch ran, or the run stopped exactly `patience` epochs after the best.
    assert!(world.len() == cfg.world_model.epochs || world.len() == best + 2, "{world:?}");
    let cls: Vec<f64> = r.classifier.iter().map(|e| -e.val.unwrap().balanced_accuracy).collect();
    let best_c = argmin(&cls);
    assert_eq!(r.classifier_best_epoch, Some(best_c));
    assert!(cls.len() == cfg.classifier.epochs || cls.len() == best_c + 2, "{cls:?}");

    // The kept world model is the one an uninterrupted run of `best + 1` epochs ends with (each
    // epoch's random stream depends only on the seed and the epoch).
    let mut upto = cfg.clone();
    upto.world_model.epochs = best + 1;
    upto.world_model.select = WorldSelect::Last;
    upto.classifier.epochs = 0;
    let short = train(&data, &upto).unwrap();
    assert_eq!(short.model.encoder, out.model.encoder);
    assert_eq!(short.model.dynamics, out.model.dynamics);
}

#[test]
fn selecting_the_last_epoch_runs_every_epoch() {
    let data = synthetic::dataset(&SyntheticSpec::SMALL);
    let mut cfg = config();
    cfg.world_model.select = WorldSelect::Last;
    cfg.classifier.select = ClassifierSelect::Last;
    let out = train(&data, &cfg).unwrap();
    assert_eq!(out.report.world_model.len(), 4);
    assert_eq!(out.report.classifier.len(), 4);
    assert_eq!(out.report.world_model_best_epoch, Some(3));
    assert_eq!(out.report.classifier_best_epoch, Some(3));
}

#[test]
fn a_resumed_run_keeps_the_same_best_epochs() {
    let data = synthetic::dataset(&SyntheticSpec::SMALL);
    let cfg = config();
    let straight = train(&data, &cfg).unwrap();
    let dir = std::env::temp_dir().join(format!("foresight-train-select-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let opts = |budget| TrainOptions::resumable(&dir, budget);
    loop {
        match train_with(&data, &cfg, &opts(Some(1))) {
            Ok(out) => {
                assert_eq!(out.model, straight.model);
                assert_eq!(out.report.world_model_best_epoch, straight.report.world_model_best_epoch);
                assert_eq!(out.report.classifier_best_epoch, straight.report.classifier_best_epoch);
                break;
            }
            Err(e) => assert!(e.downcast_ref::<Interrupted>().is_some(), "{e}"),
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_median_window_selects_on_its_own_and_lies_within_the_rollout_errors() {
    let data = synthetic::dataset(&SyntheticSpec::SMALL);
    let mut cfg = config();
    cfg.world_model.select = WorldSelect::PriorRolloutMedian;
    cfg.world_model.patience = None;
    cfg.classifier.epochs = 0;
    let out = train(&data, &cfg).unwrap();
    let rows: Vec<_> = out.report.world_model.iter().map(|e| e.val.unwrap()).collect();
    assert_eq!(rows.len(), 4);
    for v in &rows {
        // A median of non-negative per-window errors is positive and finite, and at most twice
        // their mean (at least half the windows reach it).
        assert!(v.prior_rollout_median.is_finite() && v.prior_rollout_median > 0.0, "{v:?}");
        assert!(v.prior_rollout_median <= 2.0 * v.prior_rollout_mse * (1.0 + 1e-6), "{v:?}");
    }
    let medians: Vec<f64> = rows.iter().map(|v| v.prior_rollout_median).collect();
    assert_eq!(out.report.world_model_best_epoch, Some(argmin(&medians)), "{medians:?}");
}
