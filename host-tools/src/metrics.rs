//! Evaluation metrics of SPEC.md "Evaluation": IOU and DCI (shadowing), success rate and
//! Normalized ROHE (deployment rounds).
//!
//! Shadowing compares, per episode and per step, the monitor's *predicted failure* flags (the
//! caller decides which verdict counts, e.g. `ask_for_help`) with the supervisor's labels.
//!
//! - **IOU** compares two step sets: predicted failure steps and the human failure region, the
//!   pre-intervention steps (class 1, see [`crate::labels`]). IOU = |both| / |either|.
//! - **DCI** ("distance to closest intervention") compares the predicted failure steps with the
//!   human *interventions*, each represented by its start step (the first human step,
//!   [`crate::labels::intervention_starts`]): for each intervention the distance in steps to the
//!   closest predicted failure step, for each predicted failure step the distance to the closest
//!   intervention start; DCI is the mean of all these distances. Lower is better. A monitor that
//!   alarms exactly over the 15 pre-intervention steps scores (1 + 1 + 2 + ... + 15) / 16 = 7.56.
//!
//! Empty sets (decided here, tested below):
//! - IOU of an episode with neither predicted nor human failure steps is undefined (0/0): the
//!   episode is *excluded* (`None`) from the aggregate, since it says nothing about agreement.
//!   One side empty and the other not gives 0.
//! - DCI of an episode with neither interventions nor predicted failures is undefined: excluded
//!   (`None`). If exactly one side is empty, every distance of the other side has nothing to
//!   measure to and counts as the *episode length* `T` (one more than the largest distance
//!   possible inside the episode), so a monitor that misses every intervention, or alarms in an
//!   episode without any, is always scored worse than any real match.
//!
//! Aggregation over episodes: the headline values ([`ShadowReport::iou`], [`ShadowReport::dci`])
//! are means over the episodes where the metric is defined (each trajectory counts once, as in
//! the paper's per-trajectory comparison). Pooled forms (sum of intersections / sum of unions;
//! mean over all DCI distances of all episodes) are reported alongside.
//!
//! **Normalized ROHE** = success rate / (1 + H / T) with H the number of human-intervention
//! *steps* and T the total number of steps (SPEC.md; the paper's text says "number of human
//! interventions" for H, SPEC.md makes it steps, which is what we do).

use crate::data::{Episode, StepClass, action_mode};
use crate::labels;

/// Per-episode intersection and union of predicted and human failure steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IouCounts {
    pub intersection: usize,
    pub union: usize,
}

impl IouCounts {
    /// IOU, or `None` when both sets are empty (the union is 0).
    pub fn iou(&self) -> Option<f64> {
        (self.union > 0).then(|| self.intersection as f64 / self.union as f64)
    }
}

/// Intersection and union of two per-step flag sequences of one episode.
///
/// Panics if the lengths differ (a caller bug: both describe the same steps).
pub fn iou_counts(predicted: &[bool], human: &[bool]) -> IouCounts {
    assert_eq!(predicted.len(), human.len(), "predicted and human flags cover different steps");
    let intersection = predicted.iter().zip(human).filter(|(p, h)| **p && **h).count();
    let union = predicted.iter().zip(human).filter(|(p, h)| **p || **h).count();
    IouCounts { intersection, union }
}

/// All DCI distances of one episode of `len` steps (empty when both sides are empty).
///
/// `interventions` and `predicted` are step indices, ascending. Cost: O((n + m) log m).
pub fn dci_distances(len: usize, interventions: &[usize], predicted: &[usize]) -> Vec<usize> {
    fn closest(sorted: &[usize], t: usize) -> Option<usize> {
        let i = sorted.partition_point(|&x| x < t);
        let after = sorted.get(i).map(|&x| x - t);
        let before = i.checked_sub(1).map(|j| t - sorted[j]);
        match (before, after) {
            (Some(b), Some(a)) => Some(b.min(a)),
            (b, a) => b.or(a),
        }
    }
    let penalty = len;
    let mut out = Vec::with_capacity(interventions.len() + predicted.len());
    out.extend(interventions.iter().map(|&t| closest(predicted, t).unwrap_or(penalty)));
    out.extend(predicted.iter().map(|&t| closest(interventions, t).unwrap_or(penalty)));
    out
}

/// Mean of [`dci_distances`], or `None` when both sides are empty.
pub fn dci(len: usize, interventions: &[usize], predicted: &[usize]) -> Option<f64> {
    let d = dci_distances(len, interventions, predicted);
    (!d.is_empty()).then(|| d.iter().sum::<usize>() as f64 / d.len() as f64)
}

/// Shadowing result of one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeShadow {
    pub iou: IouCounts,
    /// All DCI distances (empty: DCI undefined for this episode).
    pub dci_distances: Vec<usize>,
}

impl EpisodeShadow {
    /// Compare the monitor's per-step failure flags with an episode's labels.
    ///
    /// Human failure steps are the pre-intervention steps of `classes`; interventions are the
    /// starts derived from `action_modes`. Panics if `predicted.len() != episode.len()`.
    pub fn of_episode(episode: &Episode, predicted: &[bool]) -> Self {
        let human: Vec<bool> = episode.classes.iter().map(|&c| c == StepClass::PreIntervention).collect();
        Self::new(predicted, &human, &labels::intervention_starts(&episode.action_modes))
    }

    /// From flags and intervention starts directly.
    pub fn new(predicted: &[bool], human_failure: &[bool], interventions: &[usize]) -> Self {
        let steps: Vec<usize> = predicted.iter().enumerate().filter(|(_, p)| **p).map(|(t, _)| t).collect();
        EpisodeShadow {
            iou: iou_counts(predicted, human_failure),
            dci_distances: dci_distances(predicted.len(), interventions, &steps),
        }
    }

    pub fn dci(&self) -> Option<f64> {
        let d = &self.dci_distances;
        (!d.is_empty()).then(|| d.iter().sum::<usize>() as f64 / d.len() as f64)
    }

    /// The sum and number of the episode's DCI distances, what the pooled DCI adds up.
    pub fn dci_counts(&self) -> DciCounts {
        DciCounts { sum: self.dci_distances.iter().sum(), count: self.dci_distances.len() }
    }
}

/// One episode's DCI distances as the pooled DCI adds them: their sum and number.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DciCounts {
    pub sum: usize,
    pub count: usize,
}

/// Shadowing metrics over a set of episodes.
#[derive(Clone, Debug, PartialEq)]
pub struct ShadowReport {
    pub episodes: Vec<EpisodeShadow>,
    /// Mean per-episode IOU over episodes where it is defined.
    pub iou: Option<f64>,
    /// Sum of intersections / sum of unions.
    pub iou_pooled: Option<f64>,
    /// Mean per-episode DCI over episodes where it is defined.
    pub dci: Option<f64>,
    /// Mean over all distances of all episodes.
    pub dci_pooled: Option<f64>,
    /// Episodes counted in `iou` and in `dci`.
    pub iou_episodes: usize,
    pub dci_episodes: usize,
}

fn mean(values: impl Iterator<Item = f64>) -> (Option<f64>, usize) {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    ((n > 0).then(|| sum / n as f64), n)
}

impl ShadowReport {
    pub fn new(episodes: Vec<EpisodeShadow>) -> Self {
        let (iou, iou_episodes) = mean(episodes.iter().filter_map(|e| e.iou.iou()));
        let (dci, dci_episodes) = mean(episodes.iter().filter_map(|e| e.dci()));
        let dci_pooled = pooled_dci(&episodes.iter().map(EpisodeShadow::dci_counts).collect::<Vec<_>>());
        ShadowReport {
            iou,
            iou_pooled: pooled_iou(episodes.iter().map(|e| &e.iou)),
            dci,
            dci_pooled,
            iou_episodes,
            dci_episodes,
            episodes,
        }
    }

    /// Shadowing over labelled episodes with the monitor's flags per episode.
    pub fn of_episodes<'a>(pairs: impl IntoIterator<Item = (&'a Episode, &'a [bool])>) -> Self {
        Self::new(pairs.into_iter().map(|(e, p)| EpisodeShadow::of_episode(e, p)).collect())
    }
}

/// Normalized ROHE = `success_rate / (1 + human_steps / total_steps)`; 0 for no steps.
pub fn normalized_rohe(success_rate: f64, human_steps: usize, total_steps: usize) -> f64 {
    if total_steps == 0 {
        return 0.0;
    }
    success_rate / (1.0 + human_steps as f64 / total_steps as f64)
}

/// Deployment-round summary.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RoundStats {
    pub episodes: usize,
    pub successes: usize,
    /// Steps with `action_modes == 1`.
    pub human_steps: usize,
    pub total_steps: usize,
    /// Interventions (starts by the labels rule).
    pub interventions: usize,
    /// Episodes with a human step (the supervisor stepped in at least once), and how many of
    /// them succeeded.
    pub helped: usize,
    pub helped_successes: usize,
}

impl RoundStats {
    pub fn of_episodes<'a>(episodes: impl IntoIterator<Item = &'a Episode>) -> Self {
        let mut s = RoundStats::default();
        for e in episodes {
            let human = e.action_modes.iter().filter(|&&m| m == action_mode::HUMAN).count();
            s.episodes += 1;
            s.successes += e.success as usize;
            s.helped += (human > 0) as usize;
            s.helped_successes += (e.success && human > 0) as usize;
            s.human_steps += human;
            s.total_steps += e.len();
            s.interventions += labels::intervention_starts(&e.action_modes).len();
        }
        s
    }

    /// Failed episodes in which no human step happened: nobody stepped in before the end.
    pub fn unhelped_failures(&self) -> usize {
        (self.episodes - self.successes) - (self.helped - self.helped_successes)
    }

    /// Successes / episodes (0 for no episodes).
    pub fn success_rate(&self) -> f64 {
        if self.episodes == 0 { 0.0 } else { self.successes as f64 / self.episodes as f64 }
    }

    pub fn normalized_rohe(&self) -> f64 {
        normalized_rohe(self.success_rate(), self.human_steps, self.total_steps)
    }
}

/// The pooled DCI of these episodes: the sum of their distances over their number (`None` when
/// no episode has one).
pub fn pooled_dci<'a>(counts: impl IntoIterator<Item = &'a DciCounts>) -> Option<f64> {
    let (s, n) = counts.into_iter().fold((0, 0), |(s, n), c| (s + c.sum, n + c.count));
    (n > 0).then(|| s as f64 / n as f64)
}

/// A percentile bootstrap over episodes: the pooled IOU's (and DCI's) sampling spread on the
/// episodes at hand.
/// Each of `resamples` draws takes as many episodes as there are, with replacement, from a
/// generator seeded with `seed`, so the same counts give the same interval on every run. Paired
/// forms draw the same episodes for both methods, as both were scored on them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bootstrap {
    pub resamples: usize,
    pub seed: u64,
    /// Two-sided coverage, e.g. 0.95.
    pub level: f64,
}

impl Default for Bootstrap {
    /// 2,000 resamples, 95 %.
    fn default() -> Self {
        Self { resamples: 2000, seed: 0xB007, level: 0.95 }
    }
}

/// A bootstrap interval of a statistic.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
    /// The share of resamples whose statistic is above 0 (for a difference: how often the first
    /// method came out ahead).
    pub above_zero: f64,
}

/// The pooled IOU of these episodes: the sum of intersections over the sum of unions (`None`
/// when every union is empty).
pub fn pooled_iou<'a>(counts: impl IntoIterator<Item = &'a IouCounts>) -> Option<f64> {
    let (i, u) = counts.into_iter().fold((0, 0), |(i, u), c| (i + c.intersection, u + c.union));
    (u > 0).then(|| i as f64 / u as f64)
}

/// [`pooled_iou`] of the episodes `draw` indexes.
fn pooled(counts: &[IouCounts], draw: &[usize]) -> Option<f64> {
    pooled_iou(draw.iter().map(|&e| &counts[e]))
}

/// [`pooled_dci`] of the episodes `draw` indexes.
fn pooled_distances(counts: &[DciCounts], draw: &[usize]) -> Option<f64> {
    pooled_dci(draw.iter().map(|&e| &counts[e]))
}

impl Bootstrap {
    /// The statistic `f` of each resample of `n` episodes' indices, where it is defined.
    fn resampled(&self, n: usize, mut f: impl FnMut(&[usize]) -> Option<f64>) -> Vec<f64> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed);
        let mut draw = vec![0; n];
        let mut out = Vec::with_capacity(self.resamples);
        for _ in 0..self.resamples {
            draw.iter_mut().for_each(|d| *d = rng.random_range(0..n));
            out.extend(f(&draw));
        }
        out
    }

    fn interval(&self, mut v: Vec<f64>) -> Option<Interval> {
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((q * v.len() as f64).floor() as usize).min(v.len() - 1)];
        let tail = 0.5 * (1.0 - self.level);
        let above_zero = v.iter().filter(|&&x| x > 0.0).count() as f64 / v.len() as f64;
        Some(Interval { lo: at(tail), hi: at(1.0 - tail), above_zero })
    }

    /// The interval of the pooled IOU of episodes with these counts (`None` for no episodes or
    /// no union at all).
    pub fn pooled_iou(&self, counts: &[IouCounts]) -> Option<Interval> {
        if counts.is_empty() {
            return None;
        }
        self.interval(self.resampled(counts.len(), |d| pooled(counts, d)))
    }

    /// The interval of `pooled IOU(a) - pooled IOU(b)`, paired over the same episodes. `None`
    /// when the lengths differ or there are none.
    pub fn pooled_iou_difference(&self, a: &[IouCounts], b: &[IouCounts]) -> Option<Interval> {
        if a.is_empty() || a.len() != b.len() {
            return None;
        }
        self.interval(self.resampled(a.len(), |d| Some(pooled(a, d)? - pooled(b, d)?)))
    }

    /// The interval of the pooled DCI of episodes with these distances, resampled as
    /// [`Bootstrap::pooled_iou`] resamples (the same seed draws the same episodes).
    pub fn pooled_dci(&self, counts: &[DciCounts]) -> Option<Interval> {
        if counts.is_empty() {
            return None;
        }
        self.interval(self.resampled(counts.len(), |d| pooled_distances(counts, d)))
    }

    /// The interval of `pooled DCI(a) - pooled DCI(b)`, paired over the same episodes (below 0:
    /// `a` closer to the interventions). `None` when the lengths differ or there are none.
    pub fn pooled_dci_difference(&self, a: &[DciCounts], b: &[DciCounts]) -> Option<Interval> {
        if a.is_empty() || a.len() != b.len() {
            return None;
        }
        let diff = |d: &[usize]| Some(pooled_distances(a, d)? - pooled_distances(b, d)?);
        self.interval(self.resampled(a.len(), diff))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flags(len: usize, on: &[std::ops::Range<usize>]) -> Vec<bool> {
        (0..len).map(|t| on.iter().any(|r| r.contains(&t))).collect()
    }

    #[test]
    fn iou_hand_worked() {
        // Predicted 2..6, human 4..9: both = {4, 5} (2), either = 2..9 (7).
        let c = iou_counts(&flags(10, &[2..6]), &flags(10, &[4..9]));
        assert_eq!(c, IouCounts { intersection: 2, union: 7 });
        assert!((c.iou().unwrap() - 2.0 / 7.0).abs() < 1e-12);
    }

    #[test]
    fn iou_empty_cases() {
        let none = flags(5, &[]);
        assert_eq!(iou_counts(&none, &none).iou(), None);
        assert_eq!(iou_counts(&flags(5, &[1..2]), &none).iou(), Some(0.0));
        assert_eq!(iou_counts(&none, &flags(5, &[1..2])).iou(), Some(0.0));
        assert_eq!(iou_counts(&flags(5, &[0..5]), &flags(5, &[0..5])).iou(), Some(1.0));
    }

    #[test]
    fn dci_hand_worked() {
        // Interventions at 10 and 30; predictions at 8, 9, 20, 40.
        // Intervention 10 -> closest prediction 9: 1. Intervention 30 -> 20 or 40: 10.
        // Prediction 8 -> 10: 2; 9 -> 1; 20 -> 10 (10 or 30, tie); 40 -> 30: 10.
        // Mean (1 + 10 + 2 + 1 + 10 + 10) / 6 = 34 / 6.
        let d = dci_distances(50, &[10, 30], &[8, 9, 20, 40]);
        assert_eq!(d, vec![1, 10, 2, 1, 10, 10]);
        assert!((dci(50, &[10, 30], &[8, 9, 20, 40]).unwrap() - 34.0 / 6.0).abs() < 1e-12);
    }

    #[test]
    fn dci_of_a_perfect_pre_intervention_alarm() {
        // Alarm over the 15 steps before a start at 20: the documented 121 / 16.
        let pred: Vec<usize> = (5..20).collect();
        assert!((dci(100, &[20], &pred).unwrap() - 121.0 / 16.0).abs() < 1e-12);
    }

    #[test]
    fn dci_empty_cases_use_the_episode_length() {
        assert_eq!(dci(50, &[], &[]), None);
        // Missed intervention: one distance, the penalty 50.
        assert_eq!(dci(50, &[10], &[]), Some(50.0));
        // Alarms without any intervention: each costs 50.
        assert_eq!(dci_distances(50, &[], &[3, 4]), vec![50, 50]);
        // The penalty is larger than any in-episode distance.
        assert!(dci(50, &[0], &[49]).unwrap() < 50.0);
    }

    #[test]
    fn report_aggregates_and_excludes_undefined_episodes() {
        let a = EpisodeShadow::new(&flags(10, &[2..6]), &flags(10, &[4..9]), &[9]);
        // An episode with nothing on either side: excluded from both means.
        let b = EpisodeShadow::new(&flags(10, &[]), &flags(10, &[]), &[]);
        // An episode where the monitor is silent but a human failure happened.
        let c = EpisodeShadow::new(&flags(10, &[]), &flags(10, &[0..3]), &[3]);
        let r = ShadowReport::new(vec![a.clone(), b, c]);
        assert_eq!((r.iou_episodes, r.dci_episodes), (2, 2));
        assert!((r.iou.unwrap() - (2.0 / 7.0 + 0.0) / 2.0).abs() < 1e-12);
        assert!((r.iou_pooled.unwrap() - 2.0 / 10.0).abs() < 1e-12);
        // a: intervention 9 -> closest prediction 5: 4; predictions 2..=5 -> 7, 6, 5, 4.
        assert_eq!(a.dci_distances, vec![4, 7, 6, 5, 4]);
        // c: the missed intervention costs 10.
        assert!((r.dci.unwrap() - (26.0 / 5.0 + 10.0) / 2.0).abs() < 1e-12);
        assert!((r.dci_pooled.unwrap() - 36.0 / 6.0).abs() < 1e-12);
    }

    #[test]
    fn rohe_hand_worked() {
        // 0.8 success, 50 human steps of 200: 0.8 / 1.25 = 0.64.
        assert!((normalized_rohe(0.8, 50, 200) - 0.64).abs() < 1e-12);
        assert_eq!(normalized_rohe(1.0, 0, 100), 1.0);
        assert_eq!(normalized_rohe(1.0, 0, 0), 0.0);
    }

    #[test]
    fn round_stats_from_episodes() {
        let ep = |modes: Vec<i8>, success: bool| {
            let n = modes.len();
            Episode {
                name: "demo_0".into(),
                obs: vec![0.0; n],
                actions: vec![0.0; n],
                classes: labels::classes_from_action_modes(&modes),
                action_modes: modes,
                rewards: vec![0.0; n],
                success,
            }
        };
        let mut m = vec![0i8; 20];
        m[5..10].fill(1);
        let mut helped = vec![0i8; 20];
        helped[15..18].fill(1);
        // Helped and succeeded; failed with nobody stepping in; failed although helped.
        let eps = [ep(m, true), ep(vec![0; 20], false), ep(helped, false)];
        let s = RoundStats::of_episodes(&eps);
        assert_eq!((s.episodes, s.successes, s.human_steps, s.total_steps), (3, 1, 8, 60));
        assert_eq!((s.interventions, s.unhelped_failures()), (2, 1));
        assert_eq!((s.helped, s.helped_successes), (2, 1));
        assert!((s.normalized_rohe() - (1.0 / 3.0) / (1.0 + 8.0 / 60.0)).abs() < 1e-12);
    }

    #[test]
    fn the_bootstrap_interval_covers_the_pooled_iou_and_is_reproducible() {
        let c = |i, u| IouCounts { intersection: i, union: u };
        let counts: Vec<IouCounts> = (0..30).map(|k| c(k % 7, 10 + k % 5)).collect();
        let b = Bootstrap::default();
        let all = pooled_iou(&counts).unwrap();
        let iv = b.pooled_iou(&counts).unwrap();
        assert!(iv.lo < all && all < iv.hi, "{iv:?} around {all}");
        assert!(iv.hi - iv.lo < 0.3, "{iv:?}");
        assert_eq!(b.pooled_iou(&counts), Some(iv), "the same seed gives the same interval");
        // Identical episodes leave nothing to resample: the interval is the point.
        let same = vec![c(3, 6); 10];
        let p = b.pooled_iou(&same).unwrap();
        assert_eq!((p.lo, p.hi, p.above_zero), (0.5, 0.5, 1.0));
        assert_eq!(b.pooled_iou(&[]), None);
    }

    #[test]
    fn the_dci_interval_resamples_the_episodes_distances() {
        let c = |sum, count| DciCounts { sum, count };
        // Per episode 4 distances of mean 10 + k % 6: the pooled DCI is the mean of the means.
        let counts: Vec<DciCounts> = (0..30).map(|k| c(4 * (10 + k % 6), 4)).collect();
        let shadow =
            EpisodeShadow { iou: IouCounts { intersection: 0, union: 0 }, dci_distances: vec![3, 9, 0] };
        assert_eq!(shadow.dci_counts(), c(12, 3));
        let all = pooled_dci(&counts).unwrap();
        assert!((all - 12.5).abs() < 1e-12, "{all}");
        let b = Bootstrap::default();
        let iv = b.pooled_dci(&counts).unwrap();
        assert!(iv.lo < all && all < iv.hi && iv.hi - iv.lo < 3.0, "{iv:?} around {all}");
        // An episode with more distances weighs more, as in the pooled DCI itself.
        assert!((pooled_dci(&[c(10, 1), c(0, 9)]).unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(pooled_dci(&[c(0, 0)]), None);
        // Every episode 2 steps closer: the paired difference is -2 on every resample.
        let closer: Vec<DciCounts> = counts.iter().map(|x| c(x.sum - 8, 4)).collect();
        let d = b.pooled_dci_difference(&closer, &counts).unwrap();
        assert!((d.lo + 2.0).abs() < 1e-12 && (d.hi + 2.0).abs() < 1e-12, "{d:?}");
        assert_eq!(d.above_zero, 0.0);
        assert_eq!(b.pooled_dci_difference(&closer, &counts[..2]), None);
    }

    #[test]
    fn a_paired_difference_sees_a_method_ahead_on_every_episode() {
        let c = |i, u| IouCounts { intersection: i, union: u };
        // b has one more intersected step than a on every episode, with the same unions.
        let a: Vec<IouCounts> = (0..20).map(|k| c(k % 4, 10)).collect();
        let b: Vec<IouCounts> = (0..20).map(|k| c(k % 4 + 1, 10)).collect();
        let bs = Bootstrap::default();
        let d = bs.pooled_iou_difference(&b, &a).unwrap();
        assert!((d.lo - 0.1).abs() < 1e-12 && (d.hi - 0.1).abs() < 1e-12, "{d:?}");
        assert_eq!(d.above_zero, 1.0);
        assert_eq!(bs.pooled_iou_difference(&a, &b).unwrap().above_zero, 0.0);
        assert_eq!(bs.pooled_iou_difference(&a, &b[..3]), None, "unequal episode counts");
        // Unpaired noise: a method that wins some episodes and loses others is not always ahead.
        let mixed: Vec<IouCounts> = (0..20).map(|k| c(if k % 2 == 0 { 4 } else { 0 }, 10)).collect();
        let m = bs.pooled_iou_difference(&mixed, &a).unwrap();
        assert!(m.lo < 0.0 && m.hi > 0.0 && m.above_zero > 0.05 && m.above_zero < 0.95, "{m:?}");
    }
}
