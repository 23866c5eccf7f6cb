//! The OOD threshold calibrated on in-distribution episodes: alpha is the asked quantile of the
//! int8 monitor's OOD score on them (never below the configured alpha), it is the value in the
//! written bundle's header, and the float reference uses the same value in the parity run.

mod common;

use foresight_core::bundle::Bundle;
use foresight_core::monitor::{Monitor, Reason};
use foresight_export::{
    AlignedBytes, CalibrationData, ExportOptions, ModelDims, OodThreshold, ParityOptions, export,
};

/// A tiny model, a bank from three random walks and two more as in-distribution data.
fn setup(configured: f32) -> (foresight_export::FloatModel, CalibrationData, Vec<f32>) {
    let mut model = common::exercised_model(&ModelDims::TINY, 31);
    model.config.futures = 16;
    model.config.ood_threshold = configured;
    // As the host pipeline does: every episode calibrates the ranges, the bank leaves the
    // in-distribution ones out.
    let all = common::random_walks(&model, 5, 50, 7);
    let bank_data = CalibrationData { episodes: all.episodes[..3].to_vec(), ..Default::default() };
    let demo = common::latents(&model, &bank_data);
    let data = CalibrationData { in_distribution: all.episodes[3..].to_vec(), episodes: all.episodes };
    (model, data, demo)
}

fn options(q: f32) -> ExportOptions {
    ExportOptions {
        ood_threshold: OodThreshold::InDistribution { quantile: q },
        parity: Some(ParityOptions { max_ticks: 60, ..ParityOptions::default() }),
        ..ExportOptions::default()
    }
}

/// The int8 OOD scores of the scored ticks of `data.in_distribution` under `bytes`.
fn scores(bytes: &[u8], data: &CalibrationData, d: usize, a: usize) -> Vec<f32> {
    let aligned = AlignedBytes::new(bytes);
    let b = Bundle::load(aligned.as_slice()).unwrap();
    let mut scratch = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut m = Monitor::new(&b, &mut scratch).unwrap();
    let mut out = Vec::new();
    for ep in &data.in_distribution {
        m.reset();
        for (o, act) in ep.obs.chunks_exact(d).zip(ep.actions.chunks_exact(a)) {
            let v = m.step(o, act);
            if !matches!(v.reason, Reason::WarmingUp | Reason::UntrustedInput) {
                out.push(v.ood_score);
            }
        }
    }
    out
}

#[test]
fn alpha_is_the_in_distribution_quantile_and_reaches_the_header() {
    // A configured alpha of 0 is below every score: the quantile decides.
    let (model, data, demo) = setup(0.0);
    let out = export(&model, &data, &demo, &options(0.9)).expect("export");
    let o = out.report.ood_threshold;
    let s = scores(&out.bundle_bytes, &data, model.obs_dim(), model.action_dim);
    assert!(s.len() >= 60, "{} scored ticks", s.len());
    assert_eq!(o.ticks, s.len());
    assert!(o.chosen > 0.0);
    let above = s.iter().filter(|&&v| v > o.chosen).count() as f64 / s.len() as f64;
    assert!(above <= 0.1 + 1.0 / s.len() as f64, "{above} of the ticks exceed alpha = {}", o.chosen);
    assert!(
        s.iter().filter(|&&v| v >= o.chosen).count() as f64 / s.len() as f64 >= 0.1 - 1.0 / s.len() as f64
    );
    let aligned = AlignedBytes::new(&out.bundle_bytes);
    let header_alpha = Bundle::load(aligned.as_slice()).unwrap().config().ood_threshold;
    assert_eq!(header_alpha, o.chosen);
    assert_eq!(out.quantized.header.config.ood_threshold, o.chosen);
    // The parity run's float monitor used the same alpha: the float and int8 OOD flags agree.
    assert!(out.report.parity.summary.ood_flag_agreement >= 0.9, "{}", out.report.parity.summary);
}

#[test]
fn the_configured_alpha_is_a_floor_and_no_data_keeps_it() {
    let (model, data, demo) = setup(3.5);
    let out = export(&model, &data, &demo, &options(0.9)).expect("export");
    assert_eq!(out.report.ood_threshold.chosen, 3.5);
    assert!(out.report.ood_threshold.ticks > 0);
    let empty = CalibrationData { in_distribution: Vec::new(), ..data };
    let (mut model, _, _) = setup(0.0);
    model.config.ood_threshold = 0.05;
    let out = export(&model, &empty, &demo, &options(0.9)).expect("export");
    assert_eq!(out.report.ood_threshold.chosen, 0.05);
    assert_eq!(out.report.ood_threshold.ticks, 0);
}
