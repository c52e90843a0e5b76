//! `granava merge`: checks that partial files belong together and adds them up.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::accum::{self, Accum, Part, ranges_text};
use super::{Ensemble, HazardError};

fn err(m: String) -> HazardError {
    HazardError::Other(m)
}

fn grid_text(g: &accum::GridHeader) -> String {
    format!(
        "{}×{} cells of {} m from ({}, {})",
        g.ncols, g.nrows, g.cell, g.x_min, g.y_min
    )
}

/// Reads the parts, checks them (same granava version, configuration, grid and layout; no
/// member in two parts; none missing) and returns the ensemble and the summed accumulators.
pub fn merge_parts(paths: &[PathBuf]) -> Result<(Ensemble, Accum), HazardError> {
    if paths.is_empty() {
        return Err(err("merge: give at least one partial file (.gvpart)".into()));
    }
    let mut parts: Vec<(PathBuf, Part)> = Vec::new();
    for p in paths {
        let part = accum::read_part(p)?;
        parts.push((p.clone(), part));
    }
    let (p0, first) = &parts[0];
    let h0 = &first.header;
    for (p, part) in &parts[1..] {
        let h = &part.header;
        let both = |what: &str, a: String, b: String| {
            err(format!(
                "{} and {} do not belong together: {what} differs ({} has {b}, {} has {a})",
                p.display(),
                p0.display(),
                p.display(),
                p0.display()
            ))
        };
        if h.granava_version != h0.granava_version {
            return Err(both(
                "the granava version",
                h0.granava_version.clone(),
                h.granava_version.clone(),
            ));
        }
        if h.layout.grid != h0.layout.grid {
            return Err(both(
                "the grid",
                grid_text(&h0.layout.grid),
                grid_text(&h.layout.grid),
            ));
        }
        if h.config_hash != h0.config_hash || h.members != h0.members {
            return Err(both(
                "the ensemble configuration",
                format!(
                    "config hash {} ({} members, {})",
                    h0.config_hash, h0.members, h0.ensemble
                ),
                format!(
                    "config hash {} ({} members, {})",
                    h.config_hash, h.members, h.ensemble
                ),
            ));
        }
        if h.layout != h0.layout {
            return Err(both(
                "the thresholds or histograms",
                format!("{:?}", h0.layout.thresholds),
                format!("{:?}", h.layout.thresholds),
            ));
        }
    }
    // No member twice, none missing.
    let mut owner: BTreeMap<usize, usize> = BTreeMap::new();
    for (k, (p, part)) in parts.iter().enumerate() {
        let mut dup: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for &m in part.accum.rows.keys() {
            if let Some(o) = owner.insert(m, k) {
                dup.entry(o).or_default().push(m);
            }
        }
        if let Some((o, ms)) = dup.into_iter().next() {
            return Err(err(format!(
                "members {} are in both {} and {}: a member may be counted only once (was a file given twice, or shards of different splits mixed?)",
                ranges_text(&ms),
                parts[o].0.display(),
                p.display()
            )));
        }
    }
    let missing: Vec<usize> = (0..h0.members).filter(|m| !owner.contains_key(m)).collect();
    if !missing.is_empty() {
        let mut hint = String::new();
        if let Some([_, n]) = h0.shard {
            let shards: Vec<String> = (1..=n)
                .filter(|k| {
                    let r = super::shard_range(h0.members, *k, n);
                    missing.iter().any(|m| r.contains(m))
                })
                .map(|k| super::run::part_name(k, n))
                .collect();
            hint = format!(
                " (expected from {}; run those shards, or --resume them)",
                shards.join(", ")
            );
        }
        return Err(err(format!(
            "{} of {} members are missing: {}{hint}",
            missing.len(),
            h0.members,
            ranges_text(&missing)
        )));
    }
    let ens_path = Path::new(&h0.ensemble);
    let ens = Ensemble::load(ens_path, Some(h0.members)).map_err(|e| {
        err(format!(
            "{}: cannot load the ensemble it was made with: {e}",
            p0.display()
        ))
    })?;
    let want = format!("{:016x}", ens.hash);
    if want != h0.config_hash {
        return Err(err(format!(
            "{}: the ensemble file {} has changed since the parts were written (config hash {} in the parts, {want} now); restore it or rerun the shards",
            p0.display(),
            ens_path.display(),
            h0.config_hash
        )));
    }
    let mut acc = Accum::new(h0.layout.clone());
    for (_, part) in &parts {
        acc.merge(&part.accum);
    }
    Ok((ens, acc))
}
