//! Cross-crate round trip on a tiny configuration: built-in task -> HDF5 -> train -> export ->
//! load in the core -> shadow every step -> CSV -> metrics.

use foresight_core::monitor::Reason;
use foresight_host::data::hdf5;
use foresight_host::data::keys::Feed;
use foresight_host::pipeline::{concat, export_from_dataset};
use foresight_host::policy::ModeRule;
use foresight_host::rounds::{self, Asker, BuiltinTask, Robot, Task};
use foresight_host::shadow::{self, AlarmSource};
use foresight_host::sim::{self, SupervisorRules};
use foresight_host::train::{TrainConfig, train};

#[test]
fn tiny_train_export_monitor_round_trip() {
    let dir = std::env::temp_dir().join(format!("foresight-roundtrip-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rules = SupervisorRules::default();
    let demos = sim::generate_demos(4, 1, 0.02, sim::HORIZON);
    let deploy = sim::generate_supervised(4, 2, rules, sim::HORIZON);
    let held_out = sim::generate_supervised(2, 3, rules, sim::HORIZON);

    // Through the file format, as a user's data would come.
    let path = dir.join("train.hdf5");
    hdf5::write(&path, &concat(&[&demos, &deploy]).unwrap(), &Default::default()).unwrap();
    let keys = Some(sim::obs_keys().into_iter().map(|k| k.name).collect());
    let data = hdf5::read(&path, &hdf5::ReadOptions { obs_keys: keys, ..Default::default() }).unwrap();
    assert_eq!(data.episodes.len(), 8);
    assert_eq!(data.obs_keys, sim::obs_keys());

    let mut trained = train(&data, &TrainConfig::tiny()).unwrap();
    trained.model.check().unwrap();
    // A small imagination budget keeps the test fast; the structure of the tick is unchanged.
    trained.model.config.futures = 16;

    let options = foresight_export::ExportOptions { bank_size: 256, ..Default::default() };
    let exported = export_from_dataset(&trained.model, &data, &options).unwrap();
    let bundle = dir.join("monitor.fsb");
    let report_path = exported.save(&bundle).unwrap();
    assert!(report_path.exists());
    let bytes = std::fs::read(&bundle).unwrap();
    let inspected = foresight_export::inspect(&bytes).unwrap();
    assert!(inspected.checksum_ok && inspected.validation_ok);
    assert_eq!(inspected.header.config.futures, 16);
    assert_eq!(inspected.bundle_bytes, bytes.len());
    assert_eq!(inspected.obs_keys.len(), sim::obs_keys().len());
    assert!(exported.report.parity.summary.ticks > 0, "export ran the parity check");

    let verdicts = shadow::run_int8(&bytes, &held_out).unwrap();
    assert_eq!(verdicts.len(), held_out.episodes.len());
    let trusted = &exported.calibration.trusted;
    let (d, a) = (held_out.obs_dim(), held_out.action_dim);
    let mut scored = 0;
    for (v, ep) in verdicts.iter().zip(&held_out.episodes) {
        assert_eq!(v.steps.len(), ep.len());
        let samples = ep.obs.chunks_exact(d).zip(ep.actions.chunks_exact(a));
        for (t, (s, (o, act))) in v.steps.iter().zip(samples).enumerate() {
            // The core's trust test agrees with the exporter's ranges on every step, and an
            // untrusted step always asks for help.
            let untrusted = s.reason == Reason::UntrustedInput;
            assert_eq!(untrusted, !trusted.admits(o, act), "{} step {t}", ep.name);
            assert!(!untrusted || s.ask_for_help);
            let unscored = matches!(s.reason, Reason::WarmingUp | Reason::UntrustedInput);
            assert_eq!(s.ood_score.is_some(), !unscored, "{} step {t}", ep.name);
            scored += s.ood_score.is_some() as usize;
        }
        assert_ne!(v.steps[0].reason, Reason::None, "no verdict before the history is full");
    }
    assert!(scored > 0, "some held-out steps are scored");
    // The same bundle and inputs give the same verdicts.
    assert_eq!(shadow::run_int8(&bytes, &held_out).unwrap(), verdicts);

    let csv = dir.join("verdicts.csv");
    shadow::write_csv(&csv, &held_out, &verdicts).unwrap();
    assert_eq!(shadow::read_csv(&csv).unwrap(), verdicts);
    let report = shadow::shadow_report(&held_out, &verdicts, AlarmSource::Verdict);
    assert_eq!(report.episodes.len(), held_out.episodes.len());

    // Deployment with the monitor deciding when the supervisor watches (the rounds): the monitor
    // sees every step, the supervisor intervenes only while watching, nobody asking leaves the
    // robot alone, asking always is full supervision, and a run is reproducible from its seed.
    let mut task = BuiltinTask::default();
    let feed = Feed::raw(&task.obs_keys());
    let mut run =
        |asker| rounds::deploy(&mut task, Robot::Scripted, &feed, Some(&bytes), asker, 3, 11, false).unwrap();
    let ours = run(Asker::Monitor);
    assert_eq!(ours.data.episodes.len(), 3);
    // A watched step may be the one at which the supervisor takes over (then a human step).
    assert!(ours.watched <= ours.robot_steps + ours.takeovers);
    assert_eq!(ours.stats().human_steps > 0, ours.takeovers > 0);
    assert!(ours.takeovers == 0 || ours.watched > 0, "interventions only while watching");
    let again = run(Asker::Monitor);
    assert_eq!(again.data.episodes, ours.data.episodes);
    let alone = run(Asker::Nobody);
    assert_eq!((alone.takeovers, alone.watched, alone.stats().human_steps, alone.asks), (0, 0, 0, 0));
    // Alone, every failure is one nobody stepped into.
    let st = alone.stats();
    assert_eq!(st.unhelped_failures(), st.episodes - st.successes);
    let always = run(Asker::Random { p: 1.0 });
    let full = sim::generate_supervised(3, 11, rules, sim::HORIZON);
    assert_eq!(always.data.episodes, full.episodes);
    assert_eq!(run(Asker::Always).data.episodes, full.episodes);
    assert!(always.takeovers > 0, "the robot needs help on some of these seeds");
    // The learned policy of the trained model deploys the same way (the rounds' robot).
    let learned = rounds::deploy(
        &mut task,
        Robot::Learned(&trained.model, ModeRule::Sampled),
        &feed,
        Some(&bytes),
        Asker::Monitor,
        2,
        11,
        false,
    )
    .unwrap();
    assert_eq!(learned.data.episodes.len(), 2);
    assert!(learned.data.episodes.iter().all(|e| e.action_modes.iter().any(|&m| m == 0)));

    // The observation layout is recorded in the bundle: data with other keys is refused.
    let mut other = held_out.clone();
    other.obs_keys[0].name = "something_else".into();
    assert!(shadow::run_int8(&bytes, &other).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}
