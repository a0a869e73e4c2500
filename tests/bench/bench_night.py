"""``lcsim night --date 2026-12-14 --seed 7``: this checkout against the commit before issue 9, in one run.

    python tests/bench/bench_night.py [--repeats 2] [--base-commit a011d47] [--keep DIR]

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
    env = dict(os.environ, PYTHONPATH=str(src), MPLBACKEND="Agg")
    env.pop("LCSIM_DATA", None)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "app", *ARGS, "--out", str(out)], cwd=src, env=env,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise SystemExit(f"{src}: exit {r.returncode}\n{r.stderr[-3000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--base-commit", default="a011d47")
    ap.add_argument("--keep", type=Path, default=None, help="keep both outputs under this directory")
    ap.add_argument("--cancel-only", action="store_true", help="only measure the cancellation delay")
    ap.add_argument("--chain-only", action="store_true", help="only the CPU of the chain without GL")
    a = ap.parse_args(argv)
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
