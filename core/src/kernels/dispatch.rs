//! The run-time kernel choice: [`Kernels`], one variant per SIMD path, each holding the proof
//! that this CPU runs it.
//!
//! Every SIMD kernel is compiled on every x86-64 build (`#[target_feature]` functions), so one
//! binary runs on any x86-64 CPU and uses the fastest path the CPU has. The choice is made once
//! per layer call (a `match` on a `Copy` enum), never per element; all paths give the same bits.

use super::add_s8_to_s16::add_s8_to_s16;
use super::amx::AmxGrant;
use super::cpu::{Avx2Cpu, Avx512VnniCpu, AvxVnniCpu};
use super::dense_s8::{DenseParams, dense_s8_acc_scalar, dense_s8_scalar};
use super::knn_s8::{KnnBank, knn_distance_s8_scalar};
use super::layer_norm_s16::{LayerNormParams, layer_norm_s16};
use super::lstm_s8::{LstmParams, LstmStep, lstm_cells_s8_scalar, lstm_step_with};

/// Which kernels a monitor runs. Bit-identical results on every variant; only the speed differs.
/// `Copy`; the methods are the kernels with the choice applied.
///
/// | variant | dense, LSTM gates, kNN dots | LSTM cell | typical CPU |
/// |---|---|---|---|
/// | `Scalar` | scalar reference | scalar | any (and every non-x86 target) |
/// | `Avx2` | `vpmaddubsw` + `vpmaddwd`, 256-bit | AVX2 gathers | x86-64-v3 |
/// | `AvxVnni256` | `vpdpbusd`, 256-bit | AVX2 gathers | desktop Intel Core (Alder Lake on) |
/// | `Avx512Vnni` | `vpdpbusd`, 512-bit | AVX-512 in-register tables | Ice Lake / Zen 4 on |
/// | `Amx` | `tdpbssd` tiles (batches of 16 rows and more) | AVX-512 | Sapphire Rapids on |
///
/// [`Kernels::detect`] picks the fastest of the first four that this CPU has; AMX is chosen by
/// the caller with an [`AmxGrant`], because the OS must grant tile data first.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernels {
    Scalar,
    Avx2(Avx2Cpu),
    AvxVnni256(AvxVnniCpu),
    Avx512Vnni(Avx512VnniCpu),
    Amx(AmxGrant),
}

/// `match` on the path with each SIMD arm compiled only on x86-64 (elsewhere every variant runs
/// the scalar arm; no proof of a SIMD path can be made there but by `unsafe` word).
macro_rules! by_path {
    ($k:expr, scalar => $s:expr, avx2 => $a:expr, avxvnni => $v:expr, avx512 => $z:expr,
     amx($g:ident) => $m:expr $(,)?) => {
        match $k {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the variant's proof shows the CPU has the path's features.
            Kernels::Avx2(_) => unsafe { $a },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Kernels::AvxVnni256(_) => unsafe { $v },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Kernels::Avx512Vnni(_) => unsafe { $z },
            #[cfg(target_arch = "x86_64")]
            Kernels::Amx($g) => $m,
            _ => $s,
        }
    };
}

/// The residual sum (one source, plain integer code) compiled again with each path's features,
/// so the compiler vectorises it for that width: the same operations, the same bits. Without
/// this it would be built for baseline x86-64 (SSE2).
#[cfg(target_arch = "x86_64")]
mod recompiled {
    use super::add_s8_to_s16;

    macro_rules! with_features {
        ($features:literal, $add:ident) => {
            /// [`add_s8_to_s16`] compiled with these features.
            ///
            /// # Safety
            /// The CPU must support them.
            #[target_feature(enable = $features)]
            pub(super) unsafe fn $add(a: &[i8], b: &[i8], out: &mut [i16]) {
                add_s8_to_s16(a, b, out)
            }
        };
    }

    with_features!("avx2", add_s8_to_s16_avx2);
    with_features!("avx512f,avx512bw,avx512vl", add_s8_to_s16_avx512);
}

impl Kernels {
    /// The fastest path this CPU has without asking the OS for anything: AVX-512 VNNI, else
    /// AVX-VNNI 256, else AVX2, else scalar. A few CPUID reads; call it once (e.g. at start-up;
    /// [`Monitor::new`](crate::monitor::Monitor::new) does), not per tick.
    pub fn detect() -> Self {
        if let Some(p) = Avx512VnniCpu::detect() {
            Self::Avx512Vnni(p)
        } else if let Some(p) = AvxVnniCpu::detect() {
            Self::AvxVnni256(p)
        } else if let Some(p) = Avx2Cpu::detect() {
            Self::Avx2(p)
        } else {
            Self::Scalar
        }
    }

    /// Every path this CPU has (AMX excluded: it needs the grant), slowest first. For tests and
    /// benchmarks that compare paths in one binary.
    pub fn available() -> impl Iterator<Item = Self> {
        [
            Some(Self::Scalar),
            Avx2Cpu::detect().map(Self::Avx2),
            AvxVnniCpu::detect().map(Self::AvxVnni256),
            Avx512VnniCpu::detect().map(Self::Avx512Vnni),
        ]
        .into_iter()
        .flatten()
    }

    /// `"scalar"`, `"avx2"`, `"avx-vnni-256"`, `"avx512-vnni"` or `"amx"` (for tables and logs).
    pub fn name(self) -> &'static str {
        match self {
            Self::Scalar => "scalar",
            Self::Avx2(_) => "avx2",
            Self::AvxVnni256(_) => "avx-vnni-256",
            Self::Avx512Vnni(_) => "avx512-vnni",
            Self::Amx(_) => "amx",
        }
    }

    /// [`dense_s8_scalar`] on this path (AMX for batches of at least 16 rows).
    #[inline]
    pub fn dense_s8(self, p: &DenseParams<'_>, input: &[i8], batch: usize, output: &mut [i8]) {
        by_path!(self,
            scalar => dense_s8_scalar(p, input, batch, output),
            avx2 => super::dense_s8_avx2(p, input, batch, output),
            avxvnni => super::dense_s8_avxvnni(p, input, batch, output),
            avx512 => super::dense_s8_avx512vnni(p, input, batch, output),
            amx(g) => super::dense_s8_amx(g, p, input, batch, output),
        )
    }

    /// [`dense_s8_acc_scalar`] (raw i32 accumulators) on this path.
    #[inline]
    pub fn dense_s8_acc(self, p: &DenseParams<'_>, input: &[i8], batch: usize, acc: &mut [i32]) {
        by_path!(self,
            scalar => dense_s8_acc_scalar(p, input, batch, acc),
            avx2 => super::dense_s8_acc_avx2(p, input, batch, acc),
            avxvnni => super::dense_s8_acc_avxvnni(p, input, batch, acc),
            avx512 => super::dense_s8_acc_avx512vnni(p, input, batch, acc),
            amx(g) => super::dense_s8_acc_amx(g, p, input, batch, acc),
        )
    }

    /// [`knn_distance_s8_scalar`] on this path.
    #[inline]
    pub fn knn_distance_s8(
        self,
        bank: &KnnBank<'_>,
        queries: &[i8],
        batch: usize,
        k: usize,
        out: &mut [u32],
    ) {
        by_path!(self,
            scalar => knn_distance_s8_scalar(bank, queries, batch, k, out),
            avx2 => super::knn_distance_s8_avx2(bank, queries, batch, k, out),
            avxvnni => super::knn_distance_s8_avxvnni(bank, queries, batch, k, out),
            avx512 => super::knn_distance_s8_avx512vnni(bank, queries, batch, k, out),
            amx(g) => super::knn_distance_s8_amx(g, bank, queries, batch, k, out),
        )
    }

    /// [`layer_norm_s16`] on this path (same bits on every path).
    #[inline]
    pub fn layer_norm_s16(self, p: &LayerNormParams<'_>, input: &[i16], batch: usize, output: &mut [i8]) {
        by_path!(self,
            scalar => layer_norm_s16(p, input, batch, output),
            avx2 => super::layer_norm_s16_avx2(p, input, batch, output),
            avxvnni => super::layer_norm_s16_avx2(p, input, batch, output),
            avx512 => super::layer_norm_s16_avx512(p, input, batch, output),
            // SAFETY: the grant proves AVX-512 F, BW and VL.
            amx(_g) => unsafe { super::layer_norm_s16_avx512(p, input, batch, output) },
        )
    }

    /// [`add_s8_to_s16`] compiled for this path.
    #[inline]
    pub fn add_s8_to_s16(self, a: &[i8], b: &[i8], out: &mut [i16]) {
        by_path!(self,
            scalar => add_s8_to_s16(a, b, out),
            avx2 => recompiled::add_s8_to_s16_avx2(a, b, out),
            avxvnni => recompiled::add_s8_to_s16_avx2(a, b, out),
            avx512 => recompiled::add_s8_to_s16_avx512(a, b, out),
            // SAFETY: the grant proves AVX-512 F, BW and VL.
            amx(_g) => unsafe { recompiled::add_s8_to_s16_avx512(a, b, out) },
        )
    }

    /// [`lstm_cells_s8_scalar`] (the cell update of one batch row) on this path.
    #[inline]
    pub fn lstm_cells_s8(self, gates: &[i8], h: &mut [i8], c: &mut [i16]) {
        by_path!(self,
            scalar => lstm_cells_s8_scalar(gates, h, c),
            avx2 => super::lstm_cells_s8_avx2(gates, h, c),
            avxvnni => super::lstm_cells_s8_avx2(gates, h, c),
            avx512 => super::lstm_cells_s8_avx512(gates, h, c),
            // SAFETY: the grant proves AVX-512 F and BW.
            amx(_g) => unsafe { super::lstm_cells_s8_avx512(gates, h, c) },
        )
    }

    /// One LSTM step (see [`lstm_scratch_len`](super::lstm_scratch_len) for `scratch`): the gate
    /// layer on [`Kernels::dense_s8`], the cells on this path's cell kernel, chosen once for all
    /// rows.
    #[inline]
    pub fn lstm_step_s8(
        self,
        p: &LstmParams<'_>,
        x: &[i8],
        batch: usize,
        h: &mut [i8],
        c: &mut [i16],
        scratch: &mut [i8],
    ) {
        let gates = |g: &DenseParams<'_>, cat: &[i8], b: usize, out: &mut [i8]| self.dense_s8(g, cat, b, out);
        let io = LstmStep { x, batch, h, c, scratch };
        by_path!(self,
            scalar => lstm_step_with(p, io, gates, lstm_cells_s8_scalar),
            avx2 => lstm_step_with(p, io, gates, |g, h, c| {
                super::lstm_cells_s8_avx2(g, h, c)
            }),
            avxvnni => lstm_step_with(p, io, gates, |g, h, c| {
                super::lstm_cells_s8_avx2(g, h, c)
            }),
            avx512 => lstm_step_with(p, io, gates, |g, h, c| {
                super::lstm_cells_s8_avx512(g, h, c)
            }),
            // SAFETY: the grant proves AVX-512 F and BW.
            amx(_g) => lstm_step_with(p, io, gates, |g, h, c| unsafe {
                super::lstm_cells_s8_avx512(g, h, c)
            }),
        )
    }
}
