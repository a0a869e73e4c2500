"""``lcsim night --date 2026-12-14 --seed 7``: this checkout against the commit before issue 9, in one run.

    python tests/bench/bench_night.py [--repeats 2] [--base-commit a011d47] [--keep DIR]
    python tests/bench/bench_night.py --speed [--repeats 2]     # issue 11: each change, full fidelity, accuracy

``--speed`` times, in one run, the base (today's code), each change of issue 11's night work (found by
commit subject on HEAD's history), the exact clip engine at every exposure (full fidelity) and the new
default; compares every light-curve point of the new default and of today's code with the full-fidelity
run in units of its sigma; cross-checks the full-fidelity run against the Embree ray cast; writes
``tests/bench/results/night_speed.md``.

The baseline is exported with ``git archive`` (nothing in this checkout changes) and both are run as
``python -m app night ...`` in fresh processes, alternating, ``--repeats`` times each; wall and child
CPU seconds are the minimum over the repeats. Then every ECSV of the two outputs is compared with
``compare_night.py`` (1e-12 relative, floor 1e-12 of each column's max) and the columns only the
new output has are listed. Last, the cancellation delay of ``simulate_night``: a worker thread runs a
simulation, the main thread sets ``cancel`` and measures how long the worker takes to raise
``Interrupted``. Writes ``tests/bench/results/night.md``.
"""
from __future__ import annotations

import argparse
import io
import os
import resource
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(HERE))
from compare_night import compare_dirs  # noqa: E402

ARGS = ["night", "--date", "2026-12-14", "--seed", "7", "--quiet"]


def _export(commit: str, dest: Path) -> Path:
    data = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(dest)
    return dest


def _run(src: Path, out: Path) -> tuple[float, float]:
    return _run_args(src, out, [])


CHAIN = r"""
import sys, tempfile, time
import numpy as np
from lcsim_core import night
from lcsim_core.orbit import Catalog
from lcsim_core.paths import TLE_DIR
from station_config import load_station
st, cat = load_station("pogs"), Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle")
def run(out):
    night.simulate_night(cat, st, targets=["goes 16", "goes 17"], start="2024-06-17T03:30:00",
                         stop="2024-06-17T10:30:00", model="cube", rng=np.random.default_rng(1), out_dir=out)
run(None)
for label, out in (("chain", None), ("chain + files", tempfile.mkdtemp())):
    best = min((lambda c: (run(out), time.process_time() - c)[1])(time.process_time()) for _ in range(3))
    print(label, best)
"""


def chain_cpu(src: Path) -> dict[str, float]:
    """CPU s of the exposure chain without GL (GOES 16 and 17 as convex cubes, 5,040 exposures), without
    and with writing the files, best of 3 in one process of the code at ``src``."""
    env = dict(os.environ, PYTHONPATH=str(src), MPLBACKEND="Agg")
    r = subprocess.run([sys.executable, "-c", CHAIN], cwd=src, env=env, capture_output=True, text=True, check=True)
    return {ln.rsplit(" ", 1)[0]: float(ln.rsplit(" ", 1)[1]) for ln in r.stdout.strip().splitlines()}


def cancel_delay(repeats: int = 3) -> list[float]:
    """Seconds from ``cancel.set()`` to ``Interrupted`` in a worker thread running simulate_night."""
    import numpy as np

    from lcsim_core import night
    from lcsim_core.orbit import Catalog
    from lcsim_core.paths import TLE_DIR
    from lcsim_core.progress import Interrupted
    from station_config import load_station

    station = load_station("pogs")
    catalog = Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle")
    delays = []
    for k in range(repeats):
        stop, started, box = threading.Event(), threading.Event(), {}

        def work():
            def progress(ev):
                if ev.done > 0:
                    started.set()
            try:
                with tempfile.TemporaryDirectory() as d:
                    night.simulate_night(catalog, station, targets=["goes 16", "goes 17", "goes 18"],
                                         start="2024-06-17T04:00:00", stop="2024-06-17T08:00:00",
                                         rng=np.random.default_rng(k), progress=progress, cancel=stop, out_dir=d)
            except Interrupted as exc:
                box["t"], box["cause"], box["error"] = time.perf_counter(), exc.cause, repr(exc.error)
            finally:
                started.set()

        th = threading.Thread(target=work)
        th.start()
        started.wait(300)
        time.sleep(0.2 * k)                               # cancel at different points inside a chunk
        t_set = time.perf_counter()
        stop.set()
        th.join(300)
        if box.get("cause") != "cancelled":
            raise SystemExit(f"cancel did not stop the run: {box}")
        delays.append(box["t"] - t_set)
    return delays


# ------------------------------------------------------------------ --speed: issue 11's night target
#: the chain of changes timed by --speed: (label, commit subject to find on HEAD's first-parent history
#: (robust to a rebase), extra arguments); None = the base commit / this checkout
CHAIN_STEPS = [
    ("main before issue 11 (branch base)", "^test_inversion: Cancelled from lcsim_core.progress", []),
    ("+ light-curve plot: error bars as two lines", "^plot_lightcurve: error bars as two lines", []),
    ("+ parsed IERS table cached between runs", "^time: the parsed IERS table is cached", []),
    ("+ faster ECSV value formatter", "^io.write_table: ECSV through astropy", []),
    ("+ plan chart as bands of one Axes", "^plot_plan: the object rows as bands", []),
    ("+ figures drawn in a second process", "^night: the PNG figures", []),
    ("+ exact clip engine at every exposure (fidelity 0; chunks of 256)", "^exposures.clip_engine: the merged clip",
     ["--fidelity", "0"]),
    ("+ fidelity from the noise (default 0.1 sigma; chunks of 256)", "^exposures.clip_engine: the merged clip", []),
    ("+ chunks of 1,024 exposures without GL", "^night: chunks of 1,024 exposures", []),
    ("+ figure process without multiprocessing, pipe written by a thread; TDB-TT interpolated",
     "^time.et: TDB - TT from astropy", []),
]


def _find_commit(pattern: str) -> str | None:
    r = subprocess.run(["git", "-C", str(ROOT), "log", "--first-parent", "-E", f"--grep={pattern}", "--format=%H",
                        "-n", "1", "HEAD"], capture_output=True, text=True)
    return r.stdout.strip() or None


def _run_args(src: Path, out: Path, extra: list[str], env_extra: dict | None = None) -> tuple[float, float]:
    env = dict(os.environ, PYTHONPATH=str(src), MPLBACKEND="Agg", **(env_extra or {}))
    env.pop("LCSIM_DATA", None)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "app", *ARGS, *extra, "--out", str(out)], cwd=src, env=env,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise SystemExit(f"{src} {extra}: exit {r.returncode}\n{r.stderr[-3000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def sigma_compare(ref_dir: Path, other_dir: Path) -> dict:
    """Every light-curve point's noiseless irradiance_true of ``other_dir`` against ``ref_dir`` in units
    of that exposure's sigma (irradiance_err of the reference run): count, max, share > 0.1, median,
    and the share where other's Ihat_error (if any) covers the actual difference (in Î units)."""
    import numpy as np
    from astropy.table import Table

    d, cover = [], []
    for f in sorted((ref_dir / "lightcurves").glob("*.ecsv")):
        if f.name == "simulation.ecsv":
            continue
        a = Table.read(f, format="ascii.ecsv")
        b = Table.read(other_dir / "lightcurves" / f.name, format="ascii.ecsv")
        ia, ib, s = (np.asarray(a["irradiance_true"], float), np.asarray(b["irradiance_true"], float),
                     np.asarray(a["irradiance_err"], float))
        ok = np.isfinite(ia) & np.isfinite(ib) & (s > 0)
        d.append(np.abs(ib - ia)[ok] / s[ok])
        if "Ihat_error" in b.colnames:
            ha, hb = np.asarray(a["Ihat"], float)[ok], np.asarray(b["Ihat"], float)[ok]
            e = np.asarray(b["Ihat_error"], float)[ok]
            cover.append(e + 1e-18 * np.abs(ha) >= np.abs(hb - ha))
    d = np.concatenate(d)
    return {"n": int(d.size), "max": float(d.max()), "share": float(np.mean(d > 0.1)),
            "median": float(np.median(d)), "cover": float(np.mean(np.concatenate(cover))) if cover else None}


def raycast_check(full_dir: Path, per_object: int = 30, levels=(5, 6, 7)) -> list[str]:
    """The full-fidelity run's Î (clip engine at every exposure) against the Embree ray cast
    (render.reference_irradiance) at growing sample levels on ``per_object`` evenly spread sunlit
    exposures of each object: the differences in units of each exposure's sigma (irradiance_err, in Î
    units) should fall with the level if the clip engine is exact."""
    import numpy as np
    from astropy.table import Table

    from lcsim_core import models, render

    model = models.box_wing(tracking="sun")
    rows = {lev: [] for lev in levels}
    cost = {lev: 0.0 for lev in levels}
    for f in sorted((full_dir / "lightcurves").glob("*.ecsv")):
        if f.name == "simulation.ecsv":
            continue
        t = Table.read(f, format="ascii.ecsv")
        L, O = np.asarray(t["sun_body"], float), np.asarray(t["obs_body"], float)
        ih, irr, s = (np.asarray(t[c], float) for c in ("Ihat", "irradiance_true", "irradiance_err"))
        ok = np.flatnonzero(np.isfinite(L).all(1) & (ih > 0) & (s > 0))
        idx = ok[np.unique(np.linspace(0, ok.size - 1, min(per_object, ok.size)).round().astype(int))]
        sig_hat = s[idx] * ih[idx] / irr[idx]                 # sigma in Î units
        for lev in levels:
            t0 = time.perf_counter()
            ref = render.reference_irradiance(model, L[idx], O[idx], level=lev)
            cost[lev] += time.perf_counter() - t0
            rows[lev].append(np.abs(ih[idx] - ref) / sig_hat)
    out = []
    for lev in levels:
        d = np.concatenate(rows[lev])
        out.append(f"| {lev} ({4 ** lev} samples per face) | {d.size} | {d.max():.4f} | {np.median(d):.2e} | "
                   f"{cost[lev] / d.size * 1e3:.0f} ms |")
    return out


def speed_main(a) -> int:
    """Issue 11's target: the default night against a011d47 and a full-fidelity run, in one run."""
    work = Path(tempfile.mkdtemp(prefix="bench_night_speed_")) if a.keep is None else a.keep
    work.mkdir(parents=True, exist_ok=True)
    runs = [("today (" + a.base_commit + ")", _export(a.base_commit, work / "src_base"), [], None)]
    for label, pat, extra in ([] if a.no_chain else CHAIN_STEPS):
        c = _find_commit(pat)
        if c is None:
            print(f"(skipped: no commit matching {pat!r} on HEAD)")
            continue
        runs.append((f"{label} ({c[:7]})", _export(c, work / f"src_{c[:7]}"), extra, None))
    runs.append(("+ light-curve ECSV written by the second process too: the NEW DEFAULT (this checkout)", ROOT, [],
                 None))
    runs.append(("full fidelity: this checkout, clip engine at every exposure (--fidelity 0)", ROOT,
                 ["--fidelity", "0"], None))
    cold = tempfile.mkdtemp(prefix="lcsim_cache_")
    runs.append(("new default, first run on a machine (empty IERS cache)", ROOT, [], {"LCSIM_CACHE": cold}))
    runs.append(("new default, figures in the main process (LCSIM_PLOT_WORKER=0)", ROOT, [],
                 {"LCSIM_PLOT_WORKER": "0"}))
    times = {k: [] for k in range(len(runs))}
    load0 = os.getloadavg()[0]
    for i in range(a.repeats):
        for k, (label, src, extra, env) in enumerate(runs):
            if env is not None and "LCSIM_CACHE" in env and i > 0:
                env = {"LCSIM_CACHE": tempfile.mkdtemp(prefix="lcsim_cache_")}
            out = work / f"out_{k}_{i}"
            times[k].append(_run_args(src, out, extra, env))
            print(f"{label} run {i}: wall {times[k][-1][0]:.1f} s, CPU {times[k][-1][1]:.1f} s", flush=True)
    load1 = os.getloadavg()[0]
    key = {label.split(" (")[0].split(":")[0]: k for k, (label, *_r) in enumerate(runs)}
    k_new = next(k for k, (label, *_r) in enumerate(runs) if "NEW DEFAULT" in label)
    k_full = next(k for k, (label, *_r) in enumerate(runs) if label.startswith("full fidelity"))
    k_plots = next((k for k, (label, *_r) in enumerate(runs) if label.startswith("+ figures drawn in a second")), None)
    acc_new = sigma_compare(work / f"out_{k_full}_0", work / f"out_{k_new}_0")
    acc_today = sigma_compare(work / f"out_{k_full}_0", work / "out_0_0")
    problems, added, n_values = (compare_dirs(work / "out_1_0", work / f"out_{k_plots}_0") if k_plots is not None
                                 else ([], [], 0))
    del key
    rc_rows = raycast_check(work / f"out_{k_full}_0")
    base_w = min(t[0] for t in times[0])
    lines = [
        "# The default night: issue 11's target (`python tests/bench/bench_night.py --speed`)",
        "",
        f"`lcsim night --date 2026-12-14 --seed 7` (what `make night` runs), each row a fresh process of that "
        f"code (exported with git archive), all rows in this one run, alternating, best of {a.repeats}. Machine: "
        f"{os.cpu_count()} CPUs, load average {load0:.1f} at the start, {load1:.1f} at the end (shared: compare "
        "the ratios of this run). CPU = the child's user + system seconds (with the figure process).",
        "",
        "| code | wall s | CPU s | wall speed-up vs today | this step's wall speed-up |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    prev = None
    for k, (label, *_r) in enumerate(runs):
        w, c = min(t[0] for t in times[k]), min(t[1] for t in times[k])
        chain = k <= k_new
        step = f"{prev / w:.2f}x" if (prev is not None and chain) else ""
        lines.append(f"| {label} | {w:.2f} | {c:.2f} | {base_w / w:.2f}x | {step} |")
        if chain:
            prev = w
    w_new = min(t[0] for t in times[k_new])
    lines += ["", "Rows after the new default are variants of this checkout (not steps of the chain): against the "
              f"new default, full fidelity {min(t[0] for t in times[k_full]) / w_new:.2f}x its wall time."]
    lines += [
        "",
        "Accuracy: every light-curve point's noiseless `irradiance_true` against the full-fidelity run (the "
        "exact clip engine at every exposure), in units of that exposure's sigma (`irradiance_err`):",
        "",
        "| run | points | max | share > 0.1 sigma | median | Ihat_error covers the difference |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
        f"| new default | {acc_new['n']} | {acc_new['max']:.4f} | {acc_new['share']:.2%} | {acc_new['median']:.2e} | "
        f"{'-' if acc_new['cover'] is None else format(acc_new['cover'], '.2%')} |",
        f"| today ({a.base_commit}, shadowed 128 px raster) | {acc_today['n']} | {acc_today['max']:.4f} | "
        f"{acc_today['share']:.2%} | {acc_today['median']:.2e} | - |",
        "",
        "The full-fidelity run against the Embree ray cast (`render.reference_irradiance`, independent: sampled "
        "rays) on 30 sunlit exposures per object, in units of sigma: the differences fall with the ray cast's "
        "sample level, as they must if the clip engine is exact (the ray cast's own error is what remains):",
        "",
        "| ray-cast level | points | max | median | ray cast per exposure |",
        "| --- | ---: | ---: | ---: | ---: |",
        *rc_rows,
        "",
        ("Output of the non-engine steps (main before issue 11 against the last non-engine step, "
         f"1e-12): {n_values} values, " + ("all equal." if not problems else f"{len(problems)} DIFFERENCES: "
                                          + "; ".join(problems[:5]))) if k_plots is not None else
        "(--no-chain: the non-engine steps' output comparison not run)",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / a.out_name).write_text(text)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--base-commit", default="a011d47")
    ap.add_argument("--keep", type=Path, default=None, help="keep both outputs under this directory")
    ap.add_argument("--cancel-only", action="store_true", help="only measure the cancellation delay")
    ap.add_argument("--chain-only", action="store_true", help="only the CPU of the chain without GL")
    ap.add_argument("--no-chain", action="store_true",
                    help="with --speed: only today, the new default and its variants (no per-change rows)")
    ap.add_argument("--out-name", default="night_speed.md", help="with --speed: the results file name")
    ap.add_argument("--speed", action="store_true",
                    help="issue 11: today / each change / full fidelity / new default, and the accuracy in sigma")
    a = ap.parse_args(argv)
    if a.speed:
        return speed_main(a)
    if a.chain_only:
        with tempfile.TemporaryDirectory() as d:
            base = chain_cpu(_export(a.base_commit, Path(d)))
        new = chain_cpu(ROOT)
        for k in base:
            print(f"{k}: base {base[k]:.2f} s CPU, new {new[k]:.2f} s CPU, new / base {new[k] / base[k]:.3f}")
        return 0
    if a.cancel_only:
        print("cancel delays, s:", ", ".join(f"{d:.2f}" for d in cancel_delay()))
        return 0
    work = Path(tempfile.mkdtemp(prefix="bench_night_")) if a.keep is None else a.keep
    base_src = _export(a.base_commit, work / "base_src")
    times = {"base": [], "new": []}
    for i in range(a.repeats):
        for name, src in (("base", base_src), ("new", ROOT)):
            out = work / f"{name}_{i}"
            times[name].append(_run(src, out))
            print(f"{name} run {i}: wall {times[name][-1][0]:.1f} s, CPU {times[name][-1][1]:.1f} s", flush=True)
    problems, added, n_values = compare_dirs(work / "base_0", work / "new_0")
    delays = cancel_delay()
    bw, bc = min(t[0] for t in times["base"]), min(t[1] for t in times["base"])
    nw, nc = min(t[0] for t in times["new"]), min(t[1] for t in times["new"])
    load = os.getloadavg()[0]
    lines = [
        "# Night simulation: `lcsim night --date 2026-12-14 --seed 7` before and after issue 9",
        "",
        f"Base: commit {a.base_commit} (before issue 9's first commit); new: this checkout. Each run in a fresh "
        f"process, alternating, best of {a.repeats}. Machine: {os.cpu_count()} CPUs, load average {load:.1f} "
        "(shared; compare the ratios of this run).",
        "",
        "| code | wall s | CPU s |",
        "| --- | ---: | ---: |",
        f"| base ({a.base_commit}) | {bw:.1f} | {bc:.1f} |",
        f"| new | {nw:.1f} | {nc:.1f} |",
        f"| new / base | {nw / bw:.3f} | {nc / bc:.3f} |",
        "",
        f"Output: {n_values} values compared (1e-12 relative, floor 1e-12 of each column's max): "
        + ("all equal." if not problems else f"{len(problems)} DIFFERENCES: " + "; ".join(problems[:5])),
        "Added columns: " + ("; ".join(added) if added else "none") + ".",
        "",
        "Cancellation delay (cancel set in the main thread -> Interrupted raised in the worker, 3 GEO objects, "
        "cancels at different points of a 256-exposure chunk): "
        + ", ".join(f"{d:.2f} s" for d in delays) + f" (max {max(delays):.2f} s).",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "night.md").write_text(text)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
