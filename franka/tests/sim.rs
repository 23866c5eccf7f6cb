//! 60 s of robot time of the FR3 loop on franka-sim, without and with the monitor in the 1 kHz
//! callback: neither run may abort (communication constraints are enforced, so about 20 lost
//! command cycles in a row abort the motion), and the monitor may not lose cycles or command
//! success beyond the run-to-run noise of the simulator.
//!
//! Skipped (with a message) when franka-sim is not installed (`franka/sim/install.sh`). The
//! bundle is `$FORESIGHT_FRANKA_BUNDLE`, else `target/franka/monitor.fsgt` as
//! `franka/pipeline.sh` writes it (trained on data recorded from this loop); without either
//! the test says so and stops. `$FORESIGHT_FRANKA_BUDGET` sets the work units per callback
//! (default 1).

use std::path::PathBuf;

use foresight_core::bundle::Bundle;
use foresight_franka::session::{self, EpisodeSpec, Kind, MonitorSetup, SessionConfig};
use foresight_franka::sim::{self, Server};
use foresight_franka::task::Fault;

const SECONDS: f64 = 60.0;

fn bundle_path() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("FORESIGHT_FRANKA_BUNDLE") {
        return Some(PathBuf::from(p));
    }
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/franka/monitor.fsgt");
    p.exists().then_some(p)
}

#[test]
fn sixty_seconds_with_and_without_the_monitor() {
    if !sim::installed() {
        println!(
            "skipped: franka-sim is not installed (run franka/sim/install.sh; see README, On the controller)"
        );
        return;
    }
    let Some(path) = bundle_path() else {
        println!(
            "skipped: no bundle (run franka/pipeline.sh, which records, trains and exports one, or set \
             FORESIGHT_FRANKA_BUNDLE)"
        );
        return;
    };
    let budget: u32 = std::env::var("FORESIGHT_FRANKA_BUDGET").ok().and_then(|b| b.parse().ok()).unwrap_or(1);
    let bytes = std::fs::read(&path).unwrap();
    let mut words = vec![0u128; bytes.len().div_ceil(16)];
    // SAFETY: `words` holds at least `bytes.len()` bytes.
    let aligned = unsafe { std::slice::from_raw_parts_mut(words.as_mut_ptr().cast::<u8>(), bytes.len()) };
    aligned.copy_from_slice(&bytes);
    let bundle = Bundle::load(aligned).expect("the bundle loads");

    sim::raise_priority();
    let _server = Server::start(1337).expect("franka-sim starts");
    let (robot, model) = session::connect("127.0.0.1").expect("connects");
    session::move_home(&robot).expect("moves to the ready pose");
    let episodes: Vec<EpisodeSpec> =
        (0..16).map(|i| EpisodeSpec { seed: 1000 + i, kind: Kind::Demo, fault: Fault::None }).collect();
    let run = |monitor| {
        let cfg = SessionConfig {
            episodes: episodes.clone(),
            robot_seconds: Some(SECONDS),
            sample_ms: 100,
            monitor,
            record: false,
        };
        session::run(&robot, &model, cfg).expect("the session runs").0
    };
    let without = run(None);
    print!("{}", without.report("without monitor"));
    let with = run(Some(MonitorSetup { bundle, budget }));
    print!("{}", with.report(&format!("with monitor (budget {budget})")));

    for (name, s) in [("without", &without), ("with", &with)] {
        assert!(s.aborted.is_none(), "the run {name} the monitor aborted: {:?}", s.aborted);
        assert!(s.robot_ms as f64 >= SECONDS * 1000.0, "{name}: {} ms of robot time", s.robot_ms);
    }
    assert!(
        with.verdicts > 0 && with.untrusted < with.verdicts / 10,
        "verdicts {} untrusted {}",
        with.verdicts,
        with.untrusted
    );
    // Run-to-run noise of the simulator on a shared machine: allow 1 % of the cycles.
    let slack = (SECONDS * 10.0) as u64;
    assert!(
        with.missed_cycles <= without.missed_cycles + slack,
        "missed cycles: {} with the monitor, {} without",
        with.missed_cycles,
        without.missed_cycles
    );
    assert!(
        with.success_rate_mean >= without.success_rate_mean - 0.01,
        "control_command_success_rate: {:.4} with, {:.4} without",
        with.success_rate_mean,
        without.success_rate_mean
    );
}
