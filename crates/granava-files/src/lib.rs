//! granava-files: granava's file layer: raster, vector and TOML formats and atomic writes
//! (`io`), scene files (`config`), figures (`plot`).
// Validation is written `!(x > 0.0)` on purpose: the negated form also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
pub mod config;
pub mod io;
pub mod plot;
