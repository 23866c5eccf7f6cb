//! Training configuration: network sizes, schedules, presets and their TOML form.
//!
//! One source of defaults: the presets below. A TOML file names a preset (`preset = "paper"`,
//! default `controller`) and overrides any field of it; unknown keys are an error so that a typo
//! does not silently train the default.

use anyhow::{Context, Result, bail};
use foresight_export::ModelDims;
use serde::{Deserialize, Serialize};

/// Widths and depths of the four networks (and of the training-only posterior).
///
/// The observation and action widths are not here: they come from the data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkSizes {
    /// Latent width E.
    pub latent_dim: usize,
    /// Hidden widths of the encoder MLP (each followed by ReLU); the last layer maps to E.
    pub encoder_hidden: Vec<usize>,
    /// Latent history H of the dynamics condition.
    pub history: usize,
    /// z width.
    pub z_dim: usize,
    /// Modes M of the GMM prior.
    pub prior_modes: usize,
    /// Hidden widths of the prior MLP (each followed by ReLU) before the prior head.
    pub prior_hidden: Vec<usize>,
    /// Decoder residual MLP width and block count B.
    pub decoder_hidden: usize,
    pub decoder_blocks: usize,
    /// Posterior q(z | e_next, c) residual MLP width and block count (training only).
    pub posterior_hidden: usize,
    pub posterior_blocks: usize,
    /// Policy LSTM width Hp and depth.
    pub policy_hidden: usize,
    pub policy_layers: usize,
    /// Policy GMM modes Mp.
    pub policy_modes: usize,
    /// Classifier bi-LSTM width Hc (per direction) and depth.
    pub classifier_hidden: usize,
    pub classifier_layers: usize,
    /// Hidden widths of the classifier head MLP; the last layer maps to 3 classes.
    pub classifier_head_hidden: Vec<usize>,
    /// Classifier window W.
    pub classifier_window: usize,
}

impl NetworkSizes {
    /// The sizes of a [`ModelDims`] (its observation and action widths are ignored). The posterior
    /// mirrors the decoder.
    pub fn from_dims(d: &ModelDims) -> Self {
        Self {
            latent_dim: d.latent_dim,
            encoder_hidden: vec![d.encoder_hidden; d.encoder_layers.saturating_sub(1)],
            history: d.history,
            z_dim: d.z_dim,
            prior_modes: d.prior_modes,
            prior_hidden: vec![d.prior_hidden],
            decoder_hidden: d.decoder_hidden,
            decoder_blocks: d.decoder_blocks,
            posterior_hidden: d.decoder_hidden,
            posterior_blocks: d.decoder_blocks,
            policy_hidden: d.policy_hidden,
            policy_layers: d.policy_layers,
            policy_modes: d.policy_modes,
            classifier_hidden: d.classifier_hidden,
            classifier_layers: d.classifier_layers,
            classifier_head_hidden: vec![d.classifier_head_hidden],
            classifier_window: d.classifier_window,
        }
    }

    fn validate(&self) -> Result<()> {
        let positive = [
            ("latent_dim", self.latent_dim),
            ("history", self.history),
            ("z_dim", self.z_dim),
            ("prior_modes", self.prior_modes),
            ("decoder_hidden", self.decoder_hidden),
            ("posterior_hidden", self.posterior_hidden),
            ("policy_hidden", self.policy_hidden),
            ("policy_layers", self.policy_layers),
            ("policy_modes", self.policy_modes),
            ("classifier_hidden", self.classifier_hidden),
            ("classifier_layers", self.classifier_layers),
            ("classifier_window", self.classifier_window),
        ];
        for (name, v) in positive {
            if v == 0 {
                bail!("sizes.{name} must be > 0");
            }
        }
        if [&self.encoder_hidden, &self.prior_hidden, &self.classifier_head_hidden]
            .iter()
            .any(|v| v.contains(&0))
        {
            bail!("hidden widths must be > 0");
        }
        if self.prior_hidden.is_empty() {
            bail!("sizes.prior_hidden needs at least one layer (the format's prior MLP is not empty)");
        }
        Ok(())
    }
}

/// Schedule of the joint encoder + dynamics + policy stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldModelSchedule {
    pub epochs: usize,
    /// Windows per batch.
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Steps per training window (SPEC: 20). The first `history` latents are the dynamics'
    /// initial condition; each later step is predicted autoregressively.
    pub window: usize,
    /// The policy sees the window in chunks of this many steps, each from a zero LSTM state, as in
    /// imagination (must divide `window`).
    pub policy_chunk: usize,
    /// Predictions whose history is refilled with the real latent instead of the prediction
    /// (0 = fully autoregressive after the real initial history).
    pub teacher_forcing_steps: usize,
    /// Weight of the sample-based KL term (SPEC: 1e-5).
    pub kl_weight: f64,
    /// Weight of the latent moment anchor (see `world_model.rs`: keeps every latent dimension at
    /// zero mean and unit standard deviation over a batch, against latent collapse).
    pub latent_anchor_weight: f64,
    /// Per-parameter gradient-norm clip (None: no clipping).
    pub grad_clip_norm: Option<f32>,
    /// Cap on batches per epoch (None: every training window once per epoch).
    pub max_batches_per_epoch: Option<usize>,
    /// Validation windows evaluated per epoch (at most; evenly spaced over the validation set).
    pub max_val_windows: usize,
    /// Which epoch the stage keeps (see [`WorldSelect`]).
    #[serde(default)]
    pub select: WorldSelect,
    /// Stop after this many epochs without a better selection score (None: run every epoch).
    #[serde(default)]
    pub patience: Option<usize>,
    /// Adam's L2 weight decay (0: none).
    #[serde(default)]
    pub weight_decay: f64,
    /// Standard deviation of Gaussian noise added to the normalised observations of training
    /// batches (0: none): a regulariser that also makes the dynamics see slightly perturbed
    /// latents, as they do in imagination.
    #[serde(default)]
    pub obs_noise_std: f64,
    /// Weight of the policy NLL in the total loss (the dynamics MSE has weight 1): the NLL of a
    /// 7-D GMM is a few units and falls for many epochs, while the MSE is a few hundredths, so at
    /// weight 1 the policy drives the shared encoder and the dynamics are an afterthought.
    #[serde(default = "one")]
    pub policy_weight: f64,
    /// Weight of the imagination loss (our addition; 0: off): the MSE of a second rollout of
    /// every training window whose z come from the prior, as in the monitor, so that the prior
    /// and the decoder learn to imagine, not only to decode a posterior that has seen the target.
    #[serde(default)]
    pub imagination_weight: f64,
}

fn one() -> f64 {
    1.0
}

/// Which world-model epoch to keep.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorldSelect {
    /// The last epoch run (the presets' choice: on the Nut Assembly development data the
    /// validation imagination error rose from the first epoch on, so `PriorRolloutMse` kept
    /// epoch 1, and the held-out IOU was no better than with the last epoch).
    #[default]
    Last,
    /// The lowest validation `prior_rollout_mse`: the imagination error of rollouts whose z come
    /// from the prior, as in the monitor.
    PriorRolloutMse,
    /// The lowest validation total loss.
    Total,
}

/// Which classifier epoch to keep.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClassifierSelect {
    /// The last epoch run (the presets' choice, with which the README's figures were measured).
    #[default]
    Last,
    /// The highest validation balanced accuracy (mean per-class recall).
    BalancedAccuracy,
    /// The highest validation recall of class 1 (pre-intervention).
    PreInterventionRecall,
    /// The highest validation IOU of the class-1 predictions with the class-1 windows.
    PreInterventionIou,
}

/// Schedule of the classifier stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassifierSchedule {
    pub epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Windows drawn (with replacement, class-balanced) per epoch; None: as many as there are
    /// training windows.
    pub samples_per_epoch: Option<usize>,
    pub grad_clip_norm: Option<f32>,
    pub max_val_windows: usize,
    /// Which epoch the stage keeps (see [`ClassifierSelect`]).
    #[serde(default)]
    pub select: ClassifierSelect,
    /// Stop after this many epochs without a better selection score (None: run every epoch).
    #[serde(default)]
    pub patience: Option<usize>,
    /// Adam's L2 weight decay (0: none).
    #[serde(default)]
    pub weight_decay: f64,
    /// Standard deviation of Gaussian noise added to the training windows' latents (0: none).
    /// In the monitor the classifier reads imagined latents, which stray from real ones: noise
    /// keeps it from keying on details of the real latents that imagination does not reproduce.
    #[serde(default)]
    pub latent_noise_std: f64,
    /// Steps between a window's end and the step whose class labels it (0: the window's own
    /// last step). In the monitor the window ends at imagined step `classifier_lookahead`
    /// (SPEC.md step 4), so with a shift of that many steps the classifier answers "is the
    /// present a pre-intervention state, judging by where it is heading?" instead of "will the
    /// state `C` steps ahead be one?". The second misses the last `C` steps before an
    /// intervention: their state `C` steps ahead is already under human control (class 2).
    #[serde(default)]
    pub label_shift: usize,
    /// Fraction of each batch drawn from imagined windows (0: real windows only). An imagined
    /// window is what the monitor classifies at that step: the last `W - C` real pairs, then `C`
    /// pairs imagined by the trained world model and policy from the step's history, with the
    /// class of the step `label_shift - C` after the step (the step itself when the shift equals
    /// the look-ahead). With the fraction above 0 the validation windows are imagined too, so the
    /// selection judges the classifier on what it will see.
    #[serde(default)]
    pub imagined_fraction: f64,
    /// Imagined futures drawn per step for those windows (each one a training window).
    #[serde(default = "default_imagined_futures")]
    pub imagined_futures: usize,
}

fn default_imagined_futures() -> usize {
    2
}

/// Per-step weights of the policy's behaviour-cloning loss by who acted and how the step is
/// labelled, in the spirit of Sirius (Liu et al., "Robot Learning on the Job", RSS 2023): human
/// intervention steps are weighted up (the human's correction is the most valuable data),
/// the robot's pre-intervention steps down (the behaviour the human judged bad), demonstrations
/// and the robot's other steps stay at 1. These are our values; Sirius sets its weights from
/// sample ratios. The dynamics and the encoder train on every step unweighted: the monitor must
/// imagine the robot's bad behaviour too.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleWeights {
    pub demo: f64,
    pub robot: f64,
    pub intervention: f64,
    pub pre_intervention: f64,
}

impl Default for SampleWeights {
    fn default() -> Self {
        Self { demo: 1.0, robot: 1.0, intervention: 2.0, pre_intervention: 0.1 }
    }
}

impl SampleWeights {
    /// The weight of one step.
    pub fn of(&self, mode: i8, class: crate::data::StepClass) -> f64 {
        use crate::data::{StepClass, action_mode};
        match (mode, class) {
            (_, StepClass::Intervention) => self.intervention,
            (_, StepClass::PreIntervention) => self.pre_intervention,
            (action_mode::DEMO, _) => self.demo,
            _ => self.robot,
        }
    }
}

/// Everything `train` needs besides the data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The preset this configuration started from (informational).
    pub preset: String,
    /// Seed of every random choice: weight initialisation, split, batches, noise.
    pub seed: u64,
    /// Fraction of episodes held out for validation (split by episode, stratified by whether an
    /// episode contains interventions).
    pub val_fraction: f64,
    pub sizes: NetworkSizes,
    pub world_model: WorldModelSchedule,
    pub classifier: ClassifierSchedule,
    /// The optional policy stage on the frozen latent space (`super::policy_stage`; off when
    /// its `epochs` is 0).
    #[serde(default)]
    pub policy: super::policy_stage::PolicySchedule,
    /// Weights of the policy loss per step (Sirius-style; see [`SampleWeights`]).
    #[serde(default)]
    pub sample_weights: SampleWeights,
}

/// The preset names [`TrainConfig::preset`] accepts.
pub const PRESETS: [&str; 4] = ["controller", "quick", "paper", "tiny"];

impl TrainConfig {
    /// The default: `ModelDims::CONTROLLER` sizes. Epoch counts are chosen so that the full
    /// `foresight demo` training fits its time budget on 2 cores: measured in release on the
    /// realistic synthetic set (50 x 300 steps, 32-D obs, 7-D actions; `tests/train_timing.rs`)
    /// on a loaded 2-core machine, a world-model batch of 64 windows took 0.73 s and a classifier
    /// batch of 128 windows 0.19 s (validation included), so this schedule (500 + 384 batches)
    /// is about 7.5 min, leaving 40 % of the 15 min for the rest of the demo.
    pub fn controller() -> Self {
        Self {
            preset: "controller".into(),
            seed: 0x5EED,
            val_fraction: 0.15,
            sizes: NetworkSizes::from_dims(&ModelDims::CONTROLLER),
            world_model: WorldModelSchedule {
                epochs: 5,
                batch_size: 64,
                learning_rate: 1e-3,
                window: 20,
                policy_chunk: 10,
                teacher_forcing_steps: 0,
                kl_weight: 1e-5,
                latent_anchor_weight: 1.0,
                grad_clip_norm: Some(10.0),
                max_batches_per_epoch: Some(100),
                max_val_windows: 512,
                select: WorldSelect::Last,
                patience: None,
                weight_decay: 0.0,
                obs_noise_std: 0.0,
                policy_weight: 1.0,
                imagination_weight: 0.0,
            },
            classifier: ClassifierSchedule {
                epochs: 6,
                batch_size: 128,
                learning_rate: 1e-3,
                samples_per_epoch: Some(8192),
                grad_clip_norm: Some(10.0),
                max_val_windows: 2048,
                select: ClassifierSelect::Last,
                patience: None,
                weight_decay: 0.0,
                latent_noise_std: 0.0,
                label_shift: 0,
                imagined_fraction: 0.0,
                imagined_futures: default_imagined_futures(),
            },
            policy: super::policy_stage::PolicySchedule::default(),
            sample_weights: SampleWeights::default(),
        }
    }

    /// The reference implementation's sizes where they apply to low-dim observations (SPEC.md):
    /// policy LSTM 2 x 1000 with 5 modes, prior 10 modes with z 16, decoder (and posterior) hidden
    /// 1024 with B = 4, classifier bi-LSTM 2 x 512 with head 512-256-3. The encoder and latent
    /// width are ours (the reference's 137-D latent comes from its image encoders); the prior MLP
    /// uses robomimic's VAE prior layers (300, 400). Far too slow for the demo budget on a CPU.
    pub fn paper() -> Self {
        let mut c = Self::controller();
        c.preset = "paper".into();
        c.sizes = NetworkSizes {
            latent_dim: 128,
            encoder_hidden: vec![512, 512],
            history: 10,
            z_dim: 16,
            prior_modes: 10,
            prior_hidden: vec![300, 400],
            decoder_hidden: 1024,
            decoder_blocks: 4,
            posterior_hidden: 1024,
            posterior_blocks: 4,
            policy_hidden: 1000,
            policy_layers: 2,
            policy_modes: 5,
            classifier_hidden: 512,
            classifier_layers: 2,
            classifier_head_hidden: vec![512, 256],
            classifier_window: 10,
        };
        c.world_model.epochs = 50;
        c.world_model.batch_size = 16;
        c.world_model.learning_rate = 1e-4;
        c.world_model.max_batches_per_epoch = None;
        c.classifier.epochs = 20;
        c.classifier.learning_rate = 1e-4;
        c.classifier.samples_per_epoch = None;
        c
    }

    /// Controller sizes on a short schedule for `foresight demo --quick`: the TOML file
    /// `host-tools/presets/quick.toml`, compiled in.
    pub fn quick() -> Self {
        let mut c = Self::from_toml_str(include_str!("../../presets/quick.toml"))
            .expect("presets/quick.toml is valid");
        c.preset = "quick".into();
        c
    }

    /// `ModelDims::TINY` sizes and a few short epochs: for tests (seconds, also in debug builds).
    pub fn tiny() -> Self {
        let mut c = Self::controller();
        c.preset = "tiny".into();
        c.sizes = NetworkSizes::from_dims(&ModelDims::TINY);
        c.world_model.epochs = 2;
        c.world_model.batch_size = 16;
        c.world_model.max_batches_per_epoch = Some(8);
        c.world_model.max_val_windows = 64;
        c.classifier.epochs = 2;
        c.classifier.batch_size = 32;
        c.classifier.samples_per_epoch = Some(256);
        c.classifier.max_val_windows = 128;
        c
    }

    /// A preset by name (one of [`PRESETS`]).
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "controller" => Ok(Self::controller()),
            "quick" => Ok(Self::quick()),
            "paper" => Ok(Self::paper()),
            "tiny" => Ok(Self::tiny()),
            other => bail!("unknown training preset {other:?} (expected one of {PRESETS:?})"),
        }
    }

    /// Parses a TOML configuration: `preset = "..."` (default `controller`) and overrides of any
    /// field, e.g. `[world_model] epochs = 3` or `[sizes] latent_dim = 32`.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let overrides: toml::Table = toml::from_str(text).context("training config is not valid TOML")?;
        let preset = match overrides.get("preset") {
            None => "controller",
            Some(toml::Value::String(s)) => s.as_str(),
            Some(_) => bail!("training config: `preset` must be a string"),
        };
        let base = Self::preset(preset)?;
        let mut merged = toml::Table::try_from(&base).context("serialising the preset")?;
        merge(&mut merged, overrides);
        let config: Self = toml::Value::Table(merged).try_into().context("training config")?;
        config.validate()?;
        Ok(config)
    }

    /// Reads [`from_toml_str`](Self::from_toml_str) from a file.
    pub fn from_toml_file(path: &std::path::Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        Self::from_toml_str(&text).with_context(|| format!("in {}", path.display()))
    }

    /// The full configuration as TOML (what a checkpoint records).
    pub fn to_toml_string(&self) -> Result<String> {
        toml::to_string(self).context("serialising the training config")
    }

    /// Checks the relations between fields that serde cannot.
    pub fn validate(&self) -> Result<()> {
        self.sizes.validate()?;
        let w = &self.world_model;
        if w.window <= self.sizes.history {
            bail!("world_model.window ({}) must exceed sizes.history ({})", w.window, self.sizes.history);
        }
        if w.policy_chunk == 0 || !w.window.is_multiple_of(w.policy_chunk) {
            bail!(
                "world_model.policy_chunk ({}) must divide world_model.window ({})",
                w.policy_chunk,
                w.window
            );
        }
        if w.batch_size == 0 || self.classifier.batch_size == 0 {
            bail!("batch sizes must be > 0");
        }
        if !(w.learning_rate > 0.0 && self.classifier.learning_rate > 0.0) {
            bail!("learning rates must be > 0");
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            bail!("val_fraction must be in [0, 1)");
        }
        let c = &self.classifier;
        let nonneg = [
            w.kl_weight,
            w.latent_anchor_weight,
            w.policy_weight,
            w.weight_decay,
            w.obs_noise_std,
            w.imagination_weight,
        ];
        if !nonneg.iter().chain(&[c.weight_decay, c.latent_noise_std]).all(|v| v.is_finite() && *v >= 0.0) {
            bail!("loss weights, weight decays and noise levels must be finite and >= 0");
        }
        if !(0.0..=1.0).contains(&c.imagined_fraction) {
            bail!("classifier.imagined_fraction must be in [0, 1]");
        }
        if c.imagined_fraction > 0.0 && c.imagined_futures == 0 {
            bail!("classifier.imagined_futures must be at least 1 when imagined_fraction > 0");
        }
        if w.patience == Some(0) || c.patience == Some(0) {
            bail!("patience must be at least 1 epoch (or absent)");
        }
        if !(w.kl_weight >= 0.0 && w.latent_anchor_weight >= 0.0) {
            bail!("loss weights must be >= 0");
        }
        let sw = &self.sample_weights;
        if ![sw.demo, sw.robot, sw.intervention, sw.pre_intervention]
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
        {
            bail!("sample_weights must be finite and >= 0");
        }
        Ok(())
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self::controller()
    }
}

/// Recursively overlays `over` onto `base` (tables merge, everything else replaces).
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_round_trip_through_toml() {
        for name in PRESETS {
            let c = TrainConfig::preset(name).unwrap();
            c.validate().unwrap();
            let back = TrainConfig::from_toml_str(&c.to_toml_string().unwrap()).unwrap();
            assert_eq!(back, c, "{name}");
        }
    }

    #[test]
    fn the_example_file_parses() {
        let c = TrainConfig::from_toml_str(include_str!("../../presets/example.toml")).unwrap();
        assert_eq!((c.seed, c.sizes.latent_dim, c.world_model.epochs), (7, 48, 10));
    }

    #[test]
    fn toml_overrides_one_field_of_the_named_preset() {
        let c = TrainConfig::from_toml_str("preset = \"paper\"\n[world_model]\nepochs = 3\n").unwrap();
        assert_eq!(c.world_model.epochs, 3);
        assert_eq!(c.sizes, TrainConfig::paper().sizes);
        let c = TrainConfig::from_toml_str("[sizes]\nlatent_dim = 32\n").unwrap();
        assert_eq!(c.sizes.latent_dim, 32);
        assert_eq!(c.preset, "controller");
    }

    #[test]
    fn toml_typos_and_bad_relations_are_errors() {
        assert!(TrainConfig::from_toml_str("[world_model]\nepochs_ = 3\n").is_err());
        assert!(TrainConfig::from_toml_str("preset = \"huge\"\n").is_err());
        assert!(TrainConfig::from_toml_str("[world_model]\npolicy_chunk = 7\n").is_err());
    }

    #[test]
    fn sample_weights_follow_who_acted_and_the_labels() {
        use crate::data::{StepClass, action_mode};
        let w = SampleWeights::default();
        assert_eq!(w.of(action_mode::DEMO, StepClass::Normal), 1.0);
        assert_eq!(w.of(action_mode::ROBOT, StepClass::Normal), 1.0);
        assert_eq!(w.of(action_mode::HUMAN, StepClass::Intervention), 2.0);
        assert_eq!(w.of(action_mode::ROBOT, StepClass::PreIntervention), 0.1);
        // Older configuration files without the table get the defaults; bad values are refused.
        let c = TrainConfig::from_toml_str(
            "[sample_weights]\ndemo = 1.0\nrobot = 0.5\nintervention = 3.0\npre_intervention = 0.0\n",
        )
        .unwrap();
        assert_eq!(c.sample_weights.robot, 0.5);
        assert!(
            TrainConfig::from_toml_str(
                "[sample_weights]\ndemo = -1.0\nrobot = 1.0\nintervention = 1.0\npre_intervention = 0.0\n"
            )
            .is_err()
        );
    }

    #[test]
    fn controller_sizes_are_the_core_benchmark_sizes() {
        let s = TrainConfig::controller().sizes;
        let d = ModelDims::CONTROLLER;
        assert_eq!((s.latent_dim, s.z_dim, s.prior_modes), (d.latent_dim, d.z_dim, d.prior_modes));
        assert_eq!(s.encoder_hidden, vec![d.encoder_hidden]);
        assert_eq!((s.policy_hidden, s.classifier_hidden), (d.policy_hidden, d.classifier_hidden));
    }
}
