//! The classifier's imagined training windows: the windows the monitor will classify.
//!
//! In the monitor the classifier never sees a real window: at step `t` it reads the last
//! `W - C` real pairs followed by `C` pairs the world model and the policy imagine from the
//! history up to `t`. A classifier fitted to real windows only keys on details of the real
//! future that imagination does not reproduce on held-out episodes. Here every step of an
//! episode is walked through export's float reference monitor (the same imagination, the same
//! counter-based draws as a tick), and each of `futures` imagined windows becomes a training
//! window labelled with the class of step `t + C - shift`, the step a real window ending at
//! `t + C` would be labelled with.
//!
//! Cost: per step one encoder pass and `futures x C` prior, decoder and policy steps in f32;
//! the episodes are split over the machine's cores (the result does not depend on how many).

use std::thread;

use foresight_export::FloatModel;
use foresight_export::float_monitor::{FloatMonitor, FloatMonitorConfig, NoRecord};

use crate::data::Dataset;

/// Imagined windows, each `W x (E + A)` floats row-major, with their classes.
#[derive(Clone, Debug, Default)]
pub(super) struct ImaginedWindows {
    pub rows: Vec<f32>,
    pub classes: Vec<u8>,
    /// Floats per window: `W x (E + A)`.
    pub width: usize,
}

impl ImaginedWindows {
    pub fn len(&self) -> usize {
        self.classes.len()
    }

    pub fn window(&self, i: usize) -> &[f32] {
        &self.rows[i * self.width..(i + 1) * self.width]
    }

    fn append(&mut self, mut other: Self) {
        self.rows.append(&mut other.rows);
        self.classes.append(&mut other.classes);
    }
}

/// Every imagined window of `episodes`, in episode and step order.
pub(super) fn imagined_windows(
    data: &Dataset,
    episodes: &[usize],
    model: &FloatModel,
    shift: usize,
    futures: usize,
    seed: u64,
) -> ImaginedWindows {
    let width = model.classifier.window * (model.latent_dim + model.action_dim);
    let mut all = ImaginedWindows { width, ..Default::default() };
    for part in over_episodes(episodes, |e| episode_windows(data, e, model, shift, futures, seed, width)) {
        all.append(part);
    }
    all
}

/// `f` of every episode of `episodes`, in their order; the episodes are split over the machine's
/// cores (the result does not depend on how many).
pub(crate) fn over_episodes<T: Send>(episodes: &[usize], f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let threads = thread::available_parallelism().map_or(1, |n| n.get()).min(episodes.len()).max(1);
    let chunk = episodes.len().div_ceil(threads).max(1);
    let f = &f;
    thread::scope(|scope| {
        let handles: Vec<_> = episodes
            .chunks(chunk)
            .map(|eps| scope.spawn(move || eps.iter().map(|&e| f(e)).collect::<Vec<_>>()))
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("an episode thread")).collect()
    })
}

/// The float reference monitor that walks episode `e`, with its own draws (the PRNG counter
/// restarts with the tick count, so every episode gets `seed` mixed with its index), no bank
/// and no trusted ranges.
pub(crate) fn episode_walker(model: &FloatModel, seed: u64, e: usize) -> FloatMonitor<'_> {
    let mut monitor = model.config;
    monitor.seed = seed ^ (e as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    FloatMonitor::new(model, FloatMonitorConfig { monitor, bank: Vec::new(), trusted: None })
}

fn episode_windows(
    data: &Dataset,
    e: usize,
    model: &FloatModel,
    shift: usize,
    futures: usize,
    seed: u64,
    width: usize,
) -> ImaginedWindows {
    let ep = &data.episodes[e];
    let (d, a) = (data.obs_dim(), data.action_dim);
    let mut walker = episode_walker(model, seed, e);
    let look = usize::from(model.config.classifier_lookahead);
    let pair = model.latent_dim + a;
    let mut out = ImaginedWindows { width, ..Default::default() };
    for t in 0..ep.len() {
        if !walker.push_only(&ep.obs[t * d..(t + 1) * d], &ep.actions[t * a..(t + 1) * a], &mut NoRecord) {
            continue;
        }
        let Some(label) = (t + look).checked_sub(shift).filter(|&i| i < ep.len()) else { continue };
        let Some(steps) = walker.future_windows(futures, &mut NoRecord) else { continue };
        for f in 0..futures {
            for step in &steps {
                out.rows.extend_from_slice(&step[f * pair..(f + 1) * pair]);
            }
            out.classes.push(ep.classes[label] as u8);
        }
    }
    out
}
