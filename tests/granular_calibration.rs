//! The README's main job in small: the shipped four-parameter granular calibration of avaKot
//! (configs/calibrate-avakot-granular.toml, against observations/avakot-granular-twin) on a
//! budget of 28 simulations instead of 123. What the full run reports (docs/calibration.md,
//! "The granular model on avaKot") must already hold: φ′ and the release thickness constrained,
//! with the twin's truth inside their 90 % intervals; a and L_h not constrained (the 0.3 m
//! cover is eroded almost whatever L_h, and a barely changes the friction at −6 °C). Each
//! simulation is a granular run at 10 m cells (about 1.5 s on one thread).

use crate::common;
use common::{granava, root};

#[test]
fn shipped_granular_calibration_recovers_what_the_twin_constrains() {
    let shipped = root().join("configs/calibrate-avakot-granular.toml");
    let mut cfg: toml::Table = toml::from_str(&std::fs::read_to_string(&shipped).unwrap()).unwrap();
    let site = root().join("observations/avakot-granular-twin/site.toml");
    cfg.insert("site".into(), site.to_string_lossy().into_owned().into());
    let mut b = cfg["bayes"].as_table().cloned().unwrap();
    for (k, v) in [
        ("design", 20),
        ("active", 8),
        ("rerun", 0),
        ("ppc", 0),
        ("steps", 8000),
        ("burn_in", 2000),
        ("sobol_samples", 1024),
    ] {
        b.insert(k.into(), toml::Value::Integer(v));
    }
    cfg.insert("bayes".into(), toml::Value::Table(b));
    let d = tempfile::tempdir().unwrap();
    let file = d.path().join("calib.toml");
    std::fs::write(&file, toml::to_string(&cfg).unwrap()).unwrap();
    let out = d.path().join("out");
    let o = granava()
        .args(["-q", "calibrate"])
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The twin was made with the noise the main job states: no term's σ is called off.
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!stderr.contains("NOISE:"), "{stderr}");

    let truth: toml::Table = toml::from_str(
        &std::fs::read_to_string(root().join("observations/avakot-granular-twin/truth.toml"))
            .unwrap(),
    )
    .unwrap();
    let ov = truth["overrides"].as_table().unwrap();
    let value = |k: &str| {
        ov.get(k)
            .or_else(|| truth["release"].get(k.trim_start_matches("release.")))
            .and_then(|v| v.as_float())
            .unwrap_or_else(|| panic!("truth of {k}"))
    };
    let best: toml::Table =
        toml::from_str(&std::fs::read_to_string(out.join("best.toml")).unwrap()).unwrap();
    let post = best["posterior"].as_table().unwrap();
    for (name, constrained) in [
        ("friction.phi_prime", true),
        ("release.thickness_m", true),
        ("snow.a_c", false),
        ("erosion.head_length_m", false),
    ] {
        let p = &post[name];
        assert_eq!(p["constrained"].as_bool(), Some(constrained), "{name}: {p}");
        if constrained {
            let (lo, hi, t) = (
                p["q05"].as_float().unwrap(),
                p["q95"].as_float().unwrap(),
                value(name),
            );
            assert!(lo <= t && t <= hi, "{name}: truth {t} outside [{lo}, {hi}]");
        }
    }
}
