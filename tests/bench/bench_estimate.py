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
5. ``--calls [--fit]``: the per-call statements from the two renders alone (render.call_error_estimate;
   results/render_call_estimate*.md); ``--spot [--fit]``: the per-call statements from a spot check
   against the clip engine (estimate="checked", render.spot_check_estimate; results/render_spot*.md),
   fitted on the development ten, checked on 22 held-out shapes, with its cost. Both cache their renders
   in ``--cache`` (a first run renders every shape: ~3 min per shape on 2 cores).

Reference: the clip engine (lcsim_core.clip.clip_render, exact to round-off; tests/bench/
results/render_clip.md). Shapes: tests/render_cases.py plus the night's box-wing.
Writes tests/bench/results/render_estimate.md. Run: ``python tests/bench/bench_estimate.py
[--fit] [--n 300] [--calls | --spot [--fit]]``. The machine's cores are shared: timings are ratios within one run.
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
#: fresh: built (render_cases.build_fresh_cases) after every constant of the estimates was set, and
#: never used for anything but this check (the held-out six were looked at while the estimate's form
#: and the RMS statement's beta were explored)
FRESH_SHAPES = ("l_bracket", "truss", "ziggurat", "dish_feed", "fin_array")
#: a second fresh set (render_cases.build_fresh2_cases), built after the first had been looked at
FRESH2_SHAPES = ("star_prism", "bored_block", "i_beam", "pocket_slab")
#: a third fresh set (render_cases.build_fresh3_cases), built before the spot-checked estimate's
#: constants were fitted and never used for anything but checking it
FRESH3_SHAPES = ("crenel_ring", "honeycomb", "dish_bus", "t_slot")
#: a fourth (render_cases.build_fresh4_cases), built after the spot check's last change, for its final check
FRESH4_SHAPES = ("nested_frames", "stepped_well", "pin_plate", "arch_block")
#: a fifth (render_cases.build_fresh5_cases), built before the spot check's third form was fitted
FRESH5_SHAPES = ("louvre", "tube_cross", "spiral_steps", "grille")
#: shapes the PER-CALL estimate is fitted on: the five development shapes and, since the first fresh
#: set showed the fit on five shapes did not carry over (pixel 88-94 % coverage), that set too; the
#: held-out six and FRESH2_SHAPES check it
CALL_DEV_SHAPES = DEV_SHAPES + FRESH_SHAPES
FIT_SEED, VAL_SEED = 1, 2
FIT_COVERS = (0.95, 0.96, 0.97, 0.98, 0.99)
LOSO_TARGET = 0.955
FIT_RES = (64, 128, 256, 512)
VAL_RES = (128, 256, 512)
#: tightness is the median over steps whose actual error (issue metric) exceeds this
TIGHT_FLOOR = 1e-5
CLIP_CHECK = ("cross", "open_sheet", "wall_on_plate", "box_wing_g1")


def _cases(names):
    c = rc.build_cases([x for x in names if x != "box_wing_g1" and x not in FRESH_SHAPES + FRESH2_SHAPES
                        + FRESH3_SHAPES + FRESH4_SHAPES + FRESH5_SHAPES])
    c.update(rc.build_fresh_cases([x for x in names if x in FRESH_SHAPES]))
    c.update(rc.build_fresh2_cases([x for x in names if x in FRESH2_SHAPES]))
    c.update(rc.build_fresh3_cases([x for x in names if x in FRESH3_SHAPES]))
    c.update(rc.build_fresh4_cases([x for x in names if x in FRESH4_SHAPES]))
    c.update(rc.build_fresh5_cases([x for x in names if x in FRESH5_SHAPES]))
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


def _write(name, text):
    """Write results/<name> atomically and say so."""
    RESULTS.mkdir(exist_ok=True)
    with atomic_path(RESULTS / name) as tmp:
        tmp.write_text(text)
    print(f"wrote {RESULTS / name}")


def _stats(e, est):
    cov = float(np.mean(est >= e)) if len(e) else float("nan")
    big = e > TIGHT_FLOOR
    med = float(np.median(est[big] / e[big])) if big.any() else float("nan")
    return cov, med, int(big.sum())


def validate(n):
    names = DEV_SHAPES + HELD_SHAPES + FRESH_SHAPES + FRESH2_SHAPES
    cases = _cases(names)
    rows, pooled, cost = [], {}, {}
    for k, (name, obj) in enumerate(cases.items()):
        L, O = _geoms(VAL_SEED, k, n)
        t0 = time.perf_counter()
        ref = clip.clip_render(obj, L, O).Ihat
        t_clip = time.perf_counter() - t0
        fl = _floor(ref)
        group = ("dev" if name in DEV_SHAPES else "held-out" if name in HELD_SHAPES else
                 "fresh" if name in FRESH_SHAPES else "fresh2")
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


# --------------------------------------------------------------------------- per-call estimate (--calls)

#: calls per shape: batches of random geometries and light-curve arcs of a tumbling object
CALL_BATCH, CALL_ARC = 24, 48
#: (geometry seed, calls of each kind per shape) of the fit (development shapes only) and of the
#: validation: the held-out shapes at VAL_SEED, the development shapes at a third, fresh seed
CALL_FIT = ((FIT_SEED, 8), (VAL_SEED, 10))
CALL_VAL_HELD, CALL_VAL_DEV = (VAL_SEED, 10), (3, 10)
CALL_RES = (64, 128, 256, 512)


def _arc(rng, n):
    """(L, O) body frame over a light-curve arc: fixed inertial Sun and observer directions (phase
    5-150 deg), the body spinning at a constant rate about a random axis (60-720 deg over the arc)
    from a random attitude."""
    from scipy.spatial.transform import Rotation
    s = rng.normal(size=3)
    s /= np.linalg.norm(s)
    ph = np.radians(rng.uniform(5.0, 150.0))
    p = np.cross(s, rng.normal(size=3))
    p /= np.linalg.norm(p)
    o = np.cos(ph) * s + np.sin(ph) * p
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    total = np.radians(rng.uniform(60.0, 720.0))
    R0 = Rotation.random(random_state=rng)
    ang = np.linspace(0.0, total, n)
    inv = (Rotation.from_rotvec(ang[:, None] * axis) * R0).inv()       # inertial -> body
    return inv.apply(np.tile(s, (n, 1))), inv.apply(np.tile(o, (n, 1)))


def _call_geoms(seed, k, n_batch, n_arc):
    """All steps of a shape's calls: n_batch batches of CALL_BATCH random geometries (the
    validation's _geoms, grazing and high phase included), then n_arc arcs of CALL_ARC steps.
    Returns L, O, call id per step, kind per call (0 batch, 1 arc)."""
    rng = np.random.default_rng([seed, k, 77])
    Ls, Os, cid, kind = [], [], [], []
    for i in range(n_batch):
        L, O = _geoms(seed * 1000 + i, k, CALL_BATCH)
        Ls.append(L), Os.append(O), kind.append(0)
        cid += [len(kind) - 1] * CALL_BATCH
    for i in range(n_arc):
        L, O = _arc(rng, CALL_ARC)
        Ls.append(L), Os.append(O), kind.append(1)
        cid += [len(kind) - 1] * CALL_ARC
    return np.concatenate(Ls), np.concatenate(Os), np.array(cid), np.array(kind)


def _collect_calls(name, obj, seed, k, n_each, cache: Path):
    """Per step: the clip reference, Î of both methods at 64-512 px and the two-resolution terms
    (sqrt V, |D|) at 128-512 (each step rendered once per resolution: the terms of r and r/2 share
    renders; a step's tile does not depend on the batch, tests/test_render_shadow.py). Cached."""
    f = cache / f"{name}_s{seed}_b{n_each}x{CALL_BATCH}_a{n_each}x{CALL_ARC}.npz"
    if f.exists():
        return dict(np.load(f))
    L, O, cid, kind = _call_geoms(seed, k, n_each, n_each)
    d = {"L": L, "O": O, "cid": cid, "kind": kind, "ref": clip.clip_render(obj, L, O).Ihat}
    for method in ("pixel", "facet"):
        got = {}
        for r in CALL_RES:
            rend = render.ShadowRenderer(obj, r, method=method)
            rend.capture = True
            ih = rend.render(L, O)
            got[r] = (ih, rend.last_detail, rend.shape.n_faces)
            rend.release()
            d[f"{method}_I{r}"] = ih
            if method == "facet":
                d[f"{method}_M{r}"] = rend.last_error
        for r in CALL_RES[1:]:
            (i1, d1, nf), (i2, d2, _) = got[r], got[r // 2]
            d[f"{method}_sv{r}"], d[f"{method}_D{r}"] = render.two_resolution_terms(method, i1, i2, d1, d2, nf)
        print(f"  {name} seed {seed}: {method} rendered", flush=True)
    cache.mkdir(parents=True, exist_ok=True)
    with atomic_path(f) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **d)
    return d


def _per_call(d, method, r, constants=(1.0, 1.0), beta_rms=None):
    """Per call: (actual RMS, actual worst step, estimate RMS, estimate worst, kind, steps) in the
    metric e_j = |Î_j - Î_ref,j| / max(Î_ref,j, render.call_floor(Î_ref of the call)); the estimate
    from render.call_error_estimate on the call's own Î (no reference)."""
    ih, ref = d[f"{method}_I{r}"], d["ref"]
    rows = []
    for c in np.unique(d["cid"]):
        sel = d["cid"] == c
        fr = np.maximum(ref[sel], render.call_floor(ref[sel])) + 1e-300
        e = np.abs(ih[sel] - ref[sel]) / fr
        sv, D = d[f"{method}_sv{r}"][sel], d[f"{method}_D{r}"][sel]
        er, em = render.call_error_estimate(method, r, ih[sel], sv, D, constants=constants, beta_rms=beta_rms)
        # expected_rel_error as normalized_irradiance reports it with the two-resolution estimate
        if method == "pixel":
            old = render.expected_error(r)
        else:
            a, b, cc = render._est_constants(method, r)
            step = a * sv + b * D + cc * d[f"{method}_M{r}"][sel]
            old = float(np.max(step / np.maximum(ih[sel], 0.1 * np.median(ih[sel]) + 1e-300)))
        rows.append((np.sqrt(np.mean(e * e)), e.max(), er, em, d["kind"][c], sel.sum(), e.mean(), old))
    return np.array(rows, dtype=np.float64)


def _call_stats(act, est):
    ok = act > TIGHT_FLOOR
    cov = float(np.mean(est >= act)) if len(act) else float("nan")
    med = float(np.median(est[ok] / act[ok])) if ok.any() else float("nan")
    return cov, med, int(ok.sum())


def _fit_k(rows_by_shape, col, cover):
    """Scale covering ``cover`` of the pooled calls (actual / unit estimate quantile)."""
    x = np.concatenate(list(rows_by_shape.values()))
    act, unit = x[:, col], x[:, col + 2]
    ratio = np.where(unit > 0, act / np.maximum(unit, 1e-300), np.where(act > 0, np.inf, 0.0))
    return float(np.quantile(ratio, cover))


#: candidate weights of the totals' difference in the RMS statement (render.CALL_EST_BETA_RMS)
BETA_GRID = (0.0, 1.0, 2.0, 3.0, 5.0, 8.0, 20.0)


def _log_spread(rows_by_shape, col):
    """Standard deviation of log(actual / unit estimate) over the pooled calls with actual >
    TIGHT_FLOOR: the spread that sets how tight any scale covering 95 % can be (for a log-normal
    ratio, the 96 % quantile over the median is exp(1.75 sd))."""
    x = np.concatenate(list(rows_by_shape.values()))
    ok = (x[:, col] > TIGHT_FLOOR) & (x[:, col + 2] > 0)
    return float(np.std(np.log(x[ok, col] / x[ok, col + 2])))


def _fit_rms(rows, col=0, target=None):
    """(k, fit cover, LOSO coverage) of one statement (col 0 the RMS, 1 the worst step): the cover level is the smallest of FIT_COVERS
    whose leave-one-shape-out coverage reaches LOSO_TARGET; k the pooled quantile at it."""
    for cover in FIT_COVERS:
        hit = []
        for out in rows:
            kk = _fit_k({q: v for q, v in rows.items() if q != out}, col, cover)
            hit.append(kk * rows[out][:, col + 2] >= rows[out][:, col])
        loso = float(np.mean(np.concatenate(hit)))
        if loso >= (LOSO_TARGET if target is None else target):
            break
    return _fit_k(rows, col, cover), cover, loso


def _fit_both(rows, setting, lines, target=None) -> tuple:
    """(k_rms, k_max) of one setting by :func:`_fit_rms` (RMS statement: columns 0 / 2, worst step: 1 / 3),
    with the fit's own row appended to ``lines`` (and printed)."""
    ks, desc = [], []
    x = np.concatenate(list(rows.values()))
    for col in (0, 1):
        kk, cover, loso = _fit_rms(rows, col, target)
        cov, med, nb = _call_stats(x[:, col], kk * x[:, col + 2])
        ks.append(round(kk, 4))
        desc.append(f"{cover:.2f} | {loso * 100:.1f} % | {kk:.4f} | {cov * 100:.1f} % | {med:.2f} ({nb})")
    lines.append(f"| {setting} | " + " | ".join(desc) + " |")
    print(lines[-1], flush=True)
    return tuple(ks)


def calls_beta(data):
    """The RMS statement's beta per method and resolution (render.CALL_EST_BETA_RMS): of BETA_GRID,
    the one whose fitted estimate (the fit's own cover rule, :func:`_fit_rms`) sits at the lowest
    median estimate / actual over the development calls. Also the spread of log(actual / unit) per
    beta (for a log-normal ratio, the 96 % quantile over the median is exp(1.75 sd)): a single beta
    for every setting chosen by the least worst-case excess spread was tried on these calls and
    dropped, as facet 256² then needs the 98 % cover to pass the leave-one-shape-out check (median
    3.77x on the development calls, against 2.77x with the per-setting choice)."""
    settings = [(m, r) for m in ("pixel", "facet") for r in VAL_RES]
    choice, lines = {}, []
    for method, r in settings:
        cells = []
        best = None
        for beta in BETA_GRID:
            rows = {name: np.concatenate([_per_call(d, method, r, beta_rms=beta) for d in ds])
                    for name, ds in data.items()}
            k, cover, _ = _fit_rms(rows)
            x = np.concatenate(list(rows.values()))
            med = _call_stats(x[:, 0], k * x[:, 2])[1]
            cells.append(f"{med:.2f} @ {cover:.2f} / {_log_spread(rows, 0):.3f}")
            if best is None or med < best[0]:
                best = (med, beta)
        choice.setdefault(method, {})[r] = best[1]
        lines.append(f"| {method} {r}² | " + " | ".join(cells) + f" | {best[1]:g} |")
    return choice, lines


def calls_fit(cache):
    """k_rms and k_max per method and resolution from the development shapes' calls only
    (CALL_FIT: two geometry seeds, 36 calls per shape); the coverage level is the smallest of
    FIT_COVERS whose leave-one-shape-out coverage reaches LOSO_TARGET (as for the per-step
    constants)."""
    cases = _cases(CALL_DEV_SHAPES)
    data = {name: [_collect_calls(name, obj, seed, k, n, cache) for seed, n in CALL_FIT]
            for k, (name, obj) in enumerate(cases.items())}
    betas, beta_lines = calls_beta(data)
    print("CALL_EST_BETA_RMS =", betas, flush=True)
    table, lines = {}, []
    for method in ("pixel", "facet"):
        table[method] = {}
        for r in VAL_RES:
            rows = {name: np.concatenate([_per_call(d, method, r, beta_rms=betas[method][r]) for d in ds])
                    for name, ds in data.items()}
            table[method][r] = _fit_both(rows, f"{method} {r}²", lines)
    print("CALL_EST_CONSTANTS =", table)
    return table, lines, betas, beta_lines


def calls_validate(cache):
    """The fitted per-call estimate (render.CALL_EST_CONSTANTS) on fresh calls of the development
    (seed CALL_VAL_DEV) and the held-out shapes (CALL_VAL_HELD); and a check that normalized_irradiance reports the same
    call_error_rms / call_error_max for one call per shape and setting."""
    names = CALL_DEV_SHAPES + HELD_SHAPES + FRESH2_SHAPES
    cases = _cases(names)
    rows, pooled, consist = [], {}, []
    for k, (name, obj) in enumerate(cases.items()):
        group = "dev" if name in CALL_DEV_SHAPES else "held-out" if name in HELD_SHAPES else "fresh2"
        seed, n_each = CALL_VAL_DEV if group == "dev" else CALL_VAL_HELD
        d = _collect_calls(name, obj, seed, k, n_each, cache)
        first = d["cid"] == 0
        for method in ("pixel", "facet"):
            for r in VAL_RES:
                x = _per_call(d, method, r, constants=None)
                pooled.setdefault((group, method, r), {})[name] = x
                cr, mr, nr = _call_stats(x[:, 0], x[:, 2])
                cm, mm, nm = _call_stats(x[:, 1], x[:, 3])
                kinds = []
                for kd in (0, 1):
                    s = x[:, 4] == kd
                    a, b = _call_stats(x[s, 0], x[s, 2])[0], _call_stats(x[s, 1], x[s, 3])[0]
                    kinds.append(f"{a * 100:.0f} / {b * 100:.0f} %")
                # the older expected_rel_error: pixel a fitted mean (against the call's mean error),
                # facet the largest per-step estimate (against the call's worst step)
                oc, om, _ = _call_stats(x[:, 6] if method == "pixel" else x[:, 1], x[:, 7])
                rows.append(f"| {name} | {group} | {method} {r}² | {len(x)} | {np.median(x[:, 0]) * 100:.3f} | "
                            f"{np.median(x[:, 1]) * 100:.2f} | {cr * 100:.0f} % | {mr:.2f} | {cm * 100:.0f} % | "
                            f"{mm:.2f} | {kinds[0]} | {kinds[1]} | {oc * 100:.0f} % / {om:.2f} |")
                print(rows[-1], flush=True)
                got = render.normalized_irradiance(obj, d["L"][first], d["O"][first], engine="shadowed", method=method,
                                                   resolution=r, estimate="two-resolution")
                consist.append(max(abs(got.call_error_rms / x[0, 2] - 1), abs(got.call_error_max / x[0, 3] - 1)))
    summary, by_kind = [], []
    for (group, method, r), per in pooled.items():
        x = np.concatenate(list(per.values()))
        cr, mr, nr = _call_stats(x[:, 0], x[:, 2])
        cm, mm, nm = _call_stats(x[:, 1], x[:, 3])
        wr = min(per, key=lambda q: _call_stats(per[q][:, 0], per[q][:, 2])[0])
        wm = min(per, key=lambda q: _call_stats(per[q][:, 1], per[q][:, 3])[0])
        tr = max(per, key=lambda q: _call_stats(per[q][:, 0], per[q][:, 2])[1])
        tm = max(per, key=lambda q: _call_stats(per[q][:, 1], per[q][:, 3])[1])
        worst_rms = _call_stats(per[wr][:, 0], per[wr][:, 2])[0]
        summary.append(
            f"| {group} | {method} {r}² | {len(x)} | {cr * 100:.1f} % | {worst_rms * 100:.0f} % ({wr}) | "
            f"{mr:.2f} | {_call_stats(per[tr][:, 0], per[tr][:, 2])[1]:.2f} ({tr}) | "
            f"{cm * 100:.1f} % | {_call_stats(per[wm][:, 1], per[wm][:, 3])[0] * 100:.0f} % ({wm}) | {mm:.2f} | "
            f"{_call_stats(per[tm][:, 1], per[tm][:, 3])[1]:.2f} ({tm}) | "
            f"{_call_stats(x[:, 6] if method == 'pixel' else x[:, 1], x[:, 7])[0] * 100:.0f} % / "
            f"{_call_stats(x[:, 6] if method == 'pixel' else x[:, 1], x[:, 7])[1]:.2f} |")
        for kd, what in ((0, "batches"), (1, "arcs")):
            y = x[x[:, 4] == kd]
            a, b = _call_stats(y[:, 0], y[:, 2]), _call_stats(y[:, 1], y[:, 3])
            by_kind.append(f"| {group} | {method} {r}² | {what} | {len(y)} | {a[0] * 100:.1f} % | {a[1]:.2f} | "
                           f"{b[0] * 100:.1f} % | {b[1]:.2f} |")
    return rows, summary, by_kind, max(consist)


def calls_main(args):
    t0 = time.perf_counter()
    stamp = time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())
    common = [
        f"Calls per shape: {{n}} batches of {CALL_BATCH} random geometries (the per-step validation's "
        "rc.random_geometries: a quarter at phase 120-175 deg, a quarter grazing) and {n} light-curve arcs of "
        f"{CALL_ARC} steps (a tumbling object: fixed inertial Sun and observer directions, phase 5-150 deg, a "
        "constant spin about a random axis, 60-720 deg over the arc, from a random attitude). Metric per step: "
        "e_j = |Î_j - Î_ref,j| / max(Î_ref,j, render.call_floor(Î_ref)), the floor 0.1 x the median Î_ref over "
        "the call's steps (over its lit steps where more than half are dark); the estimate uses the call's own Î "
        "(no reference). Statements: `rms` = sqrt(mean_j e_j^2) of the call, `worst` = max_j e_j of the call. "
        "Reference: the clip engine (exact to round-off)."]
    if args.fit:
        table, lines, betas, beta_lines = calls_fit(args.cache)
        text = "\n".join([
            "# Raster engine: per-call estimate, constants fitted on the development shapes",
            "",
            f"`python tests/bench/bench_estimate.py --calls --fit`; {stamp}, {time.perf_counter() - t0:.0f} s "
            "(renders cached). Shapes: " + ", ".join(CALL_DEV_SHAPES) + " (geometry seeds and calls of each kind per "
            f"shape: {CALL_FIT}).",
            "",
            common[0].format(n="n"),
            "",
            "Estimate (render.call_error_estimate): u_j = sqrt(V_j + (beta D_j)^2) / max(Î_j, call_floor(Î)); rms "
            "= k_rms sqrt(mean u_j^2) (beta = render.CALL_EST_BETA_RMS), worst = k_max max u_j (beta = "
            f"render.CALL_EST_BETA = {render.CALL_EST_BETA:g}).",
            "",
            "The RMS statement's beta per setting (calls_beta): of the grid, the one whose fitted estimate (the "
            "same fit and cover rule as below) sits at the lowest median estimate / actual over the development "
            "calls. Cells: that median @ the fit cover / the spread, the standard deviation of log(actual RMS / "
            f"unit estimate) over the development calls with actual > {TIGHT_FLOOR:g}.",
            "",
            "| setting | " + " | ".join(f"beta {b:g}" for b in BETA_GRID) + " | chosen |",
            "| --- | " + " | ".join("---:" for _ in BETA_GRID) + " | ---: |",
            *beta_lines,
            "",
            "Each k: the quantile `fit cover` of actual / unit "
            f"estimate over the pooled development calls, `fit cover` the smallest of {FIT_COVERS} whose "
            f"leave-one-shape-out coverage (`LOSO`) reached {LOSO_TARGET:.1%}; then the fit's own coverage and median "
            "estimate / actual on those calls.",
            "",
            "| setting | rms: fit cover | LOSO | k_rms | covers | median est/actual | worst: fit cover | LOSO | k_max | "
            "covers | median est/actual |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
            *lines,
            "",
            f"CALL_EST_BETA_RMS = {betas}",
            f"CALL_EST_CONSTANTS = {table}",
            ""])
        _write("render_call_estimate_fit.md", text)
        return
    rows, summary, by_kind, consist = calls_validate(args.cache)
    load = os.getloadavg()
    text = "\n".join([
        "# Raster engine: per-call error estimate (call_error_rms, call_error_max) against the exact clip engine",
        "",
        f"`python tests/bench/bench_estimate.py --calls`; {platform.node()}, {stamp}, load average "
        f"{load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f}; {time.perf_counter() - t0:.0f} s (renders cached in --cache).",
        "",
        common[0].format(n=CALL_VAL_HELD[1]),
        "",
        "Estimate: `normalized_irradiance(engine=\"shadowed\", method, resolution, estimate=\"two-resolution\")`'s "
        "`call_error_rms` and `call_error_max` (render.call_error_estimate with render.CALL_EST_CONSTANTS, fitted "
        f"by `--calls --fit` on the development shapes {', '.join(CALL_DEV_SHAPES)}, (seed, calls of each kind) "
        f"{CALL_FIT}: the five shapes of the per-step fit and the first fresh set, render_cases.build_fresh_cases, "
        "added after it showed that a fit on five shapes did not carry over); validated here on fresh calls of "
        f"those (seed {CALL_VAL_DEV[0]}), of the held-out shapes {', '.join(HELD_SHAPES)} (seed {CALL_VAL_HELD[0]}), "
        "which no constant was fitted on, and of the `fresh2` shapes "
        f"{', '.join(FRESH2_SHAPES)} (seed {CALL_VAL_HELD[0]}; render_cases.build_fresh2_cases, built after the "
        "first fresh set had been looked at). The bench evaluates "
        "render.call_error_estimate on the calls' terms from one "
        "render per resolution of all the shape's calls together (720 steps); normalized_irradiance on the first "
        f"call of each shape and setting alone (24 steps) gave the same figures to a relative {consist:.1e} (a "
        "step's Î rendered alone and inside a large batch differs by up to ~1e-4 of the call's peak: float32 "
        "sums; the difference of two renders carries it).",
        "",
        "`covers`: share of calls with estimate >= actual (target >= 95 %); `median est/actual` over calls with "
        f"actual > {TIGHT_FLOOR:g} (target <= 3). `expected_rel_error`: the older per-call figure, unchanged "
        "(covers / median figure over actual): for the pixel method render.expected_error (a fitted mean over "
        "random geometries of many shapes, not from the scene) against the call's MEAN error; for the facet "
        "method with the two-resolution estimate the largest per-step estimate over max(Î, 0.1 median Î) "
        "against the call's worst step.",
        "",
        "## Pooled",
        "",
        "| shapes | setting | calls | rms covers | worst shape | rms median est/actual | loosest shape | "
        "worst-step covers | worst shape | worst-step median est/actual | loosest shape | expected_rel_error |",
        "| --- | --- | ---: | ---: | --- | ---: | --- | ---: | --- | ---: | --- | --- |",
        *summary,
        "",
        "## Pooled, by kind of call",
        "",
        "| shapes | setting | kind | calls | rms covers | rms median est/actual | worst-step covers | "
        "worst-step median est/actual |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |",
        *by_kind,
        "",
        "## Per shape",
        "",
        "`median rms %`, `median worst %`: the calls' median actual RMS and worst-step error; `batches`, `arcs`: "
        "coverage of rms / worst over that kind of call.",
        "",
        "| shape | group | setting | calls | median rms % | median worst % | rms covers | rms est/actual | "
        "worst covers | worst est/actual | batches | arcs | expected_rel_error |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- | --- |",
        *rows,
        ""])
    _write("render_call_estimate.md", text)



# --------------------------------------------------------------------------- spot-checked estimate (--spot)

#: sampling repetitions per call (the spot check draws at random: coverage is a probability over the
#: calls and the draws; rep 0 is the engine's own seed, render.SPOT_SEED)
SPOT_REPS = 5
#: the spot check's leave-one-shape-out target: above LOSO_TARGET. Its second form (2 sqrt n steps, a
#: 97 % target, results/render_spot_v2.md) covered 93.6-98.9 % of the calls of four shapes built after it
#: (fresh4), 0-3.5 points under its LOSO figure; the third (3 sqrt n steps: tighter, 1.2-1.8x at 97 %)
#: takes 98 %, set before fresh5 was run
SPOT_LOSO_TARGET = 0.98


def _spot_calls(d, method, r):
    """Per call of a collected shape, short (the 24-step batches and 48-step arcs) and long (all of a
    shape's batches as one 240-step call, all its arcs as one 480-step call): (Î, Î_ref, u, kind, long)
    with u_j = sqrt(V_j + (beta D_j)^2) / max(Î_j, call_floor(Î)) (the RMS statement's terms)."""
    ih, ref = d[f"{method}_I{r}"], d["ref"]
    sv, D = d[f"{method}_sv{r}"], d[f"{method}_D{r}"]
    return [(ih[sel], ref[sel], render.call_units(method, r, ih[sel], sv[sel], D[sel]),
             int(d["kind"][d["cid"][sel][0]]), long_) for long_, sel in _spot_call_ids(d)]


def _spot_call_ids(d):
    """(long, step mask) per call of a collected shape: the short calls, then its batches and its arcs as one call each."""
    return [(long_, cid == c) for long_, cid in ((0, d["cid"]), (1, d["kind"][d["cid"]])) for c in np.unique(cid)]


def _spot_rows(d, method, r, constants=(1.0, 1.0), reps=SPOT_REPS, calls=None):
    """Per (call, draw): (actual RMS, actual worst, statement RMS, statement worst, kind, long, n, k) in
    the metric e_j = |Î_j - Î_ref,j| / max(Î_ref,j, call_floor(Î_ref)); the statement from
    render.spot_check_steps / spot_check_estimate on the call's own Î and the reference at the checked
    steps only (what the engine computes with the clip engine)."""
    rows = []
    for ih, ref, u, kind, long_ in (_spot_calls(d, method, r) if calls is None else calls(d, method, r)):
        fr = np.maximum(ref, render.call_floor(ref)) + 1e-300
        e = np.abs(ih - ref) / fr
        # as the engine: the exact Î at the checked steps in the denominator, the floor from the call's Î
        es = np.abs(ih - ref) / (np.maximum(ref, render.call_floor(ih)) + 1e-300)
        for rep in range(reps):
            top, drawn = render.spot_check_steps(u, seed=render.SPOT_SEED + rep)
            sr, sm = render.spot_check_estimate(method, r, len(ih), es[top], es[drawn], constants=constants)
            rows.append((np.sqrt(np.mean(e * e)), e.max(), sr, sm, kind, long_, len(ih), len(top) + len(drawn)))
    return np.array(rows, dtype=np.float64)


def _spot_data(names, which):
    """Collected calls per shape: which="fit" the development shapes at CALL_FIT's seeds; "val" every
    group at its validation seed (the index in the full list keeps each shape's geometries)."""
    order = CALL_DEV_SHAPES + HELD_SHAPES + FRESH2_SHAPES + FRESH3_SHAPES + FRESH4_SHAPES + FRESH5_SHAPES
    cases = _cases(names)
    out = {}
    for name in names:
        k = order.index(name)
        if which == "fit":
            out[name] = [_collect_calls(name, cases[name], seed, k, n, CACHE[0]) for seed, n in CALL_FIT]
        else:
            seed, n = CALL_VAL_DEV if name in CALL_DEV_SHAPES else CALL_VAL_HELD
            out[name] = [_collect_calls(name, cases[name], seed, k, n, CACHE[0])]
    return out, cases


CACHE = [None]


def spot_fit():
    """(c_rms, c_max) per method and resolution on the development shapes' calls (short and long, SPOT_REPS
    draws each), by the per-call fit's rule (:func:`_fit_rms`: the smallest cover whose leave-one-shape-out
    coverage reaches LOSO_TARGET)."""
    data, _ = _spot_data(CALL_DEV_SHAPES, "fit")
    table, lines = {}, []
    for method in ("pixel", "facet"):
        table[method] = {}
        for r in VAL_RES:
            rows = {name: np.concatenate([_spot_rows(d, method, r) for d in ds]) for name, ds in data.items()}
            table[method][r] = _fit_both(rows, f"{method} {r}²", lines, SPOT_LOSO_TARGET)
    print("SPOT_CONSTANTS =", table)
    return table, lines


def spot_validate():
    """The fitted spot check (render.SPOT_CONSTANTS) on the validation calls of every group; the engine's
    own call (normalized_irradiance(estimate="checked")) on one call per shape and setting: the same
    statement as the bench's, and its cost (the clip engine on the checked steps) against the call."""
    names = CALL_DEV_SHAPES + HELD_SHAPES + FRESH2_SHAPES + FRESH3_SHAPES + FRESH4_SHAPES + FRESH5_SHAPES
    data, cases = _spot_data(names, "val")
    group_of = {**{n: "dev" for n in CALL_DEV_SHAPES}, **{n: "held-out" for n in HELD_SHAPES},
                **{n: "fresh2" for n in FRESH2_SHAPES}, **{n: "fresh3" for n in FRESH3_SHAPES},
                **{n: "fresh4" for n in FRESH4_SHAPES}, **{n: "fresh5" for n in FRESH5_SHAPES}}
    pooled, rows, consist, cost = {}, [], [], []
    for name in names:
        d = data[name][0]
        for method in ("pixel", "facet"):
            for r in VAL_RES:
                x = _spot_rows(d, method, r, constants=None)
                pooled.setdefault((group_of[name], method, r), {})[name] = x
                cells = []
                for lg in (0, 1):
                    y = x[x[:, 5] == lg]
                    a, b = _call_stats(y[:, 0], y[:, 2]), _call_stats(y[:, 1], y[:, 3])
                    cells.append(f"{a[0] * 100:.0f} % / {a[1]:.2f} | {b[0] * 100:.0f} % / {b[1]:.2f}")
                rows.append(f"| {name} | {group_of[name]} | {method} {r}² | {len(x)} | "
                            f"{np.median(x[x[:, 5] == 0, 0]) * 100:.3f} | " + " | ".join(cells) + " |")
                print(rows[-1], flush=True)
                for steps in ("first", "arcs") if r == 128 else ("first",) if name in FRESH5_SHAPES else ():
                    sel = d["cid"] == 0 if steps == "first" else d["kind"][d["cid"]] == 1
                    clip.clip_render(cases[name], d["L"][:1], d["O"][:1])      # the clip engine's set-up
                    t0 = time.perf_counter()
                    got = render.normalized_irradiance(cases[name], d["L"][sel], d["O"][sel], engine="shadowed",
                                                       method=method, resolution=r, estimate="checked")
                    wall = time.perf_counter() - t0
                    ih, ref = got.Ihat, d["ref"][sel]
                    act = np.sqrt(np.mean((np.abs(ih - ref) / np.maximum(ref, render.call_floor(ref))) ** 2))
                    consist.append(got.call_error_rms / max(act, 1e-300))
                    cost.append((name, method, r, got.timings.get("check", float("nan")), wall, got.call_checked,
                                 int(sel.sum())))
    summary = []
    held = {}
    for (group, method, r), per in list(pooled.items()):
        if group != "dev":
            held.setdefault(("all 22 held out", method, r), {}).update(per)
    pooled.update(held)
    for (group, method, r), per in pooled.items():
        x = np.concatenate(list(per.values()))
        cells = []
        for lg in (0, 1, None):
            y = x if lg is None else x[x[:, 5] == lg]
            a, b = _call_stats(y[:, 0], y[:, 2]), _call_stats(y[:, 1], y[:, 3])
            cells.append(f"{a[0] * 100:.1f} % | {a[1]:.2f} | {b[0] * 100:.1f} % | {b[1]:.2f}")
        worst = min(per, key=lambda q: _call_stats(per[q][:, 0], per[q][:, 2])[0])
        wc = _call_stats(per[worst][:, 0], per[worst][:, 2])[0]
        summary.append(f"| {group} | {method} {r}² | {len(x)} | " + " | ".join(cells) +
                       f" | {wc * 100:.0f} % ({worst}) | {np.mean(x[:, 7] / x[:, 6]) * 100:.0f} % |")
    return summary, rows, consist, cost


def spot_model_rank():
    """The facet method's free single-pass model (render.ShadowRenderer.last_error) as the spot check's
    ranking weight u_j instead of the second render's terms: constants fitted the same way on the
    development ten, coverage and median on the 22 held-out shapes, both rankings side by side."""
    dev, _ = _spot_data(CALL_DEV_SHAPES, "fit")
    names = HELD_SHAPES + FRESH2_SHAPES + FRESH3_SHAPES + FRESH4_SHAPES + FRESH5_SHAPES
    val, _ = _spot_data(names, "val")
    plain = _spot_calls

    def by_model(d, method, r):
        M = d[f"{method}_M{r}"]
        out = []
        for (a, b, _, kind, long_), (_, sel) in zip(plain(d, method, r), _spot_call_ids(d)):
            f = np.maximum(a, render.call_floor(a))
            out.append((a, b, M[sel] / np.maximum(f, 1e-300), kind, long_))
        return out

    lines = []
    for label, fn in (("second render (landed)", plain), ("single-pass model", by_model)):
        for r in VAL_RES:
            rows = {n: np.concatenate([_spot_rows(d, "facet", r, calls=fn) for d in ds]) for n, ds in dev.items()}
            cs = tuple(_fit_rms(rows, col, SPOT_LOSO_TARGET)[0] for col in (0, 1))
            x = np.concatenate([_spot_rows(ds[0], "facet", r, constants=cs, calls=fn) for ds in val.values()])
            a, b = _call_stats(x[:, 0], x[:, 2]), _call_stats(x[:, 1], x[:, 3])
            lines.append(f"| {label} | facet {r}² | {cs[0]:.3f} / {cs[1]:.3f} | {a[0] * 100:.1f} % | {a[1]:.2f} | "
                         f"{b[0] * 100:.1f} % | {b[1]:.2f} |")
    return lines


def spot_main(args):
    t0 = time.perf_counter()
    stamp = time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())
    CACHE[0] = args.cache
    rule = (f"k = min(n, max({render.SPOT_MIN}, ceil({render.SPOT_SQRT:g} sqrt n))) steps of a call of n steps "
            f"computed again by the clip engine: round({render.SPOT_TOP:g} k) of largest u_j = sqrt(V_j + (beta "
            "D_j)^2) / max(Î_j, call_floor(Î)) (the two-resolution terms of the RMS statement), the rest drawn at "
            "random from the other steps; rms = c_rms sqrt((T + t_0.95 sqrt(Var T)) / n), T the top steps' sum of "
            "e_j^2 plus the drawn steps' mean times the other steps' count; worst = c_max max(that, the largest "
            "checked e_j) (render.spot_check_estimate).")
    calls = (f"Calls: per shape and seed the per-call bench's {CALL_BATCH}-step batches and {CALL_ARC}-step arcs "
             "(`short`) and, from the same steps, all its batches as one call and all its arcs as one call "
             f"(`long`, 240 and 480 steps); {SPOT_REPS} draws per call (seeds render.SPOT_SEED + 0..{SPOT_REPS - 1}). "
             "Metric e_j = |Î_j - Î_ref,j| / max(Î_ref,j, call_floor(Î_ref)); reference the clip engine.")
    if args.fit:
        table, lines = spot_fit()
        text = "\n".join([
            "# Raster engine: spot-checked per-call estimate, constants fitted on the development shapes",
            "",
            f"`python tests/bench/bench_estimate.py --spot --fit`; {stamp}, {time.perf_counter() - t0:.0f} s "
            f"(renders cached). Shapes: {', '.join(CALL_DEV_SHAPES)} (seeds and calls of each kind {CALL_FIT}).",
            "",
            rule, "", calls, "",
            f"Each c: the quantile `fit cover` of actual / statement with c = 1 over the pooled development "
            f"(call, draw) pairs, `fit cover` the smallest of {FIT_COVERS} whose leave-one-shape-out coverage "
            f"(`LOSO`) reached {SPOT_LOSO_TARGET:.1%}; then the fit's own coverage and median statement / actual.",
            "",
            "| setting | rms: fit cover | LOSO | c_rms | covers | median est/actual | worst: fit cover | LOSO | c_max | "
            "covers | median est/actual |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
            *lines, "",
            f"SPOT_CONSTANTS = {table}", ""])
        _write("render_spot_fit.md", text)
        return
    summary, rows, consist, cost = spot_validate()
    rank = spot_model_rank()
    load = os.getloadavg()
    crow = [f"| {n} | {m} {r}² | {steps} | {k} | {chk * 1e3:.0f} ms | {wall * 1e3:.0f} ms | {chk / wall * 100:.0f} % |"
            for n, m, r, chk, wall, k, steps in cost]
    text = "\n".join([
        "# Raster engine: spot-checked per-call estimate (estimate=\"checked\") against the exact clip engine",
        "",
        f"`python tests/bench/bench_estimate.py --spot`; {platform.node()}, {stamp}, load average "
        f"{load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f}; {time.perf_counter() - t0:.0f} s (renders cached).",
        "",
        rule, "",
        f"Constants render.SPOT_CONSTANTS, fitted by `--spot --fit` on the development shapes "
        f"{', '.join(CALL_DEV_SHAPES)} only (results/render_spot_fit.md). Validated on fresh calls of those (seed "
        f"{CALL_VAL_DEV[0]}) and, at seed {CALL_VAL_HELD[0]}, of shapes no constant of it was fitted on: the "
        f"held-out six {', '.join(HELD_SHAPES)}, `fresh2` {', '.join(FRESH2_SHAPES)}, `fresh3` "
        f"{', '.join(FRESH3_SHAPES)} (render_cases.build_fresh3_cases, built before this estimate's constants were "
        f"first fitted), `fresh4` {', '.join(FRESH4_SHAPES)} (build_fresh4_cases) and `fresh5` "
        f"{', '.join(FRESH5_SHAPES)} (build_fresh5_cases). History: the form (the top half, the t bound) was "
        "chosen looking at the held-out six and fresh2 with a rougher prototype; the exact Î in the denominator "
        "at checked steps came from the misses on fresh2 (fresh3 had been seen once before it); that second form "
        "(2 sqrt n steps, a 97 % fit) had its clean check on fresh4, built after it (results/render_spot_v2.md: "
        "93.6-98.9 % there); this third form (3 sqrt n steps, a 98 % fit) was chosen looking at every group but "
        "fresh4 and fitted before fresh5 was run: fresh5 is its clean check.",
        "",
        calls, "",
        "`covers`: share of (call, draw) pairs with statement >= actual (target >= 95 %); `est/actual`: median "
        f"statement / actual over pairs with actual > {TIGHT_FLOOR:g} (target <= 3); `checked`: mean k / n.",
        "",
        "## Pooled",
        "",
        "| shapes | setting | pairs | short rms covers | est/actual | short worst covers | est/actual | long rms covers "
        "| est/actual | long worst covers | est/actual | all rms covers | est/actual | all worst covers | est/actual | "
        "worst shape (rms) | checked |",
        "| --- | --- | ---: | " + " | ".join("---:" for _ in range(12)) + " | --- | ---: |",
        *summary,
        "",
        "## The facet method: ranking by its free single-pass model instead of the second render",
        "",
        "The checked steps' top half ranked by the facet method's single-pass model M_j / max(Î_j, floor) (no second "
        "render) instead of the two-resolution terms; constants fitted the same way on the development ten, "
        "statements on the 22 held-out shapes (all calls, all draws).",
        "",
        "| ranking | setting | c_rms / c_max | rms covers | est/actual | worst covers | est/actual |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
        *rank,
        "",
        "## The engine's own call: cost of the check",
        "",
        "`normalized_irradiance(engine=\"shadowed\", method, resolution, estimate=\"checked\")` on the first "
        "call (24 steps) of each shape at 128² (every resolution on fresh5) and on all its arcs as one call (480 "
        "steps, 128² only): `check` the clip engine on the "
        "checked steps (timings[\"check\"]), `call` the whole call (both renders and the check), after the clip "
        "engine's one-off set-up for the shape (done once per shape: 0.04-0.4 s on these). The engine's "
        f"call_error_rms over the call's actual RMS on these calls: median {np.median(consist):.2f}, min "
        f"{np.min(consist):.2f} (the bench's own statements come from one render of all a shape's steps).",
        "",
        "| shape | setting | steps | checked | check | call | share |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
        *crow,
        "",
        "## Per shape",
        "",
        "Cells: rms covers / est/actual | worst covers / est/actual, short calls then long calls.",
        "",
        "| shape | group | setting | pairs | median short rms % | short rms | short worst | long rms | long worst |",
        "| --- | --- | --- | ---: | ---: | --- | --- | --- | --- |",
        *rows, ""])
    _write("render_spot.md", text)

def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit", action="store_true", help="fit the constants on the development shapes and stop")
    ap.add_argument("--n", type=int, default=300, help="random geometries per shape")
    ap.add_argument("--cost", action="store_true", help="only time the estimate against the render alone")
    ap.add_argument("--n-clip", type=int, default=60, help="geometries per shape of the clip-engine check")
    ap.add_argument("--calls", action="store_true",
                    help="the per-call estimate (call_error_rms / call_error_max): with --fit its constants from "
                         "the development shapes, else its validation on calls of all shapes")
    ap.add_argument("--cache", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "lcsim_bench_calls",
                    help="where --calls keeps its renders (reused when present)")
    ap.add_argument("--spot", action="store_true",
                    help="the spot-checked per-call estimate (estimate='checked'): with --fit its constants from the "
                         "development shapes, else its validation on calls of all shapes")
    args = ap.parse_args()
    if args.spot:
        return spot_main(args)
    if args.calls:
        return calls_main(args)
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
        _write("render_estimate_fit.md", text)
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
        _write("render_estimate_cost.md", text)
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
        f"of the held-out shapes {', '.join(HELD_SHAPES)}, which no constant was fitted on, and of the `fresh` "
        f"shapes {', '.join(FRESH_SHAPES)} (render_cases.build_fresh_cases: built after every constant was set, "
        "used for nothing else). Reference: the clip engine (exact to round-off). Geometries: rc.random_geometries (a quarter at phase 120-175 deg, a "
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
    _write("render_estimate.md", text)


if __name__ == "__main__":
    main()
