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

Run: ``python tests/bench/bench_render.py`` (or ``make bench``). Writes
tests/bench/results/render.md and render.png. The machine is shared: absolute times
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
        "## Shadowed engine: box-wing, sun-tracking wings (offset 5°), random geometries",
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


if __name__ == "__main__":
    main()
