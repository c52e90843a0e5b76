//! granava: granular dense-snow avalanche simulation, calibration and hazard maps.
pub mod cli;
pub mod config;
pub mod io;
pub mod observe;
pub mod physics;
pub mod plot;
pub mod scene;
pub mod solver;
pub mod terrain;
pub mod verify;
