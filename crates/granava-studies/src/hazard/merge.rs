//! `granava merge`: checks that partial files belong together and adds them up.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::accum::{self, Accum, Part, PartHeader, ranges_text};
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
/// The checks run in that order, each over the parts in the order given.
pub fn merge_parts(paths: &[PathBuf]) -> Result<(Ensemble, Accum), HazardError> {
    let parts = read_parts(paths)?;
    let (p0, first) = &parts[0];
    let h0 = &first.header;
    for (p, part) in &parts[1..] {
        check_together(p0, h0, p, &part.header)?;
    }
    let owner = check_disjoint(&parts)?;
    check_complete(h0, &owner)?;
    let ens = load_ensemble(p0, h0)?;
    let mut acc = Accum::new(h0.layout.clone());
    for (_, part) in &parts {
        acc.merge(&part.accum);
    }
    Ok((ens, acc))
}

/// Reads every part (at least one), in the order given.
fn read_parts(paths: &[PathBuf]) -> Result<Vec<(PathBuf, Part)>, HazardError> {
    if paths.is_empty() {
        return Err(err("merge: give at least one partial file (.gvpart)".into()));
    }
    let mut parts = Vec::new();
    for p in paths {
        let part = accum::read_part(p)?;
        parts.push((p.clone(), part));
    }
    Ok(parts)
}

/// Checks that part `p` (header `h`) was made by the same granava, for the same grid,
/// ensemble configuration and layout, as the first part `p0` (header `h0`).
fn check_together(p0: &Path, h0: &PartHeader, p: &Path, h: &PartHeader) -> Result<(), HazardError> {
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
    if h.config_hash != h0.config_hash
        && let Some(c) = granava_files::config::changed_input(&h0.inputs, &h.inputs)
    {
        return Err(err(format!(
            "{} and {} do not belong together: between them {c}; rerun the shards on the same files",
            p.display(),
            p0.display()
        )));
    }
    if h.config_hash != h0.config_hash || h.members != h0.members {
        let config = |h: &PartHeader| {
            format!(
                "config hash {} ({} members, {})",
                h.config_hash, h.members, h.ensemble
            )
        };
        return Err(both("the ensemble configuration", config(h0), config(h)));
    }
    if h.layout != h0.layout {
        return Err(both(
            "the thresholds or histograms",
            format!("{:?}", h0.layout.thresholds),
            format!("{:?}", h.layout.thresholds),
        ));
    }
    Ok(())
}

/// Checks that no member is in two parts; returns each member's part (its index in `parts`).
fn check_disjoint(parts: &[(PathBuf, Part)]) -> Result<BTreeMap<usize, usize>, HazardError> {
    let mut owner: BTreeMap<usize, usize> = BTreeMap::new();
    for (k, (p, part)) in parts.iter().enumerate() {
        // Per earlier part, the members this part shares with it: the first is reported.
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
    Ok(owner)
}

/// Checks that every member of the ensemble is in a part; for shards, the error names the
/// part files that would hold the missing members.
fn check_complete(h0: &PartHeader, owner: &BTreeMap<usize, usize>) -> Result<(), HazardError> {
    let missing: Vec<usize> = (0..h0.members).filter(|m| !owner.contains_key(m)).collect();
    if missing.is_empty() {
        return Ok(());
    }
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
    Err(err(format!(
        "{} of {} members are missing: {}{hint}",
        missing.len(),
        h0.members,
        ranges_text(&missing)
    )))
}

/// Loads the ensemble the parts name, which must still have their configuration hash.
fn load_ensemble(p0: &Path, h0: &PartHeader) -> Result<Ensemble, HazardError> {
    let ens_path = Path::new(&h0.ensemble);
    let ens = Ensemble::load(ens_path, Some(h0.members)).map_err(|e| {
        err(format!(
            "{}: cannot load the ensemble it was made with: {e}",
            p0.display()
        ))
    })?;
    let want = format!("{:016x}", ens.hash);
    if want != h0.config_hash
        && let Some(c) = granava_files::config::changed_input(&h0.inputs, &ens.inputs)
    {
        return Err(err(format!(
            "{}: since the parts were written, {c}; restore the file or rerun the shards",
            p0.display()
        )));
    }
    if want != h0.config_hash {
        return Err(err(format!(
            "{}: the ensemble file {} has changed since the parts were written (config hash {} in the parts, {want} now); restore it or rerun the shards",
            p0.display(),
            ens_path.display(),
            h0.config_hash
        )));
    }
    Ok(ens)
}
