//! Verification against closed-form solutions: the cases (`granava_core::verify`, re-exported
//! here: exact solutions, scene builders, error norms, physical checks) and `granava verify`
//! (`suite`: every case at a ladder of resolutions, `verify.csv`, the speed–accuracy chart, the
//! verdicts).

pub mod suite;

pub use granava_core::verify::*;
