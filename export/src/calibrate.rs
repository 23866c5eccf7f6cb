//! Calibration: activation ranges of every quantized tensor, and the trusted input ranges.
//!
//! The float reference monitor runs over the calibration episodes *including the imagined
//! rollouts* (the int8 tick spends most of its time on imagined latents, which drift away from
//! the encoder's outputs), and a [`Recorder`] collects, per quantized tensor group, the exact
//! `max |x|` and a uniform reservoir sample of `|x|` for percentiles.
//!
//! ## Range statistic
//! [`RangeMethod::MinMax`] uses `max |x|`; [`RangeMethod::Percentile`] the `p`-th percentile of
//! `|x|` (values above it saturate). The exporter's default, `Percentile(99.99)`, was chosen by
//! measurement (`calibration_method_by_measurement` in `tests/roundtrip.rs`, release): on the
//! same models and inputs it had the best verdict agreement and alarm IOU and lower score errors
//! than min/max (one outlier of an imagined rollout widens a min/max range for every value), while
//! `Percentile(99.0)` clips too much (agreement drops by 5-10 points). `ExportOptions` can try
//! several methods and keep the best by parity.
//!
//! ## Trusted input ranges
//! Per observation feature and action dimension: the calibration data's `[min, max]` widened on
//! each side by `trust_margin * (max - min)` (default 10 %), and by at least `1e-3 * max(|min|,
//! |max|, 1)` so a constant feature keeps a non-empty range. Always the data's min/max (never a
//! percentile): a percentile would make a fraction of the training data itself "untrusted".

use std::collections::BTreeMap;

use crate::float_model::FloatModel;
use crate::float_monitor::{FloatMonitor, FloatMonitorConfig, Recorder, TrustedRanges};

/// One calibration episode: `[steps x obs_dim]` observations and `[steps x action_dim]` actions.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CalibrationEpisode {
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
}

/// Observations and actions from the training set, episode by episode.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CalibrationData {
    pub episodes: Vec<CalibrationEpisode>,
    /// In-distribution episodes that the demo bank was *not* built from (held-out
    /// demonstrations): the OOD threshold may be calibrated on them
    /// ([`OodThreshold::InDistribution`](crate::OodThreshold::InDistribution)).
    #[serde(default)]
    pub in_distribution: Vec<CalibrationEpisode>,
}

/// How an activation range is taken from its samples.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum RangeMethod {
    /// `max |x|` over everything seen.
    MinMax,
    /// The given percentile (e.g. `99.99`) of `|x|`.
    Percentile(f32),
}

/// Calibration settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CalibrationOptions {
    pub method: RangeMethod,
    /// Trusted ranges: fraction of the data range added on each side.
    pub trust_margin: f32,
    /// Imagined futures per calibration tick (the bundle's N is not needed for ranges).
    pub futures: u16,
    /// At most this many ticks run the imagination (spread evenly over the data); the other ticks
    /// only feed the history.
    pub max_imagined_ticks: usize,
    /// Reservoir size per tensor group for percentiles.
    pub reservoir: usize,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        Self {
            method: RangeMethod::Percentile(99.99),
            trust_margin: 0.1,
            futures: 8,
            max_imagined_ticks: 64,
            reservoir: 1 << 16,
        }
    }
}

/// Statistics of one tensor group.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TensorStats {
    pub count: u64,
    pub abs_max: f32,
    sample: Vec<f32>,
    rng: u64,
}

impl TensorStats {
    /// No values yet, with the reservoir's fixed stream seed.
    pub fn new() -> Self {
        Self { rng: 0x9E37_79B9_7F4A_7C15, ..Default::default() }
    }

    /// Records `|v|` (non-finite values are skipped): every value up to `cap` enters the sample,
    /// later ones replace sampled ones uniformly (a deterministic reservoir).
    pub fn push(&mut self, v: f32, cap: usize) {
        let a = v.abs();
        if !a.is_finite() {
            return;
        }
        self.count += 1;
        self.abs_max = self.abs_max.max(a);
        if self.sample.len() < cap {
            self.sample.push(a);
        } else {
            // Algorithm R with a xorshift64* stream (deterministic).
            self.rng ^= self.rng << 13;
            self.rng ^= self.rng >> 7;
            self.rng ^= self.rng << 17;
            let j = (self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D) % self.count) as usize;
            if j < cap {
                self.sample[j] = a;
            }
        }
    }

    /// The `p`-th percentile of `|x|` (nearest rank on the sample).
    pub fn percentile(&self, p: f32) -> f32 {
        if self.sample.is_empty() {
            return 0.0;
        }
        let mut s = self.sample.clone();
        let rank = ((f64::from(p) / 100.0) * s.len() as f64).ceil() as usize;
        let k = rank.clamp(1, s.len()) - 1;
        s.select_nth_unstable_by(k, f32::total_cmp);
        s[k]
    }

    /// The range under `method`.
    pub fn range(&self, method: RangeMethod) -> f32 {
        match method {
            RangeMethod::MinMax => self.abs_max,
            RangeMethod::Percentile(p) => self.percentile(p),
        }
    }
}

/// Group names of the quantized tensors (the keys of [`Calibration::stats`]).
pub mod group {
    pub const LATENT: &str = "latent";
    pub const PRIOR_LOGITS: &str = "prior.logits";
    pub const POLICY_MEANS: &str = "policy.means";
    pub const POLICY_LOGITS: &str = "policy.logits";
    pub fn encoder_hidden(i: usize) -> String {
        format!("encoder.{i}")
    }
    pub fn prior_hidden(i: usize) -> String {
        format!("prior.{i}")
    }
    /// The decoder's residual stream before block `i` (`i = B`: the input of `decoder_out`).
    pub fn decoder_stream(i: usize) -> String {
        format!("decoder.stream.{i}")
    }
    pub fn decoder_first(i: usize) -> String {
        format!("decoder.blocks.{i}.first")
    }
    pub fn classifier_head(i: usize) -> String {
        format!("classifier.head.{i}")
    }
    pub fn action(d: usize) -> String {
        format!("action.{d}")
    }
}

struct StatsRecorder<'m> {
    model: &'m FloatModel,
    cap: usize,
    stats: BTreeMap<String, TensorStats>,
}

impl StatsRecorder<'_> {
    fn add(&mut self, key: &str, values: &[f32]) {
        let cap = self.cap;
        if !self.stats.contains_key(key) {
            self.stats.insert(key.to_string(), TensorStats::new());
        }
        let Some(s) = self.stats.get_mut(key) else { return };
        for &v in values {
            s.push(v, cap);
        }
    }
}

impl Recorder for StatsRecorder<'_> {
    fn record(&mut self, name: &str, _input: &[f32], out: &[f32]) {
        let m = self.model;
        let n_enc = m.encoder.layers.len();
        let parts: Vec<&str> = name.split('.').collect();
        let idx = |k: usize| parts.get(k).and_then(|p| p.parse::<usize>().ok());
        match parts.as_slice() {
            ["encoder", _] => {
                let i = idx(1).unwrap_or(0);
                if i + 1 == n_enc {
                    self.add(group::LATENT, out);
                } else {
                    self.add(&group::encoder_hidden(i), out);
                }
            }
            ["dynamics", "action_embed"] | ["dynamics", "z"] | ["dynamics", "decoder_out"] => {
                self.add(group::LATENT, out)
            }
            ["dynamics", "prior", _] => self.add(&group::prior_hidden(idx(2).unwrap_or(0)), out),
            ["dynamics", "prior_head"] => {
                let (mo, z) = (m.dynamics.prior_modes, m.dynamics.z_dim);
                self.add(group::PRIOR_LOGITS, &out[..mo]);
                self.add(group::LATENT, &out[mo..mo + mo * z]);
            }
            ["dynamics", "decoder_in"] => self.add(&group::decoder_stream(0), out),
            ["dynamics", "decoder_blocks", _, "first"] => {
                self.add(&group::decoder_first(idx(2).unwrap_or(0)), out)
            }
            ["dynamics", "decoder_blocks", _, "second"] => {
                self.add(&group::decoder_stream(idx(2).unwrap_or(0)), out)
            }
            ["dynamics", "decoder_blocks", _, "norm"] => {
                self.add(&group::decoder_stream(idx(2).unwrap_or(0) + 1), out)
            }
            ["policy", "head"] => {
                let (pm, a) = (m.policy.modes, m.action_dim);
                self.add(group::POLICY_MEANS, &out[..pm * a]);
                self.add(group::POLICY_LOGITS, &out[2 * pm * a..]);
            }
            ["policy", "action"] => {
                for (d, v) in out.iter().enumerate() {
                    self.add(&group::action(d), &[*v]);
                }
            }
            ["classifier", "head", _] => self.add(&group::classifier_head(idx(2).unwrap_or(0)), out),
            _ => {}
        }
    }
}

/// What calibration measured.
#[derive(Clone, Debug)]
pub struct Calibration {
    pub method: RangeMethod,
    /// Data min/max per observation feature and action dimension (before the margin).
    pub obs_min: Vec<f32>,
    pub obs_max: Vec<f32>,
    pub act_min: Vec<f32>,
    pub act_max: Vec<f32>,
    pub trusted: TrustedRanges,
    pub stats: BTreeMap<String, TensorStats>,
    /// Ticks that ran the imagination.
    pub imagined_ticks: usize,
}

/// Why calibration could not run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CalibrationError {
    #[error("calibration data is empty")]
    Empty,
    #[error("episode {episode}: {problem}")]
    BadEpisode { episode: usize, problem: String },
}

impl Calibration {
    /// The range (`> 0`) of a tensor group under the chosen method; `fallback` if never seen.
    pub fn range(&self, key: &str, fallback: f32) -> f32 {
        match self.stats.get(key) {
            Some(s) if s.count > 0 => {
                let r = s.range(self.method);
                if r > 0.0 && r.is_finite() { r } else { s.abs_max.max(fallback * 1e-3).max(1e-6) }
            }
            _ => fallback,
        }
    }

    /// Per-dimension action range: the trusted real range and the imagined actions.
    pub fn action_range(&self, d: usize) -> f32 {
        let real = self.trusted.act_lo[d].abs().max(self.trusted.act_hi[d].abs());
        let imagined = self.stats.get(&group::action(d)).map_or(0.0, |s| s.range(self.method));
        real.max(imagined).max(1e-6)
    }
}

fn widen(lo: f32, hi: f32, margin: f32) -> (f32, f32) {
    let floor = 1e-3 * lo.abs().max(hi.abs()).max(1.0);
    let w = (margin * (hi - lo)).max(floor);
    (lo - w, hi + w)
}

/// Runs the float model over `data` and measures every range the quantizer needs.
pub fn calibrate(
    model: &FloatModel,
    data: &CalibrationData,
    opts: &CalibrationOptions,
) -> Result<Calibration, CalibrationError> {
    let (d, a) = (model.obs_dim(), model.action_dim);
    let mut total = 0usize;
    for (i, ep) in data.episodes.iter().enumerate() {
        if ep.obs.len() % d != 0 || ep.actions.len() % a != 0 || ep.obs.len() / d != ep.actions.len() / a {
            return Err(CalibrationError::BadEpisode {
                episode: i,
                problem: format!(
                    "{} observation and {} action values do not form equal steps",
                    ep.obs.len(),
                    ep.actions.len()
                ),
            });
        }
        if let Some(p) = ep.obs.iter().chain(&ep.actions).position(|v| !v.is_finite()) {
            return Err(CalibrationError::BadEpisode {
                episode: i,
                problem: format!("non-finite value at {p}"),
            });
        }
        total += ep.obs.len() / d;
    }
    if total == 0 {
        return Err(CalibrationError::Empty);
    }
    let mut obs_min = vec![f32::INFINITY; d];
    let mut obs_max = vec![f32::NEG_INFINITY; d];
    let mut act_min = vec![f32::INFINITY; a];
    let mut act_max = vec![f32::NEG_INFINITY; a];
    for ep in &data.episodes {
        for row in ep.obs.chunks_exact(d) {
            for i in 0..d {
                obs_min[i] = obs_min[i].min(row[i]);
                obs_max[i] = obs_max[i].max(row[i]);
            }
        }
        for row in ep.actions.chunks_exact(a) {
            for i in 0..a {
                act_min[i] = act_min[i].min(row[i]);
                act_max[i] = act_max[i].max(row[i]);
            }
        }
    }
    let (mut trusted_o_lo, mut trusted_o_hi) = (Vec::new(), Vec::new());
    for i in 0..d {
        let (l, h) = widen(obs_min[i], obs_max[i], opts.trust_margin);
        trusted_o_lo.push(l);
        trusted_o_hi.push(h);
    }
    let (mut trusted_a_lo, mut trusted_a_hi) = (Vec::new(), Vec::new());
    for i in 0..a {
        let (l, h) = widen(act_min[i], act_max[i], opts.trust_margin);
        trusted_a_lo.push(l);
        trusted_a_hi.push(h);
    }
    let trusted = TrustedRanges {
        obs_lo: trusted_o_lo,
        obs_hi: trusted_o_hi,
        act_lo: trusted_a_lo,
        act_hi: trusted_a_hi,
    };

    let mut monitor_cfg = model.config;
    monitor_cfg.futures = opts.futures.max(1);
    let mut rec = StatsRecorder { model, cap: opts.reservoir.max(1), stats: BTreeMap::new() };
    let stride = total.div_ceil(opts.max_imagined_ticks.max(1)).max(1);
    let mut seen = 0usize;
    let mut imagined_ticks = 0usize;
    for ep in &data.episodes {
        let cfg = FloatMonitorConfig { monitor: monitor_cfg, bank: Vec::new(), trusted: None };
        let mut mon = FloatMonitor::new(model, cfg);
        for (o, act) in ep.obs.chunks_exact(d).zip(ep.actions.chunks_exact(a)) {
            if seen % stride == 0 {
                let v = mon.step_recorded(o, act, &mut rec);
                if v.status == crate::float_monitor::FloatStatus::Scored {
                    imagined_ticks += 1;
                }
            } else {
                mon.push_only(o, act, &mut rec);
            }
            seen += 1;
        }
    }
    Ok(Calibration {
        method: opts.method,
        obs_min,
        obs_max,
        act_min,
        act_max,
        trusted,
        stats: rec.stats,
        imagined_ticks,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::float_model::ModelDims;

    pub(crate) fn data(model: &FloatModel, episodes: usize, steps: usize) -> CalibrationData {
        let (d, a) = (model.obs_dim(), model.action_dim);
        CalibrationData {
            in_distribution: Vec::new(),
            episodes: (0..episodes)
                .map(|e| CalibrationEpisode {
                    obs: (0..steps * d).map(|i| ((i + 7 * e) as f32 * 0.013).sin() * 2.0).collect(),
                    actions: (0..steps * a).map(|i| ((i + 3 * e) as f32 * 0.021).cos() * 0.8).collect(),
                })
                .collect(),
        }
    }

    #[test]
    fn records_every_group_and_trusts_the_data() {
        let model = FloatModel::random(&ModelDims::TINY, 11);
        let data = data(&model, 2, 30);
        let cal = calibrate(&model, &data, &CalibrationOptions::default()).unwrap();
        assert!(cal.imagined_ticks > 0);
        for key in [
            group::LATENT,
            group::PRIOR_LOGITS,
            group::POLICY_MEANS,
            group::POLICY_LOGITS,
            "encoder.0",
            "prior.0",
            "decoder.stream.0",
            "decoder.stream.1",
            "decoder.blocks.0.first",
            "classifier.head.0",
            "classifier.head.1",
            "action.0",
        ] {
            assert!(cal.stats.get(key).is_some_and(|s| s.count > 0 && s.abs_max > 0.0), "{key}");
        }
        for ep in &data.episodes {
            for (o, a) in ep.obs.chunks(6).zip(ep.actions.chunks(3)) {
                assert!(cal.trusted.admits(o, a));
            }
        }
        let s = &cal.stats[group::LATENT];
        assert!(s.percentile(50.0) <= s.percentile(99.9) && s.percentile(99.9) <= s.abs_max);
        assert_eq!(s.percentile(100.0), s.abs_max.min(s.percentile(100.0)));
    }

    #[test]
    fn rejects_bad_data() {
        let model = FloatModel::random(&ModelDims::TINY, 11);
        assert_eq!(
            calibrate(&model, &CalibrationData::default(), &CalibrationOptions::default()).unwrap_err(),
            CalibrationError::Empty
        );
        let mut d = data(&model, 1, 5);
        d.episodes[0].obs.pop();
        assert!(matches!(
            calibrate(&model, &d, &CalibrationOptions::default()),
            Err(CalibrationError::BadEpisode { .. })
        ));
    }
}
