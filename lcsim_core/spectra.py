"""Spectra for the CCD count model (thesis 2.5.4.4, 2.5.5.2, Appendix 5.2).

All spectra are resampled onto one wavelength grid, :data:`WAVELENGTH_NM` (282.5 ... 1197.5 nm
in 5 nm bins, the bins of the bundled ASTM G173 table), so that band integrals are plain sums
``sum(f * dlambda)``. Sources (each file in ``data/tables`` names its own):

- solar: ASTM G173-03 extraterrestrial spectrum (``solar_astm_g173_etr.csv``), W m^-2 nm^-1, whose
  full 280-4000 nm integral :data:`SOLAR_SPECTRUM_TOTAL_W_M2` normalises it to unit total irradiance;
- zero-magnitude star: an A0V (Vega-like) approximation, V = 0 (``zero_mag_star_a0v.csv``);
- quantum efficiency: ``ccd_qe_kaf16803_approx.csv`` (the names ``"krag"`` and ``"kaf16803"``
  both select it: the thesis does not tabulate Krag's curve, see the file header);
- atmospheric extinction k(lambda) [mag/airmass] (``atmospheric_extinction.csv``, Krag), with
  transmission ``ATM = 10^(-0.4 k X)`` at airmass X.

Wavelengths in these helpers are in nm (the tables' unit); everything else is SI.
"""
from __future__ import annotations

import re
from functools import lru_cache

import numpy as np
from scipy import constants as _c

from .errors import InputError
from .paths import TABLE_DIR

#: Wavelength bin width of the common grid, nm.
DLAMBDA_NM = 5.0

_QE_FILES = {"krag": "ccd_qe_kaf16803_approx.csv", "kaf16803": "ccd_qe_kaf16803_approx.csv"}


def load_table(name: str) -> np.ndarray:
    """Numeric body of a bundled ``data/tables`` CSV (comment lines and the column-name line skipped)."""
    path = TABLE_DIR / name
    if not path.exists():
        raise FileNotFoundError(f"bundled table not found: {path}")
    return np.loadtxt(path, delimiter=",", skiprows=_header_rows(path), ndmin=2)


def _header_rows(path) -> int:
    """Number of comment lines plus the one column-name line at the top of a table."""
    n = 0
    with open(path, encoding="utf-8") as f:
        for line in f:
            n += 1
            if not line.startswith("#"):
                return n
    return n


@lru_cache(maxsize=None)
def _solar() -> tuple[np.ndarray, np.ndarray]:
    d = load_table("solar_astm_g173_etr.csv")
    return d[:, 0].copy(), d[:, 1].copy()


#: The common wavelength grid (bin centres), nm.
WAVELENGTH_NM = _solar()[0]


def _solar_total() -> float:
    """Integral of the whole ASTM G173 extraterrestrial spectrum (280-4000 nm), from the table's header."""
    path = TABLE_DIR / "solar_astm_g173_etr.csv"
    with open(path, encoding="utf-8") as f:
        for line in f:
            m = re.search(r"full 280-4000 nm source spectrum:\s*([0-9.]+)\s*W/m\^2", line)
            if m:
                return float(m.group(1))
            if not line.startswith("#"):
                break
    raise InputError("header line 'Integral of the full 280-4000 nm source spectrum: X W/m^2' not found",
                     source=str(path))


#: Integral of the solar spectrum's full source (ASTM G173 ETR: 1347.9 W/m^2, not the 1361 W/m^2 solar
#: constant). SUN / this is the spectral distribution per W/m^2 of total sunlight, used by SINT
#: (thesis 2.78) and by the moonlight colour factor: dividing by 1361 instead made SINT 1 % low.
SOLAR_SPECTRUM_TOTAL_W_M2 = _solar_total()


def solar_irradiance() -> np.ndarray:
    """Extraterrestrial solar spectral irradiance SUN(lambda) on :data:`WAVELENGTH_NM`, W m^-2 nm^-1."""
    return _solar()[1]


@lru_cache(maxsize=None)
def zero_mag_star() -> np.ndarray:
    """Spectral irradiance of a V = 0 star (A0V approximation) on :data:`WAVELENGTH_NM`, W m^-2 nm^-1."""
    d = load_table("zero_mag_star_a0v.csv")
    return np.interp(WAVELENGTH_NM, d[:, 0], d[:, 1], left=0.0, right=0.0)


@lru_cache(maxsize=None)
def quantum_efficiency(name: str = "krag") -> np.ndarray:
    """Quantum efficiency QE(lambda) [e-/photon] of a named curve on :data:`WAVELENGTH_NM`."""
    key = str(name).lower()
    if key not in _QE_FILES:
        raise InputError(f"unknown QE curve {name!r}; known: {', '.join(sorted(_QE_FILES))}", field="qe_curve")
    d = load_table(_QE_FILES[key])
    return np.clip(np.interp(WAVELENGTH_NM, d[:, 0], d[:, 1], left=0.0, right=0.0), 0.0, 1.0)


@lru_cache(maxsize=None)
def extinction_mag_per_airmass() -> np.ndarray:
    """Extinction coefficient k(lambda) [mag/airmass] on :data:`WAVELENGTH_NM` (linear interpolation)."""
    d = load_table("atmospheric_extinction.csv")
    return np.interp(WAVELENGTH_NM, d[:, 0], d[:, 1])


def atmosphere_transmission(airmass: float | np.ndarray) -> np.ndarray:
    """Transmission ATM(lambda) = 10^(-0.4 k(lambda) X); shape (..., n_lambda) for airmass (...)."""
    x = np.asarray(airmass, dtype=np.float64)[..., None]
    return 10.0 ** (-0.4 * extinction_mag_per_airmass() * x)


def photons_per_joule() -> np.ndarray:
    """lambda / (h c) on :data:`WAVELENGTH_NM`, photons per joule."""
    return WAVELENGTH_NM * 1e-9 / (_c.h * _c.c)


def band_rate(spectrum_w_m2_nm: np.ndarray, qe: np.ndarray, airmass: float | np.ndarray = 0.0) -> np.ndarray:
    """Photoelectrons per second per m^2 of collecting area for a source of the given spectrum.

    ``sum(F QE ATM(X) lambda/(hc) dlambda)``: F in W m^-2 nm^-1 (e.g. one star), result in
    e- s^-1 m^-2, shape of ``airmass``.
    """
    w = spectrum_w_m2_nm * qe * photons_per_joule() * DLAMBDA_NM
    return atmosphere_transmission(airmass) @ w
