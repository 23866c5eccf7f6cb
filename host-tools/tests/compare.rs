//! `foresight compare` end to end on a small synthetic set: every method is scored, and the
//! monitor's thresholds follow the one rule (alpha, the failure logit's offset, beta and K of P,
//! all from validation episodes) and are the ones its saved bundle carries; the tree head's
//! bundle carries its trees; every pooled IOU has a bootstrap interval, every method is paired
//! with the tree head and every monitor row with the strongest plain classifier, every row's
//! alarms are in the alarms file, and every alarm step is placed once (window, earlier, other,
//! human).

use foresight_host::baselines::thresholds::{FAILURE_LOGIT_OFFSETS, FIRST_TEST_SHARES};
use foresight_host::baselines::{
    CompareOptions, MONITOR_PREFIX, PAIRED_REFERENCE, PLAIN_MARK, nets::Fit, run_compare,
};
use foresight_host::train::TrainConfig;
use foresight_host::train::synthetic::{self, SyntheticSpec};

#[test]
fn the_monitor_keeps_the_rule_with_both_tests_and_its_bundle_carries_the_choice() {
    let spec = SyntheticSpec { episodes: 16, ..SyntheticSpec::SMALL };
    let out = std::env::temp_dir().join(format!("foresight-compare-{}", std::process::id()));
    let rate = 0.05;
    // One failed deployment nobody stepped into: no method but ThriftyDAgger may learn from it.
    let mut train_data = synthetic::dataset(&spec);
    let mut stalled = train_data.episodes[train_data.episodes.len() - 1].clone();
    stalled.action_modes.fill(foresight_host::data::action_mode::ROBOT);
    stalled.classes.fill(foresight_host::data::StepClass::Normal);
    stalled.success = false;
    train_data.episodes.push(stalled);
    let unhelped = train_data.episodes.iter().filter(|e| e.unhelped_failure()).count();
    assert!(unhelped >= 1);
    let opts = CompareOptions {
        train_data,
        test_data: synthetic::dataset(&SyntheticSpec { seed: 99, ..spec }),
        out: out.clone(),
        model_dir: None,
        train: TrainConfig { val_fraction: 0.3, ..TrainConfig::tiny() },
        rate,
        float_episodes: Some(0),
        baseline_fit: Fit { epochs: 2, batches_per_epoch: 4, ..Fit::default() },
        pato_samples: 4,
        stalls: None,
        progress: false,
    };
    let (text, c) = run_compare(&opts).expect("compare runs");
    assert_eq!(c.left_out_episodes, unhelped, "{text}");
    assert_eq!(c.train_episodes + c.val_episodes + unhelped, opts.train_data.episodes.len());
    assert!(text.contains(&format!("; {unhelped} failed episodes nobody stepped into left out")), "{text}");
    for method in [
        "Foresight int8",
        "Foresight int8, tree head",
        "Foresight int8, tree head, failure only",
        "Foresight int8, tree head without imagination",
        "window classifier",
        "lag trees",
        "tree head, imagined futures",
        "tree head, no imagination",
        "ThriftyDAgger",
        "PATO",
        "MoMaRT",
        "alarm on every step",
    ] {
        assert!(c.by_rule.iter().any(|r| r.method.starts_with(method)), "{method} missing:\n{text}");
    }
    let g = c.gate;
    assert!(FAILURE_LOGIT_OFFSETS.contains(&g.logit_offset));
    // The gate was judged on the verdict it deploys: its validation rate is the verdict's.
    let verdict = &c.by_rule[0];
    assert_eq!(verdict.method, "Foresight int8");
    assert_eq!(verdict.val_nominal_rate, Some(g.nominal_rate), "{text}");
    let ood = c.by_rule.iter().find(|r| r.method == "Foresight int8, OOD only").unwrap();
    assert!(FIRST_TEST_SHARES.contains(&c.ood_share));
    assert!(ood.val_nominal_rate.unwrap() <= c.ood_share * rate + 1e-9, "{text}");
    // The saved bundle carries alpha, beta, K and P as calibrated.
    let bytes = std::fs::read(out.join("monitor.fsb")).unwrap();
    let aligned = foresight_export::AlignedBytes::new(&bytes);
    let bundle = foresight_core::bundle::Bundle::load(aligned.as_slice()).expect("the bundle loads");
    let cfg = bundle.config();
    assert_eq!(
        (cfg.ood_threshold, cfg.failure_threshold, cfg.gate_count, cfg.gate_window),
        (c.ood_threshold, g.beta, g.k, g.p)
    );
    // The tree head's bundle votes with its trees, as deep as they were grown.
    let bytes = std::fs::read(out.join("monitor_trees.fsb")).unwrap();
    let aligned = foresight_export::AlignedBytes::new(&bytes);
    let trees = foresight_core::bundle::Bundle::load(aligned.as_slice()).expect("the tree bundle loads");
    assert!(trees.shape().trees > 0 && trees.shape().tree_depth == 6, "{:?}", trees.shape());
    // Its core keeps the view's 61 real pairs (lags up to 60), longer than the networks' history.
    assert_eq!(trees.shape().history_capacity, foresight_host::tree_head::VIEW_HISTORY as usize);
    assert!(bundle.shape().history_capacity < trees.shape().history_capacity);
    // Every pooled IOU has its bootstrap interval around it, and every other method is paired
    // with the tree head over the same test episodes.
    for r in c.by_rule.iter().filter(|r| r.iou_pooled.is_some()) {
        let (iou, i) = (r.iou_pooled.unwrap(), r.iou_pooled_interval.expect("an interval"));
        assert!(i.lo <= iou && iou <= i.hi, "{}: {iou} outside {i:?}", r.method);
    }
    for r in c.by_rule.iter().filter(|r| r.dci_pooled.is_some()) {
        let (dci, i) = (r.dci_pooled.unwrap(), r.dci_pooled_interval.expect("a DCI interval"));
        assert!(i.lo <= dci && dci <= i.hi, "{}: DCI {dci} outside {i:?}", r.method);
    }
    assert_eq!(c.paired.len(), c.by_rule.len() - 1, "{text}");
    let always = c.paired.iter().find(|p| p.method == "alarm on every step").unwrap();
    let head = c.by_rule.iter().find(|r| r.method == PAIRED_REFERENCE).unwrap();
    let every = c.by_rule.iter().find(|r| r.method == "alarm on every step").unwrap();
    assert_eq!(always.difference, every.iou_pooled.zip(head.iou_pooled).map(|(x, y)| x - y));
    assert_eq!(always.dci_difference, every.dci_pooled.zip(head.dci_pooled).map(|(x, y)| x - y));
    assert!(always.dci_interval.is_some(), "{text}");
    assert!(text.contains(&format!("minus {PAIRED_REFERENCE}'s")), "{text}");
    // Each monitor row is paired with the plain classifier that scored highest on the test
    // episodes, the hardest for it, the same way.
    let plain = c.plain_reference.as_deref().expect("a plain classifier ran");
    let row_of = |name: &str| c.by_rule.iter().find(|r| r.method == name).unwrap();
    let reference = row_of(plain);
    let plains: Vec<_> = c.by_rule.iter().filter(|r| r.method.ends_with(PLAIN_MARK)).collect();
    assert_eq!(plains.len(), 2, "{text}");
    assert!(plains.iter().all(|r| r.iou_pooled <= reference.iou_pooled), "{text}");
    let monitors: Vec<_> =
        c.by_rule.iter().filter(|r| r.method.starts_with(MONITOR_PREFIX)).map(|r| &r.method).collect();
    assert_eq!(c.paired_plain.iter().map(|p| &p.method).collect::<Vec<_>>(), monitors, "{text}");
    let b = foresight_host::metrics::Bootstrap::default();
    for p in &c.paired_plain {
        let r = row_of(&p.method);
        assert_eq!(p.difference, r.iou_pooled.zip(reference.iou_pooled).map(|(x, y)| x - y));
        assert!(p.interval.is_some() && p.dci_interval.is_some(), "{}", p.method);
        assert_eq!(p.interval, b.pooled_iou_difference(&r.counts, &reference.counts), "{}", p.method);
        assert_eq!(p.dci_interval, b.pooled_dci_difference(&r.dci_counts, &reference.dci_counts));
    }
    assert!(text.contains(&format!("minus {plain}'s")), "{text}");
    // The alarms file holds every row's test alarms: a column each, at the row's alarm rate.
    let csv = std::fs::read_to_string(out.join("alarms_by_rule.csv")).unwrap();
    let fields = |line: &str| -> Vec<String> {
        let (mut out, mut cell, mut quoted) = (Vec::new(), String::new(), false);
        for ch in line.chars() {
            match ch {
                '"' => quoted = !quoted,
                ',' if !quoted => out.push(std::mem::take(&mut cell)),
                _ => cell.push(ch),
            }
        }
        out.push(cell);
        out
    };
    let mut lines = csv.lines();
    let header = fields(lines.next().unwrap());
    let cells: Vec<Vec<String>> = lines.map(fields).collect();
    let eps = &opts.test_data.episodes;
    let at: Vec<(usize, usize)> =
        eps.iter().enumerate().flat_map(|(e, ep)| (0..ep.len()).map(move |t| (e, t))).collect();
    assert_eq!(cells.len(), at.len());
    assert_eq!(header.len(), 4 + c.by_rule.len());
    for (l, &(e, t)) in cells.iter().zip(&at) {
        assert_eq!((l[0].as_str(), l[1].parse::<usize>().unwrap()), (eps[e].name.as_str(), t));
    }
    for (j, r) in c.by_rule.iter().enumerate() {
        assert_eq!(header[4 + j], r.method);
        // Each cell is the row's alarm at that episode and step, and the column keeps its rate.
        assert!(cells.iter().zip(&at).all(|(l, &(e, t))| l[4 + j] == (r.flags[e][t] as u8).to_string()));
        let alarms = cells.iter().filter(|l| l[4 + j] == "1").count();
        assert_eq!(alarms as f64 / cells.len() as f64, r.test_alarm_rate, "{}", r.method);
    }
    // Every row counts the same takeovers; alarming on every step asks before each of them, its
    // alarm run starting at the episode's first step.
    let takeovers = every.lead.interventions;
    assert!(takeovers > 0 && c.by_rule.iter().all(|r| r.lead.interventions == takeovers), "{text}");
    assert!(c.by_rule.iter().all(|r| r.lead.anticipated <= takeovers));
    assert_eq!(every.lead.anticipated, takeovers, "{text}");
    assert!(text.contains(&format!("{takeovers}/{takeovers}")), "{text}");
    // The tree head's verdict row is its failure prediction (OOD or gated failure); its "every
    // request" row is what the bundle tells the controller, an untrusted input included: both as
    // the saved test verdicts count them.
    let saved = foresight_host::shadow::read_csv(&out.join("verdicts_int8_trees.csv")).unwrap();
    let rate_of = |source| {
        let flags: Vec<Vec<bool>> = saved.iter().map(|v| v.flags(source)).collect();
        foresight_host::baselines::thresholds::alarm_rate(&flags)
    };
    let row = |name: &str| c.by_rule.iter().find(|r| r.method == name).unwrap().test_alarm_rate;
    use foresight_host::shadow::AlarmSource;
    assert_eq!(row(PAIRED_REFERENCE), rate_of(AlarmSource::Prediction), "{text}");
    assert_eq!(row(&format!("{PAIRED_REFERENCE}, every request")), rate_of(AlarmSource::Verdict), "{text}");
    assert!(rate_of(AlarmSource::Verdict) >= rate_of(AlarmSource::Prediction));
    // Every row's alarm steps fall somewhere, once; alarming on every step hits every
    // pre-intervention step and every human one.
    let test = &opts.test_data.episodes;
    let steps: usize = test.iter().map(|e| e.len()).sum();
    let count = |pred: &dyn Fn(&foresight_host::data::Episode, usize) -> bool| {
        test.iter().map(|e| (0..e.len()).filter(|&t| pred(e, t)).count()).sum::<usize>()
    };
    for r in &c.by_rule {
        let a = r.alarm_steps;
        let alarms = (r.test_alarm_rate * steps as f64).round() as usize;
        assert_eq!(a.hits + a.early + a.other + a.human, alarms, "{}: {a:?}", r.method);
    }
    let pre = count(&|e, t| e.classes[t] == foresight_host::data::StepClass::PreIntervention);
    let human = count(&|e, t| e.action_modes[t] != foresight_host::data::action_mode::ROBOT);
    assert!(pre > 0 && human > 0);
    assert_eq!((every.alarm_steps.hits, every.alarm_steps.human), (pre, human), "{text}");
    assert!(text.contains("earlier in a run of alarms that lasts until the takeover"), "{text}");
    let _ = std::fs::remove_dir_all(&out);
}
