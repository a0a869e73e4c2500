"""Hardening benchmark (issue 16): the plan figure drawn per time bin against every sample, and the
plan memory estimate against the tracemalloc peak. Writes tests/bench/results/hardening.md.

The figure is the one ``plan.write(plot=True)`` saves (dpi 110): 40 rows of elevation against time
for a synthetic plan of 50 objects at 1 s. The undecimated baseline is the same code with the
binning switched off (what the planner drew before). Error: the drawn extremes per row against the
data's (the binned min/max keep both exactly) and the PNG difference (mean absolute RGB difference in
[0, 1], and the fraction of pixels that differ by more than half the range).
"""
from __future__ import annotations

import io
import os
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent.parent))

from astropy.table import Table  # noqa: E402

import lcsim_core.plan as P  # noqa: E402
from lcsim_core.orbit import Catalog  # noqa: E402
from lcsim_core.paths import TLE_DIR  # noqa: E402
from lcsim_core.time import time_grid  # noqa: E402
from station_config import load_station  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "hardening.md"


def synthetic_plan(days: float, k: int = 50, step: float = 1.0) -> P.NightPlan:
    st = load_station("pogs")
    times = time_grid("2024-06-17T00:00", f"2024-06-{17 + int(days)}T00:00", step)
    n = len(times)
    rng = np.random.default_rng(1)
    t = np.arange(n) * step
    period = rng.uniform(5400, 86400, (k, 1))
    el = 40 * np.sin(2 * np.pi * t / period + rng.uniform(0, 6.3, (k, 1))) + rng.normal(0, 0.5, (k, n))
    el[el < 0] = np.nan
    obs = np.nan_to_num(el) > 15
    dark = (np.sin(2 * np.pi * t / 86400) > 0.3)
    return P.NightPlan(station=st, start=times[0], stop=times[-1], dark_start=times[0], dark_stop=times[-1],
                       times=times, step_s=step, satnums=list(range(k)), names=[f"OBJ {j}" for j in range(k)],
                       elevation_deg=el, observable=obs, dark=dark, windows=Table(), objects=Table(),
                       snr_evaluated=True, sun_alt_max_deg=-12.0)


def draw(plan, decimate: bool):
    saved = P._decimate
    if not decimate:
        P._decimate = lambda n, bins=P.PLOT_BINS: None
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        fig = P.plot_plan(plan)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        P._decimate = saved
    extremes = [(np.nanmin(ax.lines[0].get_ydata()), np.nanmax(ax.lines[0].get_ydata())) for ax in fig.axes]
    return wall, cpu, buf.getvalue(), extremes, sum(len(ax.lines[0].get_xdata()) for ax in fig.axes)


def png_diff(a: bytes, b: bytes) -> float:
    from matplotlib.image import imread
    x, y = imread(io.BytesIO(a)), imread(io.BytesIO(b))
    if x.shape != y.shape:
        return float("nan")
    d = np.abs(x[..., :3] - y[..., :3]).max(axis=2)
    return float(d.mean()), float((d > 0.5).mean())


def main() -> int:
    load = os.getloadavg()[0]
    rows = []
    for days, baseline in ((1, True), (3, False)):
        plan = synthetic_plan(days)
        order = np.lexsort((-np.nanmax(np.where(np.isfinite(plan.elevation_deg), plan.elevation_deg, -90), axis=1),
                            -plan.observable.sum(axis=1)))[:40]
        true_ext = [(np.nanmin(plan.elevation_deg[j]), np.nanmax(plan.elevation_deg[j])) for j in order]
        w1, c1, png1, ext1, pts1 = draw(plan, True)
        ok1 = all(np.isclose(a, c) and np.isclose(b, d) for (a, b), (c, d) in zip(ext1, true_ext))
        row = {"days": days, "n": len(plan.times), "dec": (w1, c1, pts1, ok1)}
        if baseline:
            w0, c0, png0, ext0, pts0 = draw(plan, False)
            row["full"] = (w0, c0, pts0, png_diff(png0, png1))
        rows.append(row)
        print(row, flush=True)
    # the memory estimate against the measured peak (bundled catalog, 1 h at 1 s)
    cat = Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle")
    st = load_station("pogs")
    P.plan_night(cat, st, start="2024-06-17T04:00", stop="2024-06-17T04:05", step_s=10)
    tracemalloc.start()
    plan = P.plan_night(cat, st, start="2024-06-17T04:00", stop="2024-06-17T05:00", step_s=1)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    est = P.plan_memory_bytes(len(cat), len(plan.times))
    per = peak / (len(cat) * len(plan.times))

    lines = ["# Hardening benchmark: plan figure binning, plan memory estimate", "",
             f"Synthetic plan, 50 objects at 1 s, 40 rows drawn and saved as PNG at dpi 110 (as `plan.write`). "
             f"Machine: {os.cpu_count()} CPUs, load average {load:.1f} (shared; compare ratios within this run).", "",
             "| days | samples/row | drawing | points drawn | wall s | CPU s | row extremes kept | PNG vs every sample: mean abs diff, pixels > 0.5 |",
             "| ---: | ---: | --- | ---: | ---: | ---: | --- | ---: |"]
    for r in rows:
        if "full" in r:
            w0, c0, pts0, diff = r["full"]
            lines.append(f"| {r['days']} | {r['n']:,} | every sample (before) | {pts0:,} | {w0:.2f} | {c0:.2f} | yes | |")
        w1, c1, pts1, ok1 = r["dec"]
        diff_txt = (f"{r['full'][3][0]:.4f}, {r['full'][3][1]:.2%}" if "full" in r else "")
        lines.append(f"| {r['days']} | {r['n']:,} | {P.PLOT_BINS} min/max bins | {pts1:,} | {w1:.2f} | {c1:.2f} | "
                     f"{'yes' if ok1 else 'NO'} | {diff_txt} |")
    r0 = rows[0]
    lines += ["", f"CPU-time ratio, 1 day: every sample / binned = {r0['full'][1] / r0['dec'][1]:.1f}x.",
              f"Plan memory (bundled 23 objects, 1 h at 1 s, {len(plan.times):,} steps): tracemalloc peak "
              f"{peak / 1e6:.1f} MB ({per:.0f} B per object-step), estimate {est / 1e6:.1f} MB "
              f"(ratio {est / peak:.2f}); the estimate refuses a request before allocating it."]
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
