"""The dawn procedure at several latitudes and seasons, with the mount left on and off the Sun's path.

A zenith park is not automatically safe (in the tropics, or at mid latitudes in summer, the Sun passes
within the cone of the zenith): the driver must then move to a resting pointing instead. Truth: the
simulator's resting state (fixed hour angle and declination with the drive off, or parked) against
astropy's Sun over the following 24 h, and its recorded pointing on the way there. In-process link and
a virtual clock: each case runs in about a second.
"""
from __future__ import annotations

import math

import astropy.units as u
import numpy as np
import pytest
from astropy.coordinates import AltAz, EarthLocation, get_sun
from astropy.time import Time

from app.mount.clock import VirtualClock
from app.mount.coords import Site
from app.mount.errors import SafetyError
from app.mount.mount import Mount
from app.mount.safety import SafetyPolicy
from app.mount.simulator import MountSimulator
from app.mount.transport import LocalTransport
from test_mount_support import FastSky

pytestmark = pytest.mark.timeout(120)
CONE, LIMIT = 30.0, 15.0


def _loc(lat):
    return EarthLocation.from_geodetic(0.0 * u.deg, lat * u.deg, 0.0 * u.m)


def _sep_deg(ra, dec, sra, sdec):
    c = np.sin(dec) * np.sin(sdec) + np.cos(dec) * np.cos(sdec) * np.cos(ra - sra)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def test_the_tests_fast_sky_agrees_with_astropy_altaz():
    loc = _loc(-45.0)
    t = Time("2026-06-21T00:00:00").unix + np.arange(0.0, 86400.0, 3600.0)
    sky = FastSky(loc, t[0], t[-1])
    tt = Time(t, format="unix")
    aa = get_sun(tt).transform_to(AltAz(obstime=tt, location=loc, pressure=0 * u.hPa))
    assert np.max(np.abs(sky.sun_el_deg(t) - aa.alt.deg)) < 0.01


def _sunrise(sky, t0):
    t = t0 + np.arange(0.0, 86400.0 * 1.5, 20.0)
    alt = sky.sun_el_deg(t)
    return float(t[np.flatnonzero((alt[1:] > -0.833) & (alt[:-1] <= -0.833))[0] + 1])


CASES = [  # latitude, date, whether the zenith park is clear of the Sun's path that day (truth below)
    (32.9, "2026-12-21", True), (32.9, "2026-06-21", False), (10.0, "2026-06-21", False),
    (10.0, "2026-12-21", True), (0.0, "2026-09-23", False), (-45.0, "2026-06-21", True),
    (-45.0, "2026-12-21", False), (60.0, "2026-06-21", True),
]


@pytest.mark.parametrize("lat, date, zenith_ok", CASES)
@pytest.mark.parametrize("on_path", [True, False], ids=["on-path", "off-path"])
def test_dawn_rest_is_clear_of_the_suns_path_for_24h(lat, date, zenith_ok, on_path):
    if not on_path and lat not in (32.9, 10.0):
        pytest.skip("off-path starts only at two latitudes (the rest is chosen the same way)")
    loc = _loc(lat)
    t_noon = Time(f"{date}T00:00:00").unix - 43200.0
    sky = FastSky(loc, t_noon, t_noon + 86400.0 * 3.0)
    rise = _sunrise(sky, t_noon)
    # zenith park truth: least Sun separation from the zenith (HA 0, Dec = lat) over the day
    tday = rise + np.arange(0.0, 86400.0, 120.0)
    zen_sep = _sep_deg(sky.lst(tday), math.radians(lat), *sky.sun(tday)).min()
    assert (zen_sep > CONE + 2.0) == zenith_ok
    site = Site(lat, 0.0, 0.0)
    start = rise - 1500.0
    clock = VirtualClock(start)
    sim = MountSimulator(site, clock, park_altaz_deg=(0.0, 90.0))
    policy = SafetyPolicy(site, min_elevation_deg=LIMIT)
    m = Mount(LocalTransport(sim), policy, model="auto", clock=clock, poll_s=0.01, park_altaz_deg=(0.0, 90.0))
    m.connect()
    # leave the mount where the Sun will be 3 h after sunrise (on the path), or opposite (off it)
    tt = Time(rise + 3 * 3600.0, format="unix")
    s3 = get_sun(tt).transform_to(AltAz(obstime=tt, location=loc, pressure=0 * u.hPa))
    az, el = (s3.az.deg, max(s3.alt.deg, 25.0)) if on_path else ((s3.az.deg + 180.0) % 360.0, 40.0)
    m.goto_altaz(math.radians(az), math.radians(el))
    m.set_tracking("off")
    t_go = clock.now()
    with pytest.raises(SafetyError) as e:
        for _ in range(200):
            m.check_sky()
            clock.sleep(30.0)
    assert e.value.rule == "sun_up" and "rises within" in str(e.value)
    t_rest = clock.now()
    assert t_rest < rise                                          # secured before sunrise
    assert not sim.slewing and (sim.parked or sim.tracking is None)
    assert sim.parked == zenith_ok                                # parks only where the park is safe today
    tt = t_rest + np.arange(0.0, 86400.0, 120.0)
    lst = sky.lst(tt)
    rest_sep = _sep_deg(lst - sim.ha, sim.dec, *sky.sun(tt))
    assert rest_sep.min() > CONE, f"the Sun passes {rest_sep.min():.2f} deg from the resting pointing"
    assert sky.el_deg(lst[0] - sim.ha, sim.dec, tt[0]) >= LIMIT - 1e-3
    t, ra, dec = sim.trajectory_arrays()
    keep = (t >= t_go)
    t, ra, dec = t[keep], ra[keep], dec[keep]
    assert _sep_deg(ra, dec, *sky.sun(t)).min() > CONE                     # and the way there
    assert sky.el_deg(ra[::10], dec[::10], t[::10]).min() >= LIMIT - 0.01
