//! The monitor's imagination read by boosted trees: a failure head for the monitor's own latents,
//! the observations and the imagined futures, fitted with the lag trees' booster
//! ([`super::gbt`]) instead of the BiLSTM classifier, and the same trees without the imagination
//! (the ablation that says what imagining adds).
//!
//! Every step of an episode is walked through export's float reference monitor (the trained
//! encoder, dynamics and policy; the draws of a tick, as [`crate::train`]'s imagined windows).
//! Features of step `t` (real latents `e`, recorded actions `a`; steps before the episode's
//! start repeat its first):
//! - `e_t`, `a_t`, and for each lag `L` in [`LAGS`] the change `e_t - e_{t-L}` and `a_{t-L}`
//!   (the lag trees' features, in the latent space; up to 9 they fall inside the dynamics'
//!   10-step history, 30 and 60 inside the longer history a tree head's bundle keeps,
//!   `tree_head::VIEW_HISTORY`);
//! - the normalised observation `o_t` and its change `o_t - o_{t-L}` at each lag (the lag trees'
//!   kind of feature, at these lags; the int8 tree head reads them from its view since bundle
//!   format 5);
//! - with imagination, for each imagined step `k` in [`AHEAD`] of one future, the change
//!   `e^_{t+k} - e_t` and the imagined action `a^_{t+k}`: one row per future, and the step's
//!   score is the mean probability over the futures.
//!
//! These are the int8 tree head's candidates (`tree_head::candidates`) in float: every feature is
//! a cell of the monitor's history, imagined window or observation history, or the difference of
//! two of them, so the core can compute each from its int8 state. The question,
//! the class weights and the stopping are the lag trees' ([`super::lags`]).

use foresight_export::FloatModel;
use foresight_export::calibrate::TensorStats;
use foresight_export::float_monitor::NoRecord;

use super::features::{Step, TrainingSet, class_weights, steps};
use super::gbt::{self, Gbt, GbtParams, Rows};
use super::thresholds::Scores;
use crate::data::{Dataset, StepClass};
use crate::train::imagined::{episode_walker, over_episodes};

/// Lags of the real latents, actions and observations, in steps.
pub const LAGS: [usize; 6] = [1, 3, 5, 9, 30, 60];
/// Imagined steps read from each future (within the classifier's look-ahead).
pub const AHEAD: [usize; 3] = [1, 3, 5];
/// Futures imagined per step.
pub const FUTURES: usize = 4;

/// One episode walked through the monitor: the real latent of every step, and where the monitor
/// ticks the imagined pairs [`AHEAD`] of each future.
#[derive(Clone, Debug, Default)]
pub struct Walk {
    /// `[steps x E]`.
    latents: Vec<f32>,
    /// Per step: `[futures x AHEAD x (E + A)]`, or None while the monitor warms up.
    imagined: Vec<Option<Vec<f32>>>,
}

impl Walk {
    /// The walk with every latent, real and imagined, rounded to an int8 grid: latent dimension
    /// `i` to `clamp(round(x / scales[i]), -127, 127) scales[i]` (the bundle's one
    /// `latent_scale` for every dimension, or one scale a dimension), for latent width
    /// `scales.len()` and action width `a`; the imagined actions stay as they are. What the float
    /// trees score on it tells how much of their lead over the int8 tree head the latents'
    /// rounding explains.
    pub fn on_latent_grid(&self, scales: &[f32], a: usize) -> Walk {
        let e = scales.len();
        let round = |x: &mut f32, s: f32| *x = (*x / s).round().clamp(-127.0, 127.0) * s;
        let mut w = self.clone();
        for l in w.latents.chunks_exact_mut(e) {
            l.iter_mut().zip(scales).for_each(|(x, &s)| round(x, s));
        }
        for pairs in w.imagined.iter_mut().flatten() {
            for p in pairs.chunks_exact_mut(e + a) {
                p[..e].iter_mut().zip(scales).for_each(|(x, &s)| round(x, s));
            }
        }
        w
    }

    /// Every latent of the walk, real and imagined, into `stats[i]` for dimension `i`, for latent
    /// width `stats.len()` and action width `a` (every value kept: no reservoir bound).
    fn record_latents(&self, a: usize, stats: &mut [TensorStats]) {
        let e = stats.len();
        let imagined = self.imagined.iter().flatten().flat_map(|p| p.chunks_exact(e + a).map(|p| &p[..e]));
        for l in self.latents.chunks_exact(e).chain(imagined) {
            stats.iter_mut().zip(l).for_each(|(s, &x)| s.push(x, usize::MAX));
        }
    }
}

/// Per latent dimension, the `p`-th percentile of `|x|` over every real and imagined latent of
/// `walks` divided by 127: an int8 scale a dimension, by the exporter's range statistic
/// (`RangeMethod::Percentile`, [`TensorStats::percentile`]) applied to each dimension alone.
pub fn latent_scales_per_dim<'w>(
    walks: impl IntoIterator<Item = &'w Walk>,
    e: usize,
    a: usize,
    p: f32,
) -> Vec<f32> {
    let mut stats = vec![TensorStats::new(); e];
    walks.into_iter().for_each(|w| w.record_latents(a, &mut stats));
    stats.iter().map(|s| s.percentile(p).max(f32::MIN_POSITIVE) / 127.0).collect()
}

/// Walks every episode of `data` (split over the machine's cores; the result does not depend
/// on how many).
pub fn walk_all(model: &FloatModel, data: &Dataset, futures: usize) -> Vec<Walk> {
    let episodes: Vec<usize> = (0..data.episodes.len()).collect();
    over_episodes(&episodes, |e| walk(model, data, e, futures))
}

/// The imagined step `k` (1-based) of future `f` in a tick's classifier windows.
fn imagined_pair<'w>(windows: &'w [Vec<f32>], model: &FloatModel, f: usize, k: usize) -> &'w [f32] {
    let pair = model.latent_dim + model.action_dim;
    let look = usize::from(model.config.classifier_lookahead);
    let step = &windows[model.classifier.window - look + k - 1];
    &step[f * pair..(f + 1) * pair]
}

fn walk(model: &FloatModel, data: &Dataset, e: usize, futures: usize) -> Walk {
    let ep = &data.episodes[e];
    let (d, a) = (data.obs_dim(), data.action_dim);
    let mut walker = episode_walker(model, model.config.seed, e);
    let mut out = Walk { latents: Vec::with_capacity(ep.len() * model.latent_dim), imagined: Vec::new() };
    for t in 0..ep.len() {
        let (o, act) = (&ep.obs[t * d..(t + 1) * d], &ep.actions[t * a..(t + 1) * a]);
        // A trusted input's latent is the one the monitor took into its history; an untrusted
        // one (never kept) is encoded here so that every step has its latent.
        let windows = if walker.push_only(o, act, &mut NoRecord) {
            out.latents.extend_from_slice(walker.latest_latent().unwrap_or_default());
            walker.future_windows(futures, &mut NoRecord)
        } else {
            out.latents.extend(walker.nets().encode(o, &mut NoRecord));
            None
        };
        out.imagined.push(windows.map(|w| {
            let mut pairs = Vec::new();
            for f in 0..futures {
                for k in AHEAD {
                    pairs.extend_from_slice(imagined_pair(&w, model, f, k));
                }
            }
            pairs
        }));
    }
    out
}

/// Which features the trees see.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Features {
    /// The real latents', actions' and observations' lags only (no imagination).
    Lags,
    /// The lags and one future's imagined steps.
    Imagined,
}

impl Features {
    /// Width of a row for latent width `e`, action width `a` and observation width `d`.
    pub fn width(self, e: usize, a: usize, d: usize) -> usize {
        let imagined = if self == Features::Imagined { AHEAD.len() } else { 0 };
        (e + a) * (1 + LAGS.len() + imagined) + d * (1 + LAGS.len())
    }
}

/// What a row is read from: the episodes, their normalised observations and their walks.
#[derive(Clone, Copy)]
pub struct Source<'s> {
    pub data: &'s Dataset,
    pub obs: &'s [Vec<f32>],
    pub walks: &'s [Walk],
}

/// Appends step `s`'s row (future `f`'s imagined steps with [`Features::Imagined`]) to `out`,
/// for latent width `e`.
fn push(src: Source<'_>, s: Step, features: Features, f: usize, e: usize, out: &mut Vec<f32>) {
    let Source { data, obs, walks } = src;
    let (a, d) = (data.action_dim, data.obs_dim());
    let w = &walks[s.episode];
    let act = &data.episodes[s.episode].actions;
    let lat = |t: usize| &w.latents[t * e..(t + 1) * e];
    out.extend_from_slice(lat(s.t));
    out.extend_from_slice(&act[s.t * a..(s.t + 1) * a]);
    for lag in LAGS {
        let u = s.t.saturating_sub(lag);
        out.extend(lat(s.t).iter().zip(lat(u)).map(|(x, y)| x - y));
        out.extend_from_slice(&act[u * a..(u + 1) * a]);
    }
    let o = |t: usize| &obs[s.episode][t * d..(t + 1) * d];
    out.extend_from_slice(o(s.t));
    for lag in LAGS {
        out.extend(o(s.t).iter().zip(o(s.t.saturating_sub(lag))).map(|(x, y)| x - y));
    }
    if features == Features::Imagined
        && let Some(im) = &w.imagined[s.t]
    {
        let per_future = AHEAD.len() * (e + a);
        for p in im[f * per_future..(f + 1) * per_future].chunks_exact(e + a) {
            out.extend(p[..e].iter().zip(lat(s.t)).map(|(x, y)| x - y));
            out.extend_from_slice(&p[e..]);
        }
    }
}

/// The rows of one step: one per future with imagination, else one; none while warming up.
fn rows_of(features: Features, futures: usize) -> usize {
    if features == Features::Imagined { futures } else { 1 }
}

/// The trained trees and what they read.
pub struct ImaginedTrees {
    gbt: Gbt,
    features: Features,
    futures: usize,
    latent: usize,
}

impl ImaginedTrees {
    /// Trains on the ticked steps of the training episodes, stops early on the validation ones'.
    /// `walks` are [`walk_all`]'s over `set.data`; the observations are `set.obs`.
    pub fn train(
        set: &TrainingSet<'_>,
        model: &FloatModel,
        walks: &[Walk],
        features: Features,
        futures: usize,
        params: &GbtParams,
    ) -> Self {
        let TrainingSet { data, obs, train, val, progress, .. } = *set;
        let e = model.latent_dim;
        let src = Source { data, obs, walks };
        let weights = class_weights(data, train);
        let rows = |episodes: &[usize]| {
            let mut r =
                Rows { width: features.width(e, data.action_dim, data.obs_dim()), ..Default::default() };
            for s in steps(data, episodes) {
                if walks[s.episode].imagined[s.t].is_none() {
                    continue;
                }
                let c = data.episodes[s.episode].classes[s.t];
                for f in 0..rows_of(features, futures) {
                    push(src, s, features, f, e, &mut r.x);
                    r.y.push(c == StepClass::PreIntervention);
                    r.w.push(weights[c as usize]);
                }
            }
            r
        };
        let started = std::time::Instant::now();
        let gbt = gbt::fit(&rows(train), &rows(val), params);
        if progress {
            eprintln!(
                "trees on the monitor's latents and the observations ({features:?}): {} trees on {} features, {:.1} s",
                gbt.trees.len(),
                gbt.width,
                started.elapsed().as_secs_f64()
            );
        }
        Self { gbt, features, futures, latent: e }
    }

    /// The probability of class 1 at every step of `src.data` (NaN while the monitor warms up),
    /// averaged over the futures. `src.walks` are [`walk_all`]'s over `src.data`, `src.obs` its
    /// observations normalised as the training set's.
    pub fn scores(&self, src: Source<'_>) -> Scores {
        let Source { data, walks, .. } = src;
        let mut x = Vec::with_capacity(self.gbt.width);
        let n = rows_of(self.features, self.futures);
        data.episodes
            .iter()
            .enumerate()
            .map(|(episode, ep)| {
                (0..ep.len())
                    .map(|t| {
                        if walks[episode].imagined[t].is_none() {
                            return f32::NAN;
                        }
                        let s = Step { episode, t };
                        let sum: f32 = (0..n)
                            .map(|f| {
                                x.clear();
                                push(src, s, self.features, f, self.latent, &mut x);
                                1.0 / (1.0 + (-self.gbt.logit(&x)).exp())
                            })
                            .sum();
                        sum / n as f32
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
    fn a_row_is_the_lags_then_each_imagined_step_against_the_present() {
        // One scalar latent and action: e_t = t^2, a_t = 100 + t; one future imagines
        // e^_{t+k} = e_t + 10 k with action -k.
        let data = super::super::features::scalar_episode(
            (0..12).map(|t| (t * t) as f32).collect(),
            (0..12).map(|t| 100.0 + t as f32).collect(),
        );
        let latents: Vec<f32> = (0..12).map(|t| (t * t) as f32).collect();
        let imagined = (0..12)
            .map(|t| {
                let e = (t * t) as f32;
                Some(AHEAD.iter().flat_map(|&k| [e + 10.0 * k as f32, -(k as f32)]).collect())
            })
            .collect();
        let walks = vec![Walk { latents, imagined }];
        // The normalised observation: o_t = 3 t.
        let obs = vec![(0..12).map(|t| 3.0 * t as f32).collect::<Vec<_>>()];
        let src = Source { data: &data, obs: &obs, walks: &walks };
        let mut row = Vec::new();
        push(src, Step { episode: 0, t: 4 }, Features::Imagined, 0, 1, &mut row);
        // e_4 = 16, a_4 = 104; lags 1, 3: 16 - 9, a_3; 16 - 1, a_1; lags 5, 9, 30 and 60 see
        // step 0; o_4 = 12 and its changes 12 - 9, 12 - 3, then 12 four times; imagined
        // k = 1, 3, 5: +10, -1; +30, -3; +50, -5.
        let expected = [
            16.0, 104.0, 7.0, 103.0, 15.0, 101.0, 16.0, 100.0, 16.0, 100.0, 16.0, 100.0, 16.0, 100.0, 12.0,
            3.0, 9.0, 12.0, 12.0, 12.0, 12.0, 10.0, -1.0, 30.0, -3.0, 50.0, -5.0,
        ];
        assert_eq!(row, expected);
        assert_eq!(row.len(), Features::Imagined.width(1, 1, 1));
        row.clear();
        push(src, Step { episode: 0, t: 4 }, Features::Lags, 0, 1, &mut row);
        assert_eq!(row, expected[..21]);
        assert_eq!(row.len(), Features::Lags.width(1, 1, 1));
        // On a grid of 4: latents round to multiples of 4 (at most 127 of them), actions stay.
        let grid = walks[0].on_latent_grid(&[4.0], 1);
        assert_eq!(grid.latents[..4], [0.0, 0.0, 4.0, 8.0]);
        assert_eq!(grid.latents[11], 120.0);
        let far = Walk { latents: vec![1000.0], imagined: vec![None] }.on_latent_grid(&[4.0], 1);
        assert_eq!(far.latents, [508.0]);
        // e_4 = 16: the imagined latents 26, 46, 66 are 6.5, 11.5 and 16.5 grid steps, which
        // round away from 0 to 28, 48 and 68; the imagined actions stay.
        assert_eq!(grid.imagined[4].as_deref(), Some(&[28.0, -1.0, 48.0, -3.0, 68.0, -5.0][..]));
    }

    #[test]
    fn each_latent_dimension_rounds_to_its_own_scale() {
        // Two latent dimensions and one action: dimension 0 on a grid of 1, dimension 1 of 0.1.
        let walk =
            Walk { latents: vec![2.4, 0.26, -0.6, -0.04], imagined: vec![None, Some(vec![1.6, 0.14, 9.0])] };
        let grid = walk.on_latent_grid(&[1.0, 0.1], 1);
        let close = |x: &[f32], y: &[f32]| x.iter().zip(y).all(|(x, y)| (x - y).abs() < 1e-6);
        assert!(close(&grid.latents, &[2.0, 0.3, -1.0, 0.0]), "{:?}", grid.latents);
        assert!(close(grid.imagined[1].as_deref().unwrap_or_default(), &[2.0, 0.1, 9.0]));
        // The 100th percentile of |x| per dimension, over real and imagined latents, over 127.
        let s = latent_scales_per_dim(&[walk], 2, 1, 100.0);
        assert!(close(&s, &[2.4 / 127.0, 0.26 / 127.0]), "{s:?}");
        let s = latent_scales_per_dim(&[Walk::default()], 2, 1, 99.99);
        assert!(s.iter().all(|&x| x > 0.0), "an empty dimension keeps a positive scale: {s:?}");
    }
}
