"""samosAT: granava against AvaFrame's com1DFA on avaKot (issue #37 item 1). Not run by CI.

    python3 -m venv /tmp/avaf-venv && /tmp/avaf-venv/bin/pip install avaframe
    cargo build --release
    /tmp/avaf-venv/bin/python docs/studies/samosat_avakot.py /tmp/samosat-study

Builds an AvaFrame avalanche directory from the bundled data/avaKot (DEM and relKot only: no
entrainment, forest or dam, so that the friction law is what is compared), runs com1DFA with its
defaults (frictModel = samosATAuto) and simTypeList = null, imports the same directory with
`granava import avaframe` (law = "samosat", variant = "auto") and runs it, then prints the
footprint CSI (peak pressure > 1 kPa), the peak speeds, the affected areas and the runouts
along AvaFrame's path_aimec line of both (com1DFA's by granava's own measure, through
`granava observe --from-raster`).
"""
import pathlib
import shutil
import subprocess
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
GRANAVA = ROOT / "target/release/granava"


def read_tif(p):
    import rasterio

    with rasterio.open(p) as r:
        data = r.read(1).astype(float)
        if r.nodata is not None:
            data[data == r.nodata] = np.nan
        t = r.transform
    # The centres of the cells, as map coordinates, north row first.
    ny, nx = data.shape
    xs = t.c + t.a * (np.arange(nx) + 0.5)
    ys = t.f + t.e * (np.arange(ny) + 0.5)
    return (xs, ys), data


def on_grid(head, data, xs, ys):
    """com1DFA's field (its remeshed grid) at granava's cell centres, nearest cell."""
    ny, nx = data.shape
    c = head["cellsize"]
    i = np.clip(np.floor((xs - head["xllcorner"]) / c).astype(int), 0, nx - 1)
    j = np.clip(ny - 1 - np.floor((ys - head["yllcorner"]) / c).astype(int), 0, ny - 1)
    return data[np.ix_(j, i)]


def read_asc(p):
    head = {}
    with open(p) as f:
        for _ in range(6):
            k, v = f.readline().split()
            head[k.lower()] = float(v)
        data = np.loadtxt(f)
    data[data == head.get("nodata_value", -9999)] = np.nan
    return head, data


def build_dir(work):
    ava = work / "avaKot"
    if ava.exists():
        shutil.rmtree(ava)
    (ava / "Inputs/REL").mkdir(parents=True)
    (ava / "Inputs/LINES").mkdir(parents=True)
    src = ROOT / "data/avaKot"
    for f in ["avaKot.asc", "avaKot.prj"]:
        shutil.copy(src / f, ava / "Inputs" / f)
    for f in (src / "REL").iterdir():
        shutil.copy(f, ava / "Inputs/REL" / f.name)
    for f in (src / "LINES").glob("path_aimec.*"):
        shutil.copy(f, ava / "Inputs/LINES" / f.name)
    return ava


def run_com1dfa(ava):
    import avaframe.com1DFA as pkg
    from avaframe.in3Utils import cfgUtils
    from avaframe.com1DFA import com1DFA

    local = pathlib.Path(pkg.__file__).parent / "local_com1DFACfg.ini"
    local.write_text("[GENERAL]\nsimTypeList = null\n")
    cfgMain = cfgUtils.getGeneralConfig()
    cfgMain["MAIN"]["avalancheDir"] = str(ava)
    com1DFA.com1DFAMain(cfgMain)
    peak = ava / "Outputs/com1DFA/peakFiles"
    ppr = sorted(peak.glob("*_ppr.asc"))
    pfv = sorted(peak.glob("*_pfv.asc"))
    return ppr[0], pfv[0]


def run_granava(ava, work):
    scene = work / "avakot-samosat.toml"
    subprocess.run([GRANAVA, "import", "avaframe", ava, "--out", scene, "--force"], check=True)
    out = work / "granava-out"
    subprocess.run([GRANAVA, "run", scene, "--out", out, "--force"], check=True)
    return out


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    work = pathlib.Path(args[0] if args else "/tmp/samosat-study")
    work.mkdir(parents=True, exist_ok=True)
    if "--compare-only" in sys.argv:
        ava, out = work / "avaKot", work / "granava-out"
        peak = ava / "Outputs/com1DFA/peakFiles"
        ppr_a, pfv_a = sorted(peak.glob("*_ppr.asc"))[0], sorted(peak.glob("*_pfv.asc"))[0]
    else:
        ava = build_dir(work)
        ppr_a, pfv_a = run_com1dfa(ava)
        out = run_granava(ava, work)
    import json

    summary = json.loads((out / "summary.json").read_text())
    ha, pa = read_asc(ppr_a)
    _, va = read_asc(pfv_a)
    hg, pg = read_tif(out / "peak_pressure_kpa.tif")
    _, vg = read_tif(out / "peak_speed_m_s.tif")
    # com1DFA remeshes the DEM to meshCellSize (5 m): its fields onto granava's DEM grid.
    pa = on_grid(ha, pa, *hg)
    va = on_grid(ha, va, *hg)
    a = np.nan_to_num(pa) > 1.0
    g = np.nan_to_num(pg) > 1.0
    tp, fp, fn = (a & g).sum(), (~a & g).sum(), (a & ~g).sum()
    print(f"com1DFA: {ppr_a.name}")
    print(f"granava samosat variant: {summary.get('samosat')}")
    print(f"footprint CSI (ppr > 1 kPa): {tp / (tp + fp + fn):.3f}  (cells: both {tp}, granava only {fp}, com1DFA only {fn})")
    print(f"peak speed (m/s): com1DFA {np.nanmax(va):.1f}, granava {np.nanmax(vg):.1f} (p99.9 {summary['p99_9_speed_m_s']})")
    # com1DFA's runout by granava's own measure (the furthest path_aimec position of a cell
    # above 1 kPa, on granava's grid): its peak pressure made into a site.
    site = subprocess.run(
        [GRANAVA, "-q", "observe", out.parent / "avakot-samosat.toml", "--from-raster", ppr_a,
         "--threshold", "1.0", "--out", work / "com1dfa-site", "--force"],
        check=True, capture_output=True, text=True,
    ).stdout
    runout_a = float(site.split("runout ")[1].split(" m")[0])
    area_a = float(site.split("cells (")[1].split(" m")[0])
    print(f"runout (m, along path_aimec, ppr > 1 kPa): com1DFA {runout_a:.0f}, granava {summary['runout_m']:.0f}")
    print(f"affected area (m², ppr > 1 kPa): com1DFA {area_a:.0f}, granava {summary['affected_area_m2']:.0f}")


if __name__ == "__main__":
    main()
