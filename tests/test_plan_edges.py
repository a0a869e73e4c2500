"""Planner edge cases (issue 16): short darkness, polar night, step bounds, memory estimates,
future epochs, quiet ERFA, plot decimation."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import astropy.units as u
from astropy.time import Time

from lcsim_core import constraints as C
from lcsim_core.errors import InputError
from lcsim_core.orbit import Catalog
from lcsim_core.paths import TLE_DIR
from lcsim_core.plan import (MAX_STEP_S, NIGHT_COARSE_S, _binned, _decimate, find_night, plan_memory_bytes,
                             plan_night, plot_plan)
from lcsim_core.time import time_grid
from station_config import load_station, preset_dir
from station_config.loader import parse_station

TLE_FILE = TLE_DIR / "celestrak-weather-2024-06-17.tle"
GOES16 = """GOES 16
1 41866U 16071A   24169.85396544 -.00000226  00000+0  00000+0 0  9995
2 41866   0.0697 254.6263 0000473 177.8557  66.3349  1.00272294 27794"""


def _station_at(lat: float):
    text = (preset_dir() / "pogs.toml").read_text().replace("latitude_deg = 32.900", f"latitude_deg = {lat}")
    return parse_station(text, source=f"pogs-at-{lat}")


def _brute_darkness(station, t0: Time, t1: Time, lim_deg: float):
    t = time_grid(t0, t1, 1.0)
    dark = C.sun_altitude_rad(t, station) <= math.radians(lim_deg)
    idx = np.flatnonzero(dark)
    return (t[idx[0]], t[idx[-1]]) if idx.size else None


def test_darkness_shorter_than_the_coarse_grid_is_found_to_one_second():
    # 54.564 N at POGS's longitude: the Sun dips below -12 deg for ~2 minutes on 2026-06-21 around
    # 07:04 UTC, less than the 5-minute search grid (the old search missed it and returned a
    # 'night' cut at the 36 h limit).
    st = _station_at(54.564)
    ref = _brute_darkness(st, Time("2026-06-21T06:45"), Time("2026-06-21T07:25"), -12.0)
    assert ref is not None and 30 < (ref[1] - ref[0]).to_value(u.s) < NIGHT_COARSE_S
    night = find_night(st, "2026-06-20T12:00", -12.0)
    assert not night.cut_stop and not night.cut_start
    assert abs((night.start - ref[0]).to_value(u.s)) <= 1.0
    assert abs((night.stop - ref[1]).to_value(u.s)) <= 1.0


def test_ordinary_night_edges_match_a_one_second_brute_force():
    st = load_station("pogs")
    night = find_night(st, "2024-06-17T00:00", -12.0)
    for edge in (night.start, night.stop):
        ref = _brute_darkness(st, edge - 400 * u.s, edge + 400 * u.s, -12.0)
        # the edge lies inside the 800 s window; the brute force's first/last dark second is within 1 s
        first_or_last = ref[0] if edge is night.start else ref[1]
        assert abs((edge - first_or_last).to_value(u.s)) <= 1.0


def test_polar_night_cut_is_stated_in_the_warnings():
    st = _station_at(85.0)
    night = find_night(st, "2026-12-20T00:00", -12.0)
    assert night.cut_start and night.cut_stop
    assert abs((night.stop - night.start).to_value(u.h) - 36.0) < 0.01
    plan = plan_night(Catalog.from_text(GOES16), st, start="2026-12-20T00:00", step_s=600)
    assert any("36 h search limit" in w and "cut" in w for w in plan.warnings)
    assert "36 h search limit" in plan.summary()


def test_no_erfa_warning_leaks_for_a_far_future_night():
    import erfa

    st = load_station("pogs")
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        find_night(st, "2040-03-01T00:00", -12.0)
        plan_night(Catalog.from_text(GOES16), st, start="2040-03-01T00:00", step_s=600)
    assert not [w for w in seen if issubclass(w.category, erfa.ErfaWarning)]


@pytest.mark.parametrize("step, what", [(1e9, "in (0, 3600]"), (MAX_STEP_S * 1.01, "in (0, 3600]"),
                                        (float("nan"), "in (0, 3600]"), (0.0, "in (0, 3600]")])
def test_step_beyond_the_sane_bound_is_an_error(step, what):
    with pytest.raises(InputError, match=r"in \(0, 3600\]") as ei:
        plan_night(Catalog.from_text(GOES16), load_station("pogs"), start="2024-06-17", step_s=step)
    assert ei.value.field == "step"


def test_step_beyond_the_interval_is_an_error():
    with pytest.raises(InputError, match="longer than the planned interval") as ei:
        plan_night(Catalog.from_text(GOES16), load_station("pogs"), start="2024-06-17T04:00",
                   stop="2024-06-17T04:10", step_s=1200)
    assert ei.value.field == "step"


def test_memory_estimate_refuses_before_allocating(monkeypatch):
    # 1 h at 1 ms for one object: 3.6e6 steps x ~0.57 kB = ~2.6 GB estimated; budget 0.1 GB.
    monkeypatch.setenv("LCSIM_MAX_MEMORY_GB", "0.1")
    import lcsim_core.plan as P

    def no_grid(*a, **k):                       # nothing may be allocated before the refusal
        raise AssertionError("time_grid called before the memory check")

    monkeypatch.setattr(P, "time_grid", no_grid)
    with pytest.raises(InputError, match=r"needs about 2\.\d+ GB of memory") as ei:
        plan_night(Catalog.from_text(GOES16), load_station("pogs"), start="2024-06-17T04:00",
                   stop="2024-06-17T05:00", step_s=1e-3)
    assert ei.value.field == "step" and "larger step" in str(ei.value)


def test_memory_estimate_covers_the_measured_peak():
    # tracemalloc peak of a small plan (numpy arrays are traced) stays below the estimate, and the
    # estimate is not absurdly pessimistic (< 4x).
    import tracemalloc

    cat = Catalog.from_file(TLE_FILE)
    st = load_station("pogs")
    plan_night(cat, st, start="2024-06-17T04:00", stop="2024-06-17T04:05", step_s=10)   # warm caches
    tracemalloc.start()
    try:
        plan = plan_night(cat, st, start="2024-06-17T04:00", stop="2024-06-17T05:00", step_s=2)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    est = plan_memory_bytes(len(cat), len(plan.times))
    assert peak < est < 4 * peak


def test_future_epoch_is_not_called_days_old():
    # evaluated 2024-05-01: the elements (epoch 2024-06-17) are 47 days in the future
    plan = plan_night(Catalog.from_text(GOES16), load_station("pogs"), start="2024-05-01T04:00",
                      stop="2024-05-01T05:00", step_s=300, max_element_age_days=10)
    assert not any("days old" in w for w in plan.warnings)
    assert any("AFTER the night" in w for w in plan.warnings)
    assert "after the night" in plan.objects["reason"][0] and "old" not in plan.objects["reason"][0]


@pytest.mark.parametrize("kw, field", [({"sun_alt_max_deg": 100.0}, "sun_alt"),
                                       ({"sun_alt_max_deg": float("nan")}, "sun_alt"),
                                       ({"sun_alt_max_deg": -91.0}, "sun_alt"),
                                       ({"max_element_age_days": -1.0}, "max_age"),
                                       ({"max_element_age_days": float("nan")}, "max_age")])
def test_bad_limits_are_refused(kw, field):
    with pytest.raises(InputError) as ei:
        plan_night(Catalog.from_text(GOES16), load_station("pogs"), start="2024-06-17", step_s=60, **kw)
    assert ei.value.field == field


def test_plot_decimation_keeps_every_extreme():
    n = 259_200                                     # 3 days at 1 s
    edges = _decimate(n)
    assert edges is not None and len(edges) - 1 <= 1500 and edges[0] == 0 and edges[-1] == n
    rng = np.random.default_rng(3)
    el = rng.normal(30, 10, n)
    el[rng.integers(0, n, 1000)] = np.nan
    mm = _binned(edges, el, "minmax")
    assert np.nanmax(mm) == np.nanmax(el) and np.nanmin(mm) == np.nanmin(el)   # spikes are not lost
    obs = np.zeros(n, bool)
    obs[123_457] = True                             # a one-sample window still shows
    assert _binned(edges, obs, "any").sum() == 2
    assert _decimate(2000) is None                  # short grids are drawn as they are


def test_plan_plot_of_a_long_grid_draws_at_most_the_bins():
    plan = plan_night(Catalog.from_text(GOES16), load_station("pogs"), start="2024-06-17T00:00",
                      stop="2024-06-18T00:00", step_s=10)     # 8641 samples
    fig = plot_plan(plan)
    line = fig.axes[0].lines[0]
    assert len(line.get_xdata()) <= 2 * 1500 and np.nanmax(line.get_ydata()) == pytest.approx(
        np.nanmax(plan.elevation_deg[0]))
