//! Observation keys with a representation: quaternions fed sign-free.
//!
//! A unit quaternion `q` and `-q` are the same rotation, and simulators store one of the two by a
//! convention (robosuite keeps `w >= 0`). Where the rotation sits near `w = 0` the stored sign
//! flips from one step to the next although nothing moved: on the Nut Assembly development data
//! the nut-to-hand quaternion in `object-state` (its values 3..7, `x y z w`) flips on 9 % of the
//! steps, in every episode. A world model cannot predict such a jump (it is not dynamics), so it
//! learns them by heart on the training episodes, and a classifier sees noise.
//!
//! The fix is the representation, not the model: a key spec `name@rot6:3` reads key `name` and
//! replaces the 4 values at offset 3 by the first two columns of the rotation matrix, which are
//! quadratic in `q` (so equal for `q` and `-q`) and continuous (Zhou et al., "On the Continuity of
//! Rotation Representations in Neural Networks", CVPR 2019). Several offsets: `name@rot6:3:10`.
//! The spec is the key's name in the model and the bundle, so every later read of a model's keys
//! applies the same representation, and a controller that feeds the raw key is refused by width.
//! A quaternion of norm below 0.5 (robosuite's `object-state` is all zeros on the reset frame)
//! becomes six zeros.
//!
//! [`flipping_quaternions`] finds the blocks that need it in training data.

use std::fmt;

use foresight_export::float_model::ObsKey;

use super::Dataset;

/// What follows a key name to mark its quaternions: `name@rot6:OFFSET[:OFFSET...]`.
const ROT6: &str = "@rot6";

/// One observation key and the offsets of the quaternions (`x y z w`) in it to feed sign-free.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KeySpec {
    /// The dataset's key, e.g. `object-state`.
    pub name: String,
    /// Ascending, non-overlapping offsets of 4-value quaternions in the raw key.
    pub rot6: Vec<usize>,
}

/// A key spec that cannot be applied.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum KeySpecError {
    #[error("key spec `{0}`: expected `name@rot6:OFFSET[:OFFSET...]`")]
    Syntax(String),
    #[error("key spec `{spec}`: the quaternion at {offset} does not fit in the key's {width} values")]
    Width { spec: String, offset: usize, width: usize },
}

impl KeySpec {
    /// A key read as stored.
    pub fn raw(name: &str) -> Self {
        Self { name: name.into(), rot6: Vec::new() }
    }

    pub fn parse(spec: &str) -> Result<Self, KeySpecError> {
        let Some((name, rest)) = spec.split_once(ROT6) else { return Ok(Self::raw(spec)) };
        let bad = || KeySpecError::Syntax(spec.into());
        let offsets = rest.strip_prefix(':').ok_or_else(bad)?;
        let rot6: Vec<usize> =
            offsets.split(':').map(|o| o.parse().map_err(|_| bad())).collect::<Result<_, _>>()?;
        if name.is_empty() || rot6.windows(2).any(|p| p[1] < p[0] + 4) {
            return Err(bad());
        }
        Ok(Self { name: name.into(), rot6 })
    }

    /// The width of the key as fed, from its stored width `raw`.
    pub fn width(&self, raw: usize) -> Result<usize, KeySpecError> {
        if let Some(&offset) = self.rot6.iter().find(|&&o| o + 4 > raw) {
            return Err(KeySpecError::Width { spec: self.to_string(), offset, width: raw });
        }
        Ok(raw + 2 * self.rot6.len())
    }

    /// Appends one step of the key as fed to `out`, from its stored values `raw` (whose width
    /// [`Self::width`] accepted).
    pub fn feed(&self, raw: &[f32], out: &mut Vec<f32>) {
        let mut at = 0;
        for &o in &self.rot6 {
            out.extend_from_slice(&raw[at..o]);
            out.extend_from_slice(&rot6(raw[o..o + 4].try_into().expect("4 values")));
            at = o + 4;
        }
        out.extend_from_slice(&raw[at..]);
    }
}

impl fmt::Display for KeySpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name)?;
        if !self.rot6.is_empty() {
            f.write_str(ROT6)?;
            for o in &self.rot6 {
                write!(f, ":{o}")?;
            }
        }
        Ok(())
    }
}

/// The first two columns of the rotation matrix of `q = (x, y, z, w)`, computed in f64; six zeros
/// when `|q| < 0.5`. Normalised by `|q|^2`, so a stored quaternion that is slightly off unit gives
/// the rotation it stands for.
pub fn rot6(q: [f32; 4]) -> [f32; 6] {
    let [x, y, z, w] = q.map(f64::from);
    let n2 = x * x + y * y + z * z + w * w;
    if n2 < 0.25 {
        return [0.0; 6];
    }
    let s = 2.0 / n2;
    [
        1.0 - s * (y * y + z * z),
        s * (x * y + z * w),
        s * (x * z - y * w),
        s * (x * y - z * w),
        1.0 - s * (x * x + z * z),
        s * (y * z + x * w),
    ]
    .map(|v| v as f32)
}

/// A quaternion in a key of training data whose stored sign flips.
#[derive(Clone, Debug, PartialEq)]
pub struct FlippingQuaternion {
    /// Index into `Dataset::obs_keys`.
    pub key: usize,
    /// Offset of its 4 values in the key.
    pub offset: usize,
    /// Fraction of consecutive unit-norm step pairs whose dot product is negative.
    pub flip_rate: f64,
}

/// The 4-value blocks of `data`'s raw keys that hold a unit quaternion (norm within 1e-3 of 1 on
/// at least 95 % of steps) whose sign flips between consecutive steps on more than 0.5 % of them
/// (a real rotation of 20 Hz control moves a few degrees a step, so a negative dot product is a
/// stored-sign flip). Blocks are taken left to right without overlap. Keys already given a
/// representation are skipped.
pub fn flipping_quaternions(data: &Dataset) -> Vec<FlippingQuaternion> {
    let d = data.obs_dim();
    let mut found = Vec::new();
    let mut start = 0;
    for (k, key) in data.obs_keys.iter().enumerate() {
        let raw = KeySpec::parse(&key.name).map(|s| s.rot6.is_empty()).unwrap_or(false);
        let mut o = 0;
        while raw && o + 4 <= key.width {
            let at = start + o;
            let (mut unit, mut steps, mut pairs, mut flips) = (0usize, 0usize, 0usize, 0usize);
            for ep in &data.episodes {
                let mut prev: Option<&[f32]> = None;
                for row in ep.obs.chunks_exact(d) {
                    let q = &row[at..at + 4];
                    steps += 1;
                    let is_unit =
                        (q.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt() - 1.0).abs() < 1e-3;
                    unit += usize::from(is_unit);
                    if let (true, Some(p)) = (is_unit, prev) {
                        pairs += 1;
                        flips +=
                            usize::from(p.iter().zip(q).map(|(a, b)| f64::from(a * b)).sum::<f64>() < 0.0);
                    }
                    prev = is_unit.then_some(q);
                }
            }
            let flip_rate = flips as f64 / pairs.max(1) as f64;
            if steps > 0 && unit as f64 >= 0.95 * steps as f64 && flip_rate > 0.005 {
                found.push(FlippingQuaternion { key: k, offset: o, flip_rate });
                o += 4;
            } else {
                o += 1;
            }
        }
        start += key.width;
    }
    found
}

impl FlippingQuaternion {
    /// What was found, for a report: `what` says who reads the block sign-free from now on.
    pub fn describe(&self, data: &Dataset, what: &str) -> String {
        format!(
            "{}: values {}..{} are a unit quaternion whose stored sign flips on {:.1} % of steps; {what}",
            data.obs_keys[self.key].name,
            self.offset,
            self.offset + 4,
            100.0 * self.flip_rate
        )
    }
}

/// Raw key `name`, the `k`-th of its data, with the blocks of `found` in it marked `@rot6`.
fn marked(k: usize, name: &str, found: &[FlippingQuaternion]) -> KeySpec {
    KeySpec { name: name.into(), rot6: found.iter().filter(|f| f.key == k).map(|f| f.offset).collect() }
}

/// `keys` (raw names, in `data`'s order) with every block of `found` marked `@rot6`.
pub fn with_rot6(keys: &[String], found: &[FlippingQuaternion]) -> Vec<String> {
    keys.iter().enumerate().map(|(k, name)| marked(k, name, found).to_string()).collect()
}

/// How a task's stored observation becomes a model's input, key by key: the deployment rounds
/// record raw observations (as robomimic does) and feed the policy and the monitor, and train them
/// on, the same observations with their flipping quaternions sign-free.
#[derive(Clone, Debug, PartialEq)]
pub struct Feed {
    /// Each stored key's spec and stored width, in the observation's order.
    keys: Vec<(KeySpec, usize)>,
}

impl Feed {
    /// The blocks of `data`'s raw keys that [`flipping_quaternions`] finds, fed sign-free; the
    /// findings are returned to be reported.
    pub fn sign_free(data: &Dataset) -> (Self, Vec<FlippingQuaternion>) {
        let found = flipping_quaternions(data);
        let keys = data
            .obs_keys
            .iter()
            .enumerate()
            .map(|(k, key)| (marked(k, &key.name, &found), key.width))
            .collect();
        (Self { keys }, found)
    }

    /// Every key of `keys` as stored.
    pub fn raw(keys: &[ObsKey]) -> Self {
        Self { keys: keys.iter().map(|k| (KeySpec::raw(&k.name), k.width)).collect() }
    }

    /// The keys as fed (the model's and the bundle's `obs_keys`).
    pub fn keys(&self) -> Vec<ObsKey> {
        self.keys
            .iter()
            .map(|(spec, width)| ObsKey {
                name: spec.to_string(),
                width: spec.width(*width).expect("a found block fits its key"),
            })
            .collect()
    }

    /// One stored observation as fed, in a new vector. `raw` must hold the stored keys' widths
    /// (a shorter one panics: the rounds' tasks check every observation's width on arrival).
    pub fn obs(&self, raw: &[f32]) -> Vec<f32> {
        let mut out =
            Vec::with_capacity(raw.len() + 2 * self.keys.iter().map(|k| k.0.rot6.len()).sum::<usize>());
        let mut at = 0;
        for (spec, width) in &self.keys {
            spec.feed(&raw[at..at + width], &mut out);
            at += width;
        }
        out
    }

    /// `data` (stored with this feed's keys) as fed: the keys named by their specs.
    pub fn dataset(&self, data: &Dataset) -> Dataset {
        let d = data.obs_dim();
        let episodes = data
            .episodes
            .iter()
            .map(|ep| {
                let mut e = ep.clone();
                e.obs = ep.obs.chunks_exact(d).flat_map(|row| self.obs(row)).collect();
                e
            })
            .collect();
        Dataset {
            obs_keys: self.keys(),
            action_dim: data.action_dim,
            episodes,
            env_args: data.env_args.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_print_and_refuse() {
        let s = KeySpec::parse("object-state@rot6:3:10").unwrap();
        assert_eq!(s, KeySpec { name: "object-state".into(), rot6: vec![3, 10] });
        assert_eq!(s.to_string(), "object-state@rot6:3:10");
        assert_eq!(s.width(14), Ok(18));
        assert!(matches!(s.width(13), Err(KeySpecError::Width { offset: 10, .. })));
        assert_eq!(KeySpec::parse("robot0_eef_pos").unwrap(), KeySpec::raw("robot0_eef_pos"));
        for bad in ["x@rot6", "x@rot6:", "x@rot6:a", "@rot6:0", "x@rot6:3:5"] {
            assert!(KeySpec::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn rot6_is_sign_free_and_feeds_in_place() {
        let q = [0.6f32, -0.1, 0.05, 0.02];
        let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        let q = q.map(|v| v / n);
        assert_eq!(rot6(q), rot6(q.map(|v| -v)));
        // The identity's first two columns; a zero quaternion gives zeros.
        assert_eq!(rot6([0.0, 0.0, 0.0, 1.0]), [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        assert_eq!(rot6([0.0; 4]), [0.0; 6]);
        // 180 degrees about x: columns (1, 0, 0) and (0, -1, 0).
        assert_eq!(rot6([1.0, 0.0, 0.0, 0.0]), [1.0, 0.0, 0.0, 0.0, -1.0, 0.0]);
        let spec = KeySpec::parse("k@rot6:1").unwrap();
        let mut out = Vec::new();
        spec.feed(&[9.0, 0.0, 0.0, 0.0, 1.0, 7.0], &mut out);
        assert_eq!(out, [9.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 7.0]);
    }

    #[test]
    fn finds_only_the_flipping_block() {
        use crate::data::Episode;
        use foresight_export::float_model::ObsKey;
        // Key "a": [pos, steady quaternion]; key "b": a quaternion turning about x past w = 0,
        // stored with w >= 0 as robosuite does, so its sign flips at the crossing.
        let mut ep = Episode::default();
        for t in 0..100 {
            let half = 1.2 + 0.01 * t as f32; // half-angle crosses pi / 2 at t = 37
            let (s, c) = half.sin_cos();
            let b = if c < 0.0 { [-s, 0.0, 0.0, -c] } else { [s, 0.0, 0.0, c] };
            let row = [0.1 * t as f32, 0.0, 0.0, 0.0, 1.0, b[0], b[1], b[2], b[3]];
            ep.push(&row, &[0.0], 0, 0.0);
        }
        let data = Dataset {
            obs_keys: vec![ObsKey { name: "a".into(), width: 5 }, ObsKey { name: "b".into(), width: 4 }],
            action_dim: 1,
            episodes: vec![ep],
            env_args: String::new(),
        };
        let found = flipping_quaternions(&data);
        assert_eq!(found.len(), 1, "{found:?}");
        assert_eq!((found[0].key, found[0].offset), (1, 0));
        assert_eq!(with_rot6(&["a".into(), "b".into()], &found), ["a", "b@rot6:0"]);
    }

    #[test]
    fn a_feed_turns_stored_episodes_and_live_steps_alike() {
        use crate::data::Episode;
        use foresight_export::float_model::ObsKey;
        let mut ep = Episode::default();
        for t in 0..60 {
            let half = 1.3 + 0.01 * t as f32;
            let (s, c) = half.sin_cos();
            let q = if c < 0.0 { [0.0, 0.0, -s, -c] } else { [0.0, 0.0, s, c] };
            ep.push(&[t as f32, q[0], q[1], q[2], q[3], 5.0], &[0.0], 0, 0.0);
        }
        let data = Dataset {
            obs_keys: vec![ObsKey { name: "p".into(), width: 1 }, ObsKey { name: "q".into(), width: 5 }],
            action_dim: 1,
            episodes: vec![ep],
            env_args: String::new(),
        };
        let (feed, found) = Feed::sign_free(&data);
        assert_eq!(found.len(), 1, "{found:?}");
        let fed = feed.dataset(&data);
        let names: Vec<_> = fed.obs_keys.iter().map(|k| (k.name.as_str(), k.width)).collect();
        assert_eq!(names, [("p", 1), ("q@rot6:0", 7)]);
        assert_eq!(fed.episodes[0].obs.len(), 60 * 8);
        let row = &data.episodes[0].obs[6 * 42..6 * 43];
        assert_eq!(feed.obs(row), fed.episodes[0].obs[8 * 42..8 * 43]);
        assert_eq!(&feed.obs(row)[..1], &[42.0]);
        assert_eq!(feed.obs(row)[7], 5.0);
        // The raw feed is the identity, whatever the data holds.
        assert_eq!(Feed::raw(&data.obs_keys).dataset(&data), data);
    }
}
