//! The demo bank: every demo-frame latent reduced to a fixed number of representatives.
//!
//! Method (SPEC.md): L2-normalise the latents, then greedy k-center selection (farthest point
//! first): start from the first latent (deterministic), then repeatedly add the latent farthest
//! from every representative chosen so far. This is the classic 2-approximation of the minimax
//! covering radius, so the bank keeps the *coverage* of the demo distribution (rare but
//! legitimate states stay represented), which is what the kNN OOD test needs.
//!
//! Cost: the textbook loop is `O(n k d)`. Two exact accelerations keep it at seconds for
//! `n = 100k, k = 4096, d = 64`:
//! - each latent remembers its nearest representative; when a new representative `c` arrives, a
//!   whole group (the latents of representative `j`) is skipped if `|c - j| >= 2 r_j`, `r_j` the
//!   group's radius (triangle inequality: nobody in it can get closer to `c`);
//! - the farthest latent is the maximum of the per-group maxima (`O(k)`, not `O(n)`).
//!
//! The result is identical to the plain loop (ties go to the lowest index): the test checks it.
//! If there are no more latents than the bank size, the bank is all of them; if there are more but
//! fewer distinct ones, the bank is all distinct latents (selection stops at distance 0).

/// Row-major `[count x dim]` unit vectors and where they came from.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoBank {
    pub dim: usize,
    /// `[count x dim]`, each row unit length (or zero for a zero latent).
    pub vectors: Vec<f32>,
    /// Index of each selected latent in the input.
    pub source: Vec<usize>,
    /// Largest distance (Euclidean, on the unit sphere) from an input latent to its nearest bank
    /// vector: the covering radius the bank achieves.
    pub radius: f32,
}

impl DemoBank {
    pub fn count(&self) -> usize {
        self.source.len()
    }
}

fn normalise_rows(latents: &[f32], dim: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(latents.len());
    for row in latents.chunks_exact(dim) {
        let n = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        if n > 0.0 && n.is_finite() {
            out.extend(row.iter().map(|v| v / n));
        } else {
            out.extend(std::iter::repeat_n(0.0, dim));
        }
    }
    out
}

#[inline]
fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    // Eight independent partial sums so the loop vectorises.
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            let d = x[i] - y[i];
            acc[i] += d * d;
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| (x - y) * (x - y)).sum();
    acc.iter().sum::<f32>() + tail
}

/// Reduces `latents` (`[n x dim]` row-major) to at most `size` unit vectors by greedy k-center.
pub fn build_bank(latents: &[f32], dim: usize, size: usize) -> DemoBank {
    if dim == 0 || size == 0 || latents.len() < dim {
        return DemoBank { dim, vectors: Vec::new(), source: Vec::new(), radius: 0.0 };
    }
    let x = normalise_rows(latents, dim);
    let n = x.len() / dim;
    if n <= size {
        // Everything fits: keep every latent (the greedy order would only permute them).
        return DemoBank { dim, vectors: x, source: (0..n).collect(), radius: 0.0 };
    }
    let row = |i: usize| &x[i * dim..(i + 1) * dim];

    // Per latent: squared distance to its nearest representative.
    let mut best = vec![f32::INFINITY; n];
    // Per group: members, and (max squared distance, its lowest-index latent).
    let mut members: Vec<Vec<u32>> = Vec::new();
    let mut far: Vec<(f32, u32)> = Vec::new();
    let mut centres: Vec<usize> = Vec::new();

    let mut next = 0usize;
    loop {
        let c = next;
        let g = centres.len();
        centres.push(c);
        let cr = row(c);
        let mut mine = Vec::new();
        if g == 0 {
            for i in 0..n {
                best[i] = sq_dist(row(i), cr);
                mine.push(i as u32);
            }
            members.push(mine);
            far.push((0.0, 0));
        } else {
            // Take from every group that the new centre might improve.
            for j in 0..g {
                let (r2, _) = far[j];
                let dcj = sq_dist(row(centres[j]), cr);
                // |c - j| >= 2 r_j  <=>  dcj >= 4 r_j^2: no member of j can move. The small
                // margin keeps the skip exact despite f32 rounding of the distances.
                if dcj >= 4.0 * r2 * 1.0001 + 1e-6 {
                    continue;
                }
                let old = std::mem::take(&mut members[j]);
                let mut keep = Vec::with_capacity(old.len());
                for &i in &old {
                    let d = sq_dist(row(i as usize), cr);
                    if d < best[i as usize] {
                        best[i as usize] = d;
                        mine.push(i);
                    } else {
                        keep.push(i);
                    }
                }
                members[j] = keep;
                far[j] = group_far(&members[j], &best);
            }
            mine.sort_unstable();
            members.push(mine);
            far.push((0.0, 0));
        }
        far[g] = group_far(&members[g], &best);
        if centres.len() == size.min(n) {
            break;
        }
        // Farthest latent overall: largest distance, then lowest index.
        let mut top = (-1.0f32, u32::MAX);
        for &(d, i) in &far {
            if d > top.0 || (d == top.0 && i < top.1) {
                top = (d, i);
            }
        }
        if top.0 <= 0.0 {
            break; // every remaining latent duplicates a representative
        }
        next = top.1 as usize;
    }
    let radius = far.iter().map(|f| f.0).fold(0.0f32, f32::max).sqrt();
    let mut vectors = Vec::with_capacity(centres.len() * dim);
    for &c in &centres {
        vectors.extend_from_slice(row(c));
    }
    DemoBank { dim, vectors, source: centres, radius }
}

fn group_far(members: &[u32], best: &[f32]) -> (f32, u32) {
    let mut top = (0.0f32, u32::MAX);
    for &i in members {
        let d = best[i as usize];
        if d > top.0 || (d == top.0 && i < top.1) {
            top = (d, i);
        }
    }
    if top.1 == u32::MAX { (0.0, 0) } else { top }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The textbook O(n k d) loop, for comparison.
    fn naive(latents: &[f32], dim: usize, size: usize) -> Vec<usize> {
        let x = normalise_rows(latents, dim);
        let n = x.len() / dim;
        let mut best = vec![f32::INFINITY; n];
        let mut out = vec![0usize];
        while out.len() < size.min(n) {
            let c = *out.last().unwrap();
            for i in 0..n {
                best[i] = best[i].min(sq_dist(&x[i * dim..(i + 1) * dim], &x[c * dim..(c + 1) * dim]));
            }
            let mut top = (0.0f32, usize::MAX);
            for (i, &d) in best.iter().enumerate() {
                if d > top.0 {
                    top = (d, i);
                }
            }
            if top.1 == usize::MAX {
                break;
            }
            out.push(top.1);
        }
        out
    }

    /// Random-walk latents (trajectories, like demo frames).
    fn walks(n: usize, dim: usize, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut x = vec![0.0f32; dim];
        let mut out = Vec::with_capacity(n * dim);
        for t in 0..n {
            if t % 200 == 0 {
                x.iter_mut().for_each(|v| *v = rng.random_range(-1.0..1.0));
            }
            x.iter_mut().for_each(|v| *v += rng.random_range(-0.05..0.05));
            out.extend_from_slice(&x);
        }
        out
    }

    #[test]
    fn matches_the_textbook_loop() {
        for (n, dim, size, seed) in [(500, 8, 64, 1), (2000, 16, 128, 2), (300, 4, 299, 3)] {
            let x = walks(n, dim, seed);
            let bank = build_bank(&x, dim, size);
            assert_eq!(bank.source, naive(&x, dim, size), "n={n}");
        }
    }

    #[test]
    fn fewer_latents_than_the_bank_keeps_all_distinct() {
        let x = walks(10, 4, 5);
        let bank = build_bank(&x, 4, 64);
        assert_eq!(bank.count(), 10);
        assert_eq!(bank.source, (0..10).collect::<Vec<_>>());
        // More latents than the bank but only 10 distinct: the bank stops at the distinct ones.
        let mut dup = x.clone();
        for _ in 0..10 {
            dup.extend_from_slice(&x[..4]);
        }
        assert_eq!(build_bank(&dup, 4, 16).count(), 10);
        for r in bank.vectors.chunks(4) {
            assert!((r.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn covering_radius_shrinks_with_size() {
        let x = walks(3000, 8, 9);
        let r: Vec<f32> = [16, 64, 256].iter().map(|&s| build_bank(&x, 8, s).radius).collect();
        assert!(r[0] > r[1] && r[1] > r[2], "{r:?}");
    }
}
