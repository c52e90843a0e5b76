//! A run that goes wrong stops with an error that names the cell, its position and the time;
//! it never hands back NaN.

use granava::physics::Friction;
use granava::scene::Order;
use granava::solver::{RunOptions, SolverError, run};
use granava::verify::{DamBreak, scene_on};

#[test]
fn non_finite_state_is_caught_and_located() {
    // A friction law evaluating to NaN (the scene is built directly, bypassing validation).
    let (mut sc, _) = DamBreak::standard().scene(1.0, 3, Order::Second, 2.0);
    sc.friction = Friction::Voellmy {
        mu: 0.2,
        xi: f64::NAN,
    };
    match run(&sc, &RunOptions::default(), &mut ()) {
        Err(e @ SolverError::NonFinite { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("column") && msg.contains("row") && msg.contains("t = "),
                "{msg}"
            );
        }
        other => panic!("expected a non-finite error, got {other:?}"),
    }
}

#[test]
fn diverging_speed_is_reported_with_its_cell() {
    let (sc, _) = DamBreak::standard().scene(1.0, 3, Order::First, 5.0);
    let mut sc = scene_on(sc.dem, sc.release_depth, sc.friction, Order::First, 5.0);
    sc.numerics.max_speed_m_s = 2.0;
    match run(&sc, &RunOptions::default(), &mut ()) {
        Err(SolverError::Diverged {
            speed, limit, t, x, ..
        }) => {
            assert!(speed > limit && limit == 2.0 && t > 0.0 && x.is_finite());
        }
        other => panic!("expected divergence, got {other:?}"),
    }
}
