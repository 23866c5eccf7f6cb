//! What the learned baselines see of a recorded step: the normalised observation, and the
//! window of the last `W` (observation, action) pairs the monitor sees.

use foresight_export::float_model::Normalization;

use crate::data::Dataset;

/// Every episode's observations normalised by `norm`, `[steps x D]` each.
pub fn normalized(data: &Dataset, norm: &Normalization) -> Vec<Vec<f32>> {
    crate::train::samples::normalize_all(data, norm)
}

/// What every baseline trains on: the training file, its normalised observations, the
/// training and validation episodes (indices into `data`) and how the networks are fitted.
pub struct TrainingSet<'a> {
    pub data: &'a Dataset,
    pub obs: &'a [Vec<f32>],
    pub train: &'a [usize],
    pub val: &'a [usize],
    pub fit: &'a super::nets::Fit,
    pub progress: bool,
}

/// One step of one episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Step {
    pub episode: usize,
    pub t: usize,
}

/// Every step of the given episodes.
pub fn steps(data: &Dataset, episodes: &[usize]) -> Vec<Step> {
    episodes.iter().flat_map(|&e| (0..data.episodes[e].len()).map(move |t| Step { episode: e, t })).collect()
}

/// Class weights (normal, pre-intervention, intervention) inverse to each class's share of the
/// steps of `episodes`, so that the few pre-intervention steps count as much as the many normal
/// ones (0 for a class with no step).
pub fn class_weights(data: &Dataset, episodes: &[usize]) -> [f64; 3] {
    let mut counts = [0usize; 3];
    for s in steps(data, episodes) {
        counts[data.episodes[s.episode].classes[s.t] as usize] += 1;
    }
    let total: usize = counts.iter().sum();
    counts.map(|n| if n == 0 { 0.0 } else { total as f64 / (3.0 * n as f64) })
}

/// Appends the stacked window of the `w` pairs (normalised observation, action) ending at
/// `step` to `out`, oldest first; steps before the episode's start repeat its first step (at the
/// start of an episode the robot has been standing still).
pub fn push_window(data: &Dataset, obs: &[Vec<f32>], step: Step, w: usize, out: &mut Vec<f32>) {
    let (d, a) = (data.obs_dim(), data.action_dim);
    let ep = &data.episodes[step.episode];
    for j in 0..w {
        let t = (step.t + j + 1).saturating_sub(w);
        out.extend_from_slice(&obs[step.episode][t * d..(t + 1) * d]);
        out.extend_from_slice(&ep.actions[t * a..(t + 1) * a]);
    }
}

/// Width of [`push_window`]'s rows.
pub fn window_width(data: &Dataset, w: usize) -> usize {
    w * (data.obs_dim() + data.action_dim)
}

/// The normalised observation of one step.
pub fn obs_at<'a>(data: &Dataset, obs: &'a [Vec<f32>], step: Step) -> &'a [f32] {
    let d = data.obs_dim();
    &obs[step.episode][step.t * d..(step.t + 1) * d]
}

/// The recorded action of one step.
pub fn action_at(data: &Dataset, step: Step) -> &[f32] {
    let a = data.action_dim;
    &data.episodes[step.episode].actions[step.t * a..(step.t + 1) * a]
}

/// A one-episode dataset of one observation and one action per step, robot steps labelled
/// normal (the baselines' feature tests).
#[cfg(test)]
pub(crate) fn scalar_episode(obs: Vec<f32>, actions: Vec<f32>) -> Dataset {
    let n = obs.len();
    let ep = crate::data::Episode {
        name: "e".into(),
        obs,
        actions,
        action_modes: vec![0; n],
        classes: vec![crate::data::StepClass::Normal; n],
        ..Default::default()
    };
    Dataset {
        obs_keys: vec![foresight_export::float_model::ObsKey { name: "x".into(), width: 1 }],
        action_dim: 1,
        episodes: vec![ep],
        env_args: String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_repeats_the_first_step_before_the_start() {
        let data = scalar_episode(vec![0.0, 1.0, 2.0], vec![10.0, 11.0, 12.0]);
        let obs = vec![data.episodes[0].obs.clone()];
        let mut row = Vec::new();
        push_window(&data, &obs, Step { episode: 0, t: 1 }, 3, &mut row);
        assert_eq!(row, vec![0.0, 10.0, 0.0, 10.0, 1.0, 11.0]);
        assert_eq!(window_width(&data, 3), 6);
    }
}
