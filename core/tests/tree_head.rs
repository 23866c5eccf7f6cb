//! The tree head (`format::FailureTrees`): a bundle with one votes by its trees over the same
//! view cells the host reads through `Monitor::tree_view` (the whole real history, then the
//! imagined pairs of the classifier's window, then the real history's quantized observations),
//! identically on every kernel path, and a malformed head is refused at load.

mod common;

use common::{Rng, TestDims, bundle, inputs, random_model, test_config};
use foresight_core::bundle::{Bundle, LoadError, Part, Problem, Tensor};
use foresight_core::format::NO_CELL;
use foresight_core::kernels::Kernels;
use foresight_core::monitor::{Monitor, Reason, Untrusted};
use foresight_export::quantize::{QTrees, QuantModel, TreeNode, freeze_trees};

/// A random tree of `depth` levels over view cells `0..cells` (some single cells, some
/// differences), thresholds in the cells' typical range, leaves in `[-1, 1]`; a shallow leaf now
/// and then so that the padding is exercised.
fn random_tree(rng: &mut Rng, depth: u32, cells: u32) -> Vec<TreeNode> {
    fn grow(rng: &mut Rng, nodes: &mut Vec<TreeNode>, level: u32, depth: u32, cells: u32) -> usize {
        let at = nodes.len();
        if level == depth || (level > 0 && rng.int(0, 5) == 0) {
            nodes.push(TreeNode::Leaf(rng.float(-1.0, 1.0)));
            return at;
        }
        nodes.push(TreeNode::Leaf(0.0));
        let a = rng.int(0, i64::from(cells) - 1) as u32;
        let b = if rng.int(0, 1) == 0 { NO_CELL } else { rng.int(0, i64::from(cells) - 1) as u32 };
        let threshold = rng.int(-40, 40) as i32;
        let left = grow(rng, nodes, level + 1, depth, cells);
        let right = grow(rng, nodes, level + 1, depth, cells);
        nodes[at] = TreeNode::Split { a, b, threshold, left, right };
        at
    }
    let mut nodes = Vec::new();
    grow(rng, &mut nodes, 0, depth, cells);
    nodes
}

/// Real pairs of the view: the history's capacity `max(H, W - C, view history)`.
fn view_real(m: &QuantModel) -> usize {
    let d = &m.header.dims;
    let c = usize::from(m.header.config.classifier_lookahead);
    usize::from(d.history).max(usize::from(d.classifier_window) - c).max(m.failure_trees.history as usize)
}

/// Pair cells of the view: `(R + C) (E + A)`; the observation cells follow them.
fn view_pair_cells(m: &QuantModel) -> usize {
    let d = &m.header.dims;
    let c = usize::from(m.header.config.classifier_lookahead);
    (view_real(m) + c) * (d.latent as usize + d.action as usize)
}

fn view_cells(m: &QuantModel) -> usize {
    view_pair_cells(m) + view_real(m) * m.header.dims.obs as usize
}

/// The observation as the core quantizes it (`floor((v - centre) / scale + 1/2)`, clamped).
fn quantized(m: &QuantModel, o: &[f32]) -> Vec<i8> {
    let q = |(v, f): (&f32, &foresight_core::format::InputQuant)| {
        ((v - f.centre) * f.inv_scale + 0.5).clamp(-127.0, 127.0).floor() as i8
    };
    o.iter().zip(&m.observation).map(q).collect()
}

fn with_trees(seed: u64, futures: u16) -> QuantModel {
    let mut cfg = test_config(seed);
    cfg.futures = futures;
    let mut m = random_model(&TestDims::TINY, cfg, seed);
    let mut rng = Rng(seed);
    let cells = view_cells(&m) as u32;
    let trees: Vec<_> = (0..24).map(|_| random_tree(&mut rng, 4, cells)).collect();
    m.failure_trees = freeze_trees(&trees, 0.0, None).unwrap();
    m
}

#[test]
fn the_trees_vote_on_the_cells_the_view_shows() {
    let m = with_trees(7, 6);
    let bytes = bundle(&m);
    let b = Bundle::load(&bytes).unwrap();
    let d = b.header().dims;
    let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut mon = Monitor::new(&b, &mut mem).unwrap();
    let mut view = vec![0i8; view_cells(&m)];
    let (mut scored, mut votes, mut futures) = (0, 0u32, 0u32);
    for t in 0..40 {
        let (o, a) = inputs(&d, t, 0.3);
        let v = mon.step(&o, &a);
        if v.reason == Reason::WarmingUp {
            assert!(!mon.tree_view(0, &mut view), "nothing scored yet at tick {t}");
            continue;
        }
        scored += 1;
        let expected = (0..6)
            .filter(|&f| {
                assert!(mon.tree_view(f, &mut view));
                m.failure_trees.logit_q16(|k| i32::from(view[k as usize])) > 0
            })
            .count() as u32;
        assert_eq!(v.failure_votes, expected, "tick {t}");
        votes += v.failure_votes;
        futures += 6;
    }
    assert!(scored > 20);
    assert!(0 < votes && votes < futures, "the trees split the futures: {votes} of {futures}");
    assert!(!mon.tree_view(6, &mut view), "there are 6 futures");
    assert!(!mon.tree_view(0, &mut view[1..]), "a short buffer");
    // An untrusted input scores nothing: no view until the next scored tick.
    let (mut o, a) = inputs(&d, 40, 0.3);
    o[0] = f32::NAN;
    assert_eq!(mon.step(&o, &a).untrusted, Untrusted::Observation(0));
    assert!(!mon.tree_view(0, &mut view));
}

#[test]
fn the_view_s_real_pairs_are_the_whole_history_sliding_a_pair_a_tick() {
    let m = with_trees(11, 3);
    let bytes = bundle(&m);
    let b = Bundle::load(&bytes).unwrap();
    let d = b.header().dims;
    let (real, pair) = (view_real(&m), d.latent as usize + d.action as usize);
    // TINY's history (4) is longer than the classifier window's real part (6 - 3): the view
    // reaches a pair further back than the window does.
    assert_eq!((real, usize::from(d.classifier_window) - 3), (4, 3));
    let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut mon = Monitor::new(&b, &mut mem).unwrap();
    let (mut before, mut now) = (vec![0i8; view_cells(&m)], vec![0i8; view_cells(&m)]);
    let (mut compared, mut have) = (0, false);
    for t in 0..30 {
        let (o, a) = inputs(&d, t, 0.7);
        if mon.step(&o, &a).reason == Reason::WarmingUp {
            continue;
        }
        assert!(mon.tree_view(0, &mut now));
        if have {
            // Pair j now was pair j + 1 a tick ago, for every real pair but the present.
            assert_eq!(now[..(real - 1) * pair], before[pair..real * pair], "tick {t}");
            // Every future shares the real pairs.
            let mut other = vec![0i8; view_cells(&m)];
            assert!(mon.tree_view(2, &mut other));
            assert_eq!(other[..real * pair], now[..real * pair]);
            compared += 1;
        }
        before.copy_from_slice(&now);
        have = true;
    }
    assert!(compared > 20, "{compared} ticks compared");
}

#[test]
fn a_longer_view_history_starts_at_the_episode_s_first_pair_and_is_the_same_history() {
    let short = with_trees(12, 3);
    let mut long = short.clone();
    long.failure_trees.history = 9;
    let (bs, bl) = (bundle(&short), bundle(&long));
    let (bs, bl) = (Bundle::load(&bs).unwrap(), Bundle::load(&bl).unwrap());
    let d = bl.header().dims;
    let pair = d.latent as usize + d.action as usize;
    assert_eq!((view_real(&short), view_real(&long), bl.shape().history_capacity), (4, 9, 9));
    assert!(Monitor::scratch_bytes(&bl) > Monitor::scratch_bytes(&bs));
    let (mut ms, mut ml) = (vec![0u8; Monitor::scratch_bytes(&bs)], vec![0u8; Monitor::scratch_bytes(&bl)]);
    let (mut ms, mut ml) = (Monitor::new(&bs, &mut ms).unwrap(), Monitor::new(&bl, &mut ml).unwrap());
    let (mut vs, mut vl) = (vec![0i8; view_cells(&short)], vec![0i8; view_cells(&long)]);
    let mut first = Vec::new();
    for episode in 0..2 {
        for t in 0..20 {
            let (o, a) = inputs(&d, t + 50 * episode, 0.4);
            let (s, l) = (ms.step(&o, &a), ml.step(&o, &a));
            // The networks read the same last pairs: the verdicts differ only by the trees' votes
            // (the same trees, over cells that index another view), never in the OOD test.
            assert_eq!(
                (s.reason == Reason::WarmingUp, s.ood_score),
                (l.reason == Reason::WarmingUp, l.ood_score)
            );
            if s.reason == Reason::WarmingUp {
                continue;
            }
            assert!(ms.tree_view(1, &mut vs) && ml.tree_view(1, &mut vl));
            // The last 4 real pairs and the imagined ones are the short view's.
            let (ps, pl) = (view_pair_cells(&short), view_pair_cells(&long));
            assert_eq!(vl[5 * pair..pl], vs[..ps], "episode {episode}, tick {t}");
            // So are the last 4 observations.
            let obs = d.obs as usize;
            assert_eq!(vl[pl + 5 * obs..], vs[ps..], "episode {episode}, tick {t}");
            // Pairs older than the episode's t + 1 read its first pair.
            let held = t + 1;
            if t == 3 {
                first = vl[(9 - held) * pair..(10 - held) * pair].to_vec();
            }
            for j in 0..9usize.saturating_sub(held) {
                assert_eq!(vl[j * pair..(j + 1) * pair], first[..], "episode {episode}, tick {t}, pair {j}");
            }
        }
        ms.reset();
        ml.reset();
    }
}

#[test]
fn the_view_s_observation_cells_are_the_quantized_history_from_the_episode_s_first() {
    let mut m = with_trees(13, 3);
    m.failure_trees.history = 7;
    let b = bundle(&m);
    let b = Bundle::load(&b).unwrap();
    let d = b.header().dims;
    let (real, obs, pairs) = (view_real(&m), d.obs as usize, view_pair_cells(&m));
    assert_eq!((real, b.shape().view_cells), (7, view_cells(&m)));
    let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
    let mut mon = Monitor::new(&b, &mut mem).unwrap();
    let (mut view, mut other) = (vec![0i8; view_cells(&m)], vec![0i8; view_cells(&m)]);
    let mut scored = 0;
    for episode in 0..2 {
        let mut seen: Vec<Vec<i8>> = Vec::new();
        for t in 0..20 {
            let (o, a) = inputs(&d, t + 30 * episode, 0.6);
            seen.push(quantized(&m, &o));
            if mon.step(&o, &a).reason == Reason::WarmingUp {
                continue;
            }
            assert!(mon.tree_view(0, &mut view) && mon.tree_view(2, &mut other));
            // Step j of the view is the episode's step t - (R - 1 - j), or its first.
            for j in 0..real {
                let at = (t + 1 + j).saturating_sub(real);
                let cells = &view[pairs + j * obs..pairs + (j + 1) * obs];
                assert_eq!(cells, &seen[at][..], "episode {episode}, tick {t}, step {j}");
            }
            // Every future shares them.
            assert_eq!(view[pairs..], other[pairs..]);
            scored += 1;
        }
        mon.reset();
    }
    assert!(scored > 30, "{scored} ticks scored");
    // A split on an observation cell is loaded and voted on; one past them is refused.
    let cells = view_cells(&m) as u32;
    let mut on_obs = m.clone();
    on_obs.failure_trees.cells[0] = cells - 1;
    assert!(Bundle::load(&bundle(&on_obs)).is_ok());
    on_obs.failure_trees.cells[0] = cells;
    assert!(Bundle::load(&bundle(&on_obs)).is_err());
}

#[test]
fn the_tree_head_votes_alike_on_every_kernel_path() {
    let m = with_trees(8, 40);
    let bytes = bundle(&m);
    let b = Bundle::load(&bytes).unwrap();
    let d = b.header().dims;
    let verdicts = |k: Kernels| {
        let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
        let mut mon = Monitor::new(&b, &mut mem).unwrap();
        mon.set_kernels(k);
        (0..30)
            .map(|t| {
                let (o, a) = inputs(&d, t, 1.1);
                mon.step(&o, &a).to_bytes()
            })
            .collect::<Vec<_>>()
    };
    let scalar = verdicts(Kernels::Scalar);
    for k in Kernels::available() {
        assert_eq!(verdicts(k), scalar, "{}", k.name());
    }
}

#[test]
fn a_bundle_without_trees_still_votes_with_its_classifier() {
    let mut m = with_trees(9, 6);
    let with = bundle(&m);
    m.failure_trees = QTrees::default();
    let without = bundle(&m);
    let run = |bytes: &[u8]| {
        let b = Bundle::load(bytes).unwrap();
        assert_eq!(b.shape().trees > 0, bytes.len() == with.len());
        let d = b.header().dims;
        let mut mem = vec![0u8; Monitor::scratch_bytes(&b)];
        let mut mon = Monitor::new(&b, &mut mem).unwrap();
        (0..30).map(|t| inputs(&d, t, 0.0)).map(|(o, a)| mon.step(&o, &a).failure_votes).collect::<Vec<_>>()
    };
    assert_ne!(run(&with), run(&without), "the trees, not the classifier, voted");
}

#[test]
fn a_malformed_tree_head_is_refused() {
    let good = with_trees(10, 6);
    let cells = view_cells(&good) as u32;
    let load = |m: &QuantModel| Bundle::load(&bundle(m)).map(|_| ()).err();
    let invalid = |problem| Some(LoadError::Invalid { part: Part::FailureTrees, index: 0, problem });
    assert_eq!(load(&good), None);

    let mut m = good.clone();
    m.failure_trees.cells[0] = cells;
    assert_eq!(load(&m), invalid(Problem::TooLarge { value: cells, max: cells - 1 }), "a cell past the view");
    let mut m = good.clone();
    m.failure_trees.cells[0] = NO_CELL;
    assert!(load(&m).is_some(), "a split's first cell must be a cell");
    let mut m = good.clone();
    m.failure_trees.thresholds.pop();
    let splits = 15 * 24;
    assert_eq!(
        load(&m),
        invalid(Problem::Len { tensor: Tensor::Thresholds, expected: splits, found: splits - 1 })
    );
    let mut m = good.clone();
    m.failure_trees.leaves[3] = 1 << 25;
    assert_eq!(
        load(&m),
        Some(LoadError::Invalid {
            part: Part::FailureTrees,
            index: 3,
            problem: Problem::TooLarge { value: 1 << 25, max: 1 << 24 },
        })
    );
    let mut m = good.clone();
    m.failure_trees.bias = -(1 << 25);
    assert_eq!(load(&m), invalid(Problem::TooLarge { value: 1 << 25, max: 1 << 24 }));
    // A view history past the format's bound.
    let mut m = good.clone();
    m.failure_trees.history = 257;
    assert_eq!(load(&m), invalid(Problem::TooLarge { value: 257, max: 256 }));
    // One tree of depth 11, one deeper than the format allows.
    let mut m = good.clone();
    m.failure_trees = QTrees {
        history: 0,
        depth: 11,
        cells: vec![0; 2 * 2047],
        thresholds: vec![0; 2047],
        leaves: vec![0; 2048],
        bias: 0,
    };
    assert_eq!(load(&m), invalid(Problem::TooLarge { value: 11, max: 10 }));
}
