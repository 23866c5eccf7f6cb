//! Imagination: one step of a batch of futures through the dynamics (action embedding, GMM
//! prior, `z`, residual decoder) and the policy (LSTM, GMM head, `tanh` of the picked mean).
//!
//! Per future `f` the state is its condition row `[e_{t+k-H+1} .. e_{t+k} | embed(a_cond)]`
//! (`cond`), its conditioning action (`a_cond`) and its policy LSTM state (`pol_h`, `pol_c`).

use super::{Monitor, copy, rows, rows_mut};
use crate::bundle::{dense, layer_norm, lstm, mode_table};
use crate::kernels::{
    ModeActionParams, POLICY_MODE, PRIOR_EPS, PRIOR_MODE, draw, draws, mode_action_s8, pick_mode, sample_z_s8,
};

impl Monitor<'_, '_> {
    /// Advances futures `f0 .. f0 + b` by imagination step `k` (1-based). At `k = 1` the futures
    /// start from the real window, `a_cond = a_t` and a zero policy state. Cost: `b` units.
    pub(crate) fn imagine(&mut self, k: usize, f0: usize, b: usize) {
        let sh = self.sh;
        let kx = self.kernels;
        let (e, a, h, z) = (sh.latent, sh.action, sh.history, sh.z);
        let (cw, dw) = (sh.cond, sh.dec_in);
        let hw = h * e;
        if b == 0 {
            return;
        }
        if k == 1 {
            for i in 0..b {
                for j in 0..h {
                    let slot = self.hist_slot(h, j);
                    let src = rows(self.s.hist_e, slot, 1, e);
                    let dst = rows_mut(self.s.cond, f0 + i, 1, cw);
                    copy(dst.get_mut(j * e..).unwrap_or(&mut []), src);
                }
                let newest = self.hist_slot(1, 0);
                copy(rows_mut(self.s.a_cond, f0 + i, 1, a), rows(self.s.hist_a, newest, 1, a));
            }
            // Policy state: one region of `N x hidden` per layer.
            let mut off = 0usize;
            for l in self.bundle.model().policy.lstm.iter() {
                let hd = l.hidden.to_native() as usize;
                let at = off * sh.futures;
                rows_mut(self.s.pol_h.get_mut(at..).unwrap_or(&mut []), f0, b, hd).fill(0);
                rows_mut(self.s.pol_c.get_mut(at..).unwrap_or(&mut []), f0, b, hd).fill(0);
                off += hd;
            }
        }
        let m = self.bundle.model();
        let dy = &m.dynamics;
        let s = &mut self.s;
        let (key, tick, step) = (self.key, self.tick, k as u32);

        // At k = 1 every future has the same condition (the real window and a_t), so the action
        // embedding, the prior MLP and its head run once and are broadcast: the kernels are
        // exact per row, so no bit changes.
        let shared = k == 1;
        let bp = if shared { 1 } else { b };

        // cond[.., H E ..] = action_embed(a_cond).
        kx.dense_s8(&dense(&dy.action_embed, false), rows(s.a_cond, f0, bp, a), bp, s.tmp0);
        for i in 0..b {
            let row = rows_mut(s.cond, f0 + i, 1, cw);
            copy(row.get_mut(hw..).unwrap_or(&mut []), rows(s.tmp0, if shared { 0 } else { i }, 1, e));
        }

        // Prior MLP (ReLU after every layer) then the head into tmp2.
        let cond = rows(s.cond, f0, bp, cw);
        let mut in_t0 = None::<bool>; // None: the input is `cond`; Some(true): tmp0; Some(false): tmp1
        for d in dy.prior.iter() {
            let p = dense(d, true);
            in_t0 = Some(match in_t0 {
                None => {
                    kx.dense_s8(&p, cond, bp, s.tmp0);
                    true
                }
                Some(true) => {
                    kx.dense_s8(&p, s.tmp0, bp, s.tmp1);
                    false
                }
                Some(false) => {
                    kx.dense_s8(&p, s.tmp1, bp, s.tmp0);
                    true
                }
            });
        }
        let head_in: &[i8] = match in_t0 {
            None => cond,
            Some(true) => s.tmp0,
            Some(false) => s.tmp1,
        };
        let (modes, hw_out) = (sh.prior_modes, dy.prior_head.out_dim.to_native() as usize);
        kx.dense_s8(&dense(&dy.prior_head, false), head_in, bp, s.tmp2);
        if shared {
            let (first, rest) = s.tmp2.split_at_mut(hw_out.min(s.tmp2.len()));
            rest.chunks_exact_mut(hw_out.max(1)).take(b - 1).for_each(|r| copy(r, first));
        }

        // Per future: pick a mode, sample z, build the decoder input [cond | z].
        let table = mode_table(&dy.prior_mode_table);
        let (zm, zs) = (dy.z_multiplier.to_native(), dy.z_shift);
        for i in 0..b {
            let f = (f0 + i) as u32;
            let head = rows(s.tmp2, i, 1, hw_out);
            let mode =
                pick_mode(head.get(..modes).unwrap_or(&[]), table, draw(key, tick, f, step, PRIOR_MODE, 0));
            let means = head.get(modes + mode * z..).unwrap_or(&[]);
            let std_raw = head.get(modes + modes * z + mode * z..).unwrap_or(&[]);
            let zd = s.zdraws.get_mut(..z).unwrap_or(&mut []);
            draws(key, tick, f, step, PRIOR_EPS, zd);
            let row = rows_mut(s.dec_in, f0 + i, 1, dw);
            let (c_part, z_part) = row.split_at_mut(cw.min(row.len()));
            copy(c_part, rows(s.cond, f0 + i, 1, cw));
            sample_z_s8(means.get(..z).unwrap_or(&[]), std_raw.get(..z).unwrap_or(&[]), zd, zm, zs, z_part);
        }

        // Decoder: Linear, residual blocks with LayerNorm, Linear -> e_{t+k} in tmp1.
        let dh = sh.dec_hidden;
        kx.dense_s8(&dense(&dy.decoder_in, false), rows(s.dec_in, f0, b, dw), b, s.tmp0);
        for blk in dy.decoder_blocks.iter() {
            kx.dense_s8(&dense(&blk.first, true), s.tmp0, b, s.tmp1);
            kx.dense_s8(&dense(&blk.second, true), s.tmp1, b, s.tmp2);
            kx.add_s8_to_s16(rows(s.tmp0, 0, b, dh), rows(s.tmp2, 0, b, dh), s.resid);
            kx.layer_norm_s16(&layer_norm(&blk.norm), s.resid, b, s.tmp0);
        }
        kx.dense_s8(&dense(&dy.decoder_out, false), s.tmp0, b, s.tmp1);

        // Slide each window: drop the oldest latent, append e_{t+k}.
        let pair = e + a;
        for i in 0..b {
            let row = rows_mut(s.cond, f0 + i, 1, cw);
            if let Some(win) = row.get_mut(..hw) {
                win.copy_within(e.min(hw).., 0);
                copy(win.get_mut(hw - e..).unwrap_or(&mut []), rows(s.tmp1, i, 1, e));
            }
        }
        if k == sh.horizon {
            copy(rows_mut(s.e_last, f0, b, e), rows(s.tmp1, 0, b, e));
        }
        let in_window = k <= sh.lookahead;
        if in_window {
            // Time-major imagined pairs: x_imag[k - 1][f] = [e_{t+k}, a_{t+k}].
            let plane = rows_mut(s.x_imag, k - 1, 1, sh.futures * pair);
            for i in 0..b {
                copy(rows_mut(plane, f0 + i, 1, pair), rows(s.tmp1, i, 1, e));
            }
        }

        // Policy on e_{t+k}: needed for the next step's condition or for the classifier window.
        if k >= sh.horizon && !in_window {
            return;
        }
        let p = &m.policy;
        let mut off = 0usize;
        let mut width = e;
        for (li, l) in p.lstm.iter().enumerate() {
            let lp = lstm(l);
            let hd = lp.hidden;
            // Input: e_{t+k} for layer 0, else the previous layer's new h.
            let (before, this) = s.pol_h.split_at_mut_checked(off * sh.futures).unwrap_or((&mut [], &mut []));
            let h_rows = rows_mut(this, f0, b, hd);
            let c_rows = rows_mut(s.pol_c.get_mut(off * sh.futures..).unwrap_or(&mut []), f0, b, hd);
            let x: &[i8] = if li == 0 {
                rows(s.tmp1, 0, b, e)
            } else {
                let prev_off = off - width;
                rows(before.get(prev_off * sh.futures..).unwrap_or(&[]), f0, b, width)
            };
            kx.lstm_step_s8(&lp, x, b, h_rows, c_rows, s.lstm);
            off += hd;
            width = hd;
        }
        let last_h = rows(s.pol_h.get((off - width) * sh.futures..).unwrap_or(&[]), f0, b, width);
        kx.dense_s8(&dense(&p.head, false), last_h, b, s.tmp2);
        let (pm, head_w) = (sh.policy_modes, p.head.out_dim.to_native() as usize);
        let table = mode_table(&p.mode_table);
        let mp = ModeActionParams {
            q11_multiplier: p.q11_multiplier.to_native(),
            q11_shift: p.q11_shift,
            multiplier: crate::bundle::native_i32(&p.action_multiplier),
            shift: &p.action_shift,
        };
        for i in 0..b {
            let f = (f0 + i) as u32;
            let head = rows(s.tmp2, i, 1, head_w);
            let logits = head.get(pm * a..).unwrap_or(&[]);
            let mode =
                pick_mode(logits.get(..pm).unwrap_or(&[]), table, draw(key, tick, f, step, POLICY_MODE, 0));
            let means = head.get(mode * a..).unwrap_or(&[]);
            mode_action_s8(&mp, means.get(..a).unwrap_or(&[]), rows_mut(s.a_cond, f0 + i, 1, a));
        }
        if in_window {
            let plane = rows_mut(s.x_imag, k - 1, 1, sh.futures * pair);
            for i in 0..b {
                let dst = rows_mut(plane, f0 + i, 1, pair);
                copy(dst.get_mut(e..).unwrap_or(&mut []), rows(s.a_cond, f0 + i, 1, a));
            }
        }
    }
}
