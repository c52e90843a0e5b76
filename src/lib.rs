//! granava: granular dense-snow avalanche simulation, calibration and hazard maps.
//!
//! The library crates' modules under their old paths (`granava::io`, `granava::solver`, ...),
//! and the command line (`cli`).
// Validation is written `!(x > 0.0)` on purpose: the negated form also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
pub use granava_core::{
    VERSION_LINE, cpu, diagnostics, measure, metrics, numfmt, physics, sampling, scene, solver,
    terrain,
};
pub use granava_files::{config, io, plot};
pub use granava_studies::{calibrate, coverage, hazard, import, resolution, site, verify};

pub mod cli;
