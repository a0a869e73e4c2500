"""Brightness units: normalized irradiance (m²) <-> irradiance (W/m²) <-> apparent magnitude.

Thesis 2.1.9: the solar constant I_s = L_sun / (4 π au²) = 1361 W/m² (2.30), the
normalized irradiance Î = r² I / I_s (2.33, so I = I_s Î / r², 2.36) and the
apparent magnitude m = -2.5 log10(I / I_0) with the Vega zero point
I_0 = 2.518021002e-8 W/m² (2.31, 2.32).

The Sun's irradiance at the object falls as 1/d² with its distance d from the Sun
(up to ±3.4% over the year at Earth); pass ``sun_distance_au`` to scale I_s by
(1 au / d)². The default 1 au reproduces the thesis.
"""
from __future__ import annotations

import numpy as np

from lcsim_core.errors import InputError

__all__ = ["SOLAR_CONSTANT_W_M2", "VEGA_ZERO_POINT_W_M2", "AU_M", "irradiance_from_normalized",
           "normalized_from_irradiance", "apparent_magnitude", "irradiance_from_magnitude",
           "magnitude_from_normalized", "normalized_from_magnitude"]

from lcsim_core.constants import AU_M, SOLAR_CONSTANT_W_M2, VEGA_ZERO_POINT_W_M2   # noqa: E402 (sources there)


def _positive(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise InputError("must be finite and > 0", field=name)
    return a


def _solar(sun_distance_au) -> np.ndarray:
    return SOLAR_CONSTANT_W_M2 / _positive(sun_distance_au, "sun_distance_au") ** 2


def irradiance_from_normalized(Ihat, r_obs_obj_m, sun_distance_au=1.0) -> np.ndarray:
    """I = I_s Î / r² (2.36), W/m²; ``r_obs_obj_m`` observer-object range, m."""
    Ihat = np.asarray(Ihat, dtype=np.float64)
    if np.any(Ihat < 0):
        raise InputError("normalized irradiance must be >= 0", field="Ihat")
    return _solar(sun_distance_au) * Ihat / _positive(r_obs_obj_m, "r_obs_obj_m") ** 2


def normalized_from_irradiance(I_W_m2, r_obs_obj_m, sun_distance_au=1.0) -> np.ndarray:
    """Î = r² I / I_s (2.33), m²."""
    I = np.asarray(I_W_m2, dtype=np.float64)
    if np.any(I < 0):
        raise InputError("irradiance must be >= 0", field="I_W_m2")
    return _positive(r_obs_obj_m, "r_obs_obj_m") ** 2 * I / _solar(sun_distance_au)


def apparent_magnitude(I_W_m2) -> np.ndarray:
    """m = -2.5 log10(I / I_0) (2.31); +inf for I = 0 (nothing received)."""
    I = np.asarray(I_W_m2, dtype=np.float64)
    if np.any(I < 0) or not np.all(np.isfinite(I)):
        raise InputError("irradiance must be finite and >= 0", field="I_W_m2")
    with np.errstate(divide="ignore"):
        return -2.5 * np.log10(I / VEGA_ZERO_POINT_W_M2)


def irradiance_from_magnitude(m) -> np.ndarray:
    """I = I_0 10^(-m / 2.5) (2.32), W/m²."""
    m = np.asarray(m, dtype=np.float64)
    if np.any(np.isnan(m)):
        raise InputError("magnitude is NaN", field="m")
    return VEGA_ZERO_POINT_W_M2 * 10.0 ** (-0.4 * m)


def magnitude_from_normalized(Ihat, r_obs_obj_m, sun_distance_au=1.0) -> np.ndarray:
    """Apparent magnitude of an object of normalized irradiance Î seen from range r."""
    return apparent_magnitude(irradiance_from_normalized(Ihat, r_obs_obj_m, sun_distance_au))


def normalized_from_magnitude(m, r_obs_obj_m, sun_distance_au=1.0) -> np.ndarray:
    """Î (m²) from an apparent magnitude at range r (inverse of magnitude_from_normalized)."""
    return normalized_from_irradiance(irradiance_from_magnitude(m), r_obs_obj_m, sun_distance_au)
