//! The `foresight` command line: argument parsing and dispatch. Each command's logic lives in
//! its own file; this one only says what the commands and their options are.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};

/// Model-based runtime monitoring for robot arms: data, training, export and evaluation.
#[derive(Debug, Parser)]
#[command(name = "foresight", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// The whole pipeline on the built-in task: generate, train, export, shadow, report, plot.
    Demo(DemoArgs),
    /// Inspect robomimic-format HDF5 files.
    #[command(subcommand)]
    Data(DataCommand),
    /// Generate episodes of the built-in task into a robomimic-format HDF5 file.
    Generate(GenerateArgs),
    /// Train the four networks on HDF5 data and save the float model.
    Train(TrainArgs),
    /// Quantize a trained float model into an int8 bundle (with a parity report); by default
    /// fit the tree head and set every threshold by the rule on the validation episodes.
    Export(ExportArgs),
    /// Print a bundle's header, shapes, sizes and validation result.
    Inspect(InspectArgs),
    /// Run the int8 core over every step of every episode; one CSV row per step.
    Monitor(MonitorArgs),
    /// Metrics (IOU, DCI, success, ROHE) and plots from verdicts and labels.
    Eval(EvalArgs),
    /// Deployment rounds on the built-in task: full supervision, then the monitor deciding when
    /// the supervisor takes over, retrained each round; success and Normalized ROHE per round.
    Rounds(RoundsArgs),
    /// One tick of the same trained model in the int8 core (every kernel path this CPU runs),
    /// burn f32 and ONNX Runtime f32 / int8: ms per tick and ratio to the core's best path.
    BenchPeers(crate::peers::BenchPeersArgs),
    /// The deployment rounds on robosuite's NutAssemblySquare through the simulator bridge
    /// (install it with host-tools/robosuite/install.sh).
    BenchSim(BenchSimArgs),
    /// Table III on labelled HDF5 data: the monitor (int8, float, ablations) against two plain
    /// classifiers without imagination (an MLP window classifier, lag trees), ThriftyDAgger, PATO
    /// and MoMaRT, thresholds by one rule on the training file's validation episodes; IOU and DCI
    /// on the test file.
    Compare(CompareArgs),
}

#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Training file: demonstrations and supervised deployment episodes.
    #[arg(long)]
    pub train: PathBuf,
    /// Held-out supervised deployment episodes (read only to score).
    #[arg(long)]
    pub test: PathBuf,
    /// Output directory (model, bundle, tables, plots).
    #[arg(long, default_value = "out/compare")]
    pub out: PathBuf,
    /// Observation keys, in concatenation order (default: every low-dim key, sorted; with
    /// --model, the model's keys).
    #[arg(long, value_delimiter = ',')]
    pub keys: Option<Vec<String>>,
    /// Keep quaternions whose stored sign flips as stored (by default they are fed sign-free,
    /// `name@rot6:OFFSET`; see README, "Quaternions").
    #[arg(long)]
    pub raw_quaternions: bool,
    /// Reuse a `foresight train --out` directory trained on the same file instead of training.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Network sizes and schedule of the monitor: controller (default), quick, paper, tiny.
    #[arg(long, default_value = "controller")]
    pub preset: String,
    /// A TOML file overriding the preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Target false-alarm rate on nominal validation steps: every method's threshold rule.
    #[arg(long, default_value_t = crate::baselines::thresholds::RULE_RATE)]
    pub rate: f64,
    /// Run the float monitor on the first N test episodes only (it costs ~7x the int8 core).
    #[arg(long)]
    pub float_episodes: Option<usize>,
    /// Epochs of each baseline network (early stopping on validation may end them sooner).
    #[arg(long, default_value_t = 30)]
    pub baseline_epochs: usize,
    /// Prior samples per step of PATO's goal variance (its paper: 1024).
    #[arg(long, default_value_t = 64)]
    pub pato_samples: usize,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Continue the tree heads' training stalls within this tolerance, as `export
    /// --continue-stalls` does (default: off).
    #[arg(long, value_name = "TOLERANCE")]
    pub continue_stalls: Option<f32>,
}

/// Which robot the built-in rounds deploy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RobotArg {
    /// The BC-RNN policy trained on the data of every round so far.
    Learned,
    /// The built-in task's scripted robot (does not learn).
    Scripted,
}

/// How the deployed learned policy picks its mixture mode each step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PolicyModeArg {
    /// The mode with the largest weight (no randomness).
    Likely,
    /// A draw from the mixture weights, as the monitor imagines the policy (and robomimic rolls
    /// out its GMM policies).
    Sampled,
}

/// The monitor a bundle deploys (`export`, `rounds`, `bench-sim`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MonitorArg {
    /// The BiLSTM classifier at the paper's beta 0.6 and 5 of 10.
    Paper,
    /// The BiLSTM classifier, with alpha, the failure logit's offset, beta and K of P by the rule
    /// (at most the rule's rate of false alarms on nominal validation steps, 5 % by default).
    Calibrated,
    /// The tree head, calibrated by the same rule.
    Trees,
}

#[derive(Debug, Args)]
pub struct BenchSimArgs {
    /// Output directory (data per round, bundles, report, Markdown, plots).
    #[arg(long, default_value = "out/bench-sim")]
    pub out: PathBuf,
    /// Fewer demonstrations and episodes and a short training schedule (28 minutes alone on 2
    /// cores with the tree head and ThriftyDAgger, measured; see README).
    #[arg(long)]
    pub quick: bool,
    /// The supervisor, `module:Class`, importable from the current directory or PYTHONPATH.
    #[arg(long)]
    pub supervisor: Option<String>,
    /// Seed of the whole run.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Episodes per round and method (default: 6 with --quick, else 30).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Demonstrations in round 0 (default: 20 with --quick, else 60).
    #[arg(long)]
    pub demos: Option<usize>,
    /// Feed quaternions whose stored sign flips as stored (default: the policy and the monitor
    /// read them sign-free, as a 6-D rotation).
    #[arg(long)]
    pub raw_quaternions: bool,
    /// Validation episodes per candidate policy snapshot (default: 12, none with --quick; 0
    /// deploys each training's last epoch).
    #[arg(long)]
    pub policy_trials: Option<usize>,
    /// Retrain from fresh weights after every round instead of fine-tuning the previous model.
    #[arg(long)]
    pub from_scratch: bool,
    /// How the deployed policy picks its mixture mode (default: sampled).
    #[arg(long, value_enum)]
    pub policy_mode: Option<PolicyModeArg>,
    /// The monitor deployed in rounds 2 and 3 (default: trees).
    #[arg(long, value_enum)]
    pub monitor: Option<MonitorArg>,
    /// Mark the robot's still steps before each takeover pre-intervention in the data the
    /// monitor learns from (default: the Sirius labels as they are; see README).
    #[arg(long)]
    pub still_labels: bool,
    /// Continue the tree head's training stalls past their takeovers, as if nobody had stepped
    /// in (default: off; see README).
    #[arg(long)]
    pub continue_stalls: bool,
}

#[derive(Debug, Args)]
pub struct RoundsArgs {
    /// Output directory (data per round, bundles, report, plots).
    #[arg(long, default_value = "out/rounds")]
    pub out: PathBuf,
    /// Fewer episodes and a short training schedule.
    #[arg(long)]
    pub quick: bool,
    /// Seed of the whole run.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// The robot deployed.
    #[arg(long, value_enum, default_value = "learned")]
    pub robot: RobotArg,
    /// How the deployed learned policy picks its mixture mode (default: likely).
    #[arg(long, value_enum)]
    pub policy_mode: Option<PolicyModeArg>,
    /// The monitor deployed in rounds 2 and 3 (default: paper, as the published rounds).
    #[arg(long, value_enum)]
    pub monitor: Option<MonitorArg>,
}

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output directory (data, model, bundle, reports, plots).
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// A smaller run (fewer episodes and epochs) that finishes within 3 minutes.
    #[arg(long)]
    pub quick: bool,
    /// Seed of the whole run (data, training, monitor).
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
}

#[derive(Debug, Subcommand)]
pub enum DataCommand {
    /// Demos, steps, keys, shapes and label counts of an HDF5 file.
    Info { file: PathBuf },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EpisodeKind {
    /// Scripted expert demonstrations (`action_modes` = -1).
    Demos,
    /// The robot policy under a supervisor who intervenes (`action_modes` 0 / 1).
    Supervised,
    /// The robot policy alone (`action_modes` = 0).
    Robot,
}

#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// Output HDF5 file.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "demos")]
    pub kind: EpisodeKind,
    #[arg(long, default_value_t = 20)]
    pub episodes: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// HDF5 files to train on (demos and deployment data).
    #[arg(long = "data", required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Output directory (float model, checkpoints, training report).
    #[arg(long)]
    pub out: PathBuf,
    /// Network sizes: controller (default), paper, tiny.
    #[arg(long, default_value = "controller")]
    pub preset: String,
    /// A TOML file overriding the preset's sizes and training settings.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Observation keys, in concatenation order (default: every low-dim key, sorted).
    #[arg(long, value_delimiter = ',')]
    pub keys: Option<Vec<String>>,
    /// Keep quaternions whose stored sign flips as stored (by default they are fed sign-free,
    /// `name@rot6:OFFSET`; see README, "Quaternions").
    #[arg(long)]
    pub raw_quaternions: bool,
    #[arg(long)]
    pub seed: Option<u64>,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The float model written by `foresight train` (model.json).
    #[arg(long)]
    pub model: PathBuf,
    /// HDF5 files for calibration and the demo bank (demo episodes form the bank).
    #[arg(long = "data", required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Output bundle; the parity report is written next to it.
    #[arg(long)]
    pub out: PathBuf,
    /// Demo bank size.
    #[arg(long, default_value_t = 4096)]
    pub bank: usize,
    /// Quantile of the OOD score on held-out demonstrations (one in five demos, kept out of the
    /// bank) that sets the OOD threshold alpha, never below the model's configured alpha (the
    /// paper's 0.06); 0 keeps the configured alpha as is.
    #[arg(long, default_value_t = 0.99)]
    pub ood_quantile: f32,
    /// The monitor the bundle deploys. `trees` and `calibrated` need supervised deployment
    /// episodes in `--data` (the files `foresight train` read, in the same order) and the
    /// training report next to the model, whose validation episodes calibrate the thresholds.
    #[arg(long, value_enum, default_value_t = MonitorArg::Trees)]
    pub monitor: MonitorArg,
    /// The rule's false-alarm rate on nominal validation steps (`trees`, `calibrated`).
    #[arg(long, default_value_t = crate::baselines::thresholds::RULE_RATE)]
    pub rate: f64,
    /// `trees`: continue each training stall that a takeover ended, as if nobody had stepped
    /// in, where the robot stayed within this tolerance on every observation value (in the
    /// data's units) through its pre-intervention window (default: off; see README).
    #[arg(long, value_name = "TOLERANCE")]
    pub continue_stalls: Option<f32>,
}

#[derive(Debug, Args)]
pub struct InspectArgs {
    pub bundle: PathBuf,
}

#[derive(Debug, Args)]
pub struct MonitorArgs {
    #[arg(long)]
    pub bundle: PathBuf,
    #[arg(long)]
    pub data: PathBuf,
    /// Output CSV, one row per step.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Verdicts CSV from `foresight monitor`.
    #[arg(long)]
    pub verdicts: PathBuf,
    /// The HDF5 file the verdicts were computed on (labels).
    #[arg(long)]
    pub data: PathBuf,
    /// Directory for the metrics report and the plots.
    #[arg(long)]
    pub out: PathBuf,
    /// The bundle the verdicts came from: its thresholds are drawn in the plots (else the
    /// paper's defaults).
    #[arg(long)]
    pub bundle: Option<PathBuf>,
}

mod commands;

/// Runs one parsed command.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Demo(a) => commands::demo(a),
        Command::Data(DataCommand::Info { file }) => commands::data_info(&file),
        Command::Generate(a) => commands::generate(a),
        Command::Train(a) => commands::train(a),
        Command::Export(a) => commands::export(a),
        Command::Inspect(a) => commands::inspect(&a.bundle),
        Command::Monitor(a) => commands::monitor(a),
        Command::Eval(a) => commands::eval(a),
        Command::Rounds(a) => commands::rounds(a),
        Command::BenchPeers(a) => crate::peers::bench_peers(a),
        Command::BenchSim(a) => commands::bench_sim(a),
        Command::Compare(a) => commands::compare(a),
    }
}
