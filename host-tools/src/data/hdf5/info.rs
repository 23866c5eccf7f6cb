//! A file's summary for `foresight data info`, without validating its values.

use std::path::Path;

use super::read::Ctx;
use super::{FileInfo, KeyInfo, Result, attr_int, attr_string, demo_names, open, read_mask};

/// Summary of a file (demo names, steps, the first demo's datasets, masks).
pub fn info(path: &Path) -> Result<FileInfo> {
    let file = open(path)?;
    let demos = demo_names(&file)?;
    let mut steps = 0;
    for d in &demos {
        let cx = Ctx { file: &file, demo: d };
        let shape = cx.require("actions")?.shape().map_err(|e| cx.err("actions", e))?;
        steps += shape.first().copied().unwrap_or(0) as usize;
    }
    let attrs = file.group("data").and_then(|g| g.attrs()).unwrap_or_default();
    let mut first_demo_keys = Vec::new();
    if let Some(d) = demos.first() {
        let mut stack = vec![String::new()];
        while let Some(prefix) = stack.pop() {
            let gpath =
                format!("data/{d}{}", if prefix.is_empty() { String::new() } else { format!("/{prefix}") });
            let Ok(g) = file.group(&gpath) else { continue };
            let join = |n: &str| if prefix.is_empty() { n.to_string() } else { format!("{prefix}/{n}") };
            for n in g.datasets().unwrap_or_default() {
                if let Ok(ds) = file.dataset(&format!("{gpath}/{n}")) {
                    first_demo_keys.push(KeyInfo {
                        key: join(n.as_str()),
                        shape: ds.shape().unwrap_or_default(),
                        dtype: ds.dtype().map(|t| format!("{t}")).unwrap_or_else(|_| "?".into()),
                    });
                }
            }
            stack.extend(g.groups().unwrap_or_default().iter().map(|n| join(n.as_str())));
        }
        first_demo_keys.sort_by(|a, b| a.key.cmp(&b.key));
    }
    let mut masks = Vec::new();
    if let Ok(m) = file.group("mask") {
        for n in m.datasets().unwrap_or_default() {
            masks.push((n.clone(), read_mask(&file, &n).map(|v| v.len()).unwrap_or(0)));
        }
        masks.sort();
    }
    Ok(FileInfo {
        demos,
        steps,
        total_attr: attr_int(attrs.get("total")),
        env_args: attr_string(attrs.get("env_args")),
        first_demo_keys,
        masks,
    })
}
