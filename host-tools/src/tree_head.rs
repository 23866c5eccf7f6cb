//! The monitor's tree head: boosted trees fitted on the int8 core's own tree views and
//! frozen into the bundle (`format::FailureTrees`), voting in place of the BiLSTM classifier.
//!
//! Each tick, the core's tree view of a future is the whole real history of (latent, action)
//! pairs, the future's `C` imagined ones of the classifier's window, and the real history's
//! quantized observations. The candidate features ([`candidates`]) are cells of that view or
//! the difference of two: those of the float tree rows of `foresight compare`
//! ([`crate::baselines::imagined_trees`]), the present latent and action and for each lag `L` in
//! [`LAGS`] the latent's change `e_t - e_{t-L}` and the action `a_{t-L}`; the lag trees'
//! ([`crate::baselines::lags`]), the present observation and its change `o_t - o_{t-L}` at each
//! lag; and, the float rows' again, for each imagined step `k` in [`AHEAD`] the imagined
//! latent's change from the present `e^_{t+k} - e_t` and the imagined action. The features are
//! read from the core itself ([`Monitor::tree_view`], every training episode shadowed by the
//! exported bundle), so the trees train on exactly the integers
//! they will judge: every split compares an exact integer with an integer threshold, and the
//! core's vote differs from the host's float logit only by the Q16 rounding of each leaf.
//!
//! The view reaches the whole history (bundle format 3) because on the Nut Assembly development
//! data the float tree head with imagination scored IOU(p) 0.274 with lags 1, 3, 5 and 9 and
//! 0.180 with lags 1 and 3 only, all a window of `W - C = 5` real pairs holds (the same split and
//! model; README, "The tree head"). The history reaches [`VIEW_HISTORY`] pairs (bundle format 4)
//! so that lags 30 and 60 can see the policy stop: a stop of a few seconds looks, over 10 steps,
//! like the pauses of a nominal grasp (README, "The history's reach"). The view holds the
//! observations too (bundle format 5) because the stop shows in the hand's and the nut's own
//! coordinates, which the encoder's few latents blur: on the Nut Assembly development data the
//! lag trees on the raw observations scored IOU(p) 0.545 against 0.47-0.50 for the float trees
//! on the latents (README, "Format 5: the observations in the view").
//!
//! Rows: every scored step of the training episodes, one per future for the first
//! [`TreeHeadParams::futures`] futures, labelled pre-intervention or not, with the lag trees'
//! class-balanced weights ([`crate::baselines::features::class_weights`]); boosting stops early
//! on the validation episodes' rows. Trees are grown at most [`TreeHeadParams::depth`] levels
//! deep, the depth the core walks every tree to.

use std::borrow::Cow;

use anyhow::{Context, Result, anyhow};
use foresight_core::bundle::Bundle;
use foresight_core::format::NO_CELL;
use foresight_core::monitor::Monitor;
use foresight_export::quantize::{QTrees, QuantModel, TreeNode, freeze_trees};

use crate::baselines::features::class_weights;
use crate::baselines::gbt::{self, Gbt, GbtParams, LEAF, Rows};
use crate::data::{Dataset, StepClass};
use crate::shadow::{self, StepVerdict};

/// The float tree rows' lags of the real latents, actions and observations and imagined steps
/// read from each future: the same features, here as cells of the core's tree view.
pub use crate::baselines::imagined_trees::{AHEAD, LAGS};

/// Real pairs the tree head's view holds: the longest of [`LAGS`] and the present.
pub const VIEW_HISTORY: u32 = LAGS[LAGS.len() - 1] as u32 + 1;

/// `q` as a bundle whose core keeps [`VIEW_HISTORY`] real pairs (`format::FailureTrees::history`),
/// the bundle a tree head is fitted on ([`collect`]) and deployed in. Nothing else changes: the
/// networks read the same last `H` and `W - C` pairs.
pub fn view_bundle(q: &QuantModel) -> Result<Vec<u8>> {
    let mut q = q.clone();
    q.failure_trees.history = VIEW_HISTORY;
    q.to_bundle().context("serializing the tree head's view bundle")
}

/// [`view_bundle`] imagining only its first `futures` futures: the bundle [`collect`] reads the
/// views from. The core draws each future's noise as a pure function of (seed, tick, future,
/// step, purpose) and imagines each future on its own, so future `f`'s view is the same as in
/// the deployed bundle (tested below), and the `N - futures` futures the rows never read are
/// not imagined: with the controller preset's N = 200 and 4 futures a row, a fiftieth of the
/// imagination.
pub fn collection_bundle(q: &QuantModel, futures: usize) -> Result<Vec<u8>> {
    let mut q = q.clone();
    let n = q.header.config.futures;
    q.header.config.futures = u16::try_from(futures.max(1)).unwrap_or(n).min(n);
    view_bundle(&q)
}

/// Every candidate feature ([`candidates`], imagined cells included) of every scored step of
/// `data`, read from [`collection_bundle`]`(q, futures)`'s core ([`collect`]), with the view's
/// shape: what a tree head of `q` is fitted on, with or without imagination (a subset of the
/// same candidates).
pub fn collect_views(q: &QuantModel, data: &Dataset, futures: usize) -> Result<(ViewShape, Features)> {
    let bytes = collection_bundle(q, futures)?;
    let aligned = foresight_export::AlignedBytes::new(&bytes);
    let bundle = Bundle::load(aligned.as_slice())
        .map_err(|e| anyhow!("the collection bundle does not load: {e:?}"))?;
    let shape = ViewShape::of(&bundle);
    Ok((shape, collect(&bundle, data, &candidates(&shape, true), futures)?))
}

/// How the tree head is fitted.
#[derive(Clone, Debug, PartialEq)]
pub struct TreeHeadParams {
    /// The booster's settings (`max_depth` is set from `depth`).
    pub gbt: GbtParams,
    /// Levels of every tree in the core.
    pub depth: u32,
    /// Futures per step that become training rows (at most those collected).
    pub futures: usize,
    /// Continue the training episodes' stalls past their takeovers within this tolerance
    /// ([`continue_stalls`]); None fits on the episodes as they are.
    pub stalls: Option<f32>,
}

impl Default for TreeHeadParams {
    /// The lag trees' booster, 6 levels, 4 futures, the episodes as they are.
    fn default() -> Self {
        Self { gbt: GbtParams::default(), depth: 6, futures: 4, stalls: None }
    }
}

/// Steps each continued stall adds ([`continue_stalls`]): as many as the view holds, so that
/// its last steps read the stall at every lag.
pub const STALL_STEPS: usize = VIEW_HISTORY as usize;

/// The training rows with the stalls continued ([`continue_stalls`]): the data as given when
/// nothing was continued.
pub struct Continued<'a> {
    pub data: Cow<'a, Dataset>,
    pub features: Features,
    pub train: Vec<usize>,
    /// Stalls continued.
    pub stalls: usize,
}

/// `data`'s features ([`collect_views`]'s of `q`) and its `train` episodes, with each training
/// stall that a takeover ended continued [`STALL_STEPS`] steps as if nobody had stepped in
/// ([`crate::labels::stalls_continued`] within `params.stalls`; nothing when None, and nothing
/// copied). Each continued stall becomes one more training episode of its continued steps only,
/// their views read by the core that shadows the whole episode, so that the real steps before
/// them, already rows of their own episode, are not counted twice. The validation episodes stay
/// as they are: boosting stops early, and the thresholds are set, on real steps only.
pub fn continue_stalls<'a>(
    q: &QuantModel,
    data: &'a Dataset,
    mut features: Features,
    train: &[usize],
    params: &TreeHeadParams,
) -> Result<Continued<'a>> {
    let mut train = train.to_vec();
    let Some(tolerance) = params.stalls else {
        return Ok(Continued { data: Cow::Borrowed(data), features, train, stalls: 0 });
    };
    let stalls = crate::labels::stalls_continued(data, &train, tolerance, STALL_STEPS);
    let whole = Dataset {
        obs_keys: data.obs_keys.clone(),
        action_dim: data.action_dim,
        episodes: stalls.iter().map(|s| s.data.clone()).collect(),
        env_args: data.env_args.clone(),
    };
    let (_, read) = collect_views(q, &whole, params.futures)?;
    if read.width != features.width {
        anyhow::bail!(
            "the continued stalls' views have {} candidates, the episodes' {}",
            read.width,
            features.width
        );
    }
    let (d, a) = (data.obs_dim(), data.action_dim);
    let mut data = data.clone();
    for (s, steps) in stalls.iter().zip(read.steps) {
        let cut = |v: &[f32], w: usize| v[s.start * w..].to_vec();
        let ep = &s.data;
        train.push(data.episodes.len());
        data.episodes.push(crate::data::Episode {
            name: ep.name.clone(),
            obs: cut(&ep.obs, d),
            actions: cut(&ep.actions, a),
            action_modes: ep.action_modes[s.start..].to_vec(),
            classes: ep.classes[s.start..].to_vec(),
            rewards: cut(&ep.rewards, 1),
            success: false,
        });
        features.steps.push(steps[s.start..].to_vec());
    }
    Ok(Continued { data: Cow::Owned(data), features, train, stalls: stalls.len() })
}

/// The tree view's shape: `real` pairs of `E + A` cells from the history, then `lookahead`
/// imagined ones, then the `real` steps' observations of `obs` cells.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ViewShape {
    pub real: usize,
    pub lookahead: usize,
    pub latent: usize,
    pub action: usize,
    pub obs: usize,
}

impl ViewShape {
    /// The shape of `bundle`'s tree view.
    pub fn of(bundle: &Bundle<'_>) -> Self {
        let s = bundle.shape();
        Self {
            real: s.history_capacity,
            lookahead: s.lookahead,
            latent: s.latent,
            action: s.action,
            obs: s.obs,
        }
    }

    /// Cells before the observations.
    fn pair_cells(&self) -> usize {
        (self.real + self.lookahead) * (self.latent + self.action)
    }

    /// The view's length, the core's `Shape::view_cells` (which `collect` sizes its buffer by).
    #[cfg(test)]
    fn cells(&self) -> usize {
        self.pair_cells() + self.real * self.obs
    }
}

/// The candidate features as view cell pairs `(a, b)`: value `cell[a] - cell[b]`, or `cell[a]`
/// when `b` is [`NO_CELL`] (the module docs list them; lags past the history and steps past the
/// look-ahead are left out).
pub fn candidates(w: &ViewShape, imagination: bool) -> Vec<(u32, u32)> {
    let (e, a) = (w.latent, w.action);
    let cell = |j: usize, c: usize| (j * (e + a) + c) as u32;
    let Some(present) = w.real.checked_sub(1) else { return Vec::new() };
    let (d, obs0) = (w.obs, w.pair_cells());
    let obs = |j: usize, c: usize| (obs0 + j * d + c) as u32;
    let lags = || LAGS.into_iter().filter(|&l| l <= present);
    let mut out: Vec<(u32, u32)> = (0..e + a).map(|c| (cell(present, c), NO_CELL)).collect();
    for lag in lags() {
        out.extend((0..e).map(|c| (cell(present, c), cell(present - lag, c))));
        out.extend((e..e + a).map(|c| (cell(present - lag, c), NO_CELL)));
    }
    out.extend((0..d).map(|c| (obs(present, c), NO_CELL)));
    for lag in lags() {
        out.extend((0..d).map(|c| (obs(present, c), obs(present - lag, c))));
    }
    if imagination {
        for k in AHEAD.into_iter().filter(|&k| k <= w.lookahead) {
            out.extend((0..e).map(|c| (cell(present + k, c), cell(present, c))));
            out.extend((e..e + a).map(|c| (cell(present + k, c), NO_CELL)));
        }
    }
    out
}

/// The candidate features of every step of a data set ([`collect`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Features {
    /// Candidates per future.
    pub width: usize,
    /// Real pairs of the views they were read from (`Shape::history_capacity`).
    pub history: usize,
    /// Per episode, per step: `[futures x width]`, or None where the tick was not scored
    /// (warming up, untrusted input).
    pub steps: Vec<Vec<Option<Vec<i16>>>>,
}

/// Shadows every episode of `data` with `bundle` and reads the features of each scored tick
/// from the core's tree views (split over the machine's cores; the result does not depend on
/// how many). The views hold latents, actions, imagined steps and observations only, so the
/// bundle's thresholds and classifier do not change them.
pub fn collect(
    bundle: &Bundle<'_>,
    data: &Dataset,
    cands: &[(u32, u32)],
    futures: usize,
) -> Result<Features> {
    let shape = ViewShape::of(bundle);
    let futures = futures.min(bundle.shape().futures);
    let (d, a) = (data.obs_dim(), data.action_dim);
    if bundle.shape().obs != d || bundle.shape().action != a {
        anyhow::bail!("the data's widths ({d}, {a}) differ from the bundle's");
    }
    let read = |m: &Monitor, _: &StepVerdict| {
        let rows = views(m, futures, |view| {
            cands.iter().map(|&(x, y)| cell(view, x) - cell(view, y)).collect::<Vec<i16>>()
        });
        rows.map(|r| r.concat())
    };
    let steps = shadow::run_loaded(bundle, data, read)?.into_iter().map(|(_, rows)| rows).collect();
    Ok(Features { width: cands.len(), history: shape.real, steps })
}

/// `f` of each of the first `futures` futures' tree views of the tick `m` has just scored
/// ([`Monitor::tree_view`]); `None` when that tick was not scored (warming up, untrusted input).
pub fn views<T>(m: &Monitor, futures: usize, mut f: impl FnMut(&[i8]) -> T) -> Option<Vec<T>> {
    let mut view = vec![0i8; m.bundle().shape().view_cells];
    (0..futures).map(|i| m.tree_view(i, &mut view).then(|| f(&view))).collect()
}

/// Cell `k` of a tree view (`NO_CELL`, or a cell past it: 0).
pub fn cell(view: &[i8], k: u32) -> i16 {
    if k == NO_CELL { 0 } else { view.get(k as usize).map_or(0, |&v| i16::from(v)) }
}

/// The rows of `episodes`: one per future (the first `futures`) of each scored step, its first
/// `width` features.
fn rows(
    data: &Dataset,
    features: &Features,
    episodes: &[usize],
    futures: usize,
    width: usize,
    weights: &[f64; 3],
) -> Rows {
    let mut r = Rows { width, ..Default::default() };
    for &e in episodes {
        for (t, f) in features.steps[e].iter().enumerate() {
            let Some(f) = f else { continue };
            let c = data.episodes[e].classes[t];
            for row in f.chunks_exact(features.width).take(futures) {
                r.x.extend(row[..width].iter().map(|&v| f32::from(v)));
                r.y.push(c == StepClass::PreIntervention);
                r.w.push(weights[c as usize]);
            }
        }
    }
    r
}

/// A fitted tree head: the trees as trained, and frozen for the core.
pub struct TreeHead {
    pub gbt: Gbt,
    pub frozen: QTrees,
    pub candidates: Vec<(u32, u32)>,
}

/// Fits the tree head on `features` ([`collect`]'s over `data`) with the candidates `cands`, the
/// first of those collected (the candidates without imagination are the first of those with
/// it): trains on the `train` episodes, stops early on the `val` ones, and freezes the trees at
/// `params.depth` for views of the features' history.
pub fn fit(
    data: &Dataset,
    features: &Features,
    cands: &[(u32, u32)],
    train: &[usize],
    val: &[usize],
    params: &TreeHeadParams,
    progress: bool,
) -> Result<TreeHead> {
    let weights = class_weights(data, train);
    let width = cands.len();
    if width > features.width {
        anyhow::bail!("{width} candidates asked for, {} collected", features.width);
    }
    let rows = |episodes| rows(data, features, episodes, params.futures, width, &weights);
    let (tr, va) = (rows(train), rows(val));
    if tr.is_empty() {
        anyhow::bail!("no scored training step to fit the tree head on");
    }
    let started = std::time::Instant::now();
    let p = GbtParams { max_depth: Some(params.depth as usize), ..params.gbt.clone() };
    let gbt = gbt::fit(&tr, &va, &p);
    if progress {
        eprintln!(
            "tree head: {} trees of at most {} levels on {} features of the core's tree views, {} rows, {:.1} s",
            gbt.trees.len(),
            params.depth,
            width,
            tr.len(),
            started.elapsed().as_secs_f64()
        );
    }
    let trees: Vec<Vec<TreeNode>> =
        gbt.trees.iter().map(|t| t.iter().map(|n| node(n, cands)).collect()).collect();
    let mut frozen = freeze_trees(&trees, gbt.base, Some(params.depth)).context("freezing the tree head")?;
    // The cells index views of this many real pairs: the core must keep as many.
    frozen.history = features.history as u32;
    Ok(TreeHead { gbt, frozen, candidates: cands.to_vec() })
}

/// A booster node over candidate features as a node over view cells. The features are
/// integers, so `x <= threshold` is `x <= floor(threshold)`: the core's `x > floor(threshold)`
/// goes right exactly when the booster does.
fn node(n: &gbt::Node, cands: &[(u32, u32)]) -> TreeNode {
    if n.feature == LEAF {
        return TreeNode::Leaf(n.value);
    }
    let (a, b) = cands[n.feature as usize];
    let threshold = n.threshold.floor().clamp(-1024.0, 1024.0) as i32;
    TreeNode::Split { a, b, threshold, left: n.left as usize, right: n.right as usize }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn the_candidates_are_the_float_rows_features_as_view_cells() {
        // 10 real pairs, C = 5: the present is pair 9; one latent and one action cell per pair,
        // one observation cell per real step after the 15 pairs' 30 cells.
        let w = ViewShape { real: 10, lookahead: 5, latent: 1, action: 1, obs: 1 };
        let c = candidates(&w, true);
        let cell = |j: u32, col: u32| 2 * j + col;
        let obs = |j: u32| 30 + j;
        let mut expected = vec![(cell(9, 0), NO_CELL), (cell(9, 1), NO_CELL)];
        for lag in [1, 3, 5, 9] {
            expected.extend([(cell(9, 0), cell(9 - lag, 0)), (cell(9 - lag, 1), NO_CELL)]);
        }
        expected.push((obs(9), NO_CELL));
        expected.extend([1, 3, 5, 9].map(|lag| (obs(9), obs(9 - lag))));
        for k in [1, 3, 5] {
            expected.extend([(cell(9 + k, 0), cell(9, 0)), (cell(9 + k, 1), NO_CELL)]);
        }
        assert_eq!(c, expected);
        assert_eq!(candidates(&w, false), expected[..15]);
        assert!(
            c.iter().all(|&(x, y)| (x as usize) < w.cells() && (y == NO_CELL || (y as usize) < w.cells()))
        );
        // The view history's 61 pairs: the present is pair 60, and lags 30 and 60 join.
        let long = ViewShape { real: VIEW_HISTORY as usize, ..w };
        let c = candidates(&long, false);
        assert_eq!(c.len(), 3 * (1 + LAGS.len()));
        let obs = |j: u32| 2 * (61 + 5) + j;
        assert_eq!(c[2 * LAGS.len()..2 * LAGS.len() + 2], [(cell(60, 0), cell(0, 0)), (cell(0, 1), NO_CELL)]);
        assert_eq!(c[c.len() - 2..], [(obs(60), obs(30)), (obs(60), obs(0))]);
        // A short history keeps the lags and steps it has.
        let short = ViewShape { real: 3, lookahead: 3, latent: 1, action: 1, obs: 2 };
        // The present is pair 2: lag 1 only; imagined steps 1 and 3.
        assert_eq!(candidates(&short, true).len(), 2 * (1 + 1 + 2) + 2 * (1 + 1));
    }

    /// Two demonstrations and two supervised episodes of the built-in task, and a random tiny
    /// model imagining `futures` futures, exported from them.
    pub(crate) fn tiny_exported(futures: u16) -> (Dataset, QuantModel) {
        use rand::SeedableRng;
        let mut demos = crate::sim::generate_demos(2, 1, 0.02, crate::sim::HORIZON);
        for e in &mut demos.episodes {
            e.action_modes.fill(crate::data::action_mode::DEMO);
        }
        let rules = crate::sim::SupervisorRules::default();
        let deploy = crate::sim::generate_supervised(2, 2, rules, crate::sim::HORIZON);
        let data = crate::pipeline::concat(&[&demos, &deploy]).unwrap();
        let sizes = crate::train::TrainConfig::tiny().sizes;
        let rng = &mut rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (mut model, _) = crate::train::random_model(&sizes, &data.obs_keys, data.action_dim, rng);
        model.config.futures = futures;
        let options = foresight_export::ExportOptions { bank_size: 64, parity: None, ..Default::default() };
        let q = crate::pipeline::export_from_dataset(&model, &data, &options).unwrap().quantized;
        (data, q)
    }

    #[test]
    fn the_collection_bundle_reads_the_same_views_as_the_deployed_one() {
        let (data, q) = tiny_exported(9);
        let read = |bytes: Vec<u8>, futures: usize| {
            let aligned = foresight_export::AlignedBytes::new(&bytes);
            let bundle = Bundle::load(aligned.as_slice()).unwrap();
            let cands = candidates(&ViewShape::of(&bundle), true);
            (bundle.shape().futures, collect(&bundle, &data, &cands, futures).unwrap())
        };
        let (n, deployed) = read(view_bundle(&q).unwrap(), 3);
        let (m, collected) = read(collection_bundle(&q, 3).unwrap(), 3);
        assert_eq!((n, m), (9, 3));
        assert!(deployed.steps.iter().flatten().filter(|s| s.is_some()).count() > 50, "steps scored");
        assert_eq!(deployed, collected);
        // The futures imagine apart: their rows differ on some step, so equal features are not
        // the futures collapsed into one.
        let width = deployed.width;
        let apart = deployed.steps.iter().flatten().flatten().any(|row| {
            let mut rows = row.chunks_exact(width);
            rows.next().is_some_and(|first| rows.any(|r| r != first))
        });
        assert!(apart, "every future's view is the same");
        // More futures than the bundle imagines: all of them.
        assert_eq!(read(collection_bundle(&q, 20).unwrap(), 3).0, 9);
    }

    #[test]
    fn a_continued_stall_adds_its_continued_steps_only() {
        let (mut data, q) = tiny_exported(3);
        // The first supervised episode, given a takeover halfway and made to stall through
        // the window before it: every window step shows the window's first observation.
        use crate::data::action_mode::{HUMAN, ROBOT};
        let d = data.obs_dim();
        let w = crate::labels::PRE_INTERVENTION_LEN;
        let e = data.episodes.iter().position(|ep| ep.action_modes.contains(&ROBOT)).unwrap();
        let ep = &mut data.episodes[e];
        let takeover = ep.len() / 2;
        assert!(takeover > w + 10, "{} steps", ep.len());
        ep.action_modes.fill(ROBOT);
        ep.action_modes[takeover..takeover + 3].fill(HUMAN);
        ep.classes = crate::labels::classes_from_action_modes(&ep.action_modes);
        let first = takeover - w;
        let anchor = ep.obs[first * d..(first + 1) * d].to_vec();
        for t in first..takeover {
            ep.obs[t * d..(t + 1) * d].copy_from_slice(&anchor);
        }
        let (_, features) = collect_views(&q, &data, 2).unwrap();
        let train: Vec<usize> = (0..data.episodes.len()).collect();
        let off = TreeHeadParams { futures: 2, ..Default::default() };
        let same = continue_stalls(&q, &data, features.clone(), &train, &off).unwrap();
        assert!(matches!(same.data, Cow::Borrowed(_)), "nothing continued, nothing copied");
        assert_eq!((same.stalls, same.train, same.features), (0, train.clone(), features.clone()));
        let on = TreeHeadParams { stalls: Some(1e-6), ..off };
        let c = continue_stalls(&q, &data, features.clone(), &train, &on).unwrap();
        let n = data.episodes.len();
        assert_eq!((c.stalls, c.data.episodes.len(), c.features.steps.len()), (1, n + 1, n + 1));
        assert_eq!(c.train, (0..=n).collect::<Vec<_>>());
        // The real episodes and their rows are as they were.
        assert_eq!(c.data.episodes[..n], data.episodes[..]);
        assert_eq!(c.features.steps[..n], features.steps[..]);
        // The new episode: the continued steps only, every one pre-intervention and scored,
        // showing the stall's observation.
        let added = &c.data.episodes[n];
        assert_eq!(added.len(), STALL_STEPS);
        assert_eq!(c.features.steps[n].len(), STALL_STEPS);
        assert!(added.classes.iter().all(|&x| x == StepClass::PreIntervention));
        assert!(
            c.features.steps[n].iter().all(|s| s.as_ref().is_some_and(|r| r.len() == 2 * features.width))
        );
        assert!(added.obs.chunks_exact(d).all(|o| o == anchor));
        // Their views read the stall: at the last step every observation change at every lag is 0.
        let shape = ViewShape::of(
            &Bundle::load(foresight_export::AlignedBytes::new(&view_bundle(&q).unwrap()).as_slice()).unwrap(),
        );
        let cands = candidates(&shape, true);
        let last = c.features.steps[n][STALL_STEPS - 1].as_ref().unwrap();
        let obs0 = shape.pair_cells() as u32;
        let changes: Vec<i16> = cands
            .iter()
            .zip(last)
            .filter(|((a, b), _)| *a >= obs0 && *b != NO_CELL)
            .map(|(_, &v)| v)
            .collect();
        assert_eq!(changes.len(), d * LAGS.len());
        assert!(changes.iter().all(|&v| v == 0), "{changes:?}");
    }

    /// Three episodes of 400 steps, two futures a step, three integer features each; a step is
    /// pre-intervention iff its first future has `x0 > 20` and `x1 < 0` (x2 is noise).
    fn fabricated() -> (Dataset, Features) {
        let mut seed = 0x1234_5678_u64;
        let mut next = move || {
            seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            ((seed >> 33) % 201) as i16 - 100
        };
        let mut data = crate::baselines::features::scalar_episode(vec![0.0; 400], vec![0.0; 400]);
        data.episodes = vec![data.episodes[0].clone(); 3];
        let mut steps = Vec::new();
        for ep in &mut data.episodes {
            let mut s = Vec::new();
            for t in 0..400 {
                let row: Vec<i16> = (0..6).map(|_| next()).collect();
                if row[0] > 20 && row[1] < 0 {
                    ep.classes[t] = StepClass::PreIntervention;
                }
                s.push(Some(row));
            }
            steps.push(s);
        }
        (data, Features { width: 3, history: 1, steps })
    }

    #[test]
    fn the_frozen_head_votes_as_the_booster_scores() {
        let (data, features) = fabricated();
        // Feature 2 is a difference of cells 2 and 5.
        let cands = [(0, NO_CELL), (1, NO_CELL), (2, 5)];
        let params = TreeHeadParams { depth: 3, futures: 2, ..Default::default() };
        let head = fit(&data, &features, &cands, &[0, 1], &[2], &params, false).unwrap();
        let n = head.frozen.count();
        assert!(n > 0 && head.frozen.depth == 3);
        let bound = n as f64 * 2f64.powi(-17) + 1e-4;
        let (mut right, mut rows) = (0, 0);
        for (t, f) in features.steps[2].iter().enumerate() {
            for x in f.as_ref().unwrap().chunks_exact(3) {
                let float = f64::from(head.gbt.logit(&x.iter().map(|&v| f32::from(v)).collect::<Vec<_>>()));
                let window = [x[0], x[1], x[2], 0, 0, 0];
                let q16 = head.frozen.logit_q16(|k| i32::from(window[k as usize])) as f64 / 65536.0;
                assert!((float - q16).abs() <= bound, "step {t}: float {float}, core {q16}");
                if float.abs() > bound {
                    assert_eq!(float > 0.0, q16 > 0.0);
                }
            }
            // The first future carries the label.
            let x = &f.as_ref().unwrap()[..3];
            let window = [x[0], x[1], x[2], 0, 0, 0];
            let vote = head.frozen.logit_q16(|k| i32::from(window[k as usize])) > 0;
            right += usize::from(vote == (data.episodes[2].classes[t] == StepClass::PreIntervention));
            rows += 1;
        }
        assert!(right * 100 >= rows * 95, "{right} of {rows} validation steps right");
        // Same data, same trees.
        let again = fit(&data, &features, &cands, &[0, 1], &[2], &params, false).unwrap();
        assert_eq!(again.frozen, head.frozen);
    }

    #[test]
    fn a_split_on_integers_goes_the_booster_s_way() {
        let cands = [(3, NO_CELL)];
        let n = gbt::Node { feature: 0, threshold: 2.5, left: 1, right: 2, value: 0.0 };
        let TreeNode::Split { a, threshold, .. } = node(&n, &cands) else { panic!("a split") };
        assert_eq!((a, threshold), (3, 2));
        for x in -3..6 {
            assert_eq!(x > threshold, x as f32 > 2.5);
        }
        let n = gbt::Node { threshold: -2.0, ..n };
        let TreeNode::Split { threshold, .. } = node(&n, &cands) else { panic!("a split") };
        assert_eq!(threshold, -2);
    }
}
