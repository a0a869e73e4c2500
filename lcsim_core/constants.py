"""Physical and conventional constants, each defined once here with its source (SI units).

Every module imports what it needs from here; nothing redefines a value under another name.
Model-specific parameters (a BRDF's defaults, the sky model's terms) stay with their model.
"""
from __future__ import annotations

import math

__all__ = ["AU_M", "SOLAR_CONSTANT_W_M2", "VEGA_ZERO_POINT_W_M2", "R_SUN_M", "SUN_ANGULAR_RADIUS_RAD",
           "WGS84_A_M", "WGS84_F", "WGS84_B_M", "OMEGA_EARTH", "SIDEREAL_DAY_S", "SIDEREAL_RATE",
           "SIDEREAL_SECOND", "ARCSEC_PER_RAD"]

#: Astronomical unit, m (IAU 2012 Resolution B2, exact).
AU_M = 149_597_870_700.0
#: Mean total solar irradiance at 1 au, W/m^2 (IAU 2015 Resolution B3 nominal value; thesis eq. 2.30).
SOLAR_CONSTANT_W_M2 = 1361.0
#: Irradiance of an apparent magnitude 0 source, W/m^2: the zero point of the IAU 2015 Resolution B2
#: bolometric magnitude scale, the thesis's "Vega" zero point (eq. 2.31-2.32). The one zero point of
#: the project: simulated magnitudes, the sky model's mag/arcsec^2 and the photometry's calibration.
VEGA_ZERO_POINT_W_M2 = 2.518021002e-8
#: Nominal solar radius, m (IAU 2015 Resolution B3).
R_SUN_M = 6.957e8
#: Angular radius of the solar disk seen from 1 au, rad (asin(R_sun / au) = 959.23 arcsec; the same
#: radius the penumbra model uses, so a glint's width and the shadow edge agree).
SUN_ANGULAR_RADIUS_RAD = math.asin(R_SUN_M / AU_M)
#: WGS-84 equatorial radius (m) and flattening (NIMA TR8350.2, 3rd ed., table 3.1).
WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
#: Earth rotation rate, rad/s: the rate of the Earth Rotation Angle, 2 pi x 1.00273781191135448 per
#: UT1 day (IERS Conventions 2010, eq. 5.15), i.e. rotation relative to the celestial intermediate origin.
OMEGA_EARTH = 7.292115146706979e-5     # = 2 pi 1.00273781191135448 / 86400 to the last digit
#: Mean sidereal day, s: one turn relative to the mean equinox (rate of Greenwich mean sidereal time,
#: which adds the precession in right ascension to the rotation angle; Explanatory Supplement to the
#: Astronomical Almanac, 3rd ed., table 3.1).
SIDEREAL_DAY_S = 86164.0905
#: Rate of sidereal time, rad per SI second: what a mount tracking in apparent (JNow) RA follows.
SIDEREAL_RATE = 2.0 * math.pi / SIDEREAL_DAY_S
#: One sidereal second in SI seconds.
SIDEREAL_SECOND = SIDEREAL_DAY_S / 86400.0
#: Arcseconds per radian.
ARCSEC_PER_RAD = 648000.0 / math.pi
