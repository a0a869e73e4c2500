"""Sky background: mean photoelectrons per pixel per second for any pointing and time (thesis 2.5.5).

Terms (each can be switched off with ``terms=``; see :data:`TERMS`):

``airglow``         zenith surface brightness ``airglow_zenith_mpsas`` times the Pickering airmass
                    (2.81-2.83). The thesis gives no airglow spectrum; the default 23.0 V mag/arcsec^2
                    (82 S10) is chosen so that the natural zenith sky at high ecliptic and galactic
                    latitude totals ~22.0 (the natural background of Falchi et al. 2016, thesis
                    2.5.5.4) together with the Roach zodiacal table. The published dark-site budget
                    (Leinert et al. 1998 after Roach & Gordon 1973: airglow 145 S10, zodiacal 60,
                    starlight ~15, total 21.9) has more airglow but half the zodiacal light of the
                    Roach table at high ecliptic latitude (100-150 S10); ``airglow_zenith_mpsas=22.4``
                    reproduces that airglow, at the cost of a ~21.6 total with the Roach table.
``light_pollution`` the station's ``[sky] zenith_mpsas`` is the total moonless zenith brightness
                    (as in the World Atlas, Falchi et al. 2016: total = artificial + natural
                    22.0 mag/arcsec^2); the term is the artificial excess
                    ``L(zenith_mpsas) - L(22.0)`` (0 if the site is darker) times the airmass.
``twilight``        Patat et al. (2006) V-band zenith brightness (2.85); the fit is of the total
                    sky, so the term is its excess over the 22.0 natural sky, with the fit held
                    constant for solar zenith angles below 95 deg and used up to its maximum at
                    108.3 deg (where it equals 21.95, i.e. the excess ends) - 0 beyond; times the
                    airmass (2.86 fixed).
``starlight``       integrated starlight in S10 from the bundled 1x1 deg map built from Gaia DR3 +
                    extrapolated star counts (``data/tables/starlight_map.npz``,
                    :mod:`lcsim_core.starmap`); ``starlight_faint_only`` uses only stars fainter
                    than the catalogue limit (for synthetic frames that render the bright ones),
                    ``starlight_from_mag=m`` only the model's stars fainter than m (for frames that
                    also render synthetic stars down to m): the interpolated faint layer times the
                    nearest cell's fraction of faint light beyond m.
``moonlight``       Daniels (1977) Rayleigh table (repaired, Appendix 5.2.2) + Mie term (2.89,
                    a1 = 75, a2 = 0.015, Psi1 = 15 deg, Psi2 = 50 deg) times the lunar phase factor
                    (repaired Table 3) at 550 nm, turned into a band radiance with the solar-spectrum
                    factor f_corr = S / SUN(550 nm), S the solar spectrum's total (2.90-2.92 with the pixel solid
                    angle in sr).
                    0 when the Moon is below the horizon; for Moon zenith angles past the table's
                    75 deg the 75 deg value is dimmed by the extra V extinction of the Moon's light.
``zodiacal``        Roach (1972) table (repaired, Appendix 5.2.3) in S10 at the line of sight's
                    ecliptic latitude and longitude from the Sun, interpolated in log brightness (2.93).

Units and conversions (ERRATA 2.75, 2.84, 2.86): a surface brightness m [mag/arcsec^2] is the
radiance ``L = I_0 10^(-0.4 m) (648000/pi)^2`` W m^-2 sr^-1 with the magnitude-zero irradiance
I_0 = 2.518e-8 W/m^2; ground-measured radiances become e-/pix/s through ``L Omega_pix SINT(0)``
(Omega_pix in sr, SINT without atmosphere since the measurement already includes it).
Extra-atmospheric S10 sources use ``1e-4 BINT(X) (s_pix/3600)^2 b`` (2.88, 2.93) with the
extinction of the line of sight's airmass X.

Skipping: a term whose cheap upper bound over the whole request is below ``skip_fraction`` of
the sensor noise variance per pixel (dark + read + truncation; default 1 %, i.e. it would change
the noise by < 0.5 %) is not computed; :class:`Background` reports it in ``skipped`` with the
reason. A term that is exactly 0 (Moon below the horizon, no twilight) is skipped the same way.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy import ndimage

from . import ccd, spectra
from .constants import ARCSEC_PER_RAD, VEGA_ZERO_POINT_W_M2
from .errors import InputError, InternalError
from .station import AIRMASS_MAX, Telescope
from .paths import TABLE_DIR

TERMS = ("airglow", "light_pollution", "twilight", "starlight", "moonlight", "zodiacal")
#: Natural (no artificial light) moonless zenith brightness, V mag/arcsec^2 (Falchi et al. 2016).
NATURAL_ZENITH_MPSAS = 22.0
#: Default airglow zenith brightness, V mag/arcsec^2 (see module docstring).
AIRGLOW_ZENITH_MPSAS = 23.0
ARCSEC2_PER_SR = ARCSEC_PER_RAD ** 2
#: Mie parameters of thesis 2.89 (centres of Daniels' recommended ranges).
MIE_A1, MIE_A2, MIE_PSI1_RAD, MIE_PSI2_RAD = 75.0, 0.015, math.radians(15.0), math.radians(50.0)
#: V-band extinction used to dim a low Moon beyond the table, mag/airmass (Krag's 550 nm value).
K_V = 0.11
#: Mean obliquity of the ecliptic at J2000 (IAU 2006), rad.
OBLIQUITY_J2000_RAD = math.radians(84381.406 / 3600.0)
#: Upper bound of the Pickering airmass (38.1 at the horizon; :data:`lcsim_core.station.AIRMASS_MAX`), used
#: for the skip bounds of the airmass-proportional terms.
AIRMASS_BOUND = AIRMASS_MAX


@lru_cache(maxsize=None)
def _patat():
    """(c0, c1, c2, gamma0_deg, gamma_max_deg) of the Patat V-band fit (data/tables/twilight_patat_v.csv);
    gamma_max is the vertex of the parabola (108.3 deg), where the fit stops rising."""
    path = TABLE_DIR / "twilight_patat_v.csv"
    with open(path) as f:
        rows = [line.strip().split(",") for line in f if line.strip() and not line.startswith("#")]
    row = dict(zip(rows[0], rows[1]))
    c0, c1, c2, g0 = (float(row[k]) for k in ("c0", "c1", "c2", "gamma0_deg"))
    return c0, c1, c2, g0, g0 - c1 / (2.0 * c2)


# --------------------------------------------------------------------------- unit conversions
def mpsas_to_radiance(mpsas: np.ndarray) -> np.ndarray:
    """Surface brightness [mag/arcsec^2] -> radiance [W m^-2 sr^-1] (ERRATA 2.75)."""
    return VEGA_ZERO_POINT_W_M2 * 10.0 ** (-0.4 * np.asarray(mpsas, dtype=np.float64)) * ARCSEC2_PER_SR


def radiance_to_mpsas(radiance_w_m2_sr: np.ndarray) -> np.ndarray:
    """Radiance [W m^-2 sr^-1] -> surface brightness [mag/arcsec^2]; inf for 0."""
    r = np.asarray(radiance_w_m2_sr, dtype=np.float64)
    with np.errstate(divide="ignore"):
        return -2.5 * np.log10(r / (VEGA_ZERO_POINT_W_M2 * ARCSEC2_PER_SR))


def s10_to_mpsas(s10: np.ndarray) -> np.ndarray:
    """S10 (10th-mag stars per deg^2) -> mag/arcsec^2: 10 + 2.5 log10(3600^2) - 2.5 log10(S10)."""
    with np.errstate(divide="ignore"):
        return 10.0 + 5.0 * math.log10(3600.0) - 2.5 * np.log10(np.asarray(s10, dtype=np.float64))


def counts_to_mpsas(rate_e_per_pix_s: np.ndarray, telescope: Telescope) -> np.ndarray:
    """Inverse of the ground-radiance conversion: e-/pix/s -> equivalent mag/arcsec^2 (sunlike colour)."""
    rad = np.asarray(rate_e_per_pix_s, dtype=np.float64) / (telescope.pixel_solid_angle_sr * telescope.sint(0.0))
    return radiance_to_mpsas(rad)


# --------------------------------------------------------------------------- tables
def _table(name: str) -> np.ndarray:
    return spectra.load_table(name)


@lru_cache(maxsize=None)
def _phase_table():
    d = _table("lunar_phase_factor.csv")
    return np.radians(d[:, 0]), d[:, 1]


@lru_cache(maxsize=None)
def _moon_table():
    d = _table("daniels_moonlight.csv")
    zo = np.unique(d[:, 0])
    da = np.unique(d[:, 1])
    zm = np.array([0.0, 30.0, 60.0, 75.0])
    cube = d[:, 2:].reshape(zo.size, da.size, zm.size)
    return np.radians(zo), np.radians(da), np.radians(zm), cube


@lru_cache(maxsize=None)
def _zodi_table():
    path = TABLE_DIR / "roach_zodiacal.csv"
    with open(path) as f:
        header = next(line for line in f if not line.startswith("#"))
    dlon = np.array([float(c.split("_")[1]) for c in header.strip().split(",")[1:]])
    d = _table("roach_zodiacal.csv")
    beta = d[:, 0]
    vals = d[:, 1:]
    order = np.argsort(dlon)
    return np.radians(beta), np.radians(dlon[order]), np.log10(vals[:, order])


def _interp_axis(grid: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower index and weight for linear interpolation on a sorted grid, clamped at the ends."""
    x = np.clip(x, grid[0], grid[-1])
    step = np.diff(grid)
    if np.allclose(step, step[0]):                                  # uniform grid: no search
        i = np.minimum((x - grid[0]) * (1.0 / step[0]), grid.size - 2 + 1e-9).astype(np.intp)
    else:
        i = np.clip(np.searchsorted(grid, x, side="right") - 1, 0, grid.size - 2)
    w = (x - grid[i]) / (grid[i + 1] - grid[i])
    return i, w


def lunar_phase_factor(phase_angle_rad: np.ndarray) -> np.ndarray:
    """Lunar phase factor f(theta) (Daniels Table 3, repaired): 1 at full Moon (theta = 0), 0 at new."""
    a, f = _phase_table()
    return np.interp(np.abs(np.asarray(phase_angle_rad, dtype=np.float64)), a, f)


@lru_cache(maxsize=None)
def _moon_cube_uniform() -> np.ndarray:
    """The Daniels cube on a uniform z_moon grid (0, 15, ..., 75 deg; the 15 and 45 deg planes are the
    linear interpolations of their neighbours), so that scipy's trilinear interpolation equals
    trilinear interpolation in the original table."""
    _, _, zm, cube = _moon_table()
    k, w = _interp_axis(zm, np.radians(np.arange(0.0, 76.0, 15.0)))
    return (1 - w) * cube[:, :, k] + w * cube[:, :, k + 1]


def daniels_rayleigh(z_obs_rad: np.ndarray, delta_az_rad: np.ndarray, z_moon_rad: np.ndarray) -> np.ndarray:
    """Rayleigh-scattered full-Moon spectral radiance at 550 nm [W m^-2 m^-1 sr^-1] (trilinear in the table).

    delta_az is folded into [0, pi]; z_obs is clamped to the table's 0-80 deg and z_moon to 0-75 deg.
    """
    zo = np.clip(np.degrees(np.asarray(z_obs_rad, dtype=np.float64)), 0.0, 80.0) / 10.0
    dz = np.degrees(np.abs(np.mod(np.asarray(delta_az_rad, float) + np.pi, 2 * np.pi) - np.pi)) / 45.0
    zm = np.clip(np.degrees(np.asarray(z_moon_rad, dtype=np.float64)), 0.0, 75.0) / 15.0
    a, b, c = np.broadcast_arrays(zo, dz, zm)
    out = ndimage.map_coordinates(_moon_cube_uniform(), np.stack([a.ravel(), b.ravel(), c.ravel()]), order=1,
                                  prefilter=False)
    return out.reshape(a.shape)


def moonlight_spectral_radiance(z_obs_rad, delta_az_rad, z_moon_rad, moon_sep_rad, phase_angle_rad) -> np.ndarray:
    """Total scattered moonlight at 550 nm, F_mt [W m^-2 m^-1 sr^-1] (thesis 2.89-2.90).

    ``f(theta) (F_rs + F_ms)``, F_ms = a1 [exp(-Psi/Psi1) + a2 exp(-(pi - Psi)/Psi2)] F_rs with
    Psi the line of sight - Moon angle. Zero where the Moon is below the horizon (z_moon >= 90 deg);
    beyond the table's z_moon = 75 deg the 75 deg value is dimmed by 10^(-0.4 k_V (X(z) - X(75))).
    """
    zm = np.asarray(z_moon_rad, dtype=np.float64)
    f_rs = daniels_rayleigh(z_obs_rad, delta_az_rad, np.minimum(zm, math.radians(75.0)))
    psi = np.asarray(moon_sep_rad, dtype=np.float64)
    mie = MIE_A1 * (np.exp(-psi / MIE_PSI1_RAD) + MIE_A2 * np.exp(-(np.pi - psi) / MIE_PSI2_RAD))
    low = 10.0 ** (-0.4 * K_V * np.maximum(ccd.pickering_airmass(zm) - ccd.pickering_airmass(math.radians(75.0)), 0))
    return np.where(zm < np.pi / 2, lunar_phase_factor(phase_angle_rad) * f_rs * (1.0 + mie) * low, 0.0)


@lru_cache(maxsize=None)
def _zodi_fine():
    """The log10 Roach table resampled bilinearly onto a 1 x 1 deg grid (beta 0-80, dlon 0-180).

    Every table node is a grid node, so bilinear interpolation on this grid equals bilinear
    interpolation in the original table (and runs in scipy's C code)."""
    beta, dlon, logv = _zodi_table()
    bf, lf = np.radians(np.arange(0.0, 81.0)), np.radians(np.arange(0.0, 181.0))
    i, wi = _interp_axis(beta, bf)
    j, wj = _interp_axis(dlon, lf)
    i, wi, j, wj = i[:, None], wi[:, None], j[None, :], wj[None, :]
    return ((1 - wi) * (1 - wj) * logv[i, j] + wi * (1 - wj) * logv[i + 1, j]
            + (1 - wi) * wj * logv[i, j + 1] + wi * wj * logv[i + 1, j + 1])


@lru_cache(maxsize=None)
def _zodi_max_s10() -> float:
    """Largest value of the Roach table, S10 (1.63e8 near the Sun): the zodiacal term's skip bound."""
    return float(10.0 ** _zodi_table()[2].max())


def zodiacal_s10(ecl_lat_rad: np.ndarray, dlon_from_sun_rad: np.ndarray) -> np.ndarray:
    """Zodiacal light [S10] from the Roach table at |beta| and |lambda - lambda_sun| (log-linear interpolation).

    |beta| above the table's 80 deg uses the 80 deg row (the rows are flat there).
    """
    b = np.minimum(np.degrees(np.abs(np.asarray(ecl_lat_rad, dtype=np.float64))), 80.0)
    dl = np.degrees(np.abs(np.mod(np.asarray(dlon_from_sun_rad, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi))
    b, dl = np.broadcast_arrays(b, dl)
    lv = ndimage.map_coordinates(_zodi_fine(), np.stack([b.ravel(), dl.ravel()]), order=1, prefilter=False)
    return 10.0 ** lv.reshape(b.shape)


def twilight_zenith_mpsas(solar_zenith_rad: np.ndarray) -> np.ndarray:
    """Patat et al. (2006) V-band total zenith brightness (thesis 2.85), clamped to 95 <= gamma <= 108.3 deg."""
    c0, c1, c2, g0, gmax = _patat()
    g = np.clip(np.degrees(np.asarray(solar_zenith_rad, dtype=np.float64)), g0, gmax) - g0
    return c0 + c1 * g + c2 * g * g


def twilight_excess_radiance(solar_zenith_rad: np.ndarray) -> np.ndarray:
    """Twilight radiance at the zenith above the natural night sky, W m^-2 sr^-1 (0 past 108.3 deg)."""
    z = np.asarray(solar_zenith_rad, dtype=np.float64)
    ex = mpsas_to_radiance(twilight_zenith_mpsas(z)) - mpsas_to_radiance(NATURAL_ZENITH_MPSAS)
    return np.where(np.degrees(z) < _patat()[4], np.maximum(ex, 0.0), 0.0)


# --------------------------------------------------------------------------- geometry
@dataclass
class SkyGeometry:
    """Plain geometry for the background model; arrays broadcast to the pointing shape (..., n).

    z_obs_rad, az_obs_rad: line-of-sight zenith angle and azimuth (from North through East);
    sun_zenith_rad, moon_zenith_rad, moon_az_rad: per time (n,); moon_phase_rad: Sun-Moon-observer
    angle (n,); moon_sep_rad: line of sight - Moon angle; ecl_lat_rad, dlon_sun_rad: ecliptic
    latitude of the line of sight and its ecliptic longitude minus the Sun's; ra_rad, dec_rad:
    line-of-sight right ascension and declination (ICRS/GCRS axes) for the starlight map.
    Any of the Moon / ecliptic / RA-Dec fields may be None if the terms needing them are off.
    """

    z_obs_rad: np.ndarray
    az_obs_rad: np.ndarray
    sun_zenith_rad: np.ndarray
    moon_zenith_rad: np.ndarray | None = None
    moon_az_rad: np.ndarray | None = None
    moon_phase_rad: np.ndarray | None = None
    moon_sep_rad: np.ndarray | None = None
    ecl_lat_rad: np.ndarray | None = None
    dlon_sun_rad: np.ndarray | None = None
    ra_rad: np.ndarray | None = None
    dec_rad: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        return np.broadcast_shapes(*(np.shape(v) for v in vars(self).values() if v is not None))


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _ecliptic(v_gcrs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ecliptic (J2000 mean) longitude and latitude of GCRS unit vectors (..., 3), rad."""
    ce, se = math.cos(OBLIQUITY_J2000_RAD), math.sin(OBLIQUITY_J2000_RAD)
    x, y, z = v_gcrs[..., 0], v_gcrs[..., 1], v_gcrs[..., 2]
    ye = ce * y + se * z
    ze = -se * y + ce * z
    return np.arctan2(ye, x), np.arcsin(np.clip(ze, -1.0, 1.0))


def los_vectors(az_rad: np.ndarray, el_rad: np.ndarray, gcrs_to_enu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit line-of-sight vectors (ENU, GCRS), each (..., n, 3), of pointings (az, el) (..., n) at n
    times with the GCRS -> ENU rotations (n, 3, 3)."""
    az, el = np.broadcast_arrays(np.asarray(az_rad, dtype=np.float64), np.asarray(el_rad, dtype=np.float64))
    m = np.asarray(gcrs_to_enu, dtype=np.float64)
    ce = np.cos(el)
    e, nn, u = ce * np.sin(az), ce * np.cos(az), np.sin(el)
    # ENU -> GCRS with the transposed matrix: g_i = sum_j m[n, j, i] enu_j
    gx = e * m[:, 0, 0] + nn * m[:, 1, 0] + u * m[:, 2, 0]
    gy = e * m[:, 0, 1] + nn * m[:, 1, 1] + u * m[:, 2, 1]
    gz = e * m[:, 0, 2] + nn * m[:, 1, 2] + u * m[:, 2, 2]
    return np.stack([e, nn, u], axis=-1), np.stack([gx, gy, gz], axis=-1)


def geometry_from_azel(az_rad: np.ndarray, el_rad: np.ndarray, gcrs_to_enu: np.ndarray, sun_topo_gcrs: np.ndarray,
                       moon_topo_gcrs: np.ndarray | None = None, moon_geo_gcrs: np.ndarray | None = None,
                       sun_geo_gcrs: np.ndarray | None = None, *, los_enu: np.ndarray | None = None,
                       los_gcrs: np.ndarray | None = None) -> SkyGeometry:
    """Build :class:`SkyGeometry` for lines of sight given by azimuth (from North through East) and
    elevation [rad], shape (..., n), at n times.

    ``los_enu``, ``los_gcrs`` (..., n, 3): the same lines of sight as unit vectors when the caller has
    them (:class:`lcsim_core.geometry.SceneGeometry`); otherwise they are built from (az, el) here.

    gcrs_to_enu (n, 3, 3) rotates GCRS axes to the station's East-North-Up; sun_topo_gcrs,
    moon_topo_gcrs (n, 3): station -> Sun / Moon vectors on GCRS axes (m); moon_geo_gcrs /
    sun_geo_gcrs (n, 3) geocentric, for the lunar phase angle (default: the topocentric ones,
    which differ by < 1 deg in the phase).
    """
    az = np.asarray(az_rad, dtype=np.float64)
    el = np.asarray(el_rad, dtype=np.float64)
    az, el = np.broadcast_arrays(az, el)
    m = np.asarray(gcrs_to_enu, dtype=np.float64)
    if los_enu is None or los_gcrs is None:
        los_enu, los_gcrs = los_vectors(az, el, m)
    e, nn, u = los_enu[..., 0], los_enu[..., 1], los_enu[..., 2]
    gx, gy, gz = los_gcrs[..., 0], los_gcrs[..., 1], los_gcrs[..., 2]
    sun_enu = _unit(np.einsum("nij,nj->ni", m, sun_topo_gcrs))
    sun_z = np.arccos(np.clip(sun_enu[:, 2], -1, 1))
    ce_, se_ = math.cos(OBLIQUITY_J2000_RAD), math.sin(OBLIQUITY_J2000_RAD)
    lon = np.arctan2(ce_ * gy + se_ * gz, gx)
    lat = np.arcsin(np.clip(-se_ * gy + ce_ * gz, -1.0, 1.0))
    slon, _ = _ecliptic(_unit(np.asarray(sun_topo_gcrs, float)))
    ra = np.mod(np.arctan2(gy, gx), 2 * np.pi)
    dec = np.arcsin(np.clip(gz, -1, 1))
    geo = SkyGeometry(0.5 * np.pi - el, az, sun_z, ecl_lat_rad=lat, dlon_sun_rad=lon - slon, ra_rad=ra, dec_rad=dec)
    if moon_topo_gcrs is not None:
        mt = np.asarray(moon_topo_gcrs, float)
        moon_enu = _unit(np.einsum("nij,nj->ni", m, mt))
        geo.moon_zenith_rad = np.arccos(np.clip(moon_enu[:, 2], -1, 1))
        geo.moon_az_rad = np.mod(np.arctan2(moon_enu[:, 0], moon_enu[:, 1]), 2 * np.pi)
        cos_sep = e * moon_enu[:, 0] + nn * moon_enu[:, 1] + u * moon_enu[:, 2]
        geo.moon_sep_rad = np.arccos(np.clip(cos_sep, -1, 1))
        mg = mt if moon_geo_gcrs is None else np.asarray(moon_geo_gcrs, float)
        sg = np.asarray(sun_topo_gcrs if sun_geo_gcrs is None else sun_geo_gcrs, float)
        to_sun = _unit(sg - mg)
        to_obs = _unit(-mt)
        geo.moon_phase_rad = np.arccos(np.clip(np.einsum("ni,ni->n", to_sun, to_obs), -1, 1))
    return geo


def geometry_from_vectors(los_enu: np.ndarray, gcrs_to_enu: np.ndarray, sun_topo_gcrs: np.ndarray,
                          moon_topo_gcrs: np.ndarray | None = None,
                          moon_geo_gcrs: np.ndarray | None = None, sun_geo_gcrs: np.ndarray | None = None
                          ) -> SkyGeometry:
    """As :func:`geometry_from_azel` for lines of sight given as ENU vectors (..., n, 3) (normalised here)."""
    los = _unit(np.asarray(los_enu, dtype=np.float64))
    el = np.arcsin(np.clip(los[..., 2], -1, 1))
    az = np.mod(np.arctan2(los[..., 0], los[..., 1]), 2 * np.pi)
    return geometry_from_azel(az, el, gcrs_to_enu, sun_topo_gcrs, moon_topo_gcrs, moon_geo_gcrs, sun_geo_gcrs)


# --------------------------------------------------------------------------- model
@dataclass
class Background:
    """Background rates in e-/pix/s: ``terms`` name -> array (pointing shape), ``total``, and
    ``skipped`` name -> reason for every term not computed (off, zero or below the noise fraction)."""

    terms: dict[str, np.ndarray]
    total: np.ndarray
    skipped: dict[str, str] = field(default_factory=dict)

    def counts(self, exposure_s: float) -> dict[str, np.ndarray]:
        """Per-term electrons per pixel in one exposure (including ``total``)."""
        out = {k: v * exposure_s for k, v in self.terms.items()}
        out["total"] = self.total * exposure_s
        return out


class _Call:
    """Per-call state of :meth:`SkyModel.rates`: the airmass ``x`` and BINT at it (computed on first use)."""

    def __init__(self, telescope: Telescope, x: np.ndarray):
        self.telescope, self.x, self._bint = telescope, x, None

    def bint(self) -> np.ndarray:
        if self._bint is None:
            self._bint = self.telescope.bint_fast(self.x)
        return self._bint


class SkyModel:
    """Background model for one telescope and site brightness (see module docstring).

    telescope: :class:`lcsim_core.Telescope`; zenith_mpsas: the site's total moonless zenith
    brightness; airglow_zenith_mpsas; terms: the terms to use (default all); skip_fraction:
    the automatic-skip threshold as a fraction of the sensor noise variance per pixel (0 disables).
    """

    def __init__(self, telescope: Telescope, zenith_mpsas: float = NATURAL_ZENITH_MPSAS, *,
                 airglow_zenith_mpsas: float = AIRGLOW_ZENITH_MPSAS, terms: tuple[str, ...] | None = None,
                 skip_fraction: float = 0.01, starlight_faint_only: bool = False,
                 starlight_from_mag: float | None = None):
        terms = TERMS if terms is None else tuple(terms)
        bad = [t for t in terms if t not in TERMS]
        if bad:
            raise InputError(f"unknown background term(s) {bad}; known: {', '.join(TERMS)}", field="terms")
        self.telescope = telescope
        self.zenith_mpsas = float(zenith_mpsas)
        self.airglow_zenith_mpsas = float(airglow_zenith_mpsas)
        self.terms = terms
        self.skip_fraction = float(skip_fraction)
        self.starlight_faint_only = starlight_faint_only
        self.starlight_from_mag = starlight_from_mag
        t = telescope
        #: e-/pix/s per W m^-2 sr^-1 of ground-measured (sunlike) radiance.
        self.k_ground = t.pixel_solid_angle_sr * float(t.sint(0.0))
        #: arcsec^2 -> deg^2 pixel area times 1e-4 (S10 of 10th-mag stars vs the 0th-mag BINT).
        self.k_s10 = 1e-4 * (t.pixel_scale_arcsec / 3600.0) ** 2

    @classmethod
    def for_station(cls, station, telescope: Telescope | None = None, **kw) -> "SkyModel":
        """Model for a ``station_config.Station`` (its telescope and ``[sky] zenith_mpsas``)."""
        tel = Telescope.from_station(station) if telescope is None else telescope
        return cls(tel, station.sky.zenith_mpsas, **kw)

    # ---- term evaluators: (bound e-/pix/s, function returning e-/pix/s); ``c`` is the per-call state
    # (:class:`_Call`: the airmass and BINT at it), so one model can serve several threads at once
    def _airglow(self, g, c):
        z = self.k_ground * float(mpsas_to_radiance(self.airglow_zenith_mpsas))
        return z * AIRMASS_BOUND, lambda: z * c.x

    def _light_pollution(self, g, c):
        ex = max(float(mpsas_to_radiance(self.zenith_mpsas) - mpsas_to_radiance(NATURAL_ZENITH_MPSAS)), 0.0)
        z = self.k_ground * ex
        return z * AIRMASS_BOUND, lambda: z * c.x

    def _twilight(self, g, c):
        tw = twilight_excess_radiance(g.sun_zenith_rad)
        z = self.k_ground * tw
        return float(np.max(z, initial=0.0)) * AIRMASS_BOUND, lambda: z * c.x

    def _starlight(self, g, c):
        from . import starmap
        if g.ra_rad is None:
            raise InternalError("the starlight term needs the line of sight's RA/Dec (SkyGeometry.ra_rad)")
        m = starmap.load()
        k = self.k_s10
        if self.starlight_from_mag is not None:
            return (k * float(self.telescope.bint(0.0)) * float(m.faint.max()),
                    lambda: k * c.bint() * m.lookup(g.ra_rad, g.dec_rad, True)
                    * (m.faint_s10(g.ra_rad, g.dec_rad, self.starlight_from_mag) / m.faint_s10(g.ra_rad, g.dec_rad)))
        bmax = float(m.faint.max() if self.starlight_faint_only else m.total.max())
        return (k * float(self.telescope.bint(0.0)) * bmax,
                lambda: k * c.bint() * m.lookup(g.ra_rad, g.dec_rad, self.starlight_faint_only))

    def _moonlight(self, g, c):
        if g.moon_zenith_rad is None:
            raise InternalError("the moonlight term needs the Moon's geometry (SkyGeometry.moon_zenith_rad)")
        up = np.asarray(g.moon_zenith_rad) < np.pi / 2
        if not np.any(up):
            return 0.0, None
        f_corr = spectra.SOLAR_SPECTRUM_TOTAL_W_M2 / (float(np.interp(550.0, spectra.WAVELENGTH_NM,
                                                                      spectra.solar_irradiance())) * 1e9)   # m
        kk = self.k_ground * f_corr
        psi_min = float(np.min(g.moon_sep_rad))
        mie_max = MIE_A1 * (math.exp(-psi_min / MIE_PSI1_RAD) + MIE_A2)
        f_max = float(np.max(np.broadcast_to(lunar_phase_factor(g.moon_phase_rad), up.shape)[up], initial=0.0))
        bound = kk * f_max * float(_moon_table()[3].max()) * (1.0 + mie_max)
        return bound, lambda: kk * moonlight_spectral_radiance(g.z_obs_rad, g.az_obs_rad - g.moon_az_rad,
                                                               g.moon_zenith_rad, g.moon_sep_rad, g.moon_phase_rad)

    def _zodiacal(self, g, c):
        if g.ecl_lat_rad is None:
            raise InternalError("the zodiacal term needs ecliptic coordinates of the line of sight (SkyGeometry.ecl_lat_rad)")
        k = self.k_s10
        return (k * float(self.telescope.bint(0.0)) * _zodi_max_s10(),
                lambda: k * c.bint() * zodiacal_s10(g.ecl_lat_rad, g.dlon_sun_rad))

    def rates(self, geometry: SkyGeometry, terms: tuple[str, ...] | None = None,
              skip_fraction: float | None = None, *, airmass: np.ndarray | None = None) -> Background:
        """Background rates (e-/pix/s) at ``geometry`` for the chosen terms (default: the model's).
        ``airmass``: the lines of sight's airmass when the caller has it (default: Pickering at
        ``geometry.z_obs_rad``). Safe to call from several threads: nothing is stored on the model."""
        use = self.terms if terms is None else tuple(terms)
        frac = self.skip_fraction if skip_fraction is None else skip_fraction
        shape = geometry.shape
        x = ccd.pickering_airmass(geometry.z_obs_rad) if airmass is None else np.asarray(airmass, dtype=np.float64)
        c = _Call(self.telescope, x)
        floor = self.telescope.sensor_noise_var_e2 / self.telescope.integration_time_s   # e-^2/s
        out, skipped = {}, {}
        for name in TERMS:
            if name not in use:
                skipped[name] = "switched off"
                continue
            bound, fn = getattr(self, "_" + name)(geometry, c)
            if fn is None or bound <= 0.0:
                skipped[name] = "zero for this request"
                continue
            if frac > 0 and bound < frac * floor:
                skipped[name] = (f"below {frac:g} of the sensor noise variance (bound {bound:.3g} "
                                 f"< {frac * floor:.3g} e-/pix/s)")
                continue
            out[name] = np.broadcast_to(fn(), shape).astype(np.float64, copy=False)
        total = np.zeros(shape)
        for v in out.values():
            total = total + v
        return Background(out, total, skipped)


def background_counts(station, t, az_rad: np.ndarray, el_rad: np.ndarray, *, telescope: Telescope | None = None,
                      terms: tuple[str, ...] | None = None, skip_fraction: float = 0.01, frame=None,
                      airmass: np.ndarray | None = None, los_enu: np.ndarray | None = None,
                      los_gcrs: np.ndarray | None = None, **model_kw) -> Background:
    """Background rates (e-/pix/s) for pointings (az, el) in rad, shape (..., n), at times t (n).

    Uses the station's location, telescope and ``[sky]`` section and the station frame
    (:func:`lcsim_core.constraints.station_frame`: station, GCRS -> ENU, Sun and Moon); ``frame`` passes
    one already computed for these times (e.g. a :class:`~lcsim_core.geometry.SceneGeometry`'s),
    ``airmass`` the pointings' airmass and ``los_enu``/``los_gcrs`` their unit vectors, so none of them is
    evaluated again.
    """
    from .constraints import station_frame
    from .time import as_time

    if frame is None:
        tt = as_time(t)
        tt = tt.reshape(-1) if tt.isscalar is False else tt.reshape(1)
        frame = station_frame(tt, station)
    g2e, r_obs, sun, moon = frame.gcrs_to_enu, frame.r_obs_m, frame.r_sun_m, frame.r_moon_m
    n_t = len(r_obs)
    az = np.asarray(az_rad, dtype=np.float64)
    el = np.asarray(el_rad, dtype=np.float64)
    az, el = np.broadcast_arrays(az, el)
    if az.shape[-1] != n_t:
        raise InputError(f"pointing arrays must end with the time axis (n={n_t}), got {az.shape}",
                         field="az_rad")
    geo = geometry_from_azel(az, el, g2e, sun - r_obs, moon - r_obs, moon, sun, los_enu=los_enu, los_gcrs=los_gcrs)
    model = SkyModel.for_station(station, telescope=telescope, skip_fraction=skip_fraction, **model_kw)
    return model.rates(geo, terms=terms, airmass=airmass)
