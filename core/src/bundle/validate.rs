//! The semantic checks of a bundle (`docs/DESIGN.md`): each layer's shapes against the next,
//! slice lengths against the kernels' packed layouts, row sums, multipliers and shifts in range,
//! finite positive scales, trusted ranges, bank size and `k`, the rollout budget against the
//! caller's [`Limits`] and the fixed capacities of the gate and the OOD smoothing.

use crate::format::{
    ArchivedDense, ArchivedFailureTrees, ArchivedInputQuant, ArchivedLstm, ArchivedModel, CLASSES, Header,
    MAX_TREE_DEPTH, MAX_TREE_VALUE, MAX_TREES, MAX_VIEW_HISTORY, MODE_TABLE_LEN, NO_CELL,
};
use crate::kernels::{
    GROUP_BYTES, K_GROUP, KNN_MAX_K, MAX_DRAWS, MULTIPLIER_MIN, PANEL_ROWS, SHIFT_MAX, SHIFT_MIN,
    lstm_scratch_len, weights_len,
};
use crate::monitor::{GATE_CAPACITY, SMOOTHING_CAPACITY, ScratchLayout};

use super::errors::{LoadError, Part, Problem, Tensor, invalid, u32s};
use super::load::Limits;
use super::shapes::Shape;
use super::views::{dense, knn_bank, layer_norm, lstm, native_i32, native_u32};

fn check_len(
    part: Part,
    index: usize,
    tensor: Tensor,
    found: usize,
    expected: usize,
) -> Result<(), LoadError> {
    if found != expected {
        return Err(invalid(
            part,
            index,
            Problem::Len { tensor, expected: u32s(expected), found: u32s(found) },
        ));
    }
    Ok(())
}

fn check_width(part: Part, index: usize, w: usize, limits: &Limits) -> Result<(), LoadError> {
    if w == 0 {
        return Err(invalid(part, index, Problem::Empty));
    }
    if w > limits.max_width as usize {
        return Err(invalid(part, index, Problem::TooLarge { value: u32s(w), max: limits.max_width }));
    }
    Ok(())
}

fn check_requant(part: Part, index: usize, m: &[i32], s: &[i8]) -> Result<(), LoadError> {
    if let Some(c) = m.iter().position(|&m| m < MULTIPLIER_MIN) {
        return Err(invalid(part, index, Problem::Multiplier { channel: u32s(c) }));
    }
    if let Some(c) = s.iter().position(|s| !(SHIFT_MIN..=SHIFT_MAX).contains(s)) {
        return Err(invalid(part, index, Problem::Shift { channel: u32s(c) }));
    }
    Ok(())
}

/// Zero padding of the packed layout (rows past `out`, columns past `in`) and no `-128`.
fn check_packed(part: Part, index: usize, packed: &[i8], out: usize, inp: usize) -> Result<(), LoadError> {
    if let Some(i) = packed.iter().position(|&w| w == i8::MIN) {
        return Err(invalid(part, index, Problem::WeightValue { index: u32s(i) }));
    }
    let groups = inp.div_ceil(K_GROUP);
    if groups == 0 {
        return Ok(());
    }
    for (p, panel) in packed.chunks_exact(groups * GROUP_BYTES).enumerate() {
        for (g, group) in panel.chunks_exact(GROUP_BYTES).enumerate() {
            for (r, lane) in group.chunks_exact(K_GROUP).enumerate() {
                for (j, &w) in lane.iter().enumerate() {
                    let pad = p * PANEL_ROWS + r >= out || g * K_GROUP + j >= inp;
                    if pad && w != 0 {
                        return Err(invalid(part, index, Problem::Padding));
                    }
                }
            }
        }
    }
    Ok(())
}

/// Checks one dense layer; `inp` is the width the previous stage produces, `out` the width the
/// next stage needs (if fixed). Returns the output width.
fn check_dense(
    part: Part,
    index: usize,
    d: &ArchivedDense<'_>,
    inp: usize,
    out: Option<usize>,
    limits: &Limits,
) -> Result<usize, LoadError> {
    let v = dense(d, false);
    if v.in_dim != inp {
        return Err(invalid(part, index, Problem::InDim { expected: u32s(inp), found: u32s(v.in_dim) }));
    }
    if let Some(o) = out
        && v.out_dim != o
    {
        return Err(invalid(part, index, Problem::OutDim { expected: u32s(o), found: u32s(v.out_dim) }));
    }
    check_width(part, index, v.in_dim, limits)?;
    check_width(part, index, v.out_dim, limits)?;
    let o = v.out_dim;
    check_len(part, index, Tensor::Weights, v.weights.len(), weights_len(o, v.in_dim))?;
    check_len(part, index, Tensor::Bias, v.bias.len(), o)?;
    check_len(part, index, Tensor::WeightSums, v.weight_sums.len(), o)?;
    check_len(part, index, Tensor::Multiplier, v.multiplier.len(), o)?;
    check_len(part, index, Tensor::Shift, v.shift.len(), o)?;
    check_requant(part, index, v.multiplier, v.shift)?;
    check_packed(part, index, v.weights, o, v.in_dim)?;
    // Everything the kernel's own check covers is checked above except the row sums.
    if !v.is_consistent() {
        return Err(invalid(part, index, Problem::WeightSums));
    }
    Ok(o)
}

fn check_mlp(
    part: Part,
    layers: &[ArchivedDense<'_>],
    mut width: usize,
    out: Option<usize>,
    tmp_width: &mut usize,
    limits: &Limits,
) -> Result<usize, LoadError> {
    if layers.is_empty() {
        return Err(invalid(part, 0, Problem::Empty));
    }
    let last = layers.len() - 1;
    for (i, d) in layers.iter().enumerate() {
        width = check_dense(part, i, d, width, if i == last { out } else { None }, limits)?;
        *tmp_width = (*tmp_width).max(width);
    }
    Ok(width)
}

fn check_lstm(
    part: Part,
    index: usize,
    l: &ArchivedLstm<'_>,
    inp: usize,
    limits: &Limits,
) -> Result<usize, LoadError> {
    let v = lstm(l);
    if v.input_dim != inp {
        return Err(invalid(part, index, Problem::InDim { expected: u32s(inp), found: u32s(v.input_dim) }));
    }
    check_width(part, index, v.hidden, limits)?;
    check_dense(part, index, &l.gates, inp + v.hidden, Some(4 * v.hidden), limits)?;
    Ok(v.hidden)
}

fn check_inputs(part: Part, q: &[ArchivedInputQuant], n: usize, symmetric: bool) -> Result<(), LoadError> {
    check_len(part, 0, Tensor::Entries, q.len(), n)?;
    for (i, f) in q.iter().enumerate() {
        let (c, s, lo, hi) =
            (f.centre.to_native(), f.inv_scale.to_native(), f.lo.to_native(), f.hi.to_native());
        if !(c.is_finite() && s.is_finite() && s > 0.0 && lo.is_finite() && hi.is_finite()) {
            return Err(invalid(part, i, Problem::NotFinite { index: u32s(i) }));
        }
        if lo > hi || (symmetric && c != 0.0) {
            return Err(invalid(part, i, Problem::Range { index: u32s(i) }));
        }
    }
    Ok(())
}

fn check_range(part: Part, value: usize, min: usize, max: usize) -> Result<(), LoadError> {
    if value < min {
        return Err(invalid(part, 0, Problem::TooSmall { value: u32s(value), min: u32s(min) }));
    }
    if value > max {
        return Err(invalid(part, 0, Problem::TooLarge { value: u32s(value), max: u32s(max) }));
    }
    Ok(())
}

/// The tree head over views of `cells` int8 cells: its slices' lengths for its count and depth,
/// every split's cells inside the view, every leaf and the bias within [`MAX_TREE_VALUE`].
/// Returns `(count, depth)`; a head of no trees must have empty slices.
fn check_trees(t: &ArchivedFailureTrees<'_>, cells: usize) -> Result<(usize, usize), LoadError> {
    let part = Part::FailureTrees;
    let count = t.count.to_native() as usize;
    check_range(part, count, 0, MAX_TREES as usize)?;
    let depth = if count == 0 { 0 } else { t.depth.to_native() as usize };
    if count > 0 {
        check_range(part, depth, 1, MAX_TREE_DEPTH as usize)?;
    }
    let splits = if count == 0 { 0 } else { (1usize << depth) - 1 };
    check_len(part, 0, Tensor::Cells, t.cells.len(), count * splits * 2)?;
    check_len(part, 0, Tensor::Thresholds, t.thresholds.len(), count * splits)?;
    check_len(part, 0, Tensor::Leaves, t.leaves.len(), count * (splits + 1))?;
    let max = u32s(cells.saturating_sub(1));
    for (i, pair) in native_u32(&t.cells).chunks_exact(2).enumerate() {
        let Some(&a) = pair.first() else { continue };
        let b = pair.get(1).copied().unwrap_or(NO_CELL);
        let bad = if a as usize >= cells {
            Some(a)
        } else {
            Some(b).filter(|&b| b != NO_CELL && b as usize >= cells)
        };
        if let Some(value) = bad {
            return Err(invalid(part, i, Problem::TooLarge { value, max }));
        }
    }
    let bias = t.bias.to_native();
    let too_large = |v: i32| v.unsigned_abs() > MAX_TREE_VALUE as u32;
    if let Some((i, v)) = native_i32(&t.leaves).iter().enumerate().find(|&(_, &v)| too_large(v)) {
        return Err(invalid(
            part,
            i,
            Problem::TooLarge { value: v.unsigned_abs(), max: MAX_TREE_VALUE as u32 },
        ));
    }
    if too_large(bias) {
        return Err(invalid(
            part,
            0,
            Problem::TooLarge { value: bias.unsigned_abs(), max: MAX_TREE_VALUE as u32 },
        ));
    }
    Ok((count, depth))
}

/// Every semantic check, in the order of the payload; the [`Shape`] on success.
pub(super) fn validate(header: &Header, m: &ArchivedModel<'_>, limits: &Limits) -> Result<Shape, LoadError> {
    let d = &header.dims;
    let cfg = &header.config;
    let (obs, action, latent) = (d.obs as usize, d.action as usize, d.latent as usize);
    let (history, z, modes) = (d.history as usize, d.z as usize, d.prior_modes as usize);
    let (pmodes, window) = (d.policy_modes as usize, d.classifier_window as usize);
    for (i, w) in [obs, action, latent, history, z, modes, pmodes, window].into_iter().enumerate() {
        check_width(Part::Dims, i, w, limits)?;
    }
    // Draw counts per (tick, future, step, purpose) are bounded by the PRNG layout.
    check_range(Part::Dims, z, 1, MAX_DRAWS as usize)?;
    let futures = cfg.futures as usize;
    let horizon = cfg.horizon as usize;
    check_range(Part::Futures, futures, 1, limits.max_futures as usize)?;
    // The PRNG counter packs the step in 24 bits; the limits are far below.
    check_range(Part::Horizon, horizon, 1, limits.max_horizon as usize)?;
    // Work units of a tick, N (l + 2), are counted in u32.
    if futures.saturating_mul(horizon.saturating_add(2)) > u32::MAX as usize {
        return Err(invalid(Part::Horizon, 0, Problem::TooLarge { value: u32s(horizon), max: u32::MAX }));
    }
    let lookahead = cfg.classifier_lookahead as usize;
    check_range(Part::Lookahead, lookahead, 1, horizon.min(window))?;
    let bank = header.bank_size as usize;
    check_range(Part::Bank, bank, 1, limits.max_bank as usize)?;
    check_range(Part::KnnK, cfg.knn_k as usize, 1, KNN_MAX_K.min(bank))?;
    check_range(Part::Smoothing, cfg.ood_smoothing as usize, 1, SMOOTHING_CAPACITY)?;
    check_range(Part::Gate, cfg.gate_window as usize, 1, GATE_CAPACITY)?;
    check_range(Part::Gate, cfg.gate_count as usize, 1, cfg.gate_window as usize)?;
    if !(cfg.ood_threshold.is_finite() && cfg.failure_threshold.is_finite()) {
        return Err(invalid(Part::Thresholds, 0, Problem::NotFinite { index: 0 }));
    }

    // Inputs.
    let key_sum = m.obs_keys.iter().fold(0usize, |s, k| s.saturating_add(k.width.to_native() as usize));
    if m.obs_keys.is_empty() || m.obs_keys.iter().any(|k| k.width.to_native() == 0) {
        return Err(invalid(Part::ObsKeys, 0, Problem::Empty));
    }
    if key_sum != obs {
        return Err(invalid(Part::ObsKeys, 0, Problem::OutDim { expected: u32s(obs), found: u32s(key_sum) }));
    }
    check_inputs(Part::Observation, &m.observation, obs, false)?;
    check_inputs(Part::Action, &m.action, action, true)?;
    let ls = m.latent_scale.to_native();
    if !(ls.is_finite() && ls > 0.0) {
        return Err(invalid(Part::LatentScale, 0, Problem::NotFinite { index: 0 }));
    }

    let mut tmp = latent.max(CLASSES);
    // Encoder.
    check_mlp(Part::Encoder, &m.encoder.layers, obs, Some(latent), &mut tmp, limits)?;

    // Dynamics.
    let dy = &m.dynamics;
    let cond = history.checked_add(1).and_then(|h| h.checked_mul(latent)).unwrap_or(usize::MAX);
    let dec_in = cond.saturating_add(z);
    check_width(Part::Dims, 0, dec_in, limits)?;
    check_dense(Part::ActionEmbed, 0, &dy.action_embed, action, Some(latent), limits)?;
    let prior_out = if dy.prior.is_empty() {
        cond
    } else {
        check_mlp(Part::Prior, &dy.prior, cond, None, &mut tmp, limits)?
    };
    let head_out = modes.saturating_add(modes.saturating_mul(z).saturating_mul(2));
    check_dense(Part::PriorHead, 0, &dy.prior_head, prior_out, Some(head_out), limits)?;
    tmp = tmp.max(head_out);
    check_len(Part::PriorModeTable, 0, Tensor::Table, dy.prior_mode_table.len(), MODE_TABLE_LEN)?;
    check_requant(Part::PriorZ, 0, &[dy.z_multiplier.to_native()], &[dy.z_shift])?;
    let dec_hidden = check_dense(Part::DecoderIn, 0, &dy.decoder_in, dec_in, None, limits)?;
    tmp = tmp.max(dec_hidden);
    for (i, b) in dy.decoder_blocks.iter().enumerate() {
        let mid = check_dense(Part::DecoderBlockFirst, i, &b.first, dec_hidden, None, limits)?;
        tmp = tmp.max(mid);
        check_dense(Part::DecoderBlockSecond, i, &b.second, mid, Some(dec_hidden), limits)?;
        let n = layer_norm(&b.norm);
        if n.dim != dec_hidden {
            return Err(invalid(
                Part::DecoderBlockNorm,
                i,
                Problem::InDim { expected: u32s(dec_hidden), found: u32s(n.dim) },
            ));
        }
        check_len(Part::DecoderBlockNorm, i, Tensor::Multiplier, n.multiplier.len(), n.dim)?;
        check_len(Part::DecoderBlockNorm, i, Tensor::Shift, n.shift.len(), n.dim)?;
        check_len(Part::DecoderBlockNorm, i, Tensor::Bias, n.bias.len(), n.dim)?;
        // LayerNorm multipliers may be negative or 0 (the sign and zero of gamma): only shifts.
        if let Some(c) = n.shift.iter().position(|s| !(SHIFT_MIN..=SHIFT_MAX).contains(s)) {
            return Err(invalid(Part::DecoderBlockNorm, i, Problem::Shift { channel: u32s(c) }));
        }
        if !n.is_consistent() {
            return Err(invalid(Part::DecoderBlockNorm, i, Problem::Empty));
        }
    }
    check_dense(Part::DecoderOut, 0, &dy.decoder_out, dec_hidden, Some(latent), limits)?;

    // Policy.
    let p = &m.policy;
    if p.lstm.is_empty() {
        return Err(invalid(Part::PolicyLstm, 0, Problem::Empty));
    }
    let mut width = latent;
    let mut policy_hidden_sum = 0usize;
    let mut lstm_scr = 0usize;
    for (i, l) in p.lstm.iter().enumerate() {
        let h = check_lstm(Part::PolicyLstm, i, l, width, limits)?;
        lstm_scr = lstm_scr.max(lstm_scratch_len(futures, width, h));
        policy_hidden_sum = policy_hidden_sum.saturating_add(h);
        width = h;
    }
    let ph_out = pmodes.saturating_mul(action).saturating_add(pmodes);
    check_dense(Part::PolicyHead, 0, &p.head, width, Some(ph_out), limits)?;
    tmp = tmp.max(ph_out);
    check_len(Part::PolicyModeTable, 0, Tensor::Table, p.mode_table.len(), MODE_TABLE_LEN)?;
    check_requant(Part::PolicyAction, 0, &[p.q11_multiplier.to_native()], &[p.q11_shift])?;
    check_len(Part::PolicyAction, 0, Tensor::Multiplier, p.action_multiplier.len(), action)?;
    check_len(Part::PolicyAction, 0, Tensor::Shift, p.action_shift.len(), action)?;
    check_requant(Part::PolicyAction, 0, native_i32(&p.action_multiplier), &p.action_shift)?;

    // Classifier.
    let c = &m.classifier;
    if c.forward.is_empty() {
        return Err(invalid(Part::ClassifierForward, 0, Problem::Empty));
    }
    if c.forward.len() != c.backward.len() {
        return Err(invalid(Part::ClassifierBackward, 0, Problem::Mismatch));
    }
    let mut width = latent + action;
    let mut cls_hidden_max = 0usize;
    for (i, (f, b)) in c.forward.iter().zip(c.backward.iter()).enumerate() {
        let hf = check_lstm(Part::ClassifierForward, i, f, width, limits)?;
        let hb = check_lstm(Part::ClassifierBackward, i, b, width, limits)?;
        if hf != hb {
            return Err(invalid(Part::ClassifierBackward, i, Problem::Mismatch));
        }
        lstm_scr = lstm_scr.max(lstm_scratch_len(futures, width, hf));
        cls_hidden_max = cls_hidden_max.max(hf);
        width = 2 * hf;
    }
    let feature = width;
    check_mlp(Part::ClassifierHead, &c.head, feature, Some(CLASSES), &mut tmp, limits)?;

    // Bank.
    let b = knn_bank(&m.bank);
    if b.count != bank {
        return Err(invalid(
            Part::Bank,
            0,
            Problem::Len { tensor: Tensor::Entries, expected: u32s(bank), found: u32s(b.count) },
        ));
    }
    if b.dim != latent {
        return Err(invalid(Part::Bank, 0, Problem::InDim { expected: u32s(latent), found: u32s(b.dim) }));
    }
    check_len(Part::Bank, 0, Tensor::Weights, b.vectors.len(), weights_len(bank, latent))?;
    check_len(Part::Bank, 0, Tensor::WeightSums, b.sums.len(), bank)?;
    check_len(Part::Bank, 0, Tensor::InvNorm, b.inv_norm.len(), bank)?;
    check_packed(Part::Bank, 0, b.vectors, bank, latent)?;
    // The stored form's inverse norms are below 2^31 / 127 (every stored row has an entry of
    // +-127); the SIMD kNN multiplies them as signed 32-bit values.
    if let Some(i) = b.inv_norm.iter().position(|&v| v > i32::MAX as u32) {
        return Err(invalid(
            Part::Bank,
            0,
            Problem::TooLarge { value: b.inv_norm.get(i).copied().unwrap_or(0), max: i32::MAX as u32 },
        ));
    }
    if !b.is_consistent() {
        return Err(invalid(Part::Bank, 0, Problem::WeightSums));
    }
    let view_history = m.failure_trees.history.to_native();
    check_range(Part::FailureTrees, view_history as usize, 0, MAX_VIEW_HISTORY as usize)?;
    let history_capacity = history.max(window - lookahead).max(view_history as usize);
    let tree_view = history_capacity + lookahead;
    let view_cells =
        tree_view.saturating_mul(latent + action).saturating_add(history_capacity.saturating_mul(obs));
    let (trees, tree_depth) = check_trees(&m.failure_trees, view_cells)?;

    let shape = Shape {
        obs,
        action,
        latent,
        history,
        z,
        prior_modes: modes,
        policy_modes: pmodes,
        window,
        lookahead,
        futures,
        horizon,
        knn_k: cfg.knn_k as usize,
        smoothing: cfg.ood_smoothing as usize,
        gate_count: cfg.gate_count as usize,
        gate_window: cfg.gate_window as usize,
        bank,
        cond,
        dec_in,
        dec_hidden,
        tmp_width: tmp,
        policy_hidden_sum,
        cls_hidden_max,
        cls_layers: c.forward.len(),
        feature,
        lstm_scratch: lstm_scr,
        history_capacity,
        tree_view,
        view_cells,
        trees,
        tree_depth,
    };
    match ScratchLayout::new(&shape).map(|l| l.total) {
        Some(total) if total <= limits.max_scratch_bytes => Ok(shape),
        Some(total) => Err(invalid(
            Part::Scratch,
            0,
            Problem::TooLarge { value: u32s(total), max: u32s(limits.max_scratch_bytes) },
        )),
        None => Err(invalid(
            Part::Scratch,
            0,
            Problem::TooLarge { value: u32::MAX, max: u32s(limits.max_scratch_bytes) },
        )),
    }
}
