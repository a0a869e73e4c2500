"""The clip engine's compiled kernel (lcsim_core.clipkernel) against an older revision of it, in one
process on the same inputs: steps/s of each, and how far their covered fractions differ.

The older kernel is the file ``lcsim_core/clipkernel.py`` at ``--ref`` (default ``main``), taken with
``git show`` and imported as a separate module (numba compiles it once, ~40 s, cached under the
system's temporary directory). Both run the way the engine runs them (``clip._kernel_block``: the
steps split over ``LCSIM_CLIP_THREADS`` or one thread per core), interleaved, best of ``--reps``
wall times per model; also the thread CPU time of one thread (less sensitive to the other jobs on a
shared machine) and this tree's whole engine call (``clip.clip_render``: facet sum, bookkeeping).
Models: the concave set's cross, open_box, wall_on_plate, torus, cup, gear
(tests/render_cases.py) and its ~10^4-face versions (``build_dense_cases``).
Writes tests/bench/results/render_clip_ab.md.
Run: ``python tests/bench/bench_clip_kernel_ab.py [--ref main] [--reps 3]``.
"""
from __future__ import annotations

import argparse
import importlib
import inspect
import os
import platform
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE.parent))

from lcsim_core import clip, clipkernel  # noqa: E402
from lcsim_core.io import atomic_path  # noqa: E402

import render_cases as rc  # noqa: E402

RESULTS = HERE / "results"
#: (model, steps)
MODELS = (("cross", 1000), ("open_box", 1000), ("wall_on_plate", 1000), ("torus", 300), ("cup", 200),
          ("gear", 40), ("cup_10k", 150), ("torus_10k", 150), ("open_box_10k", 150), ("wall_on_plate_10k", 150))


def _old_kernel(ref):
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{ref}:lcsim_core/clipkernel.py"], check=True,
                         capture_output=True, text=True).stdout
    d = Path(tempfile.gettempdir()) / "lcsim_bench_clip_ab"
    d.mkdir(exist_ok=True)
    path = d / "clipkernel_ref.py"
    if not path.exists() or path.read_text() != src:
        path.write_text(src)
    sys.path.insert(0, str(d))                   # a plain import: numba's cache finds it by name
    try:
        return importlib.import_module("clipkernel_ref")
    finally:
        sys.path.remove(str(d))


def _run(K, st, L, O, workers, new=False):
    n = len(L)
    out = np.empty((n, st.m))
    counters = np.zeros((n, 16), dtype=np.int64)
    tri, normals, recv_ok, face_part, pivots = st.kernel_arrays()
    args = (tri, normals, L, O, recv_ok, face_part, st.part_convex, st.two_sided, True, 1e-12 * st.radius,
            np.zeros((0, n, 3, 3)), pivots, out, counters)
    # a kernel that takes the occluder pairs (clip.quad_pairs) gets them (and is called as clip does)
    nparam = len(inspect.signature(K.covered_fractions.py_func).parameters)
    quads = nparam > 18
    patches = nparam > 22 and clip._PATCHES and clip._PLANES
    qq = (st.kernel_quads(patches) if clip._QUADS else (np.zeros((0, 4), np.int64),) * 2) if quads else None
    if nparam > 20:               # and the coplanar planes (clip.plane_groups)
        qq = qq + (st.kernel_planes() if clip._PLANES else (np.full(st.m, -1, np.int64), np.zeros(0)))
    if nparam > 22:               # and the convex coplanar patches (clip.convex_patches)
        qq = qq + (st.kernel_patches() if patches else clip.Patches.empty()).kernel_args()
    if nparam > 29:               # and the planes' front boxes (clip.plane_fronts)
        qq = qq + (st.kernel_fronts() if patches and clip._FRONTS and st.n_parts == 1
                   else (np.zeros((0, 2, 6)), np.zeros((0, 2), np.int64)))
    t0 = time.perf_counter()
    if quads:
        if workers <= 1:
            K.covered_fractions(*args, 0, n, K.FC, 1, *qq)
        else:
            with ThreadPoolExecutor(workers) as ex:
                list(ex.map(lambda w: K.covered_fractions(*args, w, n, K.FC, workers, *qq), range(workers)))
    elif workers <= 1:
        K.covered_fractions(*args, 0, n)
    elif new:                   # as this tree's engine: interleaved steps
        with ThreadPoolExecutor(workers) as ex:
            list(ex.map(lambda w: K.covered_fractions(*args, w, n, K.FC, workers), range(workers)))
    else:                       # as the older engine: contiguous step ranges
        edges = np.linspace(0, n, workers + 1).astype(int)
        with ThreadPoolExecutor(workers) as ex:
            list(ex.map(lambda w: K.covered_fractions(*args, int(edges[w]), int(edges[w + 1])), range(workers)))
    return out, time.perf_counter() - t0, counters.sum(axis=0) / n


def _cpu1(K, st, L, O):
    t = time.thread_time()
    _run(K, st, L, O, 1)
    return (time.thread_time() - t) / len(L)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", default="main", help="git revision of the older kernel (default main)")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--only", nargs="*", default=None)
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    old = _old_kernel(args.ref)
    rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", args.ref], capture_output=True,
                         text=True).stdout.strip()
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    names = [m for m in MODELS if not args.only or m[0] in args.only]
    cases = rc.build_cases(include=[n for n, _ in names])
    cases.update(rc.build_dense_cases(include=[n for n, _ in names]))
    workers = clip._kernel_threads(10**6, 10**6)
    rng = np.random.default_rng(2026)
    rows = []
    for name, n in names:
        obj = cases[name]
        st = clip._static(obj)
        L, O = rc.random_geometries(rng, n)
        L, O = np.ascontiguousarray(L), np.ascontiguousarray(O)
        for K in (old, clipkernel):                    # compile / load, warm caches
            _run(K, st, L[:2], O[:2], 1)
        best = {"old": np.inf, "new": np.inf}
        outs = {}
        for _ in range(args.reps):
            for lab, K in (("old", old), ("new", clipkernel)):
                out, t, cnt = _run(K, st, L, O, workers, new=K is clipkernel)
                best[lab] = min(best[lab], t)
                outs[lab] = (out, cnt)
        k = max(4, n // 5)
        cpu = {lab: min(_cpu1(K, st, L[:k], O[:k]) for _ in range(2)) for lab, K in (("old", old), ("new", clipkernel))}
        clip.clip_render(obj, L[:2], O[:2])
        t_eng = np.inf
        for _ in range(args.reps):
            t = time.perf_counter()
            res = clip.clip_render(obj, L, O)
            t_eng = min(t_eng, time.perf_counter() - t)
        d = float(np.max(np.abs(outs["old"][0] - outs["new"][0])))
        row = {"name": name, "faces": st.m, "n": n, "old": n / best["old"], "new": n / best["new"],
               "cpu_old": 1e3 * cpu["old"], "cpu_new": 1e3 * cpu["new"], "engine": n / t_eng, "diff": d,
               "stats": res.stats}
        rows.append(row)
        print(f"{name:18s} {st.m:6d} faces: ref {row['old']:8.1f}/s  new {row['new']:8.1f}/s  "
              f"x{row['new'] / row['old']:.2f}  (1-thread CPU {row['cpu_old']:.2f} -> {row['cpu_new']:.2f} ms/step)  "
              f"engine {row['engine']:.1f}/s  max|d frac| {d:.1e}", flush=True)
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    out = ["# Clip kernel: this tree against an older revision (same process, same inputs)", "",
           f"`python tests/bench/bench_clip_kernel_ab.py --ref {args.ref}` (ref {rev}, this tree {head}); "
           f"{platform.node()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average "
           f"{load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f} (2 shared cores; ratios within this run). "
           f"{workers} kernel threads, best of {args.reps} interleaved runs per model. "
           f"Total {time.perf_counter() - t_start:.0f} s.", "",
           "steps/s: the kernel alone (covered fractions of every face), as each revision's engine calls it (ref: contiguous step ranges per thread; new: interleaved steps). 1-thread CPU: "
           "thread CPU time of one thread on the first fifth of the steps (best of 2). engine: this tree's whole "
           f"`clip.clip_render` call (exact facet sum, kernel, deficit; best of {args.reps}). max |d frac|: the largest difference "
           "of a face's covered fraction between the two kernels (round-off: both are exact).", "",
           "| model | faces | steps | ref steps/s | new steps/s | new / ref | 1-thread CPU ref, ms/step | "
           "1-thread CPU new, ms/step | engine steps/s (new) | max abs d covered fraction | pieces / step "
           "| candidates clipped / step | skipped as covered / step | fragment overflows |",
           "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        s = r["stats"]
        out.append(f"| {r['name']} | {r['faces']} | {r['n']} | {r['old']:.1f} | {r['new']:.1f} | "
                   f"{r['new'] / r['old']:.2f}x | {r['cpu_old']:.2f} | {r['cpu_new']:.2f} | {r['engine']:.1f} | "
                   f"{r['diff']:.1e} | {s['triples'] / r['n']:.0f} | {s['candidates_clipped'] / r['n']:.0f} | "
                   f"{s['skipped_covered'] / r['n']:.0f} | {s['fragment_overflows']} |")
    text = "\n".join(out) + "\n"
    RESULTS.mkdir(exist_ok=True)
    with atomic_path(RESULTS / "render_clip_ab.md") as tmp:
        tmp.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
