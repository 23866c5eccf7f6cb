//! Shared test inputs: random-walk episodes in the calibrated range, demo latents from them.
#![allow(dead_code)]

use foresight_export::calibrate::{CalibrationData, CalibrationEpisode};
use foresight_export::float_monitor::{FloatMonitor, FloatMonitorConfig, FloatNets, NoRecord};
use foresight_export::FloatModel;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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
    CalibrationData { episodes: eps }
}

/// The encoder's latent of every observation (the "demo latents").
pub fn latents(model: &FloatModel, data: &CalibrationData) -> Vec<f32> {
    let nets = FloatNets { model };
    let d = model.obs_dim();
    data.episodes.iter().flat_map(|e| e.obs.chunks_exact(d)).flat_map(|o| nets.encode(o, &mut NoRecord)).collect()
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
