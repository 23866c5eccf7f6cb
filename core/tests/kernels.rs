//! Every kernel against an f64 reference, with the tolerance each one is allowed and why.

use foresight_core::kernels::*;
use foresight_export::prepare::{
    bank_vector, fold_weight_sums, layer_norm_fold, mode_weight_table, pack_weights, quantize_multiplier,
};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

/// Small deterministic generator for test data (splitmix64).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn i8(&mut self) -> i8 {
        self.next() as i8
    }
    fn range(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next() % (hi - lo + 1) as u64) as i64
    }
    fn f64(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.f64().max(1e-300), self.f64());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

/// A dense layer built from row-major data, owning its slices.
struct Dense {
    in_dim: usize,
    out_dim: usize,
    row_major: Vec<i8>,
    packed: Vec<i8>,
    bias: Vec<i32>,
    sums: Vec<i32>,
    mult: Vec<i32>,
    shift: Vec<i8>,
    lo: i32,
    hi: i32,
}

impl Dense {
    fn random(rng: &mut Rng, out_dim: usize, in_dim: usize, lo: i32) -> Self {
        let row_major: Vec<i8> = (0..out_dim * in_dim).map(|_| rng.i8().max(-127)).collect();
        let mut packed = vec![0; weights_len(out_dim, in_dim)];
        pack_weights(&row_major, out_dim, in_dim, &mut packed);
        let mut sums = vec![0; out_dim];
        fold_weight_sums(&packed, out_dim, in_dim, &mut sums);
        let bias = (0..out_dim).map(|_| rng.range(-20_000, 20_000) as i32).collect();
        // Multipliers around 1 / (127 * sqrt(in)) so outputs use the int8 range and saturate.
        let (mult, shift) = (0..out_dim)
            .map(|_| {
                let real = (0.3 + 2.0 * rng.f64()) / (127.0 * (in_dim as f64).sqrt());
                quantize_multiplier(real).unwrap()
            })
            .unzip();
        Self { in_dim, out_dim, row_major, packed, bias, sums, mult, shift, lo, hi: 127 }
    }
    fn params(&self) -> DenseParams<'_> {
        DenseParams {
            in_dim: self.in_dim,
            out_dim: self.out_dim,
            weights: &self.packed,
            bias: &self.bias,
            weight_sums: &self.sums,
            multiplier: &self.mult,
            shift: &self.shift,
            lo: self.lo,
            hi: self.hi,
        }
    }
    /// Accumulators from the row-major weights (independent of the packed layout): the exact
    /// product by nalgebra, in i64 (nalgebra multiplies in the element type: widen first).
    fn acc_ref(&self, x: &[i8], batch: usize) -> Vec<i64> {
        let w = DMatrix::from_row_iterator(
            self.out_dim,
            self.in_dim,
            self.row_major.iter().map(|&v| i64::from(v)),
        );
        // Column b of the input matrix is batch row b.
        let x = DMatrix::from_iterator(self.in_dim, batch, x.iter().map(|&v| i64::from(v)));
        let bias = DVector::from_iterator(self.out_dim, self.bias.iter().map(|&b| i64::from(b)));
        let acc = w * x;
        acc.column_iter().flat_map(|col| (col + &bias).iter().copied().collect::<Vec<_>>()).collect()
    }
}

#[test]
fn requantize_equals_exact_rounding() {
    let mut rng = Rng(1);
    for _ in 0..200_000 {
        let acc = rng.next() as i32;
        let m = rng.range(1 << 30, (1 << 31) - 1) as i32;
        let shift = rng.range(-30, 31) as i8;
        let r = 31 + shift as i32;
        // floor(acc * m / 2^r + 1/2), exactly, in i128.
        let num = acc as i128 * m as i128 * 2 + (1i128 << r);
        let want = num.div_euclid(1i128 << (r + 1));
        let want = want.clamp(i32::MIN as i128, i32::MAX as i128) as i32;
        assert_eq!(requantize(acc, m, shift, i32::MIN, i32::MAX), want, "{acc} {m} {shift}");
    }
    // Ties go up, also for negative values.
    let half = 1 << 30; // multiplier 0.5 with shift 0
    for acc in -9..=9 {
        let want = (acc as f64 / 2.0 + 0.5).floor() as i32;
        assert_eq!(requantize(acc, half, 0, -128, 127), want);
    }
    assert_eq!(requantize(1 << 20, i32::MAX, -30, -128, 127), 127);
    assert_eq!(requantize(-(1 << 20), i32::MAX, -30, -128, 127), -128);
    assert_eq!(rounding_shift(-3, 1), -1);
    assert_eq!(rounding_shift(5, 1), 3);
}

#[test]
fn dense_matches_reference() {
    let mut rng = Rng(2);
    for &(out_dim, in_dim, batch) in
        &[(1, 1, 1), (16, 4, 3), (17, 5, 2), (33, 63, 4), (40, 130, 5), (3, 257, 1)]
    {
        for lo in [-128, 0] {
            let d = Dense::random(&mut rng, out_dim, in_dim, lo);
            assert!(d.params().is_consistent());
            let x: Vec<i8> = (0..batch * in_dim).map(|_| rng.i8()).collect();
            let acc_ref = d.acc_ref(&x, batch);
            for kx in Kernels::available() {
                let mut acc = vec![0; batch * out_dim];
                kx.dense_s8_acc(&d.params(), &x, batch, &mut acc);
                let mut y = vec![0; batch * out_dim];
                kx.dense_s8(&d.params(), &x, batch, &mut y);
                for (k, (&a, &yv)) in acc_ref.iter().zip(&y).enumerate() {
                    assert_eq!(acc[k] as i64, a, "{}", kx.name());
                    let o = k % out_dim;
                    let real = a as f64 * multiplier_value(d.mult[o], d.shift[o]);
                    let want = real.clamp(lo as f64, 127.0);
                    // One rounding (half up) of the exact product, then the clamp.
                    let at = format!("{} {out_dim}x{in_dim} {k}: {yv} {want}", kx.name());
                    assert!((yv as f64 - want).abs() <= 0.5 + 1e-9, "{at}");
                }
            }
        }
    }
}

#[test]
fn dense_is_total_on_inconsistent_shapes() {
    let mut rng = Rng(3);
    let d = Dense::random(&mut rng, 20, 9, -128);
    let x = vec![1i8; 9 * 3];
    let short = DenseParams { weights: &d.packed[..100], bias: &d.bias[..3], ..d.params() };
    assert!(!short.is_consistent());
    let zero = DenseParams { in_dim: 0, ..d.params() };
    for kx in Kernels::available() {
        let mut y = vec![0i8; 5];
        kx.dense_s8(&d.params(), &x, 3, &mut y); // output too short
        let mut y = vec![0i8; 200];
        kx.dense_s8(&d.params(), &x[..7], 3, &mut y); // input too short
        kx.dense_s8(&short, &x, 3, &mut y);
        kx.dense_s8(&zero, &x, 3, &mut y);
        let mut acc = vec![0i32; 7];
        kx.dense_s8_acc(&short, &x, 3, &mut acc);
    }
    // A wrong weight sum is caught by the loader check.
    let mut bad = d.sums.clone();
    bad[4] += 1;
    assert!(!DenseParams { weight_sums: &bad, ..d.params() }.is_consistent());
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

#[test]
fn tables_are_monotone_and_accurate() {
    for q in -128i32..=127 {
        let x = q as f64 / 16.0;
        assert!((sigmoid_q15(q as i8) as f64 - (sigmoid(x) * 32768.0).min(32767.0)).abs() <= 0.5);
        assert!((tanh_q15(q as i8) as f64 - (x.tanh() * 32768.0).clamp(-32767.0, 32767.0)).abs() <= 0.5);
        let sp = (1.0 + x.exp()).ln() + 1e-4;
        assert!((softplus_q12(q as i8) as f64 - sp * 4096.0).abs() <= 0.5);
        if q > -128 {
            let p = (q - 1) as i8;
            assert!(sigmoid_q15(q as i8) >= sigmoid_q15(p));
            assert!(tanh_q15(q as i8) >= tanh_q15(p));
            assert!(softplus_q12(q as i8) >= softplus_q12(p));
        }
    }
    // Interpolated tanh: monotone over every Q11 input, within 2e-4 of tanh.
    let mut prev = i16::MIN;
    for c in i16::MIN..=i16::MAX {
        let t = tanh_q11_to_q15(c);
        assert!(t >= prev, "{c}");
        prev = t;
        let want = (c as f64 / 2048.0).tanh();
        assert!((t as f64 / 32768.0 - want).abs() < 2e-4, "{c} {t} {want}");
    }
}

fn normal_cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
}

#[test]
fn gaussian_table_is_the_normal_quantile() {
    let t = &tables::INV_NORMAL_Q12;
    for i in 0..4096 {
        let p = (i as f64 + 0.5) / 4096.0;
        let v = t[i] as f64 / 4096.0;
        // The exact quantile lies within half a Q12 step of the entry.
        assert!(normal_cdf(v - 0.5 / 4096.0) <= p && p <= normal_cdf(v + 0.5 / 4096.0), "{i}");
        assert_eq!(t[i], -t[4095 - i]);
        if i > 0 {
            assert!(t[i] > t[i - 1]);
        }
    }
    let var: f64 = t.iter().map(|&v| (v as f64 / 4096.0).powi(2)).sum::<f64>() / 4096.0;
    assert!((var - 1.0).abs() < 0.01, "{var}");
    assert_eq!(gaussian_q12(0x8000_0000), t[2048]);
    assert_eq!(gaussian_f32(0xFFFF_FFFF), t[4095] as f32 / 4096.0);
}

#[test]
fn lstm_cell_matches_float() {
    let mut rng = Rng(4);
    for _ in 0..100_000 {
        let (i, f, g, o) = (rng.i8(), rng.i8(), rng.i8(), rng.i8());
        let c = rng.range(-30_000, 30_000) as i16;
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
    let gates = Dense::random(&mut rng, 4 * hd, n_in + hd, -128);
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

#[test]
fn layer_norm_matches_float() {
    let mut rng = Rng(6);
    for &n in &[1usize, 2, 7, 64, 256, 300] {
        let batch = 4;
        let gamma: Vec<f32> = (0..n).map(|_| (rng.normal() * 0.7) as f32).collect();
        let beta: Vec<f32> = (0..n).map(|_| (rng.normal() * 0.3) as f32).collect();
        let (eps, s_in, s_out) = (1e-5f32, 0.02f32, 0.03f32);
        let (mut m, mut sh, mut bias) = (vec![0; n], vec![0; n], vec![0; n]);
        let eps_term = layer_norm_fold(&gamma, &beta, eps, s_in, s_out, &mut m, &mut sh, &mut bias).unwrap();
        let p =
            LayerNormParams { dim: n, multiplier: &m, shift: &sh, bias: &bias, eps_term, lo: -128, hi: 127 };
        assert!(p.is_consistent());
        let mut x: Vec<i16> = (0..batch * n).map(|_| rng.range(-256, 254) as i16).collect();
        // A constant row and a nearly constant one (variance dominated by eps).
        x[..n].iter_mut().for_each(|v| *v = 17);
        let mut y = vec![0i8; batch * n];
        layer_norm_s16(&p, &x, batch, &mut y);
        for b in 0..batch {
            let row: Vec<f64> = x[b * n..(b + 1) * n].iter().map(|&v| v as f64 * s_in as f64).collect();
            let mean = row.iter().sum::<f64>() / n as f64;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
            for c in 0..n {
                let z = (row[c] - mean) / (var + eps as f64).sqrt();
                let want = ((gamma[c] as f64 * z + beta[c] as f64) / s_out as f64).clamp(-128.0, 127.0);
                // Two roundings (bias, then the requantization) of a value computed to ~2^-20.
                let got = y[b * n + c] as f64;
                assert!((got - want).abs() <= 1.0 + 1e-3, "n={n} b={b} c={c}: {got} {want}");
            }
        }
    }
    assert!(layer_norm_fold(&[1.0], &[0.0, 1.0], 1e-5, 1.0, 1.0, &mut [0], &mut [0], &mut [0]).is_none());
    assert!(layer_norm_fold(&[1.0], &[0.0], 1e-5, 0.0, 1.0, &mut [0], &mut [0], &mut [0]).is_none());
}

#[test]
fn pick_mode_follows_the_softmax() {
    let mut rng = Rng(7);
    for trial in 0..200 {
        let m = 1 + trial % 10;
        let scale = 0.01 + 0.2 * rng.f64();
        let table = mode_weight_table(scale);
        let logits: Vec<i8> = (0..m).map(|_| rng.i8()).collect();
        let max = *logits.iter().max().unwrap() as f64;
        let w: Vec<f64> = logits.iter().map(|&l| ((l as f64 - max) * scale).exp()).collect();
        let total: f64 = w.iter().sum();
        let mut cdf = vec![0.0];
        for v in &w {
            cdf.push(cdf.last().unwrap() + v / total);
        }
        for k in 0..512u32 {
            let draw = rng.next() as u32;
            let u = uniform_f32(draw) as f64;
            let j = pick_mode(&logits, &table, draw);
            // The pick's interval contains u, up to the table's 2^-24 rounding per mode.
            let tol = 1e-6;
            assert!(cdf[j] - tol <= u && u < cdf[j + 1] + tol, "{trial} {k}: {j} {u} {cdf:?}");
        }
    }
    assert_eq!(pick_mode(&[], &mode_weight_table(0.1), 123), 0);
    // A dominant mode is always picked; a mode at weight 0 never.
    assert_eq!(pick_mode(&[-128, 127], &mode_weight_table(1.0), u32::MAX), 1);
    assert_eq!(pick_mode(&[127, -128], &mode_weight_table(1.0), u32::MAX), 0);
}

#[test]
fn sample_z_matches_float() {
    let mut rng = Rng(8);
    let s_z = 1.0 / 32.0;
    let (m, sh) = quantize_multiplier(STD_EPS_SCALE / s_z).unwrap();
    let n = 4096;
    let means: Vec<i8> = (0..n).map(|_| rng.i8()).collect();
    let raw: Vec<i8> = (0..n).map(|_| rng.i8()).collect();
    let d: Vec<u32> = (0..n).map(|_| rng.next() as u32).collect();
    let mut z = vec![0i8; n];
    sample_z_s8(&means, &raw, &d, m, sh, &mut z);
    for k in 0..n {
        let std = (1.0 + (raw[k] as f64 / 16.0).exp()).ln() + 1e-4;
        let want = (means[k] as f64 * s_z + std * gaussian_f32(d[k]) as f64) / s_z;
        // The Q12 softplus table (0.5/4096 * |eps| <= 5e-4, i.e. 0.016 in z units) and one
        // rounding, then the int8 clamp.
        assert!((z[k] as f64 - want.clamp(-128.0, 127.0)).abs() <= 0.52, "{k}");
    }
}

#[test]
fn mode_action_matches_float() {
    let s_mean = 1.0 / 40.0;
    let s_act: Vec<f64> = vec![1.0 / 127.0, 0.9 / 127.0, 1.1 / 127.0];
    let (qm, qs) = quantize_multiplier(s_mean * 2048.0).unwrap();
    let (mult, shift): (Vec<i32>, Vec<i8>) =
        s_act.iter().map(|s| quantize_multiplier(Q15_SCALE / s).unwrap()).unzip();
    let p = ModeActionParams { q11_multiplier: qm, q11_shift: qs, multiplier: &mult, shift: &shift };
    for q in -128i32..=127 {
        let means = [q as i8; 3];
        let mut a = [0i8; 3];
        mode_action_s8(&p, &means, &mut a);
        for d in 0..3 {
            let want = ((q as f64 * s_mean).tanh() / s_act[d]).clamp(-127.0, 127.0);
            // Q11 rounding and the interpolated table (< 5e-4), times 1/s_act, plus the rounding.
            assert!((a[d] as f64 - want).abs() <= 0.5 + 5e-4 / s_act[d], "{q} {d}: {} {want}", a[d]);
        }
    }
}

/// The packed stored form of a float bank.
struct Bank {
    dim: usize,
    rows: Vec<i8>,
    packed: Vec<i8>,
    sums: Vec<i32>,
    inv: Vec<u32>,
}

impl Bank {
    fn new(vectors: &[Vec<f32>], dim: usize) -> Self {
        let count = vectors.len();
        let mut rows = vec![0i8; count * dim];
        let inv: Vec<u32> =
            vectors.iter().zip(rows.chunks_mut(dim)).map(|(v, r)| bank_vector(v, r)).collect();
        let mut packed = vec![0; weights_len(count, dim)];
        pack_weights(&rows, count, dim, &mut packed);
        let mut sums = vec![0; count];
        fold_weight_sums(&packed, count, dim, &mut sums);
        Self { dim, rows, packed, sums, inv }
    }
    fn params(&self) -> KnnBank<'_> {
        KnnBank {
            count: self.inv.len(),
            dim: self.dim,
            vectors: &self.packed,
            sums: &self.sums,
            inv_norm: &self.inv,
        }
    }
}

#[test]
fn knn_matches_float() {
    let mut rng = Rng(9);
    for &(count, dim, k) in &[(1usize, 3usize, 5usize), (5, 8, 5), (37, 17, 5), (300, 64, 16), (100, 64, 1)] {
        let vectors: Vec<Vec<f32>> =
            (0..count).map(|_| (0..dim).map(|_| rng.normal() as f32).collect()).collect();
        let bank = Bank::new(&vectors, dim);
        assert!(bank.params().is_consistent());
        // The stored form keeps each direction.
        for (v, r) in vectors.iter().zip(bank.rows.chunks(dim)) {
            let dot: f64 = v.iter().zip(r).map(|(&a, &b)| a as f64 * b as f64).sum();
            let nv: f64 = v.iter().map(|&a| (a as f64).powi(2)).sum::<f64>().sqrt();
            let nr: f64 = r.iter().map(|&a| (a as f64).powi(2)).sum::<f64>().sqrt();
            assert!(dot / (nv * nr) > 0.999);
        }
        let batch = 6;
        let mut queries: Vec<i8> = (0..batch * dim).map(|_| rng.i8()).collect();
        // One query is a bank vector itself (distance 0 at k = 1), one is zero.
        queries[..dim].copy_from_slice(&bank.rows[..dim]);
        queries[dim..2 * dim].iter_mut().for_each(|v| *v = 0);
        let mut out = vec![0u32; batch];
        knn_distance_s8_scalar(&bank.params(), &queries, batch, k, &mut out);
        for kx in Kernels::available() {
            let mut got = vec![0u32; batch];
            kx.knn_distance_s8(&bank.params(), &queries, batch, k, &mut got);
            assert_eq!(got, out, "{}", kx.name());
        }
        for b in 0..batch {
            let q = &queries[b * dim..(b + 1) * dim];
            let nq: f64 = q.iter().map(|&a| (a as f64).powi(2)).sum::<f64>().sqrt();
            let want = if nq == 0.0 {
                2.0
            } else {
                let mut cos: Vec<f64> = bank
                    .rows
                    .chunks(dim)
                    .map(|r| {
                        let dot: f64 = q.iter().zip(r).map(|(&a, &b)| a as f64 * b as f64).sum();
                        let nr: f64 = r.iter().map(|&a| (a as f64).powi(2)).sum::<f64>().sqrt();
                        dot / (nq * nr)
                    })
                    .collect();
                cos.sort_by(|a, b| b.partial_cmp(a).unwrap());
                let kk = k.min(count);
                cos[..kk].iter().map(|c| 2.0 - 2.0 * c).sum::<f64>() / kk as f64
            };
            // Q16 output rounding (7.6e-6), the Q31 inverse norms and the Q16 query norm (<3e-5).
            let got = out[b] as f64 / DISTANCE_ONE as f64;
            assert!((got - want).abs() < 5e-5, "{count} {dim} {k} {b}: {got} {want}");
        }
        if k == 1 {
            assert!(out[0] < 4, "self distance {}", out[0]);
        }
    }
}

#[test]
fn argmax_and_residual_sum() {
    assert_eq!(argmax_s8(&[]), 0);
    assert_eq!(argmax_s8(&[-128, -128]), 0);
    assert_eq!(argmax_s8(&[1, 5, 5, 2]), 1);
    assert_eq!(argmax_s8(&[-3, -1, -2]), 1);
    let mut out = [0i16; 3];
    add_s8_to_s16(&[127, -128, 5], &[127, -128, -6], &mut out);
    assert_eq!(out, [254, -256, -1]);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Packing is a bijection on the valid region: the accumulators equal the row-major ones for
    /// any shape, and the weight sums are the row sums.
    #[test]
    fn packing_preserves_the_matrix(out_dim in 1usize..40, in_dim in 1usize..40, seed in any::<u64>()) {
        let mut rng = Rng(seed);
        let d = Dense::random(&mut rng, out_dim, in_dim, -128);
        for o in 0..out_dim {
            let s: i32 = d.row_major[o * in_dim..(o + 1) * in_dim].iter().map(|&w| w as i32).sum();
            prop_assert_eq!(d.sums[o], s);
        }
        let x: Vec<i8> = (0..2 * in_dim).map(|_| rng.i8()).collect();
        let mut acc = vec![0; 2 * out_dim];
        dense_s8_acc_scalar(&d.params(), &x, 2, &mut acc);
        let want: Vec<i32> = d.acc_ref(&x, 2).into_iter().map(|a| a as i32).collect();
        prop_assert_eq!(acc, want);
    }
}
