"""Benchmark: shape inversion (lcsim_core.inversion), the thesis's experiments (2.8-2.13) reproduced.

Geometry: thesis Table 2.6: GOES 15 (data/tle/goes15-2023.tle, epoch 2023-05-05) from POGS,
1,080 samples at 10 s from 2023-03-26 05:00 UTC (the table's time; the text says 10:00),
torque-free tumble q0 = [0, 0, 0, 1], w0 = [0.04082483, 0.08164966, 0.04082483] rad/s,
J = diag(1, 2, 3); Phong C_d 0.5, C_s 0.5, n 10 for truth and inversion.

Sections (each prints a table; all go to tests/bench/results/inversion.md, figures beside it):
  A  geometry (samples lit, observable)
  B  Fig 2.49: noiseless convex shapes, thesis settings (2,000 candidates, cones pi/20 x 100):
     IoU, Hausdorff, re-simulated residual, faces, support iterations, time per stage;
     the <= 3 s target for 1,080 observations and 2,000 candidates
  C  Fig 2.47: shapes from the initial, resampled and merged EGIs, and one NNLS with the
     same total candidates
  D  IoU against run time over candidate counts 200-5,000 and merge angles (figure)
  E  Fig 2.50: concavities (collapsed cube, collapsed icosahedron, collapsed house, box-wing),
     8 psi values, cheap render's ranking against the reference render; the <= 20 s target
  F  Fig 2.48: the noise boundary: cubes 0.02-0.06 m with the project's CCD noise, 10
     inversions per width; IoU against mean SNR (figure)
  G  Fig 2.53: 16 nights of a 1 m cylinder from 2023-01-01 05:00 UTC, 3 h a night at 10 s,
     with noise: SDF-weighted merge against the nights; the <= 60 s merge target

  S  speed against a baseline commit (``--baseline PATH``: a git worktree of the old code): the
     default convex pipeline (4 shapes), the concavity search (8 psi, ~5k faces) and the 16-night
     merge, old and new alternately in subprocesses of this run, wall and CPU time and ratios

Usage: ``python tests/bench/bench_inversion.py [--quick] [--only BCD | --sections BCD] [--baseline PATH]
[--threads N]``. The machine is shared: compare times within one run.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def _root_from_argv() -> str:
    """The lcsim tree to import: ``--root PATH`` (section S's baseline workers), else this checkout."""
    for i, a in enumerate(sys.argv[:-1]):
        if a == "--root":
            return sys.argv[i + 1]
    return str(HERE.parent.parent)


sys.path.insert(0, _root_from_argv())

import astropy.units as u  # noqa: E402
from astropy.time import Time  # noqa: E402

from lcsim_core import attitude, ccd, constraints, observe, orbit, units  # noqa: E402
from lcsim_core.brdf import Material  # noqa: E402
from lcsim_core.inversion import concavity as C  # noqa: E402
from lcsim_core.inversion import metrics  # noqa: E402
from lcsim_core.inversion.input import prepare  # noqa: E402
from lcsim_core.inversion.noisy import invert_nights  # noqa: E402
from lcsim_core.inversion.pipeline import THESIS_BRDF, LowObservabilityError, invert  # noqa: E402
from lcsim_core.inversion.reconstruct import reconstruct  # noqa: E402
from lcsim_core.inversion.resample import close_mean  # noqa: E402
from lcsim_core.models import box_wing, load_model  # noqa: E402
from lcsim_core.paths import TLE_DIR  # noqa: E402
from lcsim_core.render import normalized_irradiance  # noqa: E402

W0 = np.array([0.04082483, 0.08164966, 0.04082483])
J = np.diag([1.0, 2.0, 3.0])
THESIS = Material("thesis", "phong", {"C_d": 0.5, "C_s": 0.5, "n": 10.0})
OUT = HERE / "results"
LINES: list[str] = []


def say(s=""):
    print(s, flush=True)
    LINES.append(s)


SPLICE: dict = {}


def _blocks(text):
    """{letter: text} of the '## X.' sections of a results file (up to the next heading or wall-time line)."""
    out, key, buf = {}, None, []
    for line in text.splitlines():
        if line.startswith("## ") or line.startswith("### ") or line.startswith("Benchmark wall time"):
            if key:
                out[key] = "\n".join(buf).rstrip("\n") + "\n"
            key = line[3] if line.startswith("## ") and len(line) > 4 and line[4] == "." else None
            buf = [line]
        elif key:
            buf.append(line)
    if key:
        out[key] = "\n".join(buf).rstrip("\n") + "\n"
    return out


def flush_md():
    """Write results/inversion.md; with ``--only`` a subset, splice the sections run into the file."""
    from lcsim_core.io import atomic_path
    path = OUT / ("inversion_quick.md" if SPLICE.get("quick") else "inversion.md")
    text = "\n".join(LINES) + "\n"
    if SPLICE.get("on") and path.is_file():
        old = path.read_text()
        new = _blocks(text)
        for key, block in _blocks(old).items():
            if key in new:
                head, _, body = new[key].partition("\n")
                old = old.replace(block, head + "\n" + SPLICE["note"] + "\n" + body)
                new.pop(key)
        text = old + "".join("\n" + b for b in new.values())
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def table(header, rows):
    say("| " + " | ".join(header) + " |")
    say("| " + " | ".join("---" for _ in header) + " |")
    for r in rows:
        say("| " + " | ".join(str(x) for x in r) + " |")
    say()


def geometry(start="2023-03-26T05:00:00", n=1080, step=10.0, q0=(0, 0, 0, 1.0), clock0=None):
    """Body-frame vectors, range, f_Sun, az/el, observable mask for GOES 15 from POGS."""
    from station_config import load_station
    st = load_station("POGS")
    tel = ccd.Telescope.from_station(st)
    t = Time(start, scale="utc") + np.arange(n) * step * u.s
    cat = orbit.Catalog.from_file(TLE_DIR / "goes15-2023.tle")
    states = orbit.propagate(cat, t)
    r_obj = states.r_gcrs_m[0]
    frame = constraints.station_frame(t, st)
    t_att = (t - (clock0 if clock0 is not None else t[0])).to_value(u.s)
    q, _ = attitude.torque_free(np.asarray(q0, float), W0, J, t_att)
    Cm = attitude.quat_to_dcm(q)
    to_sun = frame.r_sun_m - r_obj
    to_obs = frame.r_obs_m - r_obj
    rng_m = np.linalg.norm(to_obs, axis=1)
    L = np.einsum("nij,nj->ni", Cm, to_sun / np.linalg.norm(to_sun, axis=1)[:, None])
    O = np.einsum("nij,nj->ni", Cm, to_obs / rng_m[:, None])
    f_sun = constraints.penumbra_fraction(r_obj, frame.r_sun_m)
    sun_au = np.linalg.norm(to_sun, axis=1) / units.AU_M
    cres = constraints.evaluate(states, t, st, frame=frame, objects=cat.objects)
    g = cres.geometry
    return dict(t=t, L=L, O=O, range=rng_m, f_sun=f_sun, sun_au=sun_au, az=g.az_rad[0], el=g.el_rad[0],
                observable=cres.observable[0], station=st, telescope=tel)


def noiseless(geo, shape, engine="auto"):
    ihat = normalized_irradiance(shape, geo["L"], geo["O"], engine=engine).Ihat
    keep = geo["f_sun"] > 0
    return prepare(geo["L"], geo["O"], ihat=ihat * geo["f_sun"], f_sun=geo["f_sun"],
                   observable=keep)


def noisy(geo, shape, rng, scale=1.0):
    ihat = normalized_irradiance(shape, geo["L"], geo["O"]).Ihat * scale ** 2
    irr = units.irradiance_from_normalized(ihat * geo["f_sun"], geo["range"], sun_distance_au=geo["sun_au"])
    valid = geo["observable"] & (geo["f_sun"] > 0)
    meas, _ = observe.station_light_curve(geo["station"], geo["t"], geo["az"], geo["el"], irr, rng,
                                          valid=valid, telescope=geo["telescope"])
    ok = np.isfinite(meas.irradiance_W_m2)
    snr_limit = geo["station"].constraints.snr_limit
    d = prepare(geo["L"], geo["O"], irradiance=np.where(ok, meas.irradiance_W_m2, np.nan), range_m=geo["range"],
                f_sun=geo["f_sun"], sun_distance_au=geo["sun_au"], observable=valid & ok, snr=meas.snr,
                snr_limit=snr_limit)
    return d, float(np.nanmean(meas.snr[valid & ok]))


def section_a(geo):
    say("## A. Geometry (thesis Table 2.6)")
    n = len(geo["t"])
    say(f"GOES 15 from POGS, {n} samples at 10 s from {geo['t'][0].isot} UTC (Table 2.6's 05:00; the text says "
        f"10:00). Elevation {np.degrees(geo['el']).min():.1f}-{np.degrees(geo['el']).max():.1f} deg; "
        f"{int((geo['f_sun'] <= 0).sum())} samples in the Earth's umbra (f_Sun = 0, first at "
        f"{geo['t'][np.argmax(geo['f_sun'] <= 0)].isot[11:19] if (geo['f_sun'] <= 0).any() else '-'}), "
        f"{int(((geo['f_sun'] > 0) & (geo['f_sun'] < 1)).sum())} in penumbra; observable (all four "
        f"constraints, geometric): {int(geo['observable'].sum())}. Unlit samples are dropped from the "
        f"noiseless inversions; the noisy ones drop every unobservable or under-SNR-3 sample.")
    say()


def section_b(geo, quick):
    say("## B. Fig 2.49: noiseless convex inversions (thesis settings)")
    say("2,000 Fibonacci candidates, cones pi/20 with 100 samples (capped at 2,000 resampled candidates in "
        "all), merge angle: the largest of pi/8, pi/10, pi/16, pi/24, pi/32 whose re-simulated residual is <= 1 % "
        "('auto'), or pi/8 fixed (the thesis's); supports: exact-Hessian trust region, h0 = 1, <= 100 "
        "iterations. IoU: exact mesh booleans (manifold3d) after equal-volume scaling and centring; "
        "Hausdorff: 20,000 surface samples per mesh, relative to the truth's diameter.")
    rows = []
    for name in ["cube", "icosahedron", "cylinder", "gem"]:
        s = load_model(name).with_materials([THESIS])
        d = noiseless(geo, s)
        for label, kw in [("auto merge, auto closure (default)", {}),
                          ("auto merge, mean closure (ERRATA 2.120)", {"closure": "mean"}),
                          ("auto merge, closure rows in NNLS", {"closure": "nnls"}),
                          ("pi/8 merge (thesis), mean closure", {"merge_angle_rad": np.pi / 8, "closure": "mean"})]:
            c0 = time.process_time()
            r = invert(d, THESIS_BRDF(), **kw)
            cpu = time.process_time() - c0
            tm = r.timings
            iou, hd = metrics.iou(r.mesh, s.mesh), metrics.hausdorff(r.mesh, s.mesh)

            def stage(key):                   # both closure variants' share of a stage
                return sum(v for k, v in tm.items() if k == key or k.startswith(key + "["))
            rows.append([name, label, f"{iou:.4f}", f"{hd:.4f}", f"{r.residual_rms:.3%}",
                         f"{r.observability['merge_angle_rad']:.3f}", r.report()["faces"]["merged"],
                         r.supports.iterations, f"{tm['total']:.2f}", f"{cpu:.2f}",
                         f"{stage('design_matrix'):.2f}", f"{stage('observability'):.2f}",
                         f"{stage('egi_nnls'):.2f}", f"{stage('resample_nnls'):.2f}", f"{stage('supports'):.2f}"])
            if quick:
                break
    table(["shape", "setting", "IoU", "Hausdorff", "residual", "merge angle", "faces", "support it.",
           "pipeline s", "CPU s", "G, GᵀG s", "rank/cond s", "NNLS s", "resample + NNLS s", "supports s"], rows)
    say("Target: <= 3 s for 1,080 observations and 2,000 candidates ('pipeline s': the whole inversion with "
        "the observability report (rank/cond of the Gram matrix), without the truth scoring; 'CPU s': the "
        "process's CPU time, all threads; the stage columns add both closure variants of 'auto').")
    say()


def section_c(geo, quick):
    say("## C. Fig 2.47: initial, resampled and merged EGIs; one NNLS with the same candidates")
    rows = []
    brdf = THESIS_BRDF()
    for name in ["cube", "icosahedron", "cylinder", "gem"][: 2 if quick else 4]:
        s = load_model(name).with_materials([THESIS])
        d = noiseless(geo, s)
        r = invert(d, brdf, truth=s.mesh, observability_rank=False, closure="mean")
        plain = invert(d, brdf, observability_rank=False, closure="mean", refit=False)
        for label, e in [("initial (2,000)", r.egi_initial), ("resampled", r.egi_resampled),
                         ("merged, no re-fit", plain.egi_merged), ("merged + NNLS re-fit (pipeline)", r.egi_merged)]:
            t0 = time.perf_counter()
            mesh, sup = reconstruct(close_mean(e.nonzero()))
            dt = time.perf_counter() - t0
            res = metrics.residual_rms(metrics.simulate(mesh, d.sun_body, d.obs_body, brdf, "convex"), d.ihat)
            rows.append([name, label, len(e.nonzero()), f"{metrics.iou(mesh, s.mesh):.4f}", f"{res:.3%}",
                         sup.iterations, "yes" if sup.converged else "no", f"{dt:.2f}"])
        total = 2000 + r.observability["resample_candidates"]
        t0 = time.perf_counter()
        one = invert(d, brdf, truth=s.mesh, n_candidates=total, resample=False, merge_angle_rad=1e-6,
                     observability_rank=False, closure="mean")
        rows.append([name, f"one NNLS, {total} candidates", len(one.egi_merged), f"{one.iou:.4f}",
                     f"{one.residual_rms:.3%}", one.supports.iterations, "yes" if one.supports.converged else "no",
                     f"{time.perf_counter() - t0:.2f}"])
    table(["shape", "EGI", "faces", "IoU", "residual", "support it.", "converged", "s"], rows)
    say("The pipeline merges at the angle its 'auto' rule picks on the un-refitted merge, then re-fits the "
        "areas at the merged normals by NNLS (kept only when the re-simulated residual falls).")
    say()
    if not quick:
        section_c_held_out(geo, brdf)


def _held_out_convex():
    """Convex shapes the pipeline was not developed on (unit volume after centring)."""
    import trimesh
    rng = np.random.default_rng(5)
    yield "box 1x2x3", trimesh.creation.box([1.0, 2.0, 3.0])
    yield "octahedron (1, 1.3, 0.8)", trimesh.convex.convex_hull(np.vstack([np.eye(3), -np.eye(3)]) * [1, 1.3, 0.8])
    yield "hull of 20 random points", trimesh.convex.convex_hull(rng.normal(size=(20, 3)) * [1, 0.7, 0.5])
    yield "capsule hull", trimesh.convex.convex_hull(trimesh.creation.capsule(height=1.0, radius=0.5,
                                                                              count=[8, 8]).vertices)


def section_c_held_out(geo, brdf):
    """Fig 2.47's claim on held-out shapes and on a second geometry (the unit tests' tumble)."""
    from lcsim_core.brdf import reflectance_matrix
    from lcsim_core.inversion.input import prepare
    sys.path.insert(0, str(HERE.parent))
    from inversion_helpers import tumble_geometry
    Lt, Ot = tumble_geometry()
    rows, wins = [], {"plain": 0, "refit": 0, "n": 0}
    shapes = [(n, load_model(n).mesh) for n in ("cube", "icosahedron", "cylinder", "gem")] + list(_held_out_convex())
    for name, mesh in shapes:
        mesh = mesh.copy()
        mesh.apply_translation(-mesh.center_mass)
        mesh.apply_scale((1.0 / mesh.volume) ** (1 / 3))
        for gname in ("Table 2.6", "tumble"):
            if gname == "Table 2.6":
                ihat = reflectance_matrix(mesh.face_normals, geo["L"], geo["O"], brdf) @ mesh.area_faces
                d = prepare(geo["L"], geo["O"], ihat=ihat * geo["f_sun"], f_sun=geo["f_sun"],
                            observable=geo["f_sun"] > 0)
            else:
                d = prepare(Lt, Ot, ihat=reflectance_matrix(mesh.face_normals, Lt, Ot, brdf) @ mesh.area_faces)
            r = invert(d, brdf, truth=mesh, observability_rank=False, closure="mean")
            p = invert(d, brdf, truth=mesh, observability_rank=False, closure="mean", refit=False)
            i0 = metrics.iou(reconstruct(close_mean(r.egi_initial.nonzero()))[0], mesh)
            i1 = metrics.iou(reconstruct(close_mean(r.egi_resampled.nonzero()))[0], mesh)
            wins["n"] += 1
            wins["plain"] += p.iou > max(i0, i1)
            wins["refit"] += r.iou > max(i0, i1)
            rows.append([name, gname, f"{i0:.4f}", f"{i1:.4f}", f"{p.iou:.4f}", f"{r.iou:.4f}",
                         "yes" if r.observability.get("refit_kept") else "no"])
    say("### C2. The same comparison on four held-out convex shapes and a second geometry")
    say("Noiseless facet-sum light curves of each shape (unit volume), 2,000 candidates, mean closure; 'tumble': the "
        "unit tests' torque-free tumble under a fixed Sun (tests/inversion_helpers.tumble_geometry).")
    say()
    table(["shape", "geometry", "initial IoU", "resampled IoU", "merged (no re-fit) IoU", "merged + re-fit IoU",
           "re-fit kept"], rows)
    say(f"The merged shape is the most accurate of the three in {wins['refit']} of {wins['n']} cases with the "
        f"re-fit ({wins['plain']} of {wins['n']} without it).")
    say()


def section_d(geo, quick):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lcsim_core.io import save_figure
    say("## D. IoU against run time over candidate counts and merge angles (gem, cylinder; closure rows in the NNLS)")
    counts = [200, 500, 1000, 2000, 5000] if not quick else [200, 1000]
    angles = {"pi/8": np.pi / 8, "pi/24": np.pi / 24}
    rows = []
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for k, name in enumerate(["gem", "cylinder"][: 1 if quick else 2]):
        s = load_model(name).with_materials([THESIS])
        d = noiseless(geo, s)
        for alab, a in angles.items():
            xs, ys = [], []
            for m in counts:
                r = invert(d, THESIS_BRDF(), truth=s.mesh, n_candidates=m, resample_budget=m, merge_angle_rad=a,
                           observability_rank=False, closure="nnls")
                tt = r.timings["total"] - r.timings["truth_metrics"]
                xs.append(tt)
                ys.append(r.iou)
                rows.append([name, alab, m, f"{r.iou:.4f}", f"{r.residual_rms:.3%}", len(r.egi_merged), f"{tt:.2f}"])
            ax[k].plot(xs, ys, "o-", label=f"merge {alab}")
            for x, y, m in zip(xs, ys, counts):
                ax[k].annotate(str(m), (x, y), fontsize=7)
        ax[k].set_xscale("log")
        ax[k].set_xlabel("run time s (labels: initial candidates = resample budget)")
        ax[k].set_ylabel("IoU")
        ax[k].set_title(name)
        ax[k].legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, OUT / f"inversion_iou_vs_time{'_quick' if quick else ''}.png", dpi=110)
    table(["shape", "merge", "candidates", "IoU", "residual", "faces", "s"], rows)
    say("Figure: results/inversion_iou_vs_time.png")
    say()


CONCAVE_CASES = [  # (name, model or None for the box-wing, true concavity axis or None, section plane normal)
    ("collapsed_cube", "collapsed_cube", (0, 0, 1.0), (0, 1.0, 0)),
    ("collapsed_icosahedron", "collapsed_icosahedron", (0, 0.526, 0.851), (1.0, 0, 0)),
    ("collapsed_house", "collapsed_house", (0, 0, 1.0), (1.0, 0, 0)),
    ("box_wing (fixed wings)", None, None, (1.0, 0, 0)),
]


def _concave_data(geo_name, geo, name, model):
    """(InversionData, truth mesh) of a concavity case on the Table 2.6 night or the tumble geometry."""
    from tests.inversion_helpers import tumble_geometry
    if geo_name == "Table 2.6":
        L, O, keep = geo["L"], geo["O"], geo["f_sun"] > 0
        f_sun = geo["f_sun"]
    else:
        L, O = tumble_geometry(1080, 10.0)
        keep, f_sun = np.ones(len(L), bool), np.ones(len(L))
    if model is None:
        asm = box_wing(grid=1, tracking="fixed")
        ihat = normalized_irradiance(asm, L, O).Ihat
        return prepare(L, O, ihat=ihat * f_sun, f_sun=f_sun, observable=keep), asm.merged.mesh
    if not isinstance(model, str):                      # a mesh (the held-out collapsed icosahedra)
        from lcsim_core.shape import Shape
        s = Shape(model, [THESIS], name=name)
        ihat = normalized_irradiance(s, L, O, engine="shadowed").Ihat
        return prepare(L, O, ihat=ihat * f_sun, f_sun=f_sun, observable=keep), s.mesh
    s = load_model(model).with_materials([THESIS])
    ihat = normalized_irradiance(s, L, O, engine="shadowed").Ihat
    return prepare(L, O, ihat=ihat * f_sun, f_sun=f_sun, observable=keep), s.mesh


def _iou(a, b):
    try:
        return f"{metrics.iou(a, b):.3f}"
    except ValueError:
        return "n/a"


def _section_outline(ax, mesh, normal, origin, **kw):
    sec = mesh.section(plane_origin=origin, plane_normal=normal)
    if sec is None:
        return
    n = np.asarray(normal, float)
    u = np.cross(n, [0, 0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(u, n)                     # (u, w, n) right-handed: w 'up' for a horizontal n
    first = True
    for ent in sec.entities:
        p = sec.vertices[ent.points] - origin
        ax.plot(p @ u, p @ w, label=kw.pop("label", None) if first else None, **kw)
        first = False


def _candidate_rows(name, gname, c, true_axis):
    rows = []
    ta = None if true_axis is None else np.asarray(true_axis, float) / np.linalg.norm(true_axis)
    for a in c.axis_candidates:
        psi, res = a.best
        err = "-" if ta is None else f"{np.degrees(np.arccos(np.clip(a.axis @ ta, -1, 1))):.1f}"
        gain = 1.0 - res / c.axis_residual_180 if np.isfinite(res) else float("nan")
        rows.append([name, gname, a.source, err, a.n_free_vertices, f"{psi:.1f}",
                     f"{c.axis_residual_180:.2%} -> {res:.2%}", f"{gain:+.1%}", "yes" if a.source == c.axis_source else ""])
    return rows


HELD_OUT_Q0 = (0.2, -0.4, 0.1, 0.9)

AXIS_STAGE_VARIANTS = [  # (label, subdivisions, observation stride, render kw)
    ("reference: 3 subdivisions (as the search), every point, 32 px", 3, 1, {}),
    ("2 subdivisions, every point, 32 px", 2, 1, {}),
    ("1 subdivision, every point, 32 px", 1, 1, {}),
    ("1 subdivision, every 2nd point, 32 px (the stage's default)", 1, 2, {}),
    ("1 subdivision, every 3rd point, 32 px", 1, 3, {}),
    ("1 subdivision, every 2nd point, 16 px", 1, 2, {"resolution": 16}),
]


def axis_stage_settings(convex_mesh, c, d, brdf):
    """The axis stage's candidates (from ConcavityResult ``c``) re-scored at cheaper settings against the
    reference (the search's own subdivision, every point): time, Spearman over all (candidate, depth)
    residuals and the guess's, the winner and its gain. Rows for a table."""
    from scipy.stats import spearmanr

    from lcsim_core.progress import Task
    cands = [(a.source, a.axis) for a in c.axis_candidates]
    rows, ref, ref_win = [], None, None
    for label, lin, stride, kw in AXIS_STAGE_VARIANTS:
        t0 = time.perf_counter()
        out, r180 = C._score_axes(convex_mesh, cands, d, brdf, None, eps_rad=0.5, linear=lin, stride=stride,
                                  render_kw=kw, depths=C.AXIS_DEPTHS, task=Task())
        dt = time.perf_counter() - t0
        flat = np.concatenate([[r180]] + [a.residual for a in out])
        win = min(out, key=lambda a: a.best[1])
        if ref is None:
            ref, ref_win = flat, win.source
        rows.append([label, f"{dt:.1f}", f"{spearmanr(flat, ref)[0]:.3f}", win.source.split(" (")[0],
                     "same" if win.source == ref_win else "DIFFERENT", f"{1 - win.best[1] / r180:+.1%}",
                     f"{win.best[0]:.1f}"])
    return rows


def _held_out_icosahedra(brdf):
    """The pipeline's concavity search on collapsed icosahedra that the axis stage was not tuned on."""
    import trimesh

    from lcsim_core.models import _collapsed_icosahedron
    q = np.asarray(HELD_OUT_Q0, float)
    geos = {"Table 2.6": geometry(), "q0 b": geometry(q0=tuple(q / np.linalg.norm(q)))}
    ico = trimesh.creation.icosahedron().vertices
    rows = []
    for vert, frac, gname in ((2, 0.4, "Table 2.6"), (7, 0.4, "q0 b"), (5, 0.4, "q0 b"), (5, 0.3, "Table 2.6")):
        g = geos[gname]
        mesh = _collapsed_icosahedron(vertex=vert, fraction=frac)
        d, tm = _concave_data("Table 2.6", g, f"ico_v{vert}", mesh)
        ta = ico[vert] / np.linalg.norm(ico[vert])
        r = invert(d, brdf, concavity=True, observability_rank=False)
        c = r.concavity
        err = np.degrees(np.arccos(np.clip(c.axis @ ta, -1, 1)))
        res_truth = metrics.residual_rms(C._render(tm, d, brdf, C.CHEAP_RENDER), d.ihat)
        if c.axis_candidates:
            b = min(c.axis_candidates, key=lambda a: a.best[1])
            bt = (f"{b.source.split(' (')[0]}, {np.degrees(np.arccos(np.clip(b.axis @ ta, -1, 1))):.1f} deg off, "
                  f"gain {1 - b.best[1] / c.axis_residual_180:+.1%}")
            tc = [a for a in c.axis_candidates if np.degrees(np.arccos(np.clip(a.axis @ ta, -1, 1))) < 10]
            if tc and tc[0] is not b:
                bt += (f"; true-axis candidate {tc[0].source.split(' (')[0]} gain "
                       f"{1 - tc[0].best[1] / c.axis_residual_180:+.1%}")
        else:
            bt = "stage not run"
        noise = "-" if c.closure_noise is None else f"{c.closure_noise:.4f}"
        rows.append([f"vertex {vert} to {frac:.0%}, {gname}", f"{err:.1f}", c.axis_source, f"{c.closure_rel:.4f}", noise,
                     f"{c.best_psi_deg:.1f}", f"{c.residual[0]:.2%} -> {c.best_residual:.2%}", f"{res_truth:.2%}",
                     f"{_iou(r.convex_mesh, tm)} -> {_iou(r.mesh, tm)}", f"{c.timings['axis_stage']:.1f}",
                     f"{c.timings['search']:.0f}", bt])
    return rows


def section_e(geo, quick):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.stats import spearmanr

    from lcsim_core.inversion.egi import EGI
    from lcsim_core.io import save_figure
    say("## E. Fig 2.50: concavities (Alg. 2 as corrected; default search: psi 180 (the convex guess), "
        "179.999 (free region flattened), 170 ... 30 in 10 deg steps, 2 bisection refinements around the best; "
        "p of 2.128 to the free region's boundary edges; 'rim' displacement; cheap render 32 px, no MSAA; "
        "a psi < 180 is kept only if it lowers the residual by >= 5 %)")
    say("Each row: the concavity axis used (the closure-error axis of the open resampled EGI refined to its free "
        "faces, or the axis stage's winner) against the known collapse direction; |e|/sum a against the closure noise "
        "|e_initial - e_open|/sum a the search uses (the axis stage runs when |e| < 3 x noise) and against |e|/sum a "
        "of the convex sibling (cube / icosahedron on the same geometry); the residual (RMS of I^ residual / mean I^, the inversion's points, same cheap "
        "render) of the convex guess (psi 180), of the search's best, and of the TRUE mesh (the floor the engine "
        "allows); IoU of the convex guess and of the result against the truth. 'oracle': the same search given "
        "the TRUE axis (not a result; it separates the axis from the displacement).")
    brdf = THESIS_BRDF()
    cheap = C.CHEAP_RENDER
    cases = CONCAVE_CASES[:1] if quick else CONCAVE_CASES
    geos = ["Table 2.6"] if quick else ["Table 2.6", "tumble"]
    rows, oracle_rows, rank_rows, curves, shapes, cand_rows = [], [], [], {}, {}, []
    variant_rows, speed_rows, axis_rows = [], [], []
    floor = {}
    for gname in geos:
        for sib in ("cube", "icosahedron"):
            dd, _ = _concave_data(gname, geo, sib, sib)
            rr = invert(dd, brdf, closure="mean", observability_rank=False)
            floor[(gname, sib)] = C.closure_axis(rr.egi_resampled)[1]
        for name, model, axis, sec_n in cases:
            d, truth_mesh = _concave_data(gname, geo, name, model)
            try:
                r = invert(d, brdf, concavity=True, observability_rank=False)
            except LowObservabilityError as exc:
                rows.append([name, gname] + ["-"] * 8 + [str(exc)[:60]])
                continue
            c = r.concavity
            ax_err = (f"{np.degrees(np.arccos(np.clip(c.axis @ (np.asarray(axis) / np.linalg.norm(axis)), -1, 1))):.1f}"
                      if axis is not None else "-")
            sib = "icosahedron" if "icosahedron" in name else "cube"
            res_truth = metrics.residual_rms(C._render(truth_mesh, d, brdf, cheap), d.ihat) if model else float("nan")
            noise = "-" if c.closure_noise is None else f"{c.closure_noise:.4f}"
            rows.append([name, gname, ax_err, c.axis_source, f"{c.closure_rel:.4f}", noise,
                         f"{floor[(gname, sib)]:.4f} ({sib})",
                         f"{c.best_psi_deg:.1f}", f"{c.residual[0]:.2%} -> {c.best_residual:.2%}",
                         f"{res_truth:.2%}" if model else "-",
                         f"{_iou(r.convex_mesh, truth_mesh)} -> {_iou(r.mesh, truth_mesh)}", c.n_faces,
                         f"{c.timings['axis_stage']:.1f}", f"{c.timings['search']:.0f}"])
            cand_rows.extend(_candidate_rows(name, gname, c, axis))
            curves[(name, gname)] = (c.psi_deg, c.residual)
            shapes[(name, gname)] = (truth_mesh, r.convex_mesh, r.mesh, sec_n)
            if axis is not None:
                ta = np.asarray(axis, float) / np.linalg.norm(axis)
                oc = C.add_concavity(r.convex_mesh, EGI([-ta], [1.0]), d, brdf, axis_select="closure")
                oracle_rows.append([name, gname, f"{oc.best_psi_deg:.1f}",
                                    f"{oc.residual[0]:.2%} -> {oc.best_residual:.2%}",
                                    _iou(oc.best_mesh, truth_mesh)])
            if name == "collapsed_house":
                # how the house comes out wrong: 2.128 digs the free region towards its whole boundary,
                # so even on the true axis at the true angle it makes a hipped pit, not the V trough
                ta = np.asarray(axis, float)
                sub = C.subdivide(r.convex_mesh, 3)
                ff, fv, ra = C.classify(sub, ta, 0.5)
                m90 = C.displace(sub, ta, np.radians(90.0), fv, ra, "rim", ff)
                r90 = metrics.residual_rms(C._render(m90, d, brdf, cheap), d.ihat)
                say(f"collapsed house, {gname}: the convex guess displaced at the TRUE angle (psi 90) on the TRUE "
                    f"axis: IoU {_iou(m90, truth_mesh)}, residual {r90:.2%} (convex guess {c.residual[0]:.2%}): a hipped "
                    "pit (p measured to all four sides of the free region) instead of the V trough between the gable walls.")
                shapes[("house: psi 90, true axis (section along the ridge)", gname)] = (truth_mesh, None, m90, (0, 1.0, 0))
            if name == "collapsed_cube" and gname == "Table 2.6":
                sub = C.subdivide(r.convex_mesh, 3)
                ff, fv, ra = C.classify(sub, c.axis, 0.5)
                pf = C.p_distance(sub, c.axis, fv, ra, "rim", ff)
                ref = []
                for ang in c.psi_deg:
                    m = sub if ang >= 180 else C.displace(sub, c.axis, np.radians(ang), fv, ra, "rim", ff, p=pf)
                    ref.append(metrics.residual_rms(metrics.simulate(m, d.sun_body, d.obs_body, brdf, "shadowed",
                                                                     resolution=128), d.ihat))
                rank_rows.append([name, " ".join(f"{x:.3f}" for x in c.residual), " ".join(f"{x:.3f}" for x in ref),
                                  f"{spearmanr(c.residual, ref)[0]:.3f}",
                                  f"{c.psi_deg[int(np.argmin(c.residual))]:.0f} / {c.psi_deg[int(np.argmin(ref))]:.0f}"])
                # the render plumbing (render_score): the same candidates with all faces, and at 16 px
                from lcsim_core.inversion.render_score import merge_coplanar
                cands = [sub if ang >= 180 else C.displace(sub, c.axis, np.radians(ang), fv, ra, "rim", ff, p=pf)
                         for ang in c.psi_deg]
                for label, kw in [("32 px, no MSAA, coplanar faces merged (the search's own)", dict(cheap)),
                                  ("32 px, no MSAA, all faces", dict(cheap, merge=False)),
                                  ("16 px, no MSAA, coplanar faces merged", dict(cheap, resolution=16))]:
                    t0 = time.perf_counter()
                    res = [metrics.residual_rms(C._render(m, d, brdf, kw), d.ihat) for m in cands]
                    variant_rows.append([label, f"{spearmanr(res, ref)[0]:.3f}",
                                         f"{c.psi_deg[int(np.argmin(res))]:.0f} / {c.psi_deg[int(np.argmin(ref))]:.0f}",
                                         f"{max(abs(a - b) for a, b in zip(res, c.residual)):.4f}",
                                         f"{time.perf_counter() - t0:.1f}"])
                tri = [len(m.faces) for m in cands]
                tri_m = [len(merge_coplanar(m).faces) for m in cands]
                say(f"Triangles rendered per candidate (collapsed cube, {len(cands)} psi): {min(tri)}-{max(tri)} faces, "
                    f"after merging coplanar faces {min(tri_m)}-{max(tri_m)} (psi 180: {tri[0]} -> {tri_m[0]}).")
                # the 8-psi speed target (a ~5k-face mesh: the collapsed cube's guess with 3 subdivisions is
                # smaller, so the icosahedron's is timed below too)
                t8 = C.add_concavity(r.convex_mesh, r.egi_resampled, d, brdf, psi_deg=list(np.arange(180.0, 39.0, -20.0)),
                                     refine=0, initial_egi=r.egi_initial)
                say(f"8-psi search (180, 160, ..., 40, no refinement), collapsed cube guess on Table 2.6: "
                    f"{t8.n_faces} faces, {t8.timings['search']:.1f} s, best psi {t8.best_psi_deg:.0f}; axis stage "
                    f"{t8.timings['axis_stage']:.1f} s ({t8.axis_reason}).")
            if name == "collapsed_icosahedron" and gname == "Table 2.6" and c.axis_candidates:
                axis_rows.extend(axis_stage_settings(r.convex_mesh, c, d, brdf))
            if name == "collapsed_icosahedron" and gname == "Table 2.6":
                # the 8-psi target on the ~5k-face guess, with the axis stage as the pipeline runs it, and on
                # the closure axis alone (the old path: more free vertices, so more triangles per render)
                for label, kw in (("axis stage (pipeline default)", {}), ("closure axis only", {"axis_select": "closure"})):
                    t0 = time.perf_counter()
                    t8 = C.add_concavity(r.convex_mesh, r.egi_resampled, d, brdf,
                                         psi_deg=list(np.arange(180.0, 39.0, -20.0)), refine=0,
                                         initial_egi=r.egi_initial, **kw)
                    speed_rows.append([label, t8.n_faces, t8.n_free_vertices, len(t8.psi_deg),
                                       f"{t8.timings['axis_stage']:.1f}", f"{t8.timings['search']:.1f}",
                                       f"{time.perf_counter() - t0:.1f}", f"{t8.best_psi_deg:.1f}", t8.axis_source])
    table(["truth", "geometry", "axis error deg", "axis from", "|e|/sum a", "closure noise", "convex sibling |e|/sum a",
           "best psi", "residual psi=180 -> best", "residual of the TRUE mesh", "IoU convex -> final", "faces searched",
           "axis stage s", "search s"], rows)
    if cand_rows:
        say("Axis stage candidates (where it ran): coarse depth search d/p = 1/32 ... 1 (psi 176.4 ... 90) on the guess "
            "subdivided once, every 2nd observation, 32 px no MSAA; gain = 1 - best / convex guess on the same data "
            "(>= 5 % to win).")
        table(["truth", "geometry", "candidate", "axis error deg", "free vertices", "best coarse psi",
               "coarse residual (guess -> best)", "gain", "chosen"], cand_rows)
    if axis_rows:
        say("The axis stage's setting (collapsed icosahedron, Table 2.6): its candidates re-scored at each setting; "
            "Spearman over all (candidate, depth) coarse residuals and the guess's against the reference:")
        table(["setting", "s", "Spearman vs reference", "winner", "winner vs reference", "winner's gain",
               "winner's psi"], axis_rows)
    if not quick:
        held = _held_out_icosahedra(brdf)
        say("Held-out collapsed icosahedra (not tuned on: other vertices, another rotation state q0 = "
            "[0.2, -0.4, 0.1, 0.9]/|.| with the Table 2.6 omega0 and night, a deeper 30 % collapse); the pipeline "
            "default (invert(..., concavity=True)):")
        table(["case", "axis error deg", "axis from", "|e|/sum a", "closure noise", "best psi",
               "residual psi=180 -> best", "residual of the TRUE mesh", "IoU convex -> final", "axis stage s",
               "search s", "axis stage's best candidate"], held)
    if speed_rows:
        say("8-psi search (180, 160, ..., 40, no refinement) on the collapsed icosahedron's guess, Table 2.6 "
            f"(load average {os.getloadavg()[0]:.1f}):")
        table(["axis", "faces", "free vertices", "psi", "axis stage s", "search s", "wall s", "best psi", "axis from"],
              speed_rows)
    table(["truth (oracle: TRUE axis given)", "geometry", "best psi", "residual psi=180 -> best", "IoU final"],
          oracle_rows)
    if rank_rows:
        table(["truth", "cheap residuals per psi (as searched)", "reference 128 px residuals", "Spearman",
               "best cheap / ref"], rank_rows)
    if variant_rows:
        table(["collapsed cube, render of the psi candidates", "Spearman vs 128 px", "best / ref",
               "max |residual - search's|", "s (all psi)"], variant_rows)
    # figures: residual against psi; cross-sections truth / convex guess / result
    fig, axs = plt.subplots(1, len(geos), figsize=(5.5 * len(geos), 4), squeeze=False)
    for k, gname in enumerate(geos):
        for (name, g), (ps, rs) in curves.items():
            if g == gname:
                ps, rs = np.asarray(ps), np.asarray(rs)
                o = np.argsort(ps)[:-1]                  # 180 (the convex guess) drawn apart
                line, = axs[0, k].plot(ps[o], rs[o], "o-", ms=3, label=name)
                axs[0, k].plot([181.5], [rs[np.argmax(ps)]], "*", ms=10, color=line.get_color())
        axs[0, k].set_xlabel("psi deg (star: convex guess; 180 on the curve: flattened)", fontsize=8)
        axs[0, k].set_ylabel("RMS residual / mean I^ (32 px)")
        axs[0, k].set_yscale("log")
        axs[0, k].set_title(gname)
        axs[0, k].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, OUT / "inversion_concavity_psi.png", dpi=110)
    plt.close(fig)
    cols = list(dict.fromkeys(k_[0] for k_ in shapes))
    fig, axs = plt.subplots(len(geos), len(cols), figsize=(3.6 * len(cols), 3.6 * len(geos)), squeeze=False)
    for (name, gname), (tm, cm, fm, sec_n) in shapes.items():
        a = axs[geos.index(gname), cols.index(name)]
        for mesh, sty, lab in ((tm, dict(color="k", lw=2), "truth"), (cm, dict(color="tab:blue", ls="--"), "convex guess"),
                               (fm, dict(color="tab:red"), "result" if cm is not None else "displaced")):
            if mesh is None:
                continue
            if mesh is tm:
                m = mesh.copy()
                m.apply_translation(-m.center_mass if m.is_volume else -m.centroid)
            else:
                try:
                    m = metrics.aligned(mesh, tm)[0]
                except Exception:
                    m = mesh
            _section_outline(a, m, sec_n, np.zeros(3), label=lab, **sty)
        a.set_aspect("equal")
        a.set_title(f"{name}\n{gname}", fontsize=7)
        a.legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, OUT / "inversion_concavity_sections.png", dpi=110)
    plt.close(fig)
    say("Figures: results/inversion_concavity_psi.png (residual against psi), results/inversion_concavity_sections.png "
        "(cross-sections through the concavity axis: truth, convex guess, result; equal volume, centroids aligned).")
    say("Target: 8 psi values on a ~5k-face subdivided mesh over 1,080 observations <= 20 s.")
    say()


def _crossing(x, y, level):
    """The first x (log-interpolated) where y, rising with x, reaches ``level``; None if never."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    for i in range(1, len(x)):
        if y[i - 1] < level <= y[i]:
            f = (level - y[i - 1]) / (y[i] - y[i - 1])
            return float(np.exp(np.log(x[i - 1]) + f * (np.log(x[i]) - np.log(x[i - 1]))))
    return None


def section_f(geo, quick):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lcsim_core.io import save_figure
    say("## F. Fig 2.48: noise boundary (cube widths 0.02-0.06 m and beyond, the project's CCD noise, POGS)")
    thesis_widths = [0.02, 0.03, 0.035, 0.04, 0.045, 0.05, 0.06]
    extra = [0.08, 0.10, 0.14, 0.20]        # where the median IoU reaches the convex targets
    widths = thesis_widths + extra if not quick else [0.03, 0.05]
    # thesis settings: 2,000 candidates, cones pi/20 x 100 (the default 2,000 resample cap), the
    # thesis's theta_merge pi/8 ('auto' picks the least residual under noise, i.e. the smallest
    # angle and the most faces: same IoU within about 0.01 in a 2-inversion check, twice the time)
    n_cand = 2000 if not quick else 500
    kw = dict(n_candidates=n_cand, resample_budget=n_cand, merge_angle_rad=np.pi / 8, observability_rank=False)
    n_inv = 10 if not quick else 2
    cube = load_model("cube").with_materials([THESIS])      # 2 m: scale = width / 2
    n = len(geo["t"])
    umbra = int((geo["f_sun"] <= 0).sum())
    pen = int(((geo["f_sun"] > 0) & (geo["f_sun"] < 1)).sum())
    valid = int((geo["observable"] & (geo["f_sun"] > 0)).sum())
    say(f"Of the {n} samples (10 s from {geo['t'][0].isot[:16]} UTC), {umbra} are in the Earth's umbra "
        f"(f_Sun = 0, from {geo['t'][np.argmax(geo['f_sun'] <= 0)].isot[11:16]} UTC) and {pen} in its penumbra: "
        f"{umbra + pen} touched by the shadow (the issue's 'about 90 unlit'). The umbra samples are not "
        f"observable and are dropped; the penumbra ones are kept with Î divided by f_Sun (2.109 with 2.102). "
        f"{valid} samples are lit and observable; the others are dropped as well, and so is every point "
        f"measured under SNR {geo['station'].constraints.snr_limit:g} (thesis 2.102). Settings: {n_cand} Fibonacci "
        f"candidates, cones pi/20 x 100 (resampled candidates capped at {n_cand}), theta_merge pi/8 (thesis), "
        f"closure 'auto'; {n_inv} noise draws per width (seeds 1000-{1000 + n_inv - 1}).")
    say()
    rows, pts, med = [], [], []
    t_inv = []
    for w in widths:
        ious, snrs, kept, low, fails = [], [], [], [], 0
        for k in range(n_inv):
            rng = np.random.default_rng(1000 + k)
            d, snr = noisy(geo, cube, rng, scale=w / 2.0)
            snrs.append(snr)
            kept.append(len(d))
            low.append(d.dropped.get("below_snr_limit", 0))
            t0 = time.perf_counter()
            try:
                r = invert(d, THESIS_BRDF(), truth=cube.mesh, **kw)
                ious.append(r.iou)
                pts.append((w, snr, r.iou))
            except LowObservabilityError:
                fails += 1
            t_inv.append(time.perf_counter() - t0)
        q = np.percentile(ious, [25, 50, 75]) if ious else [np.nan] * 3
        med.append((w, float(np.mean(snrs)), float(q[1])))
        rows.append([w, f"{np.mean(snrs):.2f}", f"{np.mean(kept):.0f}", f"{np.mean(low):.0f}", f"{q[1]:.3f}",
                     f"{q[0]:.3f}-{q[2]:.3f}", f"{np.min(ious) if ious else np.nan:.3f}",
                     f"{np.max(ious) if ious else np.nan:.3f}", fails])
    table(["width m", "mean SNR", "points kept (mean)", "under SNR limit (mean)", "median IoU", "IQR",
           "min IoU", "max IoU", "no shape"], rows)
    m = np.array(med)
    if pts and not quick:
        from astropy.table import Table

        from lcsim_core.io import write_table
        write_table(Table(np.array(pts), names=["width_m", "mean_snr", "iou"]), OUT / "inversion_noise_boundary.csv")
    say(f"{len(t_inv)} inversions, {np.sum(t_inv):.0f} s ({np.median(t_inv):.1f} s median each).")
    cross = {lev: _crossing(m[:, 1], m[:, 2], lev) for lev in (0.8, 0.9, 0.93)}
    say("Median IoU against mean SNR (log-interpolated between widths): " + "; ".join(
        f"reaches {lev} at SNR {'%.1f' % c if c else 'not in range'}" for lev, c in cross.items()) + ".")
    say()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    if pts:
        p = np.array(pts)
        sc = ax.scatter(p[:, 1], p[:, 2], c=p[:, 0] * 100, s=14, cmap="viridis", alpha=0.8, label="one inversion")
        fig.colorbar(sc, ax=ax, label="cube width cm")
        ax.plot(m[:, 1], m[:, 2], "k-", lw=1.2, label="median per width")
        for w, x, y in med:
            ax.annotate(f"{w * 100:g} cm", (x, y), textcoords="offset points", xytext=(3, -10), fontsize=7)
        ax.axhline(0.93, color="r", ls="--", lw=0.8, label="IoU 0.93 (convex target)")
        if cross[0.93]:
            ax.axvline(cross[0.93], color="r", ls=":", lw=0.8)
    ax.set_xscale("log")
    from matplotlib.ticker import NullFormatter, ScalarFormatter
    ax.set_xticks([1, 2, 3, 4, 5, 7, 10, 15, 20, 30, 50])
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("mean SNR of the measured points")
    ax.set_ylabel("IoU (equal volume, centred)")
    ax.set_title("cube inversions with CCD noise (Table 2.6 geometry, 10 per width)")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    save_figure(fig, OUT / f"inversion_noise_boundary{'_quick' if quick else ''}.png", dpi=110)
    say("Figure: results/inversion_noise_boundary.png (IoU of every inversion against its mean SNR, colour = width).")
    say()


def _nights(name, n_nights, start, seed0, scale=0.5):
    """Noisy nights of a bundled model (scaled), 3 h a night at 10 s from ``start``, one tumble clock."""
    shape = load_model(name).with_materials([THESIS])
    truth = shape.mesh.copy()
    truth.apply_scale(scale)
    clock0 = Time(start, scale="utc")
    data, snrs = [], []
    for k in range(n_nights):
        geo = geometry(start=(clock0 + k * u.day).isot, n=1080, step=10.0, clock0=clock0)
        d, snr = noisy(geo, shape, np.random.default_rng(seed0 + k), scale=scale)
        data.append(d)
        snrs.append(snr)
    return truth, data, snrs


def section_g(quick):
    from lcsim_core.inversion.noisy import sdf_merge
    say("## G. Fig 2.53: 16 nights of a 1 m cylinder (noisy), SDF-weighted merge")
    say("Each night: 1,080 samples at 10 s (3 h) from 05:00 UTC, GOES 15 from POGS, one tumble clock from "
        "2023-01-01 05:00 UTC, the project's CCD noise; unobservable and under-SNR-3 points dropped; convex "
        "inversion with 1,000 candidates (resample cap 1,000), 'auto' merge angle and closure. Weights: per-face "
        "uncertainty 2.133-2.139 with ERRATA 2.137, w = 1 - u (floor 1e-3), nearest reference face direction "
        "(ERRATA 2.140, cKDTree). Merge on a 64^3 grid; statistic per grid point: 'midmean' (the default: weighted "
        "interquartile mean) or 'mean' (Alg. 3 / 2.132 as printed). IoU: exact booleans against the "
        "true mesh, equal volume, centred.")
    say()
    kw = dict(n_candidates=1000, resample_budget=1000, observability_rank=False)
    cases = [("cylinder", 16, "2023-01-01T05:00:00", 500, "the issue's case (both rules were chosen on it)"),
             ("cylinder", 16, "2023-01-01T05:00:00", 2000, "other noise draws: held out from both choices"),
             ("gem", 8, "2023-01-01T05:00:00", 700, "seen while choosing the midmean"),
             ("cube", 8, "2023-02-15T05:00:00", 900, "seen while choosing the midmean"),
             ("icosahedron", 8, "2023-03-01T05:00:00", 1100, "held out for the midmean; seen when choosing to leave flagged nights out")]
    if quick:
        cases = [("cylinder", 3, "2023-01-01T05:00:00", 500, "quick")]
    rows = []
    for name, n_nights, start, seed0, note in cases:
        t0 = time.perf_counter()
        truth, data, snrs = _nights(name, n_nights, start, seed0)
        t_sim = time.perf_counter() - t0
        res = invert_nights(data, THESIS_BRDF(), truth=truth, resolution=64, **kw)
        rep = res.report()
        meshes = [n.mesh for n in res.nights]
        use = res.merged_nights
        other = {}
        for stat in ("midmean", "mean"):
            for sub, idx in (("all", range(len(meshes))), ("unflagged", use)):
                if stat == "midmean" and sub == "unflagged":
                    continue                  # the default: rep["merged_iou"]
                m = sdf_merge([meshes[i] for i in idx], [res.weight_fns[i] for i in idx], resolution=64,
                              statistic=stat)
                other[stat, sub] = metrics.iou(m, truth)
        nights_iou = np.array(rep["night_iou"])
        rows.append([f"{name} x{n_nights}, {start[:10]}, seeds {seed0}-", note, f"{np.min(snrs):.0f}-{np.max(snrs):.0f}",
                     f"{nights_iou.min():.4f} / {np.median(nights_iou):.4f} / {nights_iou.max():.4f}",
                     f"{sum(n.low_observability for n in res.nights)}"
                     + (" (all: merged anyway)" if "low_observability:all_nights" in res.flags else ""),
                     f"**{rep['merged_iou']:.4f}**", f"{other['midmean', 'all']:.4f}",
                     f"{other['mean', 'unflagged']:.4f}", f"{other['mean', 'all']:.4f}",
                     f"{rep['merged_hausdorff_rel']:.4f}", f"{rep['timings_s']['nights']:.1f}",
                     f"{rep['timings_s']['sdf_merge']:.1f}"])
        if name == "cylinder" and seed0 == 500:
            say(f"Issue case: {n_nights} nights simulated in {t_sim:.1f} s (not counted); mean SNR per night "
                f"{np.min(snrs):.1f}-{np.max(snrs):.1f}; points kept per night "
                + ", ".join(str(len(d)) for d in data) + ". Night IoUs: "
                + ", ".join(f"{x:.3f}" for x in nights_iou))
            # the grid's own loss: one night through the same 64^3 merge
            one = metrics.iou(sdf_merge(meshes[:1], None, resolution=64), truth)
            say(f"Grid check: night 1 alone through the 64^3 SDF and marching cubes: IoU {one:.5f} against its "
                f"own {nights_iou[0]:.5f} (the grid costs {abs(nights_iou[0] - one):.1e}).")
            say(f"Median night IoU {rep['median_night_iou']:.4f}, merged (default) IoU {rep['merged_iou']:.4f} "
                f"(Hausdorff {rep['merged_hausdorff_rel']:.4f} of the diameter). Time: nights' inversions "
                f"{rep['timings_s']['nights']:.1f} s + SDF merge {rep['timings_s']['sdf_merge']:.1f} s (target <= 60 s "
                f"for the merge).")
            say()
    table(["case", "note", "mean SNR per night", "night IoU min / median / max", "nights flagged (left out of the default)",
           "merged: midmean, unflagged (default)", "midmean, all nights", "mean, unflagged",
           "mean, all nights (Alg. 3 as printed)", "Hausdorff (default)", "nights s", "merge s (default)"], rows)
    say("Flagged: the night's own observability report says low observability (InversionResult.low_observability: "
        "rank of G^T G, unlit candidate normals, rank-deficient merged EGI); such nights are inverted and reported "
        "but left out of the default merge. No truth is used to choose nights or weights.")
    say()


def _clock():
    return time.perf_counter(), time.process_time()


def _since(t):
    return time.perf_counter() - t[0], time.process_time() - t[1]


def worker(kind: str, arg: str) -> dict:
    """One timed job of section S with whatever lcsim tree ``--root`` put first on the path."""
    import lcsim_core
    out = {"root": str(Path(lcsim_core.__file__).resolve().parent.parent)}
    if kind == "convex":
        geo = geometry()
        s = load_model(arg).with_materials([THESIS])
        d = noiseless(geo, s)
        t = _clock()
        r = invert(d, THESIS_BRDF())
        out["wall"], out["cpu"] = _since(t)
        out.update(iou=metrics.iou(r.mesh, s.mesh), residual=r.residual_rms, faces=len(r.egi_merged),
                   closure=r.observability.get("closure"))
    elif kind == "concavity":
        geo = geometry()
        s = load_model(arg).with_materials([THESIS])
        d = noiseless(geo, s, engine="shadowed")
        from lcsim_core.inversion.pipeline import InversionConfig
        # the convex guess (untimed), as the pipeline's concavity path makes it (no merge re-fit there)
        off = {"refit": False} if "refit" in InversionConfig.__dataclass_fields__ else {}
        r = invert(d, THESIS_BRDF(), closure="mean", observability_rank=False, **off)
        psi = list(np.arange(180.0, 39.0, -20.0))
        import inspect
        # as the pipeline calls it (the initial EGI gives the closure noise); a baseline without the axis
        # stage does not take it
        kw = {"initial_egi": r.egi_initial} if "initial_egi" in inspect.signature(C.add_concavity).parameters else {}
        t = _clock()
        c = C.add_concavity(r.convex_mesh, r.egi_resampled, d, THESIS_BRDF(), psi_deg=psi, refine=0, **kw)
        out["wall"], out["cpu"] = _since(t)
        out.update(faces=c.n_faces, n_psi=len(c.psi_deg), steps=len(c.psi_deg) * len(d),
                   residual=[float(x) for x in c.residual], best_psi=c.best_psi_deg,
                   axis_stage_s=float(c.timings.get("axis_stage", 0.0)), search_s=float(c.timings["search"]))
    elif kind == "nights":
        nights = int(arg)
        cyl = load_model("cylinder").with_materials([THESIS])
        truth = cyl.mesh.copy()
        truth.apply_scale(0.5)
        clock0 = Time("2023-01-01T05:00:00", scale="utc")
        data = []
        for k in range(nights):                     # the nights' simulation: not timed
            geo = geometry(start=(clock0 + k * u.day).isot, n=1080, step=10.0, clock0=clock0)
            data.append(noisy(geo, cyl, np.random.default_rng(500 + k), scale=0.5)[0])
        t = _clock()
        res = invert_nights(data, THESIS_BRDF(), resolution=64, n_candidates=1000, resample_budget=1000,
                            observability_rank=False)
        out["wall"], out["cpu"] = _since(t)
        out.update(nights_s=res.timings["nights"], sdf_merge_s=res.timings["sdf_merge"],
                   merged_iou=metrics.iou(res.merged, truth),
                   median_night_iou=float(np.median([metrics.iou(n.mesh, truth) for n in res.nights])))
    else:
        raise SystemExit(f"unknown worker {kind!r}")
    return out


def section_s(baseline: str, quick: bool, threads: int | None, kinds=("convex", "concavity", "nights")):
    import json
    import subprocess
    say("## S. Speed against the baseline commit (same run, alternating subprocesses)")
    own = str(HERE.parent.parent)
    env = dict(os.environ)
    if threads:
        env["OPENBLAS_NUM_THREADS"] = env["OMP_NUM_THREADS"] = str(threads)
    jobs = [("convex", x) for x in (["cube", "gem"] if quick else ["cube", "icosahedron", "cylinder", "gem"])]
    jobs += [("concavity", "collapsed_icosahedron"), ("nights", "3" if quick else "16")]
    jobs = [j for j in jobs if j[0] in kinds]
    rows = []
    for kind, arg in jobs:
        got = {}
        for label, root in (("old", baseline), ("new", own)):
            p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", kind, arg, "--root", root],
                               capture_output=True, text=True, env=env)
            line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
            if p.returncode or not line:
                say(f"{kind} {arg} ({label}) failed: {p.stderr[-500:]}")
                break
            got[label] = json.loads(line[-1][7:])
        if len(got) < 2:
            continue
        o, n = got["old"], got["new"]
        if kind == "convex":
            acc = (f"IoU {o['iou']:.4f} / {n['iou']:.4f}, residual {o['residual']:.3%} / {n['residual']:.3%}, "
                   f"faces {o['faces']} / {n['faces']}")
        elif kind == "concavity":
            acc = (f"{n['faces']} faces x {n['n_psi']} psi x 1,080 = {n['steps']} steps; best psi {o['best_psi']:.0f} / "
                   f"{n['best_psi']:.0f}; residuals old " + " ".join(f"{x:.3f}" for x in o["residual"])
                   + "; new " + " ".join(f"{x:.3f}" for x in n["residual"]))
        else:
            acc = (f"nights' inversions {o['nights_s']:.1f} / {n['nights_s']:.1f} s, SDF merge {o['sdf_merge_s']:.1f} / "
                   f"{n['sdf_merge_s']:.1f} s; merged IoU {o['merged_iou']:.4f} / {n['merged_iou']:.4f}, median night "
                   f"{o['median_night_iou']:.4f} / {n['median_night_iou']:.4f}")
        rows.append([f"{kind} {arg}", f"{o['wall']:.2f}", f"{n['wall']:.2f}", f"{o['wall'] / n['wall']:.1f}x",
                     f"{o['cpu']:.2f}", f"{n['cpu']:.2f}", f"{o['cpu'] / n['cpu']:.1f}x", acc])
    table(["job", "old wall s", "new wall s", "wall ratio", "old CPU s", "new CPU s", "CPU ratio",
           "accuracy old / new"], rows)
    say(f"Baseline: {baseline}; BLAS threads: {threads or 'default'}; load average {os.getloadavg()[0]:.1f} at the "
        f"end. CPU s: the process's CPU time (all threads), the better estimate on a shared machine.")
    say()


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--quick", action="store_true")
    p.add_argument("--only", "--sections", dest="only", default="ABCDEFG")
    p.add_argument("--baseline", default=None, help="a worktree of the old code, for section S")
    p.add_argument("--threads", type=int, default=None, help="BLAS threads of section S's workers")
    p.add_argument("--s-jobs", default="convex,concavity,nights", help="section S's jobs (comma list)")
    p.add_argument("--worker", nargs=2, default=None, help=argparse.SUPPRESS)
    p.add_argument("--root", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        import json
        print("RESULT " + json.dumps(worker(*a.worker)), flush=True)
        return 0
    OUT.mkdir(parents=True, exist_ok=True)
    SPLICE["quick"] = a.quick           # a quick run writes inversion_quick.md and *_quick.png
    if set(a.only.upper()) != set("ABCDEFG") and not a.quick:
        from datetime import datetime, timezone
        SPLICE.update(on=True, note=f"(Re-run alone with --only {a.only} on "
                      f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {os.cpu_count()} CPUs, load average "
                      f"{os.getloadavg()[0]:.1f} at the start; the other sections are from the full run.)")
    say("# Shape inversion benchmark (thesis 2.8-2.13)")
    say(f"Machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the start (shared; compare "
        f"within this run). {'QUICK run. ' if a.quick else ''}")
    say()
    t0 = time.perf_counter()
    geo = geometry()
    if "A" in a.only:
        section_a(geo)
    for key, fn in (("B", section_b), ("C", section_c), ("D", section_d), ("E", section_e), ("F", section_f)):
        if key in a.only:
            ts = time.perf_counter()
            fn(geo, a.quick)
            say(f"(section {key}: {time.perf_counter() - ts:.0f} s)")
            say()
            flush_md()
    if "G" in a.only:
        ts = time.perf_counter()
        section_g(a.quick)
        say(f"(section G: {time.perf_counter() - ts:.0f} s)")
        flush_md()
    if "S" in a.only:
        if not a.baseline:
            raise SystemExit("section S needs --baseline PATH (e.g. git worktree add --detach /tmp/base f1ae4d0)")
        ts = time.perf_counter()
        section_s(a.baseline, a.quick, a.threads, tuple(a.s_jobs.split(",")))
        say(f"(section S: {time.perf_counter() - ts:.0f} s)")
        flush_md()
    say(f"Benchmark wall time {time.perf_counter() - t0:.0f} s; load average {os.getloadavg()[0]:.1f} at the end.")
    flush_md()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
