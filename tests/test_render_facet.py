"""The facet method of the shadowed engine (exact float64 facet terms times per-face
visible-and-lit fractions), its error estimate, fidelity from the noise, and bad engine
arguments. The reference is the adaptive Embree ray cast of tests/render_cases.py on
shapes the engine was not developed on (a reduced version of tests/bench/bench_render.py)."""
import numpy as np
import pytest
import trimesh

from lcsim_core import brdf, models, render
from lcsim_core.errors import InputError
from lcsim_core.shape import Shape

import render_cases as rc

pytestmark = pytest.mark.gl
_REASON = render.gl_unavailable_reason()
if _REASON is not None:
    pytest.skip(f"no EGL/OpenGL context: {_REASON}", allow_module_level=True)
if render._context().version_code < 430:
    pytest.skip("the facet method needs OpenGL 4.3", allow_module_level=True)


def _dirs(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def test_fully_lit_and_visible_faces_are_exact(rng):
    """Two cubes side by side along x, Sun and observer in the y-z plane: no face shadows or
    hides another, so the facet method must return the float64 facet sum to rounding (the
    pixel method errs ~0.1 % here: silhouettes sampled at pixel centres)."""
    m = trimesh.util.concatenate([trimesh.creation.box((1, 1, 1), trimesh.transformations.translation_matrix(
        (x, 0, 0))) for x in (-1.0, 1.0)])
    s = Shape(m, [brdf.Material("p", "phong_modified", {"C_d": 0.5, "C_s": 0.3, "n": 8.0})])
    assert not s.is_convex
    ang = rng.uniform(0, 2 * np.pi, (2, 200))
    L = np.column_stack([np.zeros(200), np.cos(ang[0]), np.sin(ang[0])])
    O = np.column_stack([np.zeros(200), np.cos(ang[1]), np.sin(ang[1])])
    exact = render.convex_irradiance(s, L, O)
    res = render.normalized_irradiance(s, L, O, method="facet")
    assert res.method == "facet" and res.shadow_pass
    np.testing.assert_allclose(res.Ihat, exact, rtol=1e-9, atol=1e-12 * exact.max())
    assert res.error_estimate.max() <= 0.01 * exact.max()        # edge-on faces: a small, honest doubt
    pix = render.normalized_irradiance(s, L, O, method="pixel").Ihat
    assert np.abs(pix - exact).max() > 1e-4 * exact.max()       # the case can tell the methods apart


def test_convex_mesh_with_forced_shadow_pass(rng):
    """Convex gem, full path (Sun pass and shadow test): no acne (<= 1e-4 of the peak)."""
    s = models.load_model("gem")
    L, O = _dirs(rng, 300), _dirs(rng, 300)
    exact = render.convex_irradiance(s, L, O)
    got = render.ShadowRenderer(s, 128, shadows=True, method="facet").render(L, O)
    assert np.abs(got - exact).max() <= 1e-4 * exact.max()


SHAPES = ["wall_on_plate", "open_box", "cup", "cross", "hollow_sphere"]


@pytest.fixture(scope="module")
def concave_runs():
    rng = np.random.default_rng(11)
    cases = rc.build_cases(SHAPES)
    out = {}
    for name in SHAPES:
        L, O = rc.random_geometries(rng, 24)
        ref, unc = rc.ray_reference(cases[name], L, O)
        res = render.normalized_irradiance(cases[name], L, O, method="facet")
        pix = render.normalized_irradiance(cases[name], L, O, method="pixel")
        conv = render.convex_irradiance(cases[name], L, O)
        out[name] = (ref, unc, res, pix.Ihat, conv)
    return out


@pytest.mark.parametrize("name", SHAPES)
def test_concave_set_against_ray_cast(concave_runs, name):
    """Held-out concave shapes, 24 random geometries each (a quarter at phase 120-175 deg, a
    quarter with the Sun within 5 deg of a box face plane): the facet method at the default
    resolution against the ray cast, metric |dI| / max(I_ref, 0.1 median I_ref). Bounds are
    about twice what tests/bench/bench_render.py measures on 300 geometries per shape."""
    ref, unc, res, pix, conv = concave_runs[name]
    err = rc.error_metric(res.Ihat, ref)
    assert rc.error_metric(conv, ref).mean() > 10 * err.mean()   # shadows matter here
    assert err.mean() < 0.012, err.mean()
    assert err.max() < 0.08, err.max()
    assert unc.max() < 0.01 * ref.max()                           # the reference's own uncertainty


def test_error_estimate_covers_most_cases(concave_runs):
    """Over the held-out shapes the per-step estimate bounds the actual error in >= 75 % of
    the cases (the bench measures ~90 %; the issue's 95 % is not reached) and it is not
    vacuous (median estimate under 100x the error)."""
    cov, ratio = [], []
    for ref, unc, res, pix, conv in concave_runs.values():
        floor = np.maximum(ref, 0.1 * np.median(ref))
        e = np.abs(res.Ihat - ref) / floor
        est = (res.error_estimate + unc) / floor
        cov += list(est >= e)
        ratio += list(est[e > 1e-4] / e[e > 1e-4])
    assert np.mean(cov) >= 0.75, np.mean(cov)
    assert np.median(ratio) < 100.0


def _track(n, rng):
    """A smooth geometry track: Sun and observer turning slowly in the body frame."""
    t = np.linspace(0.0, 1.0, n)
    a, b = 0.4 + 1.2 * t, 1.0 + 0.8 * t
    L = np.column_stack([np.cos(a), np.sin(a) * 0.8, np.full(n, 0.6)])
    O = np.column_stack([np.cos(b) * 0.9, np.sin(b), 0.3 * np.cos(3 * t)])
    return L / np.linalg.norm(L, axis=1)[:, None], O / np.linalg.norm(O, axis=1)[:, None]


def test_fidelity_skips_against_the_full_path(rng):
    """Collapsed house on a smooth track, sigma = 5 % of Î: the fidelity run interpolates most
    exposures and renders the rest at the cheapest resolution; every exposure stays within
    its budget (10 % of sigma) of the full path (every exposure rendered at the top resolution),
    up to that full path's own estimated error."""
    obj = models.load_model("collapsed_house")
    L, O = _track(300, rng)
    full = render.ShadowRenderer(obj, 512, method="facet")
    ref = full.render(L, O)
    sigma = 0.05 * ref + 1e-6 * ref.max()
    res = render.fidelity_irradiance(obj, L, O, sigma)
    d = res.decisions
    assert d["skipped"] > 150 and d["rendered"].sum() + d["skipped"] == len(L)
    assert "interpolated" in d["reason"]
    within = np.abs(res.Ihat - ref) <= d["budget"] + full.last_error + 1e-12
    assert within.mean() >= 0.98 and np.all(np.abs(res.Ihat - ref) <= 1.5 * (d["budget"] + full.last_error))
    # nothing skipped: the same run renders every exposure
    res2 = render.fidelity_irradiance(obj, L, O, sigma, interpolate=False)
    assert res2.decisions["skipped"] == 0 and res2.decisions["rendered"].all()
    ok = ~res2.decisions["over_budget"]
    assert np.all(np.abs(res2.Ihat - ref)[ok] <= 1.5 * (d["budget"][ok] + full.last_error[ok]))


def test_fidelity_resolution_follows_the_budget(rng):
    """A looser budget never needs a finer resolution; a convex object renders nothing."""
    obj = models.load_model("collapsed_cube")
    L, O = _dirs(rng, 40), _dirs(rng, 40)
    ref = render.ShadowRenderer(obj, 512, method="facet").render(L, O)
    loose = render.fidelity_irradiance(obj, L, O, 0.5 * ref + 1e-3, interpolate=False)
    tight = render.fidelity_irradiance(obj, L, O, 0.002 * ref + 1e-9, interpolate=False)
    assert np.all(loose.decisions["resolution"] <= tight.decisions["resolution"])
    assert loose.decisions["renders"][64] == 40
    assert sum(v for r, v in tight.decisions["renders"].items() if r > 64) > 0
    conv = render.fidelity_irradiance(models.load_model("gem"), L, O, np.ones(40))
    assert conv.engine == "convex" and not conv.decisions["rendered"].any()
    np.testing.assert_allclose(conv.Ihat, render.convex_irradiance(models.load_model("gem"), L, O))


@pytest.mark.parametrize("bad", [128.7, "abc", True, 100, 8192, float("nan")])
def test_bad_resolution(bad):
    cube = models.load_model("collapsed_cube")
    with pytest.raises(InputError, match="resolution"):
        render.normalized_irradiance(cube, [[1.0, 0, 0]], [[0, 1.0, 0]], resolution=bad)


@pytest.mark.parametrize("bad", [3, 2.5, "4", 16])
def test_bad_samples(bad):
    with pytest.raises(InputError, match="samples"):
        render.normalized_irradiance(models.load_model("cube"), [[1.0, 0, 0]], [[0, 1.0, 0]], samples=bad)


def test_samples_with_the_facet_method_is_an_error():
    with pytest.raises(InputError, match="samples"):
        render.normalized_irradiance(models.load_model("collapsed_cube"), [[1.0, 0, 0]], [[0, 1.0, 0]],
                                     method="facet", samples=4)


def test_explicit_engine_skips_the_convexity_test():
    s = Shape(trimesh.creation.icosphere(2), name="ico")
    render.normalized_irradiance(s, [[1.0, 0, 0]], [[0, 1.0, 0]], engine="convex")
    assert "is_convex" not in s.__dict__
    render.normalized_irradiance(s, [[1.0, 0, 0]], [[0, 1.0, 0]], engine="shadowed", shadows=False)
    assert "is_convex" not in s.__dict__


@pytest.mark.parametrize("L", [[[0.0, 0.0, 0.0]], [[np.nan, 0.0, 1.0]], [[2.0, 0.0, 0.0]]])
def test_reflected_sum_rejects_non_unit_vectors(L):
    N = np.array([[0.0, 0.0, 1.0]])
    with pytest.raises(InputError, match="unit"):
        brdf.reflected_sum(N, L, [[0.0, 0.0, 1.0]], brdf.Material("l", "lambertian", {"C_d": 1.0}), [1.0])
    with pytest.raises(InputError, match="unit"):
        brdf.reflected_sum(np.array(L), [[0.0, 0.0, 1.0]], [[0.0, 0.0, 1.0]],
                           brdf.Material("l", "lambertian", {"C_d": 1.0}), [1.0])
