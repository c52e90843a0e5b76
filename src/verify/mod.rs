//! Verification against closed-form solutions: the cases (`cases`: exact solutions, scene
//! builders, error norms, physical checks) and `granava verify` (`suite`: every case at a
//! ladder of resolutions, `verify.csv`, the speed–accuracy chart, the verdicts).

mod cases;
pub mod suite;

pub use cases::*;
