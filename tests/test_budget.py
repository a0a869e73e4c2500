"""Fidelity from the noise (lcsim_core.budget): the skip against the full path.

The interpolation logic against analytic deficits (independent of any engine), and the night's
box-wing with the exact clipping engine against the same engine at every exposure, in units of each
exposure's sigma.
"""
from __future__ import annotations

import numpy as np
import pytest

from lcsim_core import budget, models, night, render
from lcsim_core.errors import InputError
from lcsim_core.orbit import Catalog
from lcsim_core.paths import TLE_DIR
from station_config import load_station


def _track(n, rng=None, rate_deg=0.05):
    """Body-frame unit vectors on a slow, smooth GEO-like track: the Sun turning about z, the observer
    fixed below the bus (nadir pointing), `rate_deg` per step."""
    t = np.radians(rate_deg) * np.arange(n)
    L = np.column_stack([np.cos(t + 0.3), np.sin(t + 0.3), 0.25 + 0.0 * t])
    O = np.column_stack([0.2 + 0.0 * t, 0.1 + 0.0 * t, -1.0 + 0.0 * t])
    return L / np.linalg.norm(L, axis=1, keepdims=True), O / np.linalg.norm(O, axis=1, keepdims=True)


class _Analytic:
    """An 'exact engine' Î = convex - D(step) with a known deficit (counts the exposures asked for)."""

    def __init__(self, obj, L, O, deficit):
        self.base = render.convex_irradiance(obj, L, O)
        self.key = {tuple(l) + tuple(o): k for k, (l, o) in enumerate(zip(L, O))}
        self.D = deficit
        self.calls = 0

    def __call__(self, l, o):
        k = np.array([self.key[tuple(a) + tuple(b)] for a, b in zip(l, o)], dtype=int)
        self.calls += len(k)
        return render.LightCurveResult(self.base[k] - self.D[k], "analytic", None, 0.0)


def test_linear_deficit_is_interpolated_exactly_and_cheaply():
    obj = models.load_model("cube")
    L, O = _track(400)
    D = 1e-3 * np.linspace(0.0, 1.0, 400)
    eng = _Analytic(obj, L, O, D)
    res = budget.budget_irradiance(obj, L, O, lambda ih: np.full(len(ih), 1e-3), eng, fraction=0.1, stride=32)
    np.testing.assert_allclose(res.Ihat, eng.base - D, rtol=0, atol=1e-15)
    assert eng.calls == int(res.exact.sum()) <= 400 // 16 + 3                 # nodes and midpoints only
    assert np.all(res.estimate <= 1e-15)


def test_kinked_deficit_is_refined_where_the_budget_is_tight():
    """A shadow that starts at step 203 (a kink in D): the intervals around it fail the midpoint test
    against a tight budget and are run exposure by exposure, the smooth rest is interpolated; every
    step within the budget of the exact value."""
    obj = models.load_model("cube")
    L, O = _track(400)
    k = np.arange(400)
    D = 2e-3 * np.clip(k - 203, 0, None) / 200.0 + 1e-6 * np.sin(k / 90.0) ** 2
    eng = _Analytic(obj, L, O, D)
    sigma = np.full(400, 2e-6)
    res = budget.budget_irradiance(obj, L, O, lambda ih: sigma, eng, fraction=0.1, stride=32)
    err = np.abs(res.Ihat - (eng.base - D))
    assert np.all(err <= 0.1 * sigma + 1e-15)
    assert res.exact[195:212].all() and not res.exact[40:60].all()          # refined at the kink only
    assert res.stats["refined_intervals"] >= 1 and eng.calls < 400 / 2
    loose = budget.budget_irradiance(obj, L, O, lambda ih: np.full(400, 1.0), _Analytic(obj, L, O, D),
                                     fraction=0.1, stride=32)
    assert loose.stats["refined"] == 0 and loose.exact.sum() < 40              # a loose budget skips more


def test_interpolation_never_bridges_a_gap():
    obj = models.load_model("cube")
    L, O = _track(100)
    D = np.where(np.arange(100) < 50, 0.0, 1e-3)                              # a jump across the gap
    eng = _Analytic(obj, L, O, D)
    runs = budget.consecutive_runs(np.r_[np.arange(0, 50), np.arange(60, 110)])
    assert runs == [(0, 49), (50, 99)]
    res = budget.budget_irradiance(obj, L, O, lambda ih: np.full(100, 1e-9), eng, runs=runs, stride=16)
    np.testing.assert_allclose(res.Ihat, eng.base - D, rtol=0, atol=1e-15)
    assert res.exact[49] and res.exact[50]


def test_bad_arguments():
    obj = models.load_model("cube")
    L, O = _track(10)
    with pytest.raises(InputError):
        budget.budget_irradiance(obj, L, O, lambda ih: ih, lambda a, b: None, stride=1)
    with pytest.raises(InputError):
        budget.budget_irradiance(obj, L, O, lambda ih: ih, lambda a, b: None, fraction=0.0)


def test_box_wing_with_the_clip_engine_against_every_exposure():
    """The night's model on a smooth track, sigma 0.4 % of Î (SNR 250, the GEO objects' level): the
    skip path against the clip engine at every exposure."""
    from lcsim_core.exposures import clip_engine

    obj = models.box_wing(tracking="sun")
    exact = clip_engine(obj)
    assert exact is not None
    L, O = _track(600, rate_deg=0.042)
    full = exact(L, O).Ihat
    res = budget.budget_irradiance(obj, L, O, lambda ih: 0.004 * np.maximum(ih, 1e-30), exact, fraction=0.1)
    sig = 0.004 * full
    dev = np.abs(res.Ihat - full) / sig
    assert dev.max() <= 0.1
    assert res.exact.sum() <= 0.2 * len(L)
    assert np.mean(res.estimate + 1e-18 >= np.abs(res.Ihat - full)) >= 0.95   # the estimate covers the error


def test_night_default_against_fidelity_zero(tmp_path):
    """A GEO hour of the night (GOES 16, default box-wing, Sun-tracking panels): the default (budget
    0.1 sigma) against fidelity 0 (the clip engine at every exposure), every point in units of its
    measured sigma; the decision is in the light curve's meta and column."""
    station = load_station("pogs")
    cat = Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle")
    kw = dict(targets=["goes 16"], start="2024-06-17T05:00:00", stop="2024-06-17T06:00:00")
    fast = night.simulate_night(cat, station, rng=np.random.default_rng(2), **kw).objects[0].table
    full = night.simulate_night(cat, station, rng=np.random.default_rng(2), fidelity=0.0, **kw).objects[0].table
    a, b = np.asarray(fast["irradiance_true"]), np.asarray(full["irradiance_true"])
    s = np.asarray(full["irradiance_err"])
    ok = np.isfinite(b) & (s > 0)
    assert ok.sum() > 300
    assert np.max(np.abs(a - b)[ok] / s[ok]) <= 0.1
    assert not np.array_equal(a[ok], b[ok])                                  # something was interpolated
    dec = fast.meta["engine_decisions"]
    assert "clip" in dec and "interpolated" in dec and "budget 0.1 sigma" in dec
    assert "every one of" in full.meta["engine_decisions"]
    assert np.nanmax(np.asarray(fast["Ihat_error"])) > 0 and np.nanmax(np.asarray(full["Ihat_error"])) < 1e-9


def test_concave_shape_with_the_clip_engine_against_every_exposure():
    """A single concave mesh (the collapsed cube: a pit that shadows itself) now takes the exact
    clip engine (compiled kernel), so fidelity from the noise covers it too: the skip path against
    the engine at every exposure, sigma 0.4 % of Î."""
    from lcsim_core.exposures import clip_engine

    obj = models.load_model("collapsed_cube")
    exact = clip_engine(obj)
    assert exact is not None and render._auto_clip(obj)
    a = np.radians(-130.0 + 0.05 * np.arange(400))           # the Sun sweeps 20 deg past the pit's side
    L = np.column_stack([np.cos(a), np.sin(a), 0.05 + 0.0 * a])
    L /= np.linalg.norm(L, axis=1, keepdims=True)
    O = np.tile(np.array([-0.68, -0.44, 0.59]) / np.linalg.norm([-0.68, -0.44, 0.59]), (len(a), 1))
    full = exact(L, O).Ihat
    conv = render.convex_irradiance(obj, L, O)
    assert np.max(np.abs(conv - full) / full) > 0.01                 # the pit's shadow matters on this track
    res = budget.budget_irradiance(obj, L, O, lambda ih: 0.004 * np.maximum(ih, 1e-30), exact, fraction=0.1)
    dev = np.abs(res.Ihat - full) / (0.004 * full)
    assert dev.max() <= 0.1
    assert res.exact.sum() <= 0.3 * len(L)
