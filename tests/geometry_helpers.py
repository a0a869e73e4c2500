"""Shared test geometry: the POGS site as an astropy EarthLocation and an exact angle."""
from __future__ import annotations

import numpy as np
from astropy import units as u
from astropy.coordinates import EarthLocation

ARCSEC = np.pi / 180 / 3600
# POGS, thesis 2.6.3 / Table 5.1 (32.900 N, -105.533 E); 2225 m above the ellipsoid.
POGS = EarthLocation.from_geodetic(-105.533 * u.deg, 32.900 * u.deg, 2225 * u.m)


def angle_arcsec(a, b):
    """Angle between direction arrays a and b (..., 3), arcsec (atan2 form: exact near 0)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)) / ARCSEC
