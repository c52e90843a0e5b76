use granava::scene::Order;
use granava::solver::{RunOptions, run};
use granava::verify::{DamBreak, errors};

#[test]
fn scratch() {
    let db = DamBreak::standard();
    for order in [Order::First, Order::Second] {
        for dx in [2.0, 1.0, 0.5, 0.25] {
            let t = 5.0;
            let (sc, xis) = db.scene(dx, 3, order, t);
            let st = std::time::Instant::now();
            let out = run(&sc, &RunOptions::default(), &mut ()).unwrap();
            let nx = sc.dem.geom.ncols;
            let (lo, hi) = db.window(t);
            let (mut num, mut ex) = (vec![], vec![]);
            for (i, xi) in xis.iter().enumerate() {
                if *xi >= lo && *xi <= hi {
                    num.push(out.final_depth[nx + i]);
                    ex.push(db.depth(*xi, t));
                }
            }
            let e = errors(&num, &ex);
            println!(
                "{order:?} dx={dx} L2={:.4} L1={:.4} steps={} t={:.3} wall={:?} mass={:e}",
                e.rel_l2,
                e.rel_l1,
                out.steps,
                out.simulated_time_s,
                st.elapsed(),
                out.budget.rel_error()
            );
        }
    }
}
