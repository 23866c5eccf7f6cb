//! Probability densities and losses on burn tensors.

use burn::tensor::Tensor;
use burn::tensor::activation::{log_softmax, relu};

/// Added to every softplus standard deviation (DESIGN.md; robomimic's `min_std`).
pub const MIN_STD: f32 = 1e-4;

const HALF_LN_2PI: f32 = 0.918_938_5;

/// `softplus(x) = max(x, 0) + ln(1 + e^-|x|)`: exact for all x, no overflow, smooth gradients.
pub fn softplus<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    relu(x.clone()) + x.abs().neg().exp().log1p()
}

/// `softplus(raw) + MIN_STD`.
pub fn std_from_raw<const D: usize>(raw: Tensor<D>) -> Tensor<D> {
    softplus(raw).add_scalar(MIN_STD)
}

/// `log sum exp` over `dim` (kept as size 1), stabilised by the detached maximum.
pub fn logsumexp<const D: usize>(x: Tensor<D>, dim: usize) -> Tensor<D> {
    let m = x.clone().max_dim(dim).detach();
    (x - m.clone()).exp().sum_dim(dim).log() + m
}

/// Diagonal Gaussian log density summed over the last axis: `x, mean, std: [N, K]` -> `[N]`.
pub fn gaussian_log_prob(x: Tensor<2>, mean: Tensor<2>, std: Tensor<2>) -> Tensor<1> {
    let [n, _] = x.dims();
    let z = (x - mean) / std.clone();
    (z.square().mul_scalar(-0.5) - std.log()).sub_scalar(HALF_LN_2PI).sum_dim(1).reshape([n])
}

/// Gaussian-mixture log density: `x: [N, K]`, `logits: [N, M]`, `means, stds: [N, M, K]` -> `[N]`.
pub fn gmm_log_prob(x: Tensor<2>, logits: Tensor<2>, means: Tensor<3>, stds: Tensor<3>) -> Tensor<1> {
    let [n, m] = logits.dims();
    let z = (x.unsqueeze_dim::<3>(1) - means) / stds.clone();
    let per_mode =
        (z.square().mul_scalar(-0.5) - stds.log()).sub_scalar(HALF_LN_2PI).sum_dim(2).reshape([n, m]);
    logsumexp(log_softmax(logits, 1) + per_mode, 1).reshape([n])
}

/// Splits a GMM head's raw output `[N, M + 2MK]` laid out `[logits | means | std_raw]` (the prior).
pub fn split_prior(raw: Tensor<2>, modes: usize, k: usize) -> (Tensor<2>, Tensor<3>, Tensor<3>) {
    let [n, _] = raw.dims();
    let logits = raw.clone().narrow(1, 0, modes);
    let means = raw.clone().narrow(1, modes, modes * k).reshape([n, modes, k]);
    let stds = std_from_raw(raw.narrow(1, modes + modes * k, modes * k).reshape([n, modes, k]));
    (logits, means, stds)
}

/// Splits the policy head's raw output `[N, 2MA + M]` laid out `[means | scales_raw | logits]`;
/// the means go through `tanh` (the action of a mode is `tanh(mean)`).
pub fn split_policy(raw: Tensor<2>, modes: usize, a: usize) -> (Tensor<2>, Tensor<3>, Tensor<3>) {
    let [n, _] = raw.dims();
    let means = raw.clone().narrow(1, 0, modes * a).reshape([n, modes, a]).tanh();
    let stds = std_from_raw(raw.clone().narrow(1, modes * a, modes * a).reshape([n, modes, a]));
    let logits = raw.narrow(1, 2 * modes * a, modes);
    (logits, means, stds)
}

/// Mean cross-entropy of `logits: [N, C]` against one-hot targets `[N, C]`.
pub fn cross_entropy(logits: Tensor<2>, one_hot: Tensor<2>) -> Tensor<1> {
    (log_softmax(logits, 1) * one_hot).sum_dim(1).mean().neg()
}
