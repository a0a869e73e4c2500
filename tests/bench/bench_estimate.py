"""The raster engine's per-call error estimate against the exact clip engine (issue 11 item 2).

The shadowed engine (lcsim_core.render, methods "pixel" and "facet") reports, per step, an
error estimate from the scene itself: a second render of the same steps at half the
resolution, compared block by block (pixel) or face by face (facet)
(:func:`lcsim_core.render.two_resolution_estimate`, est = A sqrt(V) + B |D| + C M). This bench

1. ``--fit``: fits (A, B, C) per method and resolution on the DEVELOPMENT shapes only
   (``DEV_SHAPES``, geometry seed ``FIT_SEED``): for each direction (B/A, C/A) on a grid, the
   scale that covers a set share of the development steps, keeping the direction with the
   smallest median estimate / actual; the share is the smallest whose leave-one-shape-out
   coverage reaches ``LOSO_TARGET``. It writes results/render_estimate_fit.md with the table
   pasted into render.EST_CONSTANTS.
2. (default) validates the estimate as the engine reports it
   (``normalized_irradiance(engine="shadowed", method=..., resolution=...)``) on fresh
   geometries (seed ``VAL_SEED``) of the development shapes and of the HELD-OUT shapes (never
   used in fitting): coverage = share of steps with estimate >= actual error, tightness =
   median estimate / actual over the steps whose actual error exceeds ``TIGHT_FLOOR`` (both in
   the issue's metric |Î - Î_ref| / max(Î_ref, 0.1 median Î_ref)); the facet method's older
   single-pass estimate (estimate="model") alongside; the estimate's cost (the half-resolution
   render) against the render alone, same run.
3. The clip engine's own estimate (a round-off bound) against its numpy/GEOS narrow phase
   (LCSIM_CLIP_KERNEL=0) on a few shapes.
4. ``--cost``: the estimate's run time against the render alone, best of 3
   (results/render_estimate_cost.md).

Reference: the clip engine (lcsim_core.clip.clip_render, exact to round-off; tests/bench/
results/render_clip.md). Shapes: tests/render_cases.py plus the night's box-wing.
Writes tests/bench/results/render_estimate.md. Run: ``python tests/bench/bench_estimate.py
[--fit] [--n 300]``. The machine's cores are shared: timings are ratios within one run.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))
sys.path.insert(0, str(HERE.parent))

from lcsim_core import clip, models, render  # noqa: E402
from lcsim_core.io import atomic_path  # noqa: E402

import render_cases as rc  # noqa: E402

RESULTS = HERE / "results"
#: shapes the estimate's constants are fitted on (the same five the facet model was fitted on)
DEV_SHAPES = ("wall_on_plate", "cup", "plate_stack", "sat_panels", "torus")
#: held out: never used to fit anything of the estimate
HELD_SHAPES = ("open_box", "hollow_sphere", "cross", "open_sheet", "gear", "box_wing_g1")
FIT_SEED, VAL_SEED = 1, 2
FIT_COVERS = (0.95, 0.96, 0.97, 0.98, 0.99)
LOSO_TARGET = 0.955
FIT_RES = (64, 128, 256, 512)
VAL_RES = (128, 256, 512)
#: tightness is the median over steps whose actual error (issue metric) exceeds this
TIGHT_FLOOR = 1e-5
CLIP_CHECK = ("cross", "open_sheet", "wall_on_plate", "box_wing_g1")


def _cases(names):
    c = rc.build_cases([x for x in names if x != "box_wing_g1"])
    if "box_wing_g1" in names:
        c["box_wing_g1"] = models.box_wing(grid=1, tracking="sun")
    return {n: c[n] for n in names}


def _geoms(seed, k, n):
    return rc.random_geometries(np.random.default_rng([seed, k]), n)


def _floor(ref):
    return np.maximum(ref, 0.1 * np.median(ref))


def _terms(obj, method, r, L, O):
    """(Î, sqrt V, |D|, M) at resolution r, by the renderer's own capture (as normalized_irradiance)."""
    out = []
    for res in (r, r // 2):
        rend = render.ShadowRenderer(obj, res, method=method)
        rend.capture = True
        got = rend.render(L, O)
        out.append((got, rend.last_detail, rend.last_error, rend.shape.n_faces))
        rend.release()
    (i1, d1, m1, nf), (i2, d2, _, _) = out
    sv, D = render.two_resolution_terms(method, i1, i2, d1, d2, nf)
    return i1, sv, D, (m1 if method == "facet" else np.zeros_like(sv))


def _fit_direction(parts, method, cover):
    """(A, B, C) with the smallest median est/actual among the grid directions, scaled to cover
    ``cover`` of the steps in ``parts`` (list of (e, sqrt V, |D|, M) in the metric's units)."""
    e, sv, D, M = (np.concatenate(c) for c in zip(*parts))
    big = e > TIGHT_FLOOR
    best = None
    for b in (0.0, 0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0):
        for c in ((0.0,) if method == "pixel" else (0.0, 0.05, 0.1, 0.25, 0.5)):
            base = sv + b * D + c * M
            ratio = np.where(base > 0, e / np.maximum(base, 1e-300), np.where(e > 0, 1e300, 0.0))
            s = np.quantile(ratio, cover)
            if not np.isfinite(s):
                continue
            med = float(np.median(s * base[big] / e[big]))
            if best is None or med < best[0]:
                best = (med, s, s * b, s * c)
    return best[1:]


def _apply(k, part):
    e, sv, D, M = part
    return k[0] * sv + k[1] * D + k[2] * M


def fit(n):
    """Constants per method and resolution from the development shapes only. The coverage level
    fitted to is the smallest of FIT_COVERS whose leave-one-shape-out coverage (fit on four
    development shapes, score the fifth) reaches LOSO_TARGET: a margin for shapes not fitted on,
    chosen without the held-out shapes."""
    cases = _cases(DEV_SHAPES)
    geo = {name: _geoms(FIT_SEED, k, n) for k, name in enumerate(cases)}
    refs = {name: clip.clip_render(obj, *geo[name]).Ihat for name, obj in cases.items()}
    table, lines = {}, []
    for method in ("pixel", "facet"):
        table[method] = {}
        for r in FIT_RES:
            parts = {}
            for name, obj in cases.items():
                ihat, sv, D, M = _terms(obj, method, r, *geo[name])
                fl = _floor(refs[name])
                parts[name] = (np.abs(ihat - refs[name]) / fl, sv / fl, D / fl, M / fl)
            chosen = None
            for cover in FIT_COVERS:
                got = []
                for out in parts:
                    k = _fit_direction([v for q, v in parts.items() if q != out], method, cover)
                    got.append(_apply(k, parts[out]) >= parts[out][0])
                loso = float(np.mean(np.concatenate(got)))
                chosen = (cover, loso)
                if loso >= LOSO_TARGET:
                    break
            cover, loso = chosen
            k = _fit_direction(list(parts.values()), method, cover)
            e = np.concatenate([v[0] for v in parts.values()])
            est = np.concatenate([_apply(k, v) for v in parts.values()])
            c, med, nb = _stats(e, est)
            table[method][r] = tuple(round(float(x), 4) for x in k)
            lines.append(f"| {method} {r}² | {cover:.2f} | {loso * 100:.1f} % | {k[0]:.4f} | {k[1]:.4f} | "
                         f"{k[2]:.4f} | {c * 100:.1f} % | {med:.2f} ({nb}) |")
            print(lines[-1], flush=True)
    print("EST_CONSTANTS =", table)
    return table, lines


def _stats(e, est):
    cov = float(np.mean(est >= e)) if len(e) else float("nan")
    big = e > TIGHT_FLOOR
    med = float(np.median(est[big] / e[big])) if big.any() else float("nan")
    return cov, med, int(big.sum())


def validate(n):
    names = DEV_SHAPES + HELD_SHAPES
    cases = _cases(names)
    rows, pooled, cost = [], {}, {}
    for k, (name, obj) in enumerate(cases.items()):
        L, O = _geoms(VAL_SEED, k, n)
        t0 = time.perf_counter()
        ref = clip.clip_render(obj, L, O).Ihat
        t_clip = time.perf_counter() - t0
        fl = _floor(ref)
        group = "dev" if name in DEV_SHAPES else "held-out"
        faces = (obj.merged if hasattr(obj, "merged") else obj).n_faces
        for method in ("pixel", "facet"):
            for r in VAL_RES:
                render.normalized_irradiance(obj, L[:2], O[:2], engine="shadowed", method=method, resolution=r)
                t0 = time.perf_counter()
                plain = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method, resolution=r,
                                                     estimate=None)
                t_plain = time.perf_counter() - t0
                t0 = time.perf_counter()
                res = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method, resolution=r)
                t_est = time.perf_counter() - t0
                e = np.abs(res.Ihat - ref) / fl
                est = res.error_estimate / fl
                cov, med, nb = _stats(e, est)
                line = (f"| {name} | {group} | {faces} | {method} {r}² | {len(e)} | {e.mean() * 100:.3f} | "
                        f"{e.max() * 100:.2f} | {cov * 100:.1f} % | {med:.2f} ({nb}) |")
                key = (group, method, r)
                pooled.setdefault(key, [[], []])
                pooled[key][0].append(e)
                pooled[key][1].append(est)
                if method == "facet":
                    mres = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method, resolution=r,
                                                        estimate="model")
                    mc, mm, _ = _stats(np.abs(mres.Ihat - ref) / fl, mres.error_estimate / fl)
                    line += f" {mc * 100:.1f} % / {mm:.1f} |"
                    pooled.setdefault(key + ("model",), [[], []])
                    pooled[key + ("model",)][0].append(np.abs(mres.Ihat - ref) / fl)
                    pooled[key + ("model",)][1].append(mres.error_estimate / fl)
                else:
                    line += " - |"
                line += f" {t_est / t_plain:.2f} |"
                cost.setdefault((method, r), []).append(t_est / t_plain)
                rows.append(line)
                print(line, flush=True)
        print(f"  {name}: clip reference {len(L) / t_clip:,.0f} steps/s", flush=True)
    summary = []
    for (group, method, r, *model), (es, ests) in pooled.items():
        if model:
            continue
        e, est = np.concatenate(es), np.concatenate(ests)
        cov, med, nb = _stats(e, est)
        per = [_stats(a, b)[0] for a, b in zip(es, ests)]
        mline = "-"
        if method == "facet":
            me, mest = (np.concatenate(x) for x in pooled[(group, method, r, "model")])
            mc, mm, _ = _stats(me, mest)
            mline = f"{mc * 100:.1f} % / {mm:.1f}"
        summary.append(f"| {group} | {method} {r}² | {len(e)} | {cov * 100:.1f} % | {min(per) * 100:.1f} % | "
                       f"{med:.2f} ({nb}) | {mline} | {np.median(cost[(method, r)]):.2f} |")
    return rows, summary


def clip_check(n):
    cases = _cases(CLIP_CHECK)
    rows = []
    old = os.environ.get("LCSIM_CLIP_KERNEL")
    try:
        for k, (name, obj) in enumerate(cases.items()):
            L, O = _geoms(VAL_SEED + 10, k, n)
            os.environ["LCSIM_CLIP_KERNEL"] = "1"
            a = clip.clip_render(obj, L, O)
            os.environ["LCSIM_CLIP_KERNEL"] = "0"
            b = clip.clip_render(obj, L, O)
            fl = _floor(b.Ihat)
            diff = np.abs(a.Ihat - b.Ihat) / fl
            est = a.error_estimate / fl
            cov = float(np.mean(est >= diff))
            nz = diff > 0
            med = float(np.median(est[nz] / diff[nz])) if nz.any() else float("nan")
            rows.append(f"| {name} | {len(L)} | {diff.max():.1e} | {est.max():.1e} | {cov * 100:.1f} % | "
                        f"{med:.2g} ({int(nz.sum())} steps with a difference) |")
            print(rows[-1], flush=True)
    finally:
        if old is None:
            os.environ.pop("LCSIM_CLIP_KERNEL", None)
        else:
            os.environ["LCSIM_CLIP_KERNEL"] = old
    return rows


COST_SHAPES = ("cross", "torus", "box_wing_g1")


def cost(n):
    """Run time of a call with the two-resolution estimate against the render alone (estimate=None),
    best of 3 (wall and process CPU, which includes llvmpipe's threads), same geometries."""
    from timing import best_of
    cases = _cases(COST_SHAPES)
    rows = []
    for k, (name, obj) in enumerate(cases.items()):
        L, O = _geoms(VAL_SEED + 20, k, n)
        faces = (obj.merged if hasattr(obj, "merged") else obj).n_faces
        for method in ("pixel", "facet"):
            for r in VAL_RES:
                def call(est):
                    return lambda: render.normalized_irradiance(obj, L, O, engine="shadowed", method=method,
                                                                resolution=r, estimate=est)
                call("two-resolution")()
                w0, c0, _ = best_of(call(None))
                w1, c1, _ = best_of(call("two-resolution"))
                extra = ""
                if method == "facet":
                    w2, c2, _ = best_of(call("model"))
                    extra = f" {w2 / w0:.2f} |"
                else:
                    extra = " - |"
                rows.append(f"| {name} | {faces} | {method} {r}² | {n / w0:,.0f} | {n / w1:,.0f} | {w1 / w0:.2f} | "
                            f"{c1 / c0:.2f} |" + extra)
                print(rows[-1], flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit", action="store_true", help="fit the constants on the development shapes and stop")
    ap.add_argument("--n", type=int, default=300, help="random geometries per shape")
    ap.add_argument("--cost", action="store_true", help="only time the estimate against the render alone")
    ap.add_argument("--n-clip", type=int, default=60, help="geometries per shape of the clip-engine check")
    args = ap.parse_args()
    if args.fit:
        t0 = time.perf_counter()
        table, lines = fit(args.n)
        text = "\n".join([
            "# Raster error estimate: constants fitted on the development shapes",
            "",
            f"`python tests/bench/bench_estimate.py --fit --n {args.n}`; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
            f"{time.perf_counter() - t0:.0f} s. Shapes: {', '.join(DEV_SHAPES)}, {args.n} geometries each (seed "
            f"{FIT_SEED}); reference: the clip engine. `fit cover`: the coverage the scale was set to, the smallest of "
            f"{FIT_COVERS} whose leave-one-shape-out coverage reached {LOSO_TARGET:.1%} (`LOSO`). Then A, B, C "
            "(render.EST_CONSTANTS) and the fit's own coverage and median est/actual on all development steps.",
            "",
            "| setting | fit cover | LOSO | A | B | C | covers | median est/actual |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
            *lines,
            "",
            f"EST_CONSTANTS = {table}",
            ""])
        RESULTS.mkdir(exist_ok=True)
        with atomic_path(RESULTS / "render_estimate_fit.md") as tmp:
            tmp.write_text(text)
        print(f"wrote {RESULTS / 'render_estimate_fit.md'}")
        return
    if args.cost:
        t0 = time.perf_counter()
        rows = cost(args.n)
        load = os.getloadavg()
        text = "\n".join([
            "# Raster error estimate: what it costs",
            "",
            f"`python tests/bench/bench_estimate.py --cost --n {args.n}`; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
            f"load average {load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f} (2 shared cores); {time.perf_counter() - t0:.0f} s. "
            f"{args.n} random geometries per call, best of 3. `plain`: estimate=None (the render alone); `with "
            "estimate`: the default two-resolution estimate (a second render at r/2); ratios of wall and process "
            "CPU time (llvmpipe's threads included); `model`: the facet method's single-pass estimate, wall ratio.",
            "",
            "| shape | faces | setting | plain steps/s | with estimate steps/s | wall ratio | CPU ratio | model |",
            "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |",
            *rows,
            ""])
        RESULTS.mkdir(exist_ok=True)
        with atomic_path(RESULTS / "render_estimate_cost.md") as tmp:
            tmp.write_text(text)
        print(f"wrote {RESULTS / 'render_estimate_cost.md'}")
        return
    t0 = time.perf_counter()
    rows, summary = validate(args.n)
    crow = clip_check(args.n_clip)
    load = os.getloadavg()
    text = "\n".join([
        "# Raster engine: per-call error estimate against the exact clip engine",
        "",
        f"`python tests/bench/bench_estimate.py --n {args.n}`; {platform.node()}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average {load[0]:.1f}/{load[1]:.1f}/"
        f"{load[2]:.1f} (2 shared cores); total {time.perf_counter() - t0:.0f} s.",
        "",
        "Estimate: `normalized_irradiance(engine=\"shadowed\", method, resolution)`'s `error_estimate` "
        "(two-resolution: a second render at r/2, A sqrt(V) + B |D| + C M, render.EST_CONSTANTS), constants "
        f"fitted by `--fit` on the development shapes {', '.join(DEV_SHAPES)} (geometry seed {FIT_SEED}; "
        f"results/render_estimate_fit.md); validated here on fresh geometries (seed {VAL_SEED}) of those and "
        f"of the held-out shapes {', '.join(HELD_SHAPES)}, which no constant was fitted on. Reference: the clip "
        "engine (exact to round-off). Geometries: rc.random_geometries (a quarter at phase 120-175 deg, a "
        "quarter with the Sun within 5 deg of a box face plane).",
        "",
        "Metric: e = |Î - Î_ref| / max(Î_ref, 0.1 median Î_ref), the estimate in the same units. "
        "`covers`: share of steps with estimate >= e (target >= 95 %). `median est/actual`: over steps with "
        f"e > {TIGHT_FLOOR:g} (count in brackets; target <= 3). `model`: the facet method's older single-pass "
        "estimate (estimate=\"model\"), coverage / median ratio. `cost`: wall time with the estimate over "
        "the render alone (estimate=None), one call each on a loaded machine (noisy; best-of-3 timings in "
        "results/render_estimate_cost.md).",
        "",
        "## Pooled",
        "",
        "| shapes | setting | steps | covers | worst shape covers | median est/actual | model | cost |",
        "| --- | --- | ---: | ---: | ---: | ---: | --- | ---: |",
        *summary,
        "",
        "## Per shape",
        "",
        "| shape | group | faces | setting | steps | mean e % | max e % | covers | median est/actual | model | cost |",
        "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | --- | ---: |",
        *rows,
        "",
        "## Clip engine: its round-off bound against its numpy/GEOS narrow phase",
        "",
        "The compiled kernel's `error_estimate` (a round-off bound) against |kernel - numpy/GEOS| "
        "(LCSIM_CLIP_KERNEL=0), same metric.",
        "",
        "| shape | steps | max difference | max estimate | covers | median est / difference |",
        "| --- | ---: | ---: | ---: | ---: | --- |",
        *crow,
        "",
    ])
    RESULTS.mkdir(exist_ok=True)
    with atomic_path(RESULTS / "render_estimate.md") as tmp:
        tmp.write_text(text)
    print(f"wrote {RESULTS / 'render_estimate.md'}")


if __name__ == "__main__":
    main()
