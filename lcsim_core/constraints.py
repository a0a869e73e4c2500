"""Observer constraints (thesis 2.5.7), vectorized over objects x times.

- Earth penumbra: the fraction ``f_Sun`` of the solar disk visible from the object
  (thesis 2.96-2.98, rebuilt on the sphere, see :func:`penumbra_fraction`).
- Moon exclusion (2.100): the topocentric angle between object and Moon.
- Minimum elevation (2.101, corrected in ERRATA): the true topocentric elevation in the
  station's East-North-Up frame (geodetic vertical), against the fixed limit and an optional
  azimuth-dependent horizon mask.
- Station darkness: the Sun's geometric topocentric altitude at or below a limit.
- SNR (2.99): a hook. Until an ``snr_fn`` is supplied the SNR is *not evaluated* and never
  counted as passed (``ConstraintResult.snr_evaluated`` is False, ``snr_ok`` is None and
  ``observable`` is the geometric result only).

Arrays: object positions (k, n, 3) in metres on GCRS axes; per-time quantities (n,) or
(n, 3); masks (k, n). The per-time work (station position, GCRS->ENU matrices, Sun, Moon)
is done once in :func:`station_frame` and shared by every object chunk.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Callable

import numpy as np

from . import ephemeris, frames
from .constants import R_SUN_M, WGS84_A_M, WGS84_B_M
from .errors import InternalError



# --------------------------------------------------------------------------- penumbra
def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def earth_limb_radius_m(r_obj_m: np.ndarray, r_sun_m: np.ndarray) -> np.ndarray:
    """Radius (m) of the WGS-84 ellipsoid at the Earth limb point that faces the Sun from the object.

    The limb that covers the Sun for an object near the shadow is the tangent point of the
    line of sight on the object's side of the shadow axis: ``T = cos(b) r_hat + sin(b) p_hat``
    with ``cos(b) = a / |r|`` and ``p_hat`` the part of the Sun direction perpendicular to
    ``r_hat``. The radius is the ellipsoid's geocentric radius at T's geocentric latitude,
    taken from the GCRS z axis (the ~0.3 deg precession of the pole since J2000 changes it by
    under 0.1 km). Thesis 2.96 uses the radius below the object instead, which for a GEO
    object on the equator gives the equatorial radius even when the limb in question lies
    at 23 deg latitude (21 km, i.e. up to a few per cent of f_Sun in the penumbra).
    """
    r = np.asarray(r_obj_m, dtype=np.float64)
    s = np.asarray(r_sun_m, dtype=np.float64) - r
    ro = _norm(r)
    r_hat = r / ro[..., None]
    s_hat = s / _norm(s)[..., None]
    perp = s_hat - np.einsum("...i,...i->...", s_hat, r_hat)[..., None] * r_hat
    pn = _norm(perp)
    p_hat_z = np.divide(perp[..., 2], pn, out=np.zeros_like(pn), where=pn > 1e-15)
    cos_b = np.clip(WGS84_A_M / ro, -1.0, 1.0)
    sin_lat = np.clip(cos_b * r_hat[..., 2] + np.sqrt(1.0 - cos_b ** 2) * p_hat_z, -1.0, 1.0)
    cos2 = 1.0 - sin_lat ** 2
    return WGS84_A_M * WGS84_B_M / np.sqrt(WGS84_B_M ** 2 * cos2 + WGS84_A_M ** 2 * sin_lat ** 2)


def _cap_sr(x: np.ndarray) -> np.ndarray:
    """Solid angle (sr) of a spherical cap of angular radius x: 2 pi (1 - cos x), written stably."""
    return 4.0 * np.pi * np.sin(0.5 * x) ** 2


def cap_overlap_sr(a: np.ndarray, b: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Solid angle (sr) of the intersection of two spherical caps (angular radii a, b; centre distance d).

    Exact on the sphere for ``|a - b| < d < a + b``: with P a crossing point of the two
    boundaries, the spherical triangle (centre A, centre B, P) has sides a = AP, b = BP and
    d = AB, angles ``alpha`` at A, ``beta`` at B and ``gamma`` at P, and the lens is two sectors
    minus the kite ``A-P-B-P'``:
    ``2 [alpha (1 - cos a) + beta (1 - cos b) - (alpha + beta + gamma - pi)]``.
    The angles come from the half-angle (tangent) formulas, which stay accurate when the
    triangle is nearly flat (the contact and full-cover limits), where the law of cosines
    loses half the digits. Outside the range the result is 0 (apart) or the smaller cap.
    """
    a, b, d = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float), np.asarray(d, float))
    s = 0.5 * (a + b + d)
    sa, sb, sd, ss = (np.sin(np.clip(x, 0.0, np.pi)) for x in (s - a, s - b, s - d, s))
    alpha = 2.0 * np.arctan2(np.sqrt(sa * sd), np.sqrt(ss * sb))   # at centre A, opposite side b
    beta = 2.0 * np.arctan2(np.sqrt(sb * sd), np.sqrt(ss * sa))    # at centre B, opposite side a
    gamma = 2.0 * np.arctan2(np.sqrt(sa * sb), np.sqrt(ss * sd))   # at P, opposite side d
    excess = alpha + beta + gamma - np.pi
    lens = 2.0 * (alpha * 2.0 * np.sin(0.5 * a) ** 2 + beta * 2.0 * np.sin(0.5 * b) ** 2 - excess)
    small = np.minimum(_cap_sr(a), _cap_sr(b))
    out = np.clip(lens, 0.0, small)
    out = np.where(d >= a + b, 0.0, out)
    return np.where(d <= np.abs(a - b), small, out)


def penumbra_fraction(r_obj_m: np.ndarray, r_sun_m: np.ndarray, earth_radius_m: float | np.ndarray | None = None,
                      *, skip: bool = True) -> np.ndarray:
    """Fraction f_Sun in [0, 1] of the solar disk visible from the object (thesis 2.96-2.98).

    ``r_obj_m`` and ``r_sun_m`` are geocentric positions (..., 3) in metres on the same axes
    (broadcast). The Sun is a uniform disk (no limb darkening) of radius :data:`R_SUN_M`; the
    Earth a sphere of radius ``earth_radius_m`` (default: the WGS-84 radius at the limb
    point facing the Sun, :func:`earth_limb_radius_m`; no atmosphere). Seen from the object,
    Sun and Earth are spherical caps of angular radii ``asin(R_sun / |r_sun - r|)`` and
    ``asin(R_E / |r|)``, ``eps`` apart; f_Sun = 1 - overlap / cap(Sun), with the overlap of two
    caps computed exactly on the sphere (:func:`cap_overlap_sr`). The thesis's planar
    circle-overlap (2.98, correct as printed for circles in a plane) on the same angular radii
    errs by 2.2e-4 for LEO at 500 km, where the Earth's disk is ~68 deg in radius and its limb
    curves on the sky like a circle of radius tan(68 deg), not 68 deg (2.5e-5 at GEO); the
    spherical form agrees with a brute-force integration of the disk to 1.4e-5, the
    integration's own error (tests/test_constraints.py). Umbra gives exactly 0, full Sun
    exactly 1; an annulus (Sun wider than Earth, beyond the umbra tip) 1 - cap(Earth)/cap(Sun).

    ``skip`` (default True): the overlap geometry is evaluated only where it can differ from
    0 or 1. The test is exact and needs no trigonometry: full Sun iff
    ``cos eps <= cos(e_s + e_e) = cos e_s cos e_e - sin e_s sin e_e``, using the equatorial
    radius (the largest possible) so the test is conservative for the default radius; points
    inside the Earth are never skipped.
    ``skip=False`` evaluates the overlap everywhere (the reference the skip is tested against).
    Non-finite positions give NaN.
    """
    r, rs_vec = np.broadcast_arrays(np.asarray(r_obj_m, dtype=np.float64),
                                    np.asarray(r_sun_m, dtype=np.float64) - np.asarray(r_obj_m, dtype=np.float64))
    shape = r.shape[:-1]
    r, rs_vec = r.reshape(-1, 3), rs_vec.reshape(-1, 3)
    ro, rs = _norm(r), _norm(rs_vec)
    re_all = None if earth_radius_m is None else np.broadcast_to(np.asarray(earth_radius_m, float), shape).ravel()
    f = np.ones(ro.shape)
    if skip:
        cos_eps = -np.einsum("...i,...i->...", rs_vec, r) / (rs * ro)
        r_big = WGS84_A_M if re_all is None else re_all
        sin_e = np.minimum(r_big / ro, 1.0)
        sin_s = np.minimum(R_SUN_M / rs, 1.0)
        cos_e, cos_s = np.sqrt(1.0 - sin_e ** 2), np.sqrt(1.0 - sin_s ** 2)
        idx = np.nonzero((cos_eps > cos_s * cos_e - sin_s * sin_e) | (ro <= r_big))[0]
    else:
        idx = np.arange(ro.size)
    if idx.size:
        rr, ss = r[idx], rs_vec[idx]
        re = earth_limb_radius_m(rr, rr + ss) if re_all is None else re_all[idx]
        a = np.arcsin(np.minimum(R_SUN_M / rs[idx], 1.0))           # Sun angular radius
        b = np.arcsin(np.minimum(re / ro[idx], 1.0))                 # Earth angular radius
        d = np.arctan2(_norm(np.cross(-ss, rr)), -np.einsum("...i,...i->...", ss, rr))
        frac = 1.0 - cap_overlap_sr(a, b, d) / _cap_sr(a)
        frac = np.where(ro[idx] <= re, 0.0, frac)                    # inside the Earth: no sunlight
        f[idx] = np.clip(frac, 0.0, 1.0)
    f[~(np.isfinite(ro) & np.isfinite(rs))] = np.nan       # failed propagation stays unknown
    return f.reshape(shape) if shape else f[0]


# --------------------------------------------------------------------------- station frame
@dataclass
class StationFrame:
    """Per-time geometry of a station, computed once for all objects.

    times: astropy Time (n); r_obs_m (n, 3) station position (GCRS); gcrs_to_enu (n, 3, 3);
    r_sun_m, r_moon_m (n, 3) geocentric (GCRS, geometric); sun_alt_rad (n,) geometric
    topocentric Sun altitude.
    """

    times: Any
    r_obs_m: np.ndarray
    gcrs_to_enu: np.ndarray
    r_sun_m: np.ndarray
    r_moon_m: np.ndarray
    sun_alt_rad: np.ndarray


def _station_axes(t, station) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(r_obs (n,3) GCRS, GCRS -> ENU (n,3,3), geocentric Sun (n,3)) at times ``t``: one SPICE Sun call."""
    loc = station.location
    g2i = frames.gcrs_to_itrs_matrix(t)
    enu = frames.enu_matrix(loc.lat.to_value("rad"), loc.lon.to_value("rad"))
    g2e = enu[None] @ g2i
    r_obs = frames.apply_matrix(np.swapaxes(g2i, -1, -2), frames.station_itrs(loc))
    r_sun = np.asarray(ephemeris.sun_gcrs(t), dtype=np.float64).reshape(-1, 3)
    return r_obs, g2e, r_sun


def _sun_alt(r_obs: np.ndarray, g2e: np.ndarray, r_sun: np.ndarray) -> np.ndarray:
    sun_rel = r_sun - r_obs
    return np.arcsin(np.einsum("ni,ni->n", sun_rel, g2e[:, 2, :]) / _norm(sun_rel))


def station_frame(t, station) -> StationFrame:
    """Compute the per-time station geometry (see :class:`StationFrame`) at times ``t``: the Sun and the
    Moon are each evaluated once."""
    r_obs, g2e, r_sun = _station_axes(t, station)
    r_moon = np.asarray(ephemeris.moon_gcrs(t), dtype=np.float64).reshape(-1, 3)
    return StationFrame(t, r_obs, g2e, r_sun, r_moon, _sun_alt(r_obs, g2e, r_sun))


def sun_altitude_rad(t, station) -> np.ndarray:
    """Geometric topocentric altitude (rad) of the Sun's centre at the station, (n,) (no Moon evaluated)."""
    return _sun_alt(*_station_axes(t, station))


def station_dark(t, station, sun_alt_max_deg: float | None = None) -> np.ndarray:
    """True where the Sun's altitude is at or below ``sun_alt_max_deg`` (default: the station's limit)."""
    lim = station.constraints.sun_altitude_max_deg if sun_alt_max_deg is None else sun_alt_max_deg
    return sun_altitude_rad(t, station) <= math.radians(lim)


def elevation_rad(r_obj_m: np.ndarray, frame: StationFrame) -> tuple[np.ndarray, np.ndarray]:
    """True topocentric (elevation, range) of GCRS positions (k, n, 3) from the station.

    Elevation (rad) is measured from the ellipsoid tangent plane (ERRATA 2.101: the vector is
    r_obj - r_obs, the vertical is the geodetic normal); range in metres. Geometric: no
    refraction, no light time. Only the Up row of the ENU rotation is applied;
    :func:`azimuth_rad` gives the azimuth when it is needed.
    """
    r = np.asarray(r_obj_m, dtype=np.float64)
    up = frame.gcrs_to_enu[:, 2, :]
    obs = frame.r_obs_m
    # no (k, n, 3) temporary: |r - o|^2 = |r|^2 - 2 r.o + |o|^2 (relative error ~1e-14 at LEO ranges)
    rng = np.sqrt(np.maximum(np.einsum("...i,...i->...", r, r) - 2.0 * np.einsum("...ni,ni->...n", r, obs)
                             + np.einsum("ni,ni->n", obs, obs), 0.0))
    z = np.einsum("...ni,ni->...n", r, up) - np.einsum("ni,ni->n", obs, up)
    return np.arcsin(np.clip(z / rng, -1.0, 1.0)), rng


def azimuth_rad(r_obj_m: np.ndarray, frame: StationFrame) -> np.ndarray:
    """Topocentric azimuth (rad, from North through East, [0, 2 pi)) of GCRS positions (..., n, 3)."""
    d = np.asarray(r_obj_m, dtype=np.float64) - frame.r_obs_m
    e_, n_ = frame.gcrs_to_enu[:, 0, :], frame.gcrs_to_enu[:, 1, :]
    east = d[..., 0] * e_[:, 0] + d[..., 1] * e_[:, 1] + d[..., 2] * e_[:, 2]
    north = d[..., 0] * n_[:, 0] + d[..., 1] * n_[:, 1] + d[..., 2] * n_[:, 2]
    return np.mod(np.arctan2(east, north), 2.0 * np.pi)


def moon_separation_rad(r_obj_m: np.ndarray, r_moon_m: np.ndarray, r_obs_m: np.ndarray) -> np.ndarray:
    """Topocentric angle (rad) between object and Moon centre as seen from the station (thesis 2.100).

    Positions (..., 3) in metres on the same axes, broadcast. Computed with atan2(|u x v|, u.v),
    accurate at small and large angles.
    """
    u_ = np.asarray(r_obj_m, float) - r_obs_m
    v_ = np.asarray(r_moon_m, float) - r_obs_m
    u_, v_ = np.broadcast_arrays(u_, v_)
    return np.arctan2(_norm(np.cross(u_, v_)), np.einsum("...i,...i->...", u_, v_))


# --------------------------------------------------------------------------- evaluation
@dataclass
class Geometry:
    """Geometry of k objects at n times, handed to the SNR hook.

    frame: the :class:`StationFrame`; r_obj_m (k, n, 3) GCRS; el_rad, range_m (k, n);
    az_rad (k, n) computed on first use; moon_sep_rad, f_sun (k, n), NaN where not evaluated
    (see ``evaluated``); valid (k, n) propagation succeeded; candidate (k, n) every geometric
    constraint and darkness passed (where the SNR is needed).
    """

    frame: StationFrame
    r_obj_m: np.ndarray
    el_rad: np.ndarray
    range_m: np.ndarray
    moon_sep_rad: np.ndarray
    f_sun: np.ndarray
    valid: np.ndarray
    evaluated: np.ndarray
    candidate: np.ndarray

    @cached_property
    def az_rad(self) -> np.ndarray:
        """Topocentric azimuth (k, n), rad."""
        return azimuth_rad(self.r_obj_m, self.frame)


SnrFn = Callable[[Any, Any, Geometry], np.ndarray]


@dataclass
class ConstraintResult:
    """Boolean masks (k, n) per constraint, and the combination.

    valid: SGP4 succeeded; above: elevation above the limit and horizon mask; dark (n,): Sun
    below the altitude limit; sunlit: f_Sun > 0; moon_ok: Moon separation above the exclusion
    angle; snr_ok: SNR above the limit, or None when not evaluated (``snr_evaluated`` False);
    observable: all of the evaluated ones. ``sunlit`` and ``moon_ok`` are only computed where
    valid & above & dark (False elsewhere) unless ``evaluate(full=True)``.
    """

    valid: np.ndarray
    above: np.ndarray
    dark: np.ndarray
    sunlit: np.ndarray
    moon_ok: np.ndarray
    snr_ok: np.ndarray | None
    snr_evaluated: bool
    observable: np.ndarray
    geometry: Geometry


def evaluate(states, t, station, *, frame: StationFrame | None = None, objects: Any = None,
             snr_fn: SnrFn | None = None, sun_alt_max_deg: float | None = None,
             full: bool = False) -> ConstraintResult:
    """Evaluate every constraint for ``states`` (anything with ``r_gcrs_m`` (k, n, 3) and, optionally,
    ``error`` (k, n) SGP4 codes, 0 = ok) at times ``t`` (n) from ``station``.

    The elevation is computed everywhere; Moon separation and penumbra only where the object
    is valid, above the limit and the station dark, since nothing else needs them (``full``
    computes them everywhere, used to prove the skip safe). ``frame`` reuses a
    :func:`station_frame` for the same times. ``snr_fn(objects, t, geometry) -> snr (k, n)`` is
    called once with the geometry already computed; its values count only where
    ``geometry.candidate``.
    """
    frame = station_frame(t, station) if frame is None else frame
    r = np.asarray(states.r_gcrs_m, dtype=np.float64)
    if r.ndim != 3 or r.shape[-1] != 3 or r.shape[1] != len(frame.sun_alt_rad):
        raise InternalError(f"object positions must have shape (k, n={len(frame.sun_alt_rad)}, 3), got {r.shape}")
    err = getattr(states, "error", None)
    valid = np.all(np.isfinite(r), axis=-1)
    if err is not None:
        valid &= np.asarray(err) == 0
    cons = station.constraints
    lim = cons.sun_altitude_max_deg if sun_alt_max_deg is None else sun_alt_max_deg
    dark = frame.sun_alt_rad <= math.radians(lim)
    with np.errstate(invalid="ignore"):
        el, rng = elevation_rad(r, frame)
        if cons.horizon_mask is None:
            above = valid & (el > math.radians(cons.min_elevation_deg))
        else:
            above = valid & (el > cons.elevation_limit_rad(azimuth_rad(r, frame)))
    need = np.ones_like(valid) if full else (above & dark[None, :])
    idx = np.nonzero(need)
    moon_sep = np.full(valid.shape, np.nan)
    f_sun = np.full(valid.shape, np.nan)
    if len(idx[0]):
        r_sel = r[idx]
        moon_sep[idx] = moon_separation_rad(r_sel, frame.r_moon_m[idx[1]], frame.r_obs_m[idx[1]])
        f_sun[idx] = penumbra_fraction(r_sel, frame.r_sun_m[idx[1]])
    with np.errstate(invalid="ignore"):
        sunlit = f_sun > 0.0
        moon_ok = moon_sep > math.radians(cons.moon_exclusion_deg)
    geometric = above & dark[None, :] & sunlit & moon_ok
    geom = Geometry(frame, r, el, rng, moon_sep, f_sun, valid, need, geometric)
    if snr_fn is None:
        return ConstraintResult(valid, above, dark, sunlit, moon_ok, None, False, geometric, geom)
    snr = np.asarray(snr_fn(objects, t, geom), dtype=np.float64)
    if snr.shape != valid.shape:
        raise InternalError(f"snr_fn returned shape {snr.shape}, expected {valid.shape}")
    snr_ok = geometric & (snr > cons.snr_limit)
    return ConstraintResult(valid, above, dark, sunlit, moon_ok, snr_ok, True, snr_ok, geom)
