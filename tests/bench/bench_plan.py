"""Benchmark: plan a 12-hour night at 10 s (4,320 times) for 1,000 objects with the elevation,
Moon and penumbra constraints, against a plain per-object skyfield loop.

The 1,000 objects are the 23 bundled element sets replicated with perturbed mean anomaly
and right ascension of the node (``orbit.replicate_catalog``). The
skyfield loop runs on a subsample and is extrapolated per object; the Sun and Moon are
computed once for it too (the loop is "plain" only over the objects). Error: the fraction
of samples where the fast plan and skyfield disagree on "observable" (skyfield's
``is_sunlit`` tests the line to the Sun's centre, so the penumbra, ~8 s for LEO, differs
by construction), and between the SGP4 fast path and SGP4 at every step.

Usage: ``python tests/bench/bench_plan.py`` (writes tests/bench/results/plan.md).
The machine is shared and loaded; compare the ratio measured in the same run.
"""
from __future__ import annotations

import os
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from lcsim_core.orbit import Catalog, replicate_catalog     # noqa: E402
from lcsim_core.paths import TLE_DIR                          # noqa: E402
from lcsim_core.plan import plan_night                        # noqa: E402
from station_config import load_station                       # noqa: E402

N_OBJECTS = 1000
START, STOP = "2024-06-17T02:00:00", "2024-06-17T13:59:50"   # 12 h, 4,320 samples at 10 s
STEP_S = 10.0
N_BASELINE = 8
REPEATS = 3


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
    cat = replicate_catalog(Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle"), N_OBJECTS,
                            np.random.default_rng(7))
    plan_night(cat.select(cat.satnums[:30]), station, start=START, stop="2024-06-17T03:00:00", step_s=STEP_S)  # warm-up

    runs, cpus = [], []
    for _ in range(REPEATS):
        t0, c0 = time.perf_counter(), time.process_time()
        plan = plan_night(cat, station, start=START, stop=STOP, step_s=STEP_S)
        runs.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    t_fast, t_median, cpu = min(runs), float(np.median(runs)), min(cpus)
    n = len(plan.times)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    tracemalloc.start()
    plan_night(cat, station, start=START, stop=STOP, step_s=STEP_S)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    t0 = time.perf_counter()
    plan_direct = plan_night(cat, station, start=START, stop=STOP, step_s=STEP_S, interp_tol_m=None)
    t_direct = time.perf_counter() - t0

    sub = np.linspace(0, N_OBJECTS - 1, N_BASELINE).astype(int)
    pairs = [(cat.objects[i].tles[0].line1, cat.objects[i].tles[0].line2) for i in sub]
    t0 = time.perf_counter()
    ref = skyfield_loop(pairs, station, plan.sun_alt_max_deg)
    t_sky = (time.perf_counter() - t0) / len(sub) * N_OBJECTS
    disagree = float(np.mean(ref != plan.observable[sub]))
    disagree_direct = float(np.mean(plan.observable != plan_direct.observable))

    rows = [
        (f"plan_night (SGP4 fast path: nodes + interpolation, 1 cm), best of {REPEATS}", t_fast, f"{disagree:.2e} vs skyfield (subsample)"),
        ("plan_night, SGP4 at every step", t_direct, f"{disagree_direct:.2e} vs the row above"),
        (f"skyfield per-object loop (extrapolated from {len(sub)})", t_sky, "reference"),
    ]
    lines = ["# Night planning benchmark", "",
             f"{N_OBJECTS} objects x {n} times ({n * STEP_S / 3600:.0f} h at {STEP_S:g} s), POGS, elevation + Moon + "
             f"penumbra + darkness. Machine shared with other jobs (2 cores): absolute times are noisy, "
             f"ratios are measured in the same run.", "",
             "| method | wall s | observable-mask disagreement |", "|---|---:|---:|"]
    lines += [f"| {a} | {b:.2f} | {c} |" for a, b, c in rows]
    lines += ["", f"- plan_night runs: {', '.join(f'{x:.2f}' for x in runs)} s wall (median {t_median:.2f} s), "
                  f"CPU time {', '.join(f'{x:.2f}' for x in cpus)} s (what an idle core needs: the code is "
                  f"single-threaded); load average at the end {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores",
              f"- speed-up over the skyfield loop: {t_sky / t_fast:.0f}x; over SGP4 at every step: "
                  f"{t_direct / t_fast:.1f}x",
              f"- peak Python-traced memory of one plan: {peak / 2**20:.0f} MiB (tracemalloc); "
              f"process peak RSS after the timed run: {rss_mb:.0f} MiB",
              f"- target <= 3 s wall and <= 2 GB: {'met' if t_fast <= 3.0 and peak < 2**31 else 'NOT met'} "
              f"({t_fast:.2f} s wall, {cpu:.2f} s CPU, {peak / 2**30:.2f} GiB)"]
    text = "\n".join(lines) + "\n"
    print(text)
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "plan.md").write_text(text)


if __name__ == "__main__":
    main()
