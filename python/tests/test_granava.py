"""The Python package against the same files the command line reads and writes.

Run from the repository root after ``pip install ./python``:  ``python -m pytest python/tests``.
``cargo test --release`` runs these through tests/python.rs when ``GRANAVA_PYTHON`` names the
interpreter of a venv the package is installed in (``.ci/run`` makes one).
"""

import math
from pathlib import Path

import numpy as np
import pytest

import granava

ROOT = Path(__file__).resolve().parents[2]
PLANE = ROOT / "configs" / "inclined-plane.toml"


def read_asc(path):
    """An ESRI ASCII grid as (header dict, north-up float array with NODATA as NaN)."""
    header = {}
    with open(path) as f:
        for _ in range(6):
            k, v = f.readline().split()
            header[k.lower()] = float(v)
    data = np.loadtxt(path, skiprows=6)
    data[data == header["nodata_value"]] = np.nan
    return header, data


def test_run_in_memory_returns_the_fields_grid_and_summary():
    r = granava.run(PLANE)
    assert r.out is None
    depth = r.peak_depth_m
    assert depth.dtype == np.float64 and depth.ndim == 2
    for name in ["peak_speed_m_s", "peak_pressure_kpa", "deposit_depth_m", "arrival_time_s"]:
        assert r[name].shape == depth.shape
    x_min, cell, rot1, y_max, rot2, neg_cell = r.transform
    assert cell == 5.0 and neg_cell == -cell and rot1 == 0.0 and rot2 == 0.0
    # The release (x 20–80 m, y −30–30 m) lies inside the grid, and the snow went downhill.
    assert x_min <= 20.0 and y_max >= 30.0
    assert np.nanmax(depth) > 0.5
    assert r.summary["runout_m"] > 0
    assert r.summary["files"] == []
    # The time series: one column per quantity, as long as the run.
    t = r.series["t_s"]
    assert len(t) > 10 and np.all(np.diff(t) > 0)
    # Mass is conserved: flowing plus deposited stays the volume released (no erosion here).
    vol = r.series["flowing_volume_m3"] + r.series["deposited_volume_m3"]
    assert vol[0] > 0 and np.allclose(vol, vol[0], rtol=1e-6)


def test_overrides_change_the_run_as_set_does():
    slippery = granava.run(PLANE, overrides={"friction.mu": 0.2})
    sticky = granava.run(PLANE, overrides=["friction.mu=0.35"])
    assert slippery.summary["runout_m"] > sticky.summary["runout_m"]
    assert np.nanmax(slippery.peak_speed_m_s) > np.nanmax(sticky.peak_speed_m_s)


def test_the_arrays_are_the_written_rasters(tmp_path):
    out = tmp_path / "run"
    r = granava.run(PLANE, overrides={"output.format": "asc"}, out=out)
    assert r.out == out
    assert "peak_depth_m.asc" in {f["name"] for f in r.summary["files"]}
    header, disk = read_asc(out / "peak_depth_m.asc")
    mem = r.peak_depth_m
    assert disk.shape == mem.shape == (int(header["nrows"]), int(header["ncols"]))
    x_min, cell, _, y_max, _, _ = r.transform
    assert math.isclose(header["cellsize"], cell)
    assert math.isclose(header["xllcorner"], x_min)
    assert math.isclose(header["yllcorner"] + header["nrows"] * cell, y_max)
    # Row 0 is the north in both; the written text has a few decimals.
    both = np.isfinite(disk) & np.isfinite(mem)
    assert both.sum() > 0.9 * np.isfinite(mem).sum()
    assert np.nanmax(np.abs(disk[both] - mem[both])) < 1e-3
    # A folder holding a file of a run's names that no run wrote is refused without force, as
    # on the command line.
    other = tmp_path / "other"
    other.mkdir()
    (other / "map.png").write_bytes(b"someone else's picture")
    with pytest.raises(granava.GranavaError, match="force"):
        granava.run(PLANE, out=other)
    assert (other / "map.png").read_bytes() == b"someone else's picture"
    granava.run(PLANE, out=other, force=True)
    assert (other / "summary.json").exists()


def test_errors_are_exceptions_with_granavas_message(tmp_path):
    with pytest.raises(granava.GranavaError, match="frictoin"):
        granava.run(PLANE, overrides={"frictoin.mu": 0.3})
    missing = tmp_path / "nowhere.toml"
    with pytest.raises(granava.GranavaError, match="nowhere.toml"):
        granava.run(missing)
    with pytest.raises(granava.GranavaError, match="overrides"):
        granava.run(PLANE, overrides={"friction.mu": object()})
    # A GranavaError is an ordinary Exception, so `except Exception` catches it.
    assert issubclass(granava.GranavaError, Exception)


def test_calibrate_returns_the_posterior_of_a_twin(tmp_path):
    site = tmp_path / "site"
    granava.observe(PLANE, site, overrides={"friction.mu": 0.3})
    calib = tmp_path / "calib.toml"
    calib.write_text(
        f'site = "{(site / "site.toml").as_posix()}"\n'
        '[[parameter]]\nname = "friction.mu"\nmin = 0.15\nmax = 0.45\n'
        "[bayes]\ndesign = 10\nactive = 4\nbatch = 4\nchains = 4\nsteps = 4000\n"
        "rerun = 2\nppc = 2\nseed = 3\n"
        "[likelihood]\nrunout_sigma_m = 10.0\narea_sigma = 0.02\n"
    )
    r = granava.calibrate(calib, tmp_path / "calib")
    assert r.out == tmp_path / "calib"
    assert "trace.csv" in r.files and r.best_path == r.files["best.toml"]
    assert len(r.trace["index"]) == 10 + 4 + 2 + 2
    mu = np.sort(r.posterior["friction.mu"])
    lo, hi = mu[int(0.05 * (len(mu) - 1))], mu[int(0.95 * (len(mu) - 1))]
    assert lo <= 0.3 <= hi and hi - lo < 0.27
    # best.toml, parsed: the values and the posterior summary it states.
    assert 0.15 <= r.best["overrides"]["friction.mu"] <= 0.45
    assert r.best["posterior"]["friction.mu"]["constrained"] is True


def test_hazard_returns_the_members_and_the_maps(tmp_path):
    r = granava.hazard(ROOT / "configs" / "hazard-test.toml", tmp_path / "haz")
    members = r.members
    assert len(members["member"]) == 12
    assert np.all((members["friction.mu"] >= 0.2) & (members["friction.mu"] <= 0.35))
    names = {p.name for p in r.maps}
    assert "prob_peak_pressure_kpa_gt_1.tif" in names
    assert r.report.name == "report.md" and r.report.exists()
    # --members as members=.
    small = granava.hazard(ROOT / "configs" / "hazard-test.toml", tmp_path / "small", members=4)
    assert len(small.members["member"]) == 4
