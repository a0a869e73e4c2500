"""GEO and LEO tracking against the simulator: the object stays inside the field in every reported window.

Truth is independent of the driver: the object's JNow position comes from astropy (AltAz -> TETE) of the
synthetic track, the mount's from the simulator's recorded trajectory. The tracks run on the in-process
link with a virtual clock (``rig(virtual=True)``), so they do not depend on how busy the machine is.
"""
from __future__ import annotations

import math

import astropy.units as u
import numpy as np
import pytest
from astropy.coordinates import TETE, AltAz, SkyCoord
from astropy.time import Time

from app.mount.tracking import Prediction, SatelliteTracker
from test_mount_support import NIGHT, STATION, rig

pytestmark = pytest.mark.timeout(90)


def geo_track(t0, az0_deg=170.0, el0_deg=45.0, drift_deg_s=2e-4):
    """Nearly fixed in alt/az, drifting slowly in azimuth (an inclined GEO, exaggerated)."""
    def fn(t):
        t = np.asarray(t, float)
        return np.radians(az0_deg + drift_deg_s * (t - t0)), np.full(t.shape, math.radians(el0_deg))
    return fn


def leo_track(tc, az_deg=100.0, el_deg=60.0, dist_m=9.0e5, speed_m_s=7.5e3):
    """Straight-line flyby in the local ENU frame: closest approach at az/el, ``dist_m`` away, at ``tc``."""
    az, el = math.radians(az_deg), math.radians(el_deg)
    r0 = dist_m * np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])
    vdir = np.cross(r0 / dist_m, [0.0, 0.0, 1.0])
    vdir /= np.linalg.norm(vdir)

    def fn(t):
        r = r0[None, :] + (np.asarray(t, float) - tc)[:, None] * speed_m_s * vdir[None, :]
        return np.arctan2(r[:, 0], r[:, 1]) % (2 * math.pi), np.arctan2(r[:, 2], np.hypot(r[:, 0], r[:, 1]))
    return fn


def _truth_jnow(fn, t):
    tt = Time(t, format="unix")
    az, el = fn(t)
    c = SkyCoord(az=az * u.rad, alt=el * u.rad,
                 frame=AltAz(obstime=tt, location=STATION.location, pressure=0 * u.hPa))
    j = c.transform_to(TETE(obstime=tt, location=STATION.location))
    return j.ra.rad, j.dec.rad


def _check_windows(sim, fn, report, half_fov_deg, t_from, t_to, min_cover):
    assert report.windows, "no exposure window reported"
    tt, tra, tdec = sim.trajectory_arrays()
    samples = np.concatenate([np.linspace(w.start, w.end, 25) for w in report.windows])
    mra = np.interp(samples, tt, np.unwrap(tra)) % (2 * math.pi)
    mdec = np.interp(samples, tt, tdec)
    ora, odec = _truth_jnow(fn, samples)
    sep = SkyCoord(ra=mra * u.rad, dec=mdec * u.rad).separation(SkyCoord(ra=ora * u.rad, dec=odec * u.rad)).deg
    assert sep.max() < half_fov_deg, f"object {sep.max():.3f} deg off centre (half field {half_fov_deg})"
    assert all(a.end <= b.start for a, b in zip(report.windows, report.windows[1:])), "windows overlap"
    cover = sum(min(w.end, t_to) - max(w.start, t_from) for w in report.windows) / (t_to - t_from)
    assert cover <= 1.0 + 1e-9
    assert cover >= min_cover, f"windows cover {cover:.0%} of the pass"
    return cover, sep.max()


def test_geo_track_keeps_object_in_field():
    fov = 0.5
    with rig(start=NIGHT, virtual=True) as (sim, m, clock):
        t0 = clock.now()
        fn = geo_track(t0)
        seen = []
        tr = SatelliteTracker(m, Prediction(fn, "altaz"), fov, on_window=seen.append, check_s=30.0)
        assert tr.classify(t0, t0 + 1800) == "geo"
        rep = tr.run(t0 + 1800.0)
        assert rep.mode == "geo" and seen == rep.windows
        assert m.tracking_mode == "off"                      # the drive stands still under a GEO object
        assert rep.gotos >= 2                                # the drift made it re-point
        _check_windows(sim, fn, rep, fov / 2, rep.windows[0].start, t0 + 1800.0, 0.9)


def test_leo_leapfrog_keeps_object_in_field_in_every_window():
    fov = 1.0
    with rig(start=NIGHT, virtual=True) as (sim, m, clock):
        t0 = clock.now()
        fn = leo_track(t0 + 45.0)
        tr = SatelliteTracker(m, Prediction(fn, "altaz"), fov)
        assert tr.classify(t0, t0 + 90) == "moving"
        rep = tr.run(t0 + 90.0, mode="leapfrog")
        assert rep.mode == "leapfrog" and rep.gotos >= 5
        rr = [c for c in sim.sent_commands() if c.startswith((":RR", ":RD"))]
        assert all(float(c[3:-1]) == 0.0 for c in rr)           # only the zeroing at connect
        _check_windows(sim, fn, rep, fov / 2, t0, t0 + 90.0, 0.25)


def test_leo_rate_tracking_keeps_object_in_field():
    fov = 1.0
    with rig(start=NIGHT, virtual=True) as (sim, m, clock):
        t0 = clock.now()
        fn = leo_track(t0 + 40.0)
        tr = SatelliteTracker(m, Prediction(fn, "altaz"), fov, update_s=0.5)
        rep = tr.run(t0 + 80.0)                             # auto: the simulator offers custom rates
        assert rep.mode == "rates" and rep.rate_updates > 20
        _check_windows(sim, fn, rep, fov / 2, rep.windows[0].start, t0 + 80.0, 0.7)
        assert m.tracking_mode == "sidereal"


def test_geo_on_a_mount_without_tracking_off_repoints_against_drift():
    fov = 0.5
    with rig(start=NIGHT, virtual=True, sim_kw=dict(model="lx200-classic", drift_arcsec_s=0.5)) as (sim, m, clock):
        t0 = clock.now()
        fn = geo_track(t0, drift_deg_s=0.0)
        rep = SatelliteTracker(m, Prediction(fn, "altaz"), fov, check_s=10.0).run(t0 + 1200.0)
        assert rep.mode == "geo" and m.tracking_mode == "sidereal"
        assert rep.gotos > 10                              # sidereal drive under a GEO object: re-point often
        assert not any(c in (":Td#", ":RR", ":RD") for c in sim.sent_commands())
        _check_windows(sim, fn, rep, fov / 2, rep.windows[0].start, t0 + 1200.0, 0.6)


def test_dawn_during_a_geo_track_secures_the_mount_before_sunrise_and_says_why():
    from astropy.time import Time as T
    from test_mount_support import sun_jnow, el_deg
    start = T("2026-12-14T13:45:00").unix                 # Sun at -3 deg, rising at about 13:57
    grid = start + np.arange(0.0, 1800.0, 10.0)
    rise = grid[np.argmax(el_deg(*sun_jnow(grid), grid) > -0.833)]     # astropy: upper limb at the horizon
    with rig(start=start, scale=300.0) as (sim, m, clock):
        fn = geo_track(start, az0_deg=250.0, el0_deg=40.0, drift_deg_s=0.0)
        rep = SatelliteTracker(m, Prediction(fn, "altaz"), 0.5, check_s=20.0).run(start + 1800.0)
        assert rep.stopped_by and "'sun_up'" in rep.stopped_by and "rises within" in rep.stopped_by
        t_stop = rep.windows[-1].end
        assert rise - m.dawn_lead_s - 60.0 < t_stop < rise      # secured before sunrise, not long before
        assert sim.parked and not sim.slewing and sim.tracking is None   # truth: parked, drive off
        assert "parked at az 0.0 deg" in rep.stopped_by
        n = len(sim.rx)
        ra, dec = m.where_am_i().ra, m.where_am_i().dec
        with pytest.raises(Exception, match="'parked'"):
            m.goto(ra, dec - 0.1, frame="jnow")
        assert b":MS#" not in sim.rx[n:]


def test_leapfrog_on_a_real_leo_pass_from_a_tle():
    from astropy.time import Time as T

    from app.mount.tracking import prediction_from_tle
    from lcsim_core.frames import topocentric
    from lcsim_core.orbit import Catalog, propagate
    from lcsim_core.paths import TLE_DIR
    cat = Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle").select(["NOAA 18"])
    tc = T("2024-06-17T05:09:10").unix                    # culmination at 71 deg, Sun at -27 deg
    pred = prediction_from_tle(cat, STATION.location, tc - 60.0, tc + 60.0, step_s=2.0)

    def truth_altaz(t):                                    # SGP4 + frames, independent of the driver
        tt = T(np.asarray(t, float), format="unix")
        topo = topocentric(propagate(cat, tt, interp_tol_m=None).r_gcrs_m[0], tt, STATION.location)
        return topo.az_rad, topo.el_rad

    fov = 1.0
    with rig(start=tc - 45.0, virtual=True) as (sim, m, clock):
        t0 = clock.now()
        rep = SatelliteTracker(m, pred, fov).run(t0 + 90.0, mode="leapfrog")
        assert rep.gotos >= 5 and rep.stopped_by is None
        _check_windows(sim, truth_altaz, rep, fov / 2, t0, t0 + 90.0, 0.2)


def test_geo_on_a_mount_with_rates_but_no_tracking_off_tracks_at_the_apparent_rate():
    fov = 0.5
    with rig(start=NIGHT, virtual=True, sim_kw=dict(model="10micron")) as (sim, m, clock):
        t0 = clock.now()
        fn = geo_track(t0, drift_deg_s=0.0)
        rep = SatelliteTracker(m, Prediction(fn, "altaz"), fov, check_s=30.0).run(t0 + 1200.0)
        assert m.caps.model == "10micron" and rep.mode == "geo"
        rr = [c for c in sim.sent_commands() if c.startswith(":RR") and float(c[3:-1]) != 0.0]
        assert rr and abs(float(rr[0][3:-1]) - 1.0) < 0.01   # RA grows 1 s per sidereal s: Earth-fixed
        assert ":Td#" not in sim.sent_commands()
        assert rep.gotos <= 2                              # held by the rates, no re-pointing needed
        _check_windows(sim, fn, rep, fov / 2, rep.windows[0].start, t0 + 1200.0, 0.9)


def test_prediction_from_a_failing_tle_is_a_clear_input_error():
    from astropy.time import Time as T

    from app.mount.tracking import prediction_from_tle
    from lcsim_core.errors import InputError
    from lcsim_core.orbit import Catalog, _checksum
    l1 = "1 99999U 24001A   24169.50000000  .01000000  00000+0  50000-2 0  999"     # decays within days
    l2 = "2 99999  51.6000 100.0000 0005000  90.0000 270.0000 16.20000000 1000"
    cat = Catalog.from_text(f"DECAYING\n{l1}{_checksum(l1)}\n{l2}{_checksum(l2)}\n")
    t0 = T("2024-06-27T04:00:00").unix
    with pytest.raises(InputError, match="field 'tle': SGP4 fails for DECAYING .*code 1"):
        prediction_from_tle(cat, STATION.location, t0, t0 + 60.0)
