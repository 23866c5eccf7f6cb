//! The program both artifacts run: load the embedded bundle, run ticks with `step`, the same ticks
//! again with `begin` + `advance`, an untrusted sample, and print every verdict as hex (one line
//! per tick; `check.sh` compares them with the host's, `expected-verdicts.txt`). The kernel path is
//! chosen at run time, so the program runs all of this once per path this CPU has (scalar first;
//! with the `amx` feature AMX too) and prints the verdicts once, after checking that every path
//! gave the same bytes. The names of the paths run go to standard error.
//!
//! The bundle bytes and the inputs pass through `black_box`, so the compiler cannot evaluate the
//! load or the tick at compile time: every code path of both stays in the binary, and every
//! kernel path too (which ones run is only known from CPUID at run time).

use core::hint::black_box;

use foresight_core::bundle::{AlignedBundle, Bundle};
use foresight_core::kernels::Kernels;
use foresight_core::monitor::{Monitor, Reason, VERDICT_BYTES};

static BUNDLE: &AlignedBundle<{ include_bytes!("../tiny.fsgt").len() }> =
    foresight_core::include_bundle!("../tiny.fsgt");

/// Ticks of the input sequence (must match `core/tests/firmware_bundle.rs`).
pub const TICKS: usize = 12;
const SCRATCH: usize = 1 << 16;

/// The input sequence of `core/tests/firmware_bundle.rs`, exactly (integer -> f32, one multiply,
/// one subtract).
fn fill_inputs(t: usize, obs: &mut [f32], act: &mut [f32]) {
    for (i, o) in obs.iter_mut().enumerate() {
        *o = ((t * 7 + i * 3) % 17) as f32 * 0.2 - 1.6;
    }
    for (i, a) in act.iter_mut().enumerate() {
        *a = ((t * 5 + i * 2) % 11) as f32 * 0.18 - 0.9;
    }
}

fn print_verdict(bytes: &[u8; VERDICT_BYTES]) {
    const HEX: &[u8; 16] = b"0123456789abcdef";
    let mut line = [b'\n'; 2 * VERDICT_BYTES + 1];
    for (pair, &b) in line.chunks_exact_mut(2).zip(bytes) {
        if let [hi, lo] = pair {
            *hi = HEX[(b >> 4) as usize];
            *lo = HEX[(b & 15) as usize];
        }
    }
    crate::rt::write(&line);
}

/// Exit code 0 on success; 2.. name the failing step (8: a path's verdicts differ from the
/// scalar path's).
pub fn main() -> i32 {
    let Ok(bundle) = Bundle::load(black_box(BUNDLE.bytes())) else { return 2 };
    let mut scratch = [0u8; SCRATCH];
    let Ok(mut mon) = Monitor::new(&bundle, &mut scratch) else { return 3 };
    #[cfg(feature = "amx")]
    let Some(grant) = foresight_core::kernels::AmxGrant::request() else { return 7 };
    #[cfg(feature = "amx")]
    let amx = Some(Kernels::Amx(grant));
    #[cfg(not(feature = "amx"))]
    let amx = None;
    let mut first: Option<[[u8; VERDICT_BYTES]; TICKS]> = None;
    for kernels in Kernels::available().chain(amx) {
        crate::rt::write_err(kernels.name().as_bytes());
        crate::rt::write_err(b"\n");
        mon.set_kernels(kernels);
        mon.reset();
        let verdicts = match run(&mut mon, bundle.shape().obs, bundle.shape().action) {
            Ok(v) => v,
            Err(code) => return code,
        };
        match &first {
            None => {
                verdicts.iter().for_each(print_verdict);
                first = Some(verdicts);
            }
            Some(want) if *want != verdicts => return 8,
            Some(_) => {}
        }
    }
    0
}

/// The ticks on the monitor's current kernels: the verdict bytes of each `step`, after checking
/// the incremental form and an untrusted sample.
fn run(mon: &mut Monitor<'_, '_>, d: usize, a: usize) -> Result<[[u8; VERDICT_BYTES]; TICKS], i32> {
    let (mut obs, mut act) = ([0f32; 32], [0f32; 8]);
    let (Some(obs), Some(act)) = (obs.get_mut(..d), act.get_mut(..a)) else { return Err(4) };
    let mut verdicts = [[0u8; VERDICT_BYTES]; TICKS];
    for (t, out) in verdicts.iter_mut().enumerate() {
        fill_inputs(t, obs, act);
        *out = mon.step(black_box(obs), black_box(act)).to_bytes();
    }
    // The incremental form, small budgets, same verdicts.
    mon.reset();
    for (t, want) in verdicts.iter().enumerate() {
        fill_inputs(t, obs, act);
        mon.begin(black_box(obs), black_box(act));
        let v = loop {
            if let Some(v) = mon.advance(black_box(3)) {
                break v;
            }
        };
        if v.to_bytes() != *want {
            return Err(5);
        }
    }
    // An untrusted sample asks for help.
    if let Some(o) = obs.first_mut() {
        *o = black_box(f32::NAN);
    }
    if mon.step(black_box(obs), black_box(act)).reason != Reason::UntrustedInput {
        return Err(6);
    }
    Ok(verdicts)
}
