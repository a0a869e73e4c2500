"""Safety rules, enforced in the driver before anything reaches the wire.

A refused command raises :class:`~app.mount.errors.SafetyError` whose ``rule``
names the rule (one of :data:`RULES`). The rules that look at the sky:

* ``horizon``: the target must be above the station's elevation limit at its
  azimuth (the fixed ``min_elevation_deg`` and the horizon mask, whichever is
  higher);
* ``sun_exclusion``: the target must be farther than ``sun_exclusion_deg``
  (default 30 deg) from the Sun;
* ``slew_path``: every point of the path the mount will actually take (both
  axes moving at once at the slew rate, see :func:`slew_path`) must stay out
  of the Sun cone;
* ``sun_up``: no motion at all while the Sun is above ``sun_up_deg`` (default
  -0.833 deg, upper limb at the horizon) unless the operator gives the override.
  The override lifts only this rule; the Sun cone still holds.

The Moon cone is a warning for the camera (logged and returned), not a refusal.
The state rules (``fault``, ``parked``, ``watchdog``) are applied by
:class:`app.mount.mount.Mount`.

Sun and Moon come from astropy (``get_sun``/``get_body`` -> TETE, apparent,
topocentric); their RA/Dec are cached (Sun one hour, Moon ten minutes; they
move < 0.1 deg and < 0.2 deg relative to the stars in that time, against a 30
deg cone) while the Earth's rotation is applied exactly through the sidereal time.
"""
from __future__ import annotations

import logging
import math
import threading

import numpy as np

from app.mount.coords import Site, separation, wrap_2pi, wrap_pi
from app.mount.errors import SafetyError

log = logging.getLogger("lcsim.mount.safety")

RULES = {
    "horizon": "target below the station's horizon (fixed limit or mask)",
    "sun_exclusion": "target inside the Sun exclusion cone",
    "slew_path": "slew path passes through the Sun exclusion cone",
    "sun_up": "the Sun is up: no motion without the operator override",
    "fault": "the driver is in FAULT after protocol errors or a lost link",
    "parked": "the mount is parked: unpark first",
    "watchdog": "the controller's heartbeat stopped: the watchdog parked the mount",
}


def slew_path(start, end, t0: float, site: Site, rate_rad_s: float, mount_type: str = "equatorial",
              step_rad: float = math.radians(0.5)):
    """Sampled path of a slew from JNow ``start`` (ra, dec) to ``end`` beginning at sky time ``t0``.

    Both axes move at once, each at ``rate_rad_s`` until it reaches its target
    coordinate, straight (equatorial: hour angle in [-12 h, 12 h) without crossing
    the anti-meridian; alt-az: azimuth the short way). Returns ``(t, ra, dec)``
    arrays (sky time, JNow rad), first and last points included.
    """
    if mount_type == "equatorial":
        a0, b0 = float(site.hour_angle(start[0], t0)), float(start[1])
        b1 = float(end[1])
        a1 = float(site.hour_angle(end[0], t0))
        dur = max(abs(a1 - a0), abs(b1 - b0)) / rate_rad_s
        a1 = float(site.hour_angle(end[0], t0 + dur))       # the target's hour angle on arrival
    elif mount_type == "altaz":
        a0, b0 = (float(x) for x in site.jnow_to_altaz(start[0], start[1], t0))
        a1, b1 = (float(x) for x in site.jnow_to_altaz(end[0], end[1], t0))
        a1 = a0 + float(wrap_pi(a1 - a0))
    else:
        raise ValueError(f"mount_type {mount_type!r}: expected 'equatorial' or 'altaz'")
    da, db = a1 - a0, b1 - b0
    dur = max(abs(da), abs(db)) / rate_rad_s
    n = max(2, int(math.ceil(max(abs(da), abs(db)) / step_rad)) + 1)
    s = np.linspace(0.0, dur, n)
    a = a0 + np.sign(da) * np.minimum(abs(da), rate_rad_s * s)
    b = b0 + np.sign(db) * np.minimum(abs(db), rate_rad_s * s)
    t = t0 + s
    if mount_type == "equatorial":
        return t, wrap_2pi(site.last(t) - a), b
    ra, dec = site.altaz_to_jnow(a, b, t)
    return t, ra, dec


class _BodyCache:
    """Apparent (TETE, topocentric) RA/Dec of the Sun or Moon, cached per ``valid_s`` of sky time."""

    def __init__(self, body: str, site: Site, valid_s: float):
        self.body, self.site, self.valid_s = body, site, valid_s
        self._key = None
        self._val = (0.0, 0.0)
        self._lock = threading.Lock()

    def radec(self, t_unix: float) -> tuple[float, float]:
        key = math.floor(t_unix / self.valid_s)
        with self._lock:
            if key != self._key:
                import astropy.units as u
                from astropy.coordinates import TETE, get_body, get_sun
                from astropy.time import Time
                t = Time((key + 0.5) * self.valid_s, format="unix", scale="utc")
                c = get_sun(t) if self.body == "sun" else get_body("moon", t, self.site.location)
                j = c.transform_to(TETE(obstime=t, location=self.site.location))
                self._key, self._val = key, (j.ra.to_value(u.rad), j.dec.to_value(u.rad))
            return self._val


class SafetyPolicy:
    """The sky rules for one station (see the module docstring).

    ``horizon_mask`` is a callable az_rad -> minimum elevation rad (the station's
    ``constraints.horizon_mask``) or None.
    """

    def __init__(self, site: Site, *, min_elevation_deg: float = 15.0, horizon_mask=None,
                 sun_exclusion_deg: float = 30.0, sun_up_deg: float = -0.833,
                 moon_exclusion_deg: float | None = None, path_step_deg: float = 0.5):
        self.site = site
        self.min_elevation = math.radians(min_elevation_deg)
        self.horizon_mask = horizon_mask
        self.sun_exclusion = math.radians(sun_exclusion_deg)
        self.sun_up = math.radians(sun_up_deg)
        self.moon_exclusion = math.radians(moon_exclusion_deg) if moon_exclusion_deg else None
        self.path_step = math.radians(path_step_deg)
        self._sun = _BodyCache("sun", site, 3600.0)
        self._moon = _BodyCache("moon", site, 600.0)

    @classmethod
    def from_station(cls, station, **kw) -> "SafetyPolicy":
        """Policy from a :class:`station_config.Station` ([constraints] and [mount] sections)."""
        c = station.constraints
        sun = station.mount.sun_exclusion_deg if station.mount is not None else 30.0
        args = dict(min_elevation_deg=c.min_elevation_deg, horizon_mask=c.horizon_mask,
                    sun_exclusion_deg=sun, moon_exclusion_deg=c.moon_exclusion_deg)
        args.update(kw)
        return cls(Site.from_station(station), **args)

    # ---------------------------------------------------------------- geometry
    def elevation_limit(self, az):
        """Minimum elevation (rad) at azimuth(s) ``az`` (rad)."""
        base = np.full(np.shape(az), self.min_elevation)
        if self.horizon_mask is None:
            return base
        return np.maximum(base, np.asarray(self.horizon_mask(np.asarray(az, float)), float))

    def sun_radec(self, t_unix: float) -> tuple[float, float]:
        """Apparent JNow RA/Dec of the Sun (rad)."""
        return self._sun.radec(t_unix)

    def sun_altaz(self, t_unix: float) -> tuple[float, float]:
        """Sun azimuth and elevation (rad)."""
        ra, dec = self.sun_radec(t_unix)
        az, el = self.site.jnow_to_altaz(ra, dec, t_unix)
        return float(az), float(el)

    def sun_separation(self, ra, dec, t_unix):
        """Separation (rad) of JNow direction(s) from the Sun."""
        sra, sdec = self.sun_radec(float(np.ravel(t_unix)[0]))
        return separation(ra, dec, sra, sdec)

    # ---------------------------------------------------------------- rules
    def check_motion(self, t_unix: float, override_sun: bool = False) -> None:
        """Rule ``sun_up``: refuse any motion while the Sun is up, unless ``override_sun``."""
        _, el = self.sun_altaz(t_unix)
        if el > self.sun_up:
            if override_sun:
                log.warning("Sun up (altitude %.1f deg): motion allowed by operator override", math.degrees(el))
                return
            raise SafetyError("sun_up", f"the Sun is up (altitude {math.degrees(el):.1f} deg > "
                                        f"{math.degrees(self.sun_up):.2f} deg); motion needs the operator override")

    def check_target(self, ra: float, dec: float, t_unix: float, warn: bool = True) -> list[str]:
        """Rules ``horizon`` and ``sun_exclusion`` for a JNow target; returns warnings (Moon, logged if ``warn``)."""
        az, el = (float(x) for x in self.site.jnow_to_altaz(ra, dec, t_unix))
        lim = float(self.elevation_limit(az))
        if el < lim:
            raise SafetyError("horizon", f"target at az {math.degrees(az):.2f} deg, el {math.degrees(el):.2f} deg "
                                         f"is below the horizon limit {math.degrees(lim):.2f} deg at that azimuth")
        sep = float(self.sun_separation(ra, dec, t_unix))
        if sep < self.sun_exclusion:
            raise SafetyError("sun_exclusion", f"target at az {math.degrees(az):.2f} deg, el {math.degrees(el):.2f} "
                                               f"deg is {math.degrees(sep):.2f} deg from the Sun (exclusion "
                                               f"{math.degrees(self.sun_exclusion):.1f} deg)")
        warnings = []
        if self.moon_exclusion is not None:
            mra, mdec = self._moon.radec(t_unix)
            msep = float(separation(ra, dec, mra, mdec))
            if msep < self.moon_exclusion:
                w = (f"target is {math.degrees(msep):.1f} deg from the Moon (camera exclusion "
                     f"{math.degrees(self.moon_exclusion):.1f} deg)")
                if warn:
                    log.warning(w)
                warnings.append(w)
        return warnings

    def check_path(self, start, end, t_unix: float, rate_rad_s: float, mount_type: str = "equatorial") -> None:
        """Rule ``slew_path``: the path from ``start`` to ``end`` (JNow) stays out of the Sun cone.

        The path is sampled; any point between two samples lies within half their separation of
        one of them, so each sample must clear the cone by that half-gap (at most ~0.35 deg for
        0.5 deg steps): no point of the path, sampled or not, can enter the cone.
        """
        t, ra, dec = slew_path(start, end, t_unix, self.site, rate_rad_s, mount_type, self.path_step)
        sep = self.sun_separation(ra, dec, t)
        half_gap = 0.5 * float(np.max(separation(ra[:-1], dec[:-1], ra[1:], dec[1:]))) if len(ra) > 1 else 0.0
        i = int(np.argmin(sep))
        if sep[i] < self.sun_exclusion + half_gap:
            az, el = self.site.jnow_to_altaz(ra[i], dec[i], t[i])
            raise SafetyError("slew_path", f"the slew would pass {math.degrees(sep[i]):.2f} deg from the Sun "
                                           f"(exclusion {math.degrees(self.sun_exclusion):.1f} deg) at az "
                                           f"{math.degrees(az):.1f} deg, el {math.degrees(el):.1f} deg, "
                                           f"{t[i] - t_unix:.1f} s into the slew")
        az, el = self.site.jnow_to_altaz(ra, dec, t)
        low = el < self.elevation_limit(az)
        if np.any(low):
            log.warning("slew path dips below the horizon limit (lowest el %.1f deg)", math.degrees(np.min(el)))
