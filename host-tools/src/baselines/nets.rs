//! The baselines' networks: plain MLPs (burn, `flex` CPU backend) and one small trainer with
//! validation-based model selection and early stopping, as the monitor's stages have.
//!
//! Initial weights come from our seeded ChaCha8 stream through the float form (PyTorch's default
//! uniform init), as the monitor's do (`train::init`), so a run is reproducible per machine.

use std::time::Instant;

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use foresight_export::float_model::Linear;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::train::nets::{Mlp, ParamFactory};
use crate::train::{Progress, stage_rng};

/// Several MLPs trained together (an ensemble, or a cVAE's encoder and decoder).
#[derive(Module, Debug)]
pub struct Nets {
    pub parts: Vec<Mlp>,
}

impl Nets {
    /// One MLP per entry of `widths` (input, hidden..., output), with fresh weights.
    pub fn new(widths: &[Vec<usize>], rng: &mut impl Rng, device: &Device) -> Self {
        let mut f = ParamFactory::new(device, 1);
        let parts = widths
            .iter()
            .map(|w| {
                let layers: Vec<Linear> = w.windows(2).map(|p| Linear::random(p[0], p[1], rng)).collect();
                Mlp::from_float(&mut f, &layers)
            })
            .collect();
        Self { parts }
    }
}

/// How one baseline network is trained.
#[derive(Clone, Debug, PartialEq)]
pub struct Fit {
    pub epochs: usize,
    pub batches_per_epoch: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    pub weight_decay: f64,
    /// Epochs without a better validation score before stopping.
    pub patience: usize,
}

impl Default for Fit {
    fn default() -> Self {
        Self {
            epochs: 30,
            batches_per_epoch: 100,
            batch_size: 256,
            learning_rate: 1e-3,
            weight_decay: 1e-5,
            patience: 4,
        }
    }
}

/// One epoch of a baseline's training.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitEpoch {
    pub train_loss: f64,
    pub val_score: f64,
}

/// Trains fresh MLPs of `widths` for at most `fit.epochs` epochs and returns the epoch with the lowest
/// `val_score` (computed on the non-autodiff copy), with every epoch's row.
///
/// `draw` picks one batch's sample indices, `loss` is the batch loss on the autodiff device.
/// Cost: `epochs x batches_per_epoch` optimiser steps plus one `val_score` per epoch.
pub fn fit(
    name: &str,
    widths: &[Vec<usize>],
    fit: &Fit,
    seed: u64,
    progress: bool,
    mut draw: impl FnMut(&mut ChaCha8Rng, usize) -> Vec<usize>,
    loss: impl Fn(&Nets, &[usize], &Device, &mut ChaCha8Rng) -> Tensor<1>,
    val_score: impl Fn(&Nets) -> f64,
) -> (Nets, Vec<FitEpoch>) {
    let device = Device::flex().autodiff();
    let mut nets = Nets::new(widths, &mut stage_rng(seed, 15, 0), &device);
    let mut optim = crate::train::adam(Some(10.0), fit.weight_decay);
    let mut rows = Vec::new();
    let mut best: Option<(f64, usize, Nets)> = None;
    for epoch in 0..fit.epochs {
        let started = Instant::now();
        let mut rng = stage_rng(seed, 16, epoch);
        let bar =
            Progress::bar(progress, fit.batches_per_epoch, format!("{name} {}/{}", epoch + 1, fit.epochs));
        let mut sum = 0.0;
        for i in 0..fit.batches_per_epoch {
            let picked = draw(&mut rng, fit.batch_size);
            let l = loss(&nets, &picked, &device, &mut rng);
            let grads = GradientsParams::from_grads(l.backward(), &nets);
            sum += f64::from(l.into_scalar::<f32>());
            nets = optim.step(fit.learning_rate, nets, grads);
            bar.tick(format!("loss {:.4}", sum / (i + 1) as f64));
        }
        let valid = nets.valid();
        let score = val_score(&valid);
        let row = FitEpoch { train_loss: sum / fit.batches_per_epoch.max(1) as f64, val_score: score };
        bar.finish(format!(
            "train {:.4} | val {:.4} | {:.1}s",
            row.train_loss,
            score,
            started.elapsed().as_secs_f64()
        ));
        if progress {
            eprintln!(
                "{name} epoch {}/{}: train loss {:.4}, val score {:.4}, {:.1} s",
                epoch + 1,
                fit.epochs,
                row.train_loss,
                score,
                started.elapsed().as_secs_f64()
            );
        }
        rows.push(row);
        if best.as_ref().is_none_or(|(b, _, _)| !(*b <= score)) {
            best = Some((score, epoch, valid));
        } else if best.as_ref().is_some_and(|(_, e, _)| epoch >= e + fit.patience) {
            break;
        }
    }
    let kept = best.map_or_else(|| nets.valid(), |(_, _, n)| n);
    (kept, rows)
}

/// `mlp` applied to `rows x cols` inputs in chunks of 4096 rows (inference, no autodiff).
pub fn forward_rows(mlp: &Mlp, x: &[f32], cols: usize) -> Vec<f32> {
    let device = Device::flex();
    let mut out = Vec::new();
    for chunk in x.chunks(4096 * cols) {
        let n = chunk.len() / cols;
        let y = mlp.forward(Tensor::<2>::from_data(TensorData::new(chunk.to_vec(), [n, cols]), &device));
        out.extend(y.to_data().try_to_vec::<f32>().expect("f32"));
    }
    out
}

/// A `[rows, cols]` tensor.
pub fn tensor(x: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(x, [rows, cols]), device)
}
