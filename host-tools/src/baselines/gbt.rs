//! Gradient-boosted decision trees for one binary question (histogram splits, leaf-wise growth,
//! logistic loss with per-sample weights), as scikit-learn's `HistGradientBoostingClassifier`
//! and LightGBM grow them.
//!
//! Hand-written: the pure-Rust boosters on crates.io either pull in a thread pool and their own
//! data layer for a few thousand rows (perpetual) or are unmaintained (gbdt), and this one must be
//! deterministic to the bit (no sampling, no threads, ties broken by feature then bin) so that the
//! comparison table reruns to the same digits. Its trees are plain `x <= threshold` splits on the
//! training values, so they can later be frozen into integer thresholds.
//!
//! Each feature is cut into at most [`GbtParams::max_bins`] bins at quantiles of its training
//! values (bin `b` holds the values in `(edge[b - 1], edge[b]]`). Each tree grows leaf-wise:
//! the leaf whose best split gains most is split next, until [`GbtParams::max_leaves`] leaves or
//! no split gains; a child's histogram is the smaller child's, counted, or its parent's minus
//! that. Boosting stops early when the weighted log loss on the validation rows has not
//! improved for [`GbtParams::patience`] rounds, and the best round's trees are kept.

/// Training settings.
#[derive(Clone, Debug, PartialEq)]
pub struct GbtParams {
    pub rounds: usize,
    pub learning_rate: f64,
    pub max_leaves: usize,
    pub min_samples_leaf: usize,
    /// L2 penalty on leaf values (added to the hessian sums).
    pub l2: f64,
    /// At most 256 (bins are stored as `u8`).
    pub max_bins: usize,
    /// Rounds without a lower validation loss before stopping.
    pub patience: usize,
    /// Levels of splits a tree may have (None: only `max_leaves` bounds it), so that its trees
    /// fit the core's fixed-depth tree head.
    pub max_depth: Option<usize>,
}

impl Default for GbtParams {
    /// scikit-learn's `HistGradientBoostingClassifier` defaults, with 300 rounds at rate 0.05.
    fn default() -> Self {
        Self {
            rounds: 300,
            learning_rate: 0.05,
            max_leaves: 31,
            min_samples_leaf: 20,
            l2: 0.0,
            max_bins: 255,
            patience: 10,
            max_depth: None,
        }
    }
}

/// Rows of features with a 0/1 label and a weight each.
#[derive(Clone, Debug, Default)]
pub struct Rows {
    pub width: usize,
    /// `n x width`, row-major.
    pub x: Vec<f32>,
    pub y: Vec<bool>,
    pub w: Vec<f64>,
}

impl Rows {
    pub fn len(&self) -> usize {
        self.y.len()
    }

    pub fn is_empty(&self) -> bool {
        self.y.is_empty()
    }

    fn row(&self, i: usize) -> &[f32] {
        &self.x[i * self.width..(i + 1) * self.width]
    }
}

/// A node: a split (`x[feature] <= threshold` goes to `left`) or a leaf (`feature == LEAF`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Node {
    pub feature: u32,
    pub threshold: f32,
    pub left: u32,
    pub right: u32,
    /// The leaf's contribution to the logit (learning rate included).
    pub value: f32,
}

/// `Node::feature` of a leaf.
pub const LEAF: u32 = u32::MAX;

/// The trained ensemble: the logit is `base + sum of each tree's leaf value`.
#[derive(Clone, Debug, PartialEq)]
pub struct Gbt {
    pub base: f32,
    pub trees: Vec<Vec<Node>>,
    pub width: usize,
    /// Validation log loss after each round (empty without validation rows).
    pub val_loss: Vec<f64>,
}

impl Gbt {
    /// The logit of one row of `width` features.
    pub fn logit(&self, x: &[f32]) -> f32 {
        self.base + self.trees.iter().map(|t| tree_value(t, x)).sum::<f32>()
    }
}

/// The leaf value `tree` gives the row `x`.
fn tree_value(tree: &[Node], x: &[f32]) -> f32 {
    let mut i = 0usize;
    loop {
        let n = tree[i];
        if n.feature == LEAF {
            return n.value;
        }
        i = if x[n.feature as usize] <= n.threshold { n.left } else { n.right } as usize;
    }
}

/// Per feature, the sorted upper edges of its bins.
fn bin_edges(rows: &Rows, max_bins: usize) -> Vec<Vec<f32>> {
    let n = rows.len();
    (0..rows.width)
        .map(|f| {
            let mut v: Vec<f32> = (0..n).map(|i| rows.x[i * rows.width + f]).collect();
            v.sort_by(f32::total_cmp);
            v.dedup();
            if v.len() <= max_bins {
                return v;
            }
            let mut edges: Vec<f32> = (1..max_bins).map(|k| v[k * v.len() / max_bins - 1]).collect();
            edges.dedup();
            edges.push(*v.last().expect("non-empty"));
            edges
        })
        .collect()
}

/// The bin of `x` among `edges`: how many edges lie below it.
fn bin_of(edges: &[f32], x: f32) -> u8 {
    let b = edges.partition_point(|&e| e < x).min(edges.len().saturating_sub(1));
    b as u8
}

/// Gradient, hessian and count per bin of one feature.
#[derive(Clone, Copy, Default)]
struct Cell {
    g: f64,
    h: f64,
    n: usize,
}

struct Leaf {
    rows: Vec<u32>,
    hist: Vec<Vec<Cell>>,
    g: f64,
    h: f64,
    /// Best split: gain, feature, bin.
    split: Option<(f64, usize, usize)>,
    node: usize,
    /// Levels of splits above it.
    depth: usize,
}

struct Grower<'a> {
    bins: &'a [Vec<u8>],
    edges: &'a [Vec<f32>],
    grad: &'a [f64],
    hess: &'a [f64],
    p: &'a GbtParams,
}

impl Grower<'_> {
    fn hist(&self, rows: &[u32]) -> Vec<Vec<Cell>> {
        self.bins
            .iter()
            .zip(self.edges)
            .map(|(col, e)| {
                let mut h = vec![Cell::default(); e.len()];
                for &r in rows {
                    let c = &mut h[col[r as usize] as usize];
                    c.g += self.grad[r as usize];
                    c.h += self.hess[r as usize];
                    c.n += 1;
                }
                h
            })
            .collect()
    }

    fn score(&self, g: f64, h: f64) -> f64 {
        g * g / (h + self.p.l2 + 1e-12)
    }

    fn best_split(&self, hist: &[Vec<Cell>], g: f64, h: f64, n: usize) -> Option<(f64, usize, usize)> {
        let parent = self.score(g, h);
        let min = self.p.min_samples_leaf.max(1);
        let mut best: Option<(f64, usize, usize)> = None;
        for (f, cells) in hist.iter().enumerate() {
            let (mut gl, mut hl, mut nl) = (0.0, 0.0, 0usize);
            for (b, c) in cells.iter().enumerate().take(cells.len().saturating_sub(1)) {
                gl += c.g;
                hl += c.h;
                nl += c.n;
                if nl < min {
                    continue;
                }
                if n - nl < min {
                    break;
                }
                let gain = self.score(gl, hl) + self.score(g - gl, h - hl) - parent;
                if gain > 1e-12 && best.is_none_or(|(bg, _, _)| gain > bg) {
                    best = Some((gain, f, b));
                }
            }
        }
        best
    }

    fn leaf(&self, rows: Vec<u32>, hist: Vec<Vec<Cell>>, node: usize, depth: usize) -> Leaf {
        let (g, h) =
            rows.iter().fold((0.0, 0.0), |(g, h), &r| (g + self.grad[r as usize], h + self.hess[r as usize]));
        let split = if self.p.max_depth.is_some_and(|d| depth >= d) {
            None
        } else {
            self.best_split(&hist, g, h, rows.len())
        };
        Leaf { rows, hist, g, h, split, node, depth }
    }

    fn value(&self, g: f64, h: f64) -> f32 {
        (-g / (h + self.p.l2 + 1e-12) * self.p.learning_rate) as f32
    }

    /// One tree on every row.
    fn tree(&self, n: usize) -> Vec<Node> {
        let all: Vec<u32> = (0..n as u32).collect();
        let hist = self.hist(&all);
        let mut nodes = vec![Node { feature: LEAF, threshold: 0.0, left: 0, right: 0, value: 0.0 }];
        let mut leaves = vec![self.leaf(all, hist, 0, 0)];
        while leaves.len() < self.p.max_leaves.max(2) {
            let Some(k) = (0..leaves.len()).filter(|&k| leaves[k].split.is_some()).max_by(|&a, &b| {
                let (ga, gb) = (leaves[a].split.expect("filtered").0, leaves[b].split.expect("filtered").0);
                ga.total_cmp(&gb).then(b.cmp(&a))
            }) else {
                break;
            };
            let parent = leaves.swap_remove(k);
            let (_, f, b) = parent.split.expect("filtered");
            let (left, right): (Vec<u32>, Vec<u32>) =
                parent.rows.iter().partition(|&&r| self.bins[f][r as usize] as usize <= b);
            let (small, large_is_left) =
                if left.len() <= right.len() { (&left, false) } else { (&right, true) };
            let small_hist = self.hist(small);
            let large_hist: Vec<Vec<Cell>> = parent
                .hist
                .iter()
                .zip(&small_hist)
                .map(|(p, s)| {
                    p.iter().zip(s).map(|(p, s)| Cell { g: p.g - s.g, h: p.h - s.h, n: p.n - s.n }).collect()
                })
                .collect();
            let (lh, rh) = if large_is_left { (large_hist, small_hist) } else { (small_hist, large_hist) };
            let (li, ri) = (nodes.len(), nodes.len() + 1);
            nodes[parent.node] = Node {
                feature: f as u32,
                threshold: self.edges[f][b],
                left: li as u32,
                right: ri as u32,
                value: 0.0,
            };
            nodes.push(Node { feature: LEAF, threshold: 0.0, left: 0, right: 0, value: 0.0 });
            nodes.push(Node { feature: LEAF, threshold: 0.0, left: 0, right: 0, value: 0.0 });
            leaves.push(self.leaf(left, lh, li, parent.depth + 1));
            leaves.push(self.leaf(right, rh, ri, parent.depth + 1));
        }
        for l in &leaves {
            nodes[l.node].value = self.value(l.g, l.h);
        }
        nodes
    }
}

fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

/// Weighted mean log loss of `logits` against `rows`' labels.
fn log_loss(rows: &Rows, logits: &[f64]) -> f64 {
    let (mut s, mut w) = (0.0, 0.0);
    for (i, &z) in logits.iter().enumerate() {
        let p = sigmoid(z).clamp(1e-12, 1.0 - 1e-12);
        s -= rows.w[i] * if rows.y[i] { p.ln() } else { (1.0 - p).ln() };
        w += rows.w[i];
    }
    s / w.max(1e-12)
}

/// Fits the ensemble on `train`, stopping early on `val` (when it has rows).
pub fn fit(train: &Rows, val: &Rows, p: &GbtParams) -> Gbt {
    let n = train.len();
    let edges = bin_edges(train, p.max_bins.clamp(2, 256));
    let bins: Vec<Vec<u8>> = (0..train.width)
        .map(|f| (0..n).map(|i| bin_of(&edges[f], train.x[i * train.width + f])).collect())
        .collect();
    let (pos, neg) = (0..n)
        .fold((0.0, 0.0), |(a, b), i| if train.y[i] { (a + train.w[i], b) } else { (a, b + train.w[i]) });
    let base = if pos > 0.0 && neg > 0.0 { (pos / neg).ln() } else { 0.0 };
    let mut f = vec![base; n];
    let mut fv = vec![base; val.len()];
    let mut model = Gbt { base: base as f32, trees: Vec::new(), width: train.width, val_loss: Vec::new() };
    let mut best = (f64::INFINITY, 0usize);
    let (mut grad, mut hess) = (vec![0.0; n], vec![0.0; n]);
    for round in 0..p.rounds {
        for i in 0..n {
            let q = sigmoid(f[i]);
            grad[i] = train.w[i] * (q - f64::from(u8::from(train.y[i])));
            hess[i] = (train.w[i] * q * (1.0 - q)).max(1e-16);
        }
        let tree = Grower { bins: &bins, edges: &edges, grad: &grad, hess: &hess, p }.tree(n);
        for (i, fi) in f.iter_mut().enumerate() {
            *fi += f64::from(tree_value(&tree, train.row(i)));
        }
        for (i, fi) in fv.iter_mut().enumerate() {
            *fi += f64::from(tree_value(&tree, val.row(i)));
        }
        model.trees.push(tree);
        if val.is_empty() {
            continue;
        }
        let loss = log_loss(val, &fv);
        model.val_loss.push(loss);
        if loss < best.0 {
            best = (loss, round + 1);
        } else if round + 1 - best.1 >= p.patience {
            break;
        }
    }
    if !val.is_empty() {
        model.trees.truncate(best.1);
    }
    model
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows where the label is `x0 > 0.3 and x1 < 0.5` (and x2 is noise), from a fixed sequence.
    fn rows(n: usize, offset: usize) -> Rows {
        let mut r = Rows { width: 3, ..Default::default() };
        for i in 0..n {
            let u = |k: usize| (((i + offset) * 7919 + k * 104_729) % 1000) as f32 / 1000.0;
            let (a, b, c) = (u(1), u(2), u(3));
            r.x.extend([a, b, c]);
            r.y.push(a > 0.3 && b < 0.5);
            r.w.push(1.0);
        }
        r
    }

    #[test]
    fn the_trees_learn_a_two_feature_rule_and_rerun_to_the_bit() {
        let (train, val) = (rows(2000, 0), rows(500, 5000));
        let p = GbtParams { rounds: 60, learning_rate: 0.3, ..Default::default() };
        let m = fit(&train, &val, &p);
        let errors = (0..val.len()).filter(|&i| (m.logit(val.row(i)) > 0.0) != val.y[i]).count();
        assert!(errors * 50 < val.len(), "{errors} of {} validation rows wrong", val.len());
        assert!(!m.trees.is_empty() && m.trees.len() <= 60);
        // The noise feature is never worth a split at the top of a tree.
        assert!(m.trees.iter().all(|t| t[0].feature != 2));
        assert_eq!(m, fit(&train, &val, &p), "same data, same trees");
        // A row's logit is its base plus one leaf per tree.
        let leaves: usize = m.trees.iter().map(|t| t.iter().filter(|n| n.feature == LEAF).count()).sum();
        assert!(leaves >= m.trees.len());
    }

    #[test]
    fn no_tree_grows_past_its_depth() {
        fn depth(t: &[Node], i: usize) -> usize {
            if t[i].feature == LEAF {
                0
            } else {
                1 + depth(t, t[i].left as usize).max(depth(t, t[i].right as usize))
            }
        }
        let (train, val) = (rows(2000, 0), rows(500, 5000));
        let free = fit(&train, &val, &GbtParams { rounds: 20, ..Default::default() });
        assert!(free.trees.iter().any(|t| depth(t, 0) > 3), "unbounded, some tree is deeper than 3");
        let p = GbtParams { rounds: 20, max_depth: Some(3), ..Default::default() };
        let m = fit(&train, &val, &p);
        assert!(m.trees.iter().all(|t| depth(t, 0) <= 3));
        assert!(m.trees.iter().any(|t| depth(t, 0) == 3));
    }

    #[test]
    fn early_stopping_keeps_the_best_round() {
        let (train, val) = (rows(400, 0), rows(300, 9000));
        let m = fit(
            &train,
            &val,
            &GbtParams { rounds: 200, learning_rate: 0.5, patience: 5, ..Default::default() },
        );
        let best =
            m.val_loss.iter().copied().enumerate().min_by(|a, b| a.1.total_cmp(&b.1)).expect("rounds").0;
        assert_eq!(m.trees.len(), best + 1);
        assert!(m.val_loss.len() < 200, "stopped early");
    }

    #[test]
    fn bins_split_at_training_values() {
        let mut r = Rows { width: 1, ..Default::default() };
        for i in 0..1000 {
            r.x.push(i as f32);
            r.y.push(false);
            r.w.push(1.0);
        }
        let e = bin_edges(&r, 10);
        assert_eq!(e[0].len(), 10);
        assert_eq!(*e[0].last().unwrap(), 999.0);
        assert_eq!(bin_of(&e[0], -5.0), 0);
        assert_eq!(bin_of(&e[0], e[0][3]), 3, "an edge belongs to its own bin");
        assert_eq!(bin_of(&e[0], 1e9), 9, "beyond the last edge: the last bin");
    }
}
