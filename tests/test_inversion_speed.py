"""The inversion's fast paths against the plain ones they replace (independent references: scipy's
NNLS, the primal-hull polytope, a brute-force SDF, the uncached pipeline). Timings are in
tests/bench/bench_inversion.py, never here."""
from __future__ import annotations

import threading

import numpy as np
import pytest
import trimesh
from scipy.optimize import nnls

from lcsim_core.inversion import concavity as C
from lcsim_core.inversion.egi import design_matrix, fibonacci_sphere, fit_egi, nnls_gram
from lcsim_core.inversion.noisy import sdf_on_grid
from lcsim_core.inversion.pipeline import THESIS_BRDF, invert
from lcsim_core.inversion.reconstruct import polytope, polytope_measures
from lcsim_core.inversion.render_score import merge_coplanar
from lcsim_core.models import load_model

from lcsim_core.brdf import reflectance_matrix

from tests.inversion_helpers import light_curve, tumble_geometry

FAST = dict(n_candidates=400, resample_budget=500)


@pytest.mark.parametrize("n,m", [(300, 120), (200, 500)])        # tall and wide
def test_nnls_gram_matches_scipy(rng, n, m):
    A = np.abs(rng.normal(size=(n, m))) * (rng.random((n, m)) < 0.3)
    x_true = np.where(rng.random(m) < 0.1, rng.random(m), 0.0)
    b = A @ x_true + 0.01 * rng.normal(size=n)
    ref, rnorm = nnls(A, b, maxiter=50 * m)
    x, it = nnls_gram(A.T @ A, A.T @ b)
    assert it > 0 and np.all(x >= 0)
    assert np.linalg.norm(A @ x - b) <= rnorm * (1 + 1e-9)
    assert np.allclose(x, ref, atol=1e-8 * ref.max())
    # a warm start from a perturbed solution (wrong support included) ends at the same optimum
    warm, _ = nnls_gram(A.T @ A, A.T @ b, x0=ref + 0.5 * (rng.random(m) < 0.2))
    assert np.allclose(warm, ref, atol=1e-8 * ref.max())


def test_fit_egi_gram_matches_scipy_with_closure_rows():
    brdf = THESIS_BRDF()
    data = light_curve(load_model("gem").with_materials([_thesis()]), brdf, n=400)
    N = fibonacci_sphere(300)
    G = design_matrix(N, data, brdf)
    for cw in (None, 100.0):
        a = fit_egi(G, data.ihat, N, closure_weight=cw, solver="scipy")
        b = fit_egi(G, data.ihat, N, closure_weight=cw, solver="gram")
        assert b.meta["solver"] == "gram"
        assert b.meta["rnorm"] <= a.meta["rnorm"] * (1 + 1e-9)
        assert np.allclose(b.areas, a.areas, atol=1e-7 * a.areas.max())


def _thesis():
    from lcsim_core.brdf import Material
    return Material("thesis", "phong", {"C_d": 0.5, "C_s": 0.5, "n": 10.0})


@pytest.mark.parametrize("name", ["cube", "gem"])
def test_cached_pipeline_matches_the_uncached_scipy_path(name):
    """Shared G/GᵀG, reused columns, warm starts and the normal-equations NNLS give the shape the
    old path gives (every fit from scratch with scipy's NNLS), for the default 'auto' closure."""
    s = load_model(name)
    brdf = THESIS_BRDF()
    data = light_curve(s.with_materials([_thesis()]), brdf, n=500)
    fast = invert(data, brdf, **FAST)
    plain = invert(data, brdf, reuse=False, nnls_solver="scipy", **FAST)
    assert fast.observability["closure"] == plain.observability["closure"]
    assert fast.observability["merge_angle_rad"] == plain.observability["merge_angle_rad"]
    for k in ("rank_GtG", "n_never_lit_and_seen", "merged_faces", "merged_rank", "resample_candidates"):
        assert fast.observability[k] == plain.observability[k], k
    assert len(fast.egi_merged) == len(plain.egi_merged)
    assert np.allclose(fast.egi_merged.vectors, plain.egi_merged.vectors, atol=1e-6 * plain.egi_merged.areas.max())
    assert np.isclose(fast.residual_rms, plain.residual_rms, rtol=1e-5, atol=1e-7)
    assert np.isclose(fast.mesh.volume, plain.mesh.volume, rtol=1e-6)


def test_polytope_measures_match_the_primal_hull(rng):
    import itertools
    cases = [(np.array(list(itertools.product([-1, 1], repeat=3)), float) / np.sqrt(3), np.ones(8) / np.sqrt(3))]
    for _ in range(40):                      # random polytopes, some with the origin outside
        m = int(rng.integers(6, 60))
        n = fibonacci_sphere(m) + 0.1 * rng.normal(size=(m, 3))
        n /= np.linalg.norm(n, axis=1)[:, None]
        cases.append((n, 1 + 0.5 * rng.random(m) - n @ (0.3 * rng.normal(size=3))))
    checked = 0
    for n, h in cases:                       # the octahedron first: four planes at every vertex
        try:
            p = polytope(n, h)
        except Exception:                    # an empty or unbounded draw
            continue
        q = polytope_measures(n, h)
        assert np.isclose(q.volume, p.volume, rtol=1e-12)
        assert np.allclose(q.plane_areas, p.plane_areas, atol=1e-12 * p.plane_areas.max())
        assert np.allclose(q.volume_hessian(n), p.volume_hessian(n), atol=1e-10 * np.abs(p.volume_hessian(n)).max())
        checked += 1
    assert checked > 30


def test_convex_sdf_matches_the_brute_force_distance(rng):
    mesh = trimesh.convex.convex_hull(rng.normal(size=(40, 3)))
    axes = [np.linspace(-3, 3, 21), np.linspace(-2.5, 2.5, 17), np.linspace(-3, 3, 19)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    h = np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles_center)
    brute = (X @ mesh.face_normals.T - h).max(axis=1).reshape(21, 17, 19)
    assert np.allclose(sdf_on_grid(mesh, axes), brute, atol=1e-12)


def test_merge_coplanar_keeps_the_surface():
    """A subdivided convex guess with a displaced (concave) cap: coplanar faces become fans, the
    surface does not change (closed, same volume, area and facet sums), with fewer triangles."""
    base = trimesh.convex.convex_hull(load_model("icosahedron").mesh.vertices)
    sub = C.subdivide(base, 3)                       # as the search: 64 triangles per face
    axis = np.array([0.0, 0.0, 1.0])
    _, fv, ra = C.classify(sub, axis, 0.5)
    for mesh in (sub, C.displace(sub, axis, np.radians(100.0), fv, ra, mode="rim")):
        out = merge_coplanar(mesh)
        assert len(out.faces) < len(mesh.faces)
        assert out.is_watertight and out.is_winding_consistent
        assert np.isclose(out.volume, mesh.volume, rtol=1e-12)
        assert np.isclose(out.area, mesh.area, rtol=1e-12)
        # the area per normal is kept: the facet sum (the unshadowed light curve) is the same
        L, O = tumble_geometry(n=50)
        g = [reflectance_matrix(m.face_normals, L, O, THESIS_BRDF()) @ m.area_faces for m in (out, mesh)]
        assert np.allclose(g[0], g[1], rtol=1e-10, atol=1e-14)
    assert len(merge_coplanar(sub).faces) == len(sub.faces) * 24 // 64    # 64 triangles -> a fan of 24


def test_merged_render_matches_the_full_mesh():
    """The shadowed engine sees the same surface: Î of the merged candidate equals the full one's
    to the cheap render's rasterisation noise."""
    pytest.importorskip("moderngl")
    from lcsim_core.render import gl_unavailable_reason
    if gl_unavailable_reason():
        pytest.skip(gl_unavailable_reason())
    from lcsim_core.inversion.input import prepare
    L, O = tumble_geometry(n=60)
    data = prepare(L, O, ihat=np.ones(60))
    base = trimesh.convex.convex_hull(load_model("icosahedron").mesh.vertices)
    sub = C.subdivide(base, 2)
    axis = np.array([0.0, 0.0, 1.0])
    _, fv, ra = C.classify(sub, axis, 0.5)
    mesh = C.displace(sub, axis, np.radians(100.0), fv, ra, mode="rim")
    full = C._render(mesh, data, THESIS_BRDF(), dict(resolution=64, samples=0, merge=False))
    merged = C._render(mesh, data, THESIS_BRDF(), dict(resolution=64, samples=0))
    assert np.abs(merged - full).max() <= 0.01 * full.max()


def test_nnls_gram_factor_updates_on_correlated_columns(rng):
    """The updated Cholesky factor (columns added, several deleted at once, singular blocks) ends
    at scipy's optimum on the hard case of the resampling: clusters of nearly parallel columns
    (the cones), exact duplicates, and a warm start with a wrong support."""
    n, k, per = 240, 12, 15
    base = np.abs(rng.normal(size=(n, k)))
    A = np.repeat(base, per, axis=1) * (1 + 0.02 * rng.normal(size=(n, k * per)))
    A[:, 1] = A[:, 0]                                     # an exact duplicate: a singular block
    A[:, 7] = A[:, 0] + 1e-13 * rng.random(n)             # a numerically singular one
    x_true = np.zeros(k * per)
    x_true[rng.choice(k * per, 20, replace=False)] = rng.random(20)
    b = A @ x_true + 0.001 * rng.normal(size=n)
    ref, rnorm = nnls(A, b, maxiter=50 * A.shape[1])
    for x0 in (None, np.where(rng.random(k * per) < 0.5, 1.0, 0.0)):
        x, it = nnls_gram(A.T @ A, A.T @ b, x0=x0)
        assert np.all(x >= 0)
        assert np.linalg.norm(A @ x - b) <= rnorm * (1 + 1e-7)
        w = A.T @ (b - A @ x)                             # KKT: no direction of descent left
        assert w.max() <= 1e-8 * np.abs(A.T @ b).max()


def test_fast_condition_estimate_is_scipys_bit_for_bit(rng):
    """The trust-exact subproblem's smallest-singular-value estimate (reconstruct's copy) gives
    scipy's own values exactly, on well and badly conditioned Cholesky factors."""
    from scipy.optimize import _trustregion_exact as tre

    from lcsim_core.inversion.reconstruct import _estimate_smallest_singular_value, _fast_trust_exact
    original = tre.estimate_smallest_singular_value
    for n in (1, 2, 7, 40, 90):
        for k in range(6):
            B = rng.normal(size=(n, n))
            M = B @ B.T + 10.0 ** -(2 * k) * np.eye(n)
            if k % 2 and n > 1:
                M[:, 0] *= 1e-5
                M[0, :] *= 1e-5
            U = np.linalg.cholesky(M + 1e-14 * np.eye(n)).T
            s_ref, z_ref = original(U)
            s, z = _estimate_smallest_singular_value(U)
            assert s == s_ref and np.array_equal(z, z_ref)
    with _fast_trust_exact():
        assert tre.estimate_smallest_singular_value is _estimate_smallest_singular_value
        with _fast_trust_exact():
            pass
        assert tre.estimate_smallest_singular_value is _estimate_smallest_singular_value
    assert tre.estimate_smallest_singular_value is original            # restored
    with pytest.raises(ValueError):
        _estimate_smallest_singular_value(np.array([[1.0, np.nan], [0.0, 1.0]]))


def test_support_optimisations_on_two_threads_leave_the_warning_filters_as_they_were():
    """Two support optimisations at once (e.g. inversions on worker threads) silence the optimiser's
    warnings through one shared catch_warnings: the process's filters are the same afterwards (two
    interleaved catch_warnings leave an 'ignore' filter behind) and the supports are the ones of a
    lone run."""
    import warnings

    from lcsim_core.inversion.egi import EGI
    from lcsim_core.inversion.reconstruct import optimize_supports
    box = trimesh.creation.box([1.0, 2.0, 3.0])
    egis = [EGI.from_mesh(m) for m in (box, load_model("gem").mesh, load_model("icosahedron").mesh)]
    alone = [optimize_supports(e).h for e in egis]
    before = list(warnings.filters)
    for _ in range(5):
        out = [None] * len(egis)

        def run(k):
            out[k] = optimize_supports(egis[k]).h

        threads = [threading.Thread(target=run, args=(k,)) for k in range(len(egis))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert warnings.filters == before
        assert all(np.array_equal(a, b) for a, b in zip(out, alone))
