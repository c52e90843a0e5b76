//! The chart of docs/granular-model.md: the granular law's effective basal friction μ_b against
//! the slope-parallel speed U, in both forms (`regularised`, `paper`), at three slopes, for the
//! dry parameters of the paper (φ′ = 0.04, δ = 2°) and a slope-normal depth of 2.5 m.
//!
//! `cargo run --release --example friction_chart [OUT.png]` (default
//! docs/img/granular-mu-vs-speed.png); prints the figures the docs quote.

use granava::physics::BasalState;
use granava::physics::granular::{GranularParams, ResistanceForm};
use granava::plot::{Curve, XySpec, xy_png};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "docs/img/granular-mu-vs-speed.png".into());
    let h = 2.5;
    let speeds: Vec<f64> = (1..=300).map(|k| 0.5 * k as f64).collect();
    let slopes = [30.0f64, 40.0, 45.0];
    let forms = [
        (ResistanceForm::Regularised, "regularised"),
        (ResistanceForm::Paper, "paper"),
    ];
    let mut ys = Vec::new();
    let mut labels = Vec::new();
    for (form, name) in forms {
        let law = GranularParams {
            form,
            ..Default::default()
        }
        .law();
        for deg in slopes {
            let t = deg.to_radians();
            let mu: Vec<f64> = speeds
                .iter()
                .map(|u| {
                    law.mu(&BasalState {
                        h,
                        speed: *u,
                        cos_theta: t.cos(),
                        tan_theta: t.tan(),
                        c1: 0.0,
                        k_sum: None,
                    })
                })
                .collect();
            let u_eq = law.uniform_speed(t, h, 0.0);
            let at = |u: f64| mu[((u / 0.5).round() as usize).saturating_sub(1)];
            println!(
                "{name} {deg}°: U_eq {u_eq:.1} m/s; μ_b at 10, 30, 60 m/s: {:.3}, {:.3}, {:.3}",
                at(10.0),
                at(30.0),
                at(60.0)
            );
            ys.push(mu);
            labels.push(format!("{name}, {deg}° (U_eq {u_eq:.0} m/s)"));
        }
    }
    let curves: Vec<Curve> = ys
        .iter()
        .zip(&labels)
        .map(|(y, l)| Curve {
            label: l,
            x: &speeds,
            y,
        })
        .collect();
    xy_png(
        std::path::Path::new(&out),
        &XySpec {
            title: "Granular law, dry parameters, h = 2.5 m: μ_b against U",
            x_label: "slope-parallel speed U (m/s)",
            y_label: "effective basal friction μ_b",
            log_x: false,
            log_y: true,
            curves: &curves,
        },
    )?;
    println!("wrote {out}");
    Ok(())
}
