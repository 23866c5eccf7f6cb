//! franka-sim on 127.0.0.1, started from `sim/launch.py` and stopped with SIGTERM.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

/// `sim/` of this crate (the launcher and the mesh-free FR3 model).
pub fn sim_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("sim")
}

/// Whether `python3` can import franka-sim (installed by `sim/install.sh`).
pub fn installed() -> bool {
    Command::new("python3")
        .args(["-c", "import franka_sim"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Raises this process's scheduling priority (`renice -n -10`, best effort: needs the right to).
/// A real controller runs its loop with real-time priority; on a shared machine without a
/// real-time kernel this keeps other processes' bursts from starving the 1 kHz loop, and
/// [`Server::start`] starts the simulator (the robot) at the same priority.
pub fn raise_priority() {
    let _ = Command::new("renice")
        .args(["-n", "-10", "-p", &std::process::id().to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
}

/// A running server; stopped (SIGTERM, then waited for) on drop.
pub struct Server {
    child: Child,
    pub port: u16,
}

impl Server {
    /// Starts the launcher on `port` and waits until it says it is ready.
    pub fn start(port: u16) -> Result<Self> {
        let mut child = Command::new("nice")
            .args(["-n", "-10", "python3"])
            .arg(sim_dir().join("launch.py"))
            .args(["--port", &port.to_string()])
            .env("FR3_MJCF", sim_dir().join("fr3v2_nomesh.xml"))
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("starting python3 sim/launch.py")?;
        let stdout = child.stdout.take().context("launcher stdout")?;
        let mut line = String::new();
        BufReader::new(stdout).read_line(&mut line).context("reading the launcher's first line")?;
        let server = Self { child, port };
        if !line.starts_with("ready") {
            bail!("franka-sim launcher did not start: {line:?}");
        }
        // "ready" is printed just before the server binds; `session::connect` retries too.
        std::thread::sleep(Duration::from_millis(1500));
        Ok(server)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        // SIGTERM: the launcher stops the server cleanly (sockets closed, threads joined).
        let _ = Command::new("kill").args(["-TERM", &self.child.id().to_string()]).status();
        let deadline = Instant::now() + Duration::from_secs(20);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
