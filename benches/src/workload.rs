//! The int8 work of one monitor tick, derived from the model sizes and the rollout budget.
//!
//! One table (kernel, shape, calls per tick) drives the per-kernel benchmarks (same shapes as in
//! the tick) and the per-tick MAC total, so the two cannot disagree. The counts are *nominal*:
//! the networks of `docs/DESIGN.md`'s tick evaluated for every future, nothing shared between
//! futures (a monitor that shares work, e.g. the classifier's real prefix, does fewer MACs and
//! shows a higher effective GMAC/s).

use foresight_core::config::MonitorConfig;
use foresight_export::ModelDims;

/// One kind of kernel call in a tick.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KernelCall {
    /// Which network and layer, e.g. `decoder.block1.l1`.
    pub site: String,
    /// The operator.
    pub op: Op,
    /// Rows processed per call (futures batched together).
    pub batch: usize,
    /// Calls per tick.
    pub calls: usize,
}

/// The operators whose cost the tick is made of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    /// `Kernels::dense_s8`: `out x in` weights; `relu` selects the clamp.
    Dense { in_dim: usize, out_dim: usize, relu: bool },
    /// The cell half of `Kernels::lstm_step_s8` (`Kernels::lstm_cells_s8` per row: table
    /// sigmoids/tanh, c and h updates); its gate half is a `Dense { in + H -> 4H }` listed
    /// separately.
    LstmCell { hidden: usize },
    /// `add_s8_to_s16`, the residual sum before a LayerNorm (no MACs).
    ResidualAdd { dim: usize },
    /// `layer_norm_s16` over `dim` (no MACs counted: a few integer ops per element).
    LayerNorm { dim: usize },
    /// `Kernels::knn_distance_s8`: every query against a `bank x dim` bank, `k` nearest kept.
    Knn { bank: usize, dim: usize, k: usize },
}

impl Op {
    /// int8 multiply-accumulates per row.
    pub fn macs_per_row(self) -> u64 {
        match self {
            Op::Dense { in_dim, out_dim, .. } => (in_dim * out_dim) as u64,
            Op::LstmCell { .. } | Op::ResidualAdd { .. } | Op::LayerNorm { .. } => 0,
            Op::Knn { bank, dim, .. } => (bank * dim) as u64,
        }
    }

    /// Directory-safe identifier, shared by the `kernels` bench and the summary.
    pub fn id(self) -> String {
        match self {
            Op::Dense { in_dim, out_dim, relu } => {
                format!("dense-{in_dim}x{out_dim}{}", if relu { "-relu" } else { "" })
            }
            Op::LstmCell { hidden } => format!("lstm-cell-{hidden}"),
            Op::ResidualAdd { dim } => format!("residual-add-{dim}"),
            Op::LayerNorm { dim } => format!("layernorm-{dim}"),
            Op::Knn { bank, dim, k } => format!("knn-{bank}x{dim}-k{k}"),
        }
    }

    /// Short kernel name for tables (`dense 704x256`).
    pub fn label(self) -> String {
        match self {
            Op::Dense { in_dim, out_dim, .. } => format!("dense {in_dim}->{out_dim}"),
            Op::LstmCell { hidden } => format!("lstm cell {hidden}"),
            Op::ResidualAdd { dim } => format!("residual add {dim}"),
            Op::LayerNorm { dim } => format!("layernorm {dim}"),
            Op::Knn { bank, dim, k } => format!("knn {bank}x{dim} k{k}"),
        }
    }
}

impl KernelCall {
    /// MACs of one call.
    pub fn macs_per_call(&self) -> u64 {
        self.op.macs_per_row() * self.batch as u64
    }

    /// The criterion benchmark group of this call's kernel at this batch.
    pub fn bench_id(&self) -> String {
        format!("{}-b{}", self.op.id(), self.batch)
    }

    /// MACs per tick.
    pub fn macs_per_tick(&self) -> u64 {
        self.macs_per_call() * self.calls as u64
    }
}

/// The kernel calls of one full (post-warm-up) tick, in tick order.
///
/// Follows DESIGN's tick: encode once; for each of `l` imagination steps over `N` futures the
/// action embedding, prior, decoder (input layer, residual blocks with LayerNorm, output layer) and,
/// for steps `1..l` (and `l` only when the classifier's look-ahead reaches it), the policy LSTM and
/// head; then the kNN over the bank and the classifier's bidirectional LSTM over its window and
/// its head, each batched over the futures.
pub fn tick_calls(dims: &ModelDims, cfg: &MonitorConfig, bank: usize) -> Vec<KernelCall> {
    let n = usize::from(cfg.futures);
    let l = usize::from(cfg.horizon);
    let lookahead = usize::from(cfg.classifier_lookahead);
    let (e, a, z, m) = (dims.latent_dim, dims.action_dim, dims.z_dim, dims.prior_modes);
    let cond = (dims.history + 1) * e;
    let policy_steps = if lookahead >= l { l } else { l - 1 };
    let mut calls = Vec::new();
    let mut push = |site: &str, op: Op, batch: usize, count: usize| {
        calls.push(KernelCall { site: site.to_string(), op, batch, calls: count });
    };

    let mut width = dims.obs_dim;
    for i in 0..dims.encoder_layers.max(1) {
        let last = i + 1 == dims.encoder_layers.max(1);
        let out = if last { e } else { dims.encoder_hidden };
        push(&format!("encoder.{i}"), Op::Dense { in_dim: width, out_dim: out, relu: !last }, 1, 1);
        width = out;
    }
    push("dynamics.action_embed", Op::Dense { in_dim: a, out_dim: e, relu: false }, n, l);
    push("dynamics.prior.0", Op::Dense { in_dim: cond, out_dim: dims.prior_hidden, relu: true }, n, l);
    push(
        "dynamics.prior_head",
        Op::Dense { in_dim: dims.prior_hidden, out_dim: m + 2 * m * z, relu: false },
        n,
        l,
    );
    let h = dims.decoder_hidden;
    push("dynamics.decoder_in", Op::Dense { in_dim: cond + z, out_dim: h, relu: true }, n, l);
    for b in 0..dims.decoder_blocks {
        push(&format!("dynamics.block{b}.l1"), Op::Dense { in_dim: h, out_dim: h, relu: true }, n, l);
        push(&format!("dynamics.block{b}.l2"), Op::Dense { in_dim: h, out_dim: h, relu: true }, n, l);
        push(&format!("dynamics.block{b}.add"), Op::ResidualAdd { dim: h }, n, l);
        push(&format!("dynamics.block{b}.norm"), Op::LayerNorm { dim: h }, n, l);
    }
    push("dynamics.decoder_out", Op::Dense { in_dim: h, out_dim: e, relu: false }, n, l);
    let hp = dims.policy_hidden;
    let mut width = e;
    for i in 0..dims.policy_layers.max(1) {
        let gates = Op::Dense { in_dim: width + hp, out_dim: 4 * hp, relu: false };
        push(&format!("policy.lstm{i}.gates"), gates, n, policy_steps);
        push(&format!("policy.lstm{i}.cell"), Op::LstmCell { hidden: hp }, n, policy_steps);
        width = hp;
    }
    let head_out = dims.policy_modes * (2 * a + 1);
    push(
        "policy.head",
        Op::Dense { in_dim: dims.policy_hidden, out_dim: head_out, relu: false },
        n,
        policy_steps,
    );
    push("ood.knn", Op::Knn { bank, dim: e, k: usize::from(cfg.knn_k) }, n, 1);
    let w = dims.classifier_window;
    let hc = dims.classifier_hidden;
    let mut width = e + a;
    for i in 0..dims.classifier_layers.max(1) {
        // Forward and backward directions: one step each per window position.
        let gates = Op::Dense { in_dim: width + hc, out_dim: 4 * hc, relu: false };
        push(&format!("classifier.lstm{i}.gates"), gates, n, 2 * w);
        push(&format!("classifier.lstm{i}.cell"), Op::LstmCell { hidden: hc }, n, 2 * w);
        width = 2 * hc;
    }
    push(
        "classifier.head.0",
        Op::Dense { in_dim: 2 * hc, out_dim: dims.classifier_head_hidden, relu: true },
        n,
        1,
    );
    push(
        "classifier.head.1",
        Op::Dense { in_dim: dims.classifier_head_hidden, out_dim: 3, relu: false },
        n,
        1,
    );
    calls
}

/// Nominal int8 MACs of one full tick.
pub fn tick_macs(calls: &[KernelCall]) -> u64 {
    calls.iter().map(KernelCall::macs_per_tick).sum()
}

/// The kernel calls one full tick of the core actually executes: [`tick_calls`] with the work the
/// monitor shares or never does taken out (DESIGN, "Decisions"). At imagination step 1 every
/// future has the same condition, so the action embedding, the prior MLP and its head run once
/// for one row; the classifier's first forward layer over the `W - C` real pairs runs once for
/// one row; the bundle's policy head keeps only the rows the monitor reads (`[means | logits]`,
/// the float head's scales are dropped at export). Counts are of the layers' real
/// `out x in` products (no padding).
pub fn executed_calls(dims: &ModelDims, cfg: &MonitorConfig, bank: usize) -> Vec<KernelCall> {
    let n = usize::from(cfg.futures);
    let l = usize::from(cfg.horizon);
    let w = dims.classifier_window;
    let real = w.saturating_sub(usize::from(cfg.classifier_lookahead));
    let mut out = Vec::new();
    for mut c in tick_calls(dims, cfg, bank) {
        let shared_step1 = c.site == "dynamics.action_embed" || c.site.starts_with("dynamics.prior");
        if c.site == "policy.head"
            && let Op::Dense { in_dim, relu, .. } = c.op
        {
            c.op = Op::Dense { in_dim, out_dim: dims.policy_modes * (dims.action_dim + 1), relu };
        }
        if shared_step1 && c.batch == n && l > 0 {
            out.push(KernelCall { batch: 1, calls: 1, ..c.clone() });
            c.calls = l - 1;
        } else if c.site.starts_with("classifier.lstm0.") && real > 0 {
            // Forward: `real` steps for one row, then `W - real` for every future; backward: `W`.
            out.push(KernelCall { batch: 1, calls: real, ..c.clone() });
            c.calls = 2 * w - real;
        }
        out.push(c);
    }
    out
}
