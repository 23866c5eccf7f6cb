//! Shared test inputs: random-walk episodes in the calibrated range, demo latents from them.
#![allow(dead_code)]

use foresight_export::FloatModel;
use foresight_export::calibrate::{CalibrationData, CalibrationEpisode};
use foresight_export::float_monitor::{FloatMonitor, FloatMonitorConfig, FloatNets, NoRecord};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A random model whose classifier and prior heads are sharpened so that the classifier's argmax
/// and the mode picks depend on the input (a default random head is dominated by its bias, so
/// its argmax would be constant and the failure test would never be exercised).
pub fn exercised_model(dims: &foresight_export::ModelDims, seed: u64) -> FloatModel {
    let mut m = FloatModel::random(dims, seed);
    let last = m.classifier.head.last_mut().unwrap();
    last.weight.iter_mut().for_each(|w| *w *= 8.0);
    last.bias.iter_mut().for_each(|b| *b = 0.0);
    let modes = m.dynamics.prior_modes;
    let ph = &mut m.dynamics.prior_head;
    ph.weight[..modes * ph.in_dim].iter_mut().for_each(|w| *w *= 4.0);
    m
}

/// Centres the classifier's logits over `data` (per-class mean subtracted from the last bias),
/// so that every class wins for some futures and the failure score varies.
pub fn balance_classifier(m: &mut FloatModel, data: &CalibrationData) {
    let mut mon_cfg = m.config;
    mon_cfg.futures = 8;
    let name = format!("classifier.head.{}", m.classifier.head.len() - 1);
    let mut trace = foresight_export::float_monitor::Trace::default();
    {
        let cfg = FloatMonitorConfig { monitor: mon_cfg, bank: Vec::new(), trusted: None };
        let mut mon = FloatMonitor::new(m, cfg);
        let (d, a) = (m.obs_dim(), m.action_dim);
        let ep = &data.episodes[0];
        for (o, act) in ep.obs.chunks_exact(d).zip(ep.actions.chunks_exact(a)).take(30) {
            mon.step_recorded(o, act, &mut trace);
        }
    }
    let out = &trace.layers[&name].output;
    let n = out.len() / 3;
    let mut mean = [0.0f32; 3];
    for row in out.chunks_exact(3) {
        for c in 0..3 {
            mean[c] += row[c] / n as f32;
        }
    }
    let last = m.classifier.head.last_mut().unwrap();
    for c in 0..3 {
        last.bias[c] -= mean[c];
    }
}

/// `episodes` random walks of `steps` ticks: observations in about [-2, 2] (the normalised
/// range of a random model), actions in [-1, 1], both moving a little each tick.
pub fn random_walks(model: &FloatModel, episodes: usize, steps: usize, seed: u64) -> CalibrationData {
    let (d, a) = (model.obs_dim(), model.action_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut eps = Vec::new();
    for _ in 0..episodes {
        let mut o: Vec<f32> = (0..d).map(|_| rng.random_range(-1.5..1.5)).collect();
        let mut act: Vec<f32> = (0..a).map(|_| rng.random_range(-0.8..0.8)).collect();
        let (mut obs, mut actions) = (Vec::new(), Vec::new());
        for _ in 0..steps {
            for v in o.iter_mut() {
                *v = (*v + rng.random_range(-0.15..0.15)).clamp(-2.0, 2.0);
            }
            for v in act.iter_mut() {
                *v = (*v + rng.random_range(-0.1..0.1)).clamp(-1.0, 1.0);
            }
            obs.extend_from_slice(&o);
            actions.extend_from_slice(&act);
        }
        eps.push(CalibrationEpisode { obs, actions });
    }
    CalibrationData { episodes: eps, ..Default::default() }
}

/// The encoder's latent of every observation (the "demo latents").
pub fn latents(model: &FloatModel, data: &CalibrationData) -> Vec<f32> {
    let nets = FloatNets { model };
    let d = model.obs_dim();
    data.episodes
        .iter()
        .flat_map(|e| e.obs.chunks_exact(d))
        .flat_map(|o| nets.encode(o, &mut NoRecord))
        .collect()
}

/// Float OOD and failure scores over `data` (scored ticks), with the given bank.
pub fn float_scores(model: &FloatModel, data: &CalibrationData, bank: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let (d, a) = (model.obs_dim(), model.action_dim);
    let (mut ood, mut fail) = (Vec::new(), Vec::new());
    for ep in &data.episodes {
        let cfg = FloatMonitorConfig { monitor: model.config, bank: bank.to_vec(), trusted: None };
        let mut m = FloatMonitor::new(model, cfg);
        for (o, act) in ep.obs.chunks_exact(d).zip(ep.actions.chunks_exact(a)) {
            let v = m.step(o, act);
            if v.status == foresight_export::FloatStatus::Scored {
                ood.push(v.ood_score);
                fail.push(v.failure_score);
            }
        }
    }
    (ood, fail)
}

pub fn quantile(v: &[f32], q: f64) -> f32 {
    let mut s = v.to_vec();
    s.sort_by(f32::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}
