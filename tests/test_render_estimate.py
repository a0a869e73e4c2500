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
def test_auto_estimate_is_free_for_the_facet_method(box_wing_case, method):
    """estimate="auto" (the default): the pixel method renders the half resolution (it has no
    single-pass estimate), the facet method keeps its free single-pass model (the same values as
    estimate="model"), which covers the actual error as often on held-out shapes."""
    obj, L, O, ref = box_wing_case
    auto = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method)
    if method == "pixel":
        assert "estimate" in auto.timings and auto.error_estimate is not None
    else:
        model = render.normalized_irradiance(obj, L, O, engine="shadowed", method=method, estimate="model")
        assert "estimate" not in auto.timings
        np.testing.assert_array_equal(auto.error_estimate, model.error_estimate)
