//! The monitor against a second, deliberately naive implementation of DESIGN.md's tick: one
//! future at a time, `Vec`s everywhere, parameters taken from the test builder's owned tensors
//! (not from the archive), the same kernels. Catches orchestration bugs (window order, head row
//! offsets, history slots, draw counters, classifier directions) that self-consistency tests
//! (`step` == `begin` + `advance`) cannot see.

mod common;

use common::{TestDims, bundle, inputs, random_model, test_config};
use foresight_core::bundle::Bundle;
use foresight_core::kernels::{
    DenseParams, Kernels, KnnBank, LayerNormParams, LstmParams, ModeActionParams, POLICY_MODE, PRIOR_EPS,
    PRIOR_MODE, argmax_s8, dense_s8_scalar, draw, draws, knn_distance_s8_scalar, layer_norm_s16,
    lstm_scratch_len, mode_action_s8, pick_mode, sample_z_s8, seed_key,
};
use foresight_core::monitor::{Monitor, Reason};
use foresight_export::quantize::{QDense, QLstm, QuantModel};

/// The kernel view of `d` with the clamp this use of it asks for (`relu`: `[0, 127]`).
fn params(d: &QDense, relu: bool) -> DenseParams<'_> {
    DenseParams { lo: if relu { 0 } else { -128 }, ..d.params() }
}

fn lin(d: &QDense, relu: bool, x: &[i8]) -> Vec<i8> {
    let mut y = vec![0i8; d.out_dim as usize];
    dense_s8_scalar(&params(d, relu), x, 1, &mut y);
    y
}

fn mlp(layers: &[QDense], x: &[i8], relu_last: bool) -> Vec<i8> {
    let mut x = x.to_vec();
    for (i, l) in layers.iter().enumerate() {
        x = lin(l, relu_last || i + 1 < layers.len(), &x);
    }
    x
}

fn lstm_run(l: &QLstm, x: &[i8], h: &mut [i8], c: &mut [i16]) {
    let p = LstmParams {
        input_dim: l.in_dim as usize,
        hidden: l.hidden as usize,
        gates: params(&l.gates, false),
    };
    let mut scratch = vec![0i8; lstm_scratch_len(1, p.input_dim, p.hidden)];
    Kernels::Scalar.lstm_step_s8(&p, x, 1, h, c, &mut scratch);
}

fn quantize(x: f32, centre: f32, inv: f32) -> i8 {
    (((x - centre) * inv + 0.5).floor()).clamp(-127.0, 127.0) as i8
}

#[derive(Debug, PartialEq)]
struct Tick {
    warm: bool,
    ood_tick_sum: u64,
    ood_sum: u64,
    votes: u32,
    ood: bool,
    failure_tick: bool,
    gate_count: u32,
    reason: Reason,
}

struct Reference<'m> {
    m: &'m QuantModel,
    history: Vec<(Vec<i8>, Vec<i8>)>,
    scored: Vec<u64>,
    gate: Vec<bool>,
    tick: u64,
}

impl<'m> Reference<'m> {
    fn step(&mut self, obs: &[f32], act: &[f32]) -> Tick {
        let m = self.m;
        let cfg = &m.header.config;
        let (h, w, c) = (
            m.header.dims.history as usize,
            m.header.dims.classifier_window as usize,
            cfg.classifier_lookahead as usize,
        );
        let (n, l) = (cfg.futures as usize, cfg.horizon as usize);
        let (a, z) = (m.header.dims.action as usize, m.header.dims.z as usize);
        let (modes, pmodes) = (m.header.dims.prior_modes as usize, m.header.dims.policy_modes as usize);
        let oq: Vec<i8> =
            obs.iter().zip(&m.observation).map(|(&x, q)| quantize(x, q.centre, q.inv_scale)).collect();
        let aq: Vec<i8> =
            act.iter().zip(&m.action).map(|(&x, q)| quantize(x, q.centre, q.inv_scale)).collect();
        let et = mlp(&m.encoder, &oq, false);
        self.history.push((et, aq.clone()));
        let tick = self.tick;
        self.tick += 1;
        if self.history.len() < h.max(w - c) {
            return Tick {
                warm: false,
                ood_tick_sum: 0,
                ood_sum: 0,
                votes: 0,
                ood: false,
                failure_tick: false,
                gate_count: 0,
                reason: Reason::WarmingUp,
            };
        }
        let key = seed_key(cfg.seed);
        let mode_tab = |t: &Vec<u32>| -> [u32; 256] { t.as_slice().try_into().unwrap() };
        let (prior_tab, policy_tab) = (mode_tab(&m.prior_mode_table), mode_tab(&m.policy_mode_table));
        let bank = KnnBank {
            count: m.bank_count,
            dim: m.bank_dim,
            vectors: &m.bank_vectors,
            sums: &m.bank_sums,
            inv_norm: &m.bank_inv_norm,
        };
        let real: Vec<_> = self.history[self.history.len() - (w - c)..].to_vec();
        let (mut ood_sum, mut votes) = (0u64, 0u32);
        for f in 0..n {
            let mut window: Vec<Vec<i8>> =
                self.history[self.history.len() - h..].iter().map(|p| p.0.clone()).collect();
            let mut a_cond = aq.clone();
            let mut ph: Vec<Vec<i8>> = m.policy_lstm.iter().map(|l| vec![0; l.hidden as usize]).collect();
            let mut pc: Vec<Vec<i16>> = m.policy_lstm.iter().map(|l| vec![0; l.hidden as usize]).collect();
            let mut imagined = Vec::new();
            let mut e_last = Vec::new();
            for k in 1..=l {
                let (ff, kk) = (f as u32, k as u32);
                let emb = lin(&m.action_embed, false, &a_cond);
                let mut cond: Vec<i8> = window.concat();
                cond.extend_from_slice(&emb);
                let head = lin(&m.prior_head, false, &mlp(&m.prior, &cond, true));
                let mode = pick_mode(&head[..modes], &prior_tab, draw(key, tick, ff, kk, PRIOR_MODE, 0));
                let means = &head[modes + mode * z..][..z];
                let std_raw = &head[modes + modes * z + mode * z..][..z];
                let mut eps = vec![0u32; z];
                draws(key, tick, ff, kk, PRIOR_EPS, &mut eps);
                let mut zv = vec![0i8; z];
                sample_z_s8(means, std_raw, &eps, m.z_multiplier, m.z_shift, &mut zv);
                let mut dec_in = cond.clone();
                dec_in.extend_from_slice(&zv);
                let mut x = lin(&m.decoder_in, false, &dec_in);
                for b in &m.decoder_blocks {
                    let r = lin(&b.second, true, &lin(&b.first, true, &x));
                    let sum: Vec<i16> = x.iter().zip(&r).map(|(&p, &q)| p as i16 + q as i16).collect();
                    let np = LayerNormParams {
                        dim: b.norm.dim as usize,
                        multiplier: &b.norm.multiplier,
                        shift: &b.norm.shift,
                        bias: &b.norm.bias,
                        eps_term: b.norm.eps_term,
                        lo: -128,
                        hi: 127,
                    };
                    layer_norm_s16(&np, &sum, 1, &mut x);
                }
                let e_next = lin(&m.decoder_out, false, &x);
                window.remove(0);
                window.push(e_next.clone());
                if k < l || k <= c {
                    let mut inp = e_next.clone();
                    for (li, layer) in m.policy_lstm.iter().enumerate() {
                        lstm_run(layer, &inp, &mut ph[li], &mut pc[li]);
                        inp = ph[li].clone();
                    }
                    let ph_out = lin(&m.policy_head, false, &inp);
                    let pm = pick_mode(
                        &ph_out[pmodes * a..][..pmodes],
                        &policy_tab,
                        draw(key, tick, ff, kk, POLICY_MODE, 0),
                    );
                    let mp = ModeActionParams {
                        q11_multiplier: m.q11_multiplier,
                        q11_shift: m.q11_shift,
                        multiplier: &m.action_multiplier,
                        shift: &m.action_shift,
                    };
                    mode_action_s8(&mp, &ph_out[pm * a..][..a], &mut a_cond);
                }
                if k <= c {
                    imagined.push((e_next.clone(), a_cond.clone()));
                }
                if k == l {
                    e_last = e_next;
                }
            }
            let mut d = [0u32; 1];
            knn_distance_s8_scalar(&bank, &e_last, 1, cfg.knn_k as usize, &mut d);
            ood_sum += d[0] as u64;
            // Classifier over [real pairs, imagined pairs].
            let mut seq: Vec<Vec<i8>> =
                real.iter().chain(imagined.iter()).map(|(e, a)| [e.clone(), a.clone()].concat()).collect();
            assert_eq!(seq.len(), w);
            let mut feature = Vec::new();
            for (li, (fl, bl)) in m.classifier_forward.iter().zip(&m.classifier_backward).enumerate() {
                let hd = fl.hidden as usize;
                let mut outs = vec![vec![0i8; 2 * hd]; w];
                let (mut hf, mut cf) = (vec![0i8; hd], vec![0i16; hd]);
                for j in 0..w {
                    lstm_run(fl, &seq[j], &mut hf, &mut cf);
                    outs[j][..hd].copy_from_slice(&hf);
                }
                let (mut hb, mut cb) = (vec![0i8; hd], vec![0i16; hd]);
                for j in (0..w).rev() {
                    lstm_run(bl, &seq[j], &mut hb, &mut cb);
                    outs[j][hd..].copy_from_slice(&hb);
                }
                if li + 1 == m.classifier_forward.len() {
                    feature = [outs[w - 1][..hd].to_vec(), outs[0][hd..].to_vec()].concat();
                }
                seq = outs;
            }
            let logits = mlp(&m.classifier_head, &feature, false);
            if argmax_s8(&logits) == 1 {
                votes += 1;
            }
        }
        self.scored.push(ood_sum);
        let window: Vec<u64> = self.scored.iter().rev().take(cfg.ood_smoothing as usize).copied().collect();
        let smoothed: u64 = window.iter().sum();
        let score = (smoothed as f64 / ((window.len() * n) as f64 * 65536.0)) as f32;
        let ood = score > cfg.ood_threshold;
        let failure_tick = votes as f32 / n as f32 >= cfg.failure_threshold;
        self.gate.push(failure_tick);
        let gate_count = self.gate.iter().rev().take(cfg.gate_window as usize).filter(|&&g| g).count() as u32;
        let gated = gate_count >= cfg.gate_count as u32;
        let reason = match (ood, gated) {
            (true, true) => Reason::Both,
            (true, false) => Reason::Ood,
            (false, true) => Reason::Failure,
            (false, false) => Reason::None,
        };
        Tick {
            warm: true,
            ood_tick_sum: ood_sum,
            ood_sum: smoothed,
            votes,
            ood,
            failure_tick,
            gate_count,
            reason,
        }
    }
}

fn compare(m: &QuantModel, ticks: usize, phase: f32) {
    let bytes = bundle(&m);
    let b = Bundle::load(&bytes).unwrap();
    let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut mon = Monitor::new(&b, &mut mem).unwrap();
    let mut r = Reference { m, history: Vec::new(), scored: Vec::new(), gate: Vec::new(), tick: 0 };
    let mut saw = [false; 2];
    for t in 0..ticks {
        let (o, a) = inputs(&m.header.dims, t, phase);
        let v = mon.step(&o, &a);
        let want = r.step(&o, &a);
        let got = Tick {
            warm: v.reason != Reason::WarmingUp,
            ood_tick_sum: v.ood_tick_sum,
            ood_sum: v.ood_sum,
            votes: v.failure_votes,
            ood: v.ood,
            failure_tick: v.failure_tick,
            gate_count: v.gate_count,
            reason: v.reason,
        };
        assert_eq!(got, want, "tick {t}");
        saw[0] |= want.votes > 0;
        saw[1] |= want.warm && (want.votes as usize) < m.header.config.futures as usize;
    }
    // The comparison is only strong if the classifier's decisions vary.
    assert!(saw[0] && saw[1], "votes never vary: pick another seed for this test");
}

#[test]
fn tiny_monitor_matches_the_naive_reference() {
    for seed in [41, 42, 43] {
        let mut cfg = test_config(seed);
        cfg.failure_threshold = 0.4;
        compare(&random_model(&TestDims::TINY, cfg, seed), 10, 0.4);
    }
}

#[test]
fn deep_monitor_matches_the_naive_reference() {
    // Several LSTM layers everywhere, two decoder blocks, C = l (the policy at k = l is needed).
    for seed in [45, 46, 47] {
        let mut cfg = test_config(seed);
        cfg.horizon = 3;
        cfg.classifier_lookahead = 3;
        cfg.futures = 7;
        compare(&random_model(&TestDims::DEEP, cfg, seed), 9, 1.1);
    }
}
