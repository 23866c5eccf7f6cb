//! Training configuration: network sizes, schedules, presets and their TOML form.
//!
//! One source of defaults: the presets below. A TOML file names a preset (`preset = "paper"`,
//! default `controller`) and overrides any field of it; unknown keys are an error so that a typo
//! does not silently train the default.

mod schedules;
mod sizes;
mod weights;

use anyhow::{Context, Result, bail};
use foresight_export::ModelDims;
use serde::{Deserialize, Serialize};

pub use schedules::{ClassifierSchedule, ClassifierSelect, WorldModelSchedule, WorldSelect};
pub use sizes::NetworkSizes;
pub use weights::SampleWeights;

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
                imagined_futures: schedules::default_imagined_futures(),
                lookahead: schedules::default_lookahead(),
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
        let mut c = Self::from_toml_str(include_str!("../../../presets/quick.toml"))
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
        let horizon = usize::from(foresight_core::config::MonitorConfig::PAPER.horizon);
        let most = horizon.min(self.sizes.classifier_window);
        if c.lookahead == 0 || c.lookahead > most {
            bail!(
                "classifier.lookahead ({}) must be in 1..={most} (the horizon and the classifier window)",
                c.lookahead
            );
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
        let c = TrainConfig::from_toml_str(include_str!("../../../presets/example.toml")).unwrap();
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
        // With an onset of 2 the first two steps of each takeover weigh 0, the third counts.
        use StepClass::{Intervention as I, Normal as N, PreIntervention as P};
        let (r, h) = (action_mode::ROBOT, action_mode::HUMAN);
        let modes = [r, r, h, h, h, r, h, h, h];
        let classes = [N, P, I, I, I, N, I, I, I];
        let onset = SampleWeights { takeover_onset: 2, ..w };
        let at = |w: &SampleWeights| (0..9).map(|t| w.at(&modes, &classes, t)).collect::<Vec<_>>();
        assert_eq!(at(&onset), [1.0, 0.1, 0.0, 0.0, 2.0, 1.0, 0.0, 0.0, 2.0]);
        assert_eq!(at(&w), [1.0, 0.1, 2.0, 2.0, 2.0, 1.0, 2.0, 2.0, 2.0]);
        // A takeover from the episode's first step counts from there.
        assert_eq!(onset.at(&[h, h, h], &[I, I, I], 1), 0.0);
        assert_eq!(onset.at(&[h, h, h], &[I, I, I], 2), 2.0);
        // Older configuration files without the table get the defaults; bad values are refused.
        let c = TrainConfig::from_toml_str(
            "[sample_weights]\ndemo = 1.0\nrobot = 0.5\nintervention = 3.0\npre_intervention = 0.0\n",
        )
        .unwrap();
        assert_eq!(c.sample_weights.robot, 0.5);
        assert_eq!(c.sample_weights.takeover_onset, 0);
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
