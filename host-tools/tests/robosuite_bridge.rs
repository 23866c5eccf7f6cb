//! The robosuite bridge: a smoke test against the real server (skipped, with the reason, when the
//! bridge is not installed), and a crashed or hung server reported as an error with its stderr
//! (these need no robosuite: a stand-in interpreter plays the broken server).

use std::os::unix::fs::PermissionsExt;
use std::time::{Duration, Instant};

use foresight_host::robosuite::{BridgeSetup, Driver, PROTOCOL, SimServer};
use foresight_host::rounds::{RobosuiteTask, Task, Watch};

/// A directory removed when dropped (the stand-in interpreter's).
struct ScratchDir(std::path::PathBuf);

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A bridge whose interpreter is a shell script; the setup is valid while the directory lives.
fn fake_python(name: &str, script: &str) -> (BridgeSetup, ScratchDir) {
    let dir = std::env::temp_dir().join(format!("foresight-bridge-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("python");
    std::fs::write(&path, format!("#!/bin/sh\n{script}\n")).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    let mut setup = BridgeSetup::default_paths(None, 400);
    setup.python = path;
    setup.source_dir = dir.clone();
    setup.timeout = Duration::from_millis(250);
    (setup, ScratchDir(dir))
}

#[test]
fn a_crashed_server_is_an_error_with_its_stderr() {
    let (setup, _dir) = fake_python("crash", "echo 'Traceback: boom in the simulator' >&2; exit 3");
    let err = SimServer::start(&setup).err().expect("a crashed server cannot start").to_string();
    assert!(err.contains("exited"), "{err}");
    assert!(err.contains("boom in the simulator"), "{err}");
}

#[test]
fn a_hung_server_times_out_instead_of_hanging() {
    let (setup, _dir) = fake_python("hang", "echo 'loading forever' >&2; exec sleep 60");
    let t = Instant::now();
    let err = SimServer::start(&setup).err().expect("a hung server cannot start").to_string();
    assert!(err.contains("no reply within"), "{err}");
    assert!(err.contains("loading forever"), "{err}");
    assert!(t.elapsed() < Duration::from_secs(20), "took {:?}", t.elapsed());
}

#[test]
fn garbage_on_the_protocol_channel_is_an_error() {
    let (setup, _dir) = fake_python("garbage", "echo 'not json at all'; exec sleep 60");
    let err = SimServer::start(&setup).err().expect("garbage is refused").to_string();
    assert!(err.contains("not JSON"), "{err}");
}

fn real_setup() -> Option<BridgeSetup> {
    let setup = BridgeSetup::default_paths(None, 60);
    if setup.installed() {
        Some(setup)
    } else {
        eprintln!(
            "SKIPPED: the robosuite bridge is not installed ({} missing); run host-tools/robosuite/install.sh",
            setup.python.display()
        );
        None
    }
}

#[test]
fn the_real_bridge_resets_steps_supervises_and_shuts_down() {
    let Some(setup) = real_setup() else { return };
    let mut server = SimServer::start(&setup).unwrap();
    assert_eq!(server.hello.protocol, PROTOCOL);
    assert_eq!(server.hello.env, "NutAssemblySquare");
    assert_eq!(server.hello.action_dim, 7);
    let d = server.hello.obs_dim();
    assert_eq!(d, 23, "{:?}", server.hello.obs_keys);

    // Seeded resets are reproducible, and different seeds place the nut differently.
    let a = server.reset(5, Driver::Robot).unwrap();
    let b = server.reset(5, Driver::Robot).unwrap();
    let c = server.reset(6, Driver::Robot).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    for _ in 0..5 {
        let r = server.step(Some(&[0.0, 0.0, 0.3, 0.0, 0.0, 0.0, -1.0]), false).unwrap();
        assert_eq!((r.mode, r.obs.len(), r.done), (0, d, false));
        assert_eq!(r.executed[2], 0.3);
    }
    // A wrong action is refused on this side; the server stays usable.
    assert!(server.step(Some(&[0.0; 3]), false).is_err());
    assert!(server.step(Some(&[f32::NAN; 7]), false).is_err());

    // The expert's demonstration steps are demo steps; they carry the expert's command before
    // the noise (the executed action differs from it by the noise in the six motion values).
    server.reset(1, Driver::Expert { noise: 0.0 }).unwrap();
    let r = server.step(None, false).unwrap();
    assert_eq!(r.mode, -1);
    assert_eq!(r.intended.as_ref(), Some(&r.executed));
    server.reset(1, Driver::Expert { noise: 0.1 }).unwrap();
    let r = server.step(None, false).unwrap();
    let intended = r.intended.expect("the expert's command");
    assert!(intended[..6].iter().zip(&r.executed).any(|(i, e)| i != e), "{intended:?} {:?}", r.executed);
    assert_eq!(intended[6], r.executed[6], "the gripper is not perturbed");
    // A robot's step has no expert command.
    server.reset(1, Driver::Robot).unwrap();
    assert_eq!(server.step(Some(&[0.0; 7]), false).unwrap().intended, None);
    server.close().unwrap();

    // Through the task: a robot that drives its hand away from the nut and the peg is stopped by
    // a supervisor who watches every step (the "hand wandered off" rule), and left alone by
    // nobody.
    let mut task = RobosuiteTask { server: SimServer::start(&setup).unwrap() };
    let mut idle = |_: &[f32]| vec![0.0, -1.0, 0.3, 0.0, 0.0, 0.0, -1.0];
    let out = task.episode(3, &mut idle, Watch::Always).unwrap();
    assert_eq!(out.episode.len(), 60, "the horizon of this setup");
    assert!(out.takeovers >= 1, "the supervisor stepped in");
    assert!(out.episode.action_modes.contains(&1));
    assert!(out.watched > 0 && out.watched < 60, "watched {}", out.watched);
    let alone = task.episode(3, &mut idle, Watch::Never).unwrap();
    assert!(alone.episode.action_modes.iter().all(|&m| m == 0));
    assert_eq!((alone.takeovers, alone.watched), (0, 0));
    task.server.close().unwrap();
}

#[test]
fn an_unknown_supervisor_fails_the_start_with_pythons_reason() {
    let Some(mut setup) = real_setup() else { return };
    setup.supervisor = "no_such_module:Nobody".into();
    let err = SimServer::start(&setup).err().expect("cannot start").to_string();
    assert!(err.contains("no_such_module"), "{err}");
}

#[test]
fn the_expert_s_own_tests_pass() {
    // The scripted expert's and supervisor's decisions on hand-built scenes
    // (host-tools/robosuite/tests), run in the bridge's interpreter: the expert is the
    // supervisor's hands, and a regression in either changes every bench-sim round.
    let Some(setup) = real_setup() else { return };
    let out = std::process::Command::new(&setup.python)
        .args(["-m", "unittest", "discover", "-s", "tests"])
        .current_dir(&setup.source_dir)
        .env("PYTHONPATH", &setup.source_dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the expert's tests failed:\n{stderr}");
    assert!(stderr.contains("Ran ") && !stderr.contains("Ran 0 tests"), "{stderr}");
}
