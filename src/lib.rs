//! granava: granular dense-snow avalanche simulation, calibration and hazard maps.
pub mod io;
pub mod plot;
pub mod terrain;
