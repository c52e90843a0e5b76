//! Physical laws as pure functions of local state. Knows nothing of grids or files.
//!
//! Imports run one way: `basal` (the `FrictionLaw` trait, `BasalState`, `G`) and `select` (max
//! and min without std's NaN handling, for the hot loops) import nothing; each law (`coulomb`,
//! `voellmy`, `granular`, `samosat`) imports only `basal` and `select` (and `param`, for its
//! checks; `samosat_params`, samosAT's scene keys, imports `samosat` and `param`); `friction` (the law a scene names)
//! imports the laws; `processes` imports `granular`; `resistance` (the forest's drag) imports
//! nothing.
pub mod basal;
pub mod coulomb;
pub mod friction;
pub mod granular;
pub mod param;
pub mod processes;
pub mod resistance;
pub mod samosat;
pub mod samosat_params;
pub mod select;
pub mod voellmy;

pub use basal::{BasalLanes, BasalState, FrictionLaw, G};
pub use friction::Friction;
pub use param::ParamError;
pub use samosat_params::{Samosat, SamosatParams, SamosatSet, SamosatVariant};
