//! The C ABI called from Rust: verdicts equal the core's bit for bit, and every misuse the
//! functions can detect is an error code (and a verdict that asks for help), never a crash.

use super::*;
use crate::verdict::{refused, verdict};
use foresight_core::bundle::{AlignedBundle, Bundle};
use foresight_core::kernels::Kernels;
use foresight_core::monitor::Monitor;

/// The firmware proof's tiny random bundle (kept current by `core/tests/firmware_bundle.rs`).
static TINY: &AlignedBundle<{ include_bytes!("../../../tests/firmware/tiny.fsgt").len() }> =
    foresight_core::include_bundle!("../../../tests/firmware/tiny.fsgt");

/// 16-aligned owned bytes with `offset` bytes of slack in front (to make misaligned copies).
struct Buf {
    words: std::vec::Vec<u128>,
    offset: usize,
    len: usize,
}

impl Buf {
    fn new(bytes: &[u8], offset: usize, extra: usize) -> Self {
        let len = bytes.len() + extra;
        let mut b = Self { words: std::vec![0u128; (offset + len).div_ceil(16) + 1], offset, len };
        b.bytes_mut()[..bytes.len()].copy_from_slice(bytes);
        b
    }
    fn zeroed(len: usize) -> Self {
        Self::new(&[], 0, len)
    }
    fn ptr(&self) -> *const u8 {
        self.words.as_ptr().cast::<u8>().wrapping_add(self.offset)
    }
    fn ptr_mut(&mut self) -> *mut u8 {
        self.words.as_mut_ptr().cast::<u8>().wrapping_add(self.offset)
    }
    fn bytes_mut(&mut self) -> &mut [u8] {
        // SAFETY: `offset + len` bytes lie inside `words`.
        unsafe { core::slice::from_raw_parts_mut(self.ptr_mut(), self.len) }
    }
}

/// Same inputs as the firmware proof (`core/tests/firmware_bundle.rs`).
fn fill_inputs(t: usize, obs: &mut [f32], act: &mut [f32]) {
    for (i, o) in obs.iter_mut().enumerate() {
        *o = ((t * 7 + i * 3) % 17) as f32 * 0.2 - 1.6;
    }
    for (i, a) in act.iter_mut().enumerate() {
        *a = ((t * 5 + i * 2) % 11) as f32 * 0.18 - 0.9;
    }
}

fn memory_bytes_of(bundle: &[u8]) -> usize {
    let mut n = 0usize;
    assert_eq!(unsafe { fs_monitor_memory_bytes(bundle.as_ptr(), bundle.len(), &mut n) }, FsStatus::Ok);
    n
}

/// A monitor over the tiny bundle in `mem`.
fn init(mem: &mut Buf) -> *mut FsMonitor {
    let mut m = core::ptr::null_mut();
    let b = TINY.bytes();
    assert_eq!(unsafe { fs_monitor_init(b.as_ptr(), b.len(), mem.ptr_mut(), mem.len, &mut m) }, FsStatus::Ok);
    assert!(!m.is_null());
    m
}

fn dims(m: *mut FsMonitor) -> FsDims {
    let mut d = core::mem::MaybeUninit::<FsDims>::uninit();
    assert_eq!(unsafe { fs_monitor_dims(m, d.as_mut_ptr()) }, FsStatus::Ok);
    unsafe { d.assume_init() }
}

fn step(m: *mut FsMonitor, obs: &[f32], act: &[f32]) -> (FsStatus, FsVerdict) {
    let mut v = refused(FsStatus::Ok);
    let s = unsafe { fs_monitor_step(m, obs.as_ptr(), obs.len(), act.as_ptr(), act.len(), &mut v) };
    (s, v)
}

#[test]
fn step_and_advance_give_the_cores_verdicts() {
    let bundle = Bundle::load(TINY.bytes()).unwrap();
    let mut core_mem = std::vec![0u8; Monitor::scratch_bytes(&bundle)];
    let mut core = Monitor::new(&bundle, &mut core_mem).unwrap();
    let n = memory_bytes_of(TINY.bytes());
    let (mut mem_a, mut mem_b) = (Buf::zeroed(n), Buf::zeroed(n));
    let (a, b) = (init(&mut mem_a), init(&mut mem_b));
    let d = dims(a);
    assert_eq!(d.memory_bytes, n);
    assert_eq!(
        (d.observation_width as usize, d.action_width as usize),
        (bundle.shape().obs, bundle.shape().action)
    );
    let (mut obs, mut act) = (std::vec![0f32; bundle.shape().obs], std::vec![0f32; bundle.shape().action]);
    let mut scored = 0;
    for t in 0..40 {
        fill_inputs(t, &mut obs, &mut act);
        let expected = verdict(&core.step(&obs, &act));
        let (s, v) = step(a, &obs, &act);
        assert_eq!((s, v), (FsStatus::Ok, expected), "step, tick {t}");
        // The same tick in slices of 1..=3 units on the second monitor.
        let budget = 1 + (t % 3) as u32;
        assert_eq!(
            unsafe { fs_monitor_begin(b, obs.as_ptr(), obs.len(), act.as_ptr(), act.len()) },
            FsStatus::Ok
        );
        let mut out = refused(FsStatus::Ok);
        let mut calls = 0;
        loop {
            calls += 1;
            match unsafe { fs_monitor_advance(b, budget, &mut out) } {
                FsStatus::Pending => assert!(calls <= d.tick_units, "advance never finishes"),
                FsStatus::Ok => break,
                s => panic!("advance: {s:?}"),
            }
        }
        assert_eq!(out, expected, "begin + advance({budget}), tick {t}");
        if expected.reason != FsReason::WarmingUp {
            scored += 1;
            assert_eq!(
                calls,
                d.tick_units.div_ceil(budget),
                "a scored tick takes ceil(units / budget) calls"
            );
        }
        let mut idle = refused(FsStatus::Ok);
        assert_eq!(unsafe { fs_monitor_advance(b, budget, &mut idle) }, FsStatus::NoTick);
    }
    assert!(scored > 30);
}

#[test]
fn untrusted_and_wrong_length_inputs_ask_for_help_and_change_nothing() {
    let bundle = Bundle::load(TINY.bytes()).unwrap();
    let mut core_mem = std::vec![0u8; Monitor::scratch_bytes(&bundle)];
    let mut core = Monitor::new(&bundle, &mut core_mem).unwrap();
    let mut mem = Buf::zeroed(memory_bytes_of(TINY.bytes()));
    let m = init(&mut mem);
    let (mut obs, mut act) = (std::vec![0f32; bundle.shape().obs], std::vec![0f32; bundle.shape().action]);
    for t in 0..20 {
        fill_inputs(t, &mut obs, &mut act);
        // Every kind of bad input between two good ticks; the good ticks still match the core
        // run that never saw the bad ones.
        let mut nan = obs.clone();
        nan[t % obs.len()] = f32::NAN;
        let (s, v) = step(m, &nan, &act);
        assert_eq!(
            (s, v.ask_for_help, v.reason, v.untrusted),
            (FsStatus::Ok, true, FsReason::UntrustedInput, FsUntrusted::Observation)
        );
        assert_eq!(v.untrusted_index as usize, t % obs.len());
        let mut far = act.clone();
        far[0] = 1e30;
        let (s, v) = step(m, &obs, &far);
        assert_eq!((s, v.ask_for_help, v.untrusted), (FsStatus::Ok, true, FsUntrusted::Action));
        let (s, v) = step(m, &obs[..obs.len() - 1], &act);
        assert_eq!(
            (s, v.ask_for_help, v.untrusted),
            (FsStatus::ObservationLength, true, FsUntrusted::ObservationLength)
        );
        let (s, v) = step(m, &obs, &[0.0; 64][..act.len() + 1]);
        assert_eq!((s, v.ask_for_help), (FsStatus::ActionLength, true));
        let mut v = refused(FsStatus::Ok);
        v.ask_for_help = false;
        let s = unsafe { fs_monitor_step(m, core::ptr::null(), obs.len(), act.as_ptr(), act.len(), &mut v) };
        assert_eq!((s, v.ask_for_help), (FsStatus::NullPointer, true));
        let misaligned = obs.as_ptr().cast::<u8>().wrapping_add(1).cast::<f32>();
        let s = unsafe { fs_monitor_step(m, misaligned, obs.len() - 1, act.as_ptr(), act.len(), &mut v) };
        assert_eq!((s, v.ask_for_help), (FsStatus::MisalignedPointer, true));
        let s = unsafe { fs_monitor_step(m, obs.as_ptr(), usize::MAX / 2, act.as_ptr(), act.len(), &mut v) };
        assert_eq!((s, v.ask_for_help), (FsStatus::InvalidLength, true));
        // begin with a bad length: an error now, and the verdict that follows asks for help.
        let s = unsafe { fs_monitor_begin(m, obs.as_ptr(), obs.len(), act.as_ptr(), 0) };
        assert_eq!(s, FsStatus::ActionLength);
        let s = unsafe { fs_monitor_advance(m, 0, &mut v) };
        assert_eq!((s, v.ask_for_help, v.untrusted), (FsStatus::Ok, true, FsUntrusted::ActionLength));
        let s = unsafe { fs_monitor_begin(m, core::ptr::null(), 0, act.as_ptr(), act.len()) };
        assert_eq!(s, FsStatus::NullPointer);
        let s = unsafe { fs_monitor_advance(m, 0, &mut v) };
        assert_eq!((s, v.ask_for_help), (FsStatus::Ok, true));

        let (s, v) = step(m, &obs, &act);
        assert_eq!((s, v), (FsStatus::Ok, verdict(&core.step(&obs, &act))), "tick {t}");
    }
}

#[test]
fn bad_bundles_and_memory_are_error_codes() {
    let b = TINY.bytes();
    let n = memory_bytes_of(b);
    let mut out = 0usize;
    let mbytes = |p: *const u8, len: usize, out: &mut usize| unsafe { fs_monitor_memory_bytes(p, len, out) };
    assert_eq!(mbytes(core::ptr::null(), b.len(), &mut out), FsStatus::NullPointer);
    assert_eq!(
        unsafe { fs_monitor_memory_bytes(b.as_ptr(), b.len(), core::ptr::null_mut()) },
        FsStatus::NullPointer
    );
    let misaligned_out = (&mut out as *mut usize).cast::<u8>().wrapping_add(1).cast::<usize>();
    assert_eq!(
        unsafe { fs_monitor_memory_bytes(b.as_ptr(), b.len(), misaligned_out) },
        FsStatus::MisalignedPointer
    );
    for offset in [1, 4, 8] {
        let shifted = Buf::new(b, offset, 0);
        assert_eq!(mbytes(shifted.ptr(), b.len(), &mut out), FsStatus::MisalignedPointer, "offset {offset}");
    }
    assert_eq!(mbytes(b.as_ptr(), usize::MAX, &mut out), FsStatus::InvalidLength);
    assert_eq!(mbytes(b.as_ptr(), 0, &mut out), FsStatus::BundleTruncated);
    assert_eq!(mbytes(b.as_ptr(), b.len() - 1, &mut out), FsStatus::BundleTruncated);
    let longer = Buf::new(b, 0, 16);
    assert_eq!(mbytes(longer.ptr(), b.len() + 16, &mut out), FsStatus::BundleTrailingBytes);
    let mut bad = Buf::new(b, 0, 0);
    bad.bytes_mut()[0] ^= 1;
    assert_eq!(mbytes(bad.ptr(), b.len(), &mut out), FsStatus::BundleBadMagic);
    let mut bad = Buf::new(b, 0, 0);
    let last = b.len() - 1;
    bad.bytes_mut()[last] ^= 0x40;
    assert_eq!(mbytes(bad.ptr(), b.len(), &mut out), FsStatus::BundlePayloadCrc);
    // Every single-byte corruption is rejected (magic, length field, CRCs, padding and the CRC'd
    // bytes between them cover the whole file) with an error code.
    let mut codes = std::collections::BTreeSet::new();
    for at in 0..b.len() {
        let mut bad = Buf::new(b, 0, 0);
        bad.bytes_mut()[at] = bad.bytes_mut()[at].wrapping_add(0x5B);
        let s = mbytes(bad.ptr(), b.len(), &mut out);
        assert!(s != FsStatus::Panic && s != FsStatus::Ok, "byte {at}: {s:?}");
        codes.insert(s as i32);
    }
    assert!(codes.len() >= 4, "distinct load errors: {codes:?}");

    // Memory: null, misaligned, short, exact.
    let mut m = core::ptr::NonNull::<FsMonitor>::dangling().as_ptr();
    let init = |mem: *mut u8, len: usize, m: &mut *mut FsMonitor| unsafe {
        fs_monitor_init(b.as_ptr(), b.len(), mem, len, m)
    };
    assert_eq!(init(core::ptr::null_mut(), n, &mut m), FsStatus::NullPointer);
    assert!(m.is_null(), "a failed init writes a null monitor");
    let mut mem = Buf::new(&[], 8, n);
    assert_eq!(init(mem.ptr_mut(), n, &mut m), FsStatus::MisalignedPointer);
    let mut mem = Buf::zeroed(n);
    assert_eq!(init(mem.ptr_mut(), n - 1, &mut m), FsStatus::MemoryTooSmall);
    assert_eq!(init(mem.ptr_mut(), 0, &mut m), FsStatus::MemoryTooSmall);
    assert_eq!(init(mem.ptr_mut(), n, &mut m), FsStatus::Ok);
    assert_eq!(
        unsafe { fs_monitor_init(b.as_ptr(), b.len(), mem.ptr_mut(), n, core::ptr::null_mut()) },
        FsStatus::NullPointer
    );
}

#[test]
fn bad_monitor_pointers_are_error_codes() {
    let mut mem = Buf::zeroed(memory_bytes_of(TINY.bytes()));
    let m = init(&mut mem);
    let (obs, act) = ([0f32; 64], [0f32; 64]);
    let zeroed = Buf::zeroed(4096);
    let not_a_monitor = zeroed.ptr().cast_mut().cast::<FsMonitor>();
    let misaligned = m.cast::<u8>().wrapping_add(4).cast::<FsMonitor>();
    for (bad, expected) in [
        (core::ptr::null_mut(), FsStatus::NullPointer),
        (misaligned, FsStatus::MisalignedPointer),
        (not_a_monitor, FsStatus::NotInitialized),
    ] {
        let mut v = refused(FsStatus::Ok);
        v.ask_for_help = false;
        assert_eq!(unsafe { fs_monitor_step(bad, obs.as_ptr(), 1, act.as_ptr(), 1, &mut v) }, expected);
        assert!(v.ask_for_help && v.untrusted == FsUntrusted::InvalidCall);
        v.ask_for_help = false;
        assert_eq!(unsafe { fs_monitor_advance(bad, 5, &mut v) }, expected);
        assert!(v.ask_for_help);
        assert_eq!(unsafe { fs_monitor_begin(bad, obs.as_ptr(), 1, act.as_ptr(), 1) }, expected);
        assert_eq!(unsafe { fs_monitor_reset(bad) }, expected);
        let mut d = core::mem::MaybeUninit::<FsDims>::uninit();
        assert_eq!(unsafe { fs_monitor_dims(bad, d.as_mut_ptr()) }, expected);
        let (mut lo, mut hi) = (0f32, 0f32);
        assert_eq!(
            unsafe { fs_monitor_input_range(bad, FS_INPUT_OBSERVATION, 0, &mut lo, &mut hi) },
            expected
        );
    }
    // Output pointers.
    assert_eq!(
        unsafe { fs_monitor_step(m, obs.as_ptr(), 1, act.as_ptr(), 1, core::ptr::null_mut()) },
        FsStatus::NullPointer
    );
    assert_eq!(unsafe { fs_monitor_advance(m, 1, core::ptr::null_mut()) }, FsStatus::NullPointer);
    assert_eq!(unsafe { fs_monitor_dims(m, core::ptr::null_mut()) }, FsStatus::NullPointer);
    // Input ranges: every index inside, the next one out, unknown selectors out.
    let d = dims(m);
    let (mut lo, mut hi) = (0f32, 0f32);
    for (which, width) in [(FS_INPUT_OBSERVATION, d.observation_width), (FS_INPUT_ACTION, d.action_width)] {
        for i in 0..width {
            assert_eq!(unsafe { fs_monitor_input_range(m, which, i, &mut lo, &mut hi) }, FsStatus::Ok);
            assert!(lo.is_finite() && hi.is_finite() && lo < hi);
        }
        assert_eq!(
            unsafe { fs_monitor_input_range(m, which, width, &mut lo, &mut hi) },
            FsStatus::OutOfRange
        );
    }
    assert_eq!(unsafe { fs_monitor_input_range(m, 2, 0, &mut lo, &mut hi) }, FsStatus::OutOfRange);
    assert_eq!(
        unsafe { fs_monitor_input_range(m, 0, 0, core::ptr::null_mut(), &mut hi) },
        FsStatus::NullPointer
    );
    // reset and advance without a tick.
    assert_eq!(unsafe { fs_monitor_reset(m) }, FsStatus::Ok);
    let mut v = refused(FsStatus::Ok);
    assert_eq!(unsafe { fs_monitor_advance(m, 1, &mut v) }, FsStatus::NoTick);
}

#[test]
fn every_status_has_its_own_name() {
    let statuses = [
        FsStatus::Ok,
        FsStatus::Pending,
        FsStatus::NullPointer,
        FsStatus::MisalignedPointer,
        FsStatus::MemoryTooSmall,
        FsStatus::ObservationLength,
        FsStatus::ActionLength,
        FsStatus::NotInitialized,
        FsStatus::NoTick,
        FsStatus::OutOfRange,
        FsStatus::InvalidLength,
        FsStatus::Panic,
        FsStatus::KernelsUnavailable,
        FsStatus::BundleTruncated,
        FsStatus::BundleBadMagic,
        FsStatus::BundleHeaderTooLong,
        FsStatus::BundleHeaderCrc,
        FsStatus::BundleVersion,
        FsStatus::BundleHeaderDecode,
        FsStatus::BundlePadding,
        FsStatus::BundleTrailingBytes,
        FsStatus::BundlePayloadCrc,
        FsStatus::BundleArchive,
        FsStatus::BundleInvalid,
    ];
    let name = |s: i32| unsafe { core::ffi::CStr::from_ptr(fs_status_name(s)) }.to_str().unwrap();
    let mut names = std::collections::BTreeSet::new();
    for s in statuses {
        let n = name(s as i32);
        assert!(n.starts_with("FS_STATUS_") && n != "FS_STATUS_UNKNOWN", "{s:?}");
        assert!(names.insert(n), "{n} twice");
    }
    assert_eq!(name(-12), "FS_STATUS_UNKNOWN");
    assert_eq!(name(i32::MIN), "FS_STATUS_UNKNOWN");
    assert_eq!(fs_abi_version(), FS_ABI_VERSION);
}

fn kernels_name(k: u32) -> &'static str {
    unsafe { core::ffi::CStr::from_ptr(fs_kernels_name(k)) }.to_str().unwrap()
}

fn kernels_of(m: *mut FsMonitor) -> u32 {
    let mut k = u32::MAX;
    assert_eq!(unsafe { fs_monitor_kernels(m, &mut k) }, FsStatus::Ok);
    k
}

#[test]
fn kernel_paths_are_chosen_or_refused_with_a_status() {
    let n = memory_bytes_of(TINY.bytes());
    let (mut mem_a, mut mem_b) = (Buf::zeroed(n), Buf::zeroed(n));
    let (a, b) = (init(&mut mem_a), init(&mut mem_b));
    // A new monitor runs the detected path; the names are the core's.
    assert_eq!(kernels_name(kernels_of(a)), Kernels::detect().name());
    let available: std::vec::Vec<&str> = Kernels::available().map(Kernels::name).collect();
    let d = dims(a);
    let (mut obs, mut act) =
        (std::vec![0f32; d.observation_width as usize], std::vec![0f32; d.action_width as usize]);
    for path in FS_KERNELS_SCALAR..=FS_KERNELS_AMX {
        let before = kernels_of(b);
        let status = unsafe { fs_monitor_set_kernels(b, path) };
        let runs = if path == FS_KERNELS_AMX {
            foresight_core::kernels::AmxGrant::cpu_supports() && status == FsStatus::Ok
        } else {
            available.contains(&kernels_name(path))
        };
        if !runs {
            assert_eq!(status, FsStatus::KernelsUnavailable, "{}", kernels_name(path));
            assert_eq!(kernels_of(b), before, "a refused path changes nothing");
            continue;
        }
        assert_eq!(status, FsStatus::Ok, "{}", kernels_name(path));
        assert_eq!(kernels_of(b), path);
        // The same verdicts as the detected path, bit for bit.
        assert_eq!(
            (unsafe { fs_monitor_reset(a) }, unsafe { fs_monitor_reset(b) }),
            (FsStatus::Ok, FsStatus::Ok)
        );
        for t in 0..12 {
            fill_inputs(t, &mut obs, &mut act);
            assert_eq!(step(b, &obs, &act), step(a, &obs, &act), "{}, tick {t}", kernels_name(path));
        }
    }
    assert_eq!(unsafe { fs_monitor_set_kernels(b, FS_KERNELS_DETECT) }, FsStatus::Ok);
    assert_eq!(kernels_of(b), kernels_of(a));
    // Values that are no path, and bad pointers.
    assert_eq!(unsafe { fs_monitor_set_kernels(b, FS_KERNELS_SCALAR) }, FsStatus::Ok);
    for bad in [FS_KERNELS_AMX + 1, u32::MAX] {
        assert_eq!(unsafe { fs_monitor_set_kernels(b, bad) }, FsStatus::OutOfRange);
        assert_eq!(kernels_of(b), FS_KERNELS_SCALAR);
        assert_eq!(kernels_name(bad), "unknown");
    }
    assert_eq!(
        unsafe { fs_monitor_set_kernels(core::ptr::null_mut(), FS_KERNELS_SCALAR) },
        FsStatus::NullPointer
    );
    assert_eq!(unsafe { fs_monitor_kernels(b, core::ptr::null_mut()) }, FsStatus::NullPointer);
    let mut cleared = Buf::zeroed(n);
    let fake = cleared.ptr_mut().cast::<FsMonitor>();
    assert_eq!(unsafe { fs_monitor_set_kernels(fake, FS_KERNELS_SCALAR) }, FsStatus::NotInitialized);
    let names: std::collections::BTreeSet<&str> =
        (FS_KERNELS_DETECT..=FS_KERNELS_AMX).map(kernels_name).collect();
    assert_eq!(names.len(), 6, "{names:?}");
}
