//! granava: granular dense-snow avalanche simulation, calibration and hazard maps.
// Validation is written `!(x > 0.0)` on purpose: the negated form also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
pub mod calibrate;
pub mod cli;
pub mod config;
pub mod coverage;
pub mod cpu;
pub mod diagnostics;
pub mod hazard;
pub mod import;
pub mod io;
pub mod measure;
pub mod metrics;
pub mod numfmt;
pub mod physics;
pub mod plot;
pub mod resolution;
pub mod sampling;
pub mod scene;
pub mod site;
pub mod solver;
pub mod terrain;
pub mod verify;

/// "granava X.Y.Z": written into every result so that it can be reproduced.
pub const VERSION_LINE: &str = concat!("granava ", env!("CARGO_PKG_VERSION"));
