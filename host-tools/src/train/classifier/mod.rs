//! Stage 2: the three-class failure classifier on the frozen latent space.
//!
//! A sample is the window of the `W` pairs `(e_j, a_j)` ending at step `end` of an episode
//! (`end >= W - 1`), `e_j` the trained encoder's latent, `a_j` the recorded action; its label is
//! the class of step `end` (0 normal, 1 pre-intervention, 2 intervention). In the monitor the
//! window ends at imagined step C, so "class 1 at the window's end" is the prediction "this
//! future is heading into a state the human would judge bad". Samples come from the split's
//! labelled episodes ([`Split::labelled`]): a failed episode nobody stepped into is no evidence
//! of normal steps.
//!
//! Balanced sampling (SPEC.md): weights 1 for intervention, `n_int / n_normal` for normal (demo
//! and rollout) and `n_int / n_pre` for pre-intervention samples, i.e. every class carries the
//! same total weight. We draw a class uniformly among the classes present and then a sample of
//! that class uniformly, which is exactly that distribution; when there are no intervention
//! samples (`n_int = 0`, where the SPEC weights are undefined) the same rule balances the
//! classes that are present.
//!
//! Model selection: the stage keeps the epoch with the best validation score
//! (`ClassifierSchedule::select`, by default balanced accuracy over the held-out episodes'
//! windows) and stops after `patience` epochs without a better one: with few failure windows the
//! classifier overfits them within a few epochs (its class-1 validation recall falls while its
//! training accuracy rises). Regularisers: Adam weight decay and Gaussian noise on the training
//! windows' latents.

use std::time::Instant;

mod validate;
mod windows;

use anyhow::{Result, bail};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use foresight_export::FloatModel;
use foresight_export::float_model::Classifier;
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::config::{ClassifierSelect, TrainConfig};
use super::imagined::{ImaginedWindows, imagined_windows};
use super::losses::cross_entropy;
use super::nets::ClassifierNet;
use super::samples::{Split, evenly_spaced};
use super::{Progress, Selection, StageHooks, adam, encode_latents, optimizer_bytes, stage_rng, with_state};
use crate::data::Dataset;
use validate::{ValWindows, argmax3, validate};
use windows::{Sample, batch, imagined_batch, latent_noise, samples};

/// Training-set loss of one epoch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ClassifierLosses {
    /// Mean cross-entropy over the (balanced) samples.
    pub cross_entropy: f64,
    /// Fraction of the (balanced) samples whose argmax is their class.
    pub accuracy: f64,
}

/// Validation metrics (unweighted windows of the held-out episodes).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ClassifierVal {
    pub cross_entropy: f64,
    /// Mean over the classes present of each class's mean cross-entropy (what the balanced
    /// training minimises).
    pub balanced_cross_entropy: f64,
    /// Per-class recall (NaN-free: 0 for a class without samples).
    pub recall: [f64; 3],
    /// Mean recall over the classes present.
    pub balanced_accuracy: f64,
    /// Validation windows per class.
    pub counts: [usize; 3],
    /// IOU of the windows predicted class 1 with the windows labelled class 1 (0 when both are
    /// empty).
    #[serde(default)]
    pub pre_intervention_iou: f64,
}

/// The selection score of one epoch (lower is better; `None`: keep the latest epoch).
pub fn selection_score(row: &ClassifierEpoch, select: ClassifierSelect) -> Option<f64> {
    let v = row.val.as_ref()?;
    match select {
        ClassifierSelect::Last => None,
        ClassifierSelect::BalancedAccuracy => Some(-v.balanced_accuracy),
        ClassifierSelect::PreInterventionRecall => Some(-v.recall[1]),
        ClassifierSelect::PreInterventionIou => Some(-v.pre_intervention_iou),
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClassifierEpoch {
    pub epoch: usize,
    pub batches: usize,
    pub train: ClassifierLosses,
    pub val: Option<ClassifierVal>,
    pub seconds: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ClassifierOutput {
    pub classifier: Classifier,
    /// Training windows per class (normal, pre-intervention, intervention).
    pub train_counts: [usize; 3],
    /// Episodes of the split left out as unlabelled ([`Split::labelled`]).
    pub left_out: usize,
    pub epochs: Vec<ClassifierEpoch>,
    /// The epoch whose weights `classifier` holds.
    pub best_epoch: Option<usize>,
    /// The stage stopped before its last epoch (patience ran out).
    pub stopped_early: bool,
}

/// Trains the classifier of `model` (its encoder frozen: latents are computed once) for the
/// epochs `hooks.first_epoch .. cfg.classifier.epochs`, starting from `model.classifier`.
///
/// Cost: one encoder pass over the dataset, then per epoch `samples_per_epoch / batch_size`
/// optimiser steps of a `W`-step bi-LSTM and one validation pass.
pub fn train_classifier(
    data: &Dataset,
    split: &Split,
    model: &FloatModel,
    cfg: &TrainConfig,
    hooks: &mut StageHooks<'_>,
) -> Result<ClassifierOutput> {
    let s = &cfg.classifier;
    let w = model.classifier.window;
    let e = model.latent_dim;
    let (labelled, left_out) = split.labelled(data);
    if left_out > 0 && hooks.progress {
        eprintln!(
            "classifier: {left_out} failed episodes nobody stepped into left out (their steps carry no label)"
        );
        if labelled.val.is_empty() && !split.val.is_empty() {
            eprintln!("classifier: every validation episode was left out: the last epoch is kept");
        }
    }
    let split = &labelled;
    let latents = encode_latents(model, data);
    let train = samples(data, &split.train, w, s.label_shift);
    if train.is_empty() {
        bail!(
            "no training episode has the {} steps of one classifier window (window {w}, label shift {}){}",
            w.max(s.label_shift + 1),
            s.label_shift,
            if left_out > 0 {
                format!(", after leaving out {left_out} failed episodes nobody stepped into")
            } else {
                String::new()
            }
        );
    }
    let mut by_class: [Vec<Sample>; 3] = Default::default();
    for smp in &train {
        by_class[smp.class].push(*smp);
    }
    let train_counts = [0, 1, 2].map(|c| by_class[c].len());
    let present: Vec<usize> = (0..3).filter(|&c| train_counts[c] > 0).collect();

    // Imagined windows (the monitor's view), when the schedule mixes them in.
    let p_imagined = s.imagined_fraction;
    let (imagined, val) = if p_imagined > 0.0 {
        let started = Instant::now();
        let seed = cfg.seed ^ 0x1A6E_D000;
        let train_w = imagined_windows(data, &split.train, model, s.label_shift, s.imagined_futures, seed);
        let val_w = imagined_windows(data, &split.val, model, s.label_shift, 1, seed ^ 1);
        if hooks.progress {
            eprintln!(
                "classifier: {} imagined training windows ({} futures per step), {} validation, {:.1} s",
                train_w.len(),
                s.imagined_futures,
                val_w.len(),
                started.elapsed().as_secs_f64()
            );
        }
        let picked = evenly_spaced(&(0..val_w.len()).collect::<Vec<_>>(), s.max_val_windows);
        (train_w, ValWindows::Imagined { windows: val_w, picked })
    } else {
        let samples = evenly_spaced(&samples(data, &split.val, w, s.label_shift), s.max_val_windows);
        (ImaginedWindows::default(), ValWindows::Real { data, latents: &latents, samples })
    };
    let mut imagined_by_class: [Vec<usize>; 3] = Default::default();
    for (i, &c) in imagined.classes.iter().enumerate() {
        imagined_by_class[usize::from(c)].push(i);
    }
    let imagined_present: Vec<usize> = (0..3).filter(|&c| !imagined_by_class[c].is_empty()).collect();
    if p_imagined > 0.0 && imagined_present.is_empty() {
        bail!("no training episode is long enough for one imagined classifier window");
    }

    let device = Device::flex().autodiff();
    let mut net = ClassifierNet::from_float(&device, &model.classifier);
    let mut optim = with_state(adam(s.grad_clip_norm, s.weight_decay), hooks.optimizer_state.take())?;
    let per_epoch = s.samples_per_epoch.unwrap_or(train.len()).div_ceil(s.batch_size).max(1);

    let mut epochs = Vec::new();
    let mut selection = Selection::new(
        hooks.best.take().map(|b| super::BestEpoch {
            epoch: b.epoch,
            score: b.score,
            weights: b.weights.classifier,
        }),
        s.patience,
    );
    for epoch in hooks.first_epoch..s.epochs {
        if !selection.runs(epoch, &mut hooks.epoch_budget) {
            break;
        }
        let started = Instant::now();
        let mut rng = stage_rng(cfg.seed, 3, epoch);
        let bar = Progress::bar(hooks.progress, per_epoch, format!("classifier {}/{}", epoch + 1, s.epochs));
        let (mut ce, mut acc) = (0.0, 0.0);
        for i in 0..per_epoch {
            // Class-balanced draws; with imagined windows mixed in, each draw first picks its pool.
            let mut picked: Vec<Sample> = Vec::with_capacity(s.batch_size);
            let mut picked_imagined: Vec<usize> = Vec::new();
            for _ in 0..s.batch_size {
                if p_imagined > 0.0 && rng.random::<f64>() < p_imagined {
                    let class =
                        &imagined_by_class[imagined_present[rng.random_range(0..imagined_present.len())]];
                    picked_imagined.push(class[rng.random_range(0..class.len())]);
                } else {
                    let class = &by_class[present[rng.random_range(0..present.len())]];
                    picked.push(class[rng.random_range(0..class.len())]);
                }
            }
            let classes: Vec<usize> = picked
                .iter()
                .map(|smp| smp.class)
                .chain(picked_imagined.iter().map(|&i| usize::from(imagined.classes[i])))
                .collect();
            let (mut x, y) = match (picked.is_empty(), picked_imagined.is_empty()) {
                (_, true) => batch(data, &latents, &picked, w, e, &device),
                (true, false) => imagined_batch(&imagined, &picked_imagined, w, e, data.action_dim, &device),
                (false, false) => {
                    let (xr, yr) = batch(data, &latents, &picked, w, e, &device);
                    let (xi, yi) =
                        imagined_batch(&imagined, &picked_imagined, w, e, data.action_dim, &device);
                    (Tensor::cat(vec![xr, xi], 0), Tensor::cat(vec![yr, yi], 0))
                }
            };
            if s.latent_noise_std > 0.0 {
                x = x + latent_noise(
                    &mut rng,
                    classes.len(),
                    w,
                    e,
                    data.action_dim,
                    s.latent_noise_std,
                    &device,
                );
            }
            let logits = net.forward(x);
            let pred = argmax3(&logits.to_data().try_to_vec::<f32>().expect("f32"));
            acc += pred.iter().zip(&classes).filter(|(p, c)| *p == *c).count() as f64 / classes.len() as f64;
            let loss = cross_entropy(logits, y);
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(s.learning_rate, net, grads);
            ce += f64::from(loss.into_scalar::<f32>());
            let n = (i + 1) as f64;
            bar.tick(format!("ce {:.4} acc {:.3}", ce / n, acc / n));
        }
        let train_l =
            ClassifierLosses { cross_entropy: ce / per_epoch as f64, accuracy: acc / per_epoch as f64 };
        let v = validate(&net, &val, w, e, s.batch_size.max(256));
        let row = ClassifierEpoch {
            epoch,
            batches: per_epoch,
            train: train_l,
            val: v,
            seconds: started.elapsed().as_secs_f64(),
        };
        bar.finish(match &v {
            Some(v) => format!(
                "train ce {:.4} | val ce {:.4} balanced acc {:.3} (recall {:.2}/{:.2}/{:.2}) | {:.1}s",
                train_l.cross_entropy,
                v.cross_entropy,
                v.balanced_accuracy,
                v.recall[0],
                v.recall[1],
                v.recall[2],
                row.seconds
            ),
            None => format!("train ce {:.4} | {:.1}s", train_l.cross_entropy, row.seconds),
        });
        epochs.push(row.clone());
        let current = net.to_float(w);
        let score = selection_score(&row, s.select);
        let best = selection.offer(epoch, score, || current.clone());
        if hooks.progress {
            eprintln!(
                "classifier epoch {}/{}: train ce {:.4} acc {:.3}, val {}{}, {:.1} s",
                epoch + 1,
                s.epochs,
                train_l.cross_entropy,
                train_l.accuracy,
                v.map_or("-".into(), |v| format!(
                    "ce {:.4} balanced acc {:.3} recall {:.2}/{:.2}/{:.2} class-1 iou {:.3}",
                    v.cross_entropy,
                    v.balanced_accuracy,
                    v.recall[0],
                    v.recall[1],
                    v.recall[2],
                    v.pre_intervention_iou
                )),
                if best && score.is_some() { " (best)" } else { "" },
                row.seconds
            );
        }
        if let Some(save) = hooks.on_epoch.as_mut() {
            save(super::EpochState::Classifier {
                row,
                classifier: &current,
                optimizer: optimizer_bytes(&optim)?,
                best,
            })?;
        }
    }
    let best_epoch = selection.best.as_ref().map(|b| b.epoch);
    let classifier = selection.best.map_or_else(|| net.to_float(w), |b| b.weights);
    Ok(ClassifierOutput {
        classifier,
        train_counts,
        left_out,
        epochs,
        best_epoch,
        stopped_early: selection.stopped_early,
    })
}
