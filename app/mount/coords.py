"""Coordinates for the wire: JNow (apparent, true equator and equinox of date).

LX200 controllers keep their position as apparent right ascension and
declination of date ("JNow"). We use astropy's **TETE** frame (true equator,
true equinox) for it, not CIRS: CIRS measures right ascension from the
Celestial Intermediate Origin, which differs from the true equinox by the
equation of the origins (about 21 arcmin of RA in 2026), whereas the hand
controller's RA is referred to the equinox and pairs with *apparent* sidereal
time (GAST): ``HA = LAST - RA``.

Two inputs are converted:

* catalogue (ICRS/J2000) directions of stars: astropy's full ICRS -> TETE
  transform (precession, nutation, annual and diurnal aberration);
* topocentric directions of satellites in GCRS axes (what
  ``lcsim_core.frames.topocentric`` returns): a rotation only, by the IAU
  2006/2000A bias-precession-nutation matrix (``erfa.pnm06a``), which is
  exactly what astropy's GCRS -> TETE transform applies. Satellite positions
  are geocentric, so annual aberration does not apply to them.

Inside the loops the local apparent sidereal time is extrapolated linearly
from an astropy anchor (re-anchored every hour), which is good to a few
milliarcseconds; refraction is left to the mount (its model expects
unrefracted apparent places), polar motion (< 0.5") is ignored.
"""
from __future__ import annotations

import math
import re
import threading
from dataclasses import dataclass, field

import erfa
import numpy as np

from app.mount.errors import ProtocolError
from lcsim_core.constants import SIDEREAL_RATE  # noqa: F401 (rate of sidereal time, rad/s; used here and by the simulator)

TWO_PI = 2.0 * math.pi
#: Drive rates of the LX200 tracking modes (rad/s of hour angle): sidereal, solar (mean Sun), lunar (mean Moon).
DRIVE_RATES = {"sidereal": SIDEREAL_RATE, "solar": TWO_PI / 86400.0, "lunar": TWO_PI / 89428.3, "off": 0.0}


def wrap_pi(a):
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + math.pi) % TWO_PI - math.pi


def wrap_2pi(a):
    """Angles wrapped to [0, 2 pi)."""
    return np.asarray(a, dtype=float) % TWO_PI


def unit(ra, dec):
    """Unit vectors (..., 3) from right ascension / declination (rad)."""
    ra, dec = np.asarray(ra, float), np.asarray(dec, float)
    cd = np.cos(dec)
    return np.stack([cd * np.cos(ra), cd * np.sin(ra), np.sin(dec)], axis=-1)


def radec(v):
    """Right ascension in [0, 2 pi) and declination (rad) of vectors (..., 3)."""
    v = np.asarray(v, float)
    ra = np.arctan2(v[..., 1], v[..., 0]) % TWO_PI
    dec = np.arctan2(v[..., 2], np.hypot(v[..., 0], v[..., 1]))
    return ra, dec


def separation(ra1, dec1, ra2, dec2):
    """Great-circle separation (rad), Vincenty formula (stable at all angles)."""
    dra = np.asarray(ra2, float) - np.asarray(ra1, float)
    s1, c1 = np.sin(dec1), np.cos(dec1)
    s2, c2 = np.sin(dec2), np.cos(dec2)
    num = np.hypot(c2 * np.sin(dra), c1 * s2 - s1 * c2 * np.cos(dra))
    den = s1 * s2 + c1 * c2 * np.cos(dra)
    return np.arctan2(num, den)


def hadec_to_altaz(ha, dec, lat):
    """Hour angle / declination -> azimuth (from North, clockwise) and elevation (rad)."""
    ha, dec = np.asarray(ha, float), np.asarray(dec, float)
    sl, cl = math.sin(lat), math.cos(lat)
    el = np.arcsin(np.clip(sl * np.sin(dec) + cl * np.cos(dec) * np.cos(ha), -1.0, 1.0))
    az = np.arctan2(-np.cos(dec) * np.sin(ha), cl * np.sin(dec) - sl * np.cos(dec) * np.cos(ha))
    return az % TWO_PI, el


def altaz_to_hadec(az, el, lat):
    """Azimuth (from North, clockwise) / elevation -> hour angle in [-pi, pi) and declination (rad)."""
    az, el = np.asarray(az, float), np.asarray(el, float)
    sl, cl = math.sin(lat), math.cos(lat)
    dec = np.arcsin(np.clip(sl * np.sin(el) + cl * np.cos(el) * np.cos(az), -1.0, 1.0))
    ha = np.arctan2(-np.cos(el) * np.sin(az), cl * np.sin(el) - sl * np.cos(el) * np.cos(az))
    return wrap_pi(ha), dec


def _time(t_unix):
    from astropy.time import Time
    return Time(np.asarray(t_unix, float), format="unix", scale="utc")


@dataclass
class Site:
    """Where the mount stands; fast local apparent sidereal time.

    ``lat_deg``/``lon_deg`` geodetic (East positive), ``height_m`` above the ellipsoid.
    """

    lat_deg: float
    lon_deg: float
    height_m: float = 0.0
    _anchor: tuple | None = field(default=None, init=False, repr=False, compare=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False, compare=False)

    @classmethod
    def from_station(cls, station) -> "Site":
        """Site of a :class:`station_config.Station` (duck-typed: lat_deg, lon_deg, height_m)."""
        return cls(float(station.lat_deg), float(station.lon_deg), float(station.height_m))

    @property
    def lat(self) -> float:
        """Geodetic latitude, rad."""
        return math.radians(self.lat_deg)

    @property
    def location(self):
        """astropy EarthLocation of the site."""
        import astropy.units as u
        from astropy.coordinates import EarthLocation
        return EarthLocation.from_geodetic(self.lon_deg * u.deg, self.lat_deg * u.deg, self.height_m * u.m)

    def last(self, t_unix):
        """Local apparent sidereal time (rad, [0, 2 pi)) at UTC Unix time(s)."""
        t = np.asarray(t_unix, float)
        with self._lock:
            a = self._anchor
            t_ref = float(np.ravel(t)[0]) if t.size else 0.0
            if a is None or abs(t_ref - a[0]) > 3600.0:
                import astropy.units as u
                gast = _time(t_ref).sidereal_time("apparent", longitude=self.lon_deg * u.deg)
                a = self._anchor = (t_ref, float(gast.to_value(u.rad)))
        return (a[1] + SIDEREAL_RATE * (t - a[0])) % TWO_PI

    def jnow_to_altaz(self, ra, dec, t_unix):
        """JNow RA/Dec -> (az, el) rad at time(s) t (no refraction)."""
        return hadec_to_altaz(self.last(t_unix) - np.asarray(ra, float), dec, self.lat)

    def altaz_to_jnow(self, az, el, t_unix):
        """(az, el) -> JNow (RA in [0, 2 pi), Dec) rad at time(s) t."""
        ha, dec = altaz_to_hadec(az, el, self.lat)
        return wrap_2pi(self.last(t_unix) - ha), dec

    def hour_angle(self, ra, t_unix):
        """Hour angle in [-pi, pi) of JNow RA at time(s) t."""
        return wrap_pi(self.last(t_unix) - np.asarray(ra, float))


#: The bias-precession-nutation matrix is evaluated on this grid of times (s) and reused within it:
#: nutation moves the pole by < 0.01 arcsec per minute, below the wire's 1 arcsec resolution.
PNM_GRID_S = 60.0


def gcrs_to_tete_matrix(t_unix):
    """Bias-precession-nutation matrix (IAU 2006/2000A) GCRS -> TETE at t, (3, 3) or (n, 3, 3)
    (ERFA ``pnm06a`` at t rounded to :data:`PNM_GRID_S`; each distinct grid time computed once)."""
    t = np.asarray(t_unix, float)
    key = np.round(t / PNM_GRID_S) * PNM_GRID_S
    uniq, inv = np.unique(np.ravel(key), return_inverse=True)
    tt = _time(uniq).tt
    m = erfa.pnm06a(tt.jd1, tt.jd2)
    return m[inv].reshape(t.shape + (3, 3))


def gcrs_dir_to_jnow(ra, dec, t_unix):
    """Topocentric direction in GCRS axes (e.g. ``frames.topocentric`` ra/dec) -> JNow RA/Dec (rad)."""
    m = gcrs_to_tete_matrix(t_unix)
    v = unit(ra, dec)
    return radec(np.einsum("...ij,...j->...i", m, v))


def jnow_to_gcrs_dir(ra, dec, t_unix):
    """Inverse of :func:`gcrs_dir_to_jnow`."""
    m = gcrs_to_tete_matrix(t_unix)
    v = unit(ra, dec)
    return radec(np.einsum("...ji,...j->...i", m, v))


def icrs_to_jnow(ra, dec, t_unix, site: Site):
    """Catalogue (ICRS, J2000) RA/Dec of a star -> apparent JNow RA/Dec seen from ``site`` (astropy TETE)."""
    import astropy.units as u
    from astropy.coordinates import TETE, SkyCoord
    t = _time(t_unix)
    c = SkyCoord(ra=np.asarray(ra) * u.rad, dec=np.asarray(dec) * u.rad, frame="icrs")
    j = c.transform_to(TETE(obstime=t, location=site.location))
    return j.ra.to_value(u.rad), j.dec.to_value(u.rad)


def jnow_to_icrs(ra, dec, t_unix, site: Site):
    """Apparent JNow RA/Dec seen from ``site`` -> ICRS RA/Dec (inverse of :func:`icrs_to_jnow`)."""
    import astropy.units as u
    from astropy.coordinates import TETE, SkyCoord
    t = _time(t_unix)
    c = SkyCoord(ra=np.asarray(ra) * u.rad, dec=np.asarray(dec) * u.rad,
                 frame=TETE(obstime=t, location=site.location))
    i = c.transform_to("icrs")
    return i.ra.to_value(u.rad), i.dec.to_value(u.rad)


# ----------------------------------------------------------------------------- sexagesimal on the wire

_RA_RE = re.compile(r"^\s*(\d{1,2})\D(\d{2})\D(\d{1,2})(?:\.(\d+))?\s*$")
_DEC_RE = re.compile(r"^\s*([+-])?\s*(\d{1,3})\D(\d{2})(?:\D(\d{2})(?:\.(\d+))?)?\D?\s*$")


def format_ra(ra_rad: float, high: bool) -> str:
    """RA as the wire wants it: ``HH:MM:SS`` (high precision) or ``HH:MM.T`` (low)."""
    hours = float(wrap_2pi(ra_rad)) * 12.0 / math.pi
    if high:
        s = int(round(hours * 3600.0)) % 86400
        return f"{s // 3600:02d}:{s % 3600 // 60:02d}:{s % 60:02d}"
    tenths = int(round(hours * 600.0)) % 14400
    return f"{tenths // 600:02d}:{tenths % 600 // 10:02d}.{tenths % 10:d}"


def format_dec(dec_rad: float, high: bool) -> str:
    """Dec as the wire wants it: ``sDD*MM:SS`` (high precision) or ``sDD*MM`` (low)."""
    deg = math.degrees(float(dec_rad))
    if not -90.0 <= deg <= 90.0:
        raise ValueError(f"declination {deg} deg outside [-90, 90]")
    sign = "-" if deg < 0 else "+"
    if high:
        s = int(round(abs(deg) * 3600.0))
        return f"{sign}{s // 3600:02d}*{s % 3600 // 60:02d}:{s % 60:02d}"
    m = int(round(abs(deg) * 60.0))
    return f"{sign}{m // 60:02d}*{m % 60:02d}"


def parse_ra(text: str) -> tuple[float, bool]:
    """Parse an RA reply; returns (rad, high_precision). Any non-digit separator is accepted.

    ``HH:MM:SS`` (optionally ``.ss``) is high precision; ``HH:MM.T`` (one digit after
    the second separator) is low precision. Raises :class:`ProtocolError` otherwise.

    >>> round(parse_ra("12:30:00")[0], 6), parse_ra("12:30.0")[1]
    (3.272492, False)
    """
    m = _RA_RE.match(text)
    if not m:
        raise ProtocolError(f"cannot read RA reply {text!r} (expected HH:MM:SS or HH:MM.T)")
    h, mi, third, frac = m.groups()
    h, mi = int(h), int(mi)
    if len(third) == 1 and frac is None:
        sec, high = int(third) * 6.0, False
    else:
        sec, high = int(third) + (float("0." + frac) if frac else 0.0), True
    if h > 23 or mi > 59 or sec >= 60.0:
        raise ProtocolError(f"RA reply {text!r} out of range")
    return (h + mi / 60.0 + sec / 3600.0) * math.pi / 12.0, high


def parse_dec(text: str) -> tuple[float, bool]:
    """Parse a Dec reply; returns (rad, high_precision). Any non-digit separator is accepted.

    ``sDD*MM'SS`` is high precision, ``sDD*MM`` low. Raises :class:`ProtocolError` otherwise.

    >>> round(parse_dec("-12\\xdf30:00")[0], 6), parse_dec("+05*07")[1]
    (-0.218166, False)
    """
    m = _DEC_RE.match(text)
    if not m:
        raise ProtocolError(f"cannot read Dec reply {text!r} (expected sDD*MM:SS or sDD*MM)")
    sign, d, mi, s, frac = m.groups()
    d, mi = int(d), int(mi)
    sec = (int(s) + (float("0." + frac) if frac else 0.0)) if s is not None else 0.0
    if mi > 59 or sec >= 60.0 or d + mi / 60.0 + sec / 3600.0 > 90.0:
        raise ProtocolError(f"Dec reply {text!r} out of range")
    val = math.radians(d + mi / 60.0 + sec / 3600.0)
    return (-val if sign == "-" else val), s is not None
