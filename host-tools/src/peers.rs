//! `foresight bench-peers`: one monitor tick of the same trained model, in the same run, in the
//! int8 core (every kernel path this CPU runs, each its own build of the tick probe, as the
//! `summary` bench does), in burn f32 (the trainer's own modules, batched over the futures) and
//! in ONNX Runtime f32 and int8 (dynamic per-channel quantization, one thread) through
//! `scripts/peers_onnx.py`, which writes the float model as ONNX with the `onnx` package. Prints
//! ms per tick (thread CPU time, median) and each one's ratio to the core's best path.
//!
//! Every peer runs the tick as a user would write it: the futures batched per layer, mode picks
//! and `z` sampling on the host between the network calls, the top-k of the kNN and the
//! classifier over the window of real and imagined pairs. Their numerics are f32 (no claim of
//! equal verdicts; the int8 core's paths are checked bit-identical to each other).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use burn::tensor::activation::{sigmoid, tanh};
use burn::tensor::{Device, Tensor, TensorData};
use clap::Args;
use foresight_benches::clock::cpu_time_of;
use foresight_benches::{paths, probe};
use foresight_core::bundle::Bundle;
use foresight_core::kernels::{GROUP_BYTES, K_GROUP, PANEL_ROWS};
use foresight_export::AlignedBytes;
use foresight_export::float_model::FloatModel;
use rand::{Rng, SeedableRng};

use crate::train::float_forward;
use crate::train::nets::{ClassifierNet, ResidualMlpWeights, WorldModel};

#[derive(Debug, Args)]
pub struct BenchPeersArgs {
    /// The trained float model (`model.json`).
    #[arg(long)]
    pub model: PathBuf,
    /// Its int8 bundle (`monitor.fsb`).
    #[arg(long)]
    pub bundle: PathBuf,
    /// Timed ticks per peer (median reported).
    #[arg(long, default_value_t = 10)]
    pub ticks: usize,
    /// Python with numpy, onnx and onnxruntime (default: $FORESIGHT_PYTHON, else python3).
    #[arg(long)]
    pub python: Option<String>,
    /// Also time the scalar build of the core (about a second per tick at the controller scale).
    #[arg(long)]
    pub scalar: bool,
    /// Where the per-path probe builds go (default: $CARGO_TARGET_DIR or target, then
    /// foresight-bench).
    #[arg(long)]
    pub work: Option<PathBuf>,
}

/// One row of the table.
struct Row {
    name: String,
    /// Median and fastest ms per tick, or why there is none.
    ms: Result<(f64, f64), String>,
    note: String,
}

pub fn bench_peers(a: BenchPeersArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.model).with_context(|| format!("reading {}", a.model.display()))?;
    let model: FloatModel = serde_json::from_str(&text).context("not a float model")?;
    model.check()?;
    let raw = std::fs::read(&a.bundle).with_context(|| format!("reading {}", a.bundle.display()))?;
    let aligned = AlignedBytes::new(&raw);
    let bundle = Bundle::load(aligned.as_slice()).map_err(|e| anyhow::anyhow!("{:?}", e))?;
    let sh = *bundle.shape();
    if sh.latent != model.latent_dim || sh.action != model.action_dim || sh.history != model.dynamics.history
    {
        bail!("the bundle and the model do not have the same shapes (export this model to this bundle)");
    }
    let work = a.work.clone().unwrap_or_else(|| {
        std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| PathBuf::from("target"), PathBuf::from)
    });
    let work = work.join("foresight-bench");
    std::fs::create_dir_all(&work)?;
    let ticks = a.ticks.max(3);
    let mut rows = Vec::new();

    for path in paths::ALL {
        if path.name == "scalar" && !a.scalar {
            continue;
        }
        let name = format!("foresight int8 {}", path.name);
        if !path.runs_here() {
            rows.push(Row { name, ms: Err("CPU (or OS) lacks it".into()), note: String::new() });
            continue;
        }
        eprintln!("[bench-peers] {}: building the tick probe ...", path.name);
        let args = ["time-bundle".to_string(), a.bundle.display().to_string(), ticks.to_string()];
        let r = probe::build(path, &work).and_then(|exe| probe::run(&exe, path, &args));
        let ms = r.as_ref().map_err(Clone::clone).and_then(|r| {
            Ok((r.num("median_ns").ok_or("no median")? / 1e6, r.num("min_ns").ok_or("no min")? / 1e6))
        });
        let note = r.ok().and_then(|r| r.get("digest").map(|d| format!("verdicts {d}"))).unwrap_or_default();
        rows.push(Row { name, ms, note });
    }

    eprintln!("[bench-peers] burn f32 ...");
    let inputs = PeerInputs::new(&model, &bundle);
    let burn = time_burn(&model, &inputs, ticks);
    rows.push(Row {
        name: "burn 0.22 f32 (flex)".into(),
        ms: Ok(burn),
        note: "batched over the futures".into(),
    });

    eprintln!("[bench-peers] ONNX Runtime ...");
    rows.extend(time_onnx(&a, &inputs, ticks, &work));

    print_table(&bundle, &rows);
    Ok(())
}

/// The tick's shapes and the real context every float peer starts from.
struct PeerInputs {
    futures: usize,
    horizon: usize,
    lookahead: usize,
    knn_k: usize,
    /// `H` real latents, oldest first (`H x E`).
    window: Vec<f32>,
    /// The current action `a_t`.
    action: Vec<f32>,
    /// The last `W - C` real pairs `[e, a]`.
    real_pairs: Vec<f32>,
    /// The bundle's bank as f32 (`count x E`, the stored int8 vectors: same directions).
    bank: Vec<f32>,
}

impl PeerInputs {
    fn new(model: &FloatModel, bundle: &Bundle<'_>) -> Self {
        let sh = bundle.shape();
        let a = sh.action;
        let steps = sh.history.max(sh.window - sh.lookahead);
        let (mut obs, mut act) = (vec![0.0f32; sh.obs], vec![0.0f32; a]);
        let mut hist = Vec::new();
        for t in 0..steps {
            probe::trusted_input(bundle, t, &mut obs, &mut act);
            hist.push((float_forward::encode(model, &obs), act.clone()));
        }
        let window = hist[steps - sh.history..].iter().flat_map(|(l, _)| l.clone()).collect();
        let real = sh.window - sh.lookahead;
        let real_pairs =
            hist[steps - real..].iter().flat_map(|(l, a)| l.iter().chain(a.iter()).copied()).collect();
        let b = &bundle.model().bank;
        let (count, dim) = (b.count.to_native() as usize, b.dim.to_native() as usize);
        let panel_len = dim.div_ceil(K_GROUP) * GROUP_BYTES;
        let mut bank = vec![0.0f32; count * dim];
        for (o, row) in bank.chunks_exact_mut(dim).enumerate() {
            for (i, v) in row.iter_mut().enumerate() {
                let at = (o / PANEL_ROWS) * panel_len
                    + (i / K_GROUP) * GROUP_BYTES
                    + (o % PANEL_ROWS) * K_GROUP
                    + i % K_GROUP;
                *v = f32::from(b.vectors[at]);
            }
        }
        Self {
            futures: sh.futures,
            horizon: sh.horizon,
            lookahead: sh.lookahead,
            knn_k: sh.knn_k,
            window,
            action: hist[steps - 1].1.clone(),
            real_pairs,
            bank,
        }
    }

    fn to_json(&self, model: &FloatModel) -> serde_json::Value {
        serde_json::json!({
            "dims": {
                "futures": self.futures, "horizon": self.horizon, "lookahead": self.lookahead,
                "knn_k": self.knn_k, "latent": model.latent_dim, "action": model.action_dim,
            },
            "window": self.window, "action": self.action, "real_pairs": self.real_pairs, "bank": self.bank,
        })
    }
}

/// A mode index drawn with probabilities `softmax(logits)` (u in [0, 1)).
fn pick(logits: &[f32], u: f32) -> usize {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let w: Vec<f32> = logits.iter().map(|l| (l - max).exp()).collect();
    let mut t = u * w.iter().sum::<f32>();
    for (i, wi) in w.iter().enumerate() {
        if t < *wi {
            return i;
        }
        t -= wi;
    }
    w.len() - 1
}

fn host(t: Tensor<2>) -> Vec<f32> {
    t.to_data().try_to_vec::<f32>().expect("f32 tensor")
}

/// Median and fastest ms (thread CPU time) of `ticks` burn ticks after two warm-up ticks.
fn time_burn(model: &FloatModel, inp: &PeerInputs, ticks: usize) -> (f64, f64) {
    let device = Device::flex();
    // The posterior is training-only; the decoder's weights stand in for its shape.
    let d = &model.dynamics;
    let posterior = ResidualMlpWeights {
        input: d.decoder_in.clone(),
        blocks: d.decoder_blocks.clone(),
        output: d.decoder_out.clone(),
    };
    let wm = WorldModel::from_float(&device, model, &posterior);
    let cls = ClassifierNet::from_float(&device, &model.classifier);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut times = Vec::new();
    for i in 0..ticks + 2 {
        let ns = cpu_time_of(|| {
            std::hint::black_box(burn_tick(&wm, &cls, model, inp, &device, &mut rng));
        })
        .as_secs_f64()
            * 1e3;
        if i >= 2 {
            times.push(ns);
        }
    }
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], times[0])
}

/// One tick in burn: returns (mean OOD distance, failure fraction).
fn burn_tick(
    wm: &WorldModel,
    cls: &ClassifierNet,
    m: &FloatModel,
    inp: &PeerInputs,
    device: &Device,
    rng: &mut impl Rng,
) -> (f32, f32) {
    let (n, e, a) = (inp.futures, m.latent_dim, m.action_dim);
    let d = &m.dynamics;
    let (h, zd, modes) = (d.history, d.z_dim, d.prior_modes);
    let pm = m.policy.modes;
    let t2 = |v: Vec<f32>, c: usize| Tensor::<2>::from_data(TensorData::new(v, [n, c]), device);
    let repeat = |v: &[f32]| v.iter().copied().cycle().take(n * v.len()).collect::<Vec<f32>>();
    let mut window = t2(repeat(&inp.window), h * e);
    let mut a_cond = t2(repeat(&inp.action), a);
    let mut state: Vec<(Tensor<2>, Tensor<2>)> = m
        .policy
        .lstm
        .iter()
        .map(|l| (Tensor::zeros([n, l.hidden], device), Tensor::zeros([n, l.hidden], device)))
        .collect();
    let mut pairs = Vec::new();
    let mut last = None;
    for _ in 0..inp.horizon {
        let cond = Tensor::cat(vec![window.clone(), wm.action_embed.forward(a_cond.clone())], 1);
        let prior = host(wm.prior_raw(cond.clone()));
        let width = modes + 2 * modes * zd;
        let mut z = vec![0.0f32; n * zd];
        for (row, zr) in prior.chunks_exact(width).zip(z.chunks_exact_mut(zd)) {
            let k = pick(&row[..modes], rng.random());
            for (j, v) in zr.iter_mut().enumerate() {
                let std = (1.0 + row[modes + modes * zd + k * zd + j].exp()).ln() + 1e-4;
                // A standard normal draw (Box-Muller).
                let (u1, u2) = (1.0 - rng.random::<f32>(), rng.random::<f32>());
                let eps = (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos();
                *v = row[modes + k * zd + j] + std * eps;
            }
        }
        let next = wm.decode(cond, t2(z, zd));
        let mut x = next.clone();
        for (cell, (hh, cc)) in wm.policy_lstm.iter().zip(state.iter_mut()) {
            let hs = cell.hidden_size();
            let gates = cell.input.forward(x) + cell.hidden.forward(hh.clone());
            let i = sigmoid(gates.clone().narrow(1, 0, hs));
            let f = sigmoid(gates.clone().narrow(1, hs, hs));
            let g = tanh(gates.clone().narrow(1, 2 * hs, hs));
            let o = sigmoid(gates.narrow(1, 3 * hs, hs));
            *cc = f * cc.clone() + i * g;
            *hh = o * tanh(cc.clone());
            x = hh.clone();
        }
        let pol = host(wm.policy_head.forward(x));
        let pw = pm * (2 * a + 1);
        let mut act = vec![0.0f32; n * a];
        for (row, ar) in pol.chunks_exact(pw).zip(act.chunks_exact_mut(a)) {
            let k = pick(&row[2 * pm * a..], rng.random());
            ar.iter_mut().zip(&row[k * a..(k + 1) * a]).for_each(|(d, s)| *d = s.tanh());
        }
        a_cond = t2(act, a);
        window = Tensor::cat(vec![window.narrow(1, e, (h - 1) * e), next.clone()], 1);
        pairs.push(Tensor::cat(vec![next.clone(), a_cond.clone()], 1));
        last = Some(next);
    }
    // kNN: cosine to the normalised bank, top k on the host.
    let q = last.expect("horizon >= 1");
    let qn = q.clone() / (q.clone() * q).sum_dim(1).sqrt().clamp_min(1e-12);
    let count = inp.bank.len() / e;
    let norms: Vec<f32> =
        inp.bank.chunks_exact(e).map(|v| v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12)).collect();
    let bank_t: Vec<f32> = (0..e)
        .flat_map(|j| (0..count).map(move |o| (o, j)))
        .map(|(o, j)| inp.bank[o * e + j] / norms[o])
        .collect();
    let bank = Tensor::<2>::from_data(TensorData::new(bank_t, [e, count]), device);
    let cos = host(qn.matmul(bank));
    let k = inp.knn_k.min(count);
    let mut ood = 0.0f32;
    for row in cos.chunks_exact(count) {
        let mut r = row.to_vec();
        r.select_nth_unstable_by(count - k, |x, y| x.total_cmp(y));
        ood += r[count - k..].iter().map(|c| 2.0 - 2.0 * c).sum::<f32>() / k as f32;
    }
    // Classifier over [real pairs | imagined pairs 1..=C].
    let pw = e + a;
    let mut steps: Vec<Tensor<2>> = inp.real_pairs.chunks_exact(pw).map(|p| t2(repeat(p), pw)).collect();
    steps.extend(pairs.into_iter().take(inp.lookahead));
    let logits = host(cls.forward(Tensor::stack(steps, 1)));
    let votes = logits.chunks_exact(3).filter(|l| l[1] > l[0] && l[1] >= l[2]).count();
    (ood / n as f32, votes as f32 / n as f32)
}

/// The ONNX Runtime rows from the script (skipped, with the reason, when Python or a package is
/// missing).
fn time_onnx(a: &BenchPeersArgs, inp: &PeerInputs, ticks: usize, work: &Path) -> Vec<Row> {
    let names = ["onnxruntime f32", "onnxruntime int8 (dynamic, per-channel)"];
    let skip = |why: String| {
        names.iter().map(|n| Row { name: n.to_string(), ms: Err(why.clone()), note: String::new() }).collect()
    };
    let model: FloatModel =
        match std::fs::read_to_string(&a.model).ok().and_then(|t| serde_json::from_str(&t).ok()) {
            Some(m) => m,
            None => return skip("cannot re-read the model".into()),
        };
    let input_file = work.join("peers-inputs.json");
    if let Err(e) = std::fs::write(&input_file, inp.to_json(&model).to_string()) {
        return skip(format!("cannot write {}: {e}", input_file.display()));
    }
    let python = a
        .python
        .clone()
        .or_else(|| std::env::var("FORESIGHT_PYTHON").ok())
        .unwrap_or_else(|| "python3".into());
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts").join("peers_onnx.py");
    let out = Command::new(&python)
        .arg(&script)
        .args(["--model"])
        .arg(&a.model)
        .arg("--inputs")
        .arg(&input_file)
        .args(["--ticks", &ticks.to_string()])
        .env("OMP_NUM_THREADS", "1")
        .output();
    let out = match out {
        Ok(o) => o,
        Err(e) => return skip(format!("skipped: cannot run {python}: {e}")),
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    if out.status.code() == Some(3) {
        return skip(format!("skipped: {} (pip install numpy onnx onnxruntime)", stderr.trim()));
    }
    if !out.status.success() {
        let tail: Vec<&str> = stderr.lines().rev().take(3).collect();
        return skip(format!("script failed: {}", tail.into_iter().rev().collect::<Vec<_>>().join(" | ")));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let field = |line: &str, key: &str| {
        line.split_whitespace().find_map(|f| f.strip_prefix(key)).and_then(|v| v.parse::<f64>().ok())
    };
    let find = |tag: &str| {
        text.lines().find(|l| l.starts_with(&format!("peer {tag} "))).and_then(|l| {
            let version = l.split_whitespace().find_map(|f| f.strip_prefix("onnxruntime=")).unwrap_or("?");
            Some((
                (field(l, "median_ms=")?, field(l, "min_ms=")?),
                format!("onnxruntime {version}, 1 thread"),
            ))
        })
    };
    ["onnxruntime-f32", "onnxruntime-int8"]
        .iter()
        .zip(names)
        .map(|(tag, name)| match find(tag) {
            Some((ms, note)) => Row { name: name.into(), ms: Ok(ms), note },
            None => {
                Row { name: name.into(), ms: Err("no result from the script".into()), note: String::new() }
            }
        })
        .collect()
}

fn print_table(bundle: &Bundle<'_>, rows: &[Row]) {
    let sh = bundle.shape();
    let best = rows
        .iter()
        .filter(|r| r.name.starts_with("foresight"))
        .filter_map(|r| r.ms.as_ref().ok().map(|m| (m.0, r.name.as_str())))
        .min_by(|a, b| a.0.total_cmp(&b.0));
    println!();
    println!(
        "Peers: one monitor tick of the same model (N={} futures, l={} steps, bank {}), one core, thread CPU time; load average {:.1}",
        sh.futures,
        sh.horizon,
        sh.bank,
        foresight_benches::clock::load_average().unwrap_or(f64::NAN)
    );
    println!("{:<42} {:>10} {:>10} {:>12}  {}", "implementation", "ms/tick", "min ms", "x best core", "note");
    for r in rows {
        match &r.ms {
            Ok((med, min)) => {
                let ratio = best.map_or("-".to_string(), |(b, _)| format!("{:.2}x", med / b));
                println!("{:<42} {:>10.3} {:>10.3} {:>12}  {}", r.name, med, min, ratio, r.note);
            }
            Err(e) => println!("{:<42} {:>10} {:>10} {:>12}  {}", r.name, "-", "-", "-", e),
        }
    }
    if let Some((b, name)) = best {
        println!(
            "(x best core: median ms per tick over the median of the fastest core path, {name}: {b:.3} ms)"
        );
        let ort_int8 =
            rows.iter().find(|r| r.name.starts_with("onnxruntime int8")).and_then(|r| r.ms.as_ref().ok());
        let amx = rows.iter().find(|r| r.name == "foresight int8 amx").and_then(|r| r.ms.as_ref().ok());
        if let (Some(o), Some(x)) = (ort_int8, amx) {
            println!(
                "target: amx tick >= 5x faster than ONNX Runtime int8: {:.2}x: {}",
                o.0 / x.0,
                if o.0 / x.0 >= 5.0 { "MET" } else { "NOT MET" }
            );
        }
    }
}
