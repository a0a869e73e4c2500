"""Concavities from the EGI closure error (thesis 2.7.2), scored with the shadowed engine."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from lcsim_core.brdf import Material, get_brdf
from lcsim_core.inversion import concavity as C
from lcsim_core.inversion import metrics
from lcsim_core.inversion.egi import fibonacci_sphere, design_matrix, fit_egi
from lcsim_core.inversion.input import prepare
from lcsim_core.inversion.pipeline import THESIS_BRDF, invert
from lcsim_core.models import _collapsed_cube, load_model
from lcsim_core.render import gl_unavailable_reason, normalized_irradiance
from lcsim_core.shape import Shape

from tests.inversion_helpers import light_curve

pytestmark = pytest.mark.gl
needs_gl = pytest.mark.skipif(gl_unavailable_reason() is not None, reason=str(gl_unavailable_reason()))
THESIS = Material("thesis", "phong", {"C_d": 0.5, "C_s": 0.5, "n": 10.0})
QUICK = dict(psi_deg=[180, 150, 120, 90, 60], refine=0, linear=2)


def test_displacement_makes_the_valley_angle():
    """A flat-topped box: free vertices drop by p cot(psi/2) (2.128); both modes agree on a flat top."""
    box = trimesh.creation.box(extents=(2, 2, 2))
    sub = C.subdivide(box, 3)
    axis = np.array([0, 0, 1.0])
    ff, fv, ra = C.classify(sub, axis, 0.5)
    assert np.all(np.isclose(sub.vertices[fv | ra][:, 2], 1.0))          # only the top face
    assert np.all(np.isclose(np.abs(sub.vertices[ra][:, :2]).max(axis=1), 1.0))   # the rim
    for mode, free_face in (("thesis", None), ("rim", None), ("thesis", ff), ("rim", ff)):
        m = C.displace(sub, axis, np.radians(90), fv, ra, mode=mode, free_face=free_face)
        centre = np.argmin(np.linalg.norm(m.vertices[:, :2], axis=1) + 10 * (sub.vertices[:, 2] < 0.5))
        assert np.isclose(m.vertices[centre, 2], 0.0, atol=1e-9)          # p = 1, cot 45 = 1
        # the result is the collapsed cube of the models (a pyramid pit of internal angle 90)
        assert metrics.iou(m, _collapsed_cube(90.0), align=False) > 0.99     # p to the nearest rim VERTEX
    assert np.allclose(C.displace(sub, axis, np.pi, fv, ra).vertices, sub.vertices)


@needs_gl
def test_collapsed_cube_is_recovered():
    truth = load_model("collapsed_cube").with_materials([THESIS])
    brdf = THESIS_BRDF()
    data = light_curve(truth, brdf, n=540, step_s=20.0, engine="shadowed")
    r = invert(data, brdf, truth=truth.mesh, concavity=True, concavity_kw=QUICK,
               n_candidates=600, resample_budget=600, observability_rank=False)
    c = r.concavity
    # the known collapse direction and internal angle (90 deg) of the model
    assert np.degrees(np.arccos(c.axis @ [0, 0, 1.0])) < 2.0          # refined axis (e itself: 2.4 deg)
    assert np.degrees(np.arccos(c.egi_axis @ [0, 0, 1.0])) < 10.0
    assert 75.0 <= c.best_psi_deg <= 105.0, c.summary()
    convex_iou = metrics.iou(r.convex_mesh, truth.mesh)
    assert r.iou > convex_iou + 0.15, (r.iou, convex_iou, c.summary())      # 0.65 -> 0.86
    assert c.best_residual < c.residual[0]


@needs_gl
def test_convex_truth_keeps_psi_180():
    truth = load_model("cube").with_materials([THESIS])
    brdf = THESIS_BRDF()
    data = light_curve(truth, brdf, n=300, step_s=36.0)
    r = invert(data, brdf, truth=truth.mesh, concavity=True, concavity_kw=QUICK,
               n_candidates=600, resample_budget=600, observability_rank=False)
    assert r.concavity.closure_rel < 0.01
    assert r.concavity.best_psi_deg == 180.0
    assert r.mesh is r.convex_mesh


@needs_gl
def test_closure_error_grows_as_the_valley_deepens_lambertian_random_geometry():
    """Fig 2.42: Lambertian BRDF, random Sun/observer: sqrt(|e_EGI|/|E|) rises as psi falls."""
    rng = np.random.default_rng(7)
    L = rng.normal(size=(400, 3))
    L /= np.linalg.norm(L, axis=1)[:, None]
    O = rng.normal(size=(400, 3))
    O /= np.linalg.norm(O, axis=1)[:, None]
    lam = get_brdf("lambertian", C_d=0.5)
    N = fibonacci_sphere(400)
    out = []
    for psi in (170.0, 140.0, 110.0, 80.0, 50.0):
        shape = Shape(_collapsed_cube(psi), [Material("l", lam)])
        ihat = normalized_irradiance(shape, L, O, engine="shadowed", resolution=64).Ihat
        d = prepare(L, O, ihat=ihat)
        e = fit_egi(design_matrix(N, d, lam), d.ihat, N)
        axis, rel = C.closure_axis(e)
        out.append(np.sqrt(rel))
        if psi <= 110:
            assert axis @ [0, 0, 1.0] > np.cos(np.radians(15))      # 400 coarse candidates
    assert np.all(np.diff(out) > 0), out
    assert out[0] < 0.4 * out[-1]


def test_boundary_edge_distance_keeps_the_pit_faces_flat_on_an_irregular_triangulation():
    """A cube whose top is triangulated irregularly (extra hull points on it): p measured to the free
    region's boundary edges gives the 90-degree square pit exactly (the models' collapsed cube); the
    printed nearest-root-vertex distance ripples between rim vertices."""
    from scipy.spatial import Delaunay
    rng = np.random.default_rng(3)
    box = trimesh.creation.box(extents=(2, 2, 2))
    keep = box.faces[~np.all(np.isclose(box.vertices[box.faces][:, :, 2], 1.0), axis=1)]   # drop the top
    corner = np.flatnonzero(np.isclose(box.vertices[:, 2], 1.0))
    inner = rng.uniform(-0.9, 0.9, (7, 2))
    xy = np.vstack([box.vertices[corner, :2], inner])
    idx = np.concatenate([corner, len(box.vertices) + np.arange(len(inner))])
    top = idx[Delaunay(xy).simplices]
    v = np.vstack([box.vertices, np.column_stack([inner, np.ones(len(inner))])])
    box = trimesh.Trimesh(v, np.vstack([keep, top]), process=True)
    box.fix_normals()
    sub = C.subdivide(box, 3)
    axis = np.array([0, 0, 1.0])
    ff, fv, ra = C.classify(sub, axis, 0.5)
    truth = _collapsed_cube(90.0)
    m_edge = C.displace(sub, axis, np.radians(90), fv, ra, mode="rim", free_face=ff)
    m_vert = C.displace(sub, axis, np.radians(90), fv, ra, mode="rim")
    tilt = np.degrees(np.arccos(np.clip(m_edge.face_normals[ff] @ axis, -1, 1)))
    tv = np.degrees(np.arccos(np.clip(m_vert.face_normals[ff] @ axis, -1, 1)))
    # edge distance: all but the faces straddling the pit's diagonal creases at 45 deg exactly
    assert np.allclose(np.percentile(tilt, [25, 50, 75, 95]), 45.0, atol=0.1)
    assert np.percentile(tv, 75) - np.percentile(tv, 25) > 2.0         # the vertex distance ripples
    i_edge, i_vert = metrics.iou(m_edge, truth, align=False), metrics.iou(m_vert, truth, align=False)
    assert i_edge > 0.995 and i_edge > i_vert, (i_edge, i_vert)


def test_axis_refinement_snaps_a_tilted_closure_axis_to_the_free_region():
    """A convex guess like the collapsed cube's (a cube with a hipped roof) and a closure error tilted
    4 deg off the true collapse axis z: the free faces' mean normal is z (the roof is symmetric), and
    'closure' keeps the tilt. The renderer is a stub: only the axis is checked here."""
    from types import SimpleNamespace

    from lcsim_core.inversion.egi import EGI
    pts = [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 0.8)]
    pts += [[x, y, 1.45] for x in (-0.3, 0.3) for y in (-0.3, 0.3)]
    guess = trimesh.convex.convex_hull(np.array(pts, float))
    tilt = np.radians(4.0)
    e = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
    open_egi = EGI([-e], [1.0])                          # closure error = e
    data = SimpleNamespace(ihat=np.ones(8))
    kw = dict(psi_deg=[180, 90], refine=0, linear=1, render=lambda m: np.ones(8))
    ref = C.add_concavity(guess, open_egi, data, None, **kw)
    raw = C.add_concavity(guess, open_egi, data, None, axis_refine="closure", **kw)
    assert np.degrees(np.arccos(ref.axis @ [0, 0, 1.0])) < 0.1
    assert np.isclose(np.degrees(np.arccos(raw.axis @ [0, 0, 1.0])), 4.0)
    assert np.allclose(ref.egi_axis, e)


def _centroid_render(mesh):
    """A stub 'light curve' that sees where the volume is: centroid (offset to stay positive) and volume."""
    return np.concatenate([mesh.center_mass + 10.0, [mesh.volume]])


def test_axis_stage_picks_the_face_over_the_pit_when_the_closure_error_is_noise():
    """A flat box guess (largest faces +-z) whose truth has a pit under +z, with a closure error pointing
    along +x: when |e| is within the closure noise (initial vs open EGI) the stage scores the default
    axis and the largest faces by the (stub) residual and the +z face wins at the truth's depth; when
    |e| stands out of the noise the closure axis is used untried. The stub 'render' (centroid, volume)
    tells a pit under +z from one under -z or +x, so only the selection logic is tested here."""
    from types import SimpleNamespace

    from lcsim_core.inversion.egi import EGI
    guess = trimesh.creation.box(extents=(2.0, 2.0, 1.0))
    sub = C.subdivide(guess, 1)
    z = np.array([0.0, 0.0, 1.0])
    ff, fv, ra = C.classify(sub, z, 0.5)
    truth = C.displace(sub, z, 2 * np.arctan(2.0), fv, ra, "rim", ff)        # depth / p = 1/2: psi 126.87
    data = SimpleNamespace(ihat=_centroid_render(truth))
    e = np.array([1.0, 0.0, 0.0])
    open_egi = EGI([-e], [0.01])                                           # |e| / sum a = 1
    noisy_initial = EGI([e], [0.01])                                        # |e_initial - e_open| = 2 |e|
    kw = dict(psi_deg=[180, 150, np.degrees(2 * np.arctan(2.0)), 90], refine=0, linear=1,
              render=_centroid_render, axis_linear=1)
    r = C.add_concavity(guess, open_egi, data, None, initial_egi=noisy_initial, **kw)
    assert np.isclose(r.closure_noise, 2.0) and np.isclose(r.closure_rel, 1.0)
    srcs = [c.source for c in r.axis_candidates]
    assert len(srcs) == 5 and srcs[0].startswith("closure e")               # default + 4 area clusters
    assert np.degrees(np.arccos(r.axis @ z)) < 1e-6, r.summary()
    assert r.axis_source.startswith("area cluster") and r.axis_source in r.axis_reason
    win = [c for c in r.axis_candidates if c.source == r.axis_source][0]
    assert np.isclose(win.best[0], np.degrees(2 * np.arctan(2.0))) and win.best[1] < 1e-9
    others = [c.best[1] for c in r.axis_candidates if c is not win]
    assert min(others) > 1e-4                                               # -z and +x pits are told apart
    assert np.isclose(r.best_psi_deg, np.degrees(2 * np.arctan(2.0))) and r.best_residual < 1e-9
    rep = r.report()
    assert len(rep["axis_candidates"]) == 5 and all(len(c["residual_rms_rel"]) == 6 for c in rep["axis_candidates"])
    assert rep["axis_source"] == r.axis_source and "lowest of 5 candidates" in rep["axis_reason"]
    # the closure error well above its noise: no stage, the closure axis as before
    quiet = C.add_concavity(guess, open_egi, data, None, initial_egi=open_egi, **kw)
    assert quiet.axis_candidates == [] and np.allclose(quiet.axis, e) and "closure axis" in quiet.axis_reason
    never = C.add_concavity(guess, open_egi, data, None, initial_egi=noisy_initial, axis_select="closure", **kw)
    assert never.axis_candidates == [] and np.allclose(never.axis, e)


@needs_gl
def test_collapsed_icosahedron_axis_comes_from_the_axis_stage():
    """The collapsed icosahedron (a 3 deg pit): its closure error is at the EGI's own closure noise and
    points far from the collapse direction; the axis stage finds the pentagon the hull puts over the
    pit, and the shallow valley beats the convex guess (IoU up)."""
    truth = load_model("collapsed_icosahedron").with_materials([THESIS])
    true_axis = np.array([0.0, 0.526, 0.851]) / np.linalg.norm([0.0, 0.526, 0.851])
    brdf = THESIS_BRDF()
    data = light_curve(truth, brdf, n=540, step_s=20.0, engine="shadowed")
    r = invert(data, brdf, truth=truth.mesh, concavity=True, observability_rank=False, n_candidates=1000,
               resample_budget=1000, concavity_kw=dict(psi_deg=[180, 176, 172, 168], refine=0, linear=2))
    c = r.concavity
    assert c.closure_rel < 3 * c.closure_noise                          # the stage ran, and why
    assert np.degrees(np.arccos(c.egi_axis @ true_axis)) > 30.0         # the closure axis alone is wrong
    assert np.degrees(np.arccos(c.axis @ true_axis)) < 10.0, c.summary()
    assert c.axis_source.startswith("area cluster") and len(c.axis_candidates) >= 3
    assert 168.0 <= c.best_psi_deg < 180.0, c.summary()
    assert r.iou > metrics.iou(r.convex_mesh, truth.mesh) + 0.005, c.summary()
