//! Physical laws as pure functions of local state. Knows nothing of grids or files.
pub mod friction;
pub mod granular;
pub mod processes;

pub use friction::{BasalState, Friction, FrictionLaw};

/// Gravitational acceleration (m/s²).
pub const G: f64 = 9.81;
