//! [`FloatMonitor`]: the tick of `docs/DESIGN.md` in f32, stepped like the core's `Monitor`.

use std::collections::VecDeque;

use foresight_core::config::MonitorConfig;

use crate::draws::{self, POLICY_MODE, PRIOR_MODE};
use crate::float_model::FloatModel;

use super::layers::{LstmRows, accumulate, argmax, concat_rows, l2_normalised, softplus};
use super::nets::FloatNets;
use super::trace::{NoRecord, Recorder, record_rows};
use super::verdict::{FloatMonitorConfig, FloatStatus, FloatVerdict, TrustedRanges};

/// The float reference monitor, stepped tick by tick like the core's `Monitor`.
pub struct FloatMonitor<'m> {
    nets: FloatNets<'m>,
    config: MonitorConfig,
    /// Unit-length bank rows.
    bank: Vec<f32>,
    trusted: Option<TrustedRanges>,
    /// Real `(e, a)` pairs, oldest first, capacity `max(H, W)`.
    history: VecDeque<(Vec<f32>, Vec<f32>)>,
    ood_window: VecDeque<f32>,
    gate: VecDeque<bool>,
    /// Ticks taken into the history so far (the PRNG's tick counter).
    tick: u64,
}

impl<'m> FloatMonitor<'m> {
    pub fn new(model: &'m FloatModel, config: FloatMonitorConfig) -> Self {
        let e = model.latent_dim;
        let bank = config.bank.chunks(e.max(1)).flat_map(l2_normalised).collect();
        Self {
            nets: FloatNets { model },
            config: config.monitor,
            bank,
            trusted: config.trusted,
            history: VecDeque::new(),
            ood_window: VecDeque::new(),
            gate: VecDeque::new(),
            tick: 0,
        }
    }

    pub fn model(&self) -> &'m FloatModel {
        self.nets.model
    }

    pub fn nets(&self) -> &FloatNets<'m> {
        &self.nets
    }

    /// The latent of the last input taken into the history (None before the first).
    pub fn latest_latent(&self) -> Option<&[f32]> {
        self.history.back().map(|(e, _)| e.as_slice())
    }

    /// Forget the history, the OOD smoothing window and the gate (a new episode).
    pub fn reset(&mut self) {
        self.history.clear();
        self.ood_window.clear();
        self.gate.clear();
        self.tick = 0;
    }

    fn gate_count(&self) -> u16 {
        self.gate.iter().filter(|f| **f).count() as u16
    }

    /// One tick.
    pub fn step(&mut self, obs: &[f32], act: &[f32]) -> FloatVerdict {
        self.step_recorded(obs, act, &mut NoRecord)
    }

    /// Takes `(obs, act)` into the history like a tick but imagines nothing (calibration runs
    /// the expensive part only on some ticks). Returns whether the input was trusted.
    pub fn push_only(&mut self, obs: &[f32], act: &[f32], rec: &mut dyn Recorder) -> bool {
        if !self.admits(obs, act) {
            return false;
        }
        self.tick += 1;
        let e_t = self.nets.encode(obs, rec);
        let cap = self.nets.model.dynamics.history.max(self.nets.model.classifier.window);
        if self.history.len() == cap {
            self.history.pop_front();
        }
        self.history.push_back((e_t, act.to_vec()));
        true
    }

    fn admits(&self, obs: &[f32], act: &[f32]) -> bool {
        let m = self.nets.model;
        obs.len() == m.obs_dim()
            && act.len() == m.action_dim
            && obs.iter().chain(act).all(|v| v.is_finite())
            && self.trusted.as_ref().is_none_or(|r| r.admits(obs, act))
    }

    /// One tick, handing every layer application to `rec` (a [`super::Trace`], calibration statistics).
    pub fn step_recorded(&mut self, obs: &[f32], act: &[f32], rec: &mut dyn Recorder) -> FloatVerdict {
        let m = self.nets.model;
        if !self.admits(obs, act) {
            return FloatVerdict::unscored(FloatStatus::UntrustedInput, self.gate_count());
        }
        let h = m.dynamics.history;
        let w = m.classifier.window;
        let la = usize::from(self.config.classifier_lookahead);
        let tick = self.tick;
        self.tick += 1;

        let e_t = self.nets.encode(obs, rec);
        if self.history.len() == h.max(w) {
            self.history.pop_front();
        }
        self.history.push_back((e_t, act.to_vec()));
        if self.history.len() < h || self.history.len() < w - la {
            return FloatVerdict::unscored(FloatStatus::WarmingUp, self.gate_count());
        }

        let n = usize::from(self.config.futures);
        let (last, imagined) = self.imagine(tick, n, usize::from(self.config.horizon), act, rec);
        let ood_sum: f64 = self.knn_distances(&last, n).iter().map(|&d| f64::from(d)).sum();
        let logits = self.classify_futures(&imagined, n, rec);
        let classes = logits.len() / n.max(1);
        let failures = logits.chunks_exact(classes.max(1)).filter(|l| argmax(l) == 1).count();
        let ood_raw = (ood_sum / n as f64) as f32;
        let s = usize::from(self.config.ood_smoothing);
        if self.ood_window.len() == s {
            self.ood_window.pop_front();
        }
        self.ood_window.push_back(ood_raw);
        let ood_score = self.ood_window.iter().sum::<f32>() / self.ood_window.len() as f32;
        let failure_score = failures as f32 / n as f32;
        let ood = ood_score > self.config.ood_threshold;
        let failure_tick = failure_score >= self.config.failure_threshold;
        if self.gate.len() == usize::from(self.config.gate_window) {
            self.gate.pop_front();
        }
        self.gate.push_back(failure_tick);
        let gate_count = self.gate_count();
        let gated = gate_count >= self.config.gate_count;
        FloatVerdict {
            status: FloatStatus::Scored,
            ask_for_help: ood || gated,
            ood_score,
            ood_raw,
            failure_score,
            ood,
            failure_tick,
            gated,
            gate_count,
        }
    }

    /// The classifier windows of `n` imagined futures from the history as it stands after
    /// [`Self::push_only`], drawn as the tick of that step would draw them: `W` batches (one per
    /// pair) of `n x (E + A)` rows, the last `W - C` real pairs then the `C` imagined ones. `None`
    /// while the history is too short for a tick. The trainer fits the classifier to these, the
    /// windows it will judge in the monitor, not only to real ones.
    pub fn future_windows(&self, n: usize, rec: &mut dyn Recorder) -> Option<Vec<Vec<f32>>> {
        let m = self.nets.model;
        let la = usize::from(self.config.classifier_lookahead);
        let (h, w) = (m.dynamics.history, m.classifier.window);
        if n == 0 || self.history.len() < h || self.history.len() < w - la {
            return None;
        }
        let a_t = self.history.back()?.1.clone();
        let (_, imagined) = self.imagine(self.tick.wrapping_sub(1), n, la, &a_t, rec);
        Some(self.window_steps(&imagined, n))
    }

    /// The `n` imagined futures of a tick, advanced together for `l` steps: their last latents
    /// `e_{t+l}` (`n x E`) and, per imagination step up to the look-ahead, the `n x E` latents
    /// and `n x A` actions.
    fn imagine(
        &self,
        tick: u64,
        n: usize,
        l: usize,
        a_t: &[f32],
        rec: &mut dyn Recorder,
    ) -> (Vec<f32>, Vec<(Vec<f32>, Vec<f32>)>) {
        let m = self.nets.model;
        let (e, hist) = (m.latent_dim, m.dynamics.history);
        let (z_dim, modes) = (m.dynamics.z_dim, m.dynamics.prior_modes);
        let (a_dim, p_modes) = (m.action_dim, m.policy.modes);
        let la = usize::from(self.config.classifier_lookahead).min(l);
        let seed = self.config.seed;
        let real: Vec<f32> = self
            .history
            .iter()
            .skip(self.history.len() - hist)
            .flat_map(|(e, _)| e.iter().copied())
            .collect();
        let hw = hist * e;
        let mut window: Vec<f32> = (0..n).flat_map(|_| real.iter().copied()).collect();
        let mut a_cond: Vec<f32> = (0..n).flat_map(|_| a_t.iter().copied()).collect();
        let mut pstate: Vec<LstmRows> = m.policy.lstm.iter().map(|l| LstmRows::zero(n, l.hidden)).collect();
        let mut imagined = Vec::with_capacity(la);
        for k in 1..=l {
            let emb = self.nets.action_embed(&a_cond, n, rec);
            let cond = concat_rows(&window, &emb, n);
            let head = self.nets.prior(&cond, n, rec);
            let hw_out = head.len() / n.max(1);
            let mut z = Vec::with_capacity(n * z_dim);
            for f in 0..n {
                let head = &head[f * hw_out..(f + 1) * hw_out];
                let logits = &head[..modes];
                let f32_ = f as u32;
                let mode = draws::pick_mode(logits, draws::draw(seed, tick, f32_, k as u32, PRIOR_MODE, 0));
                let mean = &head[modes + mode * z_dim..modes + (mode + 1) * z_dim];
                let std_raw = &head[modes + modes * z_dim + mode * z_dim..][..z_dim];
                let eps = draws::gaussians(seed, tick, f32_, k as u32, z_dim);
                z.extend((0..z_dim).map(|i| mean[i] + (softplus(std_raw[i]) + 1e-4) * eps[i]));
            }
            record_rows(rec, "dynamics.z", &[], &z, n);
            let e_next = self.nets.decode(&concat_rows(&cond, &z, n), n, rec);
            for (win, new) in window.chunks_exact_mut(hw).zip(e_next.chunks_exact(e)) {
                win.copy_within(e.., 0);
                win[hw - e..].copy_from_slice(new);
            }
            // The policy's action at k = l matters only if the classifier window reaches it.
            if k < l || la == l {
                let head = self.nets.policy_step(&e_next, n, &mut pstate, rec);
                let hw_p = head.len() / n.max(1);
                for f in 0..n {
                    let head = &head[f * hw_p..(f + 1) * hw_p];
                    let logits = &head[2 * p_modes * a_dim..];
                    let pm =
                        draws::pick_mode(logits, draws::draw(seed, tick, f as u32, k as u32, POLICY_MODE, 0));
                    let mean = &head[pm * a_dim..(pm + 1) * a_dim];
                    for (o, v) in a_cond[f * a_dim..(f + 1) * a_dim].iter_mut().zip(mean) {
                        *o = v.tanh();
                    }
                }
                record_rows(rec, "policy.action", &[], &a_cond, n);
            }
            if k <= la {
                imagined.push((e_next, a_cond.clone()));
            }
        }
        let last = window.chunks_exact(hw).flat_map(|w| w[hw - e..].iter().copied()).collect();
        (last, imagined)
    }

    /// Per latent row: the mean of `2 - 2 cos` over the `k` nearest bank vectors.
    fn knn_distances(&self, latents: &[f32], n: usize) -> Vec<f32> {
        let e = self.nets.model.latent_dim;
        let count = self.bank.len() / e.max(1);
        if count == 0 {
            return vec![2.0; n]; // no bank: cosine 0 to everything, as the core's zero query
        }
        let q: Vec<f32> = latents.chunks_exact(e).flat_map(l2_normalised).collect();
        let mut cos = vec![0.0f32; n * count];
        accumulate(&q, n, e, &self.bank, count, &mut cos);
        let k = usize::from(self.config.knn_k).min(count).max(1);
        cos.chunks_exact_mut(count)
            .map(|row| {
                row.iter_mut().for_each(|c| *c = 2.0 - 2.0 * *c);
                row.select_nth_unstable_by(k - 1, f32::total_cmp);
                row[..k].iter().sum::<f32>() / k as f32
            })
            .collect()
    }

    /// Classifier logits of every future: its window is the last `W - C` real pairs followed by
    /// its `C` imagined pairs.
    fn classify_futures(
        &self,
        imagined: &[(Vec<f32>, Vec<f32>)],
        n: usize,
        rec: &mut dyn Recorder,
    ) -> Vec<f32> {
        self.nets.classify(&self.window_steps(imagined, n), n, rec)
    }

    /// The classifier's input pairs of every future, one `n x (E + A)` batch per pair.
    fn window_steps(&self, imagined: &[(Vec<f32>, Vec<f32>)], n: usize) -> Vec<Vec<f32>> {
        let w = self.nets.model.classifier.window;
        let real = w - imagined.len();
        let mut steps: Vec<Vec<f32>> = Vec::with_capacity(w);
        for (e, a) in self.history.iter().skip(self.history.len() - real) {
            let pair: Vec<f32> = e.iter().chain(a).copied().collect();
            steps.push((0..n).flat_map(|_| pair.iter().copied()).collect());
        }
        for (e, a) in imagined {
            steps.push(concat_rows(e, a, n));
        }
        steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::float_model::ModelDims;
    use crate::float_monitor::Trace;

    fn small_config(model: &FloatModel) -> FloatMonitorConfig {
        let mut monitor = model.config;
        monitor.futures = 8;
        let bank = (0..16 * model.latent_dim).map(|i| ((i * 37 % 11) as f32) - 5.0).collect();
        FloatMonitorConfig { monitor, bank, trusted: None }
    }

    fn walk(model: &FloatModel, t: usize) -> (Vec<f32>, Vec<f32>) {
        let obs = (0..model.obs_dim()).map(|i| ((t + i) as f32 * 0.1).sin()).collect();
        let act = (0..model.action_dim).map(|i| ((t * 3 + i) as f32 * 0.05).cos() * 0.5).collect();
        (obs, act)
    }

    #[test]
    fn warms_up_then_scores_deterministically() {
        let model = FloatModel::random(&ModelDims::TINY, 3);
        let run = || {
            let mut mon = FloatMonitor::new(&model, small_config(&model));
            (0..14)
                .map(|t| {
                    let (o, a) = walk(&model, t);
                    mon.step(&o, &a)
                })
                .collect::<Vec<_>>()
        };
        let v = run();
        let warm = model.dynamics.history.max(model.classifier.window - 5);
        for (t, verdict) in v.iter().enumerate() {
            let expect = if t + 1 < warm { FloatStatus::WarmingUp } else { FloatStatus::Scored };
            assert_eq!(verdict.status, expect, "tick {t}");
        }
        assert_eq!(v, run());
        let scored = v.last().unwrap();
        assert!(scored.ood_raw >= 0.0 && scored.ood_raw <= 4.0);
        assert!((0.0..=1.0).contains(&scored.failure_score));
    }

    #[test]
    fn future_windows_are_the_windows_a_tick_classifies() {
        let model = FloatModel::random(&ModelDims::TINY, 6);
        let config = small_config(&model);
        let n = usize::from(config.monitor.futures);
        let mut ticked = FloatMonitor::new(&model, config.clone());
        let mut pushed = FloatMonitor::new(&model, config);
        let mut compared = 0;
        for t in 0..14 {
            let (o, a) = walk(&model, t);
            let verdict = ticked.step(&o, &a);
            assert!(pushed.push_only(&o, &a, &mut NoRecord));
            let Some(windows) = pushed.future_windows(n, &mut NoRecord) else {
                assert_eq!(verdict.status, FloatStatus::WarmingUp, "tick {t}");
                continue;
            };
            let logits = pushed.nets().classify(&windows, n, &mut NoRecord);
            let failures = logits.chunks_exact(3).filter(|l| argmax(l) == 1).count();
            assert_eq!(verdict.failure_score, failures as f32 / n as f32, "tick {t}");
            compared += 1;
        }
        assert!(compared > 0);
    }

    #[test]
    fn untrusted_input_changes_no_state() {
        let model = FloatModel::random(&ModelDims::TINY, 4);
        let mut a = FloatMonitor::new(&model, small_config(&model));
        let mut b = FloatMonitor::new(&model, small_config(&model));
        for t in 0..13 {
            let (o, act) = walk(&model, t);
            a.step(&o, &act);
            let mut bad = o.clone();
            bad[1] = f32::NAN;
            let v = b.step(&bad, &act);
            assert_eq!(v.status, FloatStatus::UntrustedInput);
            assert!(v.ask_for_help);
            b.step(&o, &act);
        }
        let (o, act) = walk(&model, 13);
        assert_eq!(a.step(&o, &act), b.step(&o, &act));
    }

    #[test]
    fn trace_records_every_layer() {
        let model = FloatModel::random(&ModelDims::TINY, 5);
        let mut mon = FloatMonitor::new(&model, small_config(&model));
        let mut tr = Trace::default();
        for t in 0..10 {
            let (o, a) = walk(&model, t);
            mon.step_recorded(&o, &a, &mut tr);
        }
        for name in [
            "encoder.0",
            "encoder.1",
            "dynamics.prior_head",
            "dynamics.decoder_out",
            "policy.head",
            "classifier.head.1",
        ] {
            assert!(tr.layers.get(name).is_some_and(|e| e.applications() > 0), "{name}");
        }
        // 8 futures x 10 steps of the decoder on the one scored tick.
        assert_eq!(tr.layers["dynamics.decoder_out"].applications(), 80);
    }
}
