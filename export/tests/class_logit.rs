//! Lowering one class's logit in the exported head: the int8 bias moves that row by the offset
//! (to within one output step), leaves the other rows alone, and the float model agrees.

mod common;

use foresight_export::{ExportOptions, ModelDims, build_bank, export};

const DIMS: ModelDims = ModelDims {
    obs_dim: 8,
    action_dim: 3,
    latent_dim: 8,
    encoder_hidden: 32,
    encoder_layers: 1,
    history: 10,
    z_dim: 4,
    prior_modes: 3,
    prior_hidden: 32,
    decoder_hidden: 32,
    decoder_blocks: 1,
    policy_hidden: 32,
    policy_layers: 1,
    policy_modes: 2,
    classifier_hidden: 16,
    classifier_layers: 1,
    classifier_head_hidden: 16,
    classifier_window: 10,
};

#[test]
fn lowering_a_class_logit_moves_only_its_row() {
    let mut model = common::exercised_model(&DIMS, 3);
    let data = common::random_walks(&model, 2, 40, 9);
    common::balance_classifier(&mut model, &data);
    let demo = common::latents(&model, &data);
    let bank = build_bank(&demo, model.latent_dim, 256);
    let opts = ExportOptions { parity: None, ..ExportOptions::default() };
    let out = export(&model, &data, &bank.vectors, &opts).expect("export");

    let head = out.quantized.classifier_head.last().unwrap().clone();
    let mut lowered = out.quantized.clone();
    // Twenty output steps: inside the calibrated logit range, so that rows move rather than clamp.
    let step = head.out_scales[1];
    let delta = 20.0 * step;
    let steps = lowered.lower_class_logit(1, delta).expect("class 1 exists");
    assert!(steps > 0, "an offset of {delta} is at least one bias step");
    let new_head = lowered.classifier_head.last().unwrap();
    assert_eq!(new_head.bias[0], head.bias[0]);
    assert_eq!(new_head.bias[2], head.bias[2]);
    assert_eq!(new_head.bias[1], head.bias[1] - steps);
    // The bundle still builds and loads.
    let bytes = lowered.to_bundle().expect("bundle");
    let aligned = foresight_export::AlignedBytes::new(&bytes);
    foresight_core::bundle::Bundle::load(aligned.as_slice()).expect("the lowered bundle loads");

    // On inputs across the head's range: row 1 falls by delta to within one output step (or
    // stays clamped at the bottom), rows 0 and 2 are unchanged.
    let mut moved = 0;
    for k in 0..64 {
        let x: Vec<f32> = (0..head.in_dim)
            .map(|j| head.in_offsets[j] + head.in_scales[j] * (((k * 37 + j * 11) % 128) as f32))
            .collect();
        let (y0, y1) = (head.run_float(&x), new_head.run_float(&x));
        assert_eq!((y0[0], y0[2]), (y1[0], y1[2]));
        let bottom = -128.0 * step;
        if y1[1] > bottom + 0.5 * step {
            assert!(((y0[1] - y1[1]) - delta).abs() <= 1.01 * step, "row 1: {} -> {}", y0[1], y1[1]);
            moved += 1;
        }
    }
    assert!(moved > 0, "some input keeps row 1 off its clamp");

    assert_eq!(lowered.lower_class_logit(3, 1.0), None);
    assert_eq!(lowered.lower_class_logit(1, f32::NAN), None);
    let mut float = model.clone();
    assert!(float.lower_class_logit(1, delta));
    let (a, b) = (model.classifier.head.last().unwrap(), float.classifier.head.last().unwrap());
    assert_eq!(b.bias[1], a.bias[1] - delta);
    assert_eq!((b.bias[0], b.bias[2]), (a.bias[0], a.bias[2]));
    assert!(!float.lower_class_logit(5, 1.0));
}
