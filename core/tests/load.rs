//! `Bundle::load`: every corrupt, truncated, misaligned or inconsistent bundle is rejected with
//! the precise error, never a panic.

mod common;

use common::{TestDims, aligned, bundle, random_model, refold, test_config, tiny};
use foresight_core::bundle::{Bundle, Limits, LoadError, Part, Problem, Tensor};
use foresight_core::config::MonitorConfig;
use foresight_core::format::{FORMAT_VERSION, MAGIC, MAX_HEADER_LEN, crc32, encode_header, payload_offset};
use foresight_core::monitor::Monitor;
use foresight_export::quantize::QuantModel;

#[test]
fn valid_bundles_load_and_report_their_header() {
    for (dims, seed) in [(TestDims::TINY, 1), (TestDims::DEEP, 2)] {
        let m = random_model(&dims, test_config(seed), seed);
        let bytes = bundle(&m);
        let b = Bundle::load(&bytes).unwrap();
        assert_eq!(b.header().dims, m.header.dims);
        assert_eq!(b.config(), &m.header.config);
        assert_eq!(b.header().payload_len as usize, m.payload().unwrap().len());
        let keys: Vec<_> = b.obs_keys().collect();
        assert_eq!(keys, vec![("robot0_eef_pos", 3), ("object", dims.obs as u32 - 3)]);
        assert!(Monitor::scratch_bytes(&b) > 0);
    }
}

#[test]
fn every_truncation_is_rejected() {
    let bytes = bundle(&tiny(3));
    for len in 0..bytes.len() {
        // Copy so the prefix is 16-aligned: the failure must come from the length, not alignment.
        let prefix = aligned(&bytes[..len]);
        let err = Bundle::load(&prefix).expect_err("truncated bundle accepted");
        assert!(matches!(err, LoadError::Truncated { .. }), "truncated to {len}: {err:?}");
    }
}

#[test]
fn every_single_byte_corruption_is_rejected() {
    let bytes = bundle(&tiny(4));
    let mut copy = aligned(&bytes);
    for i in 0..bytes.len() {
        // Alternate a low and a high bit so both kinds of flips occur everywhere.
        let bit = if i % 2 == 0 { 0x01 } else { 0x80 };
        copy[i] ^= bit;
        assert!(Bundle::load(&copy).is_err(), "flip at byte {i} was accepted");
        copy[i] ^= bit;
    }
    assert!(Bundle::load(&copy).is_ok());
}

#[test]
fn wrong_magic_version_and_crcs() {
    let m = tiny(5);
    let bytes = bundle(&m);

    let mut bad = aligned(&bytes);
    bad[0] = b'X';
    assert_eq!(Bundle::load(&bad).unwrap_err(), LoadError::BadMagic);

    // Another version with a correct header CRC: a precise version error.
    let mut v2 = m.clone();
    v2.header.format_version = FORMAT_VERSION + 1;
    assert_eq!(
        Bundle::load(&bundle(&v2)).unwrap_err(),
        LoadError::Version { found: FORMAT_VERSION + 1, expected: FORMAT_VERSION }
    );

    // Header CRC.
    let hlen = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
    let mut bad = aligned(&bytes);
    bad[8 + hlen] ^= 0xFF;
    assert!(matches!(Bundle::load(&bad).unwrap_err(), LoadError::HeaderCrc { .. }));

    // Payload CRC.
    let mut bad = aligned(&bytes);
    let last = bad.len() - 1;
    bad[last] ^= 0x10;
    assert!(matches!(Bundle::load(&bad).unwrap_err(), LoadError::PayloadCrc { .. }));

    // A header length beyond the maximum.
    let mut bad = aligned(&bytes);
    bad[4..8].copy_from_slice(&(MAX_HEADER_LEN as u32 + 1).to_le_bytes());
    assert!(matches!(Bundle::load(&bad).unwrap_err(), LoadError::HeaderTooLong { .. }));

    // Trailing bytes.
    let mut long = bytes.to_vec();
    long.push(0);
    assert!(matches!(Bundle::load(&aligned(&long)).unwrap_err(), LoadError::TrailingBytes { .. }));

    // Non-zero padding (rewritten without touching the CRCs).
    let start = payload_offset(hlen);
    if start > 12 + hlen {
        let mut bad = aligned(&bytes);
        bad[start - 1] = 1;
        assert_eq!(Bundle::load(&bad).unwrap_err(), LoadError::Padding);
    }
    assert_eq!(&bytes[..4], &MAGIC);
}

#[test]
fn a_header_that_is_not_a_header_is_a_decode_error() {
    // Valid magic, length and CRC around bytes that are only a version number.
    let mut buf = [0u8; 64];
    let body = [FORMAT_VERSION as u8];
    buf[..4].copy_from_slice(&MAGIC);
    buf[4..8].copy_from_slice(&1u32.to_le_bytes());
    buf[8] = body[0];
    buf[9..13].copy_from_slice(&crc32(&body).to_le_bytes());
    let bytes = aligned(&buf[..payload_offset(1)]);
    assert_eq!(Bundle::load(&bytes).unwrap_err(), LoadError::HeaderDecode);
    // And the encoder refuses nothing valid.
    let mut out = [0u8; MAX_HEADER_LEN];
    assert!(encode_header(&tiny(1).header, &mut out).unwrap() < 100);
}

#[test]
fn misaligned_bytes_are_an_error_not_ub() {
    let bytes = bundle(&tiny(6));
    for off in [1usize, 4, 8, 15] {
        let mut shifted = aligned(&vec![0u8; off]);
        shifted.extend_from_slice(&bytes);
        let err = Bundle::load(&shifted[off..]).unwrap_err();
        assert_eq!(err, LoadError::Misaligned { offset: off as u8 });
    }
}

#[test]
fn a_random_payload_with_a_correct_crc_fails_rkyv_validation() {
    let m = tiny(7);
    let bytes = bundle(&m);
    let hlen = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
    let start = payload_offset(hlen);
    let mut payload = bytes[start..].to_vec();
    // Point the root's relative offsets nowhere: overwrite the tail (where rkyv puts the root).
    let n = payload.len();
    for b in &mut payload[n - 32..] {
        *b = 0xA5;
    }
    let mut header = m.header;
    header.payload_len = payload.len() as u32;
    let mut out = vec![0u8; bytes.len()];
    foresight_core::format::write_bundle(&header, &payload, &mut out).unwrap();
    assert_eq!(Bundle::load(&aligned(&out)).unwrap_err(), LoadError::Archive);
}

/// Loads a mutated tiny model and returns the error.
fn load_err(edit: impl FnOnce(&mut QuantModel)) -> LoadError {
    let mut m = tiny(11);
    edit(&mut m);
    let bytes = bundle(&m);
    Bundle::load(&bytes).expect_err("inconsistent bundle accepted")
}

fn inv(part: Part, index: u32, problem: Problem) -> LoadError {
    LoadError::Invalid { part, index, problem }
}

#[test]
fn semantic_errors_name_the_part_and_the_problem() {
    // A layer whose input width does not match the previous layer's output.
    let e = load_err(|m| m.decoder_out.in_dim += 1);
    assert_eq!(e, inv(Part::DecoderOut, 0, Problem::InDim { expected: 16, found: 17 }));
    // Encoder output != latent width.
    let e = load_err(|m| {
        let l = &mut m.encoder[1];
        *l = common::random_dense(&mut common::Rng(1), 16, 9);
    });
    assert_eq!(e, inv(Part::Encoder, 1, Problem::OutDim { expected: 8, found: 9 }));
    // Weight slice shorter than the packed layout.
    let e = load_err(|m| {
        m.prior_head.weights.truncate(10);
    });
    assert!(matches!(
        e,
        LoadError::Invalid {
            part: Part::PriorHead,
            problem: Problem::Len { tensor: Tensor::Weights, .. },
            ..
        }
    ));
    // Zero multiplier.
    let e = load_err(|m| m.policy_head.multiplier[2] = 0);
    assert_eq!(e, inv(Part::PolicyHead, 0, Problem::Multiplier { channel: 2 }));
    // Shift out of range.
    let e = load_err(|m| m.classifier_head[1].shift[0] = 40);
    assert_eq!(e, inv(Part::ClassifierHead, 1, Problem::Shift { channel: 0 }));
    // A -128 weight, and row sums that do not match the weights.
    let e = load_err(|m| {
        m.action_embed.weights[0] = i8::MIN;
        refold(&mut m.action_embed);
    });
    assert_eq!(e, inv(Part::ActionEmbed, 0, Problem::WeightValue { index: 0 }));
    let e = load_err(|m| m.decoder_in.weight_sums[3] += 1);
    assert_eq!(e, inv(Part::DecoderIn, 0, Problem::WeightSums));
    // Non-zero padding in the packed weights (row 3 of a 3-output head is padding).
    let e = load_err(|m| {
        let w = &mut m.classifier_head[1].weights;
        w[3 * 4] = 1; // panel 0, group 0, row 3 (>= out_dim 3)
        refold(&mut m.classifier_head[1]);
    });
    assert_eq!(e, inv(Part::ClassifierHead, 1, Problem::Padding));
    // LSTM gate layer of the wrong height.
    let e = load_err(|m| {
        m.policy_lstm[0].hidden = 15;
    });
    assert!(
        matches!(
            e,
            LoadError::Invalid {
                part: Part::PolicyLstm,
                index: 0,
                problem: Problem::InDim { .. } | Problem::OutDim { .. }
            }
        ),
        "{e:?}"
    );
    // Forward / backward classifier widths differ.
    let e = load_err(|m| {
        m.classifier_backward.pop();
    });
    assert_eq!(e, inv(Part::ClassifierBackward, 0, Problem::Mismatch));
    // LayerNorm of the wrong width.
    let e = load_err(|m| m.decoder_blocks[0].norm.dim = 15);
    assert_eq!(e, inv(Part::DecoderBlockNorm, 0, Problem::InDim { expected: 16, found: 15 }));
    // Mode table of the wrong length.
    let e = load_err(|m| {
        m.prior_mode_table.pop();
    });
    assert_eq!(
        e,
        inv(Part::PriorModeTable, 0, Problem::Len { tensor: Tensor::Table, expected: 256, found: 255 })
    );
    // Bad z requantization.
    let e = load_err(|m| m.z_multiplier = 5);
    assert_eq!(e, inv(Part::PriorZ, 0, Problem::Multiplier { channel: 0 }));
    // Observation quantization: a zero / NaN scale, an inverted range; action centre not 0.
    let e = load_err(|m| m.observation[4].inv_scale = 0.0);
    assert_eq!(e, inv(Part::Observation, 4, Problem::NotFinite { index: 4 }));
    let e = load_err(|m| m.observation[2].lo = f32::NAN);
    assert_eq!(e, inv(Part::Observation, 2, Problem::NotFinite { index: 2 }));
    let e = load_err(|m| m.observation[1].lo = 5.0);
    assert_eq!(e, inv(Part::Observation, 1, Problem::Range { index: 1 }));
    let e = load_err(|m| m.action[0].centre = 0.5);
    assert_eq!(e, inv(Part::Action, 0, Problem::Range { index: 0 }));
    let e = load_err(|m| {
        m.observation.pop();
    });
    assert_eq!(e, inv(Part::Observation, 0, Problem::Len { tensor: Tensor::Entries, expected: 6, found: 5 }));
    let e = load_err(|m| m.latent_scale = 0.0);
    assert_eq!(e, inv(Part::LatentScale, 0, Problem::NotFinite { index: 0 }));
    // Observation keys that do not add up to the observation width.
    let e = load_err(|m| m.obs_keys[1].1 = 2);
    assert_eq!(e, inv(Part::ObsKeys, 0, Problem::OutDim { expected: 6, found: 5 }));
}

#[test]
fn config_and_bank_errors() {
    // k larger than the bank.
    let e = load_err(|m| {
        m.header.config.knn_k = 30;
    });
    assert_eq!(e, inv(Part::KnnK, 0, Problem::TooLarge { value: 30, max: 16 }));
    let e = load_err(|m| {
        m.bank_count = 2;
        m.header.bank_size = 2;
        m.bank_vectors.truncate(foresight_core::kernels::weights_len(2, 8));
        m.bank_sums.truncate(2);
        m.bank_inv_norm.truncate(2);
    });
    assert_eq!(e, inv(Part::KnnK, 0, Problem::TooLarge { value: 3, max: 2 }));
    // Header bank size != payload bank.
    let e = load_err(|m| m.header.bank_size = 23);
    assert_eq!(e, inv(Part::Bank, 0, Problem::Len { tensor: Tensor::Entries, expected: 23, found: 24 }));
    let e = load_err(|m| m.bank_inv_norm.push(1));
    assert_eq!(e, inv(Part::Bank, 0, Problem::Len { tensor: Tensor::InvNorm, expected: 24, found: 25 }));
    // An inverse norm of 2^31 or more (the stored form never has one; SIMD multiplies them signed).
    let e = load_err(|m| m.bank_inv_norm[3] = 1 << 31);
    assert_eq!(e, inv(Part::Bank, 0, Problem::TooLarge { value: 1 << 31, max: i32::MAX as u32 }));
    // Gate: K > P, P beyond capacity; look-ahead beyond the horizon or the window, zero futures,
    // zero horizon; a smoothing window beyond capacity; a NaN threshold.
    let config_errors: [(fn(&mut MonitorConfig), Part, Problem); 8] = [
        (|c| c.gate_count = 4, Part::Gate, Problem::TooLarge { value: 4, max: 3 }),
        (|c| c.gate_window = 65, Part::Gate, Problem::TooLarge { value: 65, max: 64 }),
        (|c| c.gate_count = 0, Part::Gate, Problem::TooSmall { value: 0, min: 1 }),
        (|c| c.classifier_lookahead = 5, Part::Lookahead, Problem::TooLarge { value: 5, max: 4 }),
        (|c| c.futures = 0, Part::Futures, Problem::TooSmall { value: 0, min: 1 }),
        (|c| c.horizon = 0, Part::Horizon, Problem::TooSmall { value: 0, min: 1 }),
        (|c| c.ood_smoothing = 17, Part::Smoothing, Problem::TooLarge { value: 17, max: 16 }),
        (|c| c.failure_threshold = f32::NAN, Part::Thresholds, Problem::NotFinite { index: 0 }),
    ];
    for (i, (edit, part, problem)) in config_errors.into_iter().enumerate() {
        assert_eq!(load_err(|m| edit(&mut m.header.config)), inv(part, 0, problem), "config edit {i}");
    }
    // Header dims that disagree with the payload.
    let e = load_err(|m| m.header.dims.latent = 9);
    assert!(matches!(e, LoadError::Invalid { part: Part::Encoder, .. }), "{e:?}");
}

#[test]
fn caller_limits_are_enforced() {
    let bytes = bundle(&tiny(12));
    let few = Limits { max_futures: 4, ..Limits::HOST };
    assert_eq!(
        Bundle::load_with_limits(&bytes, &few).unwrap_err(),
        inv(Part::Futures, 0, Problem::TooLarge { value: 5, max: 4 })
    );
    let narrow = Limits { max_width: 8, ..Limits::HOST };
    assert!(matches!(
        Bundle::load_with_limits(&bytes, &narrow).unwrap_err(),
        LoadError::Invalid { problem: Problem::TooLarge { .. }, .. }
    ));
    let b = Bundle::load(&bytes).unwrap();
    let need = Monitor::scratch_bytes(&b);
    let small = Limits { max_scratch_bytes: need - 1, ..Limits::HOST };
    assert!(matches!(
        Bundle::load_with_limits(&bytes, &small).unwrap_err(),
        LoadError::Invalid { part: Part::Scratch, .. }
    ));
    assert!(Bundle::load_with_limits(&bytes, &Limits { max_scratch_bytes: need, ..Limits::HOST }).is_ok());
}

/// Random payload corruption behind a *correct* CRC (the CRC protects against accidents, not
/// against a wrong exporter): load must return, never panic, and whatever it accepts must run.
#[test]
fn corrupted_payloads_with_valid_crcs_never_panic() {
    use foresight_core::format::write_bundle;
    let m = tiny(13);
    let bytes = bundle(&m);
    let hlen = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
    let start = payload_offset(hlen);
    let payload = bytes[start..].to_vec();
    let header = m.header;
    let d = m.header.dims;
    let mut rng = common::Rng(99);
    let (mut accepted, mut rejected) = (0, 0);
    for iter in 0..600 {
        let mut p = payload.clone();
        let flips = if iter % 3 == 0 { 1 + rng.int(0, 6) as usize } else { 1 };
        for _ in 0..flips {
            let i = rng.int(0, p.len() as i64 - 1) as usize;
            p[i] = rng.int(0, 255) as u8;
        }
        let mut out = vec![0u8; bytes.len()];
        write_bundle(&header, &p, &mut out).unwrap();
        let out = aligned(&out);
        match Bundle::load(&out) {
            // Running the tick on every accepted bundle is slow in debug: every fourth.
            Ok(_) if iter % 4 != 0 => accepted += 1,
            Ok(b) => {
                accepted += 1;
                let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
                let mut mon = Monitor::new(&b, &mut mem).unwrap();
                for t in 0..5 {
                    let (o, a) = common::inputs(&d, t, 0.0);
                    let _ = mon.step(&o, &a);
                }
            }
            Err(_) => rejected += 1,
        }
    }
    // Most single-byte changes hit weights (still valid); the rest must be caught.
    assert!(accepted > 50 && rejected > 50, "accepted {accepted}, rejected {rejected}");
}

#[test]
fn bundle_len_is_exact_whatever_the_header_said_about_the_payload() {
    use foresight_core::format::{Dims, Header, bundle_len, write_bundle};
    // A header whose payload fields are still zero (one-byte varints), and payloads whose real
    // length and CRC encode longer: the padding after the header moves with them.
    let header = Header {
        format_version: FORMAT_VERSION,
        dims: Dims { obs: 26, ..TestDims::CONTROLLER.header_dims() },
        config: MonitorConfig::default(),
        bank_size: 4096,
        payload_len: 0,
        payload_crc: 0,
    };
    for len in [0usize, 1, 127, 128, 16_383, 16_384, 1_696_000] {
        let payload: Vec<u8> = (0..len).map(|i| (i * 31 % 251) as u8).collect();
        let mut out = vec![0u8; len + MAX_HEADER_LEN + 32];
        let n = write_bundle(&header, &payload, &mut out).unwrap();
        assert_eq!(bundle_len(&header, &payload).unwrap(), n, "payload of {len} bytes");
        let mut exact = vec![0u8; n];
        assert_eq!(write_bundle(&header, &payload, &mut exact).unwrap(), n);
    }
}
