//! The dense kernels' packed weight layout, written from row-major weights (the layout is
//! described once, in the core's `kernels::dense_s8`): [`pack_weights`], the row sums of the
//! packed form, [`fold_weight_sums`], and both at once, [`pack_with_sums`].

use foresight_core::kernels::{GROUP_BYTES, K_GROUP, PANEL_ROWS, weights_len};

/// Index in the packed form of weight `(row, col)` of a layer `in_dim` wide.
fn packed_index(row: usize, col: usize, in_dim: usize) -> usize {
    let panel_len = in_dim.div_ceil(K_GROUP) * GROUP_BYTES;
    (row / PANEL_ROWS) * panel_len
        + (col / K_GROUP) * GROUP_BYTES
        + (row % PANEL_ROWS) * K_GROUP
        + col % K_GROUP
}

/// Packs row-major `[out_dim x in_dim]` int8 weights into the kernel layout. `packed` must hold
/// `weights_len(out_dim, in_dim)` bytes (padding is written as zero). `-128` is stored as `-127`
/// (symmetric quantization never produces it; the AVX2 path needs `|w| <= 127`). Writes nothing
/// if the slices are too short.
pub fn pack_weights(row_major: &[i8], out_dim: usize, in_dim: usize, packed: &mut [i8]) {
    let len = weights_len(out_dim, in_dim);
    if in_dim == 0 || row_major.len() < out_dim.saturating_mul(in_dim) || packed.len() < len {
        return;
    }
    packed[..len].fill(0);
    for (row, weights) in row_major.chunks_exact(in_dim).take(out_dim).enumerate() {
        for (col, &w) in weights.iter().enumerate() {
            packed[packed_index(row, col, in_dim)] = w.max(-127);
        }
    }
}

/// `sums[o] = sum_i w[o][i]` of packed weights (the row sums a bundle stores next to them, which
/// the core's loader checks). Writes `min(out_dim, sums.len())` values; reads nothing past
/// `packed`.
pub fn fold_weight_sums(packed: &[i8], out_dim: usize, in_dim: usize, sums: &mut [i32]) {
    for (row, sum) in sums.iter_mut().enumerate().take(out_dim) {
        *sum = (0..in_dim)
            .map(|col| packed.get(packed_index(row, col, in_dim)).map_or(0, |&w| i32::from(w)))
            .sum();
    }
}

/// Row-major `[rows x dim]` int8 vectors in the packed layout, with their row sums: what a
/// bundle stores for a dense layer's weights or for the demo bank.
pub fn pack_with_sums(row_major: &[i8], rows: usize, dim: usize) -> (Vec<i8>, Vec<i32>) {
    let mut packed = vec![0i8; weights_len(rows, dim)];
    pack_weights(row_major, rows, dim, &mut packed);
    let mut sums = vec![0i32; rows];
    fold_weight_sums(&packed, rows, dim, &mut sums);
    (packed, sums)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packs_panels_of_sixteen_rows_by_four_columns() {
        let (out_dim, in_dim) = (18, 5);
        let rows: Vec<i8> = (0..out_dim * in_dim).map(|k| (k % 250) as i8 - 125).collect();
        let mut packed = vec![1i8; weights_len(out_dim, in_dim)];
        pack_weights(&rows, out_dim, in_dim, &mut packed);
        // Row 0's first four inputs are the first lane; row 1's follow.
        assert_eq!(packed[..8], [rows[0], rows[1], rows[2], rows[3], rows[5], rows[6], rows[7], rows[8]]);
        // Column 4 starts the second group of the first panel; columns 5..8 are padding.
        assert_eq!(packed[GROUP_BYTES..GROUP_BYTES + 4], [rows[4], 0, 0, 0]);
        // Row 16 opens the second panel; rows 18..32 of it are padding.
        let panel = 2 * GROUP_BYTES;
        assert_eq!(packed[panel..panel + 4], rows[16 * in_dim..16 * in_dim + 4]);
        assert!(packed[panel + 2 * K_GROUP..panel + GROUP_BYTES].iter().all(|&w| w == 0));
        let mut sums = vec![0i32; out_dim];
        fold_weight_sums(&packed, out_dim, in_dim, &mut sums);
        for (o, s) in sums.iter().enumerate() {
            let want: i32 = rows[o * in_dim..(o + 1) * in_dim].iter().map(|&w| i32::from(w.max(-127))).sum();
            assert_eq!(*s, want, "row {o}");
        }
    }

    #[test]
    fn short_slices_write_nothing() {
        let mut packed = vec![3i8; weights_len(2, 4)];
        pack_weights(&[1; 7], 2, 4, &mut packed);
        assert!(packed.iter().all(|&w| w == 3));
        let mut sums = [7i32; 3];
        fold_weight_sums(&[], 2, 4, &mut sums);
        assert_eq!(sums, [0, 0, 7]);
    }
}
