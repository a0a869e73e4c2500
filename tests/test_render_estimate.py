"""The shadowed engine's per-call error estimate (two-resolution, both raster methods) against
the exact clip engine, on a shape held out from the estimate's fitting (the night's box-wing:
tests/bench/bench_estimate.py fits on five other shapes of tests/render_cases.py). A reduced
version of that bench, which measures the rates quoted below on 300 geometries per shape."""
import numpy as np
import pytest

from lcsim_core import clip, models, render

import render_cases as rc

pytestmark = pytest.mark.gl
_REASON = render.gl_unavailable_reason()
if _REASON is not None:
    pytest.skip(f"no EGL/OpenGL context: {_REASON}", allow_module_level=True)


@pytest.fixture(scope="module")
def box_wing_case():
    obj = models.box_wing(grid=1, tracking="sun")
    L, O = rc.random_geometries(np.random.default_rng(20261215), 64)
    ref = clip.clip_render(obj, L, O).Ihat          # exact to round-off (numpy/GEOS path here)
    return obj, L, O, ref


METHODS = ["pixel"]
if render._context().version_code >= 430:
    METHODS.append("facet")


@pytest.mark.parametrize("method", METHODS)
def test_estimate_covers_the_error_on_a_held_out_shape(box_wing_case, method):
    """64 random geometries (grazing and high phase included) at the default resolution: the
    estimate bounds the actual error in >= 90 % of the steps (the bench measures ~97-99 % on
    this shape, ~95 % pooled over the held-out shapes) and is not vacuous: median estimate /
    actual under 20 (bench: ~5-9 here)."""
    obj, L, O, ref = box_wing_case
    res = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method, estimate="two-resolution")
    assert res.error_estimate is not None and res.error_estimate.shape == ref.shape
    floor = np.maximum(ref, 0.1 * np.median(ref))
    e = np.abs(res.Ihat - ref) / floor
    est = res.error_estimate / floor
    assert e.max() > 1e-3                       # the raster method does err here
    assert np.mean(est >= e) >= 0.90, np.mean(est >= e)
    big = e > 1e-5
    assert np.median(est[big] / e[big]) < 20.0, np.median(est[big] / e[big])
    assert "estimate" in res.timings


@pytest.mark.parametrize("method", METHODS)
def test_estimate_follows_the_resolution(box_wing_case, method):
    """Four times the tile side: the actual error and the estimate both fall (the estimate
    tracks the scene's convergence instead of a fixed fraction); estimate=None gives none."""
    obj, L, O, ref = box_wing_case
    kw = dict(engine="shadowed", method=method, estimate="two-resolution")
    lo = render.normalized_irradiance(obj, L, O, resolution=64, **kw)
    hi = render.normalized_irradiance(obj, L, O, resolution=256, **kw)
    assert np.abs(hi.Ihat - ref).mean() < 0.6 * np.abs(lo.Ihat - ref).mean()
    assert hi.error_estimate.mean() < 0.6 * lo.error_estimate.mean()
    none = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method, estimate=None)
    assert none.error_estimate is None


def test_estimate_argument_is_checked(box_wing_case):
    obj, L, O, _ = box_wing_case
    from lcsim_core.errors import InputError
    with pytest.raises(InputError):
        render.normalized_irradiance(obj, L[:2], O[:2], engine="shadowed", method="pixel", estimate="bogus")
    with pytest.raises(InputError):
        render.normalized_irradiance(obj, L[:2], O[:2], engine="shadowed", method="pixel", estimate="model")


@pytest.mark.parametrize("method", METHODS)
def test_auto_estimate_checks_the_call(box_wing_case, method, monkeypatch):
    """estimate="auto" (the default), with the clip engine compiled or an assembly of convex parts (the
    box-wing): both methods render the half resolution and spot-check the call (estimate="checked", the
    same statements). Without the compiled kernel on a concave mesh: the facet method keeps its free
    single-pass model (the same values as estimate="model"), the pixel method the two renders."""
    obj, L, O, ref = box_wing_case
    auto = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method)
    checked = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method, estimate="checked")
    assert "estimate" in auto.timings and auto.error_estimate is not None
    assert auto.call_checked == render.spot_check_count(len(L)) and "check" in auto.timings
    assert (auto.call_error_rms, auto.call_error_max) == (checked.call_error_rms, checked.call_error_max)
    assert auto.expected_rel_error == auto.call_error_max          # the worst-step statement, both methods
    cup = rc.build_cases(["cup"])["cup"]
    monkeypatch.setenv("LCSIM_CLIP_KERNEL", "0")
    plain = render.normalized_irradiance(cup, L[:8], O[:8], engine="shadowed", method=method, resolution=64)
    assert plain.call_checked is None and "check" not in plain.timings
    if method == "facet":
        model = render.normalized_irradiance(cup, L[:8], O[:8], engine="shadowed", method=method, resolution=64,
                                             estimate="model")
        assert "estimate" not in plain.timings
        np.testing.assert_array_equal(plain.error_estimate, model.error_estimate)
    else:
        assert "estimate" in plain.timings and plain.call_error_rms is not None


def _arc(rng, n, turn_deg):
    """Body-frame (L, O) of a tumbling object: fixed inertial Sun and observer, a constant spin
    about a random axis (turn_deg over the arc) from a random attitude."""
    from scipy.spatial.transform import Rotation
    s, o = rng.normal(size=(2, 3))
    s /= np.linalg.norm(s)
    o = 0.5 * s + o / np.linalg.norm(o)             # phase well below 180 deg
    o /= np.linalg.norm(o)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    rot = (Rotation.from_rotvec(np.radians(np.linspace(0, turn_deg, n))[:, None] * axis)
           * Rotation.random(random_state=rng)).inv()
    return rot.apply(np.tile(s, (n, 1))), rot.apply(np.tile(o, (n, 1)))


@pytest.fixture(scope="module")
def box_wing_calls(box_wing_case):
    """Four calls on the box-wing (held out from the per-call fit, tests/bench/bench_estimate.py
    --calls --fit): the 64 random geometries and three 48-step light-curve arcs; the clip engine's
    exact Î for each."""
    obj, L, O, ref = box_wing_case
    rng = np.random.default_rng(11)
    calls = [(L, O, ref)]
    for turn in (120.0, 360.0, 600.0):
        La, Oa = _arc(rng, 48, turn)
        calls.append((La, Oa, clip.clip_render(obj, La, Oa).Ihat))
    return obj, calls


def _call_errors(ihat, ref):
    e = np.abs(ihat - ref) / np.maximum(ref, render.call_floor(ref))
    return np.sqrt(np.mean(e * e)), e.max()


@pytest.mark.parametrize("method", METHODS)
def test_call_estimate_states_the_calls_error(box_wing_calls, method):
    """Per call (a batch of random geometries, light-curve arcs), call_error_rms states the call's
    RMS metric error and call_error_max its worst step, against the exact clip engine: the bench
    covers 100 % (pixel) and 95 % (facet) of the box-wing's calls at 128 px, at a median of 6.7 and
    7.8x (pixel: RMS, worst step) and 2.9 and 3.1x (facet) the actual error
    (results/render_call_estimate.md, the fit on ten shapes: the box-wing is among the loosest
    held-out shapes for the pixel method); here at least 3 of 4 calls are covered, no estimate is
    under half the actual error (a miss is never a gross one) and none is vacuous: RMS within 15x,
    worst step within 20x."""
    obj, calls = box_wing_calls
    ratios = []
    for L, O, ref in calls:
        res = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method, resolution=128,
                                           estimate="two-resolution")
        rms, worst = _call_errors(res.Ihat, ref)
        assert rms > 1e-4                                    # the raster method does err here
        ratios.append((res.call_error_rms / rms, res.call_error_max / worst))
    ratios = np.array(ratios)
    assert np.sum(ratios >= 1.0, axis=0).min() >= 3, ratios
    assert ratios.min() > 0.5 and ratios[:, 0].max() < 15.0 and ratios[:, 1].max() < 20.0, ratios


def test_call_estimate_of_exact_engines(box_wing_calls):
    """The convex engine on a convex mesh states 0; the clip engine its round-off bound (tiny);
    a shadowed call without the two-resolution estimate states nothing."""
    from lcsim_core.shape import Shape
    import trimesh
    obj, calls = box_wing_calls
    L, O, ref = calls[1]
    cube = Shape(trimesh.creation.box((1.0, 1.0, 1.0)), [rc.LAMBERT])
    conv = render.normalized_irradiance(cube, L, O)
    assert conv.engine == "convex" and conv.call_error_rms == 0.0 and conv.call_error_max == 0.0
    ex = render.normalized_irradiance(obj, L, O, engine="clip")
    assert 0.0 <= ex.call_error_rms <= ex.call_error_max < 1e-9
    none = render.normalized_irradiance(obj, L, O, engine="shadowed", method="pixel", estimate=None)
    assert none.call_error_rms is None and none.call_error_max is None


def test_call_floor():
    """0.1 x the median; a call dark over more than half its steps takes the median of its lit ones."""
    assert render.call_floor([1.0, 2.0, 3.0]) == pytest.approx(0.2)
    assert render.call_floor([0.0, 0.0, 0.0, 4.0, 6.0]) == pytest.approx(0.5)
    assert render.call_floor([0.0, 0.0]) == 0.0


def test_call_estimate_formula():
    """render.call_error_estimate against its formula written out: rms = k_rms sqrt(mean_j (V_j +
    (beta D_j)^2) / f_j^2), worst = k_max max_j sqrt(V_j + (CALL_EST_BETA D_j)^2) / f_j, f_j = max(Î_j,
    call_floor); ``beta_rms`` replaces the fitted beta of the RMS statement only."""
    ihat = np.array([1.0, 2.0, 0.01, 4.0])
    sv, D = np.array([0.01, 0.0, 0.001, 0.02]), np.array([0.0, 0.03, 0.002, 0.01])
    f = np.maximum(ihat, 0.1 * np.median(ihat))
    for beta in (0.0, 2.0, 7.0):
        rms, worst = render.call_error_estimate("pixel", 128, ihat, sv, D, constants=(1.5, 0.5), beta_rms=beta)
        assert rms == pytest.approx(1.5 * np.sqrt(np.mean((sv ** 2 + (beta * D) ** 2) / f ** 2)), rel=1e-12)
        worst_formula = 0.5 * np.max(np.sqrt(sv ** 2 + (render.CALL_EST_BETA * D) ** 2) / f)
        assert worst == pytest.approx(worst_formula, rel=1e-12)
    fitted = render._nearest(render.CALL_EST_BETA_RMS["facet"], 256)
    assert render.call_error_estimate("facet", 256, ihat, sv, D) == \
        render.call_error_estimate("facet", 256, ihat, sv, D, beta_rms=fitted)


# --------------------------------------------------------------------------- spot check (estimate="checked")

def test_spot_check_steps():
    """k = min(n, max(SPOT_MIN, ceil(SPOT_SQRT sqrt n))); the top half by u, the rest drawn from the
    others without repeats; the same seed draws the same steps; a short call is checked whole."""
    rng = np.random.default_rng(4)
    u = rng.random(400)
    top, drawn = render.spot_check_steps(u)
    k = render.spot_check_count(400)
    assert k == max(render.SPOT_MIN, int(np.ceil(render.SPOT_SQRT * 20)))
    assert len(top) == round(render.SPOT_TOP * k) and len(top) + len(drawn) == k
    assert set(top) == set(np.argsort(-u)[:len(top)])
    assert not set(top) & set(drawn) and len(set(drawn)) == len(drawn)
    again = render.spot_check_steps(u)
    np.testing.assert_array_equal(again[1], drawn)
    assert not np.array_equal(render.spot_check_steps(u, seed=1)[1], drawn)
    t5, d5 = render.spot_check_steps(u[:5])
    assert list(t5) == [0, 1, 2, 3, 4] and len(d5) == 0
    assert render.spot_check_count(0) == 0


def test_spot_check_estimate_formula_and_sampling():
    """Every step checked: the statement is the call's actual RMS and worst step. Otherwise T (the
    estimate of the sum of e_j^2) is unbiased over the draws, against the population's own sum
    (a simulation), and with c = 1 the upper bound covers the true RMS in most draws of a smooth
    population (t bound at 95 %, one-sided)."""
    e = np.array([0.1, 0.02, 0.3, 0.05])
    assert render.spot_check_estimate("pixel", 128, 4, e, []) == (pytest.approx(np.sqrt(np.mean(e * e))), 0.3)
    with pytest.raises(ValueError):
        render.spot_check_estimate("pixel", 128, 10, e, [])
    rng = np.random.default_rng(9)
    n = 300
    pop = np.abs(rng.normal(0.01, 0.004, n))
    u = pop * rng.uniform(0.5, 1.5, n)               # a weight that follows the error, loosely
    rms = np.sqrt(np.mean(pop ** 2))
    Ts, cover = [], 0
    for seed in range(400):
        top, drawn = render.spot_check_steps(u, seed=seed)
        up, worst = render.spot_check_estimate("pixel", 128, n, pop[top], pop[drawn], constants=(1.0, 1.0))
        # T from the statement's own parts, written out
        z = pop[drawn] ** 2
        Ts.append(np.sum(pop[top] ** 2) + (n - len(top)) * z.mean())
        cover += up >= rms
        assert worst >= max(pop[top].max(), pop[drawn].max()) and worst >= up
    assert np.mean(Ts) == pytest.approx(np.sum(pop ** 2), rel=0.01)
    assert cover / 400 >= 0.9
    fitted = render.spot_check_estimate("facet", 256, n, pop[top], pop[drawn])
    c_rms, c_max = render._nearest(render.SPOT_CONSTANTS["facet"], 256)
    assert fitted[0] == pytest.approx(c_rms * up) and fitted[1] == pytest.approx(c_max * worst)


@pytest.mark.parametrize("method", METHODS)
def test_checked_estimate_states_the_calls_error(box_wing_calls, method):
    """estimate="checked" on the box-wing's four calls (a shape no constant of it was fitted on): the
    clip engine recomputes spot_check_count(n) steps; the statements bound the call's actual RMS and
    worst step on at least 3 of 4 calls (the bench: 97-99 % of the calls of 22 held-out shapes at a
    median of 1.3-2.1x) and are tight: within 5x. The same call gives the same statement (fixed seed)."""
    obj, calls = box_wing_calls
    ratios, got = [], []
    for L, O, ref in calls:
        res = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method, resolution=128,
                                           estimate="checked")
        assert res.call_checked == render.spot_check_count(len(L)) and res.timings["check"] > 0
        rms, worst = _call_errors(res.Ihat, ref)
        assert rms > 1e-4
        ratios.append((res.call_error_rms / rms, res.call_error_max / worst))
        got.append(res)
    ratios = np.array(ratios)
    assert np.sum(ratios >= 1.0, axis=0).min() >= 3, ratios
    assert ratios.min() > 0.5 and ratios.max() < 5.0, ratios
    L, O, _ = calls[1]
    again = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method, resolution=128,
                                         estimate="checked")
    assert (again.call_error_rms, again.call_error_max) == (got[1].call_error_rms, got[1].call_error_max)


def test_checked_estimate_passes_the_checked_steps_rotations():
    """An assembly with explicit part_rotations: the clip engine recomputes the checked steps with
    their own rotations (a render with every rotation given equals one with them computed)."""
    obj = models.box_wing(grid=1, tracking="sun")
    L, O = rc.random_geometries(np.random.default_rng(5), 20)
    rot = obj.rotations(L)
    a = render.normalized_irradiance(obj, L, O, engine="shadowed", method="pixel", resolution=64, estimate="checked")
    b = render.normalized_irradiance(obj, L, O, engine="shadowed", method="pixel", resolution=64, estimate="checked",
                                     part_rotations=rot)
    np.testing.assert_array_equal(a.Ihat, b.Ihat)
    assert a.call_error_rms == b.call_error_rms and a.call_error_max == b.call_error_max
    # wrong rotations for the checked steps would show: the identity pose errs by far more
    c = render.normalized_irradiance(obj, L, O, engine="shadowed", method="pixel", resolution=64, estimate="checked",
                                     part_rotations=np.broadcast_to(np.eye(3), rot.shape).copy())
    assert c.call_error_rms != a.call_error_rms


def test_spot_check_without_the_compiled_clip_kernel(monkeypatch):
    """Without the compiled kernel (numpy/GEOS: several times the raster call on a concave mesh) the spot
    check runs when asked for; an assembly of convex parts (fast on that path) is still checked by
    default (test_auto_estimate_checks_the_call: a concave mesh is not)."""
    cup = rc.build_cases(["cup"])["cup"]
    L, O = rc.random_geometries(np.random.default_rng(6), 12)
    monkeypatch.setenv("LCSIM_CLIP_KERNEL", "0")
    asked = render.normalized_irradiance(cup, L[:3], O[:3], engine="shadowed", method="pixel", resolution=64,
                                         estimate="checked")
    assert asked.call_checked == 3 and asked.call_error_rms is not None
    bw = models.box_wing(grid=1, tracking="sun")
    assert render.normalized_irradiance(bw, L, O, engine="shadowed", method="pixel",
                                        resolution=64).call_checked == render.spot_check_count(12)
