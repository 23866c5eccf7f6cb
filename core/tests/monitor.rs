//! The monitor tick: warm-up, untrusted inputs, the gate through the monitor, `step` ==
//! `begin` + `advance`, determinism, work bounds.

mod common;

use common::{TestDims, bundle, inputs, random_model, test_config, tiny};
use foresight_core::bundle::Bundle;
use foresight_core::format::Dims;
use foresight_core::monitor::{Monitor, MonitorError, Reason, Untrusted, Verdict};
use foresight_export::quantize::QuantModel;

/// Ticks before the first scored one: `max(H, W - C) - 1`.
fn warmup(m: &QuantModel) -> usize {
    let d = &m.header.dims;
    (d.history as usize).max(d.classifier_window as usize - m.header.config.classifier_lookahead as usize) - 1
}

fn run_steps(bytes: &[u8], ticks: usize, phase: f32) -> Vec<Verdict> {
    let b = Bundle::load(bytes).unwrap();
    let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut mon = Monitor::new(&b, &mut mem).unwrap();
    let d = b.header().dims;
    (0..ticks)
        .map(|t| {
            let (o, a) = inputs(&d, t, phase);
            mon.step(&o, &a)
        })
        .collect()
}

#[test]
fn warms_up_then_scores() {
    for (dims, seed) in [(TestDims::TINY, 21), (TestDims::DEEP, 22)] {
        let m = random_model(&dims, test_config(seed), seed);
        let vs = run_steps(&bundle(&m), 10, 0.0);
        let w = warmup(&m);
        for (t, v) in vs.iter().enumerate() {
            assert_eq!(v.tick, t as u64);
            if t < w {
                assert_eq!(v.reason, Reason::WarmingUp, "tick {t}");
                assert!(!v.ask_for_help);
                assert_eq!((v.ood_sum, v.failure_votes, v.gate_count), (0, 0, 0));
            } else {
                assert_ne!(v.reason, Reason::WarmingUp, "tick {t}");
                assert_ne!(v.reason, Reason::UntrustedInput);
                // Distances are in [0, 4] per future: the raw sum is bounded by N * 4 * 2^16.
                assert!(v.ood_tick_sum <= 5 * 4 * 65536);
                assert!(v.ood_tick_sum > 0, "random latents are not all on the bank");
                assert!(v.failure_votes <= 5);
                let n_scored = (t - w + 1).min(3) as u32;
                assert_eq!(v.ood_terms, 5 * n_scored);
                assert_eq!(v.ask_for_help, v.ood || v.gate_count >= 2);
                assert_eq!(v.failure_score, v.failure_votes as f32 / 5.0);
                assert_eq!(v.failure_tick, v.failure_votes >= 3, "beta 0.6 of 5 futures = 3 votes");
                assert_eq!(v.failure_tick, v.failure_score >= 0.6);
                assert_eq!(v.ood, v.ood_score > 0.5);
            }
        }
    }
}

#[test]
fn ood_threshold_and_smoothing_decide_exactly() {
    let m = tiny(23);
    let vs = run_steps(&bundle(&m), 12, 0.3);
    for v in vs.iter().filter(|v| v.reason != Reason::WarmingUp) {
        // The displayed score is the exact sum over the exact count, rounded once to f32.
        let exact = v.ood_sum as f64 / (v.ood_terms as f64 * 65536.0);
        assert_eq!(v.ood, v.ood_score > 0.5, "{v:?}");
        assert_eq!(v.ood_score, exact as f32);
    }
    // The smoothed sum is the sum of the last three raw sums.
    let scored: Vec<_> = vs.iter().filter(|v| v.reason != Reason::WarmingUp).collect();
    for i in 2..scored.len() {
        let s: u64 = scored[i - 2..=i].iter().map(|v| v.ood_tick_sum).sum();
        assert_eq!(scored[i].ood_sum, s);
    }
}

#[test]
fn extreme_thresholds_drive_both_tests() {
    // alpha < 0: every scored tick is OOD. beta = 0: every scored tick is a failure tick, so the
    // gate (K = 2 of P = 3) fires from the second scored tick on.
    let mut m = tiny(24);
    m.header.config.ood_threshold = -1.0;
    m.header.config.failure_threshold = 0.0;
    let vs = run_steps(&bundle(&m), 8, 0.0);
    let w = warmup(&m);
    for (t, v) in vs.iter().enumerate().skip(w) {
        assert!(v.ood && v.failure_tick && v.ask_for_help);
        let scored = t - w + 1;
        assert_eq!(v.gate_count as usize, scored.min(3));
        assert_eq!(v.reason, if scored >= 2 { Reason::Both } else { Reason::Ood }, "tick {t}");
    }
    // alpha huge, beta > 1: nothing ever fires.
    let mut m = tiny(24);
    m.header.config.ood_threshold = 10.0;
    m.header.config.failure_threshold = 1.5;
    for v in run_steps(&bundle(&m), 8, 0.0).iter().skip(warmup(&m)) {
        assert_eq!(v.reason, Reason::None);
        assert!(!v.ask_for_help && !v.ood && !v.failure_tick);
    }
}

#[test]
fn failure_gate_alone_gives_reason_failure() {
    let mut m = tiny(25);
    m.header.config.ood_threshold = 10.0;
    m.header.config.failure_threshold = 0.0;
    let vs = run_steps(&bundle(&m), 8, 0.0);
    let w = warmup(&m);
    assert_eq!(vs[w].reason, Reason::None, "1 failure tick of the last 3 < K = 2");
    assert!(vs[w].failure_tick);
    for v in &vs[w + 1..] {
        assert_eq!(v.reason, Reason::Failure);
        assert!(v.ask_for_help);
    }
}

#[test]
fn untrusted_inputs_ask_for_help_and_change_nothing() {
    let m = tiny(26);
    let bytes = bundle(&m);
    let b = Bundle::load(&bytes).unwrap();
    let d: Dims = b.header().dims;
    let mut mem_a = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut mem_b = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut clean = Monitor::new(&b, &mut mem_a).unwrap();
    let mut dirty = Monitor::new(&b, &mut mem_b).unwrap();
    for t in 0..10 {
        let (o, a) = inputs(&d, t, 0.1);
        let next_tick = t as u64;
        // Bad samples before every good one, each rejected with its reason.
        let mut bad = Vec::new();
        let mut o2 = o.clone();
        o2[t % o.len()] = f32::NAN;
        bad.push((o2, a.clone(), Untrusted::Observation((t % o.len()) as u16)));
        let mut a2 = a.clone();
        a2[t % a.len()] = if t % 2 == 0 { f32::INFINITY } else { f32::NEG_INFINITY };
        bad.push((o.clone(), a2, Untrusted::Action((t % a.len()) as u16)));
        let mut o3 = o.clone();
        o3[0] = 2.0 + 1e-3; // just outside [-2, 2]
        bad.push((o3, a.clone(), Untrusted::Observation(0)));
        let mut a3 = a.clone();
        a3[1] = -1.0001;
        bad.push((o.clone(), a3, Untrusted::Action(1)));
        bad.push((o[..o.len() - 1].to_vec(), a.clone(), Untrusted::ObservationLength));
        bad.push((o.clone(), vec![0.0; a.len() + 1], Untrusted::ActionLength));
        for (bo, ba, why) in bad {
            let v = dirty.step(&bo, &ba);
            assert_eq!(v.reason, Reason::UntrustedInput);
            assert!(v.ask_for_help);
            assert_eq!(v.untrusted, why);
            assert_eq!(v.tick, next_tick, "an untrusted sample gets no tick index");
            // The incremental form too.
            dirty.begin(&bo, &ba);
            assert_eq!(dirty.advance(0).map(|v| v.reason), Some(Reason::UntrustedInput));
            assert_eq!(dirty.advance(100), None);
        }
        let vc = clean.step(&o, &a);
        let vd = dirty.step(&o, &a);
        assert_eq!(vc.to_bytes(), vd.to_bytes(), "tick {t}: rejected samples changed the state");
    }
    // The range edges themselves are trusted.
    let (mut o, mut a) = inputs(&d, 0, 0.0);
    o[0] = 2.0;
    o[1] = 0.25 - 2.0;
    a[0] = -1.0;
    a[2] = 1.0;
    assert_ne!(clean.step(&o, &a).reason, Reason::UntrustedInput);
}

#[test]
fn step_equals_begin_plus_advance_for_every_budget() {
    for (dims, seed) in [(TestDims::TINY, 27), (TestDims::DEEP, 28)] {
        let m = random_model(&dims, test_config(seed), seed);
        let bytes = bundle(&m);
        let reference = run_steps(&bytes, 9, 0.7);
        let b = Bundle::load(&bytes).unwrap();
        let d = b.header().dims;
        for budget in [1u32, 2, 3, 4, 7, 11, 1000] {
            let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
            let mut mon = Monitor::new(&b, &mut mem).unwrap();
            let units = mon.tick_units();
            assert_eq!(units, 5 * (4 + 2));
            for (t, want) in reference.iter().enumerate() {
                let (o, a) = inputs(&d, t, 0.7);
                mon.begin(&o, &a);
                let mut calls = 0u32;
                let v = loop {
                    calls += 1;
                    if let Some(v) = mon.advance(budget) {
                        break v;
                    }
                    assert!(calls <= units, "no progress");
                };
                assert_eq!(v.to_bytes(), want.to_bytes(), "budget {budget}, tick {t}");
                if want.reason != Reason::WarmingUp {
                    // Each call does at most `budget` units and at least one: exactly this many calls.
                    assert_eq!(calls, units.div_ceil(budget), "budget {budget}");
                }
                assert_eq!(mon.advance(budget), None, "the verdict is returned once");
            }
        }
    }
}

#[test]
fn zero_budget_does_no_work() {
    let m = tiny(29);
    let bytes = bundle(&m);
    let reference = run_steps(&bytes, 6, 0.0);
    let b = Bundle::load(&bytes).unwrap();
    let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut mon = Monitor::new(&b, &mut mem).unwrap();
    let d = b.header().dims;
    for (t, want) in reference.iter().enumerate() {
        let (o, a) = inputs(&d, t, 0.0);
        mon.begin(&o, &a);
        if want.reason != Reason::WarmingUp {
            for _ in 0..50 {
                assert_eq!(mon.advance(0), None);
            }
        }
        let v = mon.advance(u32::MAX).unwrap();
        assert_eq!(v.to_bytes(), want.to_bytes());
    }
}

#[test]
fn same_inputs_give_identical_verdict_bytes() {
    let m = tiny(30);
    let bytes = bundle(&m);
    let a = run_steps(&bytes, 12, 0.2);
    let b = run_steps(&bytes, 12, 0.2);
    let ab: Vec<_> = a.iter().map(Verdict::to_bytes).collect();
    let bb: Vec<_> = b.iter().map(Verdict::to_bytes).collect();
    assert_eq!(ab, bb);
    // A different seed changes the imagined futures (and so, with overwhelming likelihood, a
    // score somewhere in 12 ticks): the PRNG is really keyed by the bundle seed.
    let mut m2 = m.clone();
    m2.header.config.seed ^= 1;
    let c: Vec<_> =
        run_steps(&bundle(&m2), 12, 0.2).iter().map(|v| (v.ood_tick_sum, v.failure_votes)).collect();
    let a2: Vec<_> = a.iter().map(|v| (v.ood_tick_sum, v.failure_votes)).collect();
    assert_ne!(a2, c);
}

#[test]
fn reset_starts_a_new_episode() {
    let m = tiny(31);
    let bytes = bundle(&m);
    let reference = run_steps(&bytes, 7, 0.0);
    let b = Bundle::load(&bytes).unwrap();
    let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut mon = Monitor::new(&b, &mut mem).unwrap();
    let d = b.header().dims;
    for t in 0..5 {
        let (o, a) = inputs(&d, t + 40, 1.0);
        mon.step(&o, &a);
    }
    mon.reset();
    for (t, want) in reference.iter().enumerate() {
        let (o, a) = inputs(&d, t, 0.0);
        assert_eq!(mon.step(&o, &a).to_bytes(), want.to_bytes(), "tick {t}");
    }
}

#[test]
fn scratch_may_be_misaligned_but_not_short() {
    let m = tiny(32);
    let bytes = bundle(&m);
    let reference = run_steps(&bytes, 6, 0.0);
    let b = Bundle::load(&bytes).unwrap();
    let need = Monitor::scratch_bytes(&b);
    let mut mem = vec![0u8; need + 3];
    for off in 0..4 {
        let mut mon = Monitor::new(&b, &mut mem[off..off + need]).unwrap();
        let d = b.header().dims;
        for (t, want) in reference.iter().enumerate() {
            let (o, a) = inputs(&d, t, 0.0);
            assert_eq!(mon.step(&o, &a).to_bytes(), want.to_bytes());
        }
    }
    let mut short = vec![0u8; need - 1];
    assert_eq!(
        Monitor::new(&b, &mut short).err(),
        Some(MonitorError::ScratchTooSmall { needed: need, found: need - 1 })
    );
}

#[test]
fn abandoned_tick_keeps_its_sample_but_scores_nothing() {
    let m = tiny(33);
    let b_bytes = bundle(&m);
    let b = Bundle::load(&b_bytes).unwrap();
    let d = b.header().dims;
    let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut mon = Monitor::new(&b, &mut mem).unwrap();
    for t in 0..6 {
        let (o, a) = inputs(&d, t, 0.0);
        mon.step(&o, &a);
    }
    let (o, a) = inputs(&d, 6, 0.0);
    mon.begin(&o, &a);
    assert_eq!(mon.advance(3), None);
    let (o, a) = inputs(&d, 7, 0.0);
    let v = mon.step(&o, &a);
    assert_eq!(v.tick, 7, "the abandoned tick kept its index");
    assert_eq!(v.ood_terms, 5 * 3);
}

/// Not a timed test (ignored by default): prints the scratch size and the wall time of one tick
/// at the controller scale (E 64, policy 1 x 256 with 5 modes, dynamics hidden 256
/// with 2 blocks, z 16 with 10 modes, H 10, classifier 1 x 128, bank 4096, N 200, l 10):
/// `cargo test --release -p foresight-core --test monitor -- --ignored --nocapture`.
#[test]
#[ignore]
fn controller_scale_tick() {
    let mut cfg = foresight_core::config::MonitorConfig::PAPER;
    cfg.seed = 1;
    let m = random_model(&TestDims::CONTROLLER, cfg, 1);
    let bytes = bundle(&m);
    let b = Bundle::load(&bytes).unwrap();
    let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut mon = Monitor::new(&b, &mut mem).unwrap();
    let macs = mon.unit_macs();
    let units = mon.tick_units();
    let d = b.header().dims;
    let mut times = Vec::new();
    for t in 0..14 {
        let (o, a) = inputs(&d, t, 0.0);
        let start = std::time::Instant::now();
        let v = mon.step(&o, &a);
        if v.reason != Reason::WarmingUp {
            times.push(start.elapsed());
        }
    }
    let tick_macs = macs.imagine * 200 * 10 + macs.ood * 200 + macs.classify * 200;
    let best = times.iter().min().unwrap();
    println!(
        "bundle {} B, scratch {} B, {} units, {:.1} M MACs/tick, best tick {:?} ({:.1} GMAC/s)",
        bytes.len(),
        Monitor::scratch_bytes(&b),
        units,
        tick_macs as f64 / 1e6,
        best,
        tick_macs as f64 / best.as_secs_f64() / 1e9
    );
}
