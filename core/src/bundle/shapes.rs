//! The sizes a validated bundle implies, computed once at load so the tick only reads them.

/// Sizes derived from a validated bundle (all `usize`, all products known not to overflow).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Shape {
    /// Observation width D.
    pub obs: usize,
    /// Action width A.
    pub action: usize,
    /// Latent width E.
    pub latent: usize,
    /// History H.
    pub history: usize,
    /// z width Z.
    pub z: usize,
    /// Prior modes M.
    pub prior_modes: usize,
    /// Policy modes Mp.
    pub policy_modes: usize,
    /// Classifier window W.
    pub window: usize,
    /// Classifier look-ahead C (`1 <= C <= min(l, W)`).
    pub lookahead: usize,
    /// Futures N.
    pub futures: usize,
    /// Horizon l.
    pub horizon: usize,
    /// kNN k.
    pub knn_k: usize,
    /// OOD smoothing window S.
    pub smoothing: usize,
    /// Gate: K failure ticks of the last P.
    pub gate_count: usize,
    pub gate_window: usize,
    /// Demo bank size.
    pub bank: usize,
    /// Condition width `(H + 1) E`.
    pub cond: usize,
    /// Decoder input width `(H + 1) E + Z`.
    pub dec_in: usize,
    /// Decoder hidden width.
    pub dec_hidden: usize,
    /// Widest intermediate vector of any MLP / head (the temporaries' row width).
    pub tmp_width: usize,
    /// Sum of the policy LSTM layers' hidden widths.
    pub policy_hidden_sum: usize,
    /// Widest classifier LSTM hidden width.
    pub cls_hidden_max: usize,
    /// Classifier LSTM layers per direction.
    pub cls_layers: usize,
    /// Classifier feature width `2 Hc` of the last layer.
    pub feature: usize,
    /// Largest `kernels::lstm_scratch_len(N, in, H)` of any LSTM layer.
    pub lstm_scratch: usize,
    /// Real history capacity `max(H, W - C, R)`, `R` the tree view's history
    /// (`format::FailureTrees::history`).
    pub history_capacity: usize,
    /// Pairs of the tree head's view: the `history_capacity` real pairs, then the `C` imagined
    /// ones of the classifier's window (`format::FailureTrees`).
    pub tree_view: usize,
    /// Cells of the tree view: `tree_view (E + A)` pair cells, then `history_capacity D`
    /// observation cells (`format::FailureTrees`).
    pub view_cells: usize,
    /// Trees of the tree head (0: the BiLSTM classifier votes).
    pub trees: usize,
    /// Depth of every tree (0 without a tree head).
    pub tree_depth: usize,
}
