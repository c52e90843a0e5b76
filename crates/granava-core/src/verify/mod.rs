//! Verification against closed-form solutions (`cases`: exact solutions, scene builders, error
//! norms, physical checks). `granava verify`, the suite that runs them, is
//! `granava_studies::verify::suite`.

mod cases;

pub use cases::*;
