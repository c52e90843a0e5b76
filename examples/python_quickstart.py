"""granava from Python: one run in memory, a friction sweep, and a small hazard map.

    pip install ./python            # builds the package (maturin, a few minutes the first time)
    python examples/python_quickstart.py

Run from the repository root; writes only under out/python-quickstart.
"""

from pathlib import Path

import numpy as np

import granava

root = Path(__file__).resolve().parents[1]
scene = root / "configs" / "inclined-plane.toml"
out = root / "out" / "python-quickstart"

# One run, nothing written: the peak fields are north-up numpy arrays on the DEM's grid.
r = granava.run(scene)
print(r)
print("grid", r.peak_depth_m.shape, "transform", r.transform, "EPSG", r.epsg)
print("peak pressure %.1f kPa, runout %.0f m" % (np.nanmax(r.peak_pressure_kpa), r.summary["runout_m"]))

# A sweep of Coulomb friction: the runout shortens as μ grows.
for mu in [0.20, 0.25, 0.30, 0.35]:
    s = granava.run(scene, overrides={"friction.mu": mu}).summary
    print("mu = %.2f: runout %5.0f m, max speed %4.1f m/s" % (mu, s["runout_m"], s["max_speed_m_s"]))

# The same run written as `granava run --out` writes it (GeoTIFFs with their QGIS styles).
granava.run(scene, out=out / "run", force=True)

# A 12-member ensemble and its exceedance maps; the members table comes back as columns.
h = granava.hazard(root / "configs" / "hazard-test.toml", out / "hazard", force=True)
m = h.members
print("%d members, runout %.0f to %.0f m" % (len(m["member"]), np.nanmin(m["runout_m"]), np.nanmax(m["runout_m"])))
for p in h.maps:
    print("  ", p.relative_to(root))

# granava's errors are Python exceptions carrying its message.
try:
    granava.run(scene, overrides={"friction.muu": 0.3})
except granava.GranavaError as e:
    print("GranavaError:", str(e).splitlines()[0])
