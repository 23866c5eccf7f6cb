//! How good is the learned policy on its own? Trains the four networks' first stages (encoder,
//! dynamics, policy; no classifier) on expert demonstrations, then deploys the policy alone and
//! prints each episode's outcome; on the built-in task also where the peg ended up and how far
//! the policy's actions are from the expert's when fed the expert's observations (open loop),
//! per position in the LSTM's reset chunk.
//!
//! ```text
//! cargo run --release -p foresight-host --example policy_probe            # built-in task
//! TASK=robosuite cargo run --release -p foresight-host --example policy_probe
//! ```
//!
//! Settings (environment): `DEMOS` (default 16), `NOISE` (demonstration action noise, 0.02;
//! the robosuite rounds use 0.1),
//! `EPISODES` (16), `WM_BATCHES` (joint-stage batches, default the quick preset's 100),
//! `POLICY_EPOCHS` (20), `POLICY_SELECT` (`last` keeps the policy stage's last epoch, else the best
//! validation NLL), `MODE` (`likely` or `sampled`, see `foresight_host::policy::ModeRule`).
//! robosuite's demonstrations are cached in `target/policy-probe/` (they cost seconds each).
//!
//! Retraining as the rounds do: `DATA=a.hdf5,b.hdf5` trains on those files (e.g. a rounds run's
//! `data/round0_demos.hdf5,data/round1.hdf5`; the first must be the demonstrations) instead of
//! fresh demonstrations, `FULL=1` uses the full rounds plan's training (else the quick one;
//! robosuite's plan on robosuite), and `W_DEMO`, `W_ROBOT`, `W_INTV`, `W_PRE` override the
//! policy's sample weights (`train::SampleWeights`). `START=DIR` fine-tunes from a rounds run's
//! `models/roundR/` on the plan's fine-tuning schedule (`rounds::Retrain`), as rounds 2 and 3 do;
//! with `EVAL_ONLY=1` it deploys that model as it is. `ONSET=k` weighs the first `k` steps of
//! every takeover 0 (`SampleWeights::takeover_onset`; the plan's own value otherwise).
//! The episodes are round `ROUND`'s (default 1) of a rounds run with seed `SEED` (default 7), and
//! the training uses that seed too (or `TRAIN_SEED`). On
//! robosuite, flipping quaternions are fed sign-free as in the rounds (`data::keys::Feed`, found
//! in the demonstrations); `RAW_QUATERNIONS=1` keeps them as stored.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use foresight_export::FloatModel;
use foresight_host::data::keys::Feed;
use foresight_host::data::{Dataset, hdf5};
use foresight_host::policy::{CHUNK, LearnedPolicy, ModeRule};
use foresight_host::robosuite::{BridgeSetup, SimServer};
use foresight_host::rounds::{BuiltinTask, RobosuiteTask, RoundsPlan, Task, Watch};
use foresight_host::sim::{self, Supervision, task::View};
use foresight_host::train::{self, TrainOptions};

fn setting<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn rule() -> ModeRule {
    match std::env::var("MODE").as_deref() {
        Ok("sampled") => ModeRule::Sampled,
        _ => ModeRule::MostLikely,
    }
}

/// The episode seeds: those of round `ROUND` (1) in a rounds run with seed `SEED` (7); with
/// `ROUND=1,2` the `EPISODES` of each round in turn.
fn episode_seed(i: usize) -> u64 {
    let per = setting("EPISODES", 16usize).max(1);
    let round = rounds().get(i / per).copied().unwrap_or(1);
    sim::episode_seed(setting::<u64>("SEED", 7) ^ (round * 0x100), i % per)
}

/// The rounds of `ROUND` (default 1).
fn rounds() -> Vec<u64> {
    std::env::var("ROUND").unwrap_or_else(|_| "1".into()).split(',').filter_map(|r| r.parse().ok()).collect()
}

/// Episodes deployed: `EPISODES` for each round of `ROUND`.
fn episode_count(per: usize) -> usize {
    per * rounds().len()
}

/// `DATA`'s files read with `keys`: the first file (the demonstrations) and all of them
/// concatenated; None when `DATA` is unset.
fn read_data(keys: Vec<String>) -> Result<Option<(Dataset, Dataset)>> {
    let Ok(files) = std::env::var("DATA") else { return Ok(None) };
    let opts = hdf5::ReadOptions { obs_keys: Some(keys), ..Default::default() };
    let read = |f: &str| -> Result<Dataset> { Ok(hdf5::read(&PathBuf::from(f), &opts)?) };
    let parts = files.split(',').map(read).collect::<Result<Vec<_>>>()?;
    let data = foresight_host::pipeline::concat(&parts.iter().collect::<Vec<_>>())?;
    let first = parts.into_iter().next().expect("split yields at least one file");
    Ok(Some((first, data)))
}

fn train(data: &Dataset, robosuite: bool) -> Result<FloatModel> {
    let full = setting("FULL", 0) == 1;
    let seed = setting("TRAIN_SEED", setting("SEED", 7));
    let mut plan = if robosuite { RoundsPlan::robosuite(!full, seed) } else { RoundsPlan::new(!full, seed) };
    let start = match std::env::var("START") {
        Ok(dir) => Some(train::checkpoint::load_start(&PathBuf::from(dir))?),
        Err(_) => None,
    };
    if let (Some(s), true) = (&start, setting("EVAL_ONLY", 0) == 1) {
        println!("no training: deploying START's model as it is");
        return Ok(s.model.clone());
    }
    if let (Some(r), Some(_)) = (plan.retrain, &start) {
        plan = plan.with_world_model_batches(r.world_model_batches).with_policy_epochs(r.policy_epochs);
    }
    plan.train.policy.snapshot_every = None;
    if !full || std::env::var("WM_BATCHES").is_ok() {
        plan = plan.with_world_model_batches(setting("WM_BATCHES", 100));
    }
    if !full || std::env::var("POLICY_EPOCHS").is_ok() {
        plan = plan.with_policy_epochs(setting("POLICY_EPOCHS", 20));
    }
    if std::env::var("POLICY_SELECT").as_deref() == Ok("last") {
        plan.train.policy.select = train::PolicySelect::Last;
    }
    plan.train.classifier.epochs = 0;
    let w = &mut plan.train.sample_weights;
    w.demo = setting("W_DEMO", w.demo);
    w.robot = setting("W_ROBOT", w.robot);
    w.intervention = setting("W_INTV", w.intervention);
    w.pre_intervention = setting("W_PRE", w.pre_intervention);
    w.takeover_onset = setting("ONSET", w.takeover_onset);
    println!("sample weights {w:?}");
    let t0 = Instant::now();
    println!(
        "{} joint epochs, {} policy epochs{}",
        plan.train.world_model.epochs,
        plan.train.policy.epochs,
        if start.is_some() { ", fine-tuned" } else { "" }
    );
    let model = train::train_from(data, &plan.train, &TrainOptions::default(), start)?.model;
    println!("trained on {} episodes in {:.1} s", data.episodes.len(), t0.elapsed().as_secs_f64());
    Ok(model)
}

fn main() -> Result<()> {
    let demos: usize = setting("DEMOS", 16);
    let noise: f32 = setting("NOISE", 0.02);
    let episodes: usize = setting("EPISODES", 16);
    if std::env::var("TASK").as_deref() == Ok("robosuite") {
        return robosuite(demos, noise, episodes);
    }
    let mut task = BuiltinTask::default();
    let data = match read_data(task.obs_keys().into_iter().map(|k| k.name).collect())? {
        Some((_, data)) => data,
        None => task.demos(demos, 7, noise)?,
    };
    let model = train(&data, false)?;
    let mut outcomes: BTreeMap<String, usize> = BTreeMap::new();
    for i in 0..episode_count(episodes) {
        let s = episode_seed(i);
        let mut p = LearnedPolicy::new(&model, rule(), s);
        let r = sim::run_episode(s, &mut |o: &[f32]| p.act(o), Supervision::None, task.horizon);
        let d = data.obs_dim();
        let v = View::of_observation(&r.episode.obs[r.episode.obs.len() - d..]).expect("full frame");
        let lateral = (v.tip[0] - v.hole[0]).hypot(v.tip[1] - v.hole[1]);
        println!(
            "episode {i}: {:?} after {} steps, tip {:.1} mm from the hole's axis, {:.1} mm above its bottom",
            r.status,
            r.episode.action_modes.len(),
            lateral * 1e3,
            (v.tip[2] - v.hole[2]) * 1e3
        );
        *outcomes.entry(format!("{:?}", r.status)).or_default() += 1;
    }
    println!("policy alone: {outcomes:?}");
    open_loop(&model, &task.demos(4, 99, noise)?);
    Ok(())
}

/// The policy fed the expert's observations: mean absolute error of the position deltas and
/// wrong gripper signs, per position in the reset chunk.
fn open_loop(model: &FloatModel, held: &Dataset) {
    let (a, d) = (held.action_dim, held.obs_dim());
    let mut per = [(0.0f64, 0usize, 0usize); CHUNK];
    for e in &held.episodes {
        let mut p = LearnedPolicy::new(model, rule(), 1);
        for (t, (o, want)) in e.obs.chunks_exact(d).zip(e.actions.chunks_exact(a)).enumerate() {
            let got = p.act(o);
            let slot = &mut per[t % CHUNK];
            slot.0 += (0..3).map(|j| f64::from((got[j] - want[j]).abs())).sum::<f64>() / 3.0;
            slot.1 += usize::from((got[a - 1] > 0.0) != (want[a - 1] > 0.0));
            slot.2 += 1;
        }
    }
    for (k, (err, wrong, n)) in per.iter().enumerate() {
        let n = (*n).max(1) as f64;
        println!(
            "open loop, chunk step {k}: position |error| {:.3}, gripper sign wrong {:.1} %",
            err / n,
            100.0 * *wrong as f64 / n
        );
    }
}

fn robosuite(demos: usize, noise: f32, episodes: usize) -> Result<()> {
    let server = SimServer::start(&BridgeSetup::default_paths(None, 400))?;
    let mut task = RobosuiteTask { server };
    let cache = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../target/policy-probe")
        .join(format!("robosuite_demos_{demos}_{noise}_intended.hdf5"));
    let keys: Vec<String> = task.obs_keys().into_iter().map(|k| k.name).collect();
    let opts = hdf5::ReadOptions { obs_keys: Some(keys.clone()), ..Default::default() };
    let (given_demos, given) = read_data(keys)?.unzip();
    // The demonstrations, where the feed's flipping quaternions are found (as the rounds do):
    // `DATA`'s first file, else fresh ones (cached).
    let demos = if let Some(demos) = given_demos {
        demos
    } else if cache.exists() {
        hdf5::read(&cache, &opts)?
    } else {
        let data = task.demos(demos, 7, noise)?;
        std::fs::create_dir_all(cache.parent().expect("has a parent"))?;
        hdf5::write(&cache, &data, &Default::default())?;
        data
    };
    // As the rounds do: flipping quaternions fed sign-free, unless RAW_QUATERNIONS=1.
    let (feed, found) = if setting("RAW_QUATERNIONS", 0) == 1 {
        (Feed::raw(&demos.obs_keys), Vec::new())
    } else {
        Feed::sign_free(&demos)
    };
    println!("sign-free quaternions: {found:?}");
    let model = train(&feed.dataset(given.as_ref().unwrap_or(&demos)), true)?;
    // Where the nut ends on a success: the demonstrations' last nut positions (the bridge's
    // observation opens with `object-state`, whose values 7..10 are the nut's position; 0..7 are
    // its pose relative to the hand).
    let d = demos.obs_dim();
    let nut_at = |o: &[f32]| -> [f32; 3] { [o[7], o[8], o[9]] };
    let last_nut = |e: &foresight_host::data::Episode| nut_at(&e.obs[e.obs.len() - d..]);
    let ends: Vec<[f32; 3]> = demos.episodes.iter().map(last_nut).collect();
    let peg = [0, 1].map(|k| ends.iter().map(|p| p[k]).sum::<f32>() / ends.len().max(1) as f32);
    let mut successes = 0;
    let mut stages: BTreeMap<&str, usize> = BTreeMap::new();
    for i in 0..episode_count(episodes) {
        let s = episode_seed(i);
        let mut p = LearnedPolicy::new(&model, rule(), s);
        let out = task.episode(s, &mut |o: &[f32]| p.act(&feed.obs(o)), Watch::Never)?;
        let e = &out.episode;
        successes += usize::from(e.success);
        // How far it got: the nut lifted 5 cm above its start, then carried within 2 cm of the
        // peg's axis while lifted.
        let nut: Vec<[f32; 3]> = e.obs.chunks_exact(d).map(nut_at).collect();
        let z0 = nut.first().map_or(0.0, |p| p[2]);
        let lifted = nut.iter().any(|p| p[2] > z0 + 0.05);
        let over = nut.iter().any(|p| p[2] > z0 + 0.05 && (p[0] - peg[0]).hypot(p[1] - peg[1]) < 0.02);
        let stage = match (e.success, over, lifted) {
            (true, _, _) => "success",
            (false, true, _) => "over the peg, not down",
            (false, false, true) => "lifted, not over the peg",
            _ => "never lifted",
        };
        *stages.entry(stage).or_default() += 1;
        let end = nut.last().copied().unwrap_or_default();
        println!(
            "episode {i}: {stage} after {} steps; nut ends {:.0} mm from the peg's axis, {:.0} mm above its start",
            e.action_modes.len(),
            (end[0] - peg[0]).hypot(end[1] - peg[1]) * 1e3,
            (end[2] - z0) * 1e3
        );
    }
    println!("policy alone: {successes}/{} succeeded; {stages:?}", episode_count(episodes));
    task.server.close()
}
