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
  of the Sun cone and above the horizon limit;
* ``sun_up``: no motion at all while the Sun is above ``sun_up_deg`` (default
  -0.833 deg, upper limb at the horizon) unless the operator gives the override.
  The override lifts only this rule; the Sun cone still holds.

:meth:`SafetyPolicy.check_swept` applies ``horizon`` and ``sun_exclusion`` to the
swept path of any commanded motion (rates, tracking) over a look-ahead, the Sun
moving; :meth:`SafetyPolicy.rest_sun_clearance` and :meth:`SafetyPolicy.rest_candidates`
find resting pointings (drive off) that the Sun's path misses for the next 24 h (the
dawn procedure). A cone below 10 deg needs the explicit ``sun_exclusion_off`` opt-out.

The Moon cone is a warning for the camera (logged and returned), not a refusal.
The state rules (``fault``, ``parked``, ``watchdog``) are applied by
:class:`app.mount.mount.Mount`.

Sun and Moon come from astropy (``get_sun``/``get_body`` -> TETE, apparent,
topocentric) at nodes (Sun every hour, Moon every ten minutes), interpolated
linearly between them, while the Earth's rotation is applied exactly through the
sidereal time.
"""
from __future__ import annotations

import logging
import math
import threading

import numpy as np

from app.mount.coords import SIDEREAL_RATE, Site, altaz_to_hadec, separation, wrap_2pi, wrap_pi
from app.mount.errors import SafetyError

log = logging.getLogger("lcsim.mount.safety")

#: Upper bound of the Sun's motion against the stars, rad/s (about 1.1 deg/day at most).
SUN_DRIFT = math.radians(1.2) / 86400.0
#: Below this a Sun exclusion cone needs the station's explicit opt-out.
MIN_SUN_EXCLUSION_DEG = 10.0

RULES = {
    "horizon": "target below the station's horizon (fixed limit or mask)",
    "sun_exclusion": "target inside the Sun exclusion cone",
    "slew_path": "slew path passes through the Sun exclusion cone or below the horizon limit",
    "sun_up": "the Sun is up: no motion without the operator override",
    "fault": "the driver is in FAULT after protocol errors or a lost link",
    "parked": "the mount is parked: unpark first",
    "watchdog": "the controller's heartbeat stopped: the watchdog parked the mount",
    "no_safe_rest": "no resting pointing clear of the Sun's path could be reached: secure the mount by hand",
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
    """Apparent (TETE, topocentric) RA/Dec of the Sun or Moon: astropy at nodes every ``valid_s``
    of sky time (computed in one vectorised call for all nodes a request needs, then kept),
    interpolated linearly between them (the Sun moves about 0.04 deg/h against the stars, the
    Moon 0.5 deg/h; the linear interpolation error over an hour (Sun) or ten minutes (Moon) is
    far below 0.01 deg)."""

    def __init__(self, body: str, site: Site, valid_s: float):
        self.body, self.site, self.valid_s = body, site, valid_s
        self._nodes: dict[int, tuple[float, float]] = {}
        self._lock = threading.Lock()

    def _fill(self, keys) -> None:
        missing = sorted(k for k in set(keys) if k not in self._nodes)
        if not missing:
            return
        import astropy.units as u
        from astropy.coordinates import TETE, get_body, get_sun
        from astropy.time import Time
        t = Time(np.asarray(missing, float) * self.valid_s, format="unix", scale="utc")
        c = get_sun(t) if self.body == "sun" else get_body("moon", t, self.site.location)
        j = c.transform_to(TETE(obstime=t, location=self.site.location))
        if len(self._nodes) > 5000:
            self._nodes.clear()
        for k, ra, dec in zip(missing, np.atleast_1d(j.ra.to_value(u.rad)), np.atleast_1d(j.dec.to_value(u.rad))):
            self._nodes[k] = (float(ra), float(dec))

    def radec(self, t_unix):
        """(ra, dec) rad at time(s) t: floats for a scalar t, arrays for an array."""
        t = np.asarray(t_unix, float)
        x = t / self.valid_s
        k0 = np.floor(x).astype(np.int64)
        kmin, kmax = int(np.min(k0)), int(np.max(k0)) + 1
        with self._lock:
            self._fill(range(kmin, kmax + 1))
            tab = np.array([self._nodes[k] for k in range(kmin, kmax + 1)], float)
        i = k0 - kmin
        ra0, ra1, d0, d1 = tab[i, 0], tab[i + 1, 0], tab[i, 1], tab[i + 1, 1]
        f = x - k0
        ra = (ra0 + f * wrap_pi(ra1 - ra0)) % (2 * math.pi)
        dec = d0 + f * (d1 - d0)
        if t.ndim == 0:
            return float(ra), float(dec)
        return ra, dec


class SafetyPolicy:
    """The sky rules for one station (see the module docstring).

    ``horizon_mask`` is a callable az_rad -> minimum elevation rad (the station's
    ``constraints.horizon_mask``) or None. ``sun_exclusion_deg = 0`` switches the Sun cone off;
    it is accepted only with ``sun_exclusion_off=True`` (the station file's explicit opt-out)
    and logged as an error every time a policy is built.
    """

    def __init__(self, site: Site, *, min_elevation_deg: float = 15.0, horizon_mask=None,
                 sun_exclusion_deg: float = 30.0, sun_up_deg: float = -0.833,
                 moon_exclusion_deg: float | None = None, path_step_deg: float = 0.5,
                 swept_step_deg: float = 0.1, sun_exclusion_off: bool = False, rest_margin_deg: float = 2.0):
        for name, v in (("min_elevation_deg", min_elevation_deg), ("sun_exclusion_deg", sun_exclusion_deg),
                        ("sun_up_deg", sun_up_deg), ("path_step_deg", path_step_deg),
                        ("swept_step_deg", swept_step_deg), ("rest_margin_deg", rest_margin_deg)):
            if not math.isfinite(float(v)):
                raise ValueError(f"{name} must be finite, got {v!r}")
        if not 0.0 <= sun_exclusion_deg <= 180.0:
            raise ValueError(f"sun_exclusion_deg must be in [0, 180], got {sun_exclusion_deg}")
        if sun_exclusion_deg < MIN_SUN_EXCLUSION_DEG and not sun_exclusion_off:
            raise ValueError(f"sun_exclusion_deg {sun_exclusion_deg:g} is below {MIN_SUN_EXCLUSION_DEG:g} deg: "
                             f"that needs the explicit opt-out sun_exclusion_off=True")
        if path_step_deg <= 0 or swept_step_deg <= 0:
            raise ValueError("path_step_deg and swept_step_deg must be > 0")
        self.site = site
        self.min_elevation = math.radians(min_elevation_deg)
        self.horizon_mask = horizon_mask
        self.sun_exclusion = math.radians(sun_exclusion_deg)
        self.sun_exclusion_off = bool(sun_exclusion_off)
        if sun_exclusion_off:
            log.error("THE SUN EXCLUSION CONE IS REDUCED TO %.1f DEG BY THE STATION'S OPT-OUT "
                      "(sun_exclusion_off): only for a telescope with a full-aperture solar filter",
                      sun_exclusion_deg)
        self.sun_up = math.radians(sun_up_deg)
        self.moon_exclusion = math.radians(moon_exclusion_deg) if moon_exclusion_deg else None
        self.path_step = math.radians(path_step_deg)
        self.swept_step = math.radians(swept_step_deg)
        self.rest_margin = math.radians(rest_margin_deg)
        self._sun = _BodyCache("sun", site, 3600.0)
        self._moon = _BodyCache("moon", site, 600.0)

    @classmethod
    def from_station(cls, station, **kw) -> "SafetyPolicy":
        """Policy from a :class:`station_config.Station` ([constraints] and [mount] sections)."""
        c = station.constraints
        m = station.mount
        args = dict(min_elevation_deg=c.min_elevation_deg, horizon_mask=c.horizon_mask,
                    sun_exclusion_deg=m.sun_exclusion_deg if m is not None else 30.0,
                    sun_exclusion_off=bool(getattr(m, "sun_exclusion_off", False)),
                    moon_exclusion_deg=c.moon_exclusion_deg)
        args.update(kw)
        return cls(Site.from_station(station), **args)

    # ---------------------------------------------------------------- geometry
    def elevation_limit(self, az):
        """Minimum elevation (rad) at azimuth(s) ``az`` (rad)."""
        base = np.full(np.shape(az), self.min_elevation)
        if self.horizon_mask is None:
            return base
        return np.maximum(base, np.asarray(self.horizon_mask(np.asarray(az, float)), float))

    def sun_radec(self, t_unix):
        """Apparent JNow RA/Dec of the Sun (rad) at time(s) t (floats for a scalar t)."""
        return self._sun.radec(t_unix)

    def sun_altaz(self, t_unix):
        """Sun azimuth and elevation (rad) at time(s) t (floats for a scalar t)."""
        ra, dec = self.sun_radec(t_unix)
        az, el = self.site.jnow_to_altaz(ra, dec, t_unix)
        if np.ndim(t_unix) == 0:
            return float(az), float(el)
        return az, el

    def sun_separation(self, ra, dec, t_unix):
        """Separation (rad) of JNow direction(s) from the Sun, each at its own time."""
        sra, sdec = self.sun_radec(np.asarray(t_unix, float))
        return separation(ra, dec, sra, sdec)

    # ---------------------------------------------------------------- rules
    def check_motion(self, t_unix: float, override_sun: bool = False) -> None:
        """Rule ``sun_up``: refuse any motion while the Sun is up, unless ``override_sun``.

        The override lifts only this rule (daytime work); the Sun cone is never lifted."""
        _, el = self.sun_altaz(t_unix)
        if el > self.sun_up:
            if override_sun:
                log.warning("Sun up (altitude %.1f deg): motion allowed by operator override "
                            "(the Sun cone still holds)", math.degrees(el))
                return
            raise SafetyError("sun_up", f"the Sun is up (altitude {math.degrees(el):.1f} deg > "
                                        f"{math.degrees(self.sun_up):.2f} deg); motion needs the operator override")

    def sun_rises_within(self, t_unix: float, lead_s: float) -> float | None:
        """Sky seconds from ``t_unix`` until the Sun is above ``sun_up_deg`` (0 if it is up now), or None
        when it stays down for ``lead_s`` (sampled every 10 s: the Sun climbs < 0.05 deg in that time)."""
        t = t_unix + np.arange(0.0, lead_s + 10.0, 10.0)
        _, el = self.sun_altaz(t)
        up = np.flatnonzero(el > self.sun_up)
        return None if up.size == 0 else float(t[up[0]] - t_unix)

    def check_target(self, ra: float, dec: float, t_unix: float, warn: bool = True,
                     label: str = "target") -> list[str]:
        """Rules ``horizon`` and ``sun_exclusion`` for a JNow target; returns warnings (Moon, logged if ``warn``)."""
        az, el = (float(x) for x in self.site.jnow_to_altaz(ra, dec, t_unix))
        lim = float(self.elevation_limit(az))
        if el < lim:
            raise SafetyError("horizon", f"{label} at az {math.degrees(az):.3f} deg, el {math.degrees(el):.4f} deg "
                                         f"is below the horizon limit {math.degrees(lim):.2f} deg at that azimuth")
        sep = float(self.sun_separation(ra, dec, t_unix))
        if sep < self.sun_exclusion:
            raise SafetyError("sun_exclusion", f"{label} at az {math.degrees(az):.2f} deg, el {math.degrees(el):.2f} "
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

    def check_path(self, start, end, t_unix: float, rate_rad_s: float, mount_type: str = "equatorial",
                   horizon: bool = True) -> None:
        """Rule ``slew_path``: the path from ``start`` to ``end`` (JNow) stays out of the Sun cone and
        (with ``horizon``) above the horizon limit.

        The path is sampled; any point between two samples lies within half their separation of
        one of them (plus the Sun's and the horizon's own motion in that time), so each sample must
        clear the limits by that half-gap (at most ~0.35 deg for 0.5 deg steps): no point of the
        path, sampled or not, can cross them.
        """
        t, ra, dec = slew_path(start, end, t_unix, self.site, rate_rad_s, mount_type, self.path_step)
        sep = self.sun_separation(ra, dec, t)
        gap = float(np.max(separation(ra[:-1], dec[:-1], ra[1:], dec[1:]))) if len(ra) > 1 else 0.0
        dt = float(np.max(np.diff(t))) if len(t) > 1 else 0.0
        half_gap = 0.5 * (gap + dt * SUN_DRIFT)
        i = int(np.argmin(sep))
        if sep[i] < self.sun_exclusion + half_gap:
            az, el = self.site.jnow_to_altaz(ra[i], dec[i], t[i])
            raise SafetyError("slew_path", f"the slew would pass {math.degrees(sep[i]):.2f} deg from the Sun "
                                           f"(exclusion {math.degrees(self.sun_exclusion):.1f} deg) at az "
                                           f"{math.degrees(az):.1f} deg, el {math.degrees(el):.1f} deg, "
                                           f"{t[i] - t_unix:.1f} s into the slew")
        if not horizon:
            return
        t, ra, dec = slew_path(start, end, t_unix, self.site, rate_rad_s, mount_type, self.path_step / 10.0)
        az, el = self.site.jnow_to_altaz(ra, dec, t)
        short = el - self.elevation_limit(az)
        gap = float(np.max(separation(ra[:-1], dec[:-1], ra[1:], dec[1:]))) if len(ra) > 1 else 0.0
        dt = float(np.max(np.diff(t))) if len(t) > 1 else 0.0
        margin = 0.5 * (gap + dt * SIDEREAL_RATE)
        # the end points are the targets themselves, checked exactly by check_target
        inner = short[1:-1] if len(short) > 2 else short[:0]
        if inner.size and np.min(inner) < margin:
            j = int(np.argmin(inner)) + 1
            raise SafetyError("slew_path", f"the slew would dip to el {math.degrees(el[j]):.2f} deg at az "
                                           f"{math.degrees(az[j]):.1f} deg, at or below the horizon limit "
                                           f"{math.degrees(el[j] - short[j]):.1f} deg, {t[j] - t_unix:.1f} s "
                                           f"into the slew")

    def check_swept(self, fn, t0: float, span_s: float, speed_rad_s: float, what: str,
                    horizon: bool = True) -> None:
        """The swept path of a commanded motion over the look-ahead: ``fn(t array) -> (ra, dec)`` JNow,
        the pointing the motion leads to over [t0, t0 + span_s], with ``speed_rad_s`` a bound on its
        angular speed against the stars. Every point, sampled or not, must stay out of the Sun cone
        (the Sun moving as it does) and (with ``horizon``) above the horizon limit (the sky turning):
        samples are spaced so that the separation and the elevation change by at most
        ``swept_step_deg`` between them, and each must clear the limit by half that change.
        Raises SafetyError ``sun_exclusion`` or ``horizon`` naming when the motion would cross.
        """
        span_s = max(0.0, float(span_s))
        l_sun = speed_rad_s + SUN_DRIFT
        l_el = speed_rad_s + SIDEREAL_RATE
        n = max(2, int(math.ceil(span_s * max(l_sun, l_el) / self.swept_step)) + 1)
        t = np.linspace(t0, t0 + span_s, n)
        dt = span_s / (n - 1)
        ra, dec = fn(t)
        ra, dec = np.broadcast_to(np.asarray(ra, float), t.shape), np.broadcast_to(np.asarray(dec, float), t.shape)
        sep = self.sun_separation(ra, dec, t)
        bad = np.flatnonzero(sep < self.sun_exclusion + 0.5 * dt * l_sun)
        if bad.size:
            i = int(bad[0])
            az, el = self.site.jnow_to_altaz(ra[i], dec[i], t[i])
            raise SafetyError("sun_exclusion", f"{what} would carry the pointing within "
                                               f"{math.degrees(sep[i]):.2f} deg of the Sun (exclusion "
                                               f"{math.degrees(self.sun_exclusion):.1f} deg) at az "
                                               f"{math.degrees(az):.1f} deg, el {math.degrees(el):.1f} deg, "
                                               f"within {t[i] - t0:.0f} s")
        if not horizon:
            return
        az, el = self.site.jnow_to_altaz(ra, dec, t)
        lim = self.elevation_limit(az)
        bad = np.flatnonzero(el - lim < 0.5 * dt * l_el)
        if bad.size:
            i = int(bad[0])
            raise SafetyError("horizon", f"{what} would take the pointing to el {math.degrees(el[i]):.2f} deg "
                                         f"at az {math.degrees(az[i]):.1f} deg, at or below the horizon limit "
                                         f"{math.degrees(lim[i]):.2f} deg, within {t[i] - t0:.0f} s")

    # ---------------------------------------------------------------- resting with the drive off
    def rest_sun_clearance(self, ha, dec, t0: float, span_s: float = 86400.0):
        """Least separation (rad) from the Sun over [t0, t0 + span_s] of resting pointing(s) fixed in
        hour angle and declination (a parked mount, or one with its drive off), less the sampling
        margin: a value above the cone means the Sun's path misses the pointing for that long."""
        ha, dec = np.atleast_1d(np.asarray(ha, float)), np.atleast_1d(np.asarray(dec, float))
        l_rel = SIDEREAL_RATE + SUN_DRIFT                  # the Sun against a fixed hour angle
        n = max(2, int(math.ceil(span_s * l_rel / self.swept_step)) + 1)
        t = np.linspace(t0, t0 + span_s, n)
        dt = span_s / (n - 1)
        sra, sdec = self.sun_radec(t)
        sha = self.site.last(t) - sra
        sep = separation(ha[:, None], dec[:, None], sha[None, :], sdec[None, :])
        return np.min(sep, axis=1) - 0.5 * dt * l_rel

    def rest_candidates(self, t0: float, span_s: float = 86400.0):
        """Resting pointings (az, el, clearance) rad, fixed in alt/az (drive off), above the horizon limit
        by 2 deg or more, whose clearance from the Sun's path over ``span_s`` exceeds the cone by
        ``rest_margin_deg``; best clearance first."""
        az = np.radians(np.arange(0.0, 360.0, 10.0))
        el = np.radians(np.arange(5.0, 88.0, 4.0))
        A, E = (x.ravel() for x in np.meshgrid(az, el))
        ok = E >= self.elevation_limit(A) + math.radians(2.0)
        A, E = A[ok], E[ok]
        ha, dec = altaz_to_hadec(A, E, self.site.lat)
        clear = self.rest_sun_clearance(ha, dec, t0, span_s)
        good = clear > self.sun_exclusion + self.rest_margin
        order = np.argsort(-clear[good])
        return A[good][order], E[good][order], clear[good][order]
