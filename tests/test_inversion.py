"""Convex shape inversion (thesis 2.7.1): each step against an independent truth."""
from __future__ import annotations

import threading

import numpy as np
import pytest
import trimesh
from scipy.spatial import HalfspaceIntersection

from lcsim_core.errors import InputError
from lcsim_core.inversion import egi as egi_mod
from lcsim_core.inversion.egi import EGI, fibonacci_sphere, observability
from lcsim_core.inversion.input import prepare
from lcsim_core.inversion import metrics
from lcsim_core.inversion.pipeline import THESIS_BRDF, LowObservabilityError, invert
from lcsim_core.inversion.reconstruct import (ReconstructionError, dual_vertices, polytope, reconstruct)
from lcsim_core.inversion.resample import close_mean, cone_samples, merge, rotation_z_to
from lcsim_core.models import load_model
from lcsim_core.units import irradiance_from_normalized

from tests.inversion_helpers import light_curve, tumble_geometry

FAST = dict(n_candidates=600, resample_budget=800, observability_rank=False)


def _random_units(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


# ----------------------------------------------------------------------------- candidates, cones
def test_fibonacci_is_uniform():
    n = fibonacci_sphere(2000)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.linalg.norm(n.mean(axis=0)) < 1e-3
    # equal-area: the fraction in any z band equals its area fraction (Archimedes)
    assert abs(np.mean(n[:, 2] > 0.5) - 0.25) < 1e-3
    from scipy.spatial import cKDTree
    d = cKDTree(n).query(n, k=2)[0][:, 1]
    assert d.max() / d.min() < 1.6


def test_rotation_takes_z_to_axis_errata_2_117(rng):
    axes = np.vstack([_random_units(rng, 50), [[0, 0, 1.0], [0, 0, -1.0]]])
    R = rotation_z_to(axes)
    assert np.allclose(R @ [0, 0, 1.0], axes, atol=1e-12)
    assert np.allclose(np.einsum("kij,kil->kjl", R, R), np.eye(3), atol=1e-12)
    # the printed axis n x z turns z the other way
    n = axes[0]
    wrong = rotation_z_to(np.array([[-n[0], -n[1], n[2]]]))[0]     # rotation about n x z = -(z x n)
    assert not np.allclose(wrong @ [0, 0, 1.0], n, atol=1e-3)


def test_cone_samples_fill_the_cap(rng):
    axis = _random_units(rng, 1)[0]
    phi = np.pi / 20
    c = cone_samples(axis, phi, 400)
    ang = np.arccos(np.clip(c @ axis, -1, 1))
    assert ang.max() <= phi + 1e-12
    # uniform on the cap: the share inside half the cap's area is one half
    z_half = 1 - (1 - np.cos(phi)) / 2
    assert abs(np.mean(c @ axis > z_half) - 0.5) < 0.01
    assert np.degrees(np.arccos(np.clip(c.mean(axis=0) @ axis / np.linalg.norm(c.mean(axis=0)), -1, 1))) < 0.1


# ----------------------------------------------------------------------------- dual transform
def test_dual_transform_cube_rows():
    n = np.vstack([np.eye(3), -np.eye(3)])
    h = np.array([1.0, 2.0, 0.5, 1.0, 2.0, 0.5])
    v, facets = dual_vertices(n, h)
    d = n / h[:, None]
    # each vertex solves [d_i; d_j; d_k] v = 1 (dual points as rows)
    for vi, f in zip(v, facets):
        assert np.allclose(d[f] @ vi, 1.0)
        assert np.allclose(np.linalg.solve(d[f], np.ones(3)), vi)
    corners = {tuple(np.round(x, 9)) for x in v}
    assert corners == {(sx, sy, sz) for sx in (1.0, -1.0) for sy in (2.0, -2.0) for sz in (0.5, -0.5)}
    p = polytope(n, h)
    assert np.isclose(p.volume, 2 * 4 * 1)
    assert np.allclose(p.plane_areas, [4, 2, 8, 4, 2, 8])     # box 2 x 4 x 1


def test_dual_transform_matches_halfspace_intersection(rng):
    for _ in range(5):
        n = _random_units(rng, 30)
        h = rng.uniform(0.5, 1.5, 30)
        p = polytope(n, h)
        hs = HalfspaceIntersection(np.column_stack([n, -h]), np.zeros(3))
        ref = trimesh.convex.convex_hull(hs.intersections)
        assert np.isclose(p.volume, ref.volume, rtol=1e-9)
        assert np.isclose(p.plane_areas.sum(), ref.area, rtol=1e-9)
        # Minkowski: a closed polytope's EGI sums to zero
        assert np.allclose((n * p.plane_areas[:, None]).sum(axis=0), 0.0, atol=1e-9)


def test_icosahedron_vertices_from_dual():
    m = trimesh.creation.icosahedron()
    e = merge(EGI.from_mesh(m), 1e-3)
    h = np.einsum("ij,ij->i", m.face_normals, m.triangles_center)
    v, _ = dual_vertices(m.face_normals, h)
    from scipy.spatial import cKDTree
    assert cKDTree(m.vertices).query(v)[0].max() < 1e-9
    assert len(e) == 20


def test_volume_hessian_is_the_area_jacobian(rng):
    n = _random_units(rng, 25)
    h = rng.uniform(0.8, 1.2, 25)
    p = polytope(n, h)
    H = p.volume_hessian(n)
    eps = 1e-6
    num = np.column_stack([(polytope(n, h + eps * np.eye(25)[j]).plane_areas
                            - polytope(n, h - eps * np.eye(25)[j]).plane_areas) / (2 * eps) for j in range(25)])
    assert np.abs(H - num).max() < 1e-6 * np.abs(H).max()


def test_unbounded_and_too_few_normals_are_errors():
    with pytest.raises(ReconstructionError):
        dual_vertices(np.eye(3), np.ones(3))
    hemi = np.array([[0, 0, 1.0], [1, 0, 0.1], [-1, 0, 0.1], [0, 1, 0.1], [0, -1, 0.1]])
    hemi /= np.linalg.norm(hemi, axis=1)[:, None]
    with pytest.raises(ReconstructionError):
        dual_vertices(hemi, np.ones(5))


# ----------------------------------------------------------------------------- supports
@pytest.mark.parametrize("name", ["box", "gem", "cylinder"])
def test_support_optimisation_recovers_exact_egi(name):
    if name == "box":
        truth = trimesh.creation.box(extents=(3.0, 1.0, 0.5))
    else:
        truth = load_model(name).mesh
    e = merge(EGI.from_mesh(truth), 1e-4)               # coplanar triangles -> one face
    mesh, sup = reconstruct(e)
    assert sup.converged and sup.iterations <= 30, (sup.iterations, sup.status)
    assert sup.area_misfit < 1e-6
    assert np.isclose(mesh.area, truth.area, rtol=1e-9)
    assert metrics.iou(mesh, truth) > 0.9999


def test_little_objective_as_printed_agrees_on_a_box():
    truth = trimesh.creation.box(extents=(3.0, 1.0, 0.5))
    e = merge(EGI.from_mesh(truth), 1e-4)
    mesh, sup = reconstruct(e, method="trust-constr")
    assert sup.converged and metrics.iou(mesh, truth) > 0.9999


# ----------------------------------------------------------------------------- merge, closure
def test_merge_keeps_the_sum_and_groups(rng):
    base = np.vstack([np.eye(3), -np.eye(3)])
    pts = np.vstack([cone_samples(b, np.radians(5), 10) for b in base])
    e = EGI(pts, rng.uniform(0.1, 1.0, len(pts)))
    m = merge(e, np.pi / 8)
    assert len(m) == 6
    assert np.allclose(m.closure_sum, e.closure_sum)
    assert np.allclose(np.sort(np.abs(m.normals).max(axis=1)), 1.0, atol=1e-2)


def test_mean_closure_errata_2_120(rng):
    truth = load_model("gem").mesh
    e = merge(EGI.from_mesh(truth), 1e-4)
    noisy = EGI(e.normals, e.areas * rng.uniform(0.9, 1.1, len(e)))
    assert np.linalg.norm(noisy.closure_sum) > 1e-3
    c = close_mean(noisy)
    assert np.linalg.norm(c.closure_sum) < 1e-12 * c.total_area
    # the printed 2.120 (subtract the whole sum from each entry) does not close
    wrong = EGI.from_vectors(noisy.vectors - noisy.closure_sum)
    assert np.linalg.norm(wrong.closure_sum) > np.linalg.norm(noisy.closure_sum)
    # the shape error does not grow: closing gives a shape at least as good as the EGI's scatter allows
    mesh, _ = reconstruct(c)
    assert metrics.iou(mesh, truth) > 0.97


# ----------------------------------------------------------------------------- input
def test_input_normalisation_2_109_round_trip(rng):
    L, O = tumble_geometry(200)
    ihat = rng.uniform(0.1, 2.0, 200)
    r = rng.uniform(3.6e7, 4.0e7, 200)
    f_sun = rng.uniform(0.3, 1.0, 200)
    irr = irradiance_from_normalized(ihat * f_sun, r)
    d = prepare(L, O, irradiance=irr, range_m=r, f_sun=f_sun)
    assert np.allclose(d.ihat, ihat, rtol=1e-12)
    au = rng.uniform(0.98, 1.02, 200)                     # per-point Sun distance, with points dropped
    irr_au = irradiance_from_normalized(ihat * f_sun, r, sun_distance_au=au)
    mask = np.arange(200) % 3 > 0
    d = prepare(L, O, irradiance=irr_au, range_m=r, f_sun=f_sun, sun_distance_au=au, observable=mask)
    assert np.allclose(d.ihat, ihat[mask], rtol=1e-12)
    obs = np.ones(200, bool)
    obs[:10] = False
    f2 = f_sun.copy()
    f2[10:15] = 0.0
    irr2 = irr.copy()
    irr2[20] = np.nan
    snr = np.full(200, 10.0)
    snr[30:40] = 2.0
    d = prepare(L, O, irradiance=irr2, range_m=r, f_sun=f2, observable=obs, snr=snr, snr_limit=3.0)
    assert d.dropped == {"not_observable": 10, "unlit": 5, "nan_value": 1, "below_snr_limit": 10}
    assert len(d) == 174
    kept = prepare(L, O, irradiance=irr2, range_m=r, f_sun=f2, observable=obs, snr=snr, snr_limit=3.0,
                   keep_low_snr=True)
    assert len(kept) == 184 and kept.weights is not None
    assert kept.weights[kept.kept == 35][0] < kept.weights[kept.kept == 50][0] * (ihat[50] / ihat[35]) * 0.5


def test_input_errors():
    L, O = tumble_geometry(10)
    with pytest.raises(InputError, match="sun_body"):
        prepare(None, O, ihat=np.ones(10))
    with pytest.raises(InputError, match="range"):
        prepare(L, O, irradiance=np.ones(10))
    with pytest.raises(InputError, match="no usable points"):
        prepare(L, O, ihat=np.full(10, np.nan))
    with pytest.raises(InputError, match="obs_body"):
        prepare(L, O[:5], ihat=np.ones(10))


# ----------------------------------------------------------------------------- pipeline
@pytest.mark.parametrize("name,iou_min", [("cube", 0.98), ("icosahedron", 0.98), ("cylinder", 0.95), ("gem", 0.93)])
def test_convex_pipeline_noiseless(name, iou_min):
    """Reduced candidate counts (600 + 800 resampled; the thesis's 2,000 are in the benchmark).
    With closure rows in the NNLS the re-simulated residual is <= 1 % RMS; with ERRATA 2.120's
    mean correction (the default) the correction bends small faces and it is <= 2 % here
    (<= 1 % at the thesis's 2,000 candidates, tests/bench/bench_inversion.py)."""
    s = load_model(name)
    brdf = THESIS_BRDF()
    data = light_curve(s.with_materials([_thesis_material()]), brdf)
    r = invert(data, brdf, truth=s.mesh, closure="mean", **FAST)
    assert r.iou >= iou_min, r.summary()
    assert r.residual_rms <= 0.02, r.summary()
    rows = invert(data, brdf, truth=s.mesh, closure="nnls", **FAST)
    assert rows.iou >= iou_min, rows.summary()
    assert rows.residual_rms <= 0.01, rows.summary()
    assert r.hausdorff < 0.06
    assert r.supports.converged and r.supports.iterations < 100
    assert np.linalg.norm(r.egi_closed.closure_sum) < 1e-9 * r.egi_closed.total_area
    assert np.isclose(r.mesh.area, r.egi_closed.total_area, rtol=1e-9)      # scaled by the albedo-area
    assert not r.low_observability


def _thesis_material():
    from lcsim_core.brdf import Material
    return Material("thesis", "phong", {"C_d": 0.5, "C_s": 0.5, "n": 10.0})


@pytest.mark.parametrize("name", ["cube", "gem"])
def test_resample_and_merge_beat_one_nnls_with_the_same_candidates(name):
    s = load_model(name)
    brdf = THESIS_BRDF()
    data = light_curve(s.with_materials([_thesis_material()]), brdf)
    r = invert(data, brdf, truth=s.mesh, closure="mean", **FAST)
    total = FAST["n_candidates"] + r.observability["resample_candidates"]
    one = invert(data, brdf, truth=s.mesh, n_candidates=total, resample=False, merge_angle_rad=1e-6,
                 observability_rank=False, closure="mean")
    assert len(r.mesh.faces) < len(one.mesh.faces)
    assert len(r.egi_merged) < len(one.egi_merged)
    assert r.iou >= one.iou - 1e-3, (r.iou, one.iou)


def test_closure_inside_nnls_is_comparable():
    s = load_model("cube")
    brdf = THESIS_BRDF()
    data = light_curve(s.with_materials([_thesis_material()]), brdf)
    mean = invert(data, brdf, truth=s.mesh, closure="mean", **FAST)
    rows = invert(data, brdf, truth=s.mesh, closure="nnls", **FAST)
    assert np.linalg.norm(rows.egi_merged.closure_sum) < 0.02 * rows.egi_merged.total_area
    assert mean.iou > 0.98 and rows.iou > 0.98
    auto = invert(data, brdf, truth=s.mesh, **FAST)               # default: both, the better residual
    assert auto.observability["closure"] == min(("mean", mean), ("nnls", rows), key=lambda x: x[1].residual_rms)[0]
    assert np.isclose(auto.residual_rms, min(mean.residual_rms, rows.residual_rms))


def test_report_progress_and_cancel():
    s = load_model("cube")
    brdf = THESIS_BRDF()
    data = light_curve(s.with_materials([_thesis_material()]), brdf, n=400, step_s=27.0)
    events = []
    r = invert(data, brdf, progress=events.append, n_candidates=400, resample_budget=400)
    assert [e.stage for e in events][-1] == "done" and len(events) >= 4
    rep = r.report()
    for key in ("residual_rms_rel", "observability", "timings_s", "supports", "faces"):
        assert key in rep
    assert 300 < rep["observability"]["rank_GtG"] <= 400
    assert "IoU" not in r.summary()
    stop = threading.Event()
    stop.set()
    from lcsim_core.progress import Cancelled
    with pytest.raises(Cancelled):
        invert(data, brdf, cancel=stop, n_candidates=400)


# ----------------------------------------------------------------------------- degenerate input
def test_all_zero_light_curve_is_a_clear_error():
    L, O = tumble_geometry(100)
    with pytest.raises(LowObservabilityError, match="no signal"):
        invert(prepare(L, O, ihat=np.zeros(100)), n_candidates=200)


def test_one_geometry_repeated_is_low_observability():
    L, O = tumble_geometry(100)
    L[:] = L[0]
    O[:] = O[0]
    data = prepare(L, O, ihat=np.full(100, 1.0))
    with pytest.raises(LowObservabilityError) as exc:
        invert(data, n_candidates=300, closure="mean")
    assert exc.value.observability["rank_GtG"] == 1
    # closure rows can still close an EGI: then a shape comes back, flagged
    r = invert(data, n_candidates=300)
    assert r.low_observability and "low_observability:rank" in r.flags
    assert r.observability["rank_GtG"] == 1


def test_unobservable_faces_are_flagged():
    # spin about z with the Sun and observer 50 deg above the xy plane: the -z half is never lit and seen
    t = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    el = np.radians(50)
    L = np.column_stack([np.cos(el) * np.cos(t), np.cos(el) * np.sin(t), np.full_like(t, np.sin(el))])
    O = np.column_stack([np.cos(el) * np.cos(t + 0.5), np.cos(el) * np.sin(t + 0.5), np.full_like(t, np.sin(el))])
    s = load_model("cube")
    brdf = THESIS_BRDF()
    from lcsim_core.brdf import reflectance_matrix
    ihat = reflectance_matrix(s.normals, L, O, brdf) @ s.areas
    G = egi_mod.design_matrix(fibonacci_sphere(500), prepare(L, O, ihat=ihat), brdf)
    ob = observability(G, fibonacci_sphere(500))
    assert ob.unobservable_fraction > 0.15
    assert np.all(ob.unobservable_normals[:, 2] < 0)
    try:
        r = invert(prepare(L, O, ihat=ihat), brdf, n_candidates=500)
    except LowObservabilityError:
        return
    assert "low_observability:unlit_normals" in r.flags


def test_nan_points_are_dropped_and_counted():
    s = load_model("cube")
    brdf = THESIS_BRDF()
    L, O = tumble_geometry(400, 27.0)
    from lcsim_core.brdf import reflectance_matrix
    ihat = reflectance_matrix(s.normals, L, O, brdf) @ s.areas
    ihat[::7] = np.nan
    r = invert(prepare(L, O, ihat=ihat), brdf, truth=s.mesh, n_candidates=500, resample_budget=500)
    assert r.dropped == {"nan_value": len(ihat[::7])}
    assert r.iou > 0.97


@pytest.mark.parametrize("name", ["cube", "gem"])
def test_merged_egi_gives_the_most_accurate_shape(name):
    """Fig 2.47 on the thesis's Table 2.6 geometry: of the initial, resampled and merged EGIs, the merged
    one's shape is the most accurate. Merging puts a cluster's summed area at its mean normal, which no
    longer fits the light curve; the NNLS re-fit at the merged normals (``refit``) restores the fit.
    Without it the gem's merged shape is worse than the resampled one at the bench's 2,000 candidates
    (0.9903 against 0.9912). It is not a law: tests/bench/RESULTS.md lists held-out shapes and
    geometries where the resampled shape wins."""
    from tests.inversion_helpers import table26_data
    s = load_model(name)
    brdf = THESIS_BRDF()
    data = table26_data(s.with_materials([_thesis_material()]))
    r = invert(data, brdf, truth=s.mesh, closure="mean", **FAST)
    assert r.observability["refit_kept"] and r.egi_merged.meta.get("refit")
    iou = {k: metrics.iou(reconstruct(close_mean(e.nonzero()))[0], s.mesh)
           for k, e in (("initial", r.egi_initial), ("resampled", r.egi_resampled))}
    assert r.iou > max(iou.values()), (r.iou, iou)
    plain = invert(data, brdf, truth=s.mesh, closure="mean", refit=False, **FAST)
    assert r.residual_rms < plain.residual_rms and r.iou > plain.iou
    assert plain.observability["merge_angle_rad"] == r.observability["merge_angle_rad"]   # angle chosen first
    with pytest.raises(InputError, match="refit"):
        invert(data, brdf, refit="yes", **FAST)
