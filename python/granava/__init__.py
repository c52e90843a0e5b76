"""granava from Python: dense snow avalanche runs, calibrations and hazard maps.

The work is done in process by granava's Rust library (the native module ``granava._granava``,
built with PyO3); nothing shells out to the binary. Errors are :class:`GranavaError`, whose
message is the command line's (it names the file, the key and the fix).

>>> import granava
>>> r = granava.run("configs/inclined-plane.toml", overrides={"friction.mu": 0.3})
>>> r.peak_pressure_kpa.shape, r.summary["runout_m"]
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any, Dict, Iterable, Mapping, Optional, Union

import numpy as np

from . import _granava
from ._granava import GranavaError, VERSION_LINE

__all__ = [
    "GranavaError",
    "RunResult",
    "CommandResult",
    "VERSION_LINE",
    "run",
    "calibrate",
    "hazard",
    "observe",
    "read_table",
]

PathLike = Union[str, "os.PathLike[str]"]
Overrides = Union[Mapping[str, Any], Iterable[str], None]


class RunResult:
    """One run: its fields as north-up float64 arrays (row 0 at the north, as GDAL and
    rasterio read the rasters; NaN outside the DEM), the grid's ``transform`` (GDAL's six
    numbers: x_min, cell, 0, y_max, 0, -cell) and ``crs`` (WKT, or None; ``epsg`` where it is
    known), the ``summary`` (the keys of ``summary.json``) and the time ``series`` (a dict
    of column arrays, the columns of ``timeseries.csv``).

    The fields are attributes (``r.peak_depth_m``) and items (``r["peak_depth_m"]``):
    ``peak_depth_m``, ``peak_speed_m_s``, ``peak_pressure_kpa``, ``deposit_depth_m``,
    ``arrival_time_s`` (NaN where the flow never came), ``elevation_m`` (the bed, dams
    included), and with snowballs ``peak_c1`` and ``final_c1``, with erosion
    ``eroded_depth_m``.
    """

    def __init__(self, raw: Dict[str, Any], out: Optional[Path]):
        self.fields: Dict[str, np.ndarray] = dict(raw["fields"])
        self.transform = tuple(raw["transform"])
        self.crs: Optional[str] = raw["crs"]
        self.epsg: Optional[int] = raw["epsg"]
        self.summary: Dict[str, Any] = json.loads(raw["summary_json"])
        rows = json.loads(raw["series_json"])
        keys = list(rows[0].keys()) if rows else []
        self.series: Dict[str, np.ndarray] = {
            k: np.array([r[k] for r in rows], dtype=float) for k in keys
        }
        #: The folder the files were written to (``out=``), or None for a run in memory.
        self.out = out

    def __getattr__(self, name: str) -> np.ndarray:
        fields = self.__dict__.get("fields", {})
        if name in fields:
            return fields[name]
        raise AttributeError(
            f"RunResult has no field {name!r}; it has {', '.join(sorted(fields))}"
        )

    def __getitem__(self, name: str) -> np.ndarray:
        return self.fields[name]

    def __repr__(self) -> str:
        shape = next(iter(self.fields.values())).shape if self.fields else ()
        return (
            f"RunResult(scene={self.summary.get('scene')!r}, grid={shape}, "
            f"runout_m={self.summary.get('runout_m')}, "
            f"max_speed_m_s={self.summary.get('max_speed_m_s')})"
        )


class CommandResult(dict):
    """What ``calibrate`` or ``hazard`` wrote: ``out`` (the folder), ``files`` (name to path,
    every file there) and the tables read back (a dict of column arrays each, see
    :func:`read_table`). Also a dict of the same."""

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None


def read_table(path: PathLike) -> Dict[str, np.ndarray]:
    """A CSV file of granava as a dict of column arrays: float64 where every value of the
    column reads as a number (empty cells NaN), else strings."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    header, body = rows[0], rows[1:]
    table: Dict[str, np.ndarray] = {}
    for i, name in enumerate(header):
        col = [r[i] if i < len(r) else "" for r in body]
        try:
            table[name] = np.array([float(v) if v != "" else np.nan for v in col], dtype=float)
        except ValueError:
            table[name] = np.array(col, dtype=str)
    return table


def _overrides(overrides: Overrides) -> Overrides:
    if isinstance(overrides, str):
        # A lone "key=value" string, not an iterable of its characters.
        return [overrides]
    return overrides


def run(
    scene: PathLike,
    overrides: Overrides = None,
    *,
    out: Optional[PathLike] = None,
    quiet: bool = True,
    force: bool = False,
) -> RunResult:
    """Runs the scene file ``scene`` and returns its :class:`RunResult`.

    ``overrides`` sets keys of the scene as ``granava run --set`` does: a dict such as
    ``{"friction.mu": 0.3, "numerics.cfl": 0.4}``, or a list of ``"friction.mu=0.3"``
    strings. Without ``out`` nothing is written; with it, every file ``granava run --out``
    writes is written there too (``force`` as ``--force``). A scene with several release
    scenarios runs one: ``overrides={"release.scenario": NAME}``. ``quiet=False`` shows the
    progress bar on stderr. Raises :class:`GranavaError` with granava's message.
    """
    raw = _granava.run(
        os.fspath(scene),
        _overrides(overrides),
        None if out is None else os.fspath(out),
        quiet,
        force,
    )
    return RunResult(raw, None if out is None else Path(out))


def _files(out: Path) -> Dict[str, Path]:
    return {p.name: p for p in sorted(out.iterdir()) if p.is_file()}


def _tables(files: Dict[str, Path], names: Iterable[str]) -> Dict[str, Dict[str, np.ndarray]]:
    return {n.rsplit(".", 1)[0]: read_table(files[n]) for n in names if n in files}


def calibrate(
    calib: PathLike,
    out: PathLike,
    *,
    max_evaluations: Optional[int] = None,
    resume: bool = False,
    quiet: bool = True,
    force: bool = False,
) -> CommandResult:
    """Runs ``granava calibrate CALIB --out OUT`` in process (the same checks, files and
    lines on stdout) and returns a :class:`CommandResult` with ``out``, ``files`` (name to
    path), ``best`` (``best.toml`` read into a dict: the values found by dotted name under
    ``"overrides"``, ready for :func:`run`'s ``overrides``, and with a ``[bayes]`` section the
    posterior's summary under ``"posterior"``), ``best_path``, and the tables
    ``trace`` (every simulation) and, with ``[bayes]``, ``posterior`` (the draws), ``ppc``,
    ``sobol`` and ``emulator`` where written. ``max_evaluations`` and ``resume`` are the
    command's ``--max-evaluations`` and ``--resume``."""
    _granava.calibrate(
        os.fspath(calib), os.fspath(out), max_evaluations, resume, quiet, force
    )
    o = Path(out)
    files = _files(o)
    best_path = files.get("best.toml")
    best = json.loads(_granava.toml_as_json(os.fspath(best_path))) if best_path else None
    r = CommandResult(out=o, files=files, best=best, best_path=best_path)
    r.update(
        _tables(files, ["trace.csv", "posterior.csv", "ppc.csv", "sobol.csv", "emulator.csv"])
    )
    return r


def hazard(
    ensemble: PathLike,
    out: PathLike,
    *,
    members: Optional[int] = None,
    resume: bool = False,
    accept_misfit: bool = False,
    quiet: bool = True,
    force: bool = False,
) -> CommandResult:
    """Runs ``granava hazard ENSEMBLE --out OUT`` in process (``members`` as ``--members``)
    and returns a :class:`CommandResult` with ``out``, ``files``, ``maps`` (the paths of the
    probability and quantile rasters), ``report`` (report.md) and the table ``members``
    (one row per member: its inputs, outcome and status)."""
    _granava.hazard(
        os.fspath(ensemble),
        os.fspath(out),
        members,
        resume,
        accept_misfit,
        quiet,
        force,
    )
    o = Path(out)
    files = _files(o)
    maps = [p for n, p in files.items() if n.endswith((".tif", ".asc"))]
    r = CommandResult(out=o, files=files, maps=maps, report=files.get("report.md"))
    r.update(_tables(files, ["members.csv"]))
    return r


def observe(
    scene: PathLike,
    out: PathLike,
    overrides: Overrides = None,
    *,
    seed: int = 1,
    quiet: bool = True,
    force: bool = False,
) -> Path:
    """Runs ``granava observe SCENE --out OUT --seed SEED`` (with ``overrides`` as its
    ``--set``): a synthetic site, a "twin" of the scene with its observations made from one
    run, for a calibration against a known truth. Returns the path of its ``site.toml``."""
    _granava.observe(os.fspath(scene), os.fspath(out), _overrides(overrides), seed, quiet, force)
    return Path(out) / "site.toml"
