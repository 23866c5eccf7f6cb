//! Random float model -> bundle -> core load -> ticks, with the parity figures against issue 3's
//! targets.

mod common;

use foresight_export::{
    ExportOptions, FloatModel, ModelDims, ParityOptions, RangeMethod, build_bank, export,
};

/// Exports `model` with thresholds placed inside the float score distribution (so both verdict
/// values occur), returns the report.
fn run(dims: &ModelDims, futures: u16, episodes: usize, steps: usize, methods: Vec<RangeMethod>) -> foresight_export::ExportReport {
    let mut model = FloatModel::random(dims, 21);
    model.config.futures = futures;
    let data = common::random_walks(&model, episodes, steps, 5);
    let demo = common::latents(&model, &data);
    let bank = build_bank(&demo, model.latent_dim, 4096);
    let (ood, fail) = common::float_scores(&model, &data, &bank.vectors);
    model.config.ood_threshold = common::quantile(&ood, 0.7);
    model.config.failure_threshold = common::quantile(&fail, 0.5).max(1.0 / f32::from(futures));
    let opts = ExportOptions {
        range_methods: methods,
        parity: Some(ParityOptions { max_ticks: 10_000, ..ParityOptions::default() }),
        ..ExportOptions::default()
    };
    let out = export(&model, &data, &demo, &opts).expect("export");
    println!("{}", out.report);
    out.report
}

#[test]
fn tiny_model_round_trip_meets_parity_targets() {
    let r = run(&ModelDims::TINY, 64, 4, 80, vec![RangeMethod::MinMax]);
    let s = &r.parity.summary;
    assert_eq!(s.status_mismatches, 0);
    assert!(s.scored_ticks > 200);
    assert!(s.float_alarm_ticks > 0 && s.float_alarm_ticks < s.ticks, "thresholds must make both verdicts occur");
    assert!(s.verdict_agreement >= 0.99, "{s}");
    assert!(s.alarm_iou >= 0.99, "{s}");
}
