//! The tree head: boosted trees over cells of the classifier's window, frozen into the core's
//! complete, fixed-depth form (`format::FailureTrees`).
//!
//! A trained tree may be any shape (leaf-wise growth); [`freeze_trees`] lays each one out in
//! heap order at one depth `D`, filling the levels below a shallow leaf with padding splits
//! (a cell against itself, threshold 0: always left) and that leaf's value in every leaf under
//! it, so every walk is `D` splits long. Leaf values and the base become Q16 integers; the
//! host's float sum of the same leaves differs from the core's by the rounding of each leaf
//! alone, since every split compares exact integers.

use foresight_core::format::{FailureTrees, MAX_TREE_DEPTH, MAX_TREE_VALUE, MAX_TREES};

use super::QuantizeError;

/// One node of a trained tree over window cells.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TreeNode {
    /// Goes to `right` iff `cell[a] - cell[b] > threshold` (`b` = `format::NO_CELL`: `cell[a]`).
    Split { a: u32, b: u32, threshold: i32, left: usize, right: usize },
    /// A leaf's contribution to the logit.
    Leaf(f32),
}

/// The frozen tree head, owned (`format::FailureTrees`' slices). Empty: no tree head.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct QTrees {
    /// Real pairs the core's history must hold for the view (`format::FailureTrees::history`);
    /// kept without trees too (the views a head is fitted on come from a bundle with it).
    pub history: u32,
    pub depth: u32,
    /// `[trees x (2^D - 1) x 2]`.
    pub cells: Vec<u32>,
    /// `[trees x (2^D - 1)]`.
    pub thresholds: Vec<i32>,
    /// `[trees x 2^D]`, Q16.
    pub leaves: Vec<i32>,
    /// Q16.
    pub bias: i32,
}

/// Q16 of a logit term (`round(v 2^16)`), if within the format's bound.
fn q16(v: f32) -> Result<i32, QuantizeError> {
    let q = (f64::from(v) * 65536.0).round();
    if q.is_finite() && q.abs() <= f64::from(MAX_TREE_VALUE) {
        Ok(q as i32)
    } else {
        Err(QuantizeError::TooLarge("a tree leaf or base logit"))
    }
}

impl QTrees {
    /// Trees in the head.
    pub fn count(&self) -> usize {
        self.leaves.len().checked_shr(self.depth).unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.leaves.is_empty()
    }

    /// The head as the bundle lays it out (`format::FailureTrees`, native slices).
    pub fn view(&self) -> FailureTrees<'_> {
        FailureTrees {
            count: self.count() as u32,
            history: self.history,
            depth: self.depth,
            cells: &self.cells,
            thresholds: &self.thresholds,
            leaves: &self.leaves,
            bias: self.bias,
        }
    }

    /// The Q16 logit of one window (`cell(k)` its cells): the core's own walk
    /// ([`FailureTrees::logit_q16`]).
    pub fn logit_q16(&self, cell: impl Fn(u32) -> i32) -> i64 {
        self.view().logit_q16(cell)
    }
}

/// Freezes `trees` (each rooted at node 0) with the base logit `base` at depth `depth`, the
/// deepest any of them reaches when `None`; the view's history is left 0 (the networks' own),
/// for the caller to set to that of the bundle the trees were fitted on. Errors when a tree is
/// deeper than `depth`, a node index is out of range, there are more than `format::MAX_TREES`
/// trees, or a value is outside the Q16 bound.
pub fn freeze_trees(trees: &[Vec<TreeNode>], base: f32, depth: Option<u32>) -> Result<QTrees, QuantizeError> {
    if trees.len() > MAX_TREES as usize {
        return Err(QuantizeError::TooLarge("the tree head (trees)"));
    }
    if trees.is_empty() {
        return Ok(QTrees { bias: q16(base)?, ..Default::default() });
    }
    let deepest = trees.iter().map(|t| tree_depth(t, 0, 0)).max().unwrap_or(Some(0));
    let deepest = deepest.ok_or(QuantizeError::TooLarge("a tree (a node index is out of range)"))?;
    let depth = depth.unwrap_or(deepest.max(1) as u32);
    if !(1..=MAX_TREE_DEPTH).contains(&depth) || deepest > depth as usize {
        return Err(QuantizeError::TooLarge("the tree head (depth)"));
    }
    let splits = (1usize << depth) - 1;
    let mut q = QTrees {
        history: 0,
        depth,
        cells: vec![0; trees.len() * splits * 2],
        thresholds: vec![0; trees.len() * splits],
        leaves: vec![0; trees.len() * (splits + 1)],
        bias: q16(base)?,
    };
    for (t, tree) in trees.iter().enumerate() {
        let mut out = Out {
            cells: &mut q.cells[t * splits * 2..(t + 1) * splits * 2],
            thresholds: &mut q.thresholds[t * splits..(t + 1) * splits],
            leaves: &mut q.leaves[t * (splits + 1)..(t + 1) * (splits + 1)],
            splits,
        };
        lay_out(tree, 0, 0, &mut out)?;
    }
    Ok(q)
}

/// Levels of splits under `node` (a leaf: 0); None for a node index out of range or a cycle.
fn tree_depth(tree: &[TreeNode], node: usize, level: usize) -> Option<usize> {
    if level > tree.len() {
        return None; // deeper than the node count: a cycle
    }
    match *tree.get(node)? {
        TreeNode::Leaf(_) => Some(0),
        TreeNode::Split { left, right, .. } => {
            Some(1 + tree_depth(tree, left, level + 1)?.max(tree_depth(tree, right, level + 1)?))
        }
    }
}

struct Out<'q> {
    cells: &'q mut [u32],
    thresholds: &'q mut [i32],
    leaves: &'q mut [i32],
    splits: usize,
}

/// Writes `node` at heap position `at`, and its subtree below.
fn lay_out(tree: &[TreeNode], node: usize, at: usize, out: &mut Out) -> Result<(), QuantizeError> {
    if at >= out.splits {
        let TreeNode::Leaf(v) = tree[node] else { unreachable!("depth checked") };
        out.leaves[at - out.splits] = q16(v)?;
        return Ok(());
    }
    match tree[node] {
        TreeNode::Split { a, b, threshold, left, right } => {
            (out.cells[2 * at], out.cells[2 * at + 1], out.thresholds[at]) = (a, b, threshold);
            lay_out(tree, left, 2 * at + 1, out)?;
            lay_out(tree, right, 2 * at + 2, out)
        }
        TreeNode::Leaf(_) => {
            // Padding: cell 0 against itself, threshold 0, so always left; both sides get the leaf.
            (out.cells[2 * at], out.cells[2 * at + 1], out.thresholds[at]) = (0, 0, 0);
            lay_out(tree, node, 2 * at + 1, out)?;
            lay_out(tree, node, 2 * at + 2, out)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use foresight_core::format::NO_CELL;

    /// `cell[2] > 5` ? (`cell[0] - cell[1] > -1` ? 3.0 : 2.0) : 1.0, and a lone leaf 0.5.
    fn trees() -> Vec<Vec<TreeNode>> {
        vec![
            vec![
                TreeNode::Split { a: 2, b: NO_CELL, threshold: 5, left: 1, right: 2 },
                TreeNode::Leaf(1.0),
                TreeNode::Split { a: 0, b: 1, threshold: -1, left: 3, right: 4 },
                TreeNode::Leaf(2.0),
                TreeNode::Leaf(3.0),
            ],
            vec![TreeNode::Leaf(0.5)],
        ]
    }

    #[test]
    fn frozen_trees_sum_the_leaves_each_window_reaches() {
        let q = freeze_trees(&trees(), -0.25, None).unwrap();
        assert_eq!((q.depth, q.count()), (2, 2));
        let logit = |c: [i32; 3]| q.logit_q16(|k| c[k as usize]) as f64 / 65536.0;
        assert_eq!(logit([0, 0, 5]), -0.25 + 1.0 + 0.5, "cell 2 not above 5: the left leaf");
        assert_eq!(logit([0, 1, 6]), -0.25 + 2.0 + 0.5, "0 - 1 is not above -1");
        assert_eq!(logit([3, 1, 100]), -0.25 + 3.0 + 0.5);
        // The shallow leaf fills the padded level; the lone leaf fills a whole tree.
        assert_eq!(&q.leaves[..2], &[65536, 65536]);
        assert_eq!(&q.leaves[4..], &[32768; 4]);
    }

    #[test]
    fn a_tree_deeper_than_the_depth_asked_for_is_refused() {
        assert!(freeze_trees(&trees(), 0.0, Some(1)).is_err());
        assert!(freeze_trees(&trees(), 0.0, Some(3)).is_ok_and(|q| q.depth == 3));
        let cycle = vec![vec![TreeNode::Split { a: 0, b: 0, threshold: 0, left: 0, right: 0 }]];
        assert!(freeze_trees(&cycle, 0.0, None).is_err());
        assert!(freeze_trees(&[vec![TreeNode::Leaf(1e9)]], 0.0, None).is_err(), "outside Q16's bound");
    }
}
