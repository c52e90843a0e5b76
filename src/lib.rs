//! granava: granular dense-snow avalanche simulation, calibration and hazard maps.
pub mod io;
pub mod physics;
pub mod plot;
pub mod scene;
pub mod solver;
pub mod terrain;
pub mod verify;
