"""Each safety rule, attacked; the simulator's byte log proves nothing forbidden reached the wire."""
from __future__ import annotations

import math
import threading
import time

import astropy.units as u
import numpy as np
import pytest
from astropy.coordinates import AltAz, SkyCoord, TETE, get_sun
from astropy.time import Time

from app.mount.clock import ScaledClock
from app.mount.errors import MountFault, SafetyError
from app.mount.mount import MountState
from app.mount.protocol import LX200
from app.mount.safety import SafetyPolicy, slew_path
from app.mount.simulator import MountSimulator
from app.mount.transport import Transport
from test_mount_support import NOON, SITE, STATION, TWILIGHT, altaz_target, motion_bytes, rig

pytestmark = pytest.mark.timeout(60)


def _sun_sep_deg(ra, dec, t):
    """Independent truth: astropy separation of a JNow direction from the Sun."""
    tt = Time(t, format="unix")
    frame = TETE(obstime=tt, location=STATION.location)
    sun = get_sun(tt).transform_to(frame)
    return SkyCoord(ra=np.atleast_1d(ra) * u.rad, dec=np.atleast_1d(dec) * u.rad, frame=frame).separation(sun).deg


def _el_deg(ra, dec, t):
    tt = Time(t, format="unix")
    c = SkyCoord(ra=ra * u.rad, dec=dec * u.rad, frame=TETE(obstime=tt, location=STATION.location))
    return c.transform_to(AltAz(obstime=tt, location=STATION.location, pressure=0 * u.hPa)).alt.deg


def _refused(m, sim, rule, fn, *a, **kw):
    mark = len(sim.rx)
    with pytest.raises(SafetyError) as e:
        fn(*a, **kw)
    assert e.value.rule == rule and f"'{rule}'" in str(e.value)
    assert motion_bytes(bytes(sim.rx[mark:])) == [], "a forbidden command reached the wire"
    return e.value


def test_below_horizon_and_mask():
    mask = lambda az: np.where(np.abs(np.degrees(az) - 90.0) < 15.0, math.radians(40.0), 0.0)  # noqa: E731
    with rig(policy_kw=dict(horizon_mask=mask)) as (sim, m, clock):
        t = clock.now()
        ra, dec = altaz_target(200.0, 10.0, t)
        assert _el_deg(ra, dec, t) < 15.0
        _refused(m, sim, "horizon", m.goto, ra, dec, frame="jnow")
        _refused(m, sim, "horizon", m.goto_altaz, math.radians(300.0), math.radians(14.5))
        ra, dec = altaz_target(90.0, 30.0, clock.now())        # above 15 deg but behind the mask
        _refused(m, sim, "horizon", m.goto, ra, dec, frame="jnow")
        ra, dec = altaz_target(200.0, 30.0, clock.now())       # same height, open sky: allowed
        m.goto(ra, dec, frame="jnow")
        assert b":MS#" in sim.rx
        assert any(c.startswith(":Sh15") for c in sim.sent_commands())   # limit also given to the controller


def test_inside_sun_cone_at_twilight():
    with rig(start=TWILIGHT) as (sim, m, clock):
        t = clock.now()
        saz, sel = m.safety.sun_altaz(t)
        assert -5 < math.degrees(sel) < -0.9                  # Sun down, so only the cone can refuse
        ra, dec = altaz_target(math.degrees(saz), 18.0, t)
        assert _sun_sep_deg(ra, dec, t)[0] < 30.0
        _refused(m, sim, "sun_exclusion", m.goto, ra, dec, frame="jnow")
        ra, dec = altaz_target(math.degrees(saz) + 100.0, 40.0, clock.now())
        assert _sun_sep_deg(ra, dec, clock.now())[0] > 30.0
        m.goto(ra, dec, frame="jnow")


def test_no_motion_with_sun_up_unless_override():
    with rig(start=NOON) as (sim, m, clock):
        t = clock.now()
        ra, dec = altaz_target(0.0, 40.0, t)                    # north, far from the noon Sun
        assert _sun_sep_deg(ra, dec, t)[0] > 60.0
        _refused(m, sim, "sun_up", m.goto, ra, dec, frame="jnow")
        _refused(m, sim, "sun_up", m.set_tracking, "sidereal")
        _refused(m, sim, "sun_up", m.set_rates, 1e-4, 0.0)
        saz, sel = m.safety.sun_altaz(clock.now())
        near = altaz_target(math.degrees(saz), math.degrees(sel) + 10.0, clock.now())
        _refused(m, sim, "sun_exclusion", m.goto, *near, frame="jnow", override_sun=True)
        m.goto(ra, dec, frame="jnow", override_sun=True)      # operator override: allowed
        assert b":MS#" in sim.rx
        # parking is allowed with the Sun up; unparking starts the drive (:hR#), so it is motion
        m.park()
        assert m.state == MountState.PARKED
        _refused(m, sim, "sun_up", m.unpark)
        assert sim.parked and m.state == MountState.PARKED
        m.unpark(override_sun=True)
        assert not sim.parked and m.state == MountState.TRACKING


def _path_pair(policy, t, start):
    """The allowed start/end pair, reachable from ``start``, whose slew path goes deepest into the Sun cone."""
    cands = []
    for az in np.arange(150.0, 350.0, 10.0):
        for el in (20.0, 25.0, 30.0):
            ra, dec = altaz_target(az, el, t)
            try:
                policy.check_target(ra, dec, t + 60.0)
                policy.check_path(start, (ra, dec), t, math.radians(5.0))
            except SafetyError:
                continue
            cands.append((ra, dec))
    best = (np.inf, None)
    for a in cands:
        for b in cands:
            pt, pra, pdec = slew_path(a, b, t, SITE, math.radians(5.0))
            s = float(np.min(policy.sun_separation(pra, pdec, pt)))
            best = min(best, (s, (a, b)), key=lambda x: x[0])
    assert math.degrees(best[0]) < 25.0, "no pair found whose path crosses the cone"
    return best[1]


def test_slew_path_through_sun_cone_is_refused_and_the_path_model_matches_the_mount():
    with rig(start=TWILIGHT, scale=40.0) as (sim, m, clock):
        p0 = m.where_am_i()
        a, b = _path_pair(m.safety, clock.now(), (p0.ra, p0.dec))
        m.goto(*a, frame="jnow")
        e = _refused(m, sim, "slew_path", m.goto, *b, frame="jnow")
        assert "from the Sun" in str(e)
    # truth: let a bare simulator (no driver, no rules) fly that slew and look at where it went
    clock = ScaledClock(TWILIGHT + 60.0, 40.0)
    with MountSimulator(SITE, clock) as sim:
        tr = Transport(sim.port, timeout_s=1.0)
        tr.open()
        lx = LX200(tr)
        for target in (a, b):
            lx.set_target(*target)
            t_start = clock.now()
            start = (sim.position()[1], sim.position()[2])
            lx.slew()
            while lx.slewing():
                time.sleep(0.01)
        tr.close()
        t, ra, dec = sim.trajectory_arrays()
    sel = t >= t_start
    assert _sun_sep_deg(ra[sel], dec[sel], t_start).min() < 30.0     # the mount really crosses the cone
    pt, pra, pdec = slew_path(start, b, t_start, SITE, math.radians(5.0))
    # the predicted path has the flown one's shape: every predicted point lies on the flown track
    f = np.linspace(0, 1, 20, endpoint=False)                 # densify between the simulator's samples
    ura = np.unwrap(ra[sel])
    dra = (ura[:-1, None] + np.diff(ura)[:, None] * f).ravel()
    ddec = (dec[sel][:-1, None] + np.diff(dec[sel])[:, None] * f).ravel()
    flown = SkyCoord(ra=dra * u.rad, dec=ddec * u.rad)
    pred = SkyCoord(ra=pra * u.rad, dec=pdec * u.rad)
    _, d2d, _ = pred.match_to_catalog_sky(flown)
    assert d2d.deg.max() < 0.25                       # vs a 30 deg cone
    # and the same duration (to the simulator's tick, 0.2 s of sky time here)
    moving = np.flatnonzero(np.hypot(np.diff(ra[sel]), np.diff(dec[sel])) > 1e-6)
    flown_s = t[sel][moving[-1] + 1] - t[sel][moving[0]]
    assert abs(flown_s - (pt[-1] - pt[0])) < 1.0


def test_repeated_protocol_errors_fault_and_lock_out_motion():
    with rig(timeout_s=0.2) as (sim, m, clock):
        sim.inject("timeout", 3)
        t0 = time.monotonic()
        with pytest.raises(MountFault, match="3 consecutive protocol errors"):
            m.where_am_i()
        assert time.monotonic() - t0 < 3 * 0.2 + 1.0          # never longer than the timeouts
        assert m.state == MountState.FAULT
        ra, dec = altaz_target(200.0, 40.0, clock.now())
        _refused(m, sim, "fault", m.goto, ra, dec, frame="jnow")
        _refused(m, sim, "fault", m.park)
        m.clear_fault()
        m.goto(ra, dec, frame="jnow")
        assert m.state == MountState.TRACKING


def test_lost_heartbeat_stops_and_parks():
    with rig(mount_kw=dict(watchdog_s=0.3), scale=20.0) as (sim, m, clock):
        ra, dec = altaz_target(120.0, 30.0, clock.now())
        m.heartbeat()
        m.goto(ra, dec, frame="jnow", wait=False)
        for _ in range(5):
            time.sleep(0.05)
            m.heartbeat()
        last_beat = time.monotonic()
        assert not m.watchdog_tripped
        n, n_rx = len(sim.commands), len(sim.rx_log)
        t0 = time.monotonic()
        while not sim.parked and time.monotonic() - t0 < 10.0:    # controller silent from here on
            time.sleep(0.02)
        assert sim.parked and m.watchdog_tripped
        cmds = sim.sent_commands(n)
        assert ":Q#" in cmds and ":hP#" in cmds and cmds.index(":Q#") < cmds.index(":hP#")
        t_stop = next(t for t, b in sim.rx_log[n_rx:] if b":Q#" in b)    # when the stop reached the wire
        assert 0.3 <= t_stop - last_beat < 0.3 + 1.0
        t1 = time.monotonic()
        while m.state != MountState.PARKED and time.monotonic() - t1 < 5.0:
            time.sleep(0.02)
        assert m.state == MountState.PARKED
        _refused(m, sim, "watchdog", m.goto, ra, dec, frame="jnow")
        with pytest.raises(SafetyError, match="watchdog"):
            m.unpark()                                         # no heartbeat yet
        beating = threading.Event()

        def beat():                                            # the controller is back
            while not beating.wait(0.05):
                m.heartbeat()

        th = threading.Thread(target=beat, daemon=True)
        m.heartbeat()
        th.start()
        try:
            m.unpark()
            ra, dec = altaz_target(120.0, 30.0, clock.now())
            m.goto(ra, dec, frame="jnow")
            assert m.state == MountState.TRACKING and not m.watchdog_tripped
        finally:
            beating.set()
            th.join(2)


def test_policy_from_station_uses_its_limits():
    p = SafetyPolicy.from_station(STATION)
    assert math.degrees(p.min_elevation) == pytest.approx(STATION.constraints.min_elevation_deg)
    assert math.degrees(p.sun_exclusion) == pytest.approx(STATION.mount.sun_exclusion_deg)


def test_moon_cone_is_a_warning_not_a_refusal(caplog):
    import logging
    from astropy.coordinates import get_body
    with caplog.at_level(logging.WARNING, logger="lcsim.mount"), rig(start=TWILIGHT) as (sim, m, clock):
        t = clock.now()
        tt = Time(t, format="unix")
        moon = get_body("moon", tt, STATION.location).transform_to(
            AltAz(obstime=tt, location=STATION.location, pressure=0 * u.hPa))
        ra, dec = altaz_target(moon.az.deg, moon.alt.deg + 10.0, t)     # 10 deg above the Moon
        p = m.goto(ra, dec, frame="jnow")
        assert any("Moon" in w for w in p.warnings)
        assert any("from the Moon" in r.getMessage() for r in caplog.records)
        ra, dec = altaz_target(moon.az.deg + 180.0, 45.0, clock.now())  # far from it: no warning
        assert m.goto(ra, dec, frame="jnow").warnings == ()


def test_altaz_mount_path_moves_in_azimuth_the_short_way():
    t = TWILIGHT
    a = altaz_target(350.0, 30.0, t)
    b = altaz_target(40.0, 30.0, t)                        # 50 deg through North, not 310 the long way
    pt, pra, pdec = slew_path(a, b, t, SITE, math.radians(5.0), mount_type="altaz")
    tt = Time(pt, format="unix")
    aa = SkyCoord(ra=pra * u.rad, dec=pdec * u.rad, frame=TETE(obstime=tt, location=STATION.location)).transform_to(
        AltAz(obstime=tt, location=STATION.location, pressure=0 * u.hPa))
    assert np.all(np.abs(aa.alt.deg - 30.0) < 0.01)         # elevation axis never moves
    daz = (aa.az.deg - 350.0 + 180.0) % 360.0 - 180.0
    assert np.all(np.diff(daz) > 0) and abs(daz[-1] - 50.0) < 0.01
    assert abs(pt[-1] - pt[0] - 10.0) < 0.01                 # 50 deg at 5 deg/s


def test_slew_path_between_samples_cannot_enter_the_sun_cone():
    """With coarse sampling (10 deg steps) a path whose samples all clear the cone can still cut
    into it between them; the half-gap margin refuses it. Truth: the same path sampled at 0.05 deg."""
    coarse = SafetyPolicy.from_station(STATION, path_step_deg=10.0)
    t = TWILIGHT
    rate = math.radians(5.0)
    found = None
    targets = [altaz_target(az, el, t) for az in np.arange(150.0, 350.0, 5.0) for el in (20.0, 30.0, 40.0)]
    for a in targets:
        for b in targets:
            pt, pra, pdec = slew_path(a, b, t, SITE, rate, step_rad=math.radians(10.0))
            samples_clear = np.min(coarse.sun_separation(pra, pdec, pt)) >= coarse.sun_exclusion
            dt, dra, ddec = slew_path(a, b, t, SITE, rate, step_rad=math.radians(0.05))
            true_min = float(np.min(coarse.sun_separation(dra, ddec, dt)))
            if samples_clear and true_min < coarse.sun_exclusion:
                found = (a, b, true_min)
                break
        if found:
            break
    assert found, "no path found that dips into the cone between coarse samples"
    a, b, true_min = found
    with pytest.raises(SafetyError) as e:
        coarse.check_path(a, b, t, rate)
    assert e.value.rule == "slew_path"
