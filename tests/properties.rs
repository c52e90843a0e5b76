//! Property tests (proptest): the raster readers give back what the writers wrote and never
//! panic on damaged input, the vector reader never panics on damaged GeoJSON, and the slope
//! metric obeys its identities on any plane.

use std::path::Path;

use granava::io::{RasterFormat, ascii, read_raster, vector, write_raster};
use granava::physics::G;
use granava::solver::metric::{INTERIOR, Metric};
use granava::terrain::{GridGeom, Raster};
use proptest::prelude::*;
use proptest::test_runner::RngSeed;

/// A small raster with finite values and some NaN (no data) cells.
fn raster() -> impl Strategy<Value = Raster<f64>> {
    (
        1usize..7,
        1usize..7,
        -1e6f64..1e6,
        -1e6f64..1e6,
        0.1f64..100.0,
    )
        .prop_flat_map(|(nx, ny, x0, y0, cell)| {
            let value = prop_oneof![
                9 => -5000.0f64..9000.0,
                1 => Just(f64::NAN),
            ];
            proptest::collection::vec(value, nx * ny).prop_map(move |data| Raster {
                geom: GridGeom::new(nx, ny, x0, y0, cell),
                data,
            })
        })
}

/// Equal values, NaN for NaN; `f32` when the format stores single precision.
fn same_values(a: &Raster<f64>, b: &Raster<f64>, f32: bool) -> bool {
    a.data.iter().zip(&b.data).all(|(&x, &y)| {
        let x = if f32 { x as f32 as f64 } else { x };
        (x.is_nan() && y.is_nan()) || x == y
    })
}

/// A fixed seed, so that a failure in CI is the same failure on a developer's machine
/// (`tests/fuzz_readers.rs` has `FUZZ_SEED` for exploratory runs of the readers).
fn config() -> ProptestConfig {
    ProptestConfig {
        cases: 64,
        failure_persistence: None,
        rng_seed: RngSeed::Fixed(20_261_217),
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(config())]

    /// Writing then reading gives the same grid and the same values: bit for bit in ASCII (the
    /// shortest round-trip form), rounded to f32 in GeoTIFF (the output rasters are f32).
    #[test]
    fn rasters_round_trip(r in raster(), tiff in any::<bool>()) {
        let dir = tempfile::tempdir().unwrap();
        let fmt = if tiff { RasterFormat::GeoTiff } else { RasterFormat::Ascii };
        let path = dir.path().join(format!("r.{}", fmt.extension()));
        write_raster(&path, &r, fmt).unwrap();
        let back = read_raster(&path).unwrap();
        prop_assert!(back.geom.same_grid(&r.geom), "{:?} vs {:?}", back.geom, r.geom);
        prop_assert_eq!(back.geom.ncols, r.geom.ncols);
        prop_assert_eq!(back.geom.nrows, r.geom.nrows);
        prop_assert!(same_values(&r, &back, tiff));
    }

    /// A damaged ASCII grid (bytes cut, replaced or inserted) is read or refused with an error
    /// that names the file, never a panic; what is read has one value per cell.
    #[test]
    fn damaged_ascii_grids_are_read_or_refused(
        r in raster(),
        edits in proptest::collection::vec((any::<prop::sample::Index>(), 0u8..3, any::<u8>()), 1..6),
    ) {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.asc");
        ascii::write_ascii(&good, &r).unwrap();
        let mut bytes = std::fs::read(&good).unwrap();
        for (at, kind, b) in edits {
            let k = at.index(bytes.len().max(1));
            match kind {
                0 if !bytes.is_empty() => { bytes.remove(k.min(bytes.len() - 1)); }
                1 if !bytes.is_empty() => { let n = bytes.len(); bytes[k.min(n - 1)] = b; }
                _ => bytes.insert(k.min(bytes.len()), b),
            }
        }
        let text = String::from_utf8_lossy(&bytes);
        let path = Path::new("damaged.asc");
        match ascii::parse_ascii(&text, path) {
            Ok(g) => prop_assert_eq!(g.data.len(), g.geom.ncols * g.geom.nrows),
            Err(e) => prop_assert!(e.to_string().contains("damaged.asc"), "{e}"),
        }
    }

    /// Damaged GeoJSON is read or refused with an error naming the file, never a panic.
    #[test]
    fn damaged_geojson_is_read_or_refused(
        cut in 0usize..400,
        flip in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..4),
    ) {
        let good = r#"{"type":"FeatureCollection","features":[{"type":"Feature","properties":{"h":1.5},
            "geometry":{"type":"Polygon","coordinates":[[[0,0],[100,0],[100,80],[0,80],[0,0]]]}}]}"#;
        let mut bytes = good.as_bytes().to_vec();
        bytes.truncate(cut.min(bytes.len()));
        for (at, b) in flip {
            if !bytes.is_empty() {
                let k = at.index(bytes.len());
                bytes[k] = b;
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("areas.geojson");
        std::fs::write(&path, &bytes).unwrap();
        if let Err(e) = vector::read_polygons(&path, Some("h")) {
            prop_assert!(e.to_string().contains("areas.geojson"), "{e}");
        }
    }

    /// On a plane z = a x + b y (any slope up to ~60° along either axis) the metric is exact in
    /// every cell: cos θ = (1 + a² + b²)^−½, tan θ = |∇z|, the tensor K = g c² (I − c² ∇z∇zᵀ)
    /// (k_x = g c² (1 − c² a²), k_y = g c² (1 − c² b²), k_xy = −g c⁴ a b) with K (1 + |∇z|²) ∇z
    /// = g c² ∇z, the exact driving; on every interior face the normal coefficient is
    /// g c² (1 − c² s²), the stretch 1 + |∇z|², and the face's pressure times the stretch plus
    /// the cell's cross term gives that driving; and the speed along the fall line is
    /// √(1 + |∇z|²) times its horizontal part.
    #[test]
    fn metric_identities_on_planes(a in -1.7f64..1.7, b in -1.7f64..1.7, cell in 1.0f64..20.0) {
        let (nx, ny) = (6, 5);
        let geom = GridGeom::new(nx, ny, 0.0, 0.0, cell);
        let mut dem = Raster::filled(geom.clone(), 0.0);
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = geom.center(i, j);
                dem.set(i, j, 1000.0 + a * x + b * y);
            }
        }
        let m = Metric::new(&dem);
        let c2 = 1.0 / (1.0 + a * a + b * b);
        let tol = 1e-12;
        for c in 0..nx * ny {
            prop_assert!((m.cos[c] - c2.sqrt()).abs() < tol);
            prop_assert!((m.tan[c] - (a * a + b * b).sqrt()).abs() < 1e-9);
            prop_assert!((m.kx[c] - G * c2 * (1.0 - c2 * a * a)).abs() < 1e-10);
            prop_assert!((m.ky[c] - G * c2 * (1.0 - c2 * b * b)).abs() < 1e-10);
            prop_assert!((m.kxy[c] + G * c2 * c2 * a * b).abs() < 1e-10);
            let q = 1.0 + a * a + b * b;
            prop_assert!(((m.kx[c] * a + m.kxy[c] * b) * q - G * c2 * a).abs() < 1e-9);
            prop_assert!(((m.kxy[c] * a + m.ky[c] * b) * q - G * c2 * b).abs() < 1e-9);
            let fall = m.speed_ratio(c, a, b);
            prop_assert!((fall - (1.0 + a * a + b * b).sqrt()).abs() < 1e-9);
            // Across the fall line the surface is level: no stretch of the speed.
            prop_assert!((m.speed_ratio(c, -b, a) - 1.0).abs() < 1e-9);
        }
        let q = 1.0 + a * a + b * b;
        for j in 0..ny {
            for i in 1..nx {
                let f = j * (nx + 1) + i;
                prop_assert_eq!(m.fx.kind[f], INTERIOR);
                prop_assert!((m.fx.k[f] - G * c2 * (1.0 - c2 * a * a)).abs() < 1e-10);
                prop_assert!((m.fx.stretch[f] - q).abs() < 1e-9 * q);
                let dz = dem.get(i, j) - dem.get(i - 1, j);
                let driving = m.fx.k[f] * m.fx.stretch[f] * dz / cell
                    + m.kxy[j * nx + i] * m.fx.stretch[f] * b;
                prop_assert!((driving - G * c2 * a).abs() < 1e-9 * (1.0 + a.abs()), "{driving} vs {}", G * c2 * a);
            }
        }
        for j in 1..ny {
            for i in 0..nx {
                let f = j * nx + i;
                prop_assert_eq!(m.fy.kind[f], INTERIOR);
                prop_assert!((m.fy.k[f] - G * c2 * (1.0 - c2 * b * b)).abs() < 1e-10);
                prop_assert!((m.fy.stretch[f] - q).abs() < 1e-9 * q);
            }
        }
    }
}
