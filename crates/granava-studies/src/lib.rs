//! granava-studies: granava's studies: calibration, coverage, hazard maps and their evaluation,
//! observation sites, resolution ladders, the verification suite, the AvaFrame import.
// Validation is written `!(x > 0.0)` on purpose: the negated form also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
pub mod calibrate;
pub mod coverage;
pub mod hazard;
pub mod import;
pub mod resolution;
pub mod site;
pub mod verify;
