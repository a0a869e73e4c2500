"""The clip engine (exact polygon shadows, lcsim_core.clip) against the raster methods and the ray cast.

1. Accuracy and speed on the concave set of tests/render_cases.py (10 shapes) and the night's
   box-wing (Sun-tracking wings), random geometries including grazing and high phase angles
   (rc.random_geometries): the issue's metric |Î - Î_ref| / max(Î_ref, 0.1 median Î_ref)
   (max and mean per shape and pooled) and the plain relative error |Î - Î_ref| / Î_ref
   (over geometries with Î_ref > 1 % of the shape's median), for the clip engine, the raster
   ``pixel`` method (128², 4x MSAA, today's shadowed default) and the ``facet`` method (128²),
   against the adaptive Embree ray cast (levels raised above the older bench's: see
   ``REF_LEVELS``) whose own uncertainty (|fine - coarse| of its partly covered faces) is
   reported; steps per second of every method and of the ray cast in the same run; a plot of
   run time per step against error.
2. Steps/s of the clip engine against the raster methods on ~1k-face concave models (cross,
   open_box, wall_on_plate), cup, torus, the ~15k-face gear and four ~10^4-face models
   (rc.build_dense_cases: cup, torus, open box, wall on plate), and on the default night's
   geometries (``lcsim night
   --date 2026-12-14 --seed 7``: captured from a run of the night planner, box-wing).

Per-shape geometry counts are set by the clip engine's cost on that shape (``N_GEOM``;
``--scale`` multiplies them). The 2 cores are shared: compare ratios within the run.
Writes tests/bench/results/render_clip.md and render_clip.png.
Run: ``python tests/bench/bench_clip.py [--scale 1.0]``.
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))
sys.path.insert(0, str(HERE.parent))

from lcsim_core import clip, models, render  # noqa: E402
from lcsim_core.io import atomic_path, save_figure  # noqa: E402
from lcsim_core.shape import Assembly  # noqa: E402

import render_cases as rc  # noqa: E402

RESULTS = HERE / "results"
#: geometries per shape (set by the ray cast's cost: 0.3-25 steps/s; the clip engine's compiled
#: kernel runs 5-1,500 steps/s on these shapes)
N_GEOM = {"box_wing": 1000, "wall_on_plate": 350, "open_box": 400, "cup": 100, "hollow_sphere": 200,
          "plate_stack": 250, "cross": 350, "open_sheet": 350, "sat_panels": 60, "gear": 30, "torus": 150}
#: (detect, coarse, fine) sample levels of the reference: 4**level points per face
REF_LEVELS = {"box_wing": (5, 6, 7)}
REF_DEFAULT = (3, 5, 6)


def _faces(obj):
    return obj.merged.n_faces if isinstance(obj, Assembly) else obj.n_faces


def _timed(fn, *a, **k):
    t = time.perf_counter()
    out = fn(*a, **k)
    return out, time.perf_counter() - t


def _methods(obj, L, O, n_raster_timing=1000, rng=None):
    """{method: (Î, seconds per step, error estimate)} for clip, pixel and facet on the same
    geometries. The raster methods are timed on ``n_raster_timing`` further random geometries in
    one call (their per-call set-up would otherwise dominate small batches); the clip engine, whose
    per-call cost is small, is timed on the geometries themselves."""
    out = {}
    clip.clip_render(obj, L[:1], O[:1])                              # warm caches
    res, t = _timed(clip.clip_render, obj, L, O)
    out["clip"] = (res.Ihat, t / len(L), res.error_estimate)
    Lt, Ot = rc.random_geometries(rng or np.random.default_rng(0), n_raster_timing)
    for method in ("pixel", "facet"):
        render.normalized_irradiance(obj, L[:1], O[:1], engine="shadowed", method=method)
        r = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method)
        _, t = _timed(render.normalized_irradiance, obj, Lt, Ot, engine="shadowed", method=method)
        out[method] = (r.Ihat, t / n_raster_timing, r.error_estimate)
    return out


def bench_accuracy(rng, scale, only=None):
    cases = {"box_wing": models.box_wing(tracking="sun")}
    cases.update(rc.build_cases())
    if only:
        cases = {k: v for k, v in cases.items() if k in only}
    rows, pooled = [], {m: [] for m in ("clip", "pixel", "facet")}
    pooled_plain = {m: [] for m in pooled}
    pooled_unc, plot = [], {m: [] for m in pooled}
    totals = {m: [0, 0.0] for m in list(pooled) + ["ray"]}
    for name, obj in cases.items():
        n = max(4, int(round(N_GEOM[name] * scale)))
        L, O = rc.random_geometries(rng, n)
        lv = REF_LEVELS.get(name, REF_DEFAULT)
        (ref, unc), t_ref = _timed(rc.ray_reference, obj, L, O, levels=lv)
        meth = _methods(obj, L, O, rng=rng)
        scale_ref = np.maximum(ref, 0.1 * np.median(ref))
        bright = ref > 0.01 * np.median(ref)
        u = unc / scale_ref
        pooled_unc.append(u)
        totals["ray"][0] += n
        totals["ray"][1] += t_ref
        row = {"shape": name, "faces": _faces(obj), "n": n, "levels": lv, "unc_max": u.max(), "unc_mean": u.mean(),
               "ray_sps": n / t_ref}
        for m, (ihat, t, est) in meth.items():
            e = np.abs(ihat - ref) / scale_ref
            plain = np.abs(ihat - ref)[bright] / ref[bright]
            pooled[m].append(e)
            pooled_plain[m].append(plain)
            totals[m][0] += n
            totals[m][1] += t * n
            row[m] = (e.max(), e.mean(), plain.max() if plain.size else np.nan,
                      plain.mean() if plain.size else np.nan, 1.0 / t)
            plot[m].append((t, e.mean(), name))
            if m == "clip":
                inside = np.abs(ihat - ref) <= unc + 1e-9 * scale_ref
                row["clip_within_unc"] = float(np.mean(inside))
                row["clip_est_max"] = float(np.max(est / scale_ref))
                # the geometries outside the reference's stated uncertainty: the clip engine's other
                # narrow phase (numpy/GEOS) on them, and the ray cast again with 16x the detect samples
                out_ix = np.flatnonzero(~inside)[:40]
                row["n_outside"] = int((~inside).sum())
                if len(out_ix):
                    import os
                    os.environ["LCSIM_CLIP_KERNEL"] = "0"
                    try:
                        alt = clip.clip_irradiance(obj, L[out_ix], O[out_ix])
                    finally:
                        del os.environ["LCSIM_CLIP_KERNEL"]
                    row["kernel_vs_geos"] = float(np.max(np.abs(ihat[out_ix] - alt) / scale_ref[out_ix]))
                    lv2 = (lv[0] + 2, lv[1] + 1, lv[2] + 1)
                    ref2, _ = rc.ray_reference(obj, L[out_ix], O[out_ix], levels=lv2)
                    row["outside_err"] = float(np.max(np.abs(ihat[out_ix] - ref[out_ix]) / scale_ref[out_ix]))
                    row["outside_err_fine"] = float(np.max(np.abs(ihat[out_ix] - ref2) / scale_ref[out_ix]))
                    row["fine_levels"] = lv2
                else:
                    row["kernel_vs_geos"] = row["outside_err"] = row["outside_err_fine"] = 0.0
                    row["fine_levels"] = None
        rows.append(row)
        print(f"{name:14s} n={n:5d} faces={row['faces']:6d} ref unc max {u.max():.1e} | " +
              " | ".join(f"{m} max {row[m][0]:.2e} mean {row[m][1]:.2e} {row[m][4]:.0f}/s" for m in pooled) +
              f" | ray {row['ray_sps']:.1f}/s", flush=True)
    pool = {m: np.concatenate(pooled[m]) for m in pooled}
    pool_plain = {m: np.concatenate(pooled_plain[m]) for m in pooled}
    pu = np.concatenate(pooled_unc)
    return rows, pool, pool_plain, pu, totals, plot


def _plot(plot, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 5))
    for m, mk in (("clip", "o"), ("pixel", "s"), ("facet", "^")):
        t = np.array([p[0] for p in plot[m]]) * 1e3
        e = np.maximum(np.array([p[1] for p in plot[m]]), 1e-9)
        ax.scatter(t, e, marker=mk, label=m)
        for tt, ee, nm in zip(t, e, [p[2] for p in plot[m]]):
            if m == "clip":
                ax.annotate(nm, (tt, ee), fontsize=6, xytext=(3, 3), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("run time per step, ms (2 shared cores, llvmpipe for the raster methods)")
    ax.set_ylabel("mean |Î - Î_ref| / max(Î_ref, 0.1 median)")
    ax.set_title("clip (exact) vs raster methods, per shape; error floor = ray-cast reference")
    ax.axhline(1.5e-3, color="grey", lw=0.7, ls="--")
    ax.text(ax.get_xlim()[0] * 1.1, 1.6e-3, "mean target 0.15 %", fontsize=7, color="grey")
    ax.legend()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def _night_geometries():
    """(L, O) of every engine call of the default night, captured from the night planner."""
    import contextlib
    import io
    import tempfile
    from app import cli
    cap = []
    orig = render.normalized_irradiance

    def spy(shape, sun_body, obs_body, *a, **k):
        cap.append((np.array(sun_body), np.array(obs_body)))
        return orig(shape, sun_body, obs_body, *a, **k)

    render.normalized_irradiance = spy
    try:
        with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(io.StringIO()):
            cli.main(["night", "--date", "2026-12-14", "--seed", "7", "--out", tmp])
    finally:
        render.normalized_irradiance = orig
    return cap


def bench_speed(rng):
    import os
    lines = []
    names = (("cross", 2000, 1000), ("open_box", 2000, 1000), ("wall_on_plate", 2000, 1000), ("cup", 300, 300),
             ("torus", 500, 300), ("gear", 100, 300), ("cup_10k", 300, 300), ("torus_10k", 300, 300),
             ("open_box_10k", 300, 300), ("wall_on_plate_10k", 300, 300))
    cases = rc.build_cases(include=[n for n, _, _ in names])
    cases.update(rc.build_dense_cases(include=[n for n, _, _ in names]))
    for name, n, nr in names:
        obj = cases[name]
        L, O = rc.random_geometries(rng, n)
        meth = _methods(obj, L, O, nr, rng)
        sps = {m: 1.0 / v[1] for m, v in meth.items()}
        # the numpy/GEOS narrow phase (the kernel's cross-check) on a few of the same steps
        k = max(2, n // 100)
        os.environ["LCSIM_CLIP_KERNEL"] = "0"
        try:
            _, t = _timed(clip.clip_render, obj, L[:k], O[:k])
        finally:
            del os.environ["LCSIM_CLIP_KERNEL"]
        sps["clip_geos"] = k / t
        lines.append((f"{name} ({_faces(obj)} faces; clip {n}, raster {nr} random steps)", sps))
        print(lines[-1], flush=True)
    geoms = _night_geometries()
    bw = models.box_wing(tracking="sun")
    n = sum(len(g[0]) for g in geoms)
    sps = {}
    clip.clip_render(bw, geoms[0][0][:1], geoms[0][1][:1])
    _, t = _timed(lambda: [clip.clip_render(bw, a, b) for a, b in geoms])
    sps["clip"] = n / t
    sps["clip_geos"] = sps["clip"]            # assemblies of convex parts: the numpy/GEOS path is the default
    for method in ("pixel", "facet"):
        _, t = _timed(lambda: [render.normalized_irradiance(bw, a, b, engine="shadowed", method=method)
                               for a, b in geoms])
        sps[method] = n / t
    lines.append((f"default night (box-wing, {n} steps in {len(geoms)} calls)", sps))
    # accuracy on a sample of the night's steps
    Lall = np.vstack([g[0] for g in geoms])
    Oall = np.vstack([g[1] for g in geoms])
    sel = np.random.default_rng(1).choice(len(Lall), min(200, len(Lall)), replace=False)
    ref, unc = rc.ray_reference(bw, Lall[sel], Oall[sel], levels=(6, 7, 8))
    sc = np.maximum(ref, 0.1 * np.median(ref))
    night_err = {}
    for m, fn in (("clip", lambda: clip.clip_irradiance(bw, Lall[sel], Oall[sel])),
                  ("pixel", lambda: render.normalized_irradiance(bw, Lall[sel], Oall[sel], engine="shadowed",
                                                                 method="pixel").Ihat),
                  ("facet", lambda: render.normalized_irradiance(bw, Lall[sel], Oall[sel], engine="shadowed",
                                                                 method="facet").Ihat),
                  ("convex (no shadows)", lambda: render.convex_irradiance(bw, Lall[sel], Oall[sel]))):
        e = np.abs(fn() - ref) / sc
        night_err[m] = (e.max(), e.mean())
    return lines, night_err, ((unc / sc).max(), (unc / sc).mean())


def bench_convergence(rng, n=40):
    """Clip engine against the ray cast at rising sample levels: if the engine is exact, the
    difference falls with the reference's own uncertainty."""
    cases = {"box_wing": models.box_wing(tracking="sun")}
    cases.update(rc.build_cases(include=["wall_on_plate"]))
    lines = ["# Clip engine: difference from the ray cast as the ray cast's sample level rises", "",
             f"`python tests/bench/bench_clip.py --convergence` ({n} random geometries per shape, incl. grazing "
             "and high phase; levels = (detect, coarse, fine), 4**level samples per face)", "",
             "| shape | ref levels | ray s/step | max |clip - ref| | mean |clip - ref| | ref unc max | ref unc mean |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for name, obj in cases.items():
        L, O = rc.random_geometries(rng, n)
        got = clip.clip_irradiance(obj, L, O)
        levels = [(2, 4, 5), (3, 5, 6), (4, 6, 7), (6, 7, 8)] if name == "box_wing" else \
            [(2, 4, 5), (3, 5, 6), (4, 6, 7)]
        for lv in levels:
            (ref, unc), t = _timed(rc.ray_reference, obj, L, O, levels=lv)
            sc = np.maximum(ref, 0.1 * np.median(ref))
            d = np.abs(got - ref) / sc
            lines.append(f"| {name} | {lv} | {t / n:.2f} | {d.max():.1e} | {d.mean():.1e} | {(unc / sc).max():.1e} | "
                         f"{(unc / sc).mean():.1e} |")
            print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    with atomic_path(RESULTS / "render_clip_convergence.md") as tmp:
        tmp.write_text(text)
    print(text)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=1.0, help="multiply the per-shape geometry counts")
    ap.add_argument("--only", nargs="*", default=None, help="shapes to run (default: all; for trials)")
    ap.add_argument("--no-speed", action="store_true", help="skip part 2 (run it alone with --speed-only)")
    ap.add_argument("--speed-only", action="store_true",
                    help="only part 2, written to results/render_clip_speed.md (run it on a quiet machine)")
    ap.add_argument("--convergence", action="store_true",
                    help="only the convergence check (writes render_clip_convergence.md)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(2026)
    if args.convergence:
        bench_convergence(rng)
        return
    t0 = time.perf_counter()
    if args.speed_only:
        speed, night_err, night_unc = bench_speed(rng)
        text = "\n".join(["# Clip engine speed (part 2 of bench_clip.py)", "",
                          f"`python tests/bench/bench_clip.py --speed-only`; {_stamp(time.perf_counter() - t0)}", ""]
                         + _speed_lines(speed, night_err, night_unc)) + "\n"
        RESULTS.mkdir(exist_ok=True)
        with atomic_path(RESULTS / "render_clip_speed.md") as tmp:
            tmp.write_text(text)
        print(text)
        return
    rows, pool, pool_plain, pu, totals, plot = bench_accuracy(rng, args.scale, args.only)
    _plot(plot, RESULTS / "render_clip.png")
    if args.no_speed:
        speed, night_err, night_unc = [], {}, (np.nan, np.nan)
    else:
        speed, night_err, night_unc = bench_speed(rng)
    wall = time.perf_counter() - t0
    try:
        import os
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    out = ["# Clip engine (exact polygon shadows) vs raster methods vs ray cast", "",
           f"`python tests/bench/bench_clip.py --scale {args.scale:g}`; {platform.node()}, "
           f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average "
           f"{load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f} (2 shared cores; ratios within this run). "
           f"Total {wall:.0f} s.", "",
           "Reference: adaptive Embree ray cast (tests/render_cases.py `ray_reference`): every lit and facing "
           "face sampled at 4^detect points, faces whose samples disagree at 4^coarse and 4^fine; its stated "
           "uncertainty is |fine - coarse| summed over those faces (column `ref unc`). It can miss a shadow sliver "
           "narrower than the detect grid (the raised detect level of the box-wing is why).", "",
           "Errors: `max`/`mean` of |Î - Î_ref| / max(Î_ref, 0.1 median Î_ref); `plain` = |Î - Î_ref| / Î_ref "
           "over geometries with Î_ref > 1 % of the median (max / mean). steps/s: each method on the same "
           "geometries (raster methods: 128² tiles, pixel with 4x MSAA, on Mesa llvmpipe, timed on 1,000 further "
           "random geometries in one call; clip timed on the shape's n geometries).", "",
           "| shape | faces | n | ref levels | ref unc max / mean | clip max | clip mean | clip plain max / mean "
           "| clip within ref unc | pixel max | pixel mean | facet max | facet mean | clip steps/s | pixel steps/s "
           "| facet steps/s | ray steps/s |",
           "| --- | ---: | ---: | --- | --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
           "| ---: | ---: |"]
    for r in rows:
        c, p, f = r["clip"], r["pixel"], r["facet"]
        out.append(f"| {r['shape']} | {r['faces']} | {r['n']} | {r['levels']} | {r['unc_max']:.1e} / "
                   f"{r['unc_mean']:.1e} | {c[0]:.2e} | {c[1]:.2e} | {c[2]:.1e} / {c[3]:.1e} | "
                   f"{100 * r['clip_within_unc']:.0f} % | {p[0]:.2e} | {p[1]:.2e} | {f[0]:.2e} | {f[1]:.2e} | "
                   f"{c[4]:.1f} | {p[4]:.0f} | {f[4]:.0f} | {r['ray_sps']:.1f} |")
    out += ["", "Geometries where the clip engine differs from the ray cast by more than the ray cast's stated "
            "uncertainty (up to 40 per shape re-checked): the clip engine's other narrow phase (numpy/GEOS, "
            "LCSIM_CLIP_KERNEL=0) on them, and the ray cast again with 16x the detect samples (a shadow sliver "
            "narrower than the detect grid is what the reference misses).", "",
            "| shape | outside unc | max |kernel - numpy/GEOS| | max err vs ref | max err vs finer ref (levels) |",
            "| --- | ---: | ---: | ---: | --- |"]
    for r in rows:
        out.append(f"| {r['shape']} | {r['n_outside']} of {r['n']} | {r['kernel_vs_geos']:.1e} | "
                   f"{r['outside_err']:.1e} | {r['outside_err_fine']:.1e} {r['fine_levels'] or ''} |")
    npool = len(pool["clip"])
    out += ["", f"Pooled over {npool} geometries ({len(rows)} shapes): reference uncertainty max {pu.max():.1e}, "
            f"mean {pu.mean():.1e}.", "",
            "| method | pooled max | pooled mean | plain max | plain mean | steps/s (all shapes, total time) |",
            "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for m in ("clip", "pixel", "facet"):
        out.append(f"| {m} | {pool[m].max():.2e} | {pool[m].mean():.2e} | {pool_plain[m].max():.2e} | "
                   f"{pool_plain[m].mean():.2e} | {totals[m][0] / totals[m][1]:.1f} |")
    out.append(f"| ray cast (reference) | - | - | - | - | {totals['ray'][0] / totals['ray'][1]:.1f} |")
    out += ["", "![run time against error](render_clip.png)", ""]
    out += _speed_lines(speed, night_err, night_unc) if speed else \
        ["Speed: `--speed-only`, results/render_clip_speed.md."]
    text = "\n".join(out) + "\n"
    RESULTS.mkdir(exist_ok=True)
    with atomic_path(RESULTS / "render_clip.md") as tmp:
        tmp.write_text(text)
    print(text)


def _stamp(wall):
    import os
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    return (f"{platform.node()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average "
            f"{load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f} (2 shared cores; ratios within this run). Total {wall:.0f} s.")


def _speed_lines(speed, night_err, night_unc):
    out = ["## Speed", "",
            "clip: the default (compiled kernel for single concave shapes; the numpy/GEOS narrow phase for the "
            "night's assembly of convex parts); clip numpy/GEOS: the same engine with LCSIM_CLIP_KERNEL=0.", "",
            "| model | clip steps/s | clip numpy/GEOS steps/s | pixel steps/s | facet steps/s | clip / pixel |",
            "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for label, s in speed:
        out.append(f"| {label} | {s['clip']:.1f} | {s['clip_geos']:.1f} | {s['pixel']:.0f} | {s['facet']:.0f} | "
                   f"{s['clip'] / s['pixel']:.2f}x |")
    out += ["", f"Default night, 200 of its steps against the ray cast (levels (6, 7, 8), uncertainty max "
            f"{night_unc[0]:.1e}, mean {night_unc[1]:.1e}):", "", "| method | max | mean |", "| --- | ---: | ---: |"]
    for m, (mx, mn) in night_err.items():
        out.append(f"| {m} | {mx:.2e} | {mn:.2e} |")
    return out


if __name__ == "__main__":
    main()
