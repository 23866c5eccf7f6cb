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
//! `data/round0_demos.hdf5,data/round1.hdf5`) instead of fresh demonstrations, `FULL=1` uses the
//! full rounds plan's training (else the quick one), and `W_DEMO`, `W_ROBOT`, `W_INTV`, `W_PRE`
//! override the policy's sample weights (`train::SampleWeights`). On robosuite, flipping
//! quaternions are fed sign-free as in the rounds (`data::keys::Feed`); `RAW_QUATERNIONS=1` keeps
//! them as stored.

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

/// The episode seeds (those of round 1 in `foresight rounds`).
fn episode_seed(i: usize) -> u64 {
    sim::episode_seed(7 ^ 0x100, i)
}

fn train(data: &Dataset) -> Result<FloatModel> {
    let full = setting("FULL", 0) == 1;
    let mut plan = RoundsPlan::new(!full, 7);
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
    println!("sample weights {w:?}");
    let t0 = Instant::now();
    let model = train::train_with(data, &plan.train, &TrainOptions::default())?.model;
    println!("trained on {} demonstrations in {:.1} s", data.episodes.len(), t0.elapsed().as_secs_f64());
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
    let data = match std::env::var("DATA") {
        Ok(files) => {
            let keys: Vec<String> = task.obs_keys().into_iter().map(|k| k.name).collect();
            let opts = hdf5::ReadOptions { obs_keys: Some(keys), ..Default::default() };
            let read = |f: &str| -> Result<Dataset> { Ok(hdf5::read(&PathBuf::from(f), &opts)?) };
            let parts = files.split(',').map(read).collect::<Result<Vec<_>>>()?;
            foresight_host::pipeline::concat(&parts.iter().collect::<Vec<_>>())?
        }
        Err(_) => task.demos(demos, 7, noise)?,
    };
    let model = train(&data)?;
    let mut outcomes: BTreeMap<String, usize> = BTreeMap::new();
    for i in 0..episodes {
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
    let data = if cache.exists() {
        let keys = task.obs_keys().into_iter().map(|k| k.name).collect();
        hdf5::read(&cache, &hdf5::ReadOptions { obs_keys: Some(keys), ..Default::default() })?
    } else {
        let data = task.demos(demos, 7, noise)?;
        std::fs::create_dir_all(cache.parent().expect("has a parent"))?;
        hdf5::write(&cache, &data, &Default::default())?;
        data
    };
    // As the rounds do: flipping quaternions fed sign-free, unless RAW_QUATERNIONS=1.
    let (feed, found) = if setting("RAW_QUATERNIONS", 0) == 1 {
        (Feed::raw(&data.obs_keys), Vec::new())
    } else {
        Feed::sign_free(&data)
    };
    println!("sign-free quaternions: {found:?}");
    let model = train(&feed.dataset(&data))?;
    let mut successes = 0;
    for i in 0..episodes {
        let s = episode_seed(i);
        let mut p = LearnedPolicy::new(&model, rule(), s);
        let out = task.episode(s, &mut |o: &[f32]| p.act(&feed.obs(o)), Watch::Never)?;
        successes += usize::from(out.episode.success);
        println!(
            "episode {i}: success {} after {} steps",
            out.episode.success,
            out.episode.action_modes.len()
        );
    }
    println!("policy alone: {successes}/{episodes} succeeded");
    task.server.close()
}
