//! The two tests of a tick: the OOD distance of each future's last latent to the demo bank, and
//! the failure head (the BiLSTM classifier, or the tree head when the bundle has one) over each
//! future's window of real and imagined pairs.

use super::{Monitor, copy, rows, rows_mut};
use crate::bundle::{dense, knn_bank, lstm, native_i32, native_u32};
use crate::format::{FAILURE_CLASS, FailureTrees, NO_CELL};
use crate::kernels::argmax_s8;

impl Monitor<'_, '_> {
    /// Adds the Q16 kNN distances of futures `f0 .. f0 + b` (their `e_{t+l}`) to the tick's OOD
    /// sum. Cost: `b` units (`b * bank * E` MACs).
    pub(crate) fn ood(&mut self, f0: usize, b: usize) {
        let sh = self.sh;
        let kx = self.kernels;
        let bank = knn_bank(&self.bundle.model().bank);
        let out = self.s.knn.get_mut(..b).unwrap_or(&mut []);
        kx.knn_distance_s8(&bank, rows(self.s.e_last, f0, b, sh.latent), b, sh.knn_k, out);
        self.ood_acc = out.iter().fold(self.ood_acc, |s, &d| s.wrapping_add(d as u64));
    }

    /// Cell `k` of future `f`'s tree view (see [`crate::format::FailureTrees`]: the whole real
    /// history, then the imagined pairs of the classifier's window, then the real history's
    /// observations), after the tick's imagination; 0 for [`NO_CELL`] or a cell outside the
    /// view. A real step older than the episode's first (the history not full yet) reads that
    /// first step. Which branch runs depends on `k` only (the bundle), never on the values. O(1).
    pub(crate) fn view_cell(&self, f: usize, k: u32) -> i32 {
        let sh = self.sh;
        let (e, a, d, pair) = (sh.latent, sh.action, sh.obs, sh.latent + sh.action);
        let real = sh.history_capacity;
        if k == NO_CELL || pair == 0 {
            return 0;
        }
        // The oldest held step is `real - hist_len` of the view (the tick runs with one at least).
        let slot = |j: usize| self.hist_slot(real, j.max(real.saturating_sub(self.hist_len)));
        let pairs = sh.tree_view * pair;
        let k = k as usize;
        let v = if k >= pairs {
            let (j, c) = ((k - pairs) / d.max(1), (k - pairs) % d.max(1));
            if j < real { self.s.hist_o.get(slot(j) * d + c) } else { None }
        } else {
            let (j, c) = (k / pair, k % pair);
            if j >= real {
                self.s.x_imag.get((j - real) * sh.futures * pair + f * pair + c)
            } else if c < e {
                self.s.hist_e.get(slot(j) * e + c)
            } else {
                self.s.hist_a.get(slot(j) * a + c - e)
            }
        };
        v.copied().map_or(0, i32::from)
    }

    /// The tree head's votes for futures `f0 .. f0 + b`: per future, a vote when the trees'
    /// logit ([`FailureTrees::logit_q16`] over its view) is above 0. Cost: `b` units of
    /// `trees x D` splits.
    fn classify_trees(&mut self, f0: usize, b: usize) {
        let t = &self.bundle.model().failure_trees;
        let trees = FailureTrees {
            count: self.sh.trees as u32,
            history: self.sh.history_capacity as u32,
            depth: self.sh.tree_depth as u32,
            cells: native_u32(&t.cells),
            thresholds: native_i32(&t.thresholds),
            leaves: native_i32(&t.leaves),
            bias: t.bias.to_native(),
        };
        let votes =
            (f0..f0 + b).map(|f| u32::from(trees.logit_q16(|k| self.view_cell(f, k)) > 0)).sum::<u32>();
        self.votes = self.votes.wrapping_add(votes);
    }

    /// Runs the failure head on futures `f0 .. f0 + b` and adds their failure votes: the tree
    /// head when the bundle has one, else the BiLSTM classifier. The window of a future is the
    /// last `W - C` real pairs followed by its imagined pairs `1..=C`. Layer 0's forward pass
    /// over the real prefix is the same for every future, so it runs once and is broadcast (the
    /// kernels are exact per row, so this changes no bit). Cost: `b` units.
    pub(crate) fn classify(&mut self, f0: usize, b: usize) {
        let sh = self.sh;
        let kx = self.kernels;
        if b == 0 {
            return;
        }
        if sh.trees > 0 {
            return self.classify_trees(f0, b);
        }
        let (e, a, w) = (sh.latent, sh.action, sh.window);
        let pair = e + a;
        let wr = w - sh.lookahead;
        let c = &self.bundle.model().classifier;
        let layers = c.forward.len();
        // History slot of real pair `j` (oldest first) of the window's real prefix.
        let (next, cap) = (self.hist_next, sh.history_capacity);
        let real_slot = |j: usize| {
            let k = next + cap - wr + j;
            if k >= cap { k - cap } else { k }
        };
        let s = &mut self.s;
        let fill_real = |dst: &mut [i8], slot: usize, he: &[i8], ha: &[i8]| {
            let (de, da) = dst.split_at_mut(e.min(dst.len()));
            copy(de, rows(he, slot, 1, e));
            copy(da, rows(ha, slot, 1, a));
        };
        for li in 0..layers {
            let (Some(fwd), Some(bwd)) = (c.forward.get().get(li), c.backward.get().get(li)) else { return };
            let (fp, bp) = (lstm(fwd), lstm(bwd));
            let hc = fp.hidden;
            if hc == 0 {
                return; // never after validation; keeps chunk sizes provably non-zero
            }
            let in_w = fp.input_dim;
            let last = li + 1 == layers;
            // Sequences of this chunk, time-major `[W][b][width]`: layer li reads `src`, writes `dst`.
            let (src, dst): (&[i8], &mut [i8]) =
                if li % 2 == 1 { (&*s.seq_a, &mut *s.seq_b) } else { (&*s.seq_b, &mut *s.seq_a) };
            for (dir, p) in [(0usize, &fp), (1usize, &bp)] {
                let h = rows_mut(s.cls_h, 0, b, hc);
                let cst = rows_mut(s.cls_c, 0, b, hc);
                h.fill(0);
                cst.fill(0);
                let mut t0 = 0usize;
                if li == 0 && dir == 0 && wr > 0 {
                    // Shared real prefix: batch 1, then broadcast the state to every future.
                    let (h1, c1) = (rows_mut(h, 0, 1, hc), rows_mut(cst, 0, 1, hc));
                    for j in 0..wr {
                        let slot = real_slot(j);
                        let x = rows_mut(s.real_rows, 0, 1, pair);
                        fill_real(x, slot, s.hist_e, s.hist_a);
                        kx.lstm_step_s8(p, rows(s.real_rows, 0, 1, pair), 1, h1, c1, s.lstm);
                        if !last {
                            for i in 0..b {
                                let row = rows_mut(dst, j * b + i, 1, 2 * hc);
                                copy(row, rows(h1, 0, 1, hc));
                            }
                        }
                    }
                    let (h0, hrest) = h.split_at_mut(hc.min(h.len()));
                    hrest.chunks_exact_mut(hc).for_each(|r| copy(r, h0));
                    let (c0, crest) = cst.split_at_mut(hc.min(cst.len()));
                    crest.chunks_exact_mut(hc).for_each(|r| copy(r, c0));
                    t0 = wr;
                }
                for t in t0..w {
                    let j = if dir == 0 { t } else { w - 1 - t };
                    let x: &[i8] = if li > 0 {
                        rows(src, j * b, b, in_w)
                    } else if j < wr {
                        let slot = real_slot(j);
                        for i in 0..b {
                            fill_real(rows_mut(s.real_rows, i, 1, pair), slot, s.hist_e, s.hist_a);
                        }
                        rows(s.real_rows, 0, b, pair)
                    } else {
                        let plane = rows(s.x_imag, j - wr, 1, sh.futures * pair);
                        rows(plane, f0, b, pair)
                    };
                    kx.lstm_step_s8(p, x, b, h, cst, s.lstm);
                    if !last {
                        for i in 0..b {
                            let row = rows_mut(dst, j * b + i, 1, 2 * hc);
                            copy(row.get_mut(dir * hc..).unwrap_or(&mut []), rows(h, i, 1, hc));
                        }
                    }
                }
                if last {
                    // fwd_out_{W-1} (after the forward pass) and bwd_out_0 (after the backward one).
                    for i in 0..b {
                        let row = rows_mut(s.feature, i, 1, 2 * hc);
                        copy(row.get_mut(dir * hc..).unwrap_or(&mut []), rows(h, i, 1, hc));
                    }
                }
            }
        }
        // Head MLP (ReLU after all but the last layer) on the features, then argmax.
        let last = c.head.len().saturating_sub(1);
        let mut in_t0 = None::<bool>;
        for (i, d) in c.head.iter().enumerate() {
            let p = dense(d, i < last);
            in_t0 = Some(match in_t0 {
                None => {
                    kx.dense_s8(&p, s.feature, b, s.tmp0);
                    true
                }
                Some(true) => {
                    kx.dense_s8(&p, s.tmp0, b, s.tmp1);
                    false
                }
                Some(false) => {
                    kx.dense_s8(&p, s.tmp1, b, s.tmp0);
                    true
                }
            });
        }
        let logits: &[i8] = if in_t0 == Some(false) { s.tmp1 } else { s.tmp0 };
        let votes = logits
            .chunks_exact(crate::format::CLASSES)
            .take(b)
            .filter(|l| argmax_s8(l) == FAILURE_CLASS)
            .count();
        self.votes = self.votes.wrapping_add(votes as u32);
    }
}
