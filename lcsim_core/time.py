"""Times: conversion of user input to astropy ``Time``, time grids, Julian dates, SPICE ET, GMST,
and the Earth-orientation (IERS) coverage check.

All functions accept anything :func:`as_time` accepts (astropy ``Time``, ``datetime``, ISO
string, or a sequence of those; UTC unless the input says otherwise) and return float64 numpy
arrays with the shape of the time input (a scalar time gives a 0-d result).

Earth orientation: :mod:`lcsim_core` switches astropy's IERS auto-download off, so only the
table bundled in ``astropy-iers-data`` is used. Past its last row astropy holds UT1-UTC at the
last value and uses the 50-year mean pole; :func:`check_eop` says so in one warning line and
how much accuracy that costs, and :func:`quiet_eop` silences astropy's own repeated warnings.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import warnings
from functools import lru_cache

import erfa
import numpy as np
from astropy import units as u
from astropy.time import Time
from astropy.utils import iers
from astropy.utils.exceptions import AstropyWarning

from .constants import ARCSEC_PER_RAD, OMEGA_EARTH, WGS84_A_M
from .errors import InputError

__all__ = ["as_time", "time_grid", "et", "jd_utc", "jd_tt", "gmst_rad", "check_eop", "quiet_eop",
           "eop_table_range", "load_eop_table", "EOPWarning", "J2000_JD"]

J2000_JD = 2451545.0
"""Julian date of the J2000.0 epoch (TDB/TT), days."""

# Earth rotation: arcsec per second of UT1 (15.041) and equatorial surface speed (465.1 m/s).
_ROT_ARCSEC_PER_S = OMEGA_EARTH * ARCSEC_PER_RAD
_EQUATOR_M_PER_S = OMEGA_EARTH * WGS84_A_M


class EOPWarning(UserWarning):
    """Requested times lie outside the bundled IERS Earth-orientation table."""


def as_time(t, *, source: str | None = None, field: str | None = None) -> Time:
    """Convert ``t`` to an astropy ``Time``.

    Accepts a ``Time`` (returned unchanged), a ``datetime`` (naive means UTC), an ISO/ISOT
    string, or a sequence of those. Raises :class:`InputError` (naming ``source``/``field``)
    when the value cannot be read as a time.
    """
    if isinstance(t, Time):
        return t
    try:
        if isinstance(t, _dt.datetime) and t.tzinfo is not None:
            t = t.astimezone(_dt.timezone.utc).replace(tzinfo=None)
        elif isinstance(t, (list, tuple)) and len(t) and isinstance(t[0], Time):
            with quiet_eop():
                return Time(list(t))
        elif isinstance(t, (list, tuple)) and len(t) and isinstance(t[0], _dt.datetime):
            t = [x.astimezone(_dt.timezone.utc).replace(tzinfo=None) if x.tzinfo else x for x in t]
        with quiet_eop():
            return Time(t, scale="utc")
    except (ValueError, TypeError) as exc:
        raise InputError(f"cannot read {t!r} as a time (expected ISO 8601 such as "
                         f"'2024-06-17T03:00:00', a datetime or an astropy Time)"
                         f"{_time_error_detail(t, exc)}",
                         source=source, field=field) from None


def _time_error_detail(t, exc: Exception) -> str:
    """': <why>' for a time that does not parse: the ISO parser's own reason (bad month, bad hour, ...)
    rather than astropy's multi-line 'did not match any of the formats ... optional:' preamble."""
    if isinstance(t, str):
        try:
            with quiet_eop():
                Time(t.strip(), format="isot" if "T" in t else "iso", scale="utc")
        except (ValueError, TypeError) as iso_exc:
            last = [x for x in str(iso_exc).splitlines() if x.strip()][-1]
            if '"bad ' in last:                      # ERFA dtf2d: 'yielded 1 of "bad month"'
                return ": bad " + last.rsplit('"bad ', 1)[1].rstrip('"')
            return ": not in ISO 8601 form YYYY-MM-DD[THH:MM[:SS]]"
        return ""
    return ""


def time_grid(start, stop, step_s: float) -> Time:
    """Times from ``start`` to ``stop`` (inclusive when it falls on the grid) every ``step_s`` s.

    The grid is built in UTC from a single start time plus float offsets, so it is exact to
    the nanosecond over days. Raises :class:`InputError` for a non-positive step or
    ``stop < start``.
    """
    t0, t1 = as_time(start, field="start"), as_time(stop, field="stop")
    step_s = float(step_s)
    if not np.isfinite(step_s) or step_s <= 0:
        raise InputError(f"time step must be a positive number of seconds, got {step_s}",
                         field="step")
    with quiet_eop():
        span = (t1.utc - t0.utc).to_value(u.s)
    if not np.isfinite(span) or span < 0:
        raise InputError(f"stop {t1.utc.isot} is before start {t0.utc.isot}", field="stop")
    n = int(np.floor(span / step_s + 1e-9)) + 1
    with quiet_eop():
        return t0.utc + np.arange(n) * step_s * u.s


#: :func:`et` of more times than this evaluates TDB - TT (erfa's ~800-term series, ~20 us per time) only
#: at every ``_ET_NODE_EVERY``-th time and interpolates it
_ET_NODES_ABOVE = 256
_ET_NODE_EVERY = 32


def et(t) -> np.ndarray:
    """SPICE ephemeris time: TDB seconds past J2000 (float64), from astropy's TDB.

    Computed as ``((jd1 - 2451545) + jd2) * 86400`` so that the two-part Julian date keeps
    microsecond precision. For many increasing times without a location (a night's exposures) TDB - TT
    comes from astropy at every 32nd time and the last, interpolated linearly in between (cubic terms
    of a 1.7 ms annual series over minutes: below 1e-9 s; tested against astropy at every time):
    the series was a tenth of a night's simulation time.
    """
    with quiet_eop():
        t = as_time(t)
        n = t.size
        if n <= _ET_NODES_ABOVE or t.location is not None or t.ndim != 1:
            tdb = t.tdb
            return ((tdb.jd1 - J2000_JD) + tdb.jd2) * 86400.0
        tt = t.tt
        x = (tt.jd1 - J2000_JD) + tt.jd2
        if not np.all(np.diff(x) > 0):
            tdb = t.tdb
            return ((tdb.jd1 - J2000_JD) + tdb.jd2) * 86400.0
        idx = np.unique(np.r_[np.arange(0, n, _ET_NODE_EVERY), n - 1])
        tdb_n = tt[idx].tdb
        d_n = ((tdb_n.jd1 - tt.jd1[idx]) + (tdb_n.jd2 - tt.jd2[idx])) * 86400.0     # TDB - TT at the nodes, s
        return x * 86400.0 + np.interp(x, x[idx], d_n)


def jd_utc(t) -> np.ndarray:
    """Julian date in UTC, days (float64; about 20 microseconds resolution)."""
    with quiet_eop():
        x = as_time(t).utc
    return x.jd1 + x.jd2


def jd_tt(t) -> np.ndarray:
    """Julian date in TT, days (float64)."""
    with quiet_eop():
        x = as_time(t).tt
    return x.jd1 + x.jd2


def gmst_rad(t, model: str = "IAU2006") -> np.ndarray:
    """Greenwich mean sidereal time in radians, [0, 2 pi).

    ``model``: ``"IAU2006"`` (erfa ``gmst06``, consistent with the CIO-based frames) or
    ``"IAU1982"`` (``gmst82``, the angle that defines the SGP4 TEME frame).
    """
    x = as_time(t)
    with quiet_eop():
        ut1 = x.ut1
        if model == "IAU2006":
            tt = x.tt
            return erfa.gmst06(ut1.jd1, ut1.jd2, tt.jd1, tt.jd2)
        if model == "IAU1982":
            return erfa.gmst82(ut1.jd1, ut1.jd2)
    raise InputError(f"unknown GMST model {model!r} (expected 'IAU2006' or 'IAU1982')",
                     field="model")


def _eop_cache_path():
    """Where the parsed IERS table is kept between runs: ``$LCSIM_CACHE`` (or ``$XDG_CACHE_HOME/lcsim``,
    ``~/.cache/lcsim``), one file per astropy / astropy-iers-data version and bundled file state; None
    when no cache directory can be named (``LCSIM_CACHE`` set to an empty string switches it off)."""
    import hashlib
    import os
    from pathlib import Path

    import astropy

    env = os.environ.get("LCSIM_CACHE")
    if env is not None and not env.strip():
        return None
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "lcsim"
    key = [astropy.__version__, str(iers.conf.auto_download), str(iers.conf.auto_max_age)]
    for f in (iers.IERS_A_FILE, iers.IERS_B_FILE):
        try:
            st = os.stat(f)
        except OSError:
            return None
        key += [str(f), str(st.st_size), str(st.st_mtime_ns)]
    return base / f"iers_auto_{hashlib.sha256('|'.join(key).encode()).hexdigest()[:16]}.pickle"


def load_eop_table():
    """astropy's Earth-orientation table (``IERS_Auto``, the bundled IERS-A and -B files combined),
    parsed once and kept in the user's cache (:func:`_eop_cache_path`): astropy parses the two text
    files on every first use in a process (~0.9 s, a tenth of a default night's run time); the
    cached copy loads in ~0.03 s. The cache is keyed on the astropy version, the IERS settings and
    the bundled files' size and modification time, so an update of either re-parses; any problem
    with it (unreadable, foreign content, read-only disk) falls back to astropy's own reading.
    The table is installed where astropy looks for it (``IERS_Auto.iers_table``), so every later
    UT1 / polar-motion look-up in the process uses the same values astropy would have read."""
    import pickle

    if iers.IERS_Auto.iers_table is not None:
        return iers.earth_orientation_table.get()
    path = _eop_cache_path()
    if path is not None and path.is_file():
        try:
            with open(path, "rb") as fh:
                table = pickle.load(fh)
            if isinstance(table, iers.IERS_Auto) and len(table) > 0 and "UT1_UTC" in table.colnames:
                iers.IERS_Auto.iers_table = table
                return iers.earth_orientation_table.get()
        except Exception:  # noqa: BLE001 - a bad cache file is re-made, never fatal
            pass
    table = iers.earth_orientation_table.get()
    if path is not None and isinstance(table, iers.IERS_Auto):
        try:
            from .io import atomic_path

            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as fh:
                    pickle.dump(table, fh, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:  # noqa: BLE001 - no cache: the next run parses again
            pass
    return table


@lru_cache(maxsize=1)
def eop_table_range() -> tuple[float, float]:
    """(first, last) MJD (UTC) of the bundled IERS table that astropy uses for UT1-UTC and
    polar motion."""
    table = load_eop_table()
    mjd = np.asarray(table["MJD"].to_value(u.d) if hasattr(table["MJD"], "unit") and
                     table["MJD"].unit is not None else table["MJD"], dtype=float)
    return float(mjd[0]), float(mjd[-1])


_warned: set[str] = set()


def _date(mjd: float) -> str:
    with quiet_eop():
        return Time(mjd, format="mjd", scale="utc").iso[:10]


def check_eop(t, *, once: bool = True) -> bool:
    """Warn (one line, :class:`EOPWarning`) when any of ``t`` lies outside the bundled IERS
    table; return True when so.

    Past the table astropy holds UT1-UTC at its last value and uses the 50-year mean pole,
    so Earth-rotation errors grow by up to about 1 ms per day (bounded by the 0.9 s leap
    second rule, i.e. up to about 14 arcsec of Earth rotation or 420 m at the equator) and the
    pole is off by up to about 0.5 arcsec (15 m on the ground). Satellite directions from a
    station then err by up to the station displacement over the range; Sun and Moon directions
    in the celestial frame are unaffected. With ``once`` (default) each side (before/after)
    warns once per process.
    """
    with quiet_eop():
        mjd = np.atleast_1d(as_time(t).utc.mjd)
    first, last = eop_table_range()
    outside = False
    if np.any(mjd > last + 1.0):
        outside = True
        days = float(np.max(mjd) - last)
        if not (once and "after" in _warned):
            _warned.add("after")
            dut1_s = min(0.9, 1e-3 * days)
            warnings.warn(
                f"lcsim: times up to {_date(np.max(mjd))} are {days:.0f} "
                f"days past the bundled IERS table (ends {_date(last)}): "
                f"UT1-UTC is held at its last value and polar motion set to the mean pole, so "
                f"Earth rotation may be off by up to ~{dut1_s:.2g} s "
                f"(~{dut1_s * _ROT_ARCSEC_PER_S:.2g} arcsec, ~{dut1_s * _EQUATOR_M_PER_S:.0f} m "
                f"at the equator) plus ~0.5 arcsec (~15 m) of pole error (and UTC is 1 s off per "
                f"unlisted leap second); update astropy-iers-data for precise pointing",
                EOPWarning, stacklevel=2)
    if np.any(mjd < first - 1.0):
        outside = True
        if not (once and "before" in _warned):
            _warned.add("before")
            warnings.warn(
                f"lcsim: times from {_date(np.min(mjd))} are before the "
                f"bundled IERS table (starts {_date(first)}): UT1-UTC and "
                f"polar motion are extrapolated, Earth rotation may be off by seconds "
                f"(tens of arcsec, hundreds of metres at the equator)", EOPWarning, stacklevel=2)
    return outside


@contextlib.contextmanager
def quiet_eop():
    """Silence astropy/erfa warnings about times outside the IERS and leap-second tables
    (report them once with :func:`check_eop` instead)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=erfa.ErfaWarning)
        warnings.filterwarnings("ignore", category=AstropyWarning, message=".*IERS.*")
        warnings.filterwarnings("ignore", category=AstropyWarning, message=".*polar motion.*")
        warnings.filterwarnings("ignore", category=iers.IERSWarning)
        yield
