//! The memory budget: what a request may allocate before it is refused with an estimate.
//!
//! Large allocations (a grid, an ensemble's member list and counters, a calibration's design
//! and chains, a GeoTIFF's pixels) are estimated in bytes and checked here *before* they are
//! made, so that an unbounded request is an error naming the key to change instead of
//! `memory allocation of N bytes failed` (an abort) or the kernel's OOM killer. The budget is
//! stated, not guessed per call: [`BUDGET_ENV`] (MiB) when set, else [`DEFAULT_FRACTION`] of
//! the memory this process may use: the smallest of the machine's (`MemTotal` of
//! `/proc/meminfo`) and its cgroup's limit (v2 `memory.max`, v1 `memory.limit_in_bytes`, the
//! one SLURM's `--mem` and containers set), else [`FALLBACK_BYTES`] where neither can be read.

use std::path::{Path, PathBuf};

/// Environment variable stating the budget in MiB (e.g. `GRANAVA_MEMORY_MIB=4096`).
pub const BUDGET_ENV: &str = "GRANAVA_MEMORY_MIB";
/// Share of the available memory a command may plan to use by default.
pub const DEFAULT_FRACTION: f64 = 0.8;
/// The budget where the machine's memory cannot be read: 8 GiB.
pub const FALLBACK_BYTES: u64 = 8 << 30;
/// Estimated bytes per grid cell of one simulation: the solver's state, stage copies, slopes,
/// fluxes, metric, running peaks and the outcome's fields (about 60 f64 per cell).
pub const SOLVER_BYTES_PER_CELL: u64 = 512;

/// The budget [`BUDGET_ENV`] states: `Ok(None)` when unset or empty, an error naming the
/// variable and the fix for anything but a positive whole number of MiB (`1.5`, `lots`, `-5`,
/// `0` would otherwise be ignored, and the default taken without a word).
pub fn stated_budget_mib() -> Result<Option<u64>, String> {
    let Some(raw) = std::env::var_os(BUDGET_ENV) else {
        return Ok(None);
    };
    let bad = |why: &str| {
        format!(
            "{BUDGET_ENV}={}: {why}; give the memory budget as a whole number of MiB (e.g. {BUDGET_ENV}=4096 for 4 GiB), or unset it to use {:.0} % of the memory available",
            raw.to_string_lossy(),
            DEFAULT_FRACTION * 100.0
        )
    };
    let Some(s) = raw.to_str() else {
        return Err(bad("not valid UTF-8"));
    };
    let s = s.trim();
    if s.is_empty() {
        return Ok(None);
    }
    if !s.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad("not a whole number of MiB"));
    }
    match s.parse::<u64>() {
        Ok(0) => Err(bad("a budget of 0 MiB refuses everything")),
        Ok(mib) if mib > (u64::MAX >> 20) => Err(bad("too large")),
        Ok(mib) => Ok(Some(mib)),
        Err(_) => Err(bad("too large")),
    }
}

/// The budget in bytes, and where it comes from (for messages). An invalid [`BUDGET_ENV`]
/// gives a budget of 0, so that every request is refused with that variable's error as the
/// reason (the command line refuses it before any work: [`stated_budget_mib`]).
pub fn budget() -> (u64, String) {
    match stated_budget_mib() {
        Ok(Some(mib)) => return (mib << 20, format!("{BUDGET_ENV}={mib}")),
        Ok(None) => {}
        Err(e) => return (0, e),
    }
    let machine = total_memory();
    let cgroup = cgroup_limit(Path::new("/"));
    let share = |t: u64| (t as f64 * DEFAULT_FRACTION) as u64;
    let pct = DEFAULT_FRACTION * 100.0;
    match (machine, cgroup) {
        (m, Some(c)) if m.is_none_or(|m| c.bytes < m) => (
            share(c.bytes),
            format!(
                "{pct:.0} % of the {} limit of this process's cgroup ({})",
                bytes_text(c.bytes),
                c.file.display()
            ),
        ),
        (Some(t), _) => (
            share(t),
            format!("{pct:.0} % of this machine's {}", bytes_text(t)),
        ),
        (None, _) => (
            FALLBACK_BYTES,
            "the default when the machine's memory is unknown".into(),
        ),
    }
}

/// `MemTotal` of `/proc/meminfo` in bytes (None off Linux or when unreadable).
fn total_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib.saturating_mul(1024))
}

/// A memory limit of a cgroup, and the file that states it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CgroupLimit {
    pub bytes: u64,
    pub file: PathBuf,
}

/// v1 writes "no limit" as the largest page-aligned i64; anything this large is no limit.
const V1_UNLIMITED: u64 = 1 << 60;

/// The tightest memory limit on this process's cgroup and its ancestors (a parent's limit
/// binds its children), v2 (`memory.max`) and v1 (`memory.limit_in_bytes`) alike; `None`
/// where no limit is set or nothing can be read. `root` is the file system root: `/` but in
/// tests, which lay out `proc/self/{cgroup,mountinfo}` and `sys/fs/cgroup/...` under a folder.
pub fn cgroup_limit(root: &Path) -> Option<CgroupLimit> {
    let under = |p: &str| root.join(p.trim_start_matches('/'));
    let cgroups = std::fs::read_to_string(under("proc/self/cgroup")).ok()?;
    let mountinfo = std::fs::read_to_string(under("proc/self/mountinfo")).unwrap_or_default();
    let mut best: Option<CgroupLimit> = None;
    for line in cgroups.lines() {
        // "hierarchy-id:controllers:path"; v2 is "0::path".
        let mut f = line.splitn(3, ':');
        let (Some(_), Some(ctrl), Some(path)) = (f.next(), f.next(), f.next()) else {
            continue;
        };
        let (v2, file_name) = if ctrl.is_empty() {
            (true, "memory.max")
        } else if ctrl.split(',').any(|c| c == "memory") {
            (false, "memory.limit_in_bytes")
        } else {
            continue;
        };
        for (mount_root, mount_point) in cgroup_mounts(&mountinfo, v2) {
            // The process's cgroup as a folder under this mount: its path less the mount's root
            // (a container sees its own cgroup as the root).
            let rel = if mount_root == "/" {
                Some(path)
            } else {
                path.strip_prefix(mount_root.as_str())
                    .filter(|r| r.is_empty() || r.starts_with('/'))
            };
            let Some(rel) = rel else { continue };
            let top = under(&mount_point);
            let mut dir = top.join(rel.trim_start_matches('/'));
            loop {
                let file = dir.join(file_name);
                if let Some(bytes) = read_limit(&file)
                    && best.as_ref().is_none_or(|b| bytes < b.bytes)
                {
                    best = Some(CgroupLimit { bytes, file });
                }
                if dir == top || !dir.pop() || !dir.starts_with(&top) {
                    break;
                }
            }
        }
    }
    best
}

/// Mount root and mount point of every cgroup2 (`v2`) or cgroup v1 memory hierarchy in a
/// `/proc/self/mountinfo` text; the usual places when there is no mountinfo to read.
fn cgroup_mounts(mountinfo: &str, v2: bool) -> Vec<(String, String)> {
    let mut v = Vec::new();
    for line in mountinfo.lines() {
        // "id parent dev root mountpoint opts [optional...] - fstype source superopts"
        let Some((pre, post)) = line.split_once(" - ") else {
            continue;
        };
        let pre: Vec<&str> = pre.split_whitespace().collect();
        let post: Vec<&str> = post.split_whitespace().collect();
        if pre.len() < 5 || post.is_empty() {
            continue;
        }
        let fits = if v2 {
            post[0] == "cgroup2"
        } else {
            post[0] == "cgroup"
                && post
                    .get(2)
                    .is_some_and(|o| o.split(',').any(|o| o == "memory"))
        };
        if fits {
            v.push((unescape_mount(pre[3]), unescape_mount(pre[4])));
        }
    }
    if v.is_empty() && mountinfo.is_empty() {
        let p = if v2 {
            "/sys/fs/cgroup"
        } else {
            "/sys/fs/cgroup/memory"
        };
        v.push(("/".into(), p.into()));
    }
    v
}

/// mountinfo writes space, tab, newline and backslash in paths as octal escapes (`\040`).
fn unescape_mount(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'\\'
            && i + 3 < b.len()
            && b[i + 1..i + 4].iter().all(|c| (b'0'..=b'7').contains(c))
        {
            out.push((b[i + 1] - b'0') * 64 + (b[i + 2] - b'0') * 8 + (b[i + 3] - b'0'));
            i += 4;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// A limit file's value in bytes; `None` for "max" (v2), v1's "unlimited" or anything unread.
fn read_limit(file: &Path) -> Option<u64> {
    let s = std::fs::read_to_string(file).ok()?;
    let v: u64 = s.trim().parse().ok()?;
    (v > 0 && v < V1_UNLIMITED).then_some(v)
}

/// Bytes as people read them: "14.4 GB" style with binary units (GiB, MiB, KiB).
pub fn bytes_text(b: u64) -> String {
    let b = b as f64;
    for (unit, size) in [
        ("TiB", 1u64 << 40),
        ("GiB", 1 << 30),
        ("MiB", 1 << 20),
        ("KiB", 1 << 10),
    ] {
        if b >= size as f64 {
            return format!("{:.1} {unit}", b / size as f64);
        }
    }
    format!("{b:.0} B")
}

/// A request estimated above the budget; the message gives the estimate, the budget and the
/// key that sizes the request.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error(
    "{what} needs about {} of memory, more than the budget of {} ({source_of}); {fix} (or state a larger budget with {BUDGET_ENV}=MiB on a machine that has it)",
    bytes_text(*.bytes),
    bytes_text(*.budget)
)]
pub struct BudgetError {
    /// What is asked for, with its size ("a grid of 60000 × 60000 cells").
    pub what: String,
    pub bytes: u64,
    pub budget: u64,
    /// Where the budget comes from.
    pub source_of: String,
    /// The key or option that sizes the request, and how to change it.
    pub fix: String,
}

/// Refuses `bytes` (an estimate; `None` when it overflows u64) above the budget.
pub fn check(
    what: impl Into<String>,
    bytes: Option<u64>,
    fix: impl Into<String>,
) -> Result<(), BudgetError> {
    let (budget, source_of) = budget();
    let bytes = bytes.unwrap_or(u64::MAX);
    if bytes <= budget {
        return Ok(());
    }
    Err(BudgetError {
        what: what.into(),
        bytes,
        budget,
        source_of,
        fix: fix.into(),
    })
}

/// `a × b × c` bytes, None on overflow.
pub fn product(factors: &[u64]) -> Option<u64> {
    factors.iter().try_fold(1u64, |acc, f| acc.checked_mul(*f))
}

/// Checks a grid of `ncols × nrows` cells for one simulation (and `extra_per_cell` bytes
/// more per cell, e.g. snapshots); `fix` names the key that sets the grid.
pub fn check_grid(
    ncols: usize,
    nrows: usize,
    extra_per_cell: u64,
    fix: &str,
) -> Result<(), BudgetError> {
    let bytes = product(&[
        ncols as u64,
        nrows as u64,
        SOLVER_BYTES_PER_CELL + extra_per_cell,
    ]);
    check(
        format!("a simulation on a grid of {ncols} × {nrows} cells"),
        bytes,
        fix,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texts_and_products() {
        assert_eq!(bytes_text(512), "512 B");
        assert_eq!(bytes_text(3 << 30), "3.0 GiB");
        assert_eq!(product(&[2, 3, 4]), Some(24));
        assert_eq!(product(&[u64::MAX, 2]), None);
        // An overflowing estimate is always refused, whatever the budget.
        assert!(check("x", None, "y").is_err());
        assert!(check("x", Some(1), "y").is_ok());
    }
}
