//! The one-line `key=value` reports the tick probe prints and the summary parses.

use std::collections::BTreeMap;
use std::fmt::Write as _;

/// An ordered set of `key=value` fields (values without spaces).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Report(pub BTreeMap<String, String>);

impl Report {
    pub fn set(&mut self, key: &str, value: impl ToString) -> &mut Self {
        self.0.insert(key.to_string(), value.to_string().replace(char::is_whitespace, "_"));
        self
    }

    pub fn get(&self, key: &str) -> Option<&str> {
        self.0.get(key).map(String::as_str)
    }

    pub fn num(&self, key: &str) -> Option<f64> {
        self.get(key)?.parse().ok()
    }

    /// The line, prefixed with `report:` so it can be found among other output.
    pub fn to_line(&self) -> String {
        let mut s = String::from("report:");
        for (k, v) in &self.0 {
            let _ = write!(s, " {k}={v}");
        }
        s
    }

    /// The last `report:` line of `text`.
    pub fn parse(text: &str) -> Option<Self> {
        let line = text.lines().rev().find_map(|l| l.strip_prefix("report:"))?;
        let map = line
            .split_whitespace()
            .filter_map(|kv| kv.split_once('='))
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        Some(Self(map))
    }
}

/// FNV-1a over bytes: a short digest to compare verdict streams across builds.
pub fn fnv1a(bytes: &[u8], mut hash: u64) -> u64 {
    for &b in bytes {
        hash ^= u64::from(b);
        hash = hash.wrapping_mul(0x0100_0000_01b3);
    }
    hash
}

/// FNV-1a's offset basis.
pub const FNV_START: u64 = 0xcbf2_9ce4_8422_2325;
