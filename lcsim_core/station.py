"""The station types of the core: :class:`Station` (WGS-84 location, observer constraints, telescope,
sky, mount) and its parts, one :class:`Telescope` used by every sensor model.

Plain frozen dataclasses in SI units (angles in degrees where the field name says so). The
``station_config`` package finds station files and parses them into these types; every other
module takes them from here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
import astropy.units as u
from astropy.coordinates import EarthLocation

from . import spectra
from .constants import ARCSEC_PER_RAD
from .errors import InputError, InternalError

__all__ = ["Station", "Constraints", "Telescope", "Sky", "Mount", "HorizonMask", "LAMBDA_REF_M", "FWHM_PER_SIGMA", "AIRMASS_MAX"]

#: Reference wavelength for diffraction and the PSF, m.
LAMBDA_REF_M = 550e-9
#: Ratio FWHM / sigma of a Gaussian, 2 sqrt(2 ln 2).
FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))
#: Largest airmass the count-conversion grid covers (Pickering's airmass is 38.1 at the horizon and
#: finite below it, clamped): the grid of :meth:`Telescope.sint_fast` and the sky model's skip bounds.
AIRMASS_MAX = 40.0


@dataclass(frozen=True)
class HorizonMask:
    """Azimuth-dependent minimum elevation (terrain or dome), interpolated linearly and periodically.

    ``az_deg``/``el_deg`` are the profile points (azimuth from North, clockwise).
    Calling the mask with azimuths in radians returns the minimum elevation in radians.
    """

    az_deg: tuple[float, ...]
    el_deg: tuple[float, ...]

    def __call__(self, az_rad: np.ndarray) -> np.ndarray:
        az = np.degrees(np.asarray(az_rad, dtype=float)) % 360.0
        return np.radians(np.interp(az, self.az_deg, self.el_deg, period=360.0))


@dataclass(frozen=True)
class Constraints:
    """Observer constraints (thesis 2.5.7): degrees, dimensionless SNR."""

    min_elevation_deg: float
    moon_exclusion_deg: float
    snr_limit: float
    sun_altitude_max_deg: float = -12.0
    horizon_mask: HorizonMask | None = None

    def elevation_limit_rad(self, az_rad: np.ndarray) -> np.ndarray:
        """Minimum usable elevation (rad) at each azimuth (rad): the larger of the fixed limit and the mask."""
        base = np.full(np.shape(az_rad), math.radians(self.min_elevation_deg))
        if self.horizon_mask is None:
            return base
        return np.maximum(base, self.horizon_mask(az_rad))


@dataclass(frozen=True)
class Telescope:
    """Telescope + CCD parameters (SI; read noise as a standard deviation in e-): the one telescope type.

    ``f_number`` and ``pixel_size_m`` (None: derived from the focal length and the pixel scale) are what
    a station file may give instead; ``station_config`` parses a file's ``[telescope]`` into this type.

    ``bias_adu`` is the electronic pedestal added to every pixel before the ADC (so read noise
    is not clipped at zero); it is subtracted again by the measurement functions and written to
    FITS headers.
    """

    aperture_m: float
    obstruction_m: float
    focal_length_m: float
    pixel_scale_arcsec: float
    pixels: tuple[int, int]
    gain_e_per_adu: float
    dark_current_e_per_s: float
    read_noise_e: float
    seeing_fwhm_arcsec: float
    integration_time_s: float
    full_well_e: float
    adc_bits: int
    qe_curve: str = "krag"
    bias_adu: float = 100.0
    f_number: float | None = None
    pixel_size_m: float | None = None

    def __post_init__(self):
        positive = ("aperture_m", "focal_length_m", "pixel_scale_arcsec", "gain_e_per_adu", "seeing_fwhm_arcsec",
                    "integration_time_s", "full_well_e")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v > 0):
                raise InputError(f"must be a positive number, got {v!r}", field=name)
        for name in ("obstruction_m", "dark_current_e_per_s", "read_noise_e", "bias_adu"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"must be a number >= 0, got {v!r}", field=name)
        if self.obstruction_m >= self.aperture_m:
            raise InputError(f"central obstruction {self.obstruction_m} m must be smaller than the aperture "
                             f"{self.aperture_m} m", field="obstruction_m")
        if len(self.pixels) != 2 or min(self.pixels) < 1:
            raise InputError(f"pixels must be two positive integers, got {self.pixels!r}", field="pixels")
        if not 1 <= int(self.adc_bits) <= 32:
            raise InputError(f"adc_bits must be in [1, 32], got {self.adc_bits}", field="adc_bits")
        spectra.quantum_efficiency(self.qe_curve)                 # unknown curve names fail here
        if self.f_number is None:
            object.__setattr__(self, "f_number", self.focal_length_m / self.aperture_m)
        if self.pixel_size_m is None:
            object.__setattr__(self, "pixel_size_m", self.pixel_scale_rad * self.focal_length_m)

    @classmethod
    def from_station(cls, station, **overrides) -> "Telescope":
        """A :class:`Station`'s telescope (or a Telescope itself), with keyword fields overridden."""
        t = getattr(station, "telescope", station)
        if not isinstance(t, cls):
            raise InternalError(f"expected a Station or a Telescope, got {type(station).__name__}")
        return replace(t, **overrides) if overrides else t

    # ---- geometry
    @property
    def area_eff_m2(self) -> float:
        """Effective collecting area pi/4 (D^2 - d_obs^2), m^2 (thesis 2.72)."""
        return math.pi / 4.0 * (self.aperture_m ** 2 - self.obstruction_m ** 2)

    @property
    def fov_deg(self) -> tuple[float, float]:
        """Field of view (x, y) in degrees."""
        return (self.pixels[0] * self.pixel_scale_arcsec / 3600.0, self.pixels[1] * self.pixel_scale_arcsec / 3600.0)

    @property
    def obstruction_ratio(self) -> float:
        """Linear central obstruction ratio eps = d_obs / D."""
        return self.obstruction_m / self.aperture_m

    @property
    def pixel_scale_rad(self) -> float:
        """Angle spanned by one pixel side, rad."""
        return self.pixel_scale_arcsec / ARCSEC_PER_RAD

    @property
    def pixel_solid_angle_sr(self) -> float:
        """Solid angle of one pixel, sr (1 sr = (648000/pi)^2 arcsec^2, ERRATA 2.75)."""
        return self.pixel_scale_rad ** 2

    @property
    def adc_max_adu(self) -> int:
        """Largest ADC output, 2^bits - 1."""
        return 2 ** int(self.adc_bits) - 1

    @property
    def sensor_noise_var_e2(self) -> float:
        """Per-pixel variance of dark + read + truncation noise for one exposure, e-^2."""
        g = self.gain_e_per_adu
        return self.dark_current_e_per_s * self.integration_time_s + self.read_noise_e ** 2 + g * g / 12.0

    # ---- count conversions
    @cached_property
    def _qe(self) -> np.ndarray:
        return spectra.quantum_efficiency(self.qe_curve)

    def sint(self, airmass: float | np.ndarray = 0.0) -> np.ndarray:
        """SINT (thesis 2.78): e-/s per W/m^2 of sunlight-coloured irradiance at the aperture.

        ``A_eff sum(SUN/S QE ATM(X) lambda/(hc) dlambda)`` with S = 1347.9 W/m^2 the integral of the
        whole solar spectrum (:data:`lcsim_core.spectra.SOLAR_SPECTRUM_TOTAL_W_M2`), so SUN/S is the
        spectral distribution of one W/m^2 of sunlight; X = 0 means outside the atmosphere (use it
        for sky radiances measured at the ground).
        """
        return self.area_eff_m2 * spectra.band_rate(spectra.solar_irradiance() / spectra.SOLAR_SPECTRUM_TOTAL_W_M2,
                                                    self._qe, airmass)

    def bint(self, airmass: float | np.ndarray = 0.0) -> np.ndarray:
        """BINT (thesis 2.87, with A_eff): e-/s from a V = 0 star (A0V spectrum) at airmass X."""
        return self.area_eff_m2 * spectra.band_rate(spectra.zero_mag_star(), self._qe, airmass)

    @cached_property
    def _sint_grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.linspace(0.0, AIRMASS_MAX, 401)
        return x, self.sint(x), self.bint(x)

    def sint_fast(self, airmass: np.ndarray) -> np.ndarray:
        """:meth:`sint` interpolated on a 0.1-airmass grid (relative error < 1e-5 for X <= 40)."""
        x, s, _ = self._sint_grid
        return np.interp(airmass, x, s)

    def bint_fast(self, airmass: np.ndarray) -> np.ndarray:
        """:meth:`bint` interpolated on a 0.1-airmass grid."""
        x, _, b = self._sint_grid
        return np.interp(airmass, x, b)

    # ---- PSF width
    def fwhm_arcsec(self, wavelength_m: float = LAMBDA_REF_M, combine: str = "quadrature") -> float:
        """PSF FWHM in arcsec from seeing and diffraction, see :func:`fwhm_arcsec`."""
        from .ccd import fwhm_arcsec

        return fwhm_arcsec(self.seeing_fwhm_arcsec, self.aperture_m, wavelength_m, combine)

    def sigma_pix(self, wavelength_m: float = LAMBDA_REF_M) -> float:
        """Gaussian PSF standard deviation in pixels (thesis 2.66)."""
        return self.fwhm_arcsec(wavelength_m) / FWHM_PER_SIGMA / self.pixel_scale_arcsec

    def lambda_over_d_pix(self, wavelength_m: float = LAMBDA_REF_M) -> float:
        """lambda / D in pixels (the Airy scale)."""
        return wavelength_m / self.aperture_m / self.pixel_scale_rad


@dataclass(frozen=True)
class Sky:
    """Site sky brightness: zenith surface brightness for light pollution (mag/arcsec^2)."""

    zenith_mpsas: float


@dataclass(frozen=True)
class Mount:
    """Mount serial settings and pointing limits."""

    port: str
    model: str
    slew_rate_deg_s: float
    baudrate: int = 9600
    bytesize: int = 8
    parity: str = "N"
    stopbits: float = 1
    timeout_s: float = 5.0
    sun_exclusion_deg: float = 30.0
    sun_exclusion_off: bool = False      # the loud opt-out that allows sun_exclusion_deg < 10
    settle_s: float = 2.0                # slew end -> exposure start, s (station_config.loader.MOUNT_SETTLE_S)
    park_az_deg: float | None = None     # where the controller parks the telescope (both or neither)
    park_el_deg: float | None = None


@dataclass(frozen=True)
class Station:
    """A ground station: WGS-84 location, constraints, telescope, sky, mount (optional)."""

    name: str
    lat_deg: float
    lon_deg: float
    height_m: float
    constraints: Constraints
    telescope: Telescope
    sky: Sky
    mount: Mount | None = None
    source: str = "<memory>"
    location: EarthLocation = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        loc = EarthLocation.from_geodetic(self.lon_deg * u.deg, self.lat_deg * u.deg, self.height_m * u.m,
                                          ellipsoid="WGS84")
        object.__setattr__(self, "location", loc)
