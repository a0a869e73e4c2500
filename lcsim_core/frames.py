"""Reference frames: TEME (SGP4 output), ITRS (Earth-fixed), GCRS (geocentric, ICRS/J2000 axes)
and topocentric directions from a station.

The fast path: astropy computes the per-time rotation matrices once (IAU 2006/2000A
precession-nutation, ERA, polar motion and UT1 from the bundled IERS table, GMST 1982 for
TEME), and numpy applies them to any number of objects. The matrices are the ones astropy's
own frame graph uses for TEME -> ITRS -> CIRS -> GCRS; tests check them against
``SkyCoord.transform_to``.

Conventions: positions in metres, n times along the last-but-one axis (``(..., n, 3)``).
Topocentric directions are *geometric*: the straight line from the station to the object at
the same instant, with no light-time or aberration correction, as skyfield's
``(satellite - topos).at(t)``. For satellites this is the convention that TLE-based
pointing and planning use (light time at GEO is 0.12 s, i.e. up to 0.4 km of motion, and
diurnal aberration 0.3 arcsec; apply them explicitly where a precise pointing model needs
them). For the Sun and Moon, :mod:`lcsim_core.ephemeris` provides apparent directions.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from astropy import units as u
from astropy.coordinates import EarthLocation
from astropy.coordinates.builtin_frames import intermediate_rotation_transforms as _irt

from .constants import OMEGA_EARTH
from .time import as_time, check_eop, quiet_eop

__all__ = ["teme_to_gcrs_matrix", "itrs_to_gcrs_matrix", "gcrs_to_itrs_matrix", "teme_to_gcrs",
           "apply_matrix", "station_itrs", "station_gcrs", "enu_matrix", "topocentric",
           "Topocentric"]



def _times(t):
    t = as_time(t)
    t = t.reshape(-1) if t.isscalar else t.ravel()
    check_eop(t)
    return t


def _transpose(m: np.ndarray) -> np.ndarray:
    return np.swapaxes(m, -1, -2)


_C2I_NODE_DAYS = 1.0 / 24.0


def _gcrs_to_cirs(t) -> np.ndarray:
    """erfa's IAU 2006/2000A GCRS -> CIRS matrices (n, 3, 3). For more than 64 times they are
    computed on hourly nodes and interpolated linearly per element: precession-nutation
    changes slowly (the fastest sizeable nutation terms have periods of days), so the
    interpolation error is below 1e-10 rad (tested), and it saves the series evaluation at
    every time."""
    n = len(t)
    if n <= 64:
        return _irt.gcrs_to_cirs_mat(t)
    tt = t.tt
    x = (tt.jd1 - tt.jd1[0]) + (tt.jd2 - tt.jd2[0])
    lo, hi = float(x.min()), float(x.max())
    m = int(np.ceil((hi - lo) / _C2I_NODE_DAYS)) + 1
    if m * 4 >= n:
        return _irt.gcrs_to_cirs_mat(t)
    nodes = np.linspace(lo, hi, m + 1)
    tn = tt[0] + nodes * u.day
    mat = _irt.gcrs_to_cirs_mat(tn).reshape(-1, 9)
    out = np.empty((n, 9))
    for i in range(9):
        out[:, i] = np.interp(x, nodes, mat[:, i])
    return out.reshape(n, 3, 3)


def gcrs_to_itrs_matrix(t) -> np.ndarray:
    """Rotation matrices (n, 3, 3) taking GCRS vectors to ITRS: ``r_itrs = M @ r_gcrs``.

    ``M = W(xp, yp) R3(ERA) C(X, Y, s)`` with the IAU 2006/2000A CIO-based bias-precession-
    nutation matrix ``C``, the Earth rotation angle from UT1 and polar motion ``W``; exactly
    astropy's GCRS -> CIRS -> ITRS chain.
    """
    t = _times(t)
    with quiet_eop():
        return _irt.cirs_to_itrs_mat(t) @ _gcrs_to_cirs(t)


def itrs_to_gcrs_matrix(t) -> np.ndarray:
    """Rotation matrices (n, 3, 3) taking ITRS vectors to GCRS (transpose of
    :func:`gcrs_to_itrs_matrix`)."""
    return _transpose(gcrs_to_itrs_matrix(t))


def teme_to_gcrs_matrix(t) -> np.ndarray:
    """Rotation matrices (n, 3, 3) taking TEME (SGP4's true equator, mean equinox of date)
    vectors to GCRS.

    TEME -> ITRS is ``W R3(GMST82)`` (AIAA 2006-6753, as astropy's ``teme_to_itrs_mat``),
    then ITRS -> GCRS as :func:`itrs_to_gcrs_matrix`. Polar motion cancels in the product.
    """
    t = _times(t)
    with quiet_eop():
        c2i = _gcrs_to_cirs(t)
        cirs_to_itrs = _irt.cirs_to_itrs_mat(t)
        teme_to_itrs = _irt.teme_to_itrs_mat(t)
    return _transpose(c2i) @ _transpose(cirs_to_itrs) @ teme_to_itrs


def apply_matrix(m: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Apply per-time matrices ``m`` (n, 3, 3) to vectors ``r`` of shape (3,), (n, 3) or
    (..., n, 3); returns (n, 3) or the shape of ``r`` (float64, C-contiguous). Many objects
    at once go through one batched matmul over the n times."""
    r = np.asarray(r, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    if r.ndim == 1:
        return m @ r
    if r.ndim == 2:
        return np.matmul(m, r[:, :, None])[:, :, 0]
    n = r.shape[-2]
    r3 = np.ascontiguousarray(r).reshape(-1, n, 3)
    out = np.empty(r3.shape)
    np.matmul(r3.transpose(1, 0, 2), np.swapaxes(m, 1, 2), out=out.transpose(1, 0, 2))
    return out.reshape(r.shape)


def teme_to_gcrs(r_teme_m: np.ndarray, t) -> np.ndarray:
    """TEME positions (or velocities, neglecting the tiny frame-rate terms) (..., n, 3) ->
    GCRS, same shape and units."""
    return apply_matrix(teme_to_gcrs_matrix(t), r_teme_m)


def station_itrs(location: EarthLocation) -> np.ndarray:
    """Station position in ITRS (WGS-84 geodetic location), shape (3,), metres."""
    return np.array([location.x.to_value("m"), location.y.to_value("m"),
                     location.z.to_value("m")], dtype=np.float64).reshape(3)


def station_gcrs(location: EarthLocation, t) -> np.ndarray:
    """Station position in GCRS, shape (n, 3), metres (geometric; the same rotation as
    astropy's ``EarthLocation.get_gcrs_posvel`` position)."""
    return apply_matrix(itrs_to_gcrs_matrix(t), station_itrs(location))


def enu_matrix(lat_rad: float, lon_rad: float) -> np.ndarray:
    """Rotation (3, 3) from ITRS (Earth-fixed) axes to local East, North, Up at geodetic
    latitude ``lat_rad`` and longitude ``lon_rad`` (Up is the ellipsoid normal, thesis eq 2.54
    with the geodetic latitude as corrected in ERRATA)."""
    sl, cl = np.sin(lat_rad), np.cos(lat_rad)
    so, co = np.sin(lon_rad), np.cos(lon_rad)
    return np.array([[-so, co, 0.0],
                     [-sl * co, -sl * so, cl],
                     [cl * co, cl * so, sl]])


@dataclass
class Topocentric:
    """Geometric directions from a station to objects, arrays of shape (..., n).

    az_rad: azimuth from North through East, [0, 2 pi); el_rad: elevation above the ellipsoid
    tangent plane; range_m; los_gcrs: unit line-of-sight vectors (..., n, 3) on GCRS axes;
    los_enu: the same in East-North-Up; station_gcrs_m: station position (n, 3);
    ra_rad/dec_rad: topocentric right ascension [0, 2 pi) / declination on GCRS (ICRS/J2000)
    axes, computed on first access (planning rarely needs them).
    """

    az_rad: np.ndarray
    el_rad: np.ndarray
    range_m: np.ndarray
    los_gcrs: np.ndarray
    los_enu: np.ndarray
    station_gcrs_m: np.ndarray

    @cached_property
    def ra_rad(self) -> np.ndarray:
        return _angle_0_2pi(np.arctan2(self.los_gcrs[..., 1], self.los_gcrs[..., 0]))

    @cached_property
    def dec_rad(self) -> np.ndarray:
        los = self.los_gcrs
        return np.arctan2(los[..., 2], np.hypot(los[..., 0], los[..., 1]))


def _angle_0_2pi(a: np.ndarray) -> np.ndarray:
    """Map arctan2 output (-pi, pi] to [0, 2 pi) in place, without rounding -0 up to 2 pi."""
    np.add(a, 2 * np.pi, out=a, where=a < 0.0)
    a[a >= 2 * np.pi] = 0.0
    return a


def topocentric(r_gcrs_m: np.ndarray, t, location: EarthLocation, *,
                gcrs_to_itrs: np.ndarray | None = None) -> Topocentric:
    """Geometric topocentric Az/El, RA/Dec and range of GCRS positions (..., n, 3) from
    ``location`` at times ``t`` (n).

    ``gcrs_to_itrs`` may pass precomputed :func:`gcrs_to_itrs_matrix` (n, 3, 3) to avoid
    recomputing it for several calls at the same times.
    """
    m = gcrs_to_itrs_matrix(t) if gcrs_to_itrs is None else gcrs_to_itrs
    r_st_itrs = station_itrs(location)
    st_gcrs = apply_matrix(_transpose(m), r_st_itrs)
    los = np.asarray(r_gcrs_m, dtype=np.float64) - st_gcrs
    rng = np.sqrt(np.einsum("...i,...i->...", los, los))
    los /= rng[..., None]
    enu = enu_matrix(location.lat.to_value("rad"), location.lon.to_value("rad"))
    local = apply_matrix(enu[None] @ m, los)
    az = _angle_0_2pi(np.arctan2(local[..., 0], local[..., 1]))
    el = np.arctan2(local[..., 2], np.hypot(local[..., 0], local[..., 1]))
    return Topocentric(az, el, rng, los, local, st_gcrs)
