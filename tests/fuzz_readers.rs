//! Byte-mutation fuzzing of every reader of user files, driven by proptest (cargo-fuzz needs a
//! nightly compiler): the ESRI ASCII grid, GeoTIFF, shapefile, GeoJSON, `.gvpart` and TOML
//! readers, each from the seeds in `tests/fuzz/corpus/`.
//!
//! The invariant on any input: no panic (proptest fails on one), no abort, and no single
//! allocation above the memory budget, which this binary states as [`BUDGET_MIB`] through
//! `GRANAVA_MEMORY_MIB` and checks with a counting global allocator.
//!
//! `FUZZ_CASES` sets the mutated inputs per reader (default 48: the short bounded run the test
//! suite makes, a few seconds; CI makes 2,000) and `FUZZ_SEED` their seed (fixed unless set);
//! e.g. `FUZZ_CASES=20000 FUZZ_SEED=random cargo test --release --test fuzz_readers` for a
//! long exploratory one.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::PathBuf;
use std::sync::Once;

use proptest::prelude::*;
use proptest::test_runner::RngSeed;

/// The memory budget stated for the readers in this binary.
const BUDGET_MIB: usize = 256;

/// The system allocator, recording the largest single request of each thread (proptest runs
/// a test's cases on its thread; the tests of this binary run on several).
struct Counting;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn record(size: usize) {
    // `try_with`: a thread being torn down has no slot any more; nothing to record then.
    let _ = LARGEST.try_with(|c| c.set(c.get().max(size)));
}

// SAFETY: every call is forwarded unchanged to `System`; only a counter is updated.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        record(l.size());
        // SAFETY: the caller's contract for `alloc` is passed on as is.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: `p` was allocated by `System` with `l` (see `alloc`).
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        record(l.size());
        // SAFETY: as for `alloc`.
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        record(new);
        // SAFETY: as for `alloc`; `p` and `l` come from this allocator.
        unsafe { System.realloc(p, l, new) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

static BUDGET: Once = Once::new();

/// States the budget before any reader runs (every test calls it first, so the environment
/// is written once, before any thread reads it).
fn stated_budget() {
    LARGEST.with(|c| c.set(0));
    BUDGET.call_once(|| {
        // SAFETY: called once, inside `Once`, before any test thread reads the environment
        // (each test waits here before reading a file).
        unsafe { std::env::set_var("GRANAVA_MEMORY_MIB", BUDGET_MIB.to_string()) };
    });
}

fn assert_within_budget() {
    let largest = LARGEST.with(|c| c.replace(0));
    assert!(
        largest <= BUDGET_MIB << 20,
        "an allocation of {largest} bytes exceeds the budget of {BUDGET_MIB} MiB"
    );
}

fn corpus(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz/corpus")
        .join(name)
}

fn cases() -> u32 {
    std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(48)
}

/// The seed of the mutations: `FUZZ_SEED` (a number, or `random` for a fresh one that
/// proptest prints with any failure), else a fixed one, so that the suite and CI are
/// reproducible and a long random run is a choice.
fn rng_seed() -> RngSeed {
    match std::env::var("FUZZ_SEED").ok().as_deref() {
        Some("random") => RngSeed::Random,
        Some(s) => RngSeed::Fixed(
            s.parse()
                .unwrap_or_else(|_| panic!("FUZZ_SEED={s}: give a whole number or `random`")),
        ),
        None => RngSeed::Fixed(0x0067_7261_6e61_7661),
    }
}

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: cases(),
        rng_seed: rng_seed(),
        failure_persistence: None,
        max_shrink_iters: 200,
        ..ProptestConfig::default()
    }
}

/// One edit of a byte string; positions are fractions of its length (in 1/65536), so that the
/// same edits apply to seeds of any size.
#[derive(Clone, Debug)]
enum Edit {
    Flip(u16, u8),
    Set(u16, u8),
    /// Overwrite with an interesting value (0, 0xff, a u32 near 2³¹, 2³²−1 ...).
    Magic(u16, u8),
    Insert(u16, Vec<u8>),
    Delete(u16, u16),
    Truncate(u16),
    Duplicate(u16, u16),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<u16>(), 0u8..8).prop_map(|(p, b)| Edit::Flip(p, b)),
        (any::<u16>(), any::<u8>()).prop_map(|(p, v)| Edit::Set(p, v)),
        (any::<u16>(), 0u8..6).prop_map(|(p, k)| Edit::Magic(p, k)),
        (any::<u16>(), proptest::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(p, v)| Edit::Insert(p, v)),
        (any::<u16>(), 1u16..512).prop_map(|(p, n)| Edit::Delete(p, n)),
        any::<u16>().prop_map(Edit::Truncate),
        (any::<u16>(), 1u16..256).prop_map(|(p, n)| Edit::Duplicate(p, n)),
    ]
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    proptest::collection::vec(edit(), 1..6)
}

fn at(len: usize, p: u16) -> usize {
    (len as u64 * p as u64 / 65536) as usize
}

fn apply(seed: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for e in edits {
        let n = b.len();
        match e {
            Edit::Flip(p, bit) if n > 0 => b[at(n, *p)] ^= 1 << bit,
            Edit::Set(p, v) if n > 0 => b[at(n, *p)] = *v,
            Edit::Magic(p, k) if n > 0 => {
                let v: &[u8] = match k {
                    0 => &[0, 0, 0, 0],
                    1 => &[0xff, 0xff, 0xff, 0xff],
                    2 => &[0xff, 0xff, 0xff, 0x7f],
                    3 => &[0, 0, 0, 0x80],
                    4 => &[0xff; 8],
                    _ => b"99999999",
                };
                let i = at(n, *p);
                let end = (i + v.len()).min(n);
                b[i..end].copy_from_slice(&v[..end - i]);
            }
            Edit::Insert(p, v) => {
                let i = at(n, *p);
                b.splice(i..i, v.iter().copied());
            }
            Edit::Delete(p, k) if n > 0 => {
                let i = at(n, *p);
                let end = (i + *k as usize).min(n);
                b.drain(i..end);
            }
            Edit::Truncate(p) => b.truncate(at(n, *p)),
            Edit::Duplicate(p, k) if n > 0 => {
                let i = at(n, *p);
                let end = (i + *k as usize).min(n);
                let chunk = b[i..end].to_vec();
                b.splice(end..end, chunk);
            }
            _ => {}
        }
    }
    b
}

/// Writes the mutated `bytes` as `name` into a fresh folder, with the unmutated sidecars of
/// the seed beside it; returns the folder (kept alive by the caller) and the file.
fn write_case(
    seed: &str,
    name: &str,
    bytes: &[u8],
    sidecars: &[&str],
) -> (tempfile::TempDir, PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join(name);
    std::fs::write(&p, bytes).unwrap();
    for ext in sidecars {
        let from = corpus(seed).with_extension(ext);
        std::fs::copy(&from, p.with_extension(ext)).unwrap();
    }
    (d, p)
}

fn seed(name: &str) -> Vec<u8> {
    std::fs::read(corpus(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// The message of a reader's result must be non-empty when it fails: a refusal, not silence.
fn check<T, E: std::fmt::Display>(r: Result<T, E>) {
    if let Err(e) = r {
        assert!(!e.to_string().trim().is_empty());
    }
    assert_within_budget();
}

#[test]
fn the_seeds_read_cleanly() {
    stated_budget();
    granava::io::read_dem(&corpus("grid.asc")).unwrap();
    granava::io::read_dem(&corpus("grid.tif")).unwrap();
    granava::io::read_polygons(&corpus("release.shp"), None).unwrap();
    granava::io::read_polygons(&corpus("outline.geojson"), None).unwrap();
    granava::hazard::accum::decode(&seed("part.gvpart")).unwrap();
    let scene = corpus("scene.toml");
    granava::config::read_scene_file(&scene, &[])
        .unwrap()
        .resolve(&scene)
        .unwrap();
    assert_within_budget();
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn ascii_grids(e in edits()) {
        stated_budget();
        let (_d, p) = write_case("grid.asc", "grid.asc", &apply(&seed("grid.asc"), &e), &[]);
        check(granava::io::read_dem(&p));
    }

    #[test]
    fn geotiffs(e in edits()) {
        stated_budget();
        let (_d, p) = write_case("grid.tif", "grid.tif", &apply(&seed("grid.tif"), &e), &[]);
        check(granava::io::read_dem(&p));
    }

    #[test]
    fn shapefiles(e in edits(), which in 0usize..2) {
        stated_budget();
        // The geometry (.shp) or the index (.shx), the other sidecars intact.
        let (name, side): (&str, &[&str]) = if which == 0 {
            ("release.shp", &["shx", "dbf"])
        } else {
            ("release.shx", &["shp", "dbf"])
        };
        let (_d, p) = write_case("release.shp", name, &apply(&seed(name), &e), side);
        let shp = p.with_extension("shp");
        check(granava::io::read_polygons(&shp, None));
        check(granava::io::read_lines(&shp));
    }

    #[test]
    fn geojson(e in edits()) {
        stated_budget();
        let (_d, p) = write_case("outline.geojson", "o.geojson", &apply(&seed("outline.geojson"), &e), &[]);
        check(granava::io::read_polygons(&p, None));
        check(granava::io::read_lines(&p));
    }

    #[test]
    fn partial_files(e in edits()) {
        stated_budget();
        check(granava::hazard::accum::decode(&apply(&seed("part.gvpart"), &e)));
    }

    #[test]
    fn scene_toml(e in edits()) {
        stated_budget();
        let (_d, p) = write_case("scene.toml", "scene.toml", &apply(&seed("scene.toml"), &e), &[]);
        // Reading and resolving (a synthetic terrain of any size the edits make): no run.
        if let Ok(sf) = granava::config::read_scene_file(&p, &[]) {
            check(sf.resolve(&p));
        }
        check(granava::io::read_toml::<granava::hazard::EnsembleFile>(&p, "ensemble file"));
        assert_within_budget();
    }
}
