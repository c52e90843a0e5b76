//! The memory budget: what a request may allocate before it is refused with an estimate.
//!
//! Large allocations (a grid, an ensemble's member list and counters, a calibration's design
//! and chains, a GeoTIFF's pixels) are estimated in bytes and checked here *before* they are
//! made, so that an unbounded request is an error naming the key to change instead of
//! `memory allocation of N bytes failed` (an abort). The budget is stated, not guessed per
//! call: [`BUDGET_ENV`] (MiB) when set, else [`DEFAULT_FRACTION`] of the machine's memory
//! (`MemTotal` of `/proc/meminfo`), else [`FALLBACK_BYTES`] where that cannot be read.

/// Environment variable stating the budget in MiB (e.g. `GRANAVA_MEMORY_MIB=4096`).
pub const BUDGET_ENV: &str = "GRANAVA_MEMORY_MIB";
/// Share of the machine's memory a command may plan to use by default.
pub const DEFAULT_FRACTION: f64 = 0.8;
/// The budget where the machine's memory cannot be read: 8 GiB.
pub const FALLBACK_BYTES: u64 = 8 << 30;
/// Estimated bytes per grid cell of one simulation: the solver's state, stage copies, slopes,
/// fluxes, metric, running peaks and the outcome's fields (about 60 f64 per cell).
pub const SOLVER_BYTES_PER_CELL: u64 = 512;

/// The budget in bytes, and where it comes from (for messages).
pub fn budget() -> (u64, String) {
    if let Ok(s) = std::env::var(BUDGET_ENV)
        && let Ok(mib) = s.trim().parse::<u64>()
    {
        return (mib.saturating_mul(1 << 20), format!("{BUDGET_ENV}={mib}"));
    }
    match total_memory() {
        Some(t) => (
            (t as f64 * DEFAULT_FRACTION) as u64,
            format!(
                "{:.0} % of this machine's {}",
                DEFAULT_FRACTION * 100.0,
                bytes_text(t)
            ),
        ),
        None => (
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
