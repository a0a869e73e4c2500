"""lcsim_core.schedule: the greedy sequence is feasible (no overlaps, slew + settle between, inside the
windows), never lets a lower priority displace a higher one, and on small nights it is compared with a
brute-force search over orders (the greedy is not an optimum; the bound below is what it achieves here)."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from astropy.table import Table
from astropy.time import Time, TimeDelta

from lcsim_core import schedule as S
from lcsim_core.errors import InputError

T0 = Time("2024-06-17T04:00:00", scale="utc")


def _windows(spec):
    """spec: (satnum, start_s, end_s) -> a windows Table like NightPlan.windows."""
    return Table(rows=[(s, f"SAT{s}", T0 + TimeDelta(a, format="sec"), T0 + TimeDelta(b, format="sec"))
                       for s, a, b in spec], names=["satnum", "name", "start", "end"])


def _pointing(az_deg):
    """Fixed directions per satnum (az on the 45 deg elevation circle)."""
    return lambda sat, t: (math.radians(az_deg[sat]), math.radians(45.0))


def _feasible(sc, pointing, rate, settle):
    obs = sc.observations
    for o in obs:
        assert o.window_start.jd - 1e-9 <= o.start.jd and o.end.jd <= o.window_end.jd + 1e-9
        assert o.duration_s >= sc.min_dwell_s - 1e-6
    for a, b in zip(obs[:-1], obs[1:]):
        pa, pb = pointing(a.satnum, a.end), pointing(b.satnum, a.end)
        ang = math.degrees(math.acos(np.clip(np.cos(pa[1]) * np.cos(pb[1]) * np.cos(pa[0] - pb[0])
                                             + np.sin(pa[1]) * np.sin(pb[1]), -1, 1)))
        gap = (b.start - a.end).sec
        assert gap >= ang / rate + settle - 1e-3, (a.name, b.name, gap, ang)
        assert b.slew_deg == pytest.approx(ang, abs=1e-6)


def test_no_overlap_slew_and_settle_respected_and_priority_wins():
    w = _windows([(1, 0, 600), (2, 300, 900), (3, 100, 200)])
    pt = _pointing({1: 0.0, 2: 90.0, 3: 180.0})
    sc = S.greedy_schedule(w, pt, priorities={2: 5, 1: 1, 3: 0.5}, slew_rate_deg_s=2.0, settle_s=10.0, min_dwell_s=30)
    _feasible(sc, pt, 2.0, 10.0)
    by = {o.satnum: o for o in sc.observations}
    assert by[2].duration_s == pytest.approx(600)                 # the top priority keeps its whole window
    # sat 1 gets 0..300 minus the slew to sat 2 and the settle (10 s): az 0 -> 90 deg on the 45 deg
    # elevation circle is a 60 deg great-circle move (cos = cos^2 45 cos 90 + sin^2 45 = 1/2): 30 s at 2 deg/s
    assert by[2].slew_deg == pytest.approx(60.0, abs=1e-9)
    assert by[1].duration_s == pytest.approx(300 - 40, abs=1e-3)
    assert 3 not in by                                            # 3 sits inside 1's part: dropped...
    lost = {c["satnum"]: c for c in sc.conflicts}
    assert lost[3]["dropped"] and lost[1]["scheduled_s"] < lost[1]["requested_s"]   # ...and listed


def test_priority_zero_is_not_scheduled_and_bad_settings_are_input_errors():
    w = _windows([(1, 0, 600)])
    sc = S.greedy_schedule(w, _pointing({1: 0}), priorities={1: 0})
    assert sc.observations == []
    for kw in (dict(slew_rate_deg_s=0), dict(settle_s=-1), dict(min_dwell_s=float("nan")),
               dict(max_dwell_s=1, min_dwell_s=10)):
        with pytest.raises(InputError):
            S.greedy_schedule(w, _pointing({1: 0}), **kw)


def test_station_without_settle_uses_the_stated_default():
    from station_config import load_station
    rate, settle, notes = S.mount_timing(load_station("pogs"))
    assert rate == load_station("pogs").mount.slew_rate_deg_s
    if getattr(load_station("pogs").mount, "settle_s", None) is None:
        assert settle == S.DEFAULT_SETTLE_S and "settle_s" in notes[0]


def _brute_best(spec, prio, pt, rate, settle, min_dwell):
    """Best priority-weighted observed time over every order of insertion (each placed as the greedy
    places it): an upper reference that includes the greedy's own order."""
    best = 0.0
    for perm in itertools.permutations(range(len(spec))):
        w = _windows(spec)
        # distinct priorities falling along the permutation make it the insertion order
        order = {spec[i][0]: float(len(spec) - r) for r, i in enumerate(perm)}
        sc = S.greedy_schedule(w, pt, priorities=order, slew_rate_deg_s=rate,
                               settle_s=settle, min_dwell_s=min_dwell)
        best = max(best, sum(prio[o.satnum] * o.duration_s for o in sc.observations))
    return best


def test_greedy_against_brute_force_on_small_nights():
    rng = np.random.default_rng(3)
    ratios = []
    for _ in range(5):
        n = 4
        spec = []
        for s in range(1, n + 1):
            a = float(rng.uniform(0, 1500))
            spec.append((s, a, a + float(rng.uniform(100, 700))))
        prio = {s: float(rng.integers(1, 4)) for s in range(1, n + 1)}
        pt = _pointing({s: float(rng.uniform(0, 360)) for s in range(1, n + 1)})
        sc = S.greedy_schedule(_windows(spec), pt, priorities=prio, slew_rate_deg_s=3.0, settle_s=5.0, min_dwell_s=30)
        _feasible(sc, pt, 3.0, 5.0)
        got = sum(prio[o.satnum] * o.duration_s for o in sc.observations)
        best = _brute_best(spec, prio, pt, 3.0, 5.0, 30)
        assert got <= best + 1e-6
        ratios.append(got / best if best else 1.0)
    # what the greedy achieves on these nights (a measured property, not a guarantee)
    print("greedy / best-order ratios", np.round(ratios, 3))
    assert np.mean(ratios) > 0.9 and min(ratios) > 0.6, ratios
