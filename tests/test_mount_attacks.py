"""Issue 10's five attacks, reproduced against the simulator (truth: its recorded pointing, astropy's Sun).

Each was first written against the driver as it was and failed; each now passes because the driver
refuses (or makes safe) what it used to let through. The simulator's own Sun rule is off here, so
the driver is the only guard.
"""
from __future__ import annotations

import math
import os
import signal
import threading
import time

import numpy as np
import pytest
from astropy.time import Time

from app.mount.errors import SafetyError
from app.mount.tracking import Prediction, SatelliteTracker
from test_mount_support import (NOON, SITE, STATION, FastSky, altaz_target, el_deg, motion_bytes, rig, sun_jnow,
                                sun_sep_deg)

pytestmark = pytest.mark.timeout(90)
CONE = 30.0


def _after(sim, t0):
    t, ra, dec = sim.trajectory_arrays()
    keep = t >= t0
    return t[keep], ra[keep], dec[keep]


def test_attack1_rates_through_the_sun_are_refused():
    """set_rates from 31 deg on one side of the Sun to 31 deg on the other (Sun override on):
    the end point of the look-ahead is outside the cone, the swept path is not."""
    with rig(start=NOON, scale=20.0) as (sim, m, clock):
        t = clock.now()
        sra, sdec = sun_jnow(t)
        dec0 = sdec + math.radians(15.0)
        a = math.acos((math.cos(math.radians(31.0)) - math.sin(dec0) * math.sin(sdec))
                      / (math.cos(dec0) * math.cos(sdec)))        # RA offset at which the sep is 31 deg
        assert el_deg(sra - a, dec0, t) > 20.0 and el_deg(sra + a, dec0, t + 30.0) > 20.0
        m.goto(sra - a, dec0, frame="jnow", override_sun=True)
        t0 = clock.now()
        rate = 2 * a / 30.0
        assert math.degrees(rate) < 2.0                          # within the controller's offsets
        mark = len(sim.rx)
        with pytest.raises(SafetyError) as e:
            m.set_rates(rate, 0.0, lookahead_s=30.0, override_sun=True)
        assert e.value.rule == "sun_exclusion" and "within" in str(e.value)
        assert motion_bytes(bytes(sim.rx[mark:])) == []
        clock.sleep(40.0)
        tt, ra, dec = _after(sim, t0)
        assert tt[-1] > t0 + 35.0
        assert sun_sep_deg(ra, dec, tt).min() > CONE


def test_attack2_rate_tracker_through_the_sun_clears_its_offsets():
    """A rates-mode track of an object that passes through the Sun: when the tracker is refused
    it must zero the :RR/:RD offsets, and the driver must report what the controller has."""
    with rig(start=NOON, scale=40.0) as (sim, m, clock):
        t0 = clock.now()
        sra, sdec = sun_jnow(t0)
        speed = math.radians(0.4)                                 # deg/s along RA at the Sun's Dec

        def fn(t):
            t = np.asarray(t, float)
            return sra - math.radians(60.0) / math.cos(sdec) + speed / math.cos(sdec) * (t - t0), \
                np.full(t.shape, sdec + math.radians(2.0))
        tr = SatelliteTracker(m, Prediction(fn, "jnow"), 1.0, update_s=1.0, override_sun=True)
        rep = tr.run(t0 + 200.0, mode="rates")
        clock.sleep(60.0)                                         # whatever the mount was left doing
        tt, ra, dec = _after(sim, t0 + 5.0)                       # after the first (allowed) slew
        assert sun_sep_deg(ra, dec, tt).min() > CONE
        assert rep.skipped                                        # the tracker was refused near the Sun
        assert m.rates == (sim.rate_ra, sim.rate_dec) == (0.0, 0.0)
        assert m.tracking_mode == sim.tracking


def test_attack3_dawn_secures_the_mount_off_the_suns_path():
    """A fixed (GEO-like) target where the Sun will be 3.8 h after sunrise, no override. Stopping
    and leaving the drive off there would let the Sun walk into the pointing; the driver must
    park or move to a resting pointing that the Sun's path misses for the next 24 h."""
    start = Time("2026-12-14T13:30:00").unix                      # Sun -5.9 deg; rises about 13:57
    t_sun = Time("2026-12-14T17:45:00").unix                      # 3.8 h after sunrise
    s_ra, s_dec = sun_jnow(t_sun)
    import astropy.units as u
    from astropy.coordinates import TETE, AltAz, SkyCoord
    tt = Time(t_sun, format="unix")
    s = SkyCoord(ra=s_ra * u.rad, dec=s_dec * u.rad, frame=TETE(obstime=tt, location=STATION.location)).transform_to(
        AltAz(obstime=tt, location=STATION.location, pressure=0 * u.hPa))
    az0, el0 = s.az.deg, s.alt.deg                                # fixed az/el on the Sun's path
    assert el0 > 20.0

    def fn(t):
        t = np.asarray(t, float)
        return np.full(t.shape, math.radians(az0)), np.full(t.shape, math.radians(el0))
    with rig(start=start, scale=300.0) as (sim, m, clock):
        rep = SatelliteTracker(m, Prediction(fn, "altaz"), 0.5, check_s=20.0).run(start + 3600.0)
        assert rep.stopped_by and "'sun_up'" in rep.stopped_by
        t_end = clock.now()
        assert not sim.slewing and (sim.parked or sim.tracking is None)   # at rest, drive off
        ha, dec = sim.ha, sim.dec
        tgrid = t_end + np.arange(0.0, 86400.0, 120.0)
        sky = FastSky(STATION.location, t_end, t_end + 86400.0)  # astropy's Sun and sidereal time
        ra_rest = sky.lst(tgrid) - ha                             # a resting mount is fixed in HA/Dec
        assert sun_sep_deg(ra_rest, np.full(tgrid.shape, dec), tgrid).min() > CONE
        assert el_deg(ra_rest[0], dec, tgrid[0]) >= STATION.constraints.min_elevation_deg
        tr, rra, rdec = _after(sim, start)
        assert sun_sep_deg(rra, rdec, tr).min() > CONE            # and the way there stayed clear


def test_attack4_target_is_checked_as_it_goes_onto_the_wire():
    """Low precision (RA 0.1 min, Dec 1 arcmin): a target 18 arcsec above the 15 deg limit whose
    encoded form lies below it must be refused by the driver, not by the controller."""
    with rig(scale=1.0, sim_kw=dict(high_precision=False), mount_kw=dict(high_precision=False)) as (sim, m, clock):
        assert m.proto.high_precision is False
        t = clock.now()
        az = np.arange(178.0, 182.0, 0.002)               # near the meridian: the elevation barely moves
        ra, dec = altaz_target(az, np.full(az.shape, 15.0 + 18.0 / 3600.0), t)
        ra_w = np.round(np.degrees(ra) / 15.0 * 600.0) / 600.0 * 15.0         # tenths of a minute of RA
        dec_w = np.round(np.degrees(dec) * 60.0) / 60.0                       # whole arcmin of Dec
        e = el_deg(np.radians(ra_w), np.radians(dec_w), t)
        i = int(np.argmin(e))
        best = (e[i], float(ra[i]), float(dec[i]))
        e_wire, ra, dec = best
        assert e_wire < 15.0 - 0.001                                  # the encoded target is below
        mark = len(sim.rx)
        with pytest.raises(SafetyError) as err:
            m.goto(ra, dec, frame="jnow")
        assert err.value.rule == "horizon" and "as encoded" in str(err.value)
        assert motion_bytes(bytes(sim.rx[mark:])) == []


def test_attack5_ctrl_c_during_cli_goto_stops_the_slew(tmp_path, capsys, monkeypatch):
    from app.cli import main
    from app.mount.clock import ScaledClock
    from app.mount.logs import close_night_logs
    from app.mount.simulator import MountSimulator
    clock = ScaledClock(Time("2026-12-14T06:00:00").unix, scale=1.0)
    monkeypatch.setattr("app.mount.mount.SystemClock", lambda: clock)
    with MountSimulator(SITE, clock, slew_rate_deg_s=2.0) as sim:
        timer = threading.Timer(1.0, lambda: os.kill(os.getpid(), signal.SIGINT))
        timer.start()
        t0 = time.monotonic()
        try:
            rc = main(["mount", "goto", "--port", sim.port, "--log-dir", str(tmp_path), "--timeout-s", "1",
                       "--az", "200", "--el", "30"])
        finally:
            timer.cancel()
            close_night_logs()
        err = capsys.readouterr().err
        assert time.monotonic() - t0 < 8.0
        assert rc == 130, err
        cmds = sim.sent_commands()
        assert ":MS#" in cmds and ":Q#" in cmds[cmds.index(":MS#"):]
        time.sleep(0.2)
        assert not sim.slewing                                        # truth: the mount stopped
        assert "stop (:Q#) sent" in err and "interrupted" in err
