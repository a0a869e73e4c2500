"""Goto, readback and the JNow conversion against astropy, with the simulator on a pty."""
from __future__ import annotations

import math

import astropy.units as u
import erfa
import numpy as np
import pytest
from astropy.coordinates import ITRS, TETE, AltAz, SkyCoord
from astropy.time import Time

from app.mount.coords import gcrs_dir_to_jnow, icrs_to_jnow
from app.mount.mount import MountState
from test_mount_support import NIGHT, SITE, STATION, rig, wrap_diff

pytestmark = pytest.mark.timeout(60)

RA_S = math.pi / 43200.0            # one second of RA, rad
ARCSEC = math.radians(1 / 3600)


def _star(az_deg, el_deg, t):
    """ICRS coordinates of whatever star is at az/el at time t (astropy)."""
    tt = Time(t, format="unix")
    c = SkyCoord(az=az_deg * u.deg, alt=el_deg * u.deg,
                 frame=AltAz(obstime=tt, location=STATION.location, pressure=0 * u.hPa)).icrs
    return c.ra.rad, c.dec.rad


@pytest.mark.parametrize("high, ra_tol_s, dec_tol_as", [(True, 1.0, 1.0), (False, 6.0, 60.0)])
def test_goto_star_readback_matches_astropy(high, ra_tol_s, dec_tol_as):
    with rig(sim_kw=dict(pointing_error_arcsec=0.5, high_precision=not high),
             mount_kw=dict(high_precision=high)) as (sim, m, clock):
        assert m.proto.high_precision is high
        assert sim.sent_commands().count(":U#") == 1            # toggled once, and verified
        for az, el in [(120.0, 55.0), (250.0, 35.0), (10.0, 70.0)]:
            ra, dec = _star(az, el, clock.now())
            p = m.goto(ra, dec, frame="icrs")
            assert m.state == MountState.TRACKING
            tt = Time(p.t_unix, format="unix")
            truth = SkyCoord(ra=ra * u.rad, dec=dec * u.rad).transform_to(
                TETE(obstime=tt, location=STATION.location))
            sim_tol = 0.5 * ARCSEC
            assert abs(wrap_diff(p.ra, truth.ra.rad)) <= ra_tol_s * RA_S + sim_tol / math.cos(dec)
            assert abs(p.dec - truth.dec.rad) <= dec_tol_as * ARCSEC + sim_tol
            # the simulator's true pointing: within its tolerance plus the target's rounding
            _, sra, sdec = sim.position()
            assert abs(wrap_diff(sra, truth.ra.rad)) <= ra_tol_s / 2 * RA_S + sim_tol / math.cos(dec) * 1.01
            assert abs(sdec - truth.dec.rad) <= dec_tol_as / 2 * ARCSEC + sim_tol * 1.01
            # az/el from the driver vs astropy AltAz of the same star
            aa = SkyCoord(ra=ra * u.rad, dec=dec * u.rad).transform_to(
                AltAz(obstime=tt, location=STATION.location, pressure=0 * u.hPa))
            sep = math.degrees(math.acos(min(1.0, math.sin(p.el) * math.sin(aa.alt.rad) + math.cos(p.el)
                                             * math.cos(aa.alt.rad) * math.cos(p.az - aa.az.rad)))) * 3600
            assert sep <= (ra_tol_s * 15 + dec_tol_as) + 2.0


def test_tete_is_equinox_based_not_cio():
    """JNow = CIRS RA shifted by the equation of the origins (ERFA), not CIRS itself."""
    t = Time(NIGHT, format="unix")
    ra, dec = math.radians(83.6), math.radians(22.0)
    jra, jdec = icrs_to_jnow(ra, dec, NIGHT, SITE)
    tt = t.tt
    ri, di, eo = erfa.atci13(ra, dec, 0, 0, 0, 0, tt.jd1, tt.jd2)     # ICRS -> CIRS (geocentric)
    ra_eq = (ri - eo) % (2 * math.pi)
    assert abs(wrap_diff(jra, ra_eq)) < 2 * ARCSEC            # topocentric vs geocentric: diurnal aberration
    assert abs(jdec - di) < 2 * ARCSEC
    assert abs(math.degrees(eo)) * 60 > 5                    # CIRS would be minutes of arc off


def test_gcrs_direction_to_jnow_matches_astropy_topocentric():
    """A satellite direction (GCRS axes) -> JNow, checked through astropy's ITRS -> TETE rotation.

    (astropy's geocentric GCRS/ITRS -> TETE(location) route adds an aberration meant for
    distant sources, ~10" for a satellite; topocentric ITRS -> TETE is a pure rotation.)
    """
    t = Time(NIGHT + np.arange(3) * 600.0, format="unix")
    rng = np.random.default_rng(3)
    rel_gcrs = rng.normal(size=(3, 3)) * 7.0e6                   # station -> object, GCRS axes, m
    ra = np.arctan2(rel_gcrs[:, 1], rel_gcrs[:, 0])
    dec = np.arctan2(rel_gcrs[:, 2], np.hypot(rel_gcrs[:, 0], rel_gcrs[:, 1]))
    jra, jdec = gcrs_dir_to_jnow(ra, dec, t.unix)
    c2t = erfa.c2t06a(t.tt.jd1, t.tt.jd2, t.ut1.jd1, t.ut1.jd2, 0.0, 0.0)    # GCRS -> ITRS (no polar motion)
    rel_itrs = np.einsum("nij,nj->ni", c2t, rel_gcrs)
    itrs = SkyCoord(x=rel_itrs[:, 0], y=rel_itrs[:, 1], z=rel_itrs[:, 2], unit="m",
                    representation_type="cartesian", frame=ITRS(obstime=t, location=STATION.location))
    tete = itrs.transform_to(TETE(obstime=t, location=STATION.location))
    # polar motion (ignored here, applied by astropy) is < 0.5"
    assert np.all(np.abs(wrap_diff(jra, tete.ra.rad)) * np.cos(jdec) < 0.5 * ARCSEC)
    assert np.all(np.abs(jdec - tete.dec.rad) < 0.5 * ARCSEC)


def test_goto_altaz_lands_on_the_requested_az_el():
    with rig() as (sim, m, clock):
        p = m.goto_altaz(math.radians(200.0), math.radians(45.0))
        tt = Time(p.t_unix, format="unix")
        c = SkyCoord(ra=p.ra * u.rad, dec=p.dec * u.rad,
                     frame=TETE(obstime=tt, location=STATION.location)).transform_to(
            AltAz(obstime=tt, location=STATION.location, pressure=0 * u.hPa))
        # the target is where az/el will be when the slew ends; readback a moment later: a few arcmin
        assert abs(c.az.deg - 200.0) * math.cos(math.radians(45)) < 0.1
        assert abs(c.alt.deg - 45.0) < 0.1


def test_new_goto_aborts_the_slew_in_progress_and_sync_park_unpark():
    with rig(scale=20.0) as (sim, m, clock):
        ra1, dec1 = _star(100.0, 40.0, clock.now())
        ra2, dec2 = _star(260.0, 40.0, clock.now())
        m.goto(ra1, dec1, wait=False)
        assert m.state == MountState.SLEWING
        n = len(sim.commands)
        m.goto(ra2, dec2, wait=True)
        cmds = sim.sent_commands(n)
        assert cmds.index(":Q#") < cmds.index(":MS#")         # abort before the new goto
        # sync moves the controller's idea of position, not the mount
        p0 = m.where_am_i()
        p = m.sync(p0.ra + math.radians(0.5), p0.dec, frame="jnow")
        assert abs(wrap_diff(p.ra, p0.ra + math.radians(0.5))) < 2 * RA_S
        m.park()
        assert m.state == MountState.PARKED and sim.parked
        assert abs(sim.position()[2] - math.pi / 2) < 1e-6    # the simulator's park: the pole
        m.unpark()
        assert m.state == MountState.TRACKING and not sim.parked


def test_model_without_optional_commands_is_identified_and_not_sent_them():
    with rig(sim_kw=dict(model="lx200-classic")) as (sim, m, clock):
        assert m.caps.model == "lx200-classic"
        with pytest.raises(Exception, match="no command to turn tracking off"):
            m.set_tracking("off")
        assert not any(c in (":Td#", ":Te#") for c in sim.sent_commands())


def test_inverse_conversions_round_trip():
    from app.mount.coords import jnow_to_gcrs_dir, jnow_to_icrs
    rng = np.random.default_rng(7)
    ra = rng.uniform(0, 2 * math.pi, 5)
    dec = np.arcsin(rng.uniform(-1, 1, 5))
    r2, d2 = jnow_to_gcrs_dir(*gcrs_dir_to_jnow(ra, dec, NIGHT), NIGHT)
    assert np.all(np.abs(wrap_diff(r2, ra)) * np.cos(dec) < 1e-10) and np.all(np.abs(d2 - dec) < 1e-10)
    r3, d3 = jnow_to_icrs(*icrs_to_jnow(ra, dec, NIGHT, SITE), NIGHT, SITE)
    assert np.all(np.abs(wrap_diff(r3, ra)) * np.cos(dec) < 1e-3 * ARCSEC)
    assert np.all(np.abs(d3 - dec) < 1e-3 * ARCSEC)


def test_tracking_modes_rate_read_and_controller_limits():
    from app.mount.errors import MountRefused
    with rig() as (sim, m, clock):
        for mode, hz in (("lunar", 57.9), ("solar", 60.0), ("sidereal", 60.1)):
            m.set_tracking(mode)
            assert sim.tracking == mode and m.proto.tracking_rate_hz() == hz
        m.set_tracking("off")
        assert sim.tracking is None and m.proto.tracking_rate_hz() == 0.0 and m.state == MountState.IDLE
        m.set_tracking("sidereal")
        # the controller's own limits (tighter than the driver's here) answer :MS# with 1 / 2
        sim.lower_limit, sim.upper_limit = math.radians(40.0), math.radians(80.0)
        for el, why in ((30.0, "below its horizon limit"), (85.0, "above its upper limit")):
            ra, dec = _star(180.0, el, clock.now())
            with pytest.raises(MountRefused, match=why):
                m.goto(ra, dec)
            assert not sim.slewing


def test_stop_from_another_thread_ends_the_wait_without_error():
    import threading
    import time
    with rig(scale=5.0) as (sim, m, clock):
        ra, dec = _star(200.0, 30.0, clock.now())
        threading.Timer(0.2, m.stop).start()
        t0 = time.monotonic()
        p = m.goto(ra, dec)                                  # long slew, interrupted
        assert time.monotonic() - t0 < 2.0
        assert m.state == MountState.TRACKING and not sim.slewing
        assert abs(p.dec - dec) > math.radians(1.0)          # it really stopped short


def test_driver_refuses_directions_that_are_not_directions():
    """The driver (not only the CLI) rejects |el| or |dec| > 90 deg and non-finite angles before
    anything reaches the wire: el 100 deg would otherwise be el 80 deg on the opposite azimuth."""
    from lcsim_core.errors import InputError
    from test_mount_support import motion_bytes
    with rig() as (sim, m, clock):
        mark = len(sim.rx)
        for call, args in ((m.goto_altaz, (math.radians(10.0), math.radians(100.0))),
                           (m.goto_altaz, (float("nan"), math.radians(45.0))),
                           (m.goto, (1.0, math.radians(-95.0))),
                           (m.goto_jnow, (float("inf"), 0.3)),
                           (m.sync, (1.0, math.radians(91.0)))):
            with pytest.raises(InputError, match="outside \\[-90, 90\\]|not a finite"):
                call(*args)
        assert motion_bytes(bytes(sim.rx[mark:])) == []
        assert m.state == MountState.TRACKING
