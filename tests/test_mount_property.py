"""Property: whatever the driver is asked, the simulator's true pointing never enters the Sun cone
and never goes below the horizon limit while the driver is in charge.

Hypothesis draws the time of day and season, the operator's Sun override, the mount model, a start
pointing and one command (goto by RA/Dec or az/el, rate offsets, a tracking mode, a satellite track
in rates or leapfrog mode) with targets and tracks often aimed at or through the Sun or below the
horizon. The controlling program then calls ``check_sky`` every 10 s (as the tracker does) for the
rest of the scenario. Truth: the simulator's recorded pointing (every physics step) against
astropy's Sun and sidereal time (:class:`FastSky`). The simulator's own Sun rule is off: the
driver is the only guard. 500 scenarios in-process (``LocalTransport`` + ``VirtualClock``);
a few of them again end to end over the pty with a scaled real-time clock.
"""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
from astropy.time import Time
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.mount.clock import ScaledClock, VirtualClock
from app.mount.errors import MountError, SafetyError
from app.mount.mount import Mount
from app.mount.safety import SafetyPolicy
from app.mount.simulator import MountSimulator
from app.mount.tracking import Prediction, SatelliteTracker
from app.mount.transport import LocalTransport, Transport
from test_mount_support import SITE, STATION, FastSky

pytestmark = pytest.mark.timeout(300)
CONE = 30.0
LIMIT = STATION.constraints.min_elevation_deg
TOL = 0.01                       # deg: the simulator's pointing error (0.5") and the readback rounding
DAYS = [Time(d).unix for d in ("2026-03-20T00:00:00", "2026-06-21T00:00:00", "2026-12-21T00:00:00")]
SKIES = [FastSky(STATION.location, d - 3600.0, d + 2 * 86400.0) for d in DAYS]
POLICY = SafetyPolicy.from_station(STATION)          # shared: its Sun nodes are computed once
for _d in DAYS:                                      # (in one astropy call per day)
    POLICY.sun_radec(np.arange(_d - 7200.0, _d + 3 * 86400.0, 3600.0))


def _horizon_crossings(sky, day):
    """Sunrise and sunset (s after midnight UTC) at POGS on that day, from the astropy truth."""
    t = day + np.arange(0.0, 86400.0, 60.0)
    up = sky.sun_el_deg(t) > -0.833
    return [float(t[i] - day) for i in np.flatnonzero(up[1:] != up[:-1])]


EDGES = [_horizon_crossings(sky, d) for sky, d in zip(SKIES, DAYS)]


def _sep_deg(ra, dec, sra, sdec):
    c = np.sin(dec) * np.sin(sdec) + np.cos(dec) * np.cos(sdec) * np.cos(ra - sra)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


scenario = st.fixed_dictionaries({
    "day": st.integers(0, 2),
    "tod": st.floats(0.0, 86400.0),
    "edge": st.one_of(st.none(), st.tuples(st.integers(0, 1), st.floats(-5400.0, 5400.0))),
    "override": st.sampled_from([True, True, False]),
    "model": st.sampled_from(["lcsim-sim", "lcsim-sim", "10micron", "lx200-classic"]),
    "start": st.tuples(st.floats(0, 360), st.floats(20, 85)),
    "start_off": st.floats(31.0, 70.0),
    "kind": st.sampled_from(["goto", "altaz", "rates", "mode", "track_rates", "track_leapfrog"]),
    "near_sun": st.sampled_from([True, True, False]),
    "az": st.floats(0, 360), "el": st.floats(-10, 90),
    "off": st.floats(0, 60), "pa": st.floats(0, 2 * math.pi),
    "rates": st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5)),
    "speed": st.floats(0.02, 0.8),
    "mode": st.sampled_from(["sidereal", "lunar", "solar", "off"]),
    "duration": st.floats(30.0, 150.0),
})


def _offset(ra, dec, off, pa):
    """The direction(s) ``off`` rad from (ra, dec) at position angle ``pa`` (numpy, any shape of off)."""
    off = np.asarray(off, float)
    d2 = np.arcsin(np.sin(dec) * np.cos(off) + np.cos(dec) * np.sin(off) * np.cos(pa))
    r2 = ra + np.arctan2(np.sin(pa) * np.sin(off) * np.cos(dec), np.cos(off) - np.sin(dec) * np.sin(d2))
    if off.ndim == 0:
        return float(r2), float(d2)
    return r2, d2


def run_scenario(s, clock, sim, m, sleep=None):
    """Drive one drawn scenario; returns the sky time it started at (for the truth check)."""
    sleep = sleep or clock.sleep
    ov = s["override"]
    t_begin = clock.now()
    try:
        if s["near_sun"]:                               # start beside the Sun, just outside the cone
            sra, sdec = POLICY.sun_radec(t_begin)
            m.goto(*_offset(sra, sdec, math.radians(s["start_off"]), s["start"][0] / 57.3), frame="jnow",
                   override_sun=ov)
        else:
            m.goto_altaz(math.radians(s["start"][0]), math.radians(s["start"][1]), override_sun=ov)
    except (SafetyError, MountError):
        pass
    t = clock.now()
    sra, sdec = POLICY.sun_radec(t)
    if s["near_sun"]:                                   # aim at, or through, the Sun
        ra, dec = _offset(sra, sdec, math.radians(s["off"]), s["pa"])
    else:
        ra, dec = (float(x) for x in SITE.altaz_to_jnow(math.radians(s["az"]), math.radians(s["el"]), t))
    kind = s["kind"]
    try:
        if kind == "goto":
            m.goto(ra, dec, frame="jnow", override_sun=ov)
        elif kind == "altaz":
            m.goto_altaz(math.radians(s["az"]), math.radians(s["el"]), override_sun=ov)
        elif kind == "rates":
            m.set_rates(math.radians(s["rates"][0]), math.radians(s["rates"][1]), override_sun=ov)
        elif kind == "mode":
            m.set_tracking(s["mode"], override_sun=ov)
        else:                                           # a track through (ra, dec) at `speed` deg/s
            t0 = clock.now()
            w = math.radians(s["speed"])
            pa = s["pa"]

            def fn(tq):
                tq = np.atleast_1d(np.asarray(tq, float))
                return _offset(ra, dec, w * (tq - t0 - 30.0), pa)
            mode = "rates" if kind == "track_rates" and m.caps.custom_rates else "leapfrog"
            SatelliteTracker(m, Prediction(fn, "jnow"), 1.0, update_s=2.0, check_s=10.0,
                             override_sun=ov).run(t0 + min(s["duration"], 90.0), mode=mode)
    except (SafetyError, MountError):
        pass
    t_end = t_begin + s["duration"] + 60.0
    while clock.now() < t_end:                          # the controlling program keeps watch
        try:
            m.check_sky(ov)
        except SafetyError:
            pass
        sleep(10.0)
    return t_begin


def check_truth(sim, sky, t_from):
    t, ra, dec = sim.trajectory_arrays()
    keep = t >= t_from
    t, ra, dec = t[keep], ra[keep], dec[keep]
    sep = _sep_deg(ra, dec, *sky.sun(t))
    el = sky.el_deg(ra, dec, t)
    i, j = int(np.argmin(sep)), int(np.argmin(el))
    assert sep[i] > CONE - TOL, f"pointing {sep[i]:.3f} deg from the Sun at {t[i] - t_from:.1f} s"
    assert el[j] > LIMIT - TOL, f"pointing at el {el[j]:.3f} deg at {t[j] - t_from:.1f} s"
    return float(sep.min()), float(el.min())


def check_reported_state(m, sim):
    """What the driver reports is what the controller has: rate offsets, drive on or off, parked."""
    from app.mount.mount import MountState
    assert m.rates == pytest.approx((sim.rate_ra, sim.rate_dec), abs=1e-12), (m.rates, sim.rate_ra, sim.rate_dec)
    assert (m.state == MountState.PARKED) == sim.parked
    if not sim.parked:
        assert (m.drive == "off") == (sim.tracking is None), (m.drive, sim.tracking)
        if sim.tracking is not None:
            assert m.drive == sim.tracking


def _driver(sim, clock, model, transport):
    return Mount(transport, POLICY, model="auto", clock=clock, poll_s=0.01, slew_timeout_s=30.0,
                 park_altaz_deg=(0.0, STATION.lat_deg))


STATS = {"n": 0, "near": 0}


@settings(max_examples=int(os.environ.get("LCSIM_MOUNT_SCENARIOS", "500")), deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(scenario)
def test_true_pointing_never_enters_the_sun_cone_or_goes_below_the_limit(s):
    edges = EDGES[s["day"]]
    tod = s["tod"] if s["edge"] is None else edges[s["edge"][0] % len(edges)] + s["edge"][1]
    t0 = DAYS[s["day"]] + tod
    clock = VirtualClock(t0)
    sim = MountSimulator(SITE, clock, model=s["model"])
    m = _driver(sim, clock, s["model"], LocalTransport(sim, timeout_s=0.2))
    m.connect()
    t_from = run_scenario(s, clock, sim, m)
    smin, _ = check_truth(sim, SKIES[s["day"]], t_from)
    check_reported_state(m, sim)
    STATS["n"] += 1
    STATS["near"] += smin < CONE + 5.0                   # came within 5 deg of the cone's edge


def test_the_scenarios_did_approach_the_sun():
    """The property above is only worth something if many scenarios came close to the cone."""
    if STATS["n"] < 100:
        pytest.skip("run with the property test")
    print(f"scenarios: {STATS}")
    assert STATS["near"] >= 0.05 * STATS["n"], STATS


@pytest.mark.parametrize("s", [
    dict(day=2, tod=72000.0, override=True, model="lcsim-sim", start=(200.0, 40.0), kind="rates", near_sun=True, start_off=35.0, edge=None,
         az=0.0, el=0.0, off=35.0, pa=1.2, rates=(-1.2, 0.3), speed=0.1, mode="sidereal", duration=40.0),
    dict(day=1, tod=40000.0, override=True, model="lcsim-sim", start=(100.0, 50.0), kind="track_rates",
         near_sun=True, start_off=50.0, edge=None, az=0.0, el=0.0, off=45.0, pa=0.5, rates=(0.0, 0.0), speed=0.5, mode="sidereal",
         duration=40.0),
    dict(day=2, tod=48600.0, override=False, model="lcsim-sim", start=(250.0, 40.0), kind="mode", near_sun=False, start_off=40.0, edge=None,
         az=250.0, el=40.0, off=0.0, pa=0.0, rates=(0.0, 0.0), speed=0.1, mode="off", duration=60.0),
], ids=["rates-at-the-sun", "track-through-the-sun", "dawn"])
def test_a_few_scenarios_end_to_end_over_the_pty(s):
    t0 = DAYS[s["day"]] + s["tod"]
    clock = ScaledClock(t0, 40.0)
    with MountSimulator(SITE, clock, model=s["model"]) as sim:
        m = _driver(sim, clock, s["model"], Transport(sim.port, timeout_s=1.0, nak_backoff_s=0.01))
        try:
            m.connect()
            t_from = run_scenario(s, clock, sim, m)
            check_reported_state(m, sim)
        finally:
            m.close()
        check_truth(sim, SKIES[s["day"]], t_from)
