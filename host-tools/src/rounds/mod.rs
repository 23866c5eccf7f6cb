//! System-level evaluation in deployment rounds (SPEC.md, "System level, rounds"), on the
//! built-in task ([`task::BuiltinTask`]) or robosuite's NutAssemblySquare through the bridge
//! ([`task::RobosuiteTask`], `foresight bench-sim`): does the monitor let the supervisor step in
//! when it matters, how much human effort does that cost, and does the robot learn from it?
//!
//! - Round 0: expert demonstrations (with action noise; [`Task::demo`] says which action each
//!   task records). The robot of the later rounds is the BC-RNN policy trained on them
//!   ([`Robot::Learned`], the policy the monitor imagines with); the built-in task can deploy its
//!   scripted robot instead ([`Robot::Scripted`], which never learns).
//! - Round 1: the policy under full supervision (the supervisor's rules decide every takeover).
//!   Its episodes give the classifier its labels.
//! - Rounds 2 and 3: the monitor decides when the supervisor *watches* (the paper's protocol): a
//!   request makes the supervisor watch the next [`WATCH_STEPS`] steps, and while watching its own
//!   rules decide whether to intervene (so the labels stay the human's judgment). The monitor is
//!   int8, one tick per control step: the paper's (the BiLSTM classifier at beta 0.6 and 5 of
//!   10), or the classifier or the tree head calibrated by `compare`'s rule ([`MonitorKind`]; the
//!   tree head is robosuite's default).
//! - After every round the policy and the monitor are retrained on the union of all data so far,
//!   the policy with Sirius-style weights ([`ROUNDS_SAMPLE_WEIGHTS`]: human intervention steps
//!   up, the robot's own steps out): from fresh weights, or ([`RoundsPlan::retrain`]) fine-tuned
//!   from the previous round's model. With [`RoundsPlan::policy_trials`], the policy deployed is
//!   the policy-stage snapshot that succeeds most often alone on validation episodes whose seeds
//!   no round deploys on (robomimic's rollout-based checkpoint selection). The failure
//!   classifier, the tree head and the rule's thresholds leave out the failed episodes nobody
//!   stepped into ([`train::Split::labelled`]): the Sirius labels call every step of such an
//!   episode normal, though it failed where the monitor did not ask (ThriftyDAgger, which learns
//!   from outcomes, keeps them).
//!
//! Compared in rounds 2 and 3 on the same episodes (same seeds) and the same round's model: the
//! full monitor, its OOD test alone, random requests that make the supervisor watch as many steps
//! as the full monitor's did (the same human attention), the robot alone, and ThriftyDAgger
//! (`baselines::thrifty::ThriftyAsker`, trained on the same union as the monitor) with the same
//! human attention: its thresholds are quantiles of its scores at a target rate, as its own code
//! sets them, the rate at which its requests on the full monitor's episodes would have made the
//! supervisor watch as many steps as the monitor's did (label-free, replayed on those episodes). Round 1 also runs
//! the robot alone, so that the policy's own success is measured in every round. Only the full
//! monitor's episodes (and round 1's supervised ones) enter the next round's training data. Per
//! round and method: success rate, failed episodes nobody stepped into (`unhelped`: the failures
//! no request reached), episodes the supervisor stepped into and how many of them succeeded,
//! takeovers, watched steps, human-control steps `H`, total steps `T`,
//! requests per robot step and Normalized ROHE = success / (1 + H / T).

pub mod deploy;
pub mod task;

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};

pub use deploy::{Asker, Deployment, Robot, WATCH_STEPS, deploy, equal_attention_rate};
pub use task::{BuiltinTask, Outcome, RobosuiteTask, Task, Watch};

use crate::baselines::thrifty::ThriftyAsker;
use crate::data::Dataset;
use crate::data::keys::Feed;
use crate::metrics::RoundStats;
use crate::pipeline::{
    concat, create_run_dirs, default_export_options, export_from_dataset, stage, write_run_data,
};
use crate::plot::{RoundSeries, plot_rounds};
use crate::policy::ModeRule;
use crate::train::{self, ClassifierSelect, SampleWeights, TrainConfig, TrainOptions, WorldSelect};

/// The policy's loss weights in the rounds: demonstrations 1, human interventions 2 (Sirius's
/// "intervention up"), every robot step 0 (HG-DAgger's choice; Sirius keeps the robot's
/// non-pre-intervention steps at 1).
///
/// Measured on the built-in task, retraining on a full run's demonstrations and round 1 (64 + 40
/// episodes) and deploying the policy alone on the 40 episodes of round 1
/// (`host-tools/examples/policy_probe.rs`, `DATA=...round0_demos.hdf5,...round1.hdf5 FULL=1`):
/// with 1,000 joint batches the training config's defaults (robot 1, pre-intervention 0.1) solved
/// 3 of 40 (37 timeouts: the policy copied its own hesitant approach), robot 0 also 3 of 40
/// (37 jams), and demonstrations alone 16 of 40, against 7 of 40 for round 0's policy. With robot
/// 0 and 2,000 joint batches ([`RoundsPlan::new`]) it solved 26 of 40: the interventions help
/// once the encoder has trained enough to tell a jammed peg from an approach.
pub const ROUNDS_SAMPLE_WEIGHTS: SampleWeights =
    SampleWeights { demo: 1.0, robot: 0.0, intervention: 2.0, pre_intervention: 0.0, takeover_onset: 0 };

/// `bench-sim --still-labels`' tolerance for a still step before a takeover
/// ([`RoundsPlan::still_labels`]): 1 cm of the hand or the nut, 0.01 of a rotation's component.
/// In the stalls it was made for, the hand at rest moved 0.1-2 mm in 30 steps.
///
/// Off by default: in seed 8's run at 674c55e, round 2's monitor asked late into stalls, their
/// still steps before the takeovers entered round 3's union labelled nominal, and round 3's
/// monitor scored failure 0 on every step of 4 episodes that stalled (280-336 of 400 steps with
/// the hand moving under 1 mm) and failed with nobody asked. With the marking the same seed's
/// monitor asked less (800 watched steps in round 3 against 1,355) and solved fewer episodes in
/// round 2 (22 of 30 against 26) and round 3 (23 against 24), below random requests of the same
/// attention (25), and the same 4 episodes stalled with failure 0 on every step again; README,
/// "A stall labelled as the state it is".
pub const STILL_TOLERANCE: f32 = 0.01;

/// Which robot the rounds deploy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RobotKind {
    /// The BC-RNN policy trained each round (the paper's setting).
    Learned,
    /// The task's scripted robot (built-in task only); it does not learn.
    Scripted,
}

/// The monitor the rounds deploy after each retraining.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MonitorKind {
    /// The BiLSTM classifier with the paper's beta 0.6 and 5 of 10 and the exporter's alpha
    /// (from held-out demonstrations).
    Paper,
    /// The BiLSTM classifier with alpha, the failure logit's offset, beta and K of P set by the
    /// rule at this false-alarm rate on the union's validation episodes
    /// ([`crate::baselines::calibrated_monitor`], `compare`'s "Foresight int8").
    Calibrated { rate: f64 },
    /// The tree head fitted on the core's tree views of the union's training episodes, calibrated
    /// the same way (`compare`'s "Foresight int8, tree head").
    TreeHead { rate: f64 },
}

impl MonitorKind {
    /// The rule's false-alarm rate and whether the tree head replaces the classifier, for the
    /// calibrated monitors; None for the paper's.
    pub fn by_rule(self) -> Option<(f64, bool)> {
        match self {
            MonitorKind::Paper => None,
            MonitorKind::Calibrated { rate } => Some((rate, false)),
            MonitorKind::TreeHead { rate } => Some((rate, true)),
        }
    }
}

/// Sizes of a rounds run.
#[derive(Clone, Debug)]
pub struct RoundsPlan {
    pub seed: u64,
    pub demos: usize,
    /// Action noise of the expert's demonstrations (what they record: [`Task::demo`]).
    pub demo_noise: f32,
    /// Episodes deployed per round (per method in rounds 2 and 3).
    pub episodes: usize,
    pub train: TrainConfig,
    /// Demo bank size of each exported monitor.
    pub bank_size: usize,
    pub robot: RobotKind,
    /// How the deployed learned policy picks its mixture mode each step. The monitor's
    /// imagination always draws it from the mixture weights (SPEC.md, "Policy pi"), as robomimic's
    /// GMM policies do in their rollouts; [`ModeRule::Sampled`] deploys the policy the monitor
    /// imagines.
    pub mode_rule: ModeRule,
    /// Feed flipping quaternions as stored (else sign-free, [`feed_of`]).
    pub raw_quaternions: bool,
    /// Fine-tune instead of retraining from scratch after rounds 1 and 2 (None: every round
    /// trains fresh weights on the union).
    pub retrain: Option<Retrain>,
    /// Validation episodes per candidate policy (0: no selection). Each policy-stage snapshot
    /// (`train.policy.snapshot_every`, [`Retrain::snapshot_every`]) is deployed alone on the same
    /// episodes, on seeds no round deploys on, and the one with most successes is kept (the later
    /// epoch on a tie), as robomimic keeps its checkpoints by rollout success. The monitor is
    /// exported with the kept policy.
    pub policy_trials: usize,
    pub monitor: MonitorKind,
    /// Mark the robot's still steps before each takeover pre-intervention in the union the
    /// monitor learns from, within this tolerance of the takeover's state
    /// ([`crate::labels::mark_still_before_takeovers`]); None keeps the Sirius labels. The
    /// rounds' HDF5 files keep the Sirius labels either way. Off in both plans
    /// ([`STILL_TOLERANCE`] says why).
    pub still_labels: Option<f32>,
    /// The tree head's training stalls continued past their takeovers within this tolerance
    /// ([`crate::tree_head::continue_stalls`]); None fits on the union as it is. Off in both
    /// plans: with `bench-sim --continue-stalls` on seeds 8 and 9 the monitor left 1 failed
    /// episode unhelped in rounds 2 and 3 (7 without), but solved 100 of 120 (103 without), its
    /// supervisor failing more of the recoveries it was asked into (README, "A stall that
    /// outlasts the labels").
    pub stalls: Option<f32>,
}

/// How rounds 2 and 3 fine-tune the previous round's model on the union (the world model, the
/// policy stage and the classifier continue from its weights and its observation normalisation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Retrain {
    /// Joint-stage batches (about; whole epochs of the preset's batch cap).
    pub world_model_batches: usize,
    pub policy_epochs: usize,
    /// Policy snapshots for [`RoundsPlan::policy_trials`] every this many epochs.
    pub snapshot_every: Option<usize>,
}

impl RoundsPlan {
    /// The built-in task's plan.
    ///
    /// The deployed policy acts on the encoder's latents, so the encoder needs more training than
    /// the monitor alone would: with 64 demonstrations and the policy stage, the policy alone
    /// solved 0 of 16 episodes after 100 joint batches (the quick preset) and 8 of 16 after
    /// 1,000 (it then misses the hole by 6-21 mm when it fails; 5 mm enters). Retrained on the
    /// first round's data too, it needs 2,000 (see [`ROUNDS_SAMPLE_WEIGHTS`]). Hence
    /// [`Self::with_world_model_batches`] here, and more demonstrations than the monitor needs.
    ///
    /// Each stage keeps its last epoch and runs every epoch (no validation selection or early
    /// stopping): a selection by imagination error may keep an encoder too early for the policy
    /// that acts on it, and the rounds' published tables were measured this way.
    pub fn new(quick: bool, seed: u64) -> Self {
        let mut train = if quick { TrainConfig::quick() } else { TrainConfig::controller() };
        train.seed = seed;
        train.world_model.select = WorldSelect::Last;
        train.world_model.patience = None;
        train.classifier.select = ClassifierSelect::Last;
        train.classifier.patience = None;
        train.sample_weights = ROUNDS_SAMPLE_WEIGHTS;
        Self {
            seed,
            demos: if quick { 32 } else { 64 },
            demo_noise: 0.02,
            episodes: if quick { 16 } else { 40 },
            train,
            bank_size: if quick { 1024 } else { foresight_export::ExportOptions::default().bank_size },
            robot: RobotKind::Learned,
            // The built-in task's published rounds were measured with the most likely mode.
            mode_rule: ModeRule::MostLikely,
            raw_quaternions: false,
            retrain: None,
            policy_trials: 0,
            // The built-in task's published rounds were measured with the paper's monitor.
            monitor: MonitorKind::Paper,
            still_labels: None,
            stalls: None,
        }
        .with_world_model_batches(if quick { 500 } else { 2000 })
        .with_policy_epochs(if quick { 20 } else { 40 })
    }

    /// The plan with about `batches` batches of the joint stage (`train::world_model`), as
    /// epochs of the preset's `max_batches_per_epoch`.
    pub fn with_world_model_batches(mut self, batches: usize) -> Self {
        set_world_model_batches(&mut self.train, batches);
        self
    }

    /// The plan with `epochs` of the policy stage (`train::policy_stage`): the deployed policy
    /// needs more behaviour cloning than the joint stage gives it on a CPU budget.
    pub fn with_policy_epochs(mut self, epochs: usize) -> Self {
        self.train.policy.epochs = epochs;
        self
    }

    /// robosuite's plan (`foresight bench-sim`): its episodes are far dearer than the built-in
    /// task's (about 50-120 simulator steps per second on one core, up to 400 steps each).
    pub fn robosuite(quick: bool, seed: u64) -> Self {
        let mut plan = Self::new(quick, seed);
        plan.demos = if quick { 20 } else { 60 };
        // The demonstrations record the expert's command before the noise (DART), so the noise
        // only widens the states they cover: at 0.1 the expert still solved 8 of 8 seeds (7 of 8
        // at 0.05 and at 0.15), its episodes 120-360 steps instead of 115-140.
        plan.demo_noise = 0.1;
        // A robosuite episode of 400 steps costs about 6 s alone and 12 s with the monitor
        // ticking, so a monitored round of 4 methods costs about 37 s per episode index.
        plan.episodes = if quick { 6 } else { 30 };
        // The quick run keeps the quick preset's 100 joint batches and 20 policy epochs to stay
        // short; its policy is then too weak to act alone. With 24 demonstrations, 8 episodes
        // and 40 policy epochs in each of its three trainings it took 51 minutes; with these
        // settings, 15 (901 s alone on 2 cores).
        let batches = if quick { 100 } else { 2000 };
        // The policy stage runs all its epochs and keeps the last: on the full plan's round-0
        // model (60 demonstrations, seed 7) the policy alone solved 1 of round 1's 30 episodes
        // with the epoch of lowest validation NLL (epoch 2 of 5, early-stopped) and 8 of 30 with
        // the 80th, whose validation NLL had risen from -17 to +961: closed-loop success did not
        // follow the validation NLL (`examples/policy_probe.rs`, `POLICY_SELECT=last`).
        plan.train.policy.select = crate::train::PolicySelect::Last;
        // The deployed policy draws its mixture mode as the monitor imagines it: on the seed-8
        // round-0 model (the 80th epoch), alone on the 60 episodes of rounds 1 and 2, it solved 13
        // with drawn modes against 3 with the most likely one (7 and 6 of 30 against 1 and 2;
        // `examples/policy_probe.rs` with `EVAL_ONLY=1`, `MODE=sampled|likely`). With the most
        // likely mode it mostly never lifted the nut (23 of round 2's 30).
        plan.mode_rule = ModeRule::Sampled;
        // At most 80 batches of 128 chunks per policy epoch, so that a round's policy stage does
        // not grow with the union: 60 demonstrations give 64-66 batches (seeds 7 and 8), so
        // round 0 keeps every chunk, and each later round takes at most a quarter more steps than
        // round 0's. At the preset's 200, the full run's round-2 policy stage (on 90 episodes)
        // took 33 minutes against round 0's 11, and its round-3 stage would take longer still,
        // past the full run's two hours.
        plan.train.policy.max_batches_per_epoch = Some(80);
        // Retrained from scratch on the union, the policy got worse from round to round: alone
        // 7/30 after round 0, 2/30 after round 1 (seed 8; 3/30 then 0/30 in an earlier run),
        // and a round's training took 46 minutes. Rounds 2 and 3 therefore fine-tune the previous
        // round's model on the union, at about a third of round 0's cost, and every training
        // keeps the policy snapshot that succeeds most often alone on 12 validation episodes
        // (the full run only: the quick run's policy is too weak for the trials to tell apart).
        // The first 10 steps of each takeover leave the policy loss: the scripted supervisor,
        // stepping in where the robot was descending, first backs off upwards (the hand rose by
        // more than 0.1 of full scale on 58 % of those steps in seed 8's round 1, against 29 % of
        // the demonstrations' steps). Fine-tuning round 0's model on the demonstrations and round
        // 1 that way, the policy alone solved 18 and 20 of 60 episodes (training seeds 8 and 9)
        // against 10 and 12 with every takeover step, and 22 and 27 on the demonstrations alone
        // (`examples/policy_probe.rs`, `ONSET`; README, the control experiment).
        plan.train.sample_weights.takeover_onset = 10;
        plan.retrain = Some(Retrain {
            world_model_batches: if quick { 50 } else { 600 },
            policy_epochs: if quick { 10 } else { 30 },
            snapshot_every: (!quick).then_some(10),
        });
        if !quick {
            plan.policy_trials = 12;
            plan.train.policy.snapshot_every = Some(20);
        }
        // The monitor `compare` found best on the Nut Assembly development data, calibrated by
        // its rule (5 % false alarms on nominal validation steps).
        plan.monitor = MonitorKind::TreeHead { rate: crate::baselines::thresholds::RULE_RATE };
        plan.with_world_model_batches(batches).with_policy_epochs(if quick { 20 } else { 80 })
    }
}

fn set_world_model_batches(cfg: &mut TrainConfig, batches: usize) {
    let w = &mut cfg.world_model;
    let per_epoch = w.max_batches_per_epoch.unwrap_or(100).max(1);
    w.epochs = batches.div_ceil(per_epoch);
}

/// One row of the rounds table.
#[derive(Clone, Debug)]
pub struct RoundRow {
    pub round: usize,
    pub method: String,
    pub stats: RoundStats,
    pub takeovers: usize,
    pub watched: usize,
    pub asks: usize,
    pub robot_steps: usize,
}

/// The columns of the rounds table.
const COLUMNS: [&str; 11] = [
    "round",
    "method",
    "success",
    "unhelped",
    "helped (ok)",
    "takeovers",
    "watched",
    "H",
    "T",
    "asks/step",
    "ROHE",
];

impl RoundRow {
    /// The row's cells, in [`COLUMNS`] order.
    fn cells(&self) -> [String; 11] {
        let st = &self.stats;
        [
            self.round.to_string(),
            self.method.clone(),
            format!("{:.3}", st.success_rate()),
            st.unhelped_failures().to_string(),
            format!("{} ({})", st.helped, st.helped_successes),
            self.takeovers.to_string(),
            self.watched.to_string(),
            st.human_steps.to_string(),
            st.total_steps.to_string(),
            format!("{:.3}", self.asks as f64 / self.robot_steps.max(1) as f64),
            format!("{:.3}", st.normalized_rohe()),
        ]
    }

    fn of(round: usize, method: &str, d: &Deployment) -> Self {
        Self {
            round,
            method: method.to_string(),
            stats: d.stats(),
            takeovers: d.takeovers,
            watched: d.watched,
            asks: d.asks,
            robot_steps: d.robot_steps,
        }
    }
}

/// Methods of the monitored rounds, in table order.
pub const METHODS: [&str; 5] = [
    "foresight int8",
    "OOD test alone",
    "random, same attention",
    "robot alone",
    "ThriftyDAgger, same watch",
];

/// Seed offset of ThriftyDAgger's networks.
const THRIFTY_SEED: u64 = 0x7A1F;

/// Trains the four networks on `data` (round 0, without failure labels: the classifier stage is
/// skipped, only the policy is deployed from it); from `start` with [`RoundsPlan::retrain`]'s
/// schedule when given.
fn train_round(
    data: &Dataset,
    plan: &RoundsPlan,
    with_classifier: bool,
    start: Option<train::Start>,
) -> Result<train::TrainOutput> {
    let mut cfg = plan.train.clone();
    if !with_classifier {
        cfg.classifier.epochs = 0;
    }
    if let (Some(r), Some(_)) = (plan.retrain, &start) {
        set_world_model_batches(&mut cfg, r.world_model_batches);
        cfg.policy.epochs = r.policy_epochs;
        cfg.policy.snapshot_every = r.snapshot_every;
    }
    let opts = TrainOptions { progress: true, ..Default::default() };
    train::train_from(data, &cfg, &opts, start)
}

/// The seeds of the episodes that choose the policy deployed in `round` (none of them is a
/// deployment's: those come from `plan.seed ^ round * 0x100`).
fn trial_seed(plan: &RoundsPlan, round: usize) -> u64 {
    plan.seed ^ 0x5E1E_C7ED_0000 ^ round as u64
}

/// Successes of `model` with `policy` deployed alone (by `plan.mode_rule`) on
/// `plan.policy_trials` episodes from `seed`.
fn successes_alone(
    task: &mut dyn Task,
    model: &foresight_export::FloatModel,
    policy: &foresight_export::float_model::Policy,
    feed: &Feed,
    plan: &RoundsPlan,
    seed: u64,
) -> Result<usize> {
    let mut candidate = model.clone();
    candidate.policy = policy.clone();
    let robot = Robot::Learned(&candidate, plan.mode_rule);
    let d = deploy(task, robot, feed, None, Asker::Nobody, plan.policy_trials, seed, false)?;
    Ok(d.stats().successes)
}

/// [`RoundsPlan::policy_trials`]: deploys each of `out`'s policy snapshots alone on the same
/// validation episodes and writes the most successful into `out.model` (the last on a tie).
/// Returns a line for the report, or None when there is nothing to choose from.
fn choose_policy(
    task: &mut dyn Task,
    out: &mut train::TrainOutput,
    feed: &Feed,
    plan: &RoundsPlan,
    round: usize,
) -> Result<Option<String>> {
    if plan.policy_trials == 0 || out.policy_snapshots.is_empty() {
        return Ok(None);
    }
    let seed = trial_seed(plan, round);
    let mut scores = Vec::new();
    let mut best: Option<(usize, usize)> = None;
    for (i, snap) in out.policy_snapshots.iter().enumerate() {
        let wins = successes_alone(task, &out.model, &snap.policy, feed, plan, seed)?;
        eprintln!(
            "round {round}: policy after epoch {}: {wins}/{} validation episodes alone",
            snap.epoch, plan.policy_trials
        );
        scores.push(format!("{}: {wins}", snap.epoch));
        if best.is_none_or(|(_, b)| wins >= b) {
            best = Some((i, wins));
        }
    }
    let (i, wins) = best.expect("at least one snapshot");
    let snap = &out.policy_snapshots[i];
    out.model.policy = snap.policy.clone();
    Ok(Some(format!(
        "round {round}: the policy after epoch {} ({wins}/{} validation episodes alone; by epoch {})",
        snap.epoch,
        plan.policy_trials,
        scores.join(", ")
    )))
}

/// How the policy and the monitor read the task's observations: as stored, or, unless
/// `plan.raw_quaternions`, with the quaternions whose stored sign flips in the demonstrations fed
/// sign-free (`data::keys`; robosuite's nut quaternion in `object-state`). Found blocks are
/// printed.
fn feed_of(demos: &Dataset, plan: &RoundsPlan) -> Feed {
    if plan.raw_quaternions {
        return Feed::raw(&demos.obs_keys);
    }
    let (feed, found) = Feed::sign_free(demos);
    for f in &found {
        println!("{}", f.describe(demos, "the policy and the monitor read it sign-free (6-D rotation)"));
    }
    feed
}

/// Writes the model deployed in `round` (with the kept policy) and its posterior into
/// `out/models/round{round}/`, so that a later run can fine-tune from it
/// (`train::checkpoint::load_start`) or export it again.
fn save_model(out: &Path, round: usize, trained: &train::TrainOutput) -> Result<()> {
    let dir = out.join("models").join(format!("round{round}"));
    train::checkpoint::save_trained(&dir, &trained.model, &trained.posterior)
}

/// The int8 monitor of a model trained on `data` (`plan.monitor`'s), as bundle bytes, with a
/// line for the report when it was calibrated.
fn export_monitor(
    trained: &train::TrainOutput,
    data: &Dataset,
    plan: &RoundsPlan,
) -> Result<(Vec<u8>, Option<String>)> {
    let options = foresight_export::ExportOptions {
        bank_size: plan.bank_size,
        parity: None,
        ..default_export_options()
    };
    let exported = export_from_dataset(&trained.model, data, &options)?;
    let Some((rate, trees)) = plan.monitor.by_rule() else {
        return Ok((exported.bundle_bytes, None));
    };
    let split = crate::baselines::training_split(&trained.report, data)?;
    let params = crate::tree_head::TreeHeadParams { stalls: plan.stalls, ..Default::default() };
    let m =
        crate::baselines::calibrated_monitor(&exported, data, &split, rate, trees.then_some(&params), true)?;
    Ok((m.bundle, Some(m.summary)))
}

/// Runs rounds 0..=3 of `plan` on `task` into `out`; returns the report text (also written to
/// `out/rounds.txt` and, as Markdown, `out/rounds.md`).
pub fn run_rounds(task: &mut dyn Task, out: &Path, plan: &RoundsPlan) -> Result<String> {
    let t0 = Instant::now();
    create_run_dirs(out, &[])?;
    let stage = |what: &str| stage(what, t0);
    let write = |name: &str, ds: &Dataset| write_run_data(out, name, ds);
    let seed_of = |round: usize| plan.seed ^ (round as u64 * 0x100);

    stage(&format!("round 0: {} expert demonstrations on {}", plan.demos, task.name()));
    let demos = task.demos(plan.demos, plan.seed, plan.demo_noise)?;
    write("round0_demos.hdf5", &demos)?;
    let feed = feed_of(&demos, plan);
    let mut union = demos;
    // The last training's output: the learned robot of the next round, and where a fine-tuning
    // round starts.
    let mut last: Option<train::TrainOutput> = None;
    let mut choices = Vec::new();
    if plan.robot == RobotKind::Learned {
        stage("round 0: training the policy on the demonstrations");
        let mut trained = train_round(&feed.dataset(&union), plan, false, None)?;
        choices.extend(choose_policy(task, &mut trained, &feed, plan, 1)?);
        save_model(out, 1, &trained)?;
        last = Some(trained);
    }
    let mut rows = Vec::new();
    let mut bundle: Option<Vec<u8>> = None;
    let mut thrifty: Option<ThriftyAsker> = None;
    for round in 1..=3 {
        let seed = seed_of(round);
        let robot = match &last {
            Some(o) if plan.robot == RobotKind::Learned => Robot::Learned(&o.model, plan.mode_rule),
            _ => Robot::Scripted,
        };
        let mut run =
            |asker: Asker| deploy(task, robot, &feed, bundle.as_deref(), asker, plan.episodes, seed, true);
        let kept = if round == 1 {
            stage("round 1: deployment under full supervision (and the robot alone)");
            let supervised = run(Asker::Always)?;
            let alone = run(Asker::Nobody)?;
            rows.push(RoundRow::of(1, FULL_SUPERVISION, &supervised));
            rows.push(RoundRow::of(1, METHODS[3], &alone));
            write("round1_alone.hdf5", &alone.data)?;
            supervised
        } else {
            stage(&format!("round {round}: deploying with the monitor deciding (and the ablations)"));
            let ours = run(Asker::Monitor)?;
            let rate = equal_attention_rate(ours.watched, ours.robot_steps);
            let ood = run(Asker::OodOnly)?;
            let random = run(Asker::Random { p: rate })?;
            let alone = run(Asker::Nobody)?;
            // ThriftyDAgger with the monitor's human attention: its requests would make the
            // supervisor watch as many steps of the monitor's episodes as the monitor did.
            let thrifty = thrifty.as_mut().context("ThriftyDAgger is trained with the monitor")?;
            let asked = thrifty.at_attention(&feed.dataset(&ours.data), ours.watched, WATCH_STEPS);
            choices.push(format!(
                "round {round}'s ThriftyDAgger at the monitor's attention ({} watched steps; request rate {:.2} % of robot steps): {thrifty:?}",
                ours.watched,
                100.0 * asked
            ));
            let thrifty = run(Asker::Thrifty(thrifty))?;
            for (m, d) in METHODS.iter().zip([&ours, &ood, &random, &alone, &thrifty]) {
                rows.push(RoundRow::of(round, m, d));
            }
            for (name, d) in [("ood", &ood), ("random", &random), ("alone", &alone), ("thrifty", &thrifty)] {
                write(&format!("round{round}_{name}.hdf5"), &d.data)?;
            }
            ours
        };
        write(&format!("round{round}.hdf5"), &kept.data)?;
        union = concat(&[&union, &kept.data])?;
        if round < 3 {
            stage(&format!(
                "round {}: training the policy and the monitor on rounds 0..{round} ({} episodes)",
                round + 1,
                union.episodes.len()
            ));
            let mut fed = feed.dataset(&union);
            if let Some(tolerance) = plan.still_labels {
                let marked = crate::labels::mark_still_before_takeovers(&mut fed, tolerance);
                choices.push(format!(
                    "round {}'s labels: {marked} still robot steps before a takeover marked pre-intervention (tolerance {tolerance})",
                    round + 1
                ));
            }
            let start = plan
                .retrain
                .and(last.take())
                .map(|o| train::Start { model: o.model, posterior: o.posterior });
            let mut trained = train_round(&fed, plan, true, start)?;
            if plan.robot == RobotKind::Learned {
                choices.extend(choose_policy(task, &mut trained, &feed, plan, round + 1)?);
            }
            save_model(out, round + 1, &trained)?;
            stage(&format!("round {}: exporting the monitor", round + 1));
            let (bytes, calibrated) = export_monitor(&trained, &fed, plan)?;
            choices.extend(calibrated.map(|c| format!("round {}'s monitor: {c}", round + 1)));
            std::fs::write(out.join(format!("monitor_round{}.fsb", round + 1)), &bytes)?;
            stage(&format!("round {}: training ThriftyDAgger on the same episodes", round + 1));
            let split = trained.report.split.as_ref().context("the training report has no split")?;
            let fit = crate::baselines::nets::Fit::default();
            let rule = crate::baselines::thresholds::RULE_RATE;
            thrifty = Some(ThriftyAsker::train(&fed, split, rule, &fit, plan.seed ^ THRIFTY_SEED, true));
            last = Some(trained);
            bundle = Some(bytes);
        }
    }

    stage("report and plots");
    let report = report(&task.name(), plan, &rows, &choices);
    let series = |metric: fn(&RoundStats) -> f64| -> Vec<RoundSeries> {
        METHODS
            .iter()
            .map(|m| RoundSeries {
                method: m.to_string(),
                points: rows
                    .iter()
                    .filter(|r| {
                        r.method == *m || (r.round == 1 && r.method == FULL_SUPERVISION && *m != METHODS[3])
                    })
                    .map(|r| (r.round, metric(&r.stats) as f32))
                    .collect(),
            })
            .collect()
    };
    plot_rounds(
        &out.join("plots").join("success.png"),
        "success rate per round",
        "success rate",
        &series(RoundStats::success_rate),
    )?;
    plot_rounds(
        &out.join("plots").join("rohe.png"),
        "Normalized ROHE per round (success / (1 + H / T))",
        "Normalized ROHE",
        &series(RoundStats::normalized_rohe),
    )?;
    crate::shadow::write_text(&out.join("rounds.txt"), &report)?;
    crate::shadow::write_text(&out.join("rounds.md"), &markdown(&task.name(), plan, &rows, &choices))?;
    Ok(format!(
        "{report}\nplots: {}, {}\ntotal time {:.1} s\n",
        out.join("plots/success.png").display(),
        out.join("plots/rohe.png").display(),
        t0.elapsed().as_secs_f64()
    ))
}

/// The method name of round 1's supervised deployment.
pub const FULL_SUPERVISION: &str = "full supervision (rules)";

fn robot_name(plan: &RoundsPlan) -> &'static str {
    match (plan.robot, plan.mode_rule) {
        (RobotKind::Learned, ModeRule::Sampled) => {
            "learned BC-RNN policy (mode drawn from its mixture), retrained each round"
        }
        (RobotKind::Learned, ModeRule::MostLikely) => {
            "learned BC-RNN policy (most likely mode), retrained each round"
        }
        (RobotKind::Scripted, _) => "scripted robot",
    }
}

/// The rounds table; `choices` are [`RoundsPlan::policy_trials`]'s lines and the calibrated
/// monitors' ([`MonitorKind::TreeHead`]).
pub fn report(task: &str, plan: &RoundsPlan, rows: &[RoundRow], choices: &[String]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Foresight rounds: {task}, {}, seed {}, {} demos, {} episodes per round and method",
        robot_name(plan),
        plan.seed,
        plan.demos,
        plan.episodes
    );
    let widths = [5, 26, 8, 9, 12, 9, 8, 8, 8, 10, 9];
    let line = |cells: &[String]| -> String {
        let mut l = String::new();
        for (i, (c, w)) in cells.iter().zip(widths).enumerate() {
            let _ = if i < 2 { write!(l, "{c:<w$} ") } else { write!(l, "{c:>w$} ") };
        }
        l.trim_end().to_string()
    };
    let _ = writeln!(s, "{}", line(&COLUMNS.map(String::from)));
    for r in rows {
        let _ = writeln!(s, "{}", line(&r.cells()));
    }
    let _ = writeln!(
        s,
        "unhelped: failed episodes nobody stepped into; helped (ok): episodes the supervisor stepped into (of them succeeded); watched: robot steps the supervisor watched; H: human-control steps; T: all steps; ROHE = success / (1 + H / T)."
    );
    let _ = writeln!(
        s,
        "Round 1: the supervisor watches every step. Rounds 2-3: a request makes it watch {WATCH_STEPS} steps and its rules decide; the same episodes for every method; only the full monitor's episodes enter the next round's training data. 'robot alone' is the round's policy without help."
    );
    let _ = writeln!(s, "{}", training_line(plan));
    for c in choices {
        let _ = writeln!(s, "{c}");
    }
    s
}

/// How the policy was trained between rounds (and chosen, with [`RoundsPlan::policy_trials`]).
fn training_line(plan: &RoundsPlan) -> String {
    let mut s = match plan.retrain {
        Some(r) => format!(
            "Training: round 0 from scratch; after rounds 1 and 2, fine-tuned from the previous round's model on the union ({} joint batches, {} policy epochs).",
            r.world_model_batches, r.policy_epochs
        ),
        None => "Training: from scratch on the union after every round.".to_string(),
    };
    let _ = match plan.monitor.by_rule() {
        None => write!(s, " Monitor: the BiLSTM classifier at the paper's beta 0.6 and 5 of 10."),
        Some((rate, trees)) => write!(
            s,
            " Monitor: the {}, its thresholds by the rule ({:.0} % false alarms on the training split's nominal validation steps).",
            if trees { "tree head" } else { "BiLSTM classifier" },
            100.0 * rate
        ),
    };
    if plan.policy_trials > 0 {
        let _ = write!(
            s,
            " The deployed policy is the policy-stage snapshot that succeeded most often alone on {} validation episodes (seeds no round deploys on).",
            plan.policy_trials
        );
    }
    s
}

/// The rounds table as Markdown.
pub fn markdown(task: &str, plan: &RoundsPlan, rows: &[RoundRow], choices: &[String]) -> String {
    let mut s = format!(
        "# Foresight rounds: {task}\n\n{}, seed {}, {} demonstrations, {} episodes per round and method.\n\n",
        robot_name(plan),
        plan.seed,
        plan.demos,
        plan.episodes
    );
    let _ = writeln!(s, "| {} |", COLUMNS.join(" | "));
    let _ = writeln!(s, "|{}", "---|".repeat(COLUMNS.len()));
    for r in rows {
        let _ = writeln!(s, "| {} |", r.cells().join(" | "));
    }
    let _ = writeln!(s, "\n{}", training_line(plan));
    if !choices.is_empty() {
        s.push('\n');
    }
    for c in choices {
        let _ = writeln!(s, "- {c}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::action_mode;
    use foresight_core::config::MonitorConfig;

    /// A tiny plan on the built-in task whose policy stage hands back two snapshots.
    fn tiny_plan() -> RoundsPlan {
        let mut plan = RoundsPlan::new(true, 5);
        plan.train = TrainConfig { seed: 5, sample_weights: ROUNDS_SAMPLE_WEIGHTS, ..TrainConfig::tiny() };
        plan.train.classifier.epochs = 0;
        plan.train.policy.epochs = 2;
        plan.train.policy.batch_size = 16;
        plan.train.policy.max_batches_per_epoch = Some(2);
        plan.train.policy.select = train::PolicySelect::Last;
        plan.train.policy.snapshot_every = Some(1);
        plan.retrain = Some(Retrain { world_model_batches: 8, policy_epochs: 1, snapshot_every: None });
        plan.policy_trials = 3;
        plan
    }

    #[test]
    fn the_trials_keep_the_snapshot_that_succeeds_most_and_fine_tuning_starts_from_the_model() {
        let mut task = BuiltinTask::default();
        let plan = tiny_plan();
        let demos = task.demos(6, 5, 0.02).unwrap();
        let feed = Feed::raw(&demos.obs_keys);
        let mut out = train_round(&demos, &plan, false, None).unwrap();
        assert_eq!(out.policy_snapshots.iter().map(|s| s.epoch).collect::<Vec<_>>(), [1, 2]);
        assert_eq!(out.policy_snapshots[1].policy, out.model.policy, "the last snapshot is the kept epoch");
        // Each snapshot's successes on the trial seeds, deployed the same way.
        let wins: Vec<usize> = out
            .policy_snapshots
            .iter()
            .map(|snap| {
                successes_alone(&mut task, &out.model, &snap.policy, &feed, &plan, trial_seed(&plan, 1))
                    .unwrap()
            })
            .collect();
        let line = choose_policy(&mut task, &mut out, &feed, &plan, 1).unwrap().expect("two candidates");
        let kept = if wins[0] > wins[1] { 0 } else { 1 };
        assert_eq!(out.model.policy, out.policy_snapshots[kept].policy, "{wins:?}");
        assert!(line.contains(&format!("epoch {}", kept + 1)) && line.contains("/3 validation"), "{line}");
        // No trials, or nothing to choose from: the model stays as trained.
        let before = out.model.clone();
        let none = RoundsPlan { policy_trials: 0, ..plan.clone() };
        assert!(choose_policy(&mut task, &mut out, &feed, &none, 1).unwrap().is_none());
        assert_eq!(out.model, before);

        // Fine-tuning starts from the model: its observation normalisation is kept (the encoder
        // was trained on it), its weights move, and its schedule is the retrain one.
        let start = train::Start { model: out.model.clone(), posterior: out.posterior.clone() };
        // The rounds write each round's model where a later run can start from it.
        let dir = std::env::temp_dir().join(format!("foresight-rounds-models-{}", std::process::id()));
        save_model(&dir, 1, &out).unwrap();
        assert_eq!(train::checkpoint::load_start(&dir.join("models/round1")).unwrap(), start);
        let _ = std::fs::remove_dir_all(&dir);
        let tuned = train_round(&demos, &plan, false, Some(start.clone())).unwrap();
        assert_eq!(tuned.model.obs_norm, out.model.obs_norm);
        assert_ne!(tuned.model.encoder, out.model.encoder);
        assert_eq!(tuned.report.policy.len(), 1);
        assert!(tuned.policy_snapshots.is_empty());
        // A start of other sizes is refused with a clear error.
        let mut other = plan.clone();
        other.train.sizes.latent_dim += 1;
        let err = train_round(&demos, &other, false, Some(start)).unwrap_err();
        assert!(err.to_string().contains("sizes differ"), "{err}");
    }

    #[test]
    fn a_tree_head_round_deploys_trees_calibrated_on_the_union_s_validation_episodes() {
        use foresight_core::bundle::Bundle;
        let mut task = BuiltinTask::default();
        let plan = RoundsPlan { monitor: MonitorKind::TreeHead { rate: 0.05 }, ..tiny_plan() };
        let demos = task.demos(6, 5, 0.02).unwrap();
        let feed = Feed::raw(&demos.obs_keys);
        let supervised =
            deploy(&mut task, Robot::Scripted, &feed, None, Asker::Always, 10, 11, false).unwrap();
        assert!(supervised.takeovers > 0, "the supervisor took over");
        let union = concat(&[&demos, &supervised.data]).unwrap();
        let trained = train_round(&union, &plan, true, None).unwrap();
        let split = trained.report.split.clone().unwrap();
        assert!(!split.val.is_empty());
        let loaded = |bytes: &[u8]| {
            let aligned = foresight_export::AlignedBytes::new(bytes);
            let b = Bundle::load(aligned.as_slice()).unwrap();
            (b.shape().trees, *b.config())
        };
        let (bytes, line) = export_monitor(&trained, &union, &plan).unwrap();
        let (trees, cfg) = loaded(&bytes);
        let line = line.expect("a calibrated monitor reports its thresholds");
        assert!(trees > 0, "{line}");
        let gate = |c: &MonitorConfig| {
            format!("beta {:.3}, K {} of P {}", c.failure_threshold, c.gate_count, c.gate_window)
        };
        assert!(line.starts_with("tree head of ") && line.contains(&gate(&cfg)), "{line}");
        assert!(line.contains(&format!("alpha {:.4}", cfg.ood_threshold)), "{line}");
        assert!(report("task", &plan, &[], &[]).contains("tree head, its thresholds by the rule (5 %"));
        assert!(line.ends_with("; 0 failed episodes nobody stepped into left out"), "{line}");
        // A failed deployment nobody stepped into carries no label: one more on each side of the
        // split changes neither the head nor a threshold of the same exported model.
        let mut stalled = supervised.data.episodes[0].clone();
        stalled.action_modes.fill(crate::data::action_mode::ROBOT);
        stalled.classes.fill(crate::data::StepClass::Normal);
        stalled.success = false;
        let mut grown = union.clone();
        grown.episodes.extend([stalled.clone(), stalled]);
        let mut grown_split = split.clone();
        grown_split.train.push(union.episodes.len());
        grown_split.val.push(union.episodes.len() + 1);
        let exported = export_from_dataset(&trained.model, &union, &default_export_options()).unwrap();
        let calibrated = |data: &Dataset, split: &train::Split| {
            crate::baselines::calibrated_monitor(
                &exported,
                data,
                split,
                0.05,
                Some(&Default::default()),
                false,
            )
            .unwrap()
        };
        let (before, after) = (calibrated(&union, &split), calibrated(&grown, &grown_split));
        assert!(before.bundle == after.bundle, "the stalled episodes moved the calibrated monitor");
        assert!(
            after.summary.ends_with("; 2 failed episodes nobody stepped into left out"),
            "{}",
            after.summary
        );
        // The classifier by the same rule.
        let calibrated = RoundsPlan { monitor: MonitorKind::Calibrated { rate: 0.05 }, ..plan.clone() };
        let (bytes, line) = export_monitor(&trained, &union, &calibrated).unwrap();
        let (trees, cfg) = loaded(&bytes);
        let line = line.expect("a calibrated monitor reports its thresholds");
        assert!(
            trees == 0 && line.starts_with("BiLSTM classifier; ") && line.contains(&gate(&cfg)),
            "{line}"
        );
        // The paper's monitor: the classifier, at beta 0.6 and 5 of 10.
        let paper = RoundsPlan { monitor: MonitorKind::Paper, ..plan };
        let (bytes, line) = export_monitor(&trained, &union, &paper).unwrap();
        let (trees, cfg) = loaded(&bytes);
        assert!(line.is_none() && trees == 0);
        assert_eq!((cfg.failure_threshold, cfg.gate_count, cfg.gate_window), (0.6, 5, 10));
    }

    #[test]
    fn thrifty_dagger_asks_at_the_rate_or_attention_it_is_set_to_and_on_what_it_cannot_judge() {
        use rand::SeedableRng;
        let mut task = BuiltinTask::default();
        let demos = task.demos(6, 5, 0.02).unwrap();
        let feed = Feed::raw(&demos.obs_keys);
        let supervised =
            deploy(&mut task, Robot::Scripted, &feed, None, Asker::Always, 10, 11, false).unwrap();
        let union = concat(&[&demos, &supervised.data]).unwrap();
        let split = train::split_episodes(&union, 0.3, &mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
        let fit = crate::baselines::nets::Fit {
            epochs: 2,
            batches_per_epoch: 5,
            batch_size: 64,
            ..Default::default()
        };
        let mut t = ThriftyAsker::train(&union, &split, 0.05, &fit, 3, false);
        let d = union.obs_dim();
        let robot: Vec<&[f32]> = union
            .episodes
            .iter()
            .flat_map(|ep| {
                ep.obs
                    .chunks_exact(d)
                    .zip(&ep.action_modes)
                    .filter(|(_, m)| **m == action_mode::ROBOT)
                    .map(|(o, _)| o)
            })
            .collect();
        assert!(robot.len() > 200, "{} robot steps", robot.len());
        for rate in [0.02, 0.1] {
            t.at_rate(&union, rate);
            let asked = robot.iter().filter(|o| t.asks(o)).count() as f64 / robot.len() as f64;
            // Each test takes its share, so together they ask on between the larger share and all of it.
            let least = t.novelty_share.max(1.0 - t.novelty_share) * rate - 2.0 / robot.len() as f64;
            assert!(asked <= rate + 1e-9 && asked >= least, "asked on {asked} at {rate}: {t:?}");
        }
        // With the human attention held at a number of watched steps: replaying its requests on
        // the same episodes (a request opens a WATCH_STEPS window) watches at most that many.
        let replay = |t: &ThriftyAsker| -> usize {
            let mut total = 0;
            for ep in &union.episodes {
                let mut watching = 0usize;
                for (o, m) in ep.obs.chunks_exact(d).zip(&ep.action_modes) {
                    if watching > 0 && *m != action_mode::HUMAN {
                        total += 1;
                        watching -= 1;
                    }
                    if t.asks(o) {
                        watching = WATCH_STEPS;
                    }
                }
            }
            total
        };
        for target in [60, 150] {
            let rate = t.at_attention(&union, target, WATCH_STEPS);
            let watched = replay(&t);
            assert!(
                rate > 0.0 && watched <= target && watched + 2 * WATCH_STEPS >= target,
                "{watched} of {target}"
            );
        }
        let mut o = robot[0].to_vec();
        o[1] = f32::NAN;
        assert!(t.asks(&o) && t.asks(&robot[0][1..]), "an observation it cannot judge asks");
    }

    #[test]
    fn the_deployed_policy_picks_its_mode_by_the_plan_s_rule() {
        let mut task = BuiltinTask::default();
        let plan = tiny_plan();
        let demos = task.demos(6, 5, 0.02).unwrap();
        let feed = Feed::raw(&demos.obs_keys);
        let out = train_round(&demos, &plan, false, None).unwrap();
        let mut actions = |rule| {
            let robot = Robot::Learned(&out.model, rule);
            let d = deploy(&mut task, robot, &feed, None, Asker::Nobody, 2, 9, false).unwrap();
            d.data.episodes.iter().flat_map(|e| e.actions.clone()).collect::<Vec<f32>>()
        };
        let likely = actions(ModeRule::MostLikely);
        let sampled = actions(ModeRule::Sampled);
        // Both rules are reproducible (the draws are seeded by the episode), and they differ.
        assert_eq!(likely, actions(ModeRule::MostLikely));
        assert_eq!(sampled, actions(ModeRule::Sampled));
        assert_ne!(likely, sampled);
        assert!(report("task", &plan, &[], &[]).contains("most likely mode"));
    }

    #[test]
    fn the_text_and_markdown_tables_carry_the_same_cells() {
        let stats = RoundStats {
            episodes: 4,
            successes: 3,
            human_steps: 10,
            total_steps: 90,
            interventions: 2,
            // The one failure nobody stepped into.
            helped: 2,
            helped_successes: 2,
        };
        let row = RoundRow {
            round: 2,
            method: METHODS[0].into(),
            stats,
            takeovers: 2,
            watched: 40,
            asks: 8,
            robot_steps: 80,
        };
        let plan = RoundsPlan::new(true, 3);
        let text = report("task", &plan, std::slice::from_ref(&row), &[]);
        let md = markdown("task", &plan, std::slice::from_ref(&row), &[]);
        let text_row = text.lines().nth(2).unwrap();
        let cells: Vec<&str> = text_row.split_whitespace().collect();
        assert_eq!(
            cells,
            ["2", "foresight", "int8", "0.750", "1", "2", "(2)", "2", "40", "10", "90", "0.100", "0.675"]
        );
        assert!(
            md.contains("| 2 | foresight int8 | 0.750 | 1 | 2 (2) | 2 | 40 | 10 | 90 | 0.100 | 0.675 |"),
            "{md}"
        );
        assert_eq!(md.lines().filter(|l| l.starts_with('|')).count(), 3);
    }
}
