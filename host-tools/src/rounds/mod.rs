//! System-level evaluation in deployment rounds on the built-in task (SPEC.md, "System level,
//! rounds"): does the monitor let the supervisor step in when it matters, and how much human
//! effort does that cost?
//!
//! - Round 0 trains on demonstrations; the built-in robot policy is scripted and does not learn,
//!   so round 0's model has nothing to deploy with and round 1 does not need it.
//! - Round 1 deploys the robot under full supervision (the supervisor's rules decide every
//!   takeover). Its episodes give the classifier its labels.
//! - Rounds 2 and 3 deploy with the monitor deciding when the supervisor *watches*
//!   ([`Supervision::Watch`], the paper's protocol): a request makes the supervisor watch the
//!   next [`WATCH_STEPS`] steps, and while watching the supervisor's own rules decide whether to
//!   intervene (so the labels stay the human's judgment, not the monitor's requests). The monitor
//!   is trained on the union of the earlier rounds, int8, one tick per control step, and
//!   retrained on the union after each round.
//!
//! What is compared in rounds 2 and 3, on the same episodes (same seeds) and the same round's
//! model: the full monitor, its OOD test alone, random requests that make the supervisor watch
//! as many steps as the full monitor's did (the same human attention), and the robot alone. Only the full monitor's episodes enter the
//! next round's training data (the other methods are ablations of the same model, not separate
//! learners). Per round and method: success rate, human-control steps `H`, total steps `T`,
//! takeovers, watched steps, and Normalized ROHE = success / (1 + H / T).

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use anyhow::{Result, anyhow};
use foresight_core::bundle::Bundle;
use foresight_core::monitor::Monitor;
use foresight_export::AlignedBytes;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::Dataset;
use crate::metrics::RoundStats;
use crate::pipeline::{
    concat, create_run_dirs, default_export_options, export_from_dataset, stage, write_run_data,
};
use crate::plot::{RoundSeries, plot_rounds};
use crate::sim::{self, Supervision, SupervisorRules};
use crate::train::{self, TrainConfig, TrainOptions};

/// Sizes of a rounds run.
#[derive(Clone, Debug)]
pub struct RoundsPlan {
    pub seed: u64,
    pub demos: usize,
    /// Episodes deployed per round (per method in rounds 2 and 3).
    pub episodes: usize,
    pub horizon: usize,
    pub train: TrainConfig,
    /// Demo bank size of each exported monitor.
    pub bank_size: usize,
}

impl RoundsPlan {
    pub fn new(quick: bool, seed: u64) -> Self {
        let mut train = if quick { TrainConfig::quick() } else { TrainConfig::controller() };
        train.seed = seed;
        Self {
            seed,
            demos: if quick { 16 } else { 40 },
            episodes: if quick { 16 } else { 40 },
            horizon: sim::HORIZON,
            train,
            bank_size: if quick { 1024 } else { foresight_export::ExportOptions::default().bank_size },
        }
    }
}

/// Steps a request makes the supervisor watch.
pub const WATCH_STEPS: usize = 20;

/// Who decides when the supervisor watches in a monitored round.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Asker {
    /// The monitor's verdict (OOD or gated failure).
    Monitor,
    /// The monitor's OOD test alone.
    OodOnly,
    /// A request with probability `p` per robot step, independent of the state.
    Random { p: f64 },
    /// Nobody (the robot alone).
    Nobody,
}

/// One method's deployment in one round.
#[derive(Clone, Debug)]
pub struct Deployment {
    pub data: Dataset,
    /// Times control passed to the supervisor.
    pub takeovers: usize,
    /// Robot steps the supervisor watched.
    pub watched: usize,
    /// Robot steps on which the method asked for help, and all robot steps.
    pub asks: usize,
    pub robot_steps: usize,
}

impl Deployment {
    pub fn stats(&self) -> RoundStats {
        RoundStats::of_episodes(self.data.episodes.iter())
    }
}

/// Deploys the built-in robot on `n` episodes (seeds from `seed`) with `asker` deciding takeovers
/// through the int8 monitor in `bundle_bytes`.
pub fn deploy_monitored(
    bundle_bytes: &[u8],
    asker: Asker,
    n: usize,
    seed: u64,
    rules: SupervisorRules,
    horizon: usize,
) -> Result<Deployment> {
    let aligned = AlignedBytes::new(bundle_bytes);
    let bundle = Bundle::load(aligned.as_slice()).map_err(|e| anyhow!("bundle does not load: {e:?}"))?;
    let mut scratch = vec![0u8; Monitor::scratch_bytes(&bundle)];
    let mut monitor = Monitor::new(&bundle, &mut scratch).map_err(|e| anyhow!("monitor: {e:?}"))?;
    let mut coin = ChaCha8Rng::seed_from_u64(seed ^ 0xA5C0);
    let (mut asks, mut robot_steps, mut takeovers, mut watched) = (0usize, 0usize, 0usize, 0usize);
    let mut rollouts = Vec::with_capacity(n);
    for i in 0..n {
        let s = sim::episode_seed(seed, i);
        monitor.reset();
        let mut ask = |obs: &[f32], act: &[f32], human: bool| {
            // The monitor sees every step (its history must stay in step with the episode).
            let v = monitor.step(obs, act);
            let asked = match asker {
                Asker::Monitor => v.ask_for_help,
                Asker::OodOnly => v.ood,
                Asker::Random { p } => coin.random_bool(p.clamp(0.0, 1.0)),
                Asker::Nobody => false,
            };
            if !human {
                robot_steps += 1;
                asks += usize::from(asked);
            }
            asked
        };
        let supervision = match asker {
            Asker::Nobody => Supervision::None,
            _ => Supervision::Watch { rules, watch: WATCH_STEPS, ask: &mut ask },
        };
        let r = sim::run_episode(s, &mut sim::robot_policy(s), supervision, horizon);
        takeovers += r.takeovers;
        watched += r.watched;
        rollouts.push(r);
    }
    Ok(Deployment {
        data: sim::dataset("monitored", seed, horizon, rollouts),
        takeovers,
        watched,
        asks,
        robot_steps,
    })
}

/// Round 1: the robot under the supervisor's rules.
fn deploy_supervised(n: usize, seed: u64, rules: SupervisorRules, horizon: usize) -> Deployment {
    let rollouts = sim::supervised_rollouts(n, seed, rules, horizon);
    let takeovers = rollouts.iter().map(|r| r.takeovers).sum();
    let watched = rollouts.iter().map(|r| r.watched).sum();
    let robot_steps = rollouts
        .iter()
        .map(|r| r.episode.action_modes.iter().filter(|&&m| m != crate::data::action_mode::HUMAN).count())
        .sum();
    Deployment {
        data: sim::dataset("supervised", seed, horizon, rollouts),
        takeovers,
        watched,
        asks: robot_steps,
        robot_steps,
    }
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

impl RoundRow {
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
pub const METHODS: [&str; 4] = ["foresight int8", "OOD test alone", "random, same attention", "robot alone"];

/// Runs rounds 1..=3 into `out`; returns the report text (also written to `out/rounds.txt`).
pub fn run_rounds(out: &Path, plan: &RoundsPlan) -> Result<String> {
    let t0 = Instant::now();
    create_run_dirs(out, &[])?;
    let rules = SupervisorRules::default();
    let stage = |what: &str| stage(what, t0);
    let write = |name: &str, ds: &Dataset| write_run_data(out, name, ds);

    stage("round 0: demonstrations");
    let demos = sim::generate_demos(plan.demos, plan.seed, 0.02, plan.horizon);
    write("round0_demos.hdf5", &demos)?;
    stage("round 1: deployment under full supervision");
    let r1 = deploy_supervised(plan.episodes, plan.seed ^ 0x0001, rules, plan.horizon);
    write("round1.hdf5", &r1.data)?;
    let mut rows = vec![RoundRow::of(1, "full supervision (rules)", &r1)];
    let mut union = concat(&[&demos, &r1.data])?;

    for round in 2..=3 {
        stage(&format!(
            "round {round}: training the monitor on rounds 0..{} ({} episodes)",
            round - 1,
            union.episodes.len()
        ));
        let opts = TrainOptions { progress: true, ..Default::default() };
        let trained = train::train_with(&union, &plan.train, &opts)?;
        let options = foresight_export::ExportOptions {
            bank_size: plan.bank_size,
            parity: None,
            ..default_export_options()
        };
        let exported = export_from_dataset(&trained.model, &union, &options)?;
        exported.save(&out.join(format!("monitor_round{round}.fsb")))?;
        let seed = plan.seed ^ (round as u64 * 0x100);
        stage(&format!("round {round}: deploying with the monitor deciding (and the ablations)"));
        let ours = deploy_monitored(
            &exported.bundle_bytes,
            Asker::Monitor,
            plan.episodes,
            seed,
            rules,
            plan.horizon,
        )?;
        // Random requests that make the supervisor watch as many robot steps as the monitor's
        // did (the same human attention): a step is watched when one of the last WATCH_STEPS
        // steps asked, so a watched fraction w needs p = 1 - (1 - w)^(1 / WATCH_STEPS).
        let w = (ours.watched as f64 / ours.robot_steps.max(1) as f64).min(1.0);
        let rate = 1.0 - (1.0 - w).powf(1.0 / WATCH_STEPS as f64);
        let ood = deploy_monitored(
            &exported.bundle_bytes,
            Asker::OodOnly,
            plan.episodes,
            seed,
            rules,
            plan.horizon,
        )?;
        let random = deploy_monitored(
            &exported.bundle_bytes,
            Asker::Random { p: rate },
            plan.episodes,
            seed,
            rules,
            plan.horizon,
        )?;
        let alone = deploy_monitored(
            &exported.bundle_bytes,
            Asker::Nobody,
            plan.episodes,
            seed,
            rules,
            plan.horizon,
        )?;
        write(&format!("round{round}.hdf5"), &ours.data)?;
        for (m, d) in METHODS.iter().zip([&ours, &ood, &random, &alone]) {
            rows.push(RoundRow::of(round, m, d));
        }
        union = concat(&[&union, &ours.data])?;
    }

    stage("report and plots");
    let report = report(plan, &rows);
    let series = |metric: fn(&RoundStats) -> f64| -> Vec<RoundSeries> {
        METHODS
            .iter()
            .map(|m| RoundSeries {
                method: m.to_string(),
                points: rows
                    .iter()
                    .filter(|r| r.method == *m || (r.round == 1 && r.method.starts_with("full")))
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
    Ok(format!(
        "{report}\nplots: {}, {}\ntotal time {:.1} s\n",
        out.join("plots/success.png").display(),
        out.join("plots/rohe.png").display(),
        t0.elapsed().as_secs_f64()
    ))
}

/// The rounds table.
pub fn report(plan: &RoundsPlan, rows: &[RoundRow]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Foresight rounds: built-in peg insertion, seed {}, {} demos, {} episodes per round and method",
        plan.seed, plan.demos, plan.episodes
    );
    let _ = writeln!(
        s,
        "{:<5} {:<26} {:>8} {:>9} {:>8} {:>8} {:>8} {:>10} {:>9}",
        "round", "method", "success", "takeovers", "watched", "H", "T", "asks/step", "ROHE"
    );
    for r in rows {
        let st = &r.stats;
        let _ = writeln!(
            s,
            "{:<5} {:<26} {:>8.3} {:>9} {:>8} {:>8} {:>8} {:>10.3} {:>9.3}",
            r.round,
            r.method,
            st.success_rate(),
            r.takeovers,
            r.watched,
            st.human_steps,
            st.total_steps,
            r.asks as f64 / r.robot_steps.max(1) as f64,
            st.normalized_rohe()
        );
    }
    let _ = writeln!(
        s,
        "watched: robot steps the supervisor watched; H: human-control steps; T: all steps; ROHE = success / (1 + H / T)."
    );
    let _ = writeln!(
        s,
        "Round 1: the supervisor watches every step. Rounds 2-3: a request makes it watch {WATCH_STEPS} steps and its rules decide; the same episodes for every method; only the full monitor's episodes enter the next round's training data."
    );
    s
}
