//! Controller-scale figures: bundle size against the f32 weights (asserted, in every build) and
//! the export time with a 100k-latent demo bank (run in release:
//! `cargo test --release -p foresight-export --test controller_scale -- --ignored --nocapture`).

mod common;

use std::time::Instant;

use foresight_export::{CalibrationOptions, ExportOptions, ModelDims, ParityOptions, export};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_latents(n: usize, dim: usize, seed: u64) -> Vec<f32> {
    // Trajectory-like latents: random walks restarted every 500 frames.
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x = vec![0.0f32; dim];
    let mut out = Vec::with_capacity(n * dim);
    for t in 0..n {
        if t % 500 == 0 {
            x.iter_mut().for_each(|v| *v = rng.random_range(-1.0..1.0));
        }
        x.iter_mut().for_each(|v| *v += rng.random_range(-0.03..0.03));
        out.extend_from_slice(&x);
    }
    out
}

#[test]
fn controller_scale_bundle_is_at_most_30_percent_of_f32() {
    let model = common::exercised_model(&ModelDims::CONTROLLER, 1);
    let data = common::random_walks(&model, 1, 12, 2);
    let demo = random_latents(4096, model.latent_dim, 3);
    let opts = ExportOptions {
        calibration: CalibrationOptions {
            futures: 1,
            max_imagined_ticks: 1,
            ..CalibrationOptions::default()
        },
        parity: None,
        ..ExportOptions::default()
    };
    let out = export(&model, &data, &demo, &opts).unwrap();
    let r = &out.report;
    let ratio = r.bundle_bytes as f64 / r.float_bytes as f64;
    println!(
        "controller scale: bundle {} bytes, f32 weights + bank {} bytes, ratio {:.4}",
        r.bundle_bytes, r.float_bytes, ratio
    );
    assert_eq!(r.bank_size, 4096);
    assert!(ratio <= 0.30, "bundle is {:.1} % of the f32 weights", 100.0 * ratio);
}

#[test]
#[ignore = "release-mode measurement (about a minute)"]
fn controller_scale_export_time() {
    let mut model = common::exercised_model(&ModelDims::CONTROLLER, 1);
    let data = common::random_walks(&model, 4, 100, 2);
    common::balance_classifier(&mut model, &data);
    let demo = random_latents(100_000, model.latent_dim, 3);
    let t = Instant::now();
    let opts = ExportOptions { parity: None, ..ExportOptions::default() };
    let out = export(&model, &data, &demo, &opts).unwrap();
    let export_s = t.elapsed().as_secs_f64();
    println!("export without parity: {export_s:.2} s\n{}", out.report);
    if std::env::var_os("CONTROLLER_PARITY").is_none() {
        return; // the 40-tick N = 200 parity run takes minutes
    }
    let opts = ExportOptions {
        parity: Some(ParityOptions { max_ticks: 40, ..ParityOptions::default() }),
        ..ExportOptions::default()
    };
    let t = Instant::now();
    let out = export(&model, &data, &demo, &opts).unwrap();
    println!(
        "export with a 40-tick parity run (N = 200): {:.2} s\n{}",
        t.elapsed().as_secs_f64(),
        out.report
    );
}
