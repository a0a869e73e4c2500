"""Sun, Moon and planet positions through SPICE (spiceypy) and the JPL DE421 kernel shipped by
the ``skyfield-data`` package (no download).

Times go to SPICE as ephemeris time computed from astropy's TDB (:func:`lcsim_core.time.et`),
so no leap-second kernel is needed. DE421 positions are on ICRF axes (SPICE "J2000", which
SPICE takes as the ICRF), the axes of GCRS, and cover 1899-07-29 to 2053-10-09.

Geocentric results are *geometric* by default (``abcorr="NONE"``: where the body is at the
instant). ``abcorr="LT+S"`` gives the apparent direction (light time and stellar aberration of
the observer's barycentric velocity, SPICE conventions). With ``observer`` (an astropy
``EarthLocation``) the result is the vector from the station to the body, and ``"LT+S"`` then
includes the station's diurnal velocity: the topocentric apparent direction of astronomy
(astropy's ``get_body(name, t, location)`` on GCRS axes agrees to milliarcseconds; the
remainder is relativistic light deflection, < 0.01 arcsec for the Moon).
"""
from __future__ import annotations

import threading
from functools import lru_cache
from pathlib import Path

import numpy as np
import spiceypy
from astropy.coordinates import EarthLocation
from spiceypy.utils.exceptions import SpiceyError

from .errors import InputError
from .constants import OMEGA_EARTH
from .frames import apply_matrix, itrs_to_gcrs_matrix, station_itrs
from .time import as_time, et as _et

__all__ = ["kernel_path", "body_gcrs", "sun_gcrs", "moon_gcrs", "ABCORR"]

ABCORR = ("NONE", "LT", "LT+S", "CN", "CN+S")
"""Aberration corrections accepted (SPICE names)."""

_LOCK = threading.Lock()  # CSPICE is not thread-safe; the planner runs workers in threads.


def kernel_path() -> Path:
    """Path of the DE421 SPK kernel inside the installed ``skyfield-data`` package."""
    import skyfield_data
    path = Path(skyfield_data.__file__).resolve().parent / "data" / "de421.bsp"
    if not path.exists():
        raise FileNotFoundError(f"DE421 kernel not found at {path}; reinstall skyfield-data")
    return path


@lru_cache(maxsize=1)
def _furnish() -> str:
    path = str(kernel_path())
    with _LOCK:
        spiceypy.furnsh(path)
    return path


def _observer_states(location: EarthLocation, t) -> np.ndarray:
    """Station GCRS state (n, 6) in km and km/s: rotation of the ITRS position and of
    omega x r (the Earth-rotation velocity; precession and polar-motion rates are < 1e-6 of
    it)."""
    m = itrs_to_gcrs_matrix(t)
    r_itrs = station_itrs(location)
    v_itrs = OMEGA_EARTH * np.array([-r_itrs[1], r_itrs[0], 0.0])
    return np.concatenate([apply_matrix(m, r_itrs), apply_matrix(m, v_itrs)], axis=-1) / 1e3


def body_gcrs(name: str, t, *, abcorr: str = "NONE",
              observer: EarthLocation | None = None) -> np.ndarray:
    """Position of body ``name`` (a SPICE name or NAIF id in DE421: "SUN", "MOON", "EARTH",
    "MARS BARYCENTER", ...) relative to the Earth's centre, on GCRS/J2000 axes, in metres;
    shape (n, 3) for n times (a scalar time gives (1, 3)).

    ``abcorr``: one of :data:`ABCORR`. ``observer``: give the station-to-body vector
    instead (topocentric), with the correction applied for that station.
    Raises :class:`InputError` for an unknown body, correction, or a time outside DE421.
    """
    abcorr = str(abcorr).upper().replace(" ", "")
    if abcorr not in ABCORR:
        raise InputError(f"unknown aberration correction {abcorr!r}; expected one of {ABCORR}",
                         field="abcorr")
    t = as_time(t)
    t = t.reshape(-1) if t.isscalar else t.ravel()
    ets = np.atleast_1d(_et(t))
    _furnish()
    target = str(name).upper()
    try:
        with _LOCK:
            if observer is None:
                pos, _ = spiceypy.spkpos(target, ets, "J2000", abcorr, "EARTH")
                out = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
            else:
                states = _observer_states(observer, t)
                out = np.empty((len(ets), 3))
                for i, (e, s) in enumerate(zip(ets, states)):
                    st, _ = spiceypy.spkcvo(target, float(e), "J2000", "OBSERVER", abcorr, s,
                                            float(e), "EARTH", "J2000")
                    out[i] = st[:3]
    except SpiceyError as exc:
        short = getattr(exc, "short", "") or ""
        if "INSUFFDATA" in short or "INSUFFDATA" in str(exc):
            raise InputError(f"time outside the DE421 ephemeris (1899-07-29 to 2053-10-09) "
                             f"for {target}", field="time") from None
        raise InputError(f"SPICE cannot compute body {target!r}: "
                         f"{short or str(exc).strip().splitlines()[0]}", field="name") from None
    return out * 1e3


def sun_gcrs(t, *, abcorr: str = "NONE", observer: EarthLocation | None = None) -> np.ndarray:
    """Sun position (n, 3) in metres relative to the Earth's centre (or to ``observer``),
    GCRS/J2000 axes; see :func:`body_gcrs`."""
    return body_gcrs("SUN", t, abcorr=abcorr, observer=observer)


def moon_gcrs(t, *, abcorr: str = "NONE", observer: EarthLocation | None = None) -> np.ndarray:
    """Moon position (n, 3) in metres relative to the Earth's centre (or to ``observer``),
    GCRS/J2000 axes; see :func:`body_gcrs`."""
    return body_gcrs("MOON", t, abcorr=abcorr, observer=observer)
