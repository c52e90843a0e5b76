//! How numbers are written in file names, reports and chart labels: one place, so that a report
//! and the file it names agree, and a change of style is one edit.

/// Rust's shortest round-trip form (1, 3, 30, 0.5, 1e-7): for file names and keys that must read
/// back to the same value (`prob_peak_pressure_kpa_gt_30`).
pub fn shortest(v: f64) -> String {
    format!("{v}")
}

/// A chart's tick label: up to 3 significant digits, no trailing zeros, one-digit scientific
/// notation outside [1e-3, 1e6); 0 below 1e-12 in magnitude; `NaN` when not finite.
pub fn tick(v: f64) -> String {
    if !v.is_finite() {
        return "NaN".into();
    }
    let a = v.abs();
    if a < 1e-12 {
        return "0".into();
    }
    if !(1e-3..1e6).contains(&a) {
        let s = format!("{v:.1e}");
        return s.replace(".0e", "e");
    }
    let dec = (2 - a.log10().floor() as i32).clamp(0, 6) as usize;
    let s = format!("{v:.dec$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// A table cell of a report: four decimals, or three-digit scientific notation outside
/// [1e-3, 1e5) (and for exact zero, four decimals); `inf`/`NaN` as Rust writes them.
pub fn table(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

/// An optional value with `decimals` fixed decimals, or `n/a`.
pub fn fixed_or_na(v: Option<f64>, decimals: usize) -> String {
    v.map_or("n/a".into(), |v| format!("{v:.decimals$}"))
}

/// An optional value in scientific notation with `digits` decimals, or an empty CSV cell.
pub fn sci_or_empty(v: Option<f64>, digits: usize) -> String {
    v.map_or(String::new(), |x| format!("{x:.digits$e}"))
}

/// A duration for a person, in seconds, minutes or hours to about two significant digits
/// (`45 s`, `6.5 min`, `42 min`, `3.2 h`).
pub fn duration(secs: f64) -> String {
    let (v, unit) = if secs < 90.0 {
        (secs, "s")
    } else if secs < 5400.0 {
        (secs / 60.0, "min")
    } else {
        (secs / 3600.0, "h")
    };
    if v < 10.0 && unit != "s" {
        format!("{v:.1} {unit}")
    } else {
        format!("{v:.0} {unit}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_in_the_unit_a_person_would_use() {
        assert_eq!(duration(45.2), "45 s");
        assert_eq!(duration(390.0), "6.5 min");
        assert_eq!(duration(42.0 * 60.0), "42 min");
        assert_eq!(duration(3.2 * 3600.0), "3.2 h");
    }

    #[test]
    fn styles() {
        assert_eq!(shortest(30.0), "30");
        assert_eq!(shortest(0.5), "0.5");
        assert_eq!(tick(0.0), "0");
        assert_eq!(tick(1250.0), "1250");
        assert_eq!(tick(0.125), "0.125");
        assert_eq!(tick(2.5e7), "2.5e7");
        assert_eq!(tick(3e-5), "3e-5");
        assert_eq!(tick(f64::NAN), "NaN");
        assert_eq!(table(0.0), "0.0000");
        assert_eq!(table(12.345678), "12.3457");
        assert_eq!(table(2.0e5), "2.000e5");
        assert_eq!(fixed_or_na(Some(1.0), 4), "1.0000");
        assert_eq!(fixed_or_na(None, 4), "n/a");
        assert_eq!(sci_or_empty(Some(0.0125), 3), "1.250e-2");
        assert_eq!(sci_or_empty(None, 3), "");
    }
}
