//! kNN distance to the demo bank.

use foresight_core::kernels::*;
use foresight_export::prepare::bank_vector;

use crate::common::Rng;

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
        let (packed, sums) = foresight_export::prepare::pack_with_sums(&rows, count, dim);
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
