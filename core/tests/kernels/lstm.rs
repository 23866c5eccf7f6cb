//! The LSTM cell and the LSTM time step.

use foresight_core::kernels::*;

use crate::common::Rng;
use crate::dense::Dense;
use crate::sigmoid;

#[test]
fn lstm_cell_matches_float() {
    let mut rng = Rng(4);
    for _ in 0..100_000 {
        let (i, f, g, o) = (rng.i8(), rng.i8(), rng.i8(), rng.i8());
        let c = rng.int(-30_000, 30_000) as i16;
        let (nc, nh) = lstm_cell(i, f, g, o, c);
        let s = |q: i8| sigmoid(q as f64 / 16.0);
        let cf = s(f) * c as f64 / 2048.0 + s(i) * (g as f64 / 16.0).tanh();
        // Each Q15 table entry is within half a Q15 step (times |c| for f), except tanh near +-1
        // which is clamped to 32767 (one step); then one Q11 rounding; saturation at +-16.
        let half15 = 0.5 / 32768.0;
        let bound = 0.5 / 2048.0 + half15 * (c as f64 / 2048.0).abs() + 3.0 * half15 + 1e-12;
        let cf_sat = cf.clamp(-16.0, 32767.0 / 2048.0);
        assert!((nc as f64 / 2048.0 - cf_sat).abs() <= bound, "{i} {f} {g} {o} {c}");
        // h from the kernel's own c': table errors below 4e-4 times 127, plus the rounding.
        let hf = 127.0 * s(o) * (nc as f64 / 2048.0).tanh();
        assert!((nh as f64 - hf).abs() <= 0.55, "{o} {nc}: {nh} {hf}");
    }
}

#[test]
fn lstm_step_is_gates_then_cell() {
    let mut rng = Rng(5);
    let (n_in, hd, batch) = (7, 12, 3);
    let gates = Dense::random(&mut rng, 4 * hd, n_in + hd, false);
    let p = LstmParams { input_dim: n_in, hidden: hd, gates: gates.params() };
    assert!(p.is_consistent());
    let mut h = vec![0i8; batch * hd];
    let mut c = vec![0i16; batch * hd];
    let mut scratch = vec![0i8; lstm_scratch_len(batch, n_in, hd)];
    for _ in 0..5 {
        let x: Vec<i8> = (0..batch * n_in).map(|_| rng.i8()).collect();
        // Reference: the gate layer on [x, h], then the cell per unit.
        let mut cat = Vec::new();
        for b in 0..batch {
            cat.extend_from_slice(&x[b * n_in..(b + 1) * n_in]);
            cat.extend_from_slice(&h[b * hd..(b + 1) * hd]);
        }
        let mut g = vec![0i8; batch * 4 * hd];
        dense_s8_scalar(&gates.params(), &cat, batch, &mut g);
        let (mut h_ref, mut c_ref) = (h.clone(), c.clone());
        for b in 0..batch {
            for u in 0..hd {
                let row = &g[b * 4 * hd..];
                let (nc, nh) =
                    lstm_cell(row[u], row[hd + u], row[2 * hd + u], row[3 * hd + u], c[b * hd + u]);
                c_ref[b * hd + u] = nc;
                h_ref[b * hd + u] = nh;
            }
        }
        for kx in Kernels::available() {
            let (mut h_got, mut c_got) = (h.clone(), c.clone());
            kx.lstm_step_s8(&p, &x, batch, &mut h_got, &mut c_got, &mut scratch);
            assert_eq!(h_got, h_ref, "{}", kx.name());
            assert_eq!(c_got, c_ref, "{}", kx.name());
        }
        (h, c) = (h_ref, c_ref);
    }
    // Too little scratch: nothing happens (and no panic).
    let before = h.clone();
    for kx in Kernels::available() {
        kx.lstm_step_s8(&p, &[0; 21], batch, &mut h, &mut c, &mut scratch[..10]);
        assert_eq!(h, before, "{}", kx.name());
    }
}
