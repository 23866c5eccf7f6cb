//! Random float model -> bundle -> core load -> ticks, with the parity figures asserted against
//! the exporter's parity targets (verdict agreement >= 99 % of ticks, alarm-timeline IOU >= 0.99).
//!
//! Inputs that exercise the model: random walks in the calibrated range; the classifier and prior
//! heads sharpened so that the failure vote and the mode picks depend on the input; alpha and beta
//! placed inside the float score distribution so that both verdicts occur (the hardest place
//! for parity: many ticks sit near a threshold).

mod common;

use foresight_export::{
    ExportOptions, ExportReport, ModelDims, ParityOptions, RangeMethod, build_bank, export,
};

pub const MID: ModelDims = ModelDims {
    obs_dim: 16,
    action_dim: 4,
    latent_dim: 16,
    encoder_hidden: 64,
    encoder_layers: 2,
    history: 10,
    z_dim: 8,
    prior_modes: 5,
    prior_hidden: 64,
    decoder_hidden: 64,
    decoder_blocks: 2,
    policy_hidden: 64,
    policy_layers: 1,
    policy_modes: 3,
    classifier_hidden: 32,
    classifier_layers: 1,
    classifier_head_hidden: 32,
    classifier_window: 10,
};

pub fn run(
    dims: &ModelDims,
    futures: u16,
    episodes: usize,
    steps: usize,
    methods: Vec<RangeMethod>,
) -> ExportReport {
    let mut model = common::exercised_model(dims, 21);
    model.config.futures = futures;
    let data = common::random_walks(&model, episodes, steps, 5);
    common::balance_classifier(&mut model, &data);
    let demo = common::latents(&model, &data);
    let bank = build_bank(&demo, model.latent_dim, 4096);
    let (ood, fail) = common::float_scores(&model, &data, &bank.vectors);
    model.config.ood_threshold = common::quantile(&ood, 0.75);
    model.config.failure_threshold = common::quantile(&fail, 0.75).max(1.0 / f32::from(futures));
    let opts = ExportOptions {
        range_methods: methods,
        parity: Some(ParityOptions { max_ticks: 100_000, ..ParityOptions::default() }),
        ..ExportOptions::default()
    };
    let out = export(&model, &data, &demo, &opts).expect("export");
    println!("{}", out.report);
    out.report
}

fn assert_targets(r: &ExportReport) {
    let s = &r.parity.summary;
    assert_eq!(s.status_mismatches, 0, "{s}");
    assert!(s.float_alarm_ticks > 0 && s.float_alarm_ticks < s.scored_ticks, "both verdicts must occur: {s}");
    assert!(s.verdict_agreement >= 0.99, "{s}");
    assert!(s.alarm_iou >= 0.99, "{s}");
}

// The same runs in debug and release (debug is about 50x slower in the core's tick: see the
// crate's notes on the dev profile).

#[test]
fn tiny_model_round_trip_meets_parity_targets() {
    let r = run(&ModelDims::TINY, 32, 3, 70, vec![RangeMethod::Percentile(99.99)]);
    assert!(r.parity.summary.scored_ticks >= 150);
    assert_targets(&r);
}

#[test]
fn mid_model_round_trip_meets_parity_targets() {
    let r = run(&MID, 16, 2, 60, vec![RangeMethod::Percentile(99.99)]);
    assert!(r.parity.summary.scored_ticks >= 90);
    assert_targets(&r);
}

/// The range statistic, by measurement: each candidate is quantized and run through parity on
/// the same model and inputs (`export` keeps the best). Release-mode measurement:
/// `cargo test --release -p foresight-export --test roundtrip calibration_method -- --ignored --nocapture`
#[test]
#[ignore = "release-mode measurement"]
fn calibration_method_by_measurement() {
    let methods = vec![
        RangeMethod::MinMax,
        RangeMethod::Percentile(99.99),
        RangeMethod::Percentile(99.9),
        RangeMethod::Percentile(99.0),
    ];
    let n_mid: u16 = std::env::var("MID_FUTURES").ok().and_then(|v| v.parse().ok()).unwrap_or(16);
    for (name, dims, n) in [("TINY", ModelDims::TINY, 32), ("MID", MID, n_mid)] {
        if std::env::var("ONLY").is_ok_and(|o| o != name) {
            continue;
        }
        let r = run(&dims, n, 3, 70, methods.clone());
        println!("== {name}: chosen {:?}", r.range_method);
        for (m, s) in &r.candidates {
            println!(
                "{name} {m:?}: agreement {:.4} IOU {:.4} ood-flag {:.4} fail-flag {:.4} OOD err mean {:.5} max {:.5} failure err mean {:.5} max {:.5}",
                s.verdict_agreement,
                s.alarm_iou,
                s.ood_flag_agreement,
                s.failure_tick_agreement,
                s.ood_mean_abs_error,
                s.ood_max_abs_error,
                s.failure_mean_abs_error,
                s.failure_max_abs_error
            );
        }
    }
}

/// Diagnosis of the remaining parity gap: the same MID runs with one prior mode and one policy
/// mode (no mode picks, so futures can only drift apart by quantization noise) against the
/// default modes. Release: `... --test roundtrip mode_pick_divergence -- --ignored --nocapture`.
#[test]
#[ignore = "release-mode diagnosis"]
fn mode_pick_divergence() {
    for modes in [1usize, 0] {
        let mut dims = MID;
        if modes == 1 {
            dims.prior_modes = 1;
            dims.policy_modes = 1;
        }
        let r = run(&dims, 16, 3, 70, vec![RangeMethod::Percentile(99.99)]);
        let s = &r.parity.summary;
        println!(
            "MID modes {}/{}: agreement {:.4} IOU {:.4} ood-flag {:.4} fail-flag {:.4} OOD err {:.5} failure err {:.5}",
            dims.prior_modes,
            dims.policy_modes,
            s.verdict_agreement,
            s.alarm_iou,
            s.ood_flag_agreement,
            s.failure_tick_agreement,
            s.ood_mean_abs_error,
            s.failure_mean_abs_error
        );
    }
}
