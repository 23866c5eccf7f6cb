//! A second plain classifier without imagination: gradient-boosted trees ([`super::gbt`]) on
//! the present and how it got there.
//!
//! Features of step `t` (normalised observations `o`, recorded actions `a`; steps before the
//! episode's start repeat its first): `o_t`, `a_t`, and for each lag `L` in [`LAGS`] the change
//! `o_t - o_{t-L}` and the action `a_{t-L}`. That is the monitor's history, summarised as a tree
//! ensemble can use it (differences at a few horizons instead of stacked frames).
//! The question is the window classifier's: is step `t` one of the steps before an
//! intervention? Training weighs each class (normal, pre-intervention, intervention) by the
//! inverse of its share of the training steps, so that the few pre-intervention steps count as
//! much as the many normal ones, and stops on the validation episodes' weighted log loss. Its
//! score is the trees' probability of the pre-intervention class.

use super::features::{Step, TrainingSet, class_weights, steps};
use super::gbt::{self, Gbt, GbtParams, Rows};
use super::thresholds::Scores;
use crate::data::Dataset;

/// The lags, in steps: the monitor's 10-step window, and 30 and 60 as far back as its tree
/// head's view reaches (`tree_head::VIEW_HISTORY`), so that this classifier sees the same reach.
pub const LAGS: [usize; 6] = [1, 3, 5, 10, 30, 60];

/// Width of one step's features.
pub fn width(data: &Dataset) -> usize {
    (data.obs_dim() + data.action_dim) * (1 + LAGS.len())
}

/// Appends step `s`'s features to `out`.
fn push(data: &Dataset, obs: &[Vec<f32>], s: Step, out: &mut Vec<f32>) {
    let (d, a) = (data.obs_dim(), data.action_dim);
    let o = &obs[s.episode];
    let act = &data.episodes[s.episode].actions;
    out.extend_from_slice(&o[s.t * d..(s.t + 1) * d]);
    out.extend_from_slice(&act[s.t * a..(s.t + 1) * a]);
    for lag in LAGS {
        let u = s.t.saturating_sub(lag);
        out.extend((0..d).map(|k| o[s.t * d + k] - o[u * d + k]));
        out.extend_from_slice(&act[u * a..(u + 1) * a]);
    }
}

/// The training rows of `episodes`, class-weighted by `weights`.
fn rows(data: &Dataset, obs: &[Vec<f32>], episodes: &[usize], weights: &[f64; 3]) -> Rows {
    let picked = steps(data, episodes);
    let mut r = Rows { width: width(data), ..Default::default() };
    r.x.reserve(picked.len() * r.width);
    for s in picked {
        push(data, obs, s, &mut r.x);
        let c = data.episodes[s.episode].classes[s.t] as usize;
        r.y.push(c == 1);
        r.w.push(weights[c]);
    }
    r
}

/// The trained trees.
pub struct LagTrees {
    gbt: Gbt,
}

impl LagTrees {
    /// Trains on the steps of the training episodes, stops early on those of the validation ones.
    pub fn train(set: &TrainingSet<'_>, params: &GbtParams) -> Self {
        let TrainingSet { data, obs, train, val, progress, .. } = *set;
        let weights = class_weights(data, train);
        let started = std::time::Instant::now();
        let gbt = gbt::fit(&rows(data, obs, train, &weights), &rows(data, obs, val, &weights), params);
        if progress {
            eprintln!(
                "lag trees: {} trees of at most {} leaves on {} features, validation log loss {:.4}, {:.1} s",
                gbt.trees.len(),
                params.max_leaves,
                gbt.width,
                gbt.val_loss.iter().copied().fold(f64::INFINITY, f64::min),
                started.elapsed().as_secs_f64()
            );
        }
        Self { gbt }
    }

    /// The probability of class 1 at every step of every episode of `data` (normalised `obs`).
    pub fn scores(&self, data: &Dataset, obs: &[Vec<f32>]) -> Scores {
        let mut x = Vec::with_capacity(self.gbt.width);
        data.episodes
            .iter()
            .enumerate()
            .map(|(e, ep)| {
                (0..ep.len())
                    .map(|t| {
                        x.clear();
                        push(data, obs, Step { episode: e, t }, &mut x);
                        1.0 / (1.0 + (-self.gbt.logit(&x)).exp())
                    })
                    .collect()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_steps_features_are_the_present_and_its_changes_at_the_lags() {
        let data = super::super::features::scalar_episode(
            (0..12).map(|t| (t * t) as f32).collect(),
            (0..12).map(|t| 100.0 + t as f32).collect(),
        );
        let obs = vec![data.episodes[0].obs.clone()];
        let mut row = Vec::new();
        push(&data, &obs, Step { episode: 0, t: 4 }, &mut row);
        // o_4 = 16, a_4 = 104; lag 1: 16 - 9, a_3; lag 3: 16 - 1, a_1; lags 5, 10, 30 and 60
        // reach back before the start, so they see step 0.
        let start = [16.0, 100.0];
        let expected: Vec<f32> =
            [16.0, 104.0, 7.0, 103.0, 15.0, 101.0].into_iter().chain(start.repeat(4)).collect();
        assert_eq!(row, expected);
        // At step 11: lag 10 sees step 1 (121 - 1, a_1); lags 30 and 60 still see step 0.
        row.clear();
        push(&data, &obs, Step { episode: 0, t: 11 }, &mut row);
        assert_eq!(row[8..], [120.0, 101.0, 121.0, 100.0, 121.0, 100.0]);
        assert_eq!(row.len(), width(&data));
    }
}
