//! Distributions and designs of `granava::sampling`.

use granava::sampling::{Design, Dist, design_point, item_rng, permuted_index};

fn all() -> Vec<Dist> {
    vec![
        Dist::Uniform { min: 0.1, max: 0.3 },
        Dist::Normal { mean: 3.0, sd: 0.5 },
        Dist::TruncNormal {
            mean: 3.0,
            sd: 2.0,
            min: 1.0,
            max: 4.0,
        },
        Dist::LogNormal {
            mu: 6.9,
            sigma: 0.3,
        },
        Dist::Triangular {
            min: 0.5,
            mode: 1.0,
            max: 2.0,
        },
    ]
}

#[test]
fn quantile_inverts_the_cdf() {
    for d in all() {
        d.validate().unwrap();
        for k in 1..100 {
            let u = k as f64 / 100.0;
            let x = d.quantile(u);
            assert!(
                (d.cdf(x) - u).abs() < 1e-9,
                "{d:?} at u = {u}: cdf(q(u)) = {}",
                d.cdf(x)
            );
        }
    }
}

#[test]
fn density_integrates_to_the_cdf() {
    // Midpoint rule over [q(0.05), q(0.95)]: 0.9 of the mass, to the rule's O(h²) accuracy.
    for d in all() {
        let (a, b) = (d.quantile(0.05), d.quantile(0.95));
        let n = 20_000;
        let h = (b - a) / n as f64;
        let mass: f64 = (0..n)
            .map(|k| d.ln_pdf(a + (k as f64 + 0.5) * h).exp() * h)
            .sum();
        assert!((mass - 0.9).abs() < 1e-4, "{d:?}: mass {mass}");
    }
}

#[test]
fn sample_moments_match() {
    // 40,000 draws: the standard error of the mean is sd/200; allow 5 of them.
    for d in all() {
        let mut rng = item_rng(7, 0, 0);
        let n = 40_000;
        let xs: Vec<f64> = (0..n).map(|_| d.sample(&mut rng)).collect();
        let m = xs.iter().sum::<f64>() / n as f64;
        let sd = (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!(
            (m - d.mean()).abs() < 5.0 * d.sd() / 200.0,
            "{d:?}: mean {m} vs {}",
            d.mean()
        );
        assert!(
            (sd / d.sd() - 1.0).abs() < 0.03,
            "{d:?}: sd {sd} vs {}",
            d.sd()
        );
        let (lo, hi) = d.support();
        assert!(xs.iter().all(|x| *x >= lo && *x <= hi));
    }
}

#[test]
fn invalid_parameters_are_named() {
    let cases = [
        (Dist::Normal { mean: 1.0, sd: 0.0 }, "sd"),
        (
            Dist::Normal {
                mean: 1.0,
                sd: -1.0,
            },
            "sd",
        ),
        (Dist::Uniform { min: 2.0, max: 2.0 }, "min"),
        (
            Dist::LogNormal {
                mu: 0.0,
                sigma: 0.0,
            },
            "sigma",
        ),
        (
            Dist::Triangular {
                min: 0.0,
                mode: 3.0,
                max: 2.0,
            },
            "mode",
        ),
        (
            Dist::TruncNormal {
                mean: 0.0,
                sd: 1.0,
                min: 50.0,
                max: 60.0,
            },
            "bounds",
        ),
        (
            Dist::Uniform {
                min: f64::NAN,
                max: 1.0,
            },
            "finite",
        ),
    ];
    for (d, word) in cases {
        let e = d.validate().unwrap_err();
        assert!(e.to_string().contains(word), "{d:?}: {e}");
    }
}

#[test]
fn toml_form_rejects_unknown_keys() {
    #[derive(serde::Deserialize)]
    struct W {
        x: Dist,
    }
    let w: W = toml::from_str(
        "x = { dist = \"truncnormal\", mean = 3.0, sd = 1.0, min = 1.0, max = 6.0 }",
    )
    .unwrap();
    assert_eq!(
        w.x,
        Dist::TruncNormal {
            mean: 3.0,
            sd: 1.0,
            min: 1.0,
            max: 6.0
        }
    );
    assert!(toml::from_str::<W>("x = { dist = \"normal\", mean = 3.0, sigma = 1.0 }").is_err());
    assert!(toml::from_str::<W>("x = { dist = \"gamma\", k = 3.0 }").is_err());
}

#[test]
fn permutation_is_a_bijection() {
    for n in [1u64, 2, 3, 7, 64, 100, 1000] {
        let mut seen = vec![false; n as usize];
        for i in 0..n {
            let j = permuted_index(i, n, 12345) as usize;
            assert!(!seen[j], "n = {n}: {j} twice");
            seen[j] = true;
        }
    }
}

#[test]
fn latin_hypercube_fills_every_stratum() {
    let n = 50;
    for d in 0..3 {
        let mut hit = vec![0; n];
        for i in 0..n {
            let p = design_point(Design::LatinHypercube, 9, n, i, 3);
            hit[(p[d] * n as f64) as usize] += 1;
        }
        assert!(hit.iter().all(|h| *h == 1), "dimension {d}: {hit:?}");
    }
}

#[test]
fn points_depend_only_on_seed_and_index() {
    for design in [Design::MonteCarlo, Design::LatinHypercube, Design::Sobol] {
        let a = design_point(design, 3, 100, 17, 4);
        let b = design_point(design, 3, 100, 17, 4);
        let c = design_point(design, 4, 100, 17, 4);
        assert_eq!(a, b);
        assert_ne!(a, c, "{design:?}: the seed changes nothing");
        assert!(a.iter().all(|u| *u > 0.0 && *u < 1.0));
    }
}

#[test]
fn sobol_beats_monte_carlo_on_a_smooth_integral() {
    // ∫ x y z over the unit cube = 1/8; scrambled Sobol converges near 1/n, MC as 1/√n.
    let n = 4096;
    let est = |design| {
        (0..n)
            .map(|i| design_point(design, 1, n, i, 3).iter().product::<f64>())
            .sum::<f64>()
            / n as f64
    };
    let e_sobol = (est(Design::Sobol) - 0.125).abs();
    let e_mc = (est(Design::MonteCarlo) - 0.125).abs();
    // MC standard error here: sd(xyz)/√n ≈ 0.14/64 ≈ 2.2e-3.
    assert!(e_sobol < 5e-4, "Sobol error {e_sobol}");
    assert!(e_mc < 1.1e-2, "MC error {e_mc}");
}
