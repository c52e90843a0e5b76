//! granava-core: the computing layers of granava (terrain, friction laws, the resolved scene,
//! the solver, measures and metrics of an outcome, sampling, diagnostics, number formats, the
//! processor check) and the closed-form verification cases. No file I/O.
// Validation is written `!(x > 0.0)` on purpose: the negated form also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
pub mod cpu;
pub mod diagnostics;
pub mod measure;
pub mod metrics;
pub mod numfmt;
pub mod physics;
pub mod sampling;
pub mod scene;
pub mod solver;
pub mod terrain;
pub mod verify;

/// "granava X.Y.Z": written into every result so that it can be reproduced.
pub const VERSION_LINE: &str = concat!("granava ", env!("CARGO_PKG_VERSION"));
