//! The robosuite bridge, Rust side: a child process running `host-tools/robosuite`'s server
//! (protocol `foresight-sim/1`, documented in `foresight_sim/server.py`) that owns robosuite's
//! NutAssemblySquare, the scripted expert and the supervisor. This side owns the loop, the
//! policy and the monitor.
//!
//! One JSON object per line over the child's stdin / stdout. Every reply is awaited with a
//! deadline ([`SimServer::start`]'s `timeout`); a server that dies, hangs or answers garbage is
//! an error carrying the tail of its stderr, and the child is killed when the handle drops.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use foresight_export::float_model::ObsKey;
use serde::Deserialize;
use serde_json::{Value, json};

/// The protocol this client speaks.
pub const PROTOCOL: &str = "foresight-sim/1";
/// The scripted supervisor shipped with the bridge.
pub const DEFAULT_SUPERVISOR: &str = "foresight_sim.supervisor:ScriptedSupervisor";
/// Lines of the server's stderr kept for error messages.
const STDERR_TAIL: usize = 40;

/// Where the bridge's Python and its sources are.
#[derive(Clone, Debug)]
pub struct BridgeSetup {
    /// The interpreter of the bridge's virtualenv.
    pub python: PathBuf,
    /// The directory holding the `foresight_sim` package.
    pub source_dir: PathBuf,
    /// `module:Class` of the supervisor.
    pub supervisor: String,
    pub horizon: usize,
    /// Deadline for each reply (the hello and the first reset, which import robosuite and build
    /// the scene, get four times as long).
    pub timeout: Duration,
}

impl BridgeSetup {
    /// The defaults: `FORESIGHT_PYTHON`, else the virtualenv `install.sh` makes
    /// (`target/sim-venv` in the workspace); sources from `FORESIGHT_SIM_DIR`, else this crate's
    /// `robosuite/` folder.
    pub fn default_paths(supervisor: Option<String>, horizon: usize) -> Self {
        let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
        let python = std::env::var_os("FORESIGHT_PYTHON")
            .map(PathBuf::from)
            .unwrap_or_else(|| crate_dir.join("../target/sim-venv/bin/python"));
        let source_dir = std::env::var_os("FORESIGHT_SIM_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| crate_dir.join("robosuite"));
        Self {
            python,
            source_dir,
            supervisor: supervisor.unwrap_or_else(|| DEFAULT_SUPERVISOR.to_string()),
            horizon,
            timeout: Duration::from_secs(60),
        }
    }

    /// Whether the interpreter exists (the bridge is installed).
    pub fn installed(&self) -> bool {
        self.python.is_file()
    }
}

/// What the server says about itself.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
pub struct Hello {
    pub protocol: String,
    pub env: String,
    pub obs_keys: Vec<(String, usize)>,
    pub action_dim: usize,
    pub horizon: usize,
    pub supervisor: String,
}

impl Hello {
    pub fn obs_keys(&self) -> Vec<ObsKey> {
        self.obs_keys.iter().map(|(name, width)| ObsKey { name: name.clone(), width: *width }).collect()
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_keys.iter().map(|k| k.1).sum()
    }
}

/// Who drives an episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Driver {
    /// The robot's policy (proposals from this side; the supervisor may take over).
    Robot,
    /// The scripted expert, with Gaussian noise of this standard deviation on its motion.
    Expert { noise: f32 },
}

/// The reply to one step.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct StepReply {
    /// The observation after the step.
    pub obs: Vec<f32>,
    /// The action executed.
    pub executed: Vec<f32>,
    /// With the expert driving: its command before the noise (what a demonstration records;
    /// optional in the protocol, a server without it has its demonstrations labelled with the
    /// executed action).
    pub intended: Option<Vec<f32>>,
    /// `action_modes` of the step: -1 demo, 0 robot, 1 human.
    pub mode: i8,
    pub took_over: bool,
    /// The supervisor's rule when it took over.
    pub reason: Option<String>,
    pub handed_back: bool,
    pub reward: f32,
    pub success: bool,
    pub done: bool,
}

/// A running bridge server.
pub struct SimServer {
    child: Child,
    stdin: ChildStdin,
    replies: Receiver<String>,
    stderr: Arc<Mutex<VecDeque<String>>>,
    /// The next reply's deadline: four times `step_timeout` until the first reset is answered.
    timeout: Duration,
    step_timeout: Duration,
    pub hello: Hello,
}

impl SimServer {
    /// Starts the server and checks its protocol and layout.
    pub fn start(setup: &BridgeSetup) -> Result<Self> {
        if !setup.installed() {
            bail!(
                "the robosuite bridge is not installed: no interpreter at {} (run host-tools/robosuite/install.sh, or set FORESIGHT_PYTHON)",
                setup.python.display()
            );
        }
        let mut child = Command::new(&setup.python)
            .args(["-u", "-m", "foresight_sim.server", "--supervisor", &setup.supervisor])
            .args(["--horizon", &setup.horizon.to_string()])
            .current_dir(&setup.source_dir)
            .env("PYTHONPATH", &setup.source_dir)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting {}", setup.python.display()))?;
        let stdin = child.stdin.take().context("child stdin")?;
        let stdout = child.stdout.take().context("child stdout")?;
        let err = child.stderr.take().context("child stderr")?;
        let (tx, replies) = mpsc::channel();
        thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let stderr = Arc::new(Mutex::new(VecDeque::new()));
        let tail = Arc::clone(&stderr);
        thread::spawn(move || {
            for line in BufReader::new(err).lines() {
                let Ok(line) = line else { break };
                let mut t = tail.lock().unwrap_or_else(|p| p.into_inner());
                if t.len() == STDERR_TAIL {
                    t.pop_front();
                }
                t.push_back(line);
            }
        });
        let mut server = Self {
            child,
            stdin,
            replies,
            stderr,
            timeout: setup.timeout * 4,
            step_timeout: setup.timeout,
            hello: Hello::default(),
        };
        let hello: Hello = serde_json::from_value(server.request(json!({"cmd": "hello"}))?)
            .map_err(|e| server.failure(&format!("hello reply: {e}")))?;
        if hello.protocol != PROTOCOL {
            bail!("the bridge server speaks {:?}, this client {PROTOCOL:?}", hello.protocol);
        }
        if hello.action_dim == 0 || hello.obs_dim() == 0 {
            bail!("the bridge server reports an empty observation or action");
        }
        server.hello = hello;
        Ok(server)
    }

    fn stderr_tail(&self) -> String {
        let t = self.stderr.lock().unwrap_or_else(|p| p.into_inner());
        let lines: Vec<&str> = t.iter().map(String::as_str).filter(|l| !l.contains("WARNING")).collect();
        lines[lines.len().saturating_sub(12)..].join("\n")
    }

    fn failure(&mut self, what: &str) -> anyhow::Error {
        let _ = self.child.kill();
        let _ = self.child.wait();
        // Give the stderr reader a moment to drain what the dying process wrote.
        thread::sleep(Duration::from_millis(100));
        anyhow!("robosuite bridge: {what}; server stderr:\n{}", self.stderr_tail())
    }

    /// Sends one request and waits for its reply (an `ok: false` reply is an error).
    fn request(&mut self, req: Value) -> Result<Value> {
        let line = req.to_string();
        if writeln!(self.stdin, "{line}").and_then(|()| self.stdin.flush()).is_err() {
            thread::sleep(Duration::from_millis(50));
            let status = self.child.try_wait().ok().flatten();
            return Err(self.failure(&format!("the server exited ({status:?}) before reading a request")));
        }
        let reply = match self.replies.recv_timeout(self.timeout) {
            Ok(r) => r,
            Err(RecvTimeoutError::Timeout) => {
                return Err(self.failure(&format!("no reply within {:?}", self.timeout)));
            }
            Err(RecvTimeoutError::Disconnected) => {
                let status = self.child.try_wait().ok().flatten();
                return Err(self.failure(&format!("the server exited ({status:?})")));
            }
        };
        let value: Value = serde_json::from_str(&reply)
            .map_err(|e| self.failure(&format!("reply is not JSON ({e}): {reply:.200}")))?;
        if value.get("ok") != Some(&Value::Bool(true)) {
            let msg = value.get("error").and_then(Value::as_str).unwrap_or("no error message").to_string();
            bail!("robosuite bridge: request {line:.120} failed: {msg}");
        }
        Ok(value)
    }

    /// Starts an episode from `seed`; returns the first observation.
    pub fn reset(&mut self, seed: u64, driver: Driver) -> Result<Vec<f32>> {
        let (name, noise) = match driver {
            Driver::Robot => ("robot", 0.0),
            Driver::Expert { noise } => ("expert", noise),
        };
        let r = self.request(json!({"cmd": "reset", "seed": seed, "driver": name, "noise": noise}))?;
        self.timeout = self.step_timeout;
        let obs: Vec<f32> = serde_json::from_value(r["obs"].clone()).context("reset reply: obs")?;
        self.check_obs(&obs)?;
        Ok(obs)
    }

    /// One step: the robot's proposal (ignored when the expert drives) and whether the
    /// supervisor watches it.
    pub fn step(&mut self, action: Option<&[f32]>, watch: bool) -> Result<StepReply> {
        if let Some(a) = action {
            if a.len() != self.hello.action_dim || a.iter().any(|v| !v.is_finite()) {
                bail!("robosuite bridge: the action must be {} finite values", self.hello.action_dim);
            }
        }
        let r = self.request(json!({"cmd": "step", "action": action, "watch": watch}))?;
        let reply: StepReply = serde_json::from_value(r).context("step reply")?;
        self.check_obs(&reply.obs)?;
        let mut widths = std::iter::once(&reply.executed).chain(&reply.intended).map(Vec::len);
        if let Some(w) = widths.find(|&w| w != self.hello.action_dim) {
            bail!("robosuite bridge: step reply has {w} action values");
        }
        Ok(reply)
    }

    fn check_obs(&self, obs: &[f32]) -> Result<()> {
        if obs.len() != self.hello.obs_dim() {
            bail!(
                "robosuite bridge: observation has {} values, expected {}",
                obs.len(),
                self.hello.obs_dim()
            );
        }
        Ok(())
    }

    /// Asks the server to exit and waits for it.
    pub fn close(mut self) -> Result<()> {
        self.request(json!({"cmd": "close"}))?;
        let status = self.child.wait().context("waiting for the bridge server")?;
        if !status.success() {
            bail!("the bridge server exited with {status}");
        }
        Ok(())
    }
}

impl Drop for SimServer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
