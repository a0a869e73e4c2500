"""Shared rig for the mount tests: the POGS station, a scaled clock, the simulator on a pty and a driver.

No tests here; the other tests/test_mount_*.py import from it.
"""
from __future__ import annotations

import contextlib
import math

import numpy as np
from astropy.time import Time

from app.mount.clock import ScaledClock, VirtualClock
from app.mount.coords import Site
from app.mount.mount import Mount
from app.mount.safety import SafetyPolicy
from app.mount.simulator import MountSimulator
from app.mount.transport import LocalTransport, Transport
from station_config import load_station

STATION = load_station("POGS")
SITE = Site.from_station(STATION)
NIGHT = Time("2026-12-14T06:00:00").unix          # Sun at -74 deg at POGS
TWILIGHT = Time("2026-12-14T00:05:00").unix       # Sun at -2.4 deg, az 244 deg
NOON = Time("2026-12-13T19:00:00").unix           # Sun up
#: Commands that move the mount or set up a motion.
MOTION = (b":MS#", b":Sr", b":Sd", b":RR", b":RD", b":Te#", b":TQ#", b":TL#", b":TS#", b":CM#", b":hR#")


def motion_bytes(rx: bytes) -> list[bytes]:
    """The motion commands present in a byte log."""
    return [m for m in MOTION if m in rx]


@contextlib.contextmanager
def rig(start=NIGHT, scale=20.0, timeout_s=1.0, sim_kw=None, mount_kw=None, policy_kw=None, connect=True,
        virtual=False):
    """Simulator + connected Mount sharing one scaled clock (over the pty); closes both.
    ``virtual``: a VirtualClock and the in-process link instead (no real time: deterministic)."""
    clock = VirtualClock(start) if virtual else ScaledClock(start, scale)
    sim = MountSimulator(SITE, clock, **(sim_kw or {}))
    if not virtual:
        sim.start()
    policy = SafetyPolicy.from_station(STATION, **(policy_kw or {}))
    mkw = dict(model="auto", clock=clock, poll_s=0.01, slew_timeout_s=20.0,
               park_altaz_deg=(0.0, STATION.lat_deg))              # the simulator parks at the pole
    mkw.update(mount_kw or {})
    link = (LocalTransport(sim, timeout_s=timeout_s, nak_backoff_s=0.01) if virtual else
            Transport(sim.port, timeout_s=timeout_s, nak_backoff_s=0.01))
    m = Mount(link, policy, **mkw)
    try:
        if connect:
            m.connect()
        yield sim, m, clock
    finally:
        m.close()
        sim.stop()


def altaz_target(az_deg, el_deg, t):
    """JNow RA/Dec (rad) of az/el (deg) at sky time t, through the driver-independent astropy AltAz."""
    import astropy.units as u
    from astropy.coordinates import TETE, AltAz, SkyCoord
    tt = Time(t, format="unix")
    c = SkyCoord(az=az_deg * u.deg, alt=el_deg * u.deg,
                 frame=AltAz(obstime=tt, location=STATION.location, pressure=0 * u.hPa))
    j = c.transform_to(TETE(obstime=tt, location=STATION.location))
    return j.ra.rad, j.dec.rad


def wrap_diff(a, b):
    """a - b wrapped to [-pi, pi)."""
    return (np.asarray(a) - np.asarray(b) + math.pi) % (2 * math.pi) - math.pi


def sun_jnow(t):
    """Apparent (TETE, topocentric) RA/Dec of the Sun from astropy, rad; scalar or array t."""
    import astropy.units as u
    from astropy.coordinates import TETE, get_sun
    tt = Time(t, format="unix")
    s = get_sun(tt).transform_to(TETE(obstime=tt, location=STATION.location))
    return s.ra.to_value(u.rad), s.dec.to_value(u.rad)


def sun_sep_deg(ra, dec, t):
    """Separation (deg) of JNow direction(s) from astropy's Sun at time(s) t (Sun sampled at most
    every 10 minutes of the span and interpolated: it moves < 0.01 deg against the stars in that time)."""
    t = np.atleast_1d(np.asarray(t, float))
    ra, dec = np.broadcast_to(ra, t.shape), np.broadcast_to(dec, t.shape)
    nodes = np.linspace(t.min(), t.max(), max(2, int((t.max() - t.min()) / 600.0) + 2))
    sra, sdec = sun_jnow(nodes)
    sra = np.interp(t, nodes, np.unwrap(sra))
    sdec = np.interp(t, nodes, sdec)
    c = np.sin(dec) * np.sin(sdec) + np.cos(dec) * np.cos(sdec) * np.cos(ra - sra)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def el_deg(ra, dec, t):
    """Elevation (deg, no refraction) of a JNow direction at time t, through astropy's AltAz."""
    import astropy.units as u
    from astropy.coordinates import TETE, AltAz, SkyCoord
    tt = Time(t, format="unix")
    c = SkyCoord(ra=np.asarray(ra) * u.rad, dec=np.asarray(dec) * u.rad, frame=TETE(obstime=tt, location=STATION.location))
    return c.transform_to(AltAz(obstime=tt, location=STATION.location, pressure=0 * u.hPa)).alt.deg


class FastSky:
    """astropy truth for one site and span: the Sun (TETE) and the apparent sidereal time at 20-minute
    nodes, interpolated (the Sun moves < 0.02 deg against the stars in that time)."""

    def __init__(self, loc, t0, t1):
        from astropy.coordinates import TETE, get_sun
        self.loc, self.lat = loc, loc.lat.rad
        self.nodes = np.arange(t0 - 1200.0, t1 + 2400.0, 1200.0)
        tt = Time(self.nodes, format="unix")
        sun = get_sun(tt).transform_to(TETE(obstime=tt, location=loc))
        self.sra, self.sdec = np.unwrap(sun.ra.rad), sun.dec.rad
        self.lst_nodes = np.unwrap(tt.sidereal_time("apparent", longitude=loc.lon).rad)

    def sun(self, t):
        return np.interp(t, self.nodes, self.sra), np.interp(t, self.nodes, self.sdec)

    def lst(self, t):
        """Apparent sidereal time: astropy at the nodes, linear between them (nutation changes the
        equation of the equinoxes by < 1e-4 s in 20 minutes)."""
        return np.interp(t, self.nodes, self.lst_nodes)

    def el_deg(self, ra, dec, t):
        ha = self.lst(t) - ra
        return np.degrees(np.arcsin(np.sin(self.lat) * np.sin(dec) + np.cos(self.lat) * np.cos(dec) * np.cos(ha)))

    def sun_el_deg(self, t):
        return self.el_deg(*self.sun(t), t)
