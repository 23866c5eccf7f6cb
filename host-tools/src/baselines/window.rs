//! The plain learned classifier: the monitor's question without imagination.
//!
//! An MLP (256, 256, ReLU) on the stacked window of the last `W` = 10 (normalised observation,
//! action) pairs the monitor's classifier sees, three classes as the monitor's classifier
//! (normal, pre-intervention, intervention), trained with the same class-balanced sampling
//! (a class uniformly among those present, then a window of it). Its score is the softmax
//! probability of class 1 on the real window ending at the current step: where the monitor asks
//! "will the imagined future look like the steps before an intervention", this asks it of the
//! present. The epoch with the lowest class-balanced validation cross-entropy is kept.

use rand::Rng;

use super::features::{Step, TrainingSet, push_window, steps, window_width};
use super::nets::{fit, forward_rows, tensor};
use super::thresholds::Scores;
use crate::data::Dataset;
use crate::train::samples::evenly_spaced;

/// Steps of history the classifier sees (the monitor's classifier window).
pub const WINDOW: usize = 10;

/// The trained classifier.
pub struct WindowClassifier {
    net: crate::train::nets::Mlp,
    width: usize,
}

fn rows(data: &Dataset, obs: &[Vec<f32>], picked: &[Step]) -> Vec<f32> {
    let mut x = Vec::with_capacity(picked.len() * window_width(data, WINDOW));
    for s in picked {
        push_window(data, obs, *s, WINDOW, &mut x);
    }
    x
}

fn class(data: &Dataset, s: Step) -> usize {
    data.episodes[s.episode].classes[s.t] as usize
}

impl WindowClassifier {
    /// Trains on the steps of the training episodes, selects on those of the validation ones.
    pub fn train(set: &TrainingSet<'_>, seed: u64) -> Self {
        let TrainingSet { data, obs, train, val, fit: fit_opts, progress } = *set;
        let width = window_width(data, WINDOW);
        let mut by_class: [Vec<Step>; 3] = Default::default();
        for s in steps(data, train) {
            by_class[class(data, s)].push(s);
        }
        let present: Vec<usize> = (0..3).filter(|&c| !by_class[c].is_empty()).collect();
        let val_steps = evenly_spaced(&steps(data, val), 8192);
        let val_x = rows(data, obs, &val_steps);
        let pool: Vec<Step> = by_class.iter().flatten().copied().collect();
        let offsets: Vec<usize> = by_class
            .iter()
            .scan(0, |acc, c| {
                let o = *acc;
                *acc += c.len();
                Some(o)
            })
            .collect();
        let (nets, _) = fit(
            "window classifier",
            &[vec![width, 256, 256, 3]],
            fit_opts,
            seed,
            progress,
            |rng, n| {
                (0..n)
                    .map(|_| {
                        let c = present[rng.random_range(0..present.len())];
                        offsets[c] + rng.random_range(0..by_class[c].len())
                    })
                    .collect()
            },
            |nets, idx, device, _| {
                let picked: Vec<Step> = idx.iter().map(|&i| pool[i]).collect();
                let mut y = vec![0.0f32; picked.len() * 3];
                for (i, s) in picked.iter().enumerate() {
                    y[i * 3 + class(data, *s)] = 1.0;
                }
                let logits =
                    nets.parts[0].forward(tensor(rows(data, obs, &picked), picked.len(), width, device));
                crate::train::losses::cross_entropy(logits, tensor(y, picked.len(), 3, device))
            },
            |nets| balanced_ce(&forward_rows(&nets.parts[0], &val_x, width), &val_steps, data),
        );
        Self { net: nets.parts.into_iter().next().expect("one net"), width }
    }

    /// Probability of class 1 at every step of every episode of `data` (normalised `obs`).
    pub fn scores(&self, data: &Dataset, obs: &[Vec<f32>]) -> Scores {
        data.episodes
            .iter()
            .enumerate()
            .map(|(e, ep)| {
                let picked: Vec<Step> = (0..ep.len()).map(|t| Step { episode: e, t }).collect();
                let logits = forward_rows(&self.net, &rows(data, obs, &picked), self.width);
                logits.chunks_exact(3).map(|l| softmax(l)[1]).collect()
            })
            .collect()
    }
}

/// Class probabilities of one row of three logits.
pub fn softmax(l: &[f32]) -> [f32; 3] {
    let m = l.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e = [(l[0] - m).exp(), (l[1] - m).exp(), (l[2] - m).exp()];
    let s = e[0] + e[1] + e[2];
    [e[0] / s, e[1] / s, e[2] / s]
}

/// Mean over the classes present of each class's mean cross-entropy.
fn balanced_ce(logits: &[f32], steps: &[Step], data: &Dataset) -> f64 {
    let mut sum = [0.0f64; 3];
    let mut n = [0usize; 3];
    for (l, s) in logits.chunks_exact(3).zip(steps) {
        let c = class(data, *s);
        sum[c] -= f64::from(softmax(l)[c].max(1e-12).ln());
        n[c] += 1;
    }
    let present: Vec<usize> = (0..3).filter(|&c| n[c] > 0).collect();
    present.iter().map(|&c| sum[c] / n[c] as f64).sum::<f64>() / present.len().max(1) as f64
}
