//! The x86-64 kNN paths: [`knn_with`] over each path's dense accumulator kernel, with the AVX2
//! top-k selection.

use super::select_avx2::select_avx2;
use super::{KnnBank, knn_with};
use crate::kernels::AmxGrant;

/// One `#[target_feature]` path: `knn_with` over the dense accumulator kernel of the same
/// features, every one of which implies AVX2 (what `select_avx2` needs).
macro_rules! knn_path {
    ($(#[$doc:meta])* $name:ident, $features:literal, $dense:path) => {
        $(#[$doc])*
        ///
        /// # Safety
        #[doc = concat!("The CPU must support `", $features, "`.")]
        #[target_feature(enable = $features)]
        pub unsafe fn $name(bank: &KnnBank<'_>, queries: &[i8], batch: usize, k: usize, out: &mut [u32]) {
            knn_with(
                bank,
                queries,
                batch,
                k,
                out,
                // SAFETY: the dense kernel needs this function's features.
                |p, x, b, a| unsafe { $dense(p, x, b, a) },
                // SAFETY: this function's features imply AVX2.
                |t, d, i, sh| unsafe { select_avx2(t, d, i, sh) },
            )
        }
    };
}

knn_path!(
    /// [`knn_distance_s8_scalar`](super::knn_distance_s8_scalar) on AVX-512 VNNI.
    knn_distance_s8_avx512vnni,
    "avx512f,avx512bw,avx512vl,avx512vnni",
    crate::kernels::dense_s8_acc_avx512vnni
);
knn_path!(
    /// [`knn_distance_s8_scalar`](super::knn_distance_s8_scalar) on AVX-VNNI (256-bit).
    knn_distance_s8_avxvnni,
    "avx2,avxvnni",
    crate::kernels::dense_s8_acc_avxvnni
);
knn_path!(
    /// [`knn_distance_s8_scalar`](super::knn_distance_s8_scalar) on AVX2.
    knn_distance_s8_avx2,
    "avx2",
    crate::kernels::dense_s8_acc_avx2
);

/// [`knn_distance_s8_scalar`](super::knn_distance_s8_scalar) with the dot products on
/// AMX-INT8 (the top-k network on AVX2). Safe: the grant proves the CPU and OS support.
pub fn knn_distance_s8_amx(
    grant: AmxGrant,
    bank: &KnnBank<'_>,
    queries: &[i8],
    batch: usize,
    k: usize,
    out: &mut [u32],
) {
    knn_with(
        bank,
        queries,
        batch,
        k,
        out,
        |p, x, b, a| crate::kernels::dense_s8_acc_amx(grant, p, x, b, a),
        // SAFETY: the grant proves AVX-512 F, which implies AVX2.
        |t, d, i, sh| unsafe { select_avx2(t, d, i, sh) },
    )
}
