"""Light curve engines: run time against error.

1. Convex engine throughput: 10,000 times x 1,000 faces, Phong (target <= 0.2 s).
2. Shadowed engine, box-wing with sun-tracking wings (5° offset) at 900 and 10,404 faces:
   tile resolution 32..1024 px, MSAA off / 4x; error against the trimesh (Embree) ray-cast
   reference on the same random geometries; steps per second; where the time goes
   (upload, Sun pass, shading pass, reduction, Python); the reference's own speed in the
   same run (ratio).
3. Reduction on the GPU (mipmaps) against readback + numpy, same run.
4. Shadow-bias sweep: acne on a convex mesh (full path vs skipped Sun pass) and error
   on the collapsed cube.

5. (``--concave``) the facet and pixel methods on the concave set of tests/render_cases.py
   (10 shapes + the box-wing, 200 random geometries each) against the adaptive Embree ray
   cast timed in the same run; the facet error estimate's coverage on development and
   held-out shapes; steps/s of both methods at 900 and 10,404 faces; 2e5- and 1.3e6-face
   meshes (load + checks, peak memory, steps/s).

Run: ``python tests/bench/bench_render.py`` (or ``make bench``). Writes
tests/bench/results/render.md and render.png; ``--concave`` writes render_concave.md/png. The machine is shared: absolute times
move with the load; compare ratios measured in one run.
"""
from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from lcsim_core import models, render  # noqa: E402
from lcsim_core.brdf import Material  # noqa: E402
from lcsim_core.io import atomic_path, save_figure  # noqa: E402
from lcsim_core.shape import Shape  # noqa: E402

RESULTS = HERE / "results"
N_ERR = 200            # geometries for the error columns
QUICK = os.environ.get("LCSIM_BENCH_QUICK") == "1"


def _dirs(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def _mean_err(got, ref):
    return float(np.abs(got - ref).mean() / ref.mean())


def bench_convex(rng) -> list[str]:
    import trimesh
    pts = _dirs(rng, 502)
    hull = trimesh.convex.convex_hull(pts)                       # 2 V - 4 = 1000 faces
    shape = Shape(hull, [Material("p", "phong", {"C_d": 0.7, "C_s": 0.3, "n": 5.0})])
    L, O = _dirs(rng, 10_000), _dirs(rng, 10_000)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        ihat = render.convex_irradiance(shape, L, O)
        best = min(best, time.perf_counter() - t0)
    # check against G a with G formed explicitly (same numbers, other code path)
    from lcsim_core.brdf import reflectance_matrix
    G = reflectance_matrix(shape.normals, L[:500], O[:500], shape.materials[0])
    err = float(np.abs(G @ shape.areas - ihat[:500]).max() / ihat.max())
    return [f"| convex facet sum, Phong | {shape.n_faces} | 10,000 | {best:.3f} s | "
            f"{10_000 * shape.n_faces / best / 1e6:.0f} M face-steps/s | {err:.1e} |"]


def _timing_steps(r: int) -> int:
    tiles = (4096 // r) ** 2
    n = min(4096, max(64, 2 * tiles))
    return min(n, 512) if QUICK else n


def bench_shadowed(rng):
    rows, points = [], []
    resolutions = [32, 64, 128, 256, 512, 1024] if not QUICK else [64, 128, 256]
    for grid in (5, 17):
        obj = models.box_wing(grid=grid, offset_deg=5.0)
        L, O = _dirs(rng, 4096), _dirs(rng, 4096)
        t0 = time.perf_counter()
        ref = render.reference_irradiance(obj, L[:N_ERR], O[:N_ERR], level=3)
        t_ref = (time.perf_counter() - t0) / N_ERR
        ref_hi = render.reference_irradiance(obj, L[:40], O[:40], level=4)
        ref_self = _mean_err(ref[:40], ref_hi)                         # the reference's own error
        m = obj.merged.n_faces
        for samples in (0, 4):
            for r in resolutions:
                n = _timing_steps(r)
                rend = render.ShadowRenderer(obj, r, samples=samples)
                rend.render(L[:n], O[:n])                  # warm-up: shaders and atlas allocation
                for k in rend.timings:
                    rend.timings[k] = 0.0
                t0 = time.perf_counter()
                got = rend.render(L[:n], O[:n])
                dt = time.perf_counter() - t0
                tm = {k: v / dt for k, v in rend.timings.items()}
                if n < N_ERR:
                    got = np.concatenate([got, rend.render(L[n:N_ERR], O[n:N_ERR])])
                err = _mean_err(got[:N_ERR], ref)
                bias = float(got[:N_ERR].sum() / ref.sum() - 1)
                sps = n / dt
                rows.append(f"| {m} | {r}² | {samples or 'off'} | {n} | {sps:,.0f} | {err * 100:.3f} | "
                            f"{bias * 100:+.3f} | {tm['sun_pass'] * 100:.0f} / {tm['shade_pass'] * 100:.0f} / "
                            f"{tm['reduce'] * 100:.0f} / {(tm['upload'] + tm['python']) * 100:.0f} | "
                            f"{t_ref / (1 / sps):,.0f}x |")
                points.append((m, samples, r, sps, err))
                rend.release()
                print(rows[-1], flush=True)
        rows.append(f"| {m} | ray-cast reference, 64 points/face | | {N_ERR} | {1 / t_ref:,.1f} | "
                    f"{ref_self * 100:.3f} (vs 256 points/face) | | | 1x |")
        print(rows[-1], flush=True)
    return rows, points


def bench_reduce(rng) -> list[str]:
    obj = models.box_wing(grid=5, offset_deg=5.0)
    L, O = _dirs(rng, 2048), _dirs(rng, 2048)
    rows = []
    for r in (64, 128, 256):
        out = {}
        for how in ("mipmap", "readback"):
            rend = render.ShadowRenderer(obj, r, reduce=how)
            rend.render(L, O)
            rend.timings["reduce"] = 0.0
            t0 = time.perf_counter()
            out[how] = rend.render(L, O)
            out[how + "_t"] = (rend.timings["reduce"], time.perf_counter() - t0)
            rend.release()
        d = float(np.abs(out["mipmap"] - out["readback"]).max() / out["readback"].max())
        rows.append(f"| {r}² | {out['mipmap_t'][0] * 1e3 / len(L) * 1e3:.1f} µs | "
                    f"{out['readback_t'][0] * 1e3 / len(L) * 1e3:.1f} µs | {d:.1e} |")
        print(rows[-1], flush=True)
    return rows


def bench_bias(rng) -> list[str]:
    gem = models.load_model("gem")
    cc = models.load_model("collapsed_cube")
    L, O = _dirs(rng, 400), _dirs(rng, 400)
    skip = render.ShadowRenderer(gem, 128).render(L, O)
    ref = render.reference_irradiance(cc, L, O, level=5)
    rows = []
    for bc, bs in ((0.0, 0.0), (1e-5, 0.25), (1e-5, 1.0), (1e-4, 2.0)):
        full = render.ShadowRenderer(gem, 128, shadows=True, bias_const=bc, bias_slope=bs).render(L, O)
        c = render.ShadowRenderer(cc, 128, bias_const=bc, bias_slope=bs).render(L, O)
        rows.append(f"| {bc:g} | {bs:g} | {np.abs(full - skip).max() / skip.max():.1e} | "
                    f"{_mean_err(c, ref) * 100:.3f} | {(c.sum() / ref.sum() - 1) * 100:+.3f} |")
        print(rows[-1], flush=True)
    return rows


def _plot(points, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 5))
    for m, marker in ((900, "o"), (10404, "s")):
        for samples, ls in ((0, "--"), (4, "-")):
            pts = sorted((p for p in points if p[0] == m and p[1] == samples), key=lambda p: p[2])
            if not pts:
                continue
            x = [p[3] for p in pts]
            y = [p[4] * 100 for p in pts]
            ax.plot(x, y, ls, marker=marker, label=f"{m} faces, MSAA {samples or 'off'}")
            for p, xi, yi in zip(pts, x, y):
                ax.annotate(f"{p[2]}", (xi, yi), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.axhline(0.5, color="k", lw=0.5, ls=":")
    ax.axvline(500, color="C0", lw=0.5, ls=":")
    ax.axvline(200, color="C1", lw=0.5, ls=":")
    ax.set_xlabel("shadowed time steps per second (llvmpipe, shared 2-core machine)")
    ax.set_ylabel("mean |Î - Î_ref| / mean Î_ref  [%]")
    ax.set_title("Shadowed engine: error vs speed (labels: tile resolution)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main() -> None:
    rng = np.random.default_rng(2024)
    RESULTS.mkdir(exist_ok=True)
    ctx = render._context()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print("convex engine", flush=True)
    conv = bench_convex(rng)
    print(*conv, sep="\n", flush=True)
    print("shadowed engine", flush=True)
    shad, points = bench_shadowed(rng)
    print("reduction", flush=True)
    red = bench_reduce(rng)
    print("bias", flush=True)
    bias = bench_bias(rng)
    _plot(points, RESULTS / "render.png")
    text = "\n".join([
        "# Light curve engines (bench_render.py)",
        "",
        f"Renderer: {ctx.info['GL_RENDERER']}; {platform.machine()}, {os.cpu_count()} cores, "
        f"1-min load average at start {load:.1f} (the machine is shared with other jobs: absolute "
        "times vary with the load; the ratios in one table row were measured in one run).",
        "",
        "## Convex engine (facet sum 2.35, no rendering)",
        "",
        "| engine | faces | times | best of 3 | throughput | max diff vs explicit G a |",
        "| --- | --- | --- | --- | --- | --- |",
        *conv,
        "",
        "## Shadowed engine (pixel method): box-wing, sun-tracking wings (offset 5°), random geometries",
        "",
        f"Error: mean |Î - Î_ref| / mean Î_ref over {N_ERR} uniformly random Sun/observer pairs "
        "(all phase angles), and the bias of the sum; reference: ray casting (trimesh + Embree) "
        "from 64 points per face towards the Sun and the observer. Time split: share of the "
        "wall time in the Sun depth pass / observer shading pass (includes the MSAA resolve) / "
        "per-tile sums / upload + Python. Speed-up: reference time per step / engine time per step.",
        "",
        "| faces | tile | MSAA | steps timed | steps/s | error % | sum bias % | sun / shade / reduce / "
        "other % | speed-up vs ray cast |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        *shad,
        "",
        f"Default: {render.DEFAULT_RESOLUTION}² tiles with {render.DEFAULT_SAMPLES}x MSAA "
        "(`render.DEFAULT_RESOLUTION`, `DEFAULT_SAMPLES`): the cheapest setting whose mean error "
        "stays below 0.5% on the concave test models and 0.2% on convex ones, 10x below the "
        "1-5% photometric noise of real light curves; finer tiles cost ~r² in the shading pass "
        "for an error that falls only as ~r^-1.2.",
        "",
        "![error vs speed](render.png)",
        "",
        "## Per-tile sums: GPU mipmaps vs readback (900 faces, time per step)",
        "",
        "| tile | mipmap | readback + numpy | max difference / max Î |",
        "| --- | --- | --- | --- |",
        *red,
        "",
        "On llvmpipe the 'GPU' memory is host memory: reading the float atlas back and summing in "
        "numpy costs about the same as building the mip chain (either is a few % of the step). "
        "The engine sums on the GPU side (mipmaps, the default) so that a hardware GPU copies "
        "one texel per step instead of the whole atlas.",
        "",
        "## Shadow bias (128² tiles): acne and shadow-edge error",
        "",
        "Acne: max |full path - skipped Sun pass| / max Î on the convex gem (the Sun pass can only "
        "add error there). Error: collapsed cube against ray casting (1024 points per face), 400 "
        "random geometries. The Sun pass draws back faces only (closed meshes), so lit faces are "
        "compared with their own far side; the slope-scaled bias then mostly moves shadow edges.",
        "",
        "| constant (depth units) | slope (texels per tan) | acne, convex | error % concave | sum bias % |",
        "| --- | --- | --- | --- | --- |",
        *bias,
        "",
    ])
    with atomic_path(RESULTS / "render.md") as tmp:
        tmp.write_text(text)
    print(f"wrote {RESULTS / 'render.md'} and render.png")


# --------------------------------------------------------------------------- concave set, facet method

N_CONCAVE = 8 if QUICK else 200      # random geometries per shape (11 shapes: 2,200 in all)
SETTINGS = [("pixel", 128), ("pixel", 512), ("facet", 64), ("facet", 128), ("facet", 256), ("facet", 512)]
#: shapes the facet error model was fitted on; the others are held out (tests/render_cases.py)
DEV_SHAPES = ("wall_on_plate", "cup", "plate_stack", "sat_panels", "torus")


def bench_concave(rng):
    """Every shape of tests/render_cases.py plus the night's box-wing: ray cast (timed) and the
    engine settings on the same geometries; per shape: max / mean of the issue's metric, mean
    plain relative error (where Î_ref > 1 % of its median), estimate coverage and tightness."""
    sys.path.insert(0, str(HERE.parent))
    import render_cases as rc
    cases = rc.build_cases()
    cases["box_wing_g1"] = models.box_wing(grid=1, tracking="sun")
    rows, points, est_rows = [], [], []
    pooled = {k: [] for k in SETTINGS}
    cover = {"dev": [], "held": []}
    ratio = {"dev": [], "held": []}
    for name, obj in cases.items():
        m = (obj.merged if hasattr(obj, "merged") else obj).n_faces
        L, O = rc.random_geometries(rng, N_CONCAVE)
        t0 = time.perf_counter()
        ref, unc = rc.ray_reference(obj, L, O)
        t_ref = (time.perf_counter() - t0) / len(L)
        floor = np.maximum(ref, 0.1 * np.median(ref))
        lit = ref > 0.01 * np.median(ref)
        rows.append(f"| {name} | {m} | ray cast (adaptive, 16-1024 pts/face) | {1 / t_ref:,.1f} | "
                    f"±{(unc / floor).max() * 100:.3f} (max), ±{(unc / floor).mean() * 100:.4f} (mean) | | | | |")
        print(rows[-1], flush=True)
        points.append((name, "ray cast", 0, 1 / t_ref, float("nan")))
        for method, r in SETTINGS:
            rend = render.ShadowRenderer(obj, r, method=method)
            rend.render(L[:4], O[:4])
            t0 = time.perf_counter()
            got = rend.render(L, O)
            sps = len(L) / (time.perf_counter() - t0)
            e = np.abs(got - ref) / floor
            plain = np.abs(got - ref)[lit] / ref[lit]
            cov = rat = ""
            if rend.last_error is not None:
                est = (rend.last_error + unc) / floor
                c = est >= e
                cov = f"{c.mean() * 100:.0f} %"
                big = e > 1e-4
                rat = f"{np.median(est[big] / e[big]):.1f}" if big.any() else "-"
                if r == render.DEFAULT_RESOLUTION:
                    key = "dev" if name in DEV_SHAPES else "held"
                    cover[key] += list(c)
                    ratio[key] += list(est[big] / e[big])
            rows.append(f"| {name} | {m} | {method} {r}² | {sps:,.0f} | {e.max() * 100:.3f} | {e.mean() * 100:.4f} | "
                        f"{plain.mean() * 100:.4f} | {cov} | {rat} |")
            print(rows[-1], flush=True)
            pooled[(method, r)].append((e.max(), e.mean(), 1 / sps))
            points.append((name, method, r, sps, e.mean()))
            rend.release()
    summary = []
    for (method, r), v in pooled.items():
        a = np.array(v)
        summary.append(f"| {method} {r}² | {a[:, 0].max() * 100:.3f} | {a[:, 1].mean() * 100:.4f} | "
                       f"{1 / a[:, 2].mean():,.0f} |")
    for key in ("dev", "held"):
        est_rows.append(f"| {key} | {len(cover[key])} | {np.mean(cover[key]) * 100:.1f} % | "
                        f"{np.median(ratio[key]):.1f} |")
    return rows, summary, est_rows, points


def bench_facet_speed(rng):
    """Steps per second of the two methods at the default resolution, box-wing at 900 and
    10,404 faces, 4096 random steps (same run, same machine)."""
    rows = []
    for grid in (5, 17):
        obj = models.box_wing(grid=grid, offset_deg=5.0)
        n = 512 if QUICK else 4096
        L, O = _dirs(rng, n), _dirs(rng, n)
        for method in ("pixel", "facet"):
            rend = render.ShadowRenderer(obj, render.DEFAULT_RESOLUTION, method=method)
            rend.render(L[:64], O[:64])
            for k in rend.timings:
                rend.timings[k] = 0.0
            t0 = time.perf_counter()
            rend.render(L, O)
            dt = time.perf_counter() - t0
            tm = {k: v / dt * 100 for k, v in rend.timings.items()}
            rows.append(f"| {obj.merged.n_faces} | {method} | {n / dt:,.0f} | {tm['sun_pass']:.0f} / "
                        f"{tm['shade_pass']:.0f} / {tm['reduce']:.0f} / {tm['upload'] + tm['python']:.0f} |")
            print(rows[-1], flush=True)
            rend.release()
    return rows


_LARGE = """
import resource, sys, time, json, numpy as np, trimesh
sys.path.insert(0, {root!r})
from lcsim_core.shape import Shape
from lcsim_core import render
kind = {kind!r}
t0 = time.perf_counter()
if kind == "torus_200k":
    mesh = trimesh.creation.torus(1.0, 0.3, major_sections=500, minor_sections=200)
else:
    mesh = trimesh.creation.icosphere(8)
t_make = time.perf_counter() - t0
t0 = time.perf_counter()
s = Shape(mesh)
convex = s.is_convex
t_load = time.perf_counter() - t0
out = dict(faces=s.n_faces, convex=convex, make_s=t_make, load_check_s=t_load)
rng = np.random.default_rng(0)
L = rng.normal(size=(16, 3)); L /= np.linalg.norm(L, axis=1)[:, None]
O = rng.normal(size=(16, 3)); O /= np.linalg.norm(O, axis=1)[:, None]
t0 = time.perf_counter()
render.convex_irradiance(s, L, O)
out["convex_steps_s"] = 16 / (time.perf_counter() - t0)
from lcsim_core import clip
clip.clip_render(s, L[:1], O[:1])
t0 = time.perf_counter()
clip.clip_render(s, L[:4], O[:4])
out["clip_steps_s"] = 4 / (time.perf_counter() - t0)
for method in ("pixel", "facet"):
    rend = render.ShadowRenderer(s, 128, shadows=True, method=method)
    rend.render(L[:2], O[:2])
    t0 = time.perf_counter()
    rend.render(L, O)
    out[method + "_steps_s"] = 16 / (time.perf_counter() - t0)
    rend.release()
out["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
print(json.dumps(out))
"""


def bench_large():
    """200k- and 1.3M-face meshes, each in a fresh process: mesh checks + convexity (the
    hull), steps per second of the convex sum and of the shadowed engine (Sun pass forced), peak RSS."""
    import json
    import subprocess
    rows = []
    for kind in ("torus_200k", "sphere_1.3M"):
        code = _LARGE.format(root=str(HERE.parent.parent), kind=kind)
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=1800)
        if proc.returncode != 0:
            rows.append(f"| {kind} | failed: {proc.stderr.strip().splitlines()[-1] if proc.stderr else proc.returncode} |"
                        " | | | | | |")
        else:
            d = json.loads(proc.stdout.strip().splitlines()[-1])
            rows.append(f"| {kind} | {d['faces']:,} | {d['convex']} | {d['load_check_s']:.1f} s | "
                        f"{d['peak_rss_gb']:.2f} GB | {d['convex_steps_s']:,.1f} | {d['pixel_steps_s']:,.1f} | "
                        f"{d['facet_steps_s']:,.1f} | {d['clip_steps_s']:,.2f} |")
        print(rows[-1], flush=True)
    return rows


def _plot_concave(points, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 5.5))
    names = sorted({p[0] for p in points})
    for k, name in enumerate(names):
        for method, ls in (("pixel", ":"), ("facet", "-")):
            pts = sorted((p for p in points if p[0] == name and p[1] == method), key=lambda p: p[2])
            if pts:
                ax.plot([p[3] for p in pts], [p[4] * 100 for p in pts], ls, marker="o", color=f"C{k % 10}",
                        label=f"{name}" if method == "facet" else None, ms=3)
        ray = [p for p in points if p[0] == name and p[1] == "ray cast"]
        for p in ray:
            ax.axvline(p[3], color=f"C{k % 10}", lw=0.4, alpha=0.5)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.axhline(0.15, color="k", lw=0.6, ls="--")
    ax.set_xlabel("steps per second (llvmpipe, shared 2-core machine); thin verticals: ray cast")
    ax.set_ylabel("mean |Î - Î_ref| / max(Î_ref, 0.1 median)  [%]")
    ax.set_title("Concave set: facet (solid, 64-512 px) and pixel (dotted, 128/512 px) methods")
    ax.legend(fontsize=6, ncol=2)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main_concave() -> None:
    rng = np.random.default_rng(2026)
    RESULTS.mkdir(exist_ok=True)
    ctx = render._context()
    load = os.getloadavg()[0]
    print("facet speed", flush=True)
    speed = bench_facet_speed(rng)
    print("large meshes", flush=True)
    large = bench_large()
    print("concave set", flush=True)
    rows, summary, est_rows, points = bench_concave(rng)
    _plot_concave(points, RESULTS / "render_concave.png")
    text = "\n".join([
        "# Light curve engines: concave set, facet method, large meshes (bench_render.py --concave)",
        "",
        f"Renderer: {ctx.info['GL_RENDERER']}; {os.cpu_count()} cores, 1-min load average at start {load:.1f} "
        "(shared machine: compare figures within one table).",
        "",
        "## Speed at the default resolution, box-wing (4096 random steps)",
        "",
        "| faces | method | steps/s | sun / shading+counting / readback / other % |",
        "| --- | --- | --- | --- |",
        *speed,
        "",
        "## Large meshes (fresh process each; Sun pass forced for the shadowed rows)",
        "",
        "| mesh | faces | convex | load + checks | peak RSS | convex sum steps/s | pixel 128 steps/s | "
        "facet 128 steps/s | clip (exact) steps/s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        *large,
        "",
        f"## Concave set against the ray cast ({N_CONCAVE} geometries per shape)",
        "",
        "Metric: |Î - Î_ref| / max(Î_ref, 0.1 median Î_ref); 'plain': |Î - Î_ref| / Î_ref where Î_ref > 1 % "
        "of its median. Geometries: half uniform, a quarter at phase 120-175°, a quarter with the Sun "
        "within 5° of a box face plane. Reference: tests/render_cases.py (its uncertainty in the ray-cast "
        "row: |level-4 - level-5| fraction differences of the partly covered faces). Estimate: the facet "
        "method's per-step error estimate (+ the reference's uncertainty) >= the actual error, share of "
        "steps; tightness: median estimate / actual where the actual error > 1e-4.",
        "",
        "| shape | faces | engine | steps/s | max % | mean % | plain mean % | estimate covers | est / actual |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        *rows,
        "",
        "Pooled over all shapes:",
        "",
        "| engine | max % | mean % | mean steps/s |",
        "| --- | --- | --- | --- |",
        *summary,
        "",
        f"Error estimate at {render.DEFAULT_RESOLUTION}², shapes the error model was fitted on (dev: "
        f"{', '.join(DEV_SHAPES)}) and the others (held out):",
        "",
        "| shapes | steps | estimate covers | median est / actual |",
        "| --- | --- | --- | --- |",
        *est_rows,
        "",
        "![run time vs error](render_concave.png)",
        "",
    ])
    with atomic_path(RESULTS / "render_concave.md") as tmp:
        tmp.write_text(text)
    print(f"wrote {RESULTS / 'render_concave.md'} and render_concave.png")


# --------------------------------------------------------------------------- the default night

_NIGHT = """
import sys, time
t0 = time.perf_counter()
sys.path.insert(0, {root!r})
from lcsim_core import exposures, render
exposures.FIDELITY_FRACTION = {fraction!r}
if {full!r}:
    render.DEFAULT_RESOLUTION = {full_res!r}
from app import cli
cli.main(['night', '--date', '2026-12-14', '--seed', '7', '--out', {out!r}])
print('WALL', time.perf_counter() - t0)
"""


def bench_night(tmp: Path):
    """`lcsim night --date 2026-12-14 --seed 7` end to end (fresh process each, one after the
    other): today's engine path (every exposure rendered, pixel method 128² 4x MSAA),
    fidelity from the noise (exposures.FIDELITY_FRACTION = 0.1), and a high-fidelity run
    (pixel method 512² 4x MSAA on every exposure: 1024² did not fit the session's time on
    the shared machine). Compared on irradiance_true (noiseless), in units of each exposure's
    sigma (irradiance_true x counts_err / counts)."""
    import glob
    import subprocess
    from astropy.table import Table
    runs = {}
    for name, frac, full in (("today", 0.0, False), ("fidelity", 0.1, False), ("high", 0.0, True)):
        out = tmp / name
        code = _NIGHT.format(root=str(HERE.parent.parent), fraction=frac, full=full, full_res=512, out=str(out))
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=3600,
                              cwd=str(tmp))
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr[-2000:])
        tabs = {Path(f).name: Table.read(f) for f in sorted(glob.glob(str(out / "lightcurves" / "*.ecsv")))}
        runs[name] = (wall, tabs)
        print(name, f"{wall:.1f} s", flush=True)
    rows = []
    base = runs["today"][0]
    for name in ("today", "fidelity", "high"):
        rows.append(f"| {name} | {runs[name][0]:.1f} s | {base / runs[name][0]:.2f}x |")
    cmp_rows = []
    for other in ("fidelity", "today"):
        dev = []
        for f, th in runs["high"][1].items():
            to = runs[other][1][f]
            if "irradiance_true" not in th.colnames:           # simulation.ecsv: the summary
                continue
            a = np.asarray(to["irradiance_true"], float)
            b = np.asarray(th["irradiance_true"], float)
            c = np.asarray(th["counts"], float)
            ce = np.asarray(th["counts_err"], float)
            ok = np.isfinite(a) & np.isfinite(b) & (c > 0) & (ce > 0) & (b > 0)
            sig = b[ok] * ce[ok] / c[ok]
            dev.append(np.abs(a[ok] - b[ok]) / sig)
        d = np.concatenate(dev)
        cmp_rows.append(f"| {other} | {len(d)} | {np.max(d):.3f} | {np.mean(d > 0.1) * 100:.2f} % | "
                        f"{np.median(d):.4f} |")
    return rows, cmp_rows


def main_night() -> None:
    import tempfile
    RESULTS.mkdir(exist_ok=True)
    load = os.getloadavg()[0]
    keep = os.environ.get("LCSIM_BENCH_NIGHT_DIR")
    if keep:
        rows, cmp_rows = bench_night(Path(keep))
    else:
        with tempfile.TemporaryDirectory() as d:
            rows, cmp_rows = bench_night(Path(d))
    text = "\n".join([
        "# The default night with fidelity from the noise (bench_render.py --night)",
        "",
        f"`lcsim night --date 2026-12-14 --seed 7`, end to end, each in a fresh process, one after the other; "
        f"1-min load average at start {load:.1f} (shared 2-core machine).",
        "",
        "| run | wall | speed-up vs today |",
        "| --- | --- | --- |",
        *rows,
        "",
        "Light-curve points (irradiance_true, noiseless) against the high-fidelity run, in units of "
        "each exposure's sigma:",
        "",
        "| run | points | max |dI|/sigma | share > 0.1 sigma | median |",
        "| --- | --- | --- | --- | --- |",
        *cmp_rows,
        "",
    ])
    with atomic_path(RESULTS / "render_night.md") as tmp:
        tmp.write_text(text)
    print(text)


if __name__ == "__main__":
    if "--night" in sys.argv:
        main_night()
    elif "--concave" in sys.argv:
        main_concave()
    else:
        main()
