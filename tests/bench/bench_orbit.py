"""Benchmark: SGP4 propagation + TEME->GCRS + topocentric Az/El of 1,000 objects x 4,320 times
(12 h at 10 s), run time against error, and the ratio against a plain per-object skyfield
loop measured in the same run (on a subsample, extrapolated per object).

Rows: direct SGP4 at every time (``interp_tol_m=None``) and the interpolated fast path at
several tolerances; error = position difference to direct SGP4 (max over smooth orbits, and
the 99.99th percentile over all states; SGP4's own jumps, see lcsim_core.orbit, are excluded
from the max). The skyfield loop: ``(sat - topos).at(t).altaz()`` per object with skyfield's
builtin timescale. Also: Sun and Moon through SPICE for the same 4,320 times.

Usage: ``python tests/bench/bench_orbit.py`` (writes tests/bench/results/orbit.md). The machine
is shared and may be loaded: compare ratios from one run, not absolute times across runs.
"""
from __future__ import annotations

import os
import resource
import tracemalloc
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from astropy import units as u                                      # noqa: E402
from astropy.coordinates import EarthLocation                       # noqa: E402

from timing import best_of  # noqa: E402  (tests/bench is on sys.path when run)
from lcsim_core import ephemeris, frames                            # noqa: E402
from lcsim_core import time as lt                                   # noqa: E402
from lcsim_core.orbit import Catalog, propagate, replicate_catalog  # noqa: E402
from lcsim_core.paths import TLE_DIR                                # noqa: E402

N_OBJECTS = 1000
START, STOP, STEP_S = "2024-06-18T00:00:00", "2024-06-18T11:59:50", 10.0  # 4,320 times
N_SKYFIELD = 10
POGS = EarthLocation.from_geodetic(-105.533 * u.deg, 32.900 * u.deg, 2225 * u.m)



def _best_of(fn, repeat=2):
    return best_of(fn, repeat)


def _pipeline(cat, t, tol):
    states = propagate(cat, t, interp_tol_m=tol)
    top = frames.topocentric(states.r_gcrs_m, t, POGS)
    return states, top


def _skyfield_loop(cat, n_obj):
    from skyfield.api import EarthSatellite, load, wgs84
    ts = load.timescale(builtin=True)
    tsf = ts.utc(2024, 6, 18, 0, 0, np.arange(4320) * STEP_S)
    topos = wgs84.latlon(32.900, -105.533, elevation_m=2225.0)
    t0, c0 = time.perf_counter(), time.process_time()
    for obj in cat.objects[:n_obj]:
        x = obj.tles[0]
        alt, az, _ = (EarthSatellite(x.line1, x.line2, x.name, ts) - topos).at(tsf).altaz()
    return (time.perf_counter() - t0) / n_obj, (time.process_time() - c0) / n_obj


def main() -> None:
    rng = np.random.default_rng(2024)
    base = Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle")
    cat = replicate_catalog(base, N_OBJECTS, rng)
    t = lt.time_grid(START, STOP, STEP_S)
    assert len(t) == 4320
    propagate(cat.select(cat.satnums[:3]), t[:16])  # warm caches (IERS table, kernels)

    t_direct, c_direct, (ref, _) = _best_of(lambda: _pipeline(cat, t, None), repeat=1)
    r_ref = ref.r_teme_m
    jump = np.linalg.norm(np.diff(r_ref, 4, axis=1), axis=-1).max(axis=1)
    smooth = jump < 1.0
    rows = [("direct SGP4 every time", t_direct, c_direct, 0.0, 0.0)]
    for tol in (0.001, 0.01, 0.1):
        dt, ct, (st, _) = _best_of(lambda: _pipeline(cat, t, tol))
        err = np.linalg.norm(st.r_teme_m - r_ref, axis=-1)
        rows.append((f"interpolated, tol {tol * 100:g} cm", dt, ct, float(err[smooth].max()),
                     float(np.percentile(err, 99.99))))
        del st, err
    del ref, r_ref

    # split of the default path, and the planner's positions-only use with its memory peak
    t_prop, c_prop, default_states = _best_of(lambda: propagate(cat, t))
    r_default = default_states.r_gcrs_m
    t_topo, c_topo, _ = _best_of(lambda: frames.topocentric(r_default, t, POGS))
    t_sunmoon, c_sunmoon, _ = _best_of(lambda: (ephemeris.sun_gcrs(t), ephemeris.moon_gcrs(t)))
    default_states = r_default = None  # free before the memory measurement
    tracemalloc.start()
    t0, c0 = time.perf_counter(), time.process_time()
    st = propagate(cat, t, with_velocity=False)
    top = frames.topocentric(st.r_gcrs_m, t, POGS)
    t_pos, c_pos = time.perf_counter() - t0, time.process_time() - c0
    peak_pos_gb = tracemalloc.get_traced_memory()[1] / 1e9
    tracemalloc.stop()
    del st, top
    per_obj_sf, per_obj_sf_cpu = _skyfield_loop(cat, N_SKYFIELD)
    t_sf, c_sf = per_obj_sf * N_OBJECTS, per_obj_sf_cpu * N_OBJECTS
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2
    default, default_cpu = rows[2][1], rows[2][2]

    lines = [
        "# Orbit propagation + frames benchmark",
        "",
        f"{N_OBJECTS} objects (bundled TLEs replicated with perturbed RAAN/mean anomaly) x "
        f"{len(t)} times ({START} .. {STOP}, {STEP_S:g} s), station POGS. "
        f"Machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the end "
        "(shared; compare ratios within this run).",
        "",
        "| method (propagate + GCRS + topocentric) | wall s | CPU s | max pos. error m "
        "(smooth) | p99.99 error m (all) |",
        "| --- | ---: | ---: | ---: | ---: |",
        *[f"| {name} | {dt:.2f} | {ct:.2f} | {emax:.2e} | {ep:.2e} |"
          for name, dt, ct, emax, ep in rows],
        f"| skyfield per-object loop (extrapolated from {N_SKYFIELD}) | {t_sf:.1f} | "
        f"{c_sf:.1f} | reference | |",
        "",
        f"Default path (tol 1 cm), wall (CPU): propagate {t_prop:.2f} ({c_prop:.2f}) s + "
        f"topocentric {t_topo:.2f} ({c_topo:.2f}) s; Sun + Moon (SPICE, 4,320 times) "
        f"{t_sunmoon:.3f} ({c_sunmoon:.3f}) s.",
        f"Ratio skyfield loop / default path: {t_sf / default:.0f}x wall, "
        f"{c_sf / default_cpu:.0f}x CPU; direct SGP4 / default: {t_direct / default:.1f}x wall, "
        f"{c_direct / default_cpu:.1f}x CPU. "
        f"Orbits with SGP4 jumps excluded from the max: {int((~smooth).sum())}. "
        "Below ~1 cm the error floor is SGP4's own few-mm jumps at the 720 min steps of the "
        "deep-space resonance integrator (drifting GEO copies), not the interpolation.",
        f"Positions only (`with_velocity=False`, as planning needs) + topocentric: "
        f"{t_pos:.2f} s wall, {c_pos:.2f} s CPU, peak traced memory {peak_pos_gb:.2f} GB.",
        f"Peak resident memory of the whole benchmark process (holds reference arrays too): "
        f"{peak_gb:.2f} GB.",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    (out / "orbit.md").write_text(text)


if __name__ == "__main__":
    main()
