//! `foresight-franka`: record training data from the FR3 control loop, and run the loop with or
//! without the monitor for a stretch of robot time.
//!
//! ```text
//! foresight-franka record --out DIR [--demos 16] [--deploy 24] [--start-sim]
//! foresight-franka run [--bundle monitor.fsgt --budget 1] [--seconds 60] [--start-sim]
//! ```
//!
//! `record` writes `DIR/demos.hdf5` (nominal runs, demonstrations) and `DIR/deploy.hdf5`
//! (deployment runs, a third nominal, a third with a payload, a third with a blocked joint; the
//! supervisor takes over when the end effector is more than 2 cm off its path) in the host
//! tools' robomimic layout, for `foresight train` / `foresight export`. `run` prints missed
//! cycles, `control_command_success_rate` and the monitor's per-call cost and verdict rate.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use foresight_core::bundle::Bundle;
use foresight_franka::observe::{ACTION_DIM, OBS_DIM, OBS_KEYS};
use foresight_franka::session::{self, EpisodeSpec, Kind, MonitorSetup, Recorded, SessionConfig};
use foresight_franka::sim::Server;
use foresight_franka::task::Fault;
use foresight_host::data::{Dataset, Episode, hdf5};

#[derive(Parser)]
#[command(name = "foresight-franka", about = "The FR3 control loop with the Foresight monitor inside")]
struct Cli {
    /// Robot (or franka-sim) address.
    #[arg(long, default_value = "127.0.0.1", global = true)]
    host: String,
    /// Start franka-sim on 127.0.0.1 (sim/launch.py) for this command and stop it afterwards.
    #[arg(long, global = true)]
    start_sim: bool,
    /// Policy-rate sample period in ms of robot time (the monitor's and the data's rate).
    #[arg(long, default_value_t = 100, global = true)]
    sample_ms: u64,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Record demonstrations and deployment runs with injected faults (robomimic HDF5).
    Record {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 16)]
        demos: usize,
        #[arg(long, default_value_t = 24)]
        deploy: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Run nominal episodes back to back for some robot time, with or without the monitor.
    Run {
        /// Bundle to run in the callback (omit for the loop without the monitor).
        #[arg(long)]
        bundle: Option<PathBuf>,
        /// Monitor work units per callback.
        #[arg(long, default_value_t = 1)]
        budget: u32,
        /// Robot seconds to run.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        #[arg(long, default_value_t = 1000)]
        seed: u64,
    },
}

/// The bundle file in 16-aligned memory.
fn read_bundle(path: &PathBuf) -> Result<(Vec<u128>, usize)> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut words = vec![0u128; bytes.len().div_ceil(16)];
    // SAFETY: `words` holds at least `bytes.len()` bytes; u8 has no alignment or validity needs.
    let dst = unsafe { std::slice::from_raw_parts_mut(words.as_mut_ptr().cast::<u8>(), bytes.len()) };
    dst.copy_from_slice(&bytes);
    Ok((words, bytes.len()))
}

fn as_bytes(words: &[u128], len: usize) -> &[u8] {
    // SAFETY: `len <= 16 * words.len()` bytes of initialised memory.
    unsafe { std::slice::from_raw_parts(words.as_ptr().cast::<u8>(), len) }
}

fn dataset(recorded: &[Recorded], env: &str) -> Dataset {
    let episodes = recorded
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let success = r.takeover.is_none();
            let steps = r.action_modes.len();
            let mut rewards = vec![0.0; steps];
            if success && steps > 0 {
                rewards[steps - 1] = 1.0;
            }
            Episode {
                name: format!("demo_{}", i + 1),
                obs: r.obs.clone(),
                actions: r.actions.clone(),
                classes: foresight_host::labels::classes_from_action_modes(&r.action_modes),
                action_modes: r.action_modes.clone(),
                rewards,
                success,
            }
        })
        .collect();
    Dataset {
        obs_keys: OBS_KEYS
            .iter()
            .map(|&(name, width)| foresight_export::float_model::ObsKey { name: name.into(), width })
            .collect(),
        action_dim: ACTION_DIM,
        episodes,
        env_args: env.into(),
    }
}

fn main() {
    if let Err(e) = real_main() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> Result<()> {
    let cli = Cli::parse();
    foresight_franka::sim::raise_priority();
    let _server = if cli.start_sim { Some(Server::start(1337)?) } else { None };
    let (robot, model) = session::connect(&cli.host)?;
    session::move_home(&robot).context("moving to the ready pose")?;
    match cli.command {
        Cmd::Record { out, demos, deploy, seed } => {
            std::fs::create_dir_all(&out)?;
            let env = format!(
                "{{\"env_name\": \"franka-sim FR3 pick-and-place (foresight-franka)\", \"sample_ms\": {}, \"obs_dim\": {OBS_DIM}}}",
                cli.sample_ms
            );
            let demo_specs: Vec<EpisodeSpec> = (0..demos as u64)
                .map(|i| EpisodeSpec { seed: seed * 10_000 + i, kind: Kind::Demo, fault: Fault::None })
                .collect();
            let deploy_specs: Vec<EpisodeSpec> = (0..deploy as u64)
                .map(|i| {
                    let s = seed * 10_000 + 5_000 + i;
                    let fault = match i % 3 {
                        0 => Fault::None,
                        k => Fault::random(k - 1, s),
                    };
                    EpisodeSpec { seed: s, kind: Kind::Deploy, fault }
                })
                .collect();
            for (name, specs) in [("demos", demo_specs), ("deploy", deploy_specs)] {
                let cfg = SessionConfig {
                    episodes: specs,
                    robot_seconds: None,
                    sample_ms: cli.sample_ms,
                    monitor: None,
                    record: true,
                };
                let (stats, rec) = session::run(&robot, &model, cfg)?;
                print!("{}", stats.report(name));
                if let Some(a) = &stats.aborted {
                    bail!("the {name} session aborted: {a}");
                }
                for (i, r) in rec.iter().enumerate() {
                    println!(
                        "{name} {i}: {} steps, fault {}, takeover {}, max path error {:.4} m",
                        r.action_modes.len(),
                        r.fault,
                        r.takeover.map(|t| t.to_string()).unwrap_or_else(|| "-".into()),
                        r.max_path_error
                    );
                }
                let path = out.join(format!("{name}.hdf5"));
                hdf5::write(&path, &dataset(&rec, &env), &hdf5::WriteOptions::default())?;
                println!("wrote {}", path.display());
            }
        }
        Cmd::Run { bundle, budget, seconds, seed } => {
            let loaded = bundle.as_ref().map(read_bundle).transpose()?;
            let monitor = match &loaded {
                Some((words, len)) => Some(MonitorSetup {
                    bundle: Bundle::load(as_bytes(words, *len))
                        .map_err(|e| anyhow::anyhow!("loading the bundle: {e:?}"))?,
                    budget,
                }),
                None => None,
            };
            let specs = (0..16)
                .map(|i| EpisodeSpec { seed: seed + i, kind: Kind::Demo, fault: Fault::None })
                .collect();
            let label = if monitor.is_some() {
                format!("with monitor (budget {budget})")
            } else {
                "without monitor".into()
            };
            let cfg = SessionConfig {
                episodes: specs,
                robot_seconds: Some(seconds),
                sample_ms: cli.sample_ms,
                monitor,
                record: false,
            };
            let (stats, _) = session::run(&robot, &model, cfg)?;
            print!("{}", stats.report(&label));
        }
    }
    Ok(())
}
