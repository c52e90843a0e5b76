//! The integration tests, one module per capability (`tests/<capability>.rs`), in one test
//! binary: each binary links the whole of granava, so one instead of thirty-odd saves most of
//! the suite's link time, and libtest balances all the tests over the cores at once.
//! `tests/fuzz_readers.rs` stays a binary of its own: it installs a counting global allocator
//! and sets the memory budget in its environment.
//!
//! One capability: `cargo test --release --test integration cli_run::`.

mod common;

mod architecture;
mod bayes;
mod calibrate;
mod cli_run;
mod cliffs;
mod config_errors;
mod coverage;
mod evaluate;
mod gis;
mod gis_outputs;
mod granular;
mod granular_calibration;
mod hazard;
mod hazard_uncertainty;
mod io_bad_input;
mod metrics;
mod model_error;
mod no_silent;
mod oblique;
mod obstacles;
mod properties;
mod python;
mod real_terrain;
mod release_inputs;
mod sampling;
mod site;
mod slurm;
mod solver_errors;
mod solver_paths;
mod stop_rule;
mod verification;
mod verify_cmd;
