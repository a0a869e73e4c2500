"""Benchmark: plan a 12-hour night at 10 s (4,320 times) for 1,000 objects with the elevation,
Moon and penumbra constraints, against a plain per-object skyfield loop.

The 1,000 objects are the 23 bundled element sets replicated with perturbed mean anomaly
and right ascension of the node (new catalogue numbers, checksums recomputed). The
skyfield loop runs on a subsample and is extrapolated per object; the Sun and Moon are
computed once for it too (the loop is "plain" only over the objects). Error: the fraction
of samples where the fast plan and skyfield disagree on "observable" (skyfield's
``is_sunlit`` tests the line to the Sun's centre, so the penumbra, ~8 s for LEO, differs
by construction), and the Hermite position error against SGP4 at every step.

Usage: ``python tests/bench/bench_plan.py`` (writes tests/bench/results/plan.md).
The machine is shared and loaded; compare the ratio measured in the same run.
"""
from __future__ import annotations

import math
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from lcsim_core import constraints as C                      # noqa: E402
from lcsim_core.orbit import Catalog, parse_tles, propagate  # noqa: E402
from lcsim_core.paths import TLE_DIR                          # noqa: E402
from lcsim_core.plan import ChunkStates, hermite_states, plan_night  # noqa: E402
from lcsim_core.time import time_grid                         # noqa: E402
from station_config import load_station                       # noqa: E402

N_OBJECTS = 1000
START, STOP = "2024-06-17T02:00:00", "2024-06-17T13:59:50"   # 12 h, 4,320 samples at 10 s
STEP_S = 10.0
N_BASELINE = 8


def _checksum(line: str) -> str:
    return str(sum(int(c) if c.isdigit() else (1 if c == "-" else 0) for c in line[:68]) % 10)


def replicated_catalog(n: int, seed: int = 7) -> tuple[Catalog, list[tuple[str, str]]]:
    """n objects from the bundled TLEs with perturbed mean anomaly and RAAN; also the line pairs."""
    base = parse_tles((TLE_DIR / "celestrak-weather-2024-06-17.tle").read_text())
    rng = np.random.default_rng(seed)
    lines, pairs = [], []
    for i in range(n):
        b = base[i % len(base)]
        satnum = f"{80000 + i:05d}"
        l1 = "1 " + satnum + b.line1[7:68]
        raan = (float(b.line2[17:25]) + rng.uniform(-20, 20)) % 360.0
        ma = (float(b.line2[43:51]) + rng.uniform(0, 360)) % 360.0
        l2 = "2 " + satnum + b.line2[7:17] + f"{raan:8.4f}" + b.line2[25:43] + f"{ma:8.4f}" + b.line2[51:68]
        l1, l2 = l1 + _checksum(l1), l2 + _checksum(l2)
        lines += [f"OBJ {i}", l1, l2]
        pairs.append((l1, l2))
    return Catalog(parse_tles("\n".join(lines), source="<replicated>")), pairs


def skyfield_loop(pairs, station, sun_alt_max_deg: float):
    """Observable mask (k, n) from skyfield, one object at a time (Sun and Moon once)."""
    from skyfield.api import EarthSatellite, load, wgs84
    import skyfield_data
    ts = load.timescale()
    eph = load(str(Path(skyfield_data.__file__).parent / "data" / "de421.bsp"))
    t = ts.utc(2024, 6, 17, 2, 0, np.arange(4320) * STEP_S)
    topos = wgs84.latlon(station.lat_deg, station.lon_deg, station.height_m)
    obs = eph["earth"] + topos
    sun_alt = obs.at(t).observe(eph["sun"]).apparent().altaz()[0].degrees
    moon = obs.at(t).observe(eph["moon"]).apparent()
    dark = sun_alt <= sun_alt_max_deg
    out = []
    for l1, l2 in pairs:
        sat = EarthSatellite(l1, l2, ts=ts)
        topo = (sat - topos).at(t)
        alt = topo.altaz()[0].degrees
        sunlit = sat.at(t).is_sunlit(eph)
        sep = topo.separation_from(moon).degrees
        out.append((alt > station.constraints.min_elevation_deg) & dark & sunlit
                   & (sep > station.constraints.moon_exclusion_deg))
    return np.array(out)


def main() -> None:
    station = load_station("pogs")
    cat, pairs = replicated_catalog(N_OBJECTS)
    plan_night(cat.select(cat.satnums[:30]), station, start=START, stop="2024-06-17T03:00:00", step_s=STEP_S)  # warm-up

    t0 = time.perf_counter()
    plan = plan_night(cat, station, start=START, stop=STOP, step_s=STEP_S)
    t_fast = time.perf_counter() - t0
    n = len(plan.times)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    tracemalloc.start()
    plan_night(cat, station, start=START, stop=STOP, step_s=STEP_S)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    t0 = time.perf_counter()
    plan_direct = plan_night(cat, station, start=START, stop=STOP, step_s=STEP_S, node_step_s=None)
    t_direct = time.perf_counter() - t0

    sub = np.linspace(0, N_OBJECTS - 1, N_BASELINE).astype(int)
    t0 = time.perf_counter()
    ref = skyfield_loop([pairs[i] for i in sub], station, plan.sun_alt_max_deg)
    t_sky = (time.perf_counter() - t0) / len(sub) * N_OBJECTS
    disagree = float(np.mean(ref != plan.observable[sub]))
    disagree_direct = float(np.mean(plan.observable != plan_direct.observable))

    # Hermite position error against SGP4 at every step (first 100 objects, 3 hours)
    times = time_grid(START, "2024-06-17T05:00:00", STEP_S)
    direct = propagate(cat.select(cat.satnums[:100]), times)
    nodes = np.append(np.arange(0, len(times), 6), len(times) - 1) if (len(times) - 1) % 6 else np.arange(0, len(times), 6)
    at_nodes = propagate(cat.select(cat.satnums[:100]), times[nodes])
    t_s = np.arange(len(times)) * STEP_S
    herm = hermite_states(ChunkStates.of(at_nodes, slice(None)), t_s[nodes], t_s)
    pos_err = float(np.nanmax(np.linalg.norm(herm.r_gcrs_m - direct.r_gcrs_m, axis=-1)))

    rows = [
        ("fast plan (SGP4 nodes 60 s + Hermite)", t_fast, f"{disagree:.2e} vs skyfield (subsample)"),
        ("fast plan, SGP4 at every step", t_direct, f"{disagree_direct:.2e} vs the Hermite plan"),
        (f"skyfield per-object loop (extrapolated from {len(sub)})", t_sky, "reference"),
    ]
    lines = ["# Night planning benchmark", "",
             f"{N_OBJECTS} objects x {n} times ({n * STEP_S / 3600:.0f} h at {STEP_S:g} s), POGS, elevation + Moon + "
             f"penumbra + darkness. Machine shared with other jobs (2 cores): absolute times are noisy, "
             f"the ratio is measured in the same run.", "",
             "| method | wall s | observable-mask disagreement |", "|---|---:|---:|"]
    lines += [f"| {a} | {b:.2f} | {c} |" for a, b, c in rows]
    lines += ["", f"- speed-up over the skyfield loop: {t_sky / t_fast:.0f}x",
              f"- Hermite interpolation (60 s nodes) max position error vs SGP4 at each 10 s step: {pos_err:.3f} m",
              f"- peak Python-traced memory of one plan: {peak / 2**20:.0f} MiB (tracemalloc); "
              f"process peak RSS after the timed run: {rss_mb:.0f} MiB",
              f"- target: <= 3 s wall and <= 2 GB: {'met' if t_fast <= 3.0 and peak < 2**31 else 'NOT met'} "
              f"({t_fast:.2f} s, {peak / 2**30:.2f} GiB)"]
    text = "\n".join(lines) + "\n"
    print(text)
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "plan.md").write_text(text)


if __name__ == "__main__":
    main()
