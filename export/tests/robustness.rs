//! Deterministic corruption sweep over a small exported bundle: every truncation, thousands of
//! single- and multi-byte corruptions (rejected by the checksums), and payload corruptions with
//! the checksums recomputed (rejected by validation, or loaded into a model whose ticks run).
//! Nothing may panic.

mod common;

use std::panic::{AssertUnwindSafe, catch_unwind};

use foresight_core::bundle::{Bundle, LoadError};
use foresight_core::format::{Header, payload_offset, write_bundle};
use foresight_core::monitor::{Monitor, Reason};
use foresight_export::{AlignedBytes, ExportOptions, ModelDims, export, inspect};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One small bundle shared by the tests (built once).
fn small_bundle() -> (Vec<u8>, Vec<Vec<f32>>, Vec<Vec<f32>>) {
    static B: std::sync::OnceLock<(Vec<u8>, Vec<Vec<f32>>, Vec<Vec<f32>>)> = std::sync::OnceLock::new();
    B.get_or_init(build_small_bundle).clone()
}

fn build_small_bundle() -> (Vec<u8>, Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let mut model = common::exercised_model(&ModelDims::TINY, 3);
    model.config.futures = 4;
    let data = common::random_walks(&model, 1, 30, 9);
    let demo = common::latents(&model, &data);
    let calibration =
        foresight_export::CalibrationOptions { futures: 2, max_imagined_ticks: 8, ..Default::default() };
    let opts = ExportOptions { bank_size: 16, parity: None, calibration, ..ExportOptions::default() };
    let out = export(&model, &data, &demo, &opts).unwrap();
    let ep = &data.episodes[0];
    let obs = ep.obs.chunks(model.obs_dim()).map(<[f32]>::to_vec).collect();
    let act = ep.actions.chunks(model.action_dim).map(<[f32]>::to_vec).collect();
    (out.bundle_bytes, obs, act)
}

fn load(bytes: &[u8]) -> Result<(), LoadError> {
    let a = AlignedBytes::new(bytes);
    Bundle::load(a.as_slice()).map(|_| ())
}

/// Loads and, if it loads, runs ticks up to the first scored one (plus inspect). Returns whether
/// it loaded.
fn load_and_tick(bytes: &[u8], obs: &[Vec<f32>], act: &[Vec<f32>]) -> bool {
    let a = AlignedBytes::new(bytes);
    let Ok(b) = Bundle::load(a.as_slice()) else {
        assert!(inspect(bytes).is_err());
        return false;
    };
    let mut scratch = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut m = Monitor::new(&b, &mut scratch).unwrap();
    // Warm-up is max(H, W - C) ticks; a corrupted header may make it longer than we run.
    let sh = *b.shape();
    let warm = sh.history.max(sh.window - sh.lookahead);
    let mut scored_or_untrusted = false;
    for (o, a) in obs.iter().zip(act).cycle().take(warm.min(40) + 2) {
        let v = m.step(o, a);
        scored_or_untrusted |= v.reason != Reason::WarmingUp;
        assert!(v.ood_score.is_finite() && (0.0..=1.0).contains(&v.failure_score), "{v:?}");
    }
    assert!(scored_or_untrusted || warm > 40, "never scored: {sh:?}");
    let r = inspect(bytes).expect("inspect agrees with load");
    assert!(r.validation_ok && r.checksum_ok);
    true
}

#[test]
fn every_truncation_is_rejected() {
    let (bytes, _, _) = small_bundle();
    assert!(load(&bytes).is_ok());
    for n in 0..bytes.len() {
        let r = catch_unwind(|| load(&bytes[..n]));
        match r {
            Ok(Err(_)) => {}
            Ok(Ok(())) => panic!("truncation to {n} of {} bytes loaded", bytes.len()),
            Err(_) => panic!("truncation to {n} panicked"),
        }
        assert!(inspect(&bytes[..n]).is_err());
    }
    // One byte too many is rejected as well.
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(matches!(load(&longer), Err(LoadError::TrailingBytes { .. })));
}

#[test]
fn single_and_multi_byte_corruptions_are_rejected() {
    let (bytes, _, _) = small_bundle();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for trial in 0..3000 {
        let mut c = bytes.clone();
        let k = if trial < 1500 { 1 } else { rng.random_range(2..16) };
        for _ in 0..k {
            let i = rng.random_range(0..c.len());
            c[i] ^= rng.random_range(1..=255u8);
        }
        let r = catch_unwind(|| load(&c)).unwrap_or_else(|_| panic!("trial {trial} panicked"));
        assert!(r.is_err(), "trial {trial}: corruption of {k} bytes loaded");
        let text = format!("{}", inspect(&c).unwrap_err());
        assert!(text.contains("rejected"), "{text}");
    }
}

#[test]
fn corruptions_with_recomputed_checksums_are_rejected_or_run() {
    let (bytes, obs, act) = small_bundle();
    let hlen = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
    let header: Header = postcard::from_bytes(&bytes[8..8 + hlen]).unwrap();
    let start = payload_offset(hlen);
    let payload = &bytes[start..];
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (mut loaded, mut rejected) = (0, 0);
    for trial in 0..1500 {
        let mut p = payload.to_vec();
        let k = if trial % 2 == 0 { 1 } else { rng.random_range(2..8) };
        for _ in 0..k {
            let i = rng.random_range(0..p.len());
            p[i] = rng.random();
        }
        // Re-seal: the core's writer recomputes the payload length and CRC and the header CRC.
        let mut out = vec![0u8; bytes.len() + 64];
        let n = write_bundle(&header, &p, &mut out).unwrap();
        out.truncate(n);
        let ok = catch_unwind(AssertUnwindSafe(|| load_and_tick(&out, &obs, &act)))
            .unwrap_or_else(|_| panic!("trial {trial} panicked"));
        if ok { loaded += 1 } else { rejected += 1 }
    }
    println!("recomputed-checksum corruptions: {loaded} loaded and ticked, {rejected} rejected");
    assert!(rejected > 0);
    // Header corruptions with a recomputed header CRC.
    for trial in 0..500 {
        let mut h = bytes[8..8 + hlen].to_vec();
        let i = rng.random_range(0..h.len());
        h[i] ^= rng.random_range(1..=255u8);
        let mut c = bytes[..8].to_vec();
        c.extend_from_slice(&h);
        c.extend_from_slice(&foresight_core::format::crc32(&h).to_le_bytes());
        c.extend_from_slice(&bytes[12 + hlen..]);
        catch_unwind(AssertUnwindSafe(|| load_and_tick(&c, &obs, &act)))
            .unwrap_or_else(|_| panic!("header trial {trial} panicked"));
    }
}

#[test]
fn misaligned_input_is_an_error_not_ub() {
    let (bytes, _, _) = small_bundle();
    let a = AlignedBytes::new(&[&[0u8][..], &bytes[..]].concat());
    assert!(matches!(Bundle::load(&a.as_slice()[1..]), Err(LoadError::Misaligned { .. })));
    // inspect copies to an aligned buffer first.
    assert!(inspect(&a.as_slice()[1..]).is_ok());
}

/// The fuzz seed corpus is this file's small bundle as the current exporter writes it:
/// `fuzz/corpus/load_bundle/seed.fsgt` (the whole file) and `fuzz/corpus/load_resealed/seed.payload`
/// (its payload, which `load_resealed` reseals with the seed's header). A change to the format or
/// the exporter that makes them stale fails here; `FORESIGHT_WRITE_FUZZ_SEED=1` rewrites both.
#[test]
fn fuzz_seed_corpus_is_current() {
    let (bytes, _, _) = small_bundle();
    let hlen = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]) as usize;
    let corpus = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus");
    let seeds = [
        (corpus.join("load_bundle/seed.fsgt"), &bytes[..]),
        (corpus.join("load_resealed/seed.payload"), &bytes[payload_offset(hlen)..]),
    ];
    let write = std::env::var_os("FORESIGHT_WRITE_FUZZ_SEED").is_some();
    for (path, want) in seeds {
        if write {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            foresight_export::write_bundle_atomic(&path, want).unwrap();
        }
        let got = std::fs::read(&path).unwrap_or_default();
        assert!(
            got == want,
            "{} is stale ({} bytes, the exporter writes {}): regenerate with \
             FORESIGHT_WRITE_FUZZ_SEED=1 cargo test -p foresight-export --test robustness fuzz_seed",
            path.display(),
            got.len(),
            want.len()
        );
    }
}
