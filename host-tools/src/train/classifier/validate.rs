//! The classifier's validation pass: per-class recall, balanced accuracy, class-1 IOU.

use std::ops::Range;

use burn::module::Module;
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Tensor};

use super::ClassifierVal;
use super::windows::{Sample, batch, imagined_batch};
use crate::data::Dataset;
use crate::train::imagined::ImaginedWindows;
use crate::train::nets::ClassifierNet;

/// Argmax per row of `[N, 3]` logits.
pub(super) fn argmax3(logits: &[f32]) -> Vec<usize> {
    logits.chunks_exact(3).map(|r| (0..3).fold(0, |best, c| if r[c] > r[best] { c } else { best })).collect()
}

/// The validation windows: real ones, or imagined ones when the classifier trains on those.
pub(super) enum ValWindows<'a> {
    Real { data: &'a Dataset, latents: &'a [Vec<f32>], samples: Vec<Sample> },
    Imagined { windows: ImaginedWindows, picked: Vec<usize> },
}

impl ValWindows<'_> {
    fn len(&self) -> usize {
        match self {
            Self::Real { samples, .. } => samples.len(),
            Self::Imagined { picked, .. } => picked.len(),
        }
    }

    /// Windows, one-hot labels and classes of the validation windows `range`.
    fn batch(
        &self,
        range: Range<usize>,
        w: usize,
        e: usize,
        device: &Device,
    ) -> (Tensor<3>, Tensor<2>, Vec<usize>) {
        match self {
            Self::Real { data, latents, samples } => {
                let chunk = &samples[range];
                let (x, y) = batch(data, latents, chunk, w, e, device);
                (x, y, chunk.iter().map(|s| s.class).collect())
            }
            Self::Imagined { windows, picked } => {
                let chunk = &picked[range];
                let a = windows.width / w - e;
                let (x, y) = imagined_batch(windows, chunk, w, e, a, device);
                (x, y, chunk.iter().map(|&p| usize::from(windows.classes[p])).collect())
            }
        }
    }
}

/// Cross-entropy, per-class recall and the class-1 IOU of `net` on `val`, in chunks of `bs`.
pub(super) fn validate(
    net: &ClassifierNet,
    val: &ValWindows<'_>,
    w: usize,
    e: usize,
    bs: usize,
) -> Option<ClassifierVal> {
    if val.len() == 0 {
        return None;
    }
    let net = net.valid();
    let device = Device::flex();
    let mut ce_sum = [0.0f64; 3];
    let mut hits = [0usize; 3];
    let mut counts = [0usize; 3];
    let (mut both1, mut either1) = (0usize, 0usize);
    for start in (0..val.len()).step_by(bs) {
        let (x, y, classes) = val.batch(start..(start + bs).min(val.len()), w, e, &device);
        let logits = net.forward(x);
        let per: Vec<f32> =
            (log_softmax(logits.clone(), 1) * y).sum_dim(1).neg().to_data().try_to_vec::<f32>().expect("f32");
        let pred = argmax3(&logits.to_data().try_to_vec::<f32>().expect("f32"));
        for ((class, ce), p) in classes.into_iter().zip(per).zip(pred) {
            ce_sum[class] += f64::from(ce);
            counts[class] += 1;
            hits[class] += usize::from(p == class);
            both1 += usize::from(p == 1 && class == 1);
            either1 += usize::from(p == 1 || class == 1);
        }
    }
    let present: Vec<usize> = (0..3).filter(|&c| counts[c] > 0).collect();
    let recall = [0, 1, 2].map(|c| if counts[c] > 0 { hits[c] as f64 / counts[c] as f64 } else { 0.0 });
    Some(ClassifierVal {
        cross_entropy: ce_sum.iter().sum::<f64>() / val.len() as f64,
        balanced_cross_entropy: present.iter().map(|&c| ce_sum[c] / counts[c] as f64).sum::<f64>()
            / present.len() as f64,
        recall,
        balanced_accuracy: present.iter().map(|&c| recall[c]).sum::<f64>() / present.len() as f64,
        counts,
        pre_intervention_iou: if either1 > 0 { both1 as f64 / either1 as f64 } else { 0.0 },
    })
}
