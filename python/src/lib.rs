//! The native module `granava._granava`: granava's run, calibrate and hazard called in
//! process (never the binary), with granava's errors as `granava.GranavaError`. The
//! pure-Python layer (`granava/__init__.py`) shapes what these return into result objects.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::Duration;

use granava::cli::{CalibrateArgs, Cli, Cmd, HazardArgs, WriteOptions};
use granava::config::{self, SceneFile};
use granava::io::interrupt;
use granava::scene::Scene;
use granava::solver::Outcome;
use numpy::PyArray2;
use numpy::ndarray::Array2;
use pyo3::create_exception;
use pyo3::exceptions::{PyKeyboardInterrupt, PyRuntimeError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

create_exception!(
    _granava,
    GranavaError,
    PyRuntimeError,
    "An error of granava: its message names the file, key and fix, as the command line's does."
);

/// granava's error as the command line prints it (less its `error: ` prefix): the message,
/// then each cause on a line of its own.
fn to_py(e: anyhow::Error) -> PyErr {
    let mut msg = e.to_string();
    for cause in e.chain().skip(1) {
        msg.push_str(&format!("\n  caused by: {cause}"));
    }
    GranavaError::new_err(msg)
}

/// Runs `f`, turning a panic into an error: a panic must not unwind into Python (pyo3 would
/// raise `PanicException`, a BaseException that `except Exception` does not catch).
fn guarded<T>(f: impl FnOnce() -> anyhow::Result<T>) -> anyhow::Result<T> {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|p| {
        let what = p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "no message".into());
        Err(anyhow::anyhow!(
            "internal error in granava (a bug: please report it with the scene): {what}"
        ))
    })
}

/// Runs granava's work `f` on a thread of its own with the GIL released, while this thread
/// looks for Python's signals every 50 ms, so that Ctrl-C is not held back until the work
/// ends. At an interruption granava is asked to stop as the command line's Ctrl-C asks: a
/// hazard ensemble finishes the members under way, writes its checkpoint and returns, and
/// `KeyboardInterrupt` carries what it kept; work that cannot stop part-way (a run, a
/// calibration) says so, finishes, and then raises `KeyboardInterrupt`, its files complete.
fn blocking<T: Send>(py: Python<'_>, f: impl FnOnce() -> anyhow::Result<T> + Send) -> PyResult<T> {
    let mut interrupted: Option<PyErr> = None;
    let result = py.detach(|| {
        std::thread::scope(|s| {
            let worker = s.spawn(|| guarded(f));
            while !worker.is_finished() {
                std::thread::sleep(Duration::from_millis(50));
                if interrupted.is_none()
                    && let Err(e) = Python::attach(|py| py.check_signals())
                {
                    interrupt::request();
                    eprintln!(
                        "granava: interrupted; stopping at the next safe point (a run or a calibration cannot stop part-way: it finishes first)"
                    );
                    interrupted = Some(e);
                }
            }
            worker.join().unwrap_or_else(|_| {
                Err(anyhow::anyhow!("internal error in granava: its worker thread failed"))
            })
        })
    });
    interrupt::clear();
    match (interrupted, result) {
        (None, r) => r.map_err(to_py),
        (Some(_), Err(e)) if e.downcast_ref::<interrupt::Interrupted>().is_some() => {
            Err(PyKeyboardInterrupt::new_err(e.to_string()))
        }
        (Some(_), Err(e)) => Err(to_py(e)),
        (Some(signal), Ok(_)) => Err(signal),
    }
}

/// A Python value as the TOML value an override sets; `key` names it in the error.
fn toml_value(key: &str, v: &Bound<'_, PyAny>) -> PyResult<toml::Value> {
    // bool before int: Python's True is an int too.
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        return match v.extract::<i64>() {
            Ok(i) => Ok(toml::Value::Integer(i)),
            Err(_) => Err(GranavaError::new_err(format!(
                "overrides: `{key}` = {v}: an integer beyond the 64-bit range TOML holds"
            ))),
        };
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let items = v
            .try_iter()?
            .map(|x| toml_value(key, &x?))
            .collect::<PyResult<Vec<_>>>()?;
        return Ok(toml::Value::Array(items));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        let mut t = toml::Table::new();
        for (k, x) in d.iter() {
            let k: String = k.extract().map_err(|_| {
                GranavaError::new_err(format!(
                    "overrides: `{key}`: a table's keys must be strings"
                ))
            })?;
            let sub = format!("{key}.{k}");
            t.insert(k, toml_value(&sub, &x)?);
        }
        return Ok(toml::Value::Table(t));
    }
    let ty = v
        .get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into());
    Err(GranavaError::new_err(format!(
        "overrides: `{key}`: a value of type {ty} cannot be set; give a number, string, bool, list or dict (for a numpy scalar, float(x))"
    )))
}

/// The overrides: a dict `{"friction.mu": 0.3}` or an iterable of the command line's
/// `"friction.mu=0.3"` strings (read as `--set` reads them).
fn overrides(o: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<(String, toml::Value)>> {
    let Some(o) = o.filter(|o| !o.is_none()) else {
        return Ok(Vec::new());
    };
    if let Ok(d) = o.cast::<PyDict>() {
        let mut v = Vec::with_capacity(d.len());
        for (k, x) in d.iter() {
            let k: String = k.extract().map_err(|_| {
                GranavaError::new_err(
                    "overrides: each key must be a dotted string such as \"friction.mu\"",
                )
            })?;
            let value = toml_value(&k, &x)?;
            v.push((k, value));
        }
        return Ok(v);
    }
    let mut v = Vec::new();
    for s in o.try_iter().map_err(|_| {
        GranavaError::new_err(
            "overrides: give a dict {\"friction.mu\": 0.3} or a list of \"friction.mu=0.3\" strings",
        )
    })? {
        let s: String = s?.extract().map_err(|_| {
            GranavaError::new_err("overrides: each item of a list must be a \"key=value\" string")
        })?;
        v.push(config::parse_override(&s).map_err(|e| GranavaError::new_err(e.to_string()))?);
    }
    Ok(v)
}

/// A field of the grid as a north-up 2-D array (row 0 at the north, as GDAL and rasterio
/// read a raster), NaN outside the DEM: what the written raster holds. granava's rows run
/// from the south.
fn north_up(scene: &Scene, v: &[f64]) -> anyhow::Result<Array2<f64>> {
    let g = &scene.dem.geom;
    let (nx, ny) = (g.ncols, g.nrows);
    anyhow::ensure!(
        v.len() == nx * ny && scene.dem.data.len() == nx * ny,
        "internal error in granava: a field of {} values on a grid of {nx} × {ny} cells",
        v.len()
    );
    let mut out = Vec::with_capacity(nx * ny);
    for j in (0..ny).rev() {
        let row = &v[j * nx..(j + 1) * nx];
        let z = &scene.dem.data[j * nx..(j + 1) * nx];
        out.extend(
            row.iter()
                .zip(z)
                .map(|(x, z)| if z.is_finite() { *x } else { f64::NAN }),
        );
    }
    Ok(Array2::from_shape_vec((ny, nx), out)?)
}

/// What a run hands back to the Python layer, built without the GIL.
struct RunOut {
    fields: Vec<(&'static str, Array2<f64>)>,
    transform: [f64; 6],
    crs_wkt: Option<String>,
    epsg: Option<u32>,
    summary_json: String,
    series_json: String,
}

fn run_scene(
    scene_path: &Path,
    ov: &[(String, toml::Value)],
    out: Option<&Path>,
    quiet: bool,
    force: bool,
) -> anyhow::Result<RunOut> {
    granava::io::budget::stated_budget_mib().map_err(anyhow::Error::msg)?;
    let sf: SceneFile = config::read_scene_file(scene_path, ov)?;
    let scenarios = sf.release_scenarios(scene_path)?;
    if scenarios.len() > 1 && sf.release.scenario.is_none() {
        let names: Vec<&str> = scenarios.iter().map(|s| s.name.as_str()).collect();
        anyhow::bail!(
            "{}: {} release scenarios ({}); run one at a time with overrides={{\"release.scenario\": NAME}} (the command line runs each into a folder of its own)",
            scene_path.display(),
            scenarios.len(),
            names.join(", ")
        );
    }
    let (scene, warnings) = sf.resolve_with_warnings(scene_path)?;
    // On a worker of the pool, as the command line runs it, so that the solver's parallel
    // passes share their rows with this thread.
    let (summary, outcome): (granava::cli::Summary, Outcome) = match out {
        Some(dir) => {
            let mut se = std::io::stderr().lock();
            for w in &warnings {
                use std::io::Write as _;
                let _ = writeln!(se, "warning: {w}");
            }
            drop(se);
            let inputs = sf.input_digests()?;
            let opts = WriteOptions {
                profile: false,
                quiet,
                force,
                inputs: &inputs,
                warnings: &warnings,
                scene_file: scene_path,
            };
            rayon::scope(|_| granava::cli::run_and_write_outcome(&sf, &scene, dir, &opts))?
        }
        None => {
            let (o, s) =
                rayon::scope(|_| granava::cli::simulate(&sf, &scene, false, quiet, &warnings))?;
            (s, o)
        }
    };
    let g = &scene.dem.geom;
    let mut fields = vec![
        ("peak_depth_m", north_up(&scene, &outcome.peak_depth)?),
        ("peak_speed_m_s", north_up(&scene, &outcome.peak_speed)?),
        (
            "peak_pressure_kpa",
            north_up(&scene, &outcome.peak_pressure_kpa)?,
        ),
        ("deposit_depth_m", north_up(&scene, &outcome.final_depth)?),
        ("arrival_time_s", north_up(&scene, &outcome.arrival_s)?),
        ("elevation_m", north_up(&scene, &scene.dem.data)?),
    ];
    if scene.flocculates() {
        fields.push(("peak_c1", north_up(&scene, &outcome.peak_c1)?));
        fields.push(("final_c1", north_up(&scene, &outcome.final_c1)?));
    }
    if scene.erodes() {
        fields.push(("eroded_depth_m", north_up(&scene, &outcome.eroded_depth)?));
    }
    Ok(RunOut {
        fields,
        transform: [g.x_min, g.cell, 0.0, g.y_max(), 0.0, -g.cell],
        crs_wkt: g.crs_wkt.clone(),
        epsg: g.crs_wkt.as_deref().and_then(granava::io::epsg_of),
        summary_json: serde_json::to_string(&summary)?,
        series_json: serde_json::to_string(&outcome.series)?,
    })
}

/// Runs the scene file `scene` (with `overrides`) and returns a dict of its fields (north-up
/// float64 arrays), `transform` (GDAL's six numbers), `crs` (WKT or None), `epsg`, and the
/// summary and time series as JSON text. With `out`, also writes every file `granava run`
/// writes there.
#[pyfunction]
#[pyo3(signature = (scene, overrides=None, out=None, quiet=true, force=false))]
fn run<'py>(
    py: Python<'py>,
    scene: PathBuf,
    overrides: Option<&Bound<'py, PyAny>>,
    out: Option<PathBuf>,
    quiet: bool,
    force: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let ov = self::overrides(overrides)?;
    let r = blocking(py, || run_scene(&scene, &ov, out.as_deref(), quiet, force))?;
    let d = PyDict::new(py);
    let fields = PyDict::new(py);
    for (name, a) in r.fields {
        fields.set_item(name, PyArray2::from_owned_array(py, a))?;
    }
    d.set_item("fields", fields)?;
    d.set_item("transform", PyTuple::new(py, r.transform)?)?;
    d.set_item("crs", r.crs_wkt)?;
    d.set_item("epsg", r.epsg)?;
    d.set_item("summary_json", r.summary_json)?;
    d.set_item("series_json", r.series_json)?;
    Ok(d)
}

/// Runs a command of the command line in process: the same checks, files and messages.
fn command(py: Python<'_>, cmd: Cmd, quiet: bool, force: bool) -> PyResult<()> {
    let cli = Cli {
        threads: None,
        quiet,
        force,
        cmd,
    };
    blocking(py, || granava::cli::main_with(cli))
}

/// `granava calibrate CALIB --out OUT`.
#[pyfunction]
#[pyo3(signature = (calib, out, max_evaluations=None, resume=false, quiet=true, force=false))]
fn calibrate(
    py: Python<'_>,
    calib: PathBuf,
    out: PathBuf,
    max_evaluations: Option<usize>,
    resume: bool,
    quiet: bool,
    force: bool,
) -> PyResult<()> {
    let a = CalibrateArgs {
        calib,
        out,
        max_evaluations,
        resume,
    };
    command(py, Cmd::Calibrate(a), quiet, force)
}

/// `granava hazard ENSEMBLE --out OUT`.
#[pyfunction]
#[pyo3(signature = (ensemble, out, members=None, resume=false, accept_misfit=false, quiet=true, force=false))]
#[allow(clippy::too_many_arguments)]
fn hazard(
    py: Python<'_>,
    ensemble: PathBuf,
    out: PathBuf,
    members: Option<usize>,
    resume: bool,
    accept_misfit: bool,
    quiet: bool,
    force: bool,
) -> PyResult<()> {
    let a = HazardArgs {
        ensemble,
        out,
        shard: None,
        members,
        resume,
        accept_misfit,
    };
    command(py, Cmd::Hazard(a), quiet, force)
}

/// `granava observe SCENE --out OUT --seed SEED --set K=V ...`: a synthetic site (a "twin")
/// made from a run of the scene, for calibrations against a known truth.
#[pyfunction]
#[pyo3(signature = (scene, out, overrides=None, seed=1, quiet=true, force=false))]
fn observe(
    py: Python<'_>,
    scene: PathBuf,
    out: PathBuf,
    overrides: Option<&Bound<'_, PyAny>>,
    seed: u64,
    quiet: bool,
    force: bool,
) -> PyResult<()> {
    let ov = self::overrides(overrides)?;
    // Through the command line's own parser, so that every option keeps its default.
    let mut argv: Vec<std::ffi::OsString> = vec!["granava".into(), "observe".into()];
    argv.extend([scene.into_os_string(), "--out".into(), out.into_os_string()]);
    argv.extend(["--seed".into(), seed.to_string().into()]);
    for (k, v) in &ov {
        // TOML's own text of the value, which `--set` reads back as the same value.
        argv.extend(["--set".into(), format!("{k}={v}").into()]);
    }
    let cli = <Cli as clap::Parser>::try_parse_from(argv)
        .map_err(|e| GranavaError::new_err(e.to_string()))?;
    command(py, cli.cmd, quiet, force)
}

/// A TOML file granava wrote (`best.toml`) as JSON text, which the Python layer loads: no
/// TOML reader is needed on Pythons before 3.11.
#[pyfunction]
fn toml_as_json(path: PathBuf) -> PyResult<String> {
    let text = std::fs::read_to_string(&path)
        .map_err(|e| GranavaError::new_err(format!("reading {}: {e}", path.display())))?;
    let v: toml::Value = toml::from_str(&text)
        .map_err(|e| GranavaError::new_err(format!("{}: {e}", path.display())))?;
    serde_json::to_string(&v).map_err(|e| GranavaError::new_err(e.to_string()))
}

#[pymodule]
fn _granava(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("GranavaError", m.py().get_type::<GranavaError>())?;
    m.add("VERSION_LINE", granava::VERSION_LINE)?;
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(hazard, m)?)?;
    m.add_function(wrap_pyfunction!(observe, m)?)?;
    m.add_function(wrap_pyfunction!(toml_as_json, m)?)?;
    Ok(())
}
