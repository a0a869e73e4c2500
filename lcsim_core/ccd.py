"""Telescope and CCD model (thesis 2.5.1-2.5.4, 2.5.6, fixed per docs/ERRATA.md).

- :class:`lcsim_core.station.Telescope` (the one telescope type; its count conversions are below):
  aperture, central obstruction (effective area, thesis 2.72), pixel scale, sensor noise (dark,
  read, gain/truncation), full well, ADC, seeing; a station's ``station.telescope``.
- Count conversions by integrating the spectra (:mod:`lcsim_core.spectra`):
  :meth:`Telescope.sint` (thesis 2.78: e-/s per W/m^2 of sunlight-coloured irradiance) and
  :meth:`Telescope.bint` (2.87: e-/s from a V = 0 star), both as functions of airmass.
- PSFs integrated exactly over pixels (2.68): :func:`gaussian_stamp` (erf products) and
  :func:`airy_stamp` (Gauss-Legendre quadrature inside each pixel; see its docstring);
  :func:`airy_intensity` is the squared amplitude of ERRATA 2.63, with a central obstruction.
- :func:`fwhm_arcsec`: seeing and diffraction (1.028 lambda/D) combined.
- :func:`snr`: thesis 2.70-2.71 with the truncation variance g^2/12 (ERRATA 2.71).
- :func:`sample_pixels`: Poisson photo/dark electrons, full-well clipping, Gaussian read noise,
  quantisation to ADU (the truncation noise), ADC range; every noisy function takes a Generator.

Units: SI, angles in rad unless the name says otherwise; electrons (e-) and ADU.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy import special

from .constants import ARCSEC_PER_RAD
from .errors import InputError
from .station import LAMBDA_REF_M, Telescope  # the one telescope type (lcsim_core.station)



def pickering_airmass(zenith_rad: np.ndarray) -> np.ndarray:
    """Relative airmass of Pickering (2002), thesis 2.83; finite (about 38) at the horizon.

    ``X = 1 / sin(h + 244 / (165 + 47 h^1.1))`` with the altitude h = 90 deg - z in degrees;
    altitudes below 0 are clamped to the horizon value.
    """
    h = np.clip(90.0 - np.degrees(np.asarray(zenith_rad, dtype=np.float64)), 0.0, 90.0)
    return 1.0 / np.sin(np.radians(h + 244.0 / (165.0 + 47.0 * h ** 1.1)))


def fwhm_arcsec(seeing_fwhm_arcsec: float, aperture_m: float, wavelength_m: float = LAMBDA_REF_M,
                combine: str = "quadrature") -> float:
    """FWHM [arcsec] from seeing and diffraction FWHM_diff = 1.028 lambda/D (thesis 2.65).

    ``combine="quadrature"`` (default) adds the two as for a convolution of Gaussians;
    ``"max"`` takes the larger, as the thesis does.
    """
    diff = 1.028 * wavelength_m / aperture_m * ARCSEC_PER_RAD
    if combine == "quadrature":
        return math.hypot(seeing_fwhm_arcsec, diff)
    if combine == "max":
        return max(seeing_fwhm_arcsec, diff)
    raise InputError(f"combine must be 'quadrature' or 'max', got {combine!r}", field="combine")


# --------------------------------------------------------------------------- PSFs
def _phi(x: np.ndarray) -> np.ndarray:
    return 0.5 * special.erfc(-x / math.sqrt(2.0))


def gaussian_stamp(dx: np.ndarray, dy: np.ndarray, sigma_pix: float, half: int) -> np.ndarray:
    """Exact pixel integrals of a unit-flux circular Gaussian PSF (thesis 2.67-2.68 with erf).

    The stamp has (2 half + 1)^2 pixels; its centre pixel is pixel (half, half) and the source
    sits at offset (dx, dy) pixels from that pixel's centre (pixels span [i - 1/2, i + 1/2]).
    ``dx``, ``dy``: shape (n,). Returns (n, 2 half + 1, 2 half + 1) indexed [k, y, x]; each
    value is the fraction of the flux falling in that pixel (products of normal-CDF differences).
    """
    dx = np.atleast_1d(np.asarray(dx, dtype=np.float64))
    dy = np.atleast_1d(np.asarray(dy, dtype=np.float64))
    edges = np.arange(-half - 0.5, half + 1.0, 1.0)
    ex = np.diff(_phi((edges[None, :] - dx[:, None]) / sigma_pix), axis=1)
    ey = np.diff(_phi((edges[None, :] - dy[:, None]) / sigma_pix), axis=1)
    return ey[:, :, None] * ex[:, None, :]


def airy_intensity(r_pix: np.ndarray, lambda_over_d_pix: float, obstruction_ratio: float = 0.0) -> np.ndarray:
    """Airy PSF per unit area [1/pix^2], normalised to unit total flux (ERRATA 2.63: squared amplitude).

    Annular aperture with linear obstruction ratio eps: with x = pi r / (lambda/D),
    ``P = pi / (4 s^2 (1 - eps^2)) [2 J1(x)/x - eps^2 2 J1(eps x)/(eps x)]^2``, s = lambda/D in
    pixels. For eps = 0 the first zero is at x = 3.8317, i.e. r = 1.2197 lambda/D (thesis 2.62).
    """
    s = float(lambda_over_d_pix)
    x = math.pi * np.asarray(r_pix, dtype=np.float64) / s
    eps = float(obstruction_ratio)

    def jinc(u):
        out = np.ones_like(u)
        nz = np.abs(u) > 1e-8
        out[nz] = 2.0 * special.j1(u[nz]) / u[nz]
        return out

    amp = jinc(x) - (eps ** 2 * jinc(eps * x) if eps > 0 else 0.0)
    return math.pi / (4.0 * s * s * (1.0 - eps ** 2)) * amp * amp


def airy_nodes_per_pixel(lambda_over_d_pix: float) -> int:
    """Gauss-Legendre nodes per pixel axis used by :func:`airy_stamp` by default.

    The Airy intensity oscillates with period ~lambda/D in r; a Gauss-Legendre rule with n nodes
    is exact for polynomials of degree 2n - 1, and resolving each oscillation with ~4 nodes plus a
    floor of 12 gives pixel integrals accurate to ~1e-9 of the total flux (checked against the
    analytic square enclosed energy in tests/test_ccd.py and by doubling n).
    """
    return int(max(12, math.ceil(4.0 / lambda_over_d_pix) + 8))


def airy_stamp(dx: np.ndarray, dy: np.ndarray, lambda_over_d_pix: float, half: int,
               obstruction_ratio: float = 0.0, nodes: int | None = None) -> np.ndarray:
    """Pixel integrals of a unit-flux Airy PSF (same layout as :func:`gaussian_stamp`).

    No closed form exists for a square pixel, so each pixel is integrated with an n x n
    Gauss-Legendre rule (``nodes``, default :func:`airy_nodes_per_pixel`). The integrand is
    smooth (analytic) inside a pixel, so the rule converges exponentially once the oscillations
    are resolved; the centre singularity of nothing (jinc is regular at 0) needs no care.
    Returns (n, 2 half + 1, 2 half + 1).
    """
    dx = np.atleast_1d(np.asarray(dx, dtype=np.float64))
    dy = np.atleast_1d(np.asarray(dy, dtype=np.float64))
    n = airy_nodes_per_pixel(lambda_over_d_pix) if nodes is None else int(nodes)
    u, w = np.polynomial.legendre.leggauss(n)
    u, w = 0.5 * u, 0.5 * w                                      # on [-1/2, 1/2], weights sum 1
    centres = np.arange(-half, half + 1, dtype=np.float64)
    gx = (centres[:, None] + u[None, :]).ravel()                  # (S*n,)
    out = np.empty((dx.size, centres.size, centres.size))
    for k in range(dx.size):
        xx = gx[None, :] - dx[k]
        yy = gx[:, None] - dy[k]
        p = airy_intensity(np.hypot(xx, yy), lambda_over_d_pix, obstruction_ratio)
        p = p.reshape(centres.size, n, centres.size, n)
        out[k] = np.einsum("aibj,i,j->ab", p, w, w)
    return out


def psf_stamp(telescope: Telescope, dx: np.ndarray, dy: np.ndarray, half: int, kind: str = "gaussian",
              wavelength_m: float = LAMBDA_REF_M) -> np.ndarray:
    """Pixel-integrated unit-flux PSF stamps for ``telescope``: ``kind`` "gaussian" (seeing and
    diffraction, :func:`gaussian_stamp`) or "airy" (diffraction only, :func:`airy_stamp`)."""
    if kind == "gaussian":
        return gaussian_stamp(dx, dy, telescope.sigma_pix(wavelength_m), half)
    if kind == "airy":
        return airy_stamp(dx, dy, telescope.lambda_over_d_pix(wavelength_m), half, telescope.obstruction_ratio)
    raise InputError(f"PSF kind must be 'gaussian' or 'airy', got {kind!r}", field="psf")


def airy_core_area_pix(telescope: Telescope, wavelength_m: float = LAMBDA_REF_M) -> float:
    """Area of the Airy disk's central maximum in pixels^2 (thesis 2.69)."""
    r = math.asin(1.22 * wavelength_m / telescope.aperture_m) / telescope.pixel_scale_rad
    return math.pi * r * r


# --------------------------------------------------------------------------- SNR and noise
def snr(signal_e: np.ndarray, background_e_per_pix: np.ndarray, n_pix: np.ndarray, dark_e_per_pix: np.ndarray,
        read_noise_e: float, gain_e_per_adu: float) -> np.ndarray:
    """CCD signal-to-noise ratio (thesis 2.70-2.71, ERRATA 2.71).

    ``S / sqrt(S + n_pix (B + D + sigma_read^2 + g^2/12))`` with S the object electrons in the
    aperture, B and D the sky and dark electrons per pixel in the exposure, sigma_read in e-,
    g in e-/ADU (a uniform rounding error on [-g/2, g/2] has variance g^2/12). All arrays broadcast.
    """
    s = np.asarray(signal_e, dtype=np.float64)
    var = s + np.asarray(n_pix) * (np.asarray(background_e_per_pix) + np.asarray(dark_e_per_pix)
                                   + read_noise_e ** 2 + gain_e_per_adu ** 2 / 12.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(var > 0, s / np.sqrt(np.maximum(var, 1e-300)), 0.0)


@lru_cache(maxsize=64)
def _poisson_table(lam: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CDF of Poisson(lam), and per 16-bit bucket of u the smallest possible count and an 'ambiguous' flag."""
    kmax = int(lam + 15.0 * math.sqrt(lam) + 30)
    cdf = special.pdtr(np.arange(kmax + 1), lam)                 # P(K <= k)
    cdf[-1] = 1.0
    m = 1 << 16
    edges = np.arange(m + 1) / m
    lo = np.searchsorted(cdf, edges[:-1], side="right")          # smallest k with cdf[k] > u
    hi = np.searchsorted(cdf, edges[1:], side="left")
    return cdf, lo.astype(np.int32), (lo != hi)


def poisson_constant(lam: float, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Exact Poisson(lam) samples (int32) of one mean for a whole array, by inverse-CDF table lookup.

    Each sample takes one raw 64-bit word r of the generator: u = (r >> 11) 2^-53 is a float64
    uniform, and its top 16 bits pick a bucket of a quantile table holding the smallest count
    possible in the bucket; only samples whose bucket straddles a CDF step (at most one bucket per
    count value, i.e. < 1 % of them) are resolved by a binary search on u. The result is the exact
    inverse-CDF transform of u (float64 CDF), several times faster than ``rng.poisson`` on frames.
    """
    lam = float(lam)
    if lam < 0 or not math.isfinite(lam):
        raise InputError(f"Poisson mean must be finite and >= 0, got {lam}", field="mean_e")
    if lam == 0:
        return np.zeros(shape, dtype=np.int32)
    cdf, lo, amb_table = _poisson_table(lam)
    r = rng.bit_generator.random_raw(int(np.prod(shape)))
    q = (r >> np.uint64(48)).astype(np.int32)
    k = lo[q]
    amb = np.flatnonzero(amb_table[q])
    del q
    if amb.size:
        u = (r[amb] >> np.uint64(11)).astype(np.float64) * 2.0 ** -53
        k[amb] = np.searchsorted(cdf, u, side="right")
    return k.reshape(shape)


def sample_pixels(mean_e: np.ndarray, telescope: Telescope, rng: np.random.Generator, *,
                  base_e: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Read out pixels whose expected photo + dark electrons are ``base_e + mean_e`` (any shape).

    Steps: Poisson electrons (the sum of independent Poisson sources is Poisson of the summed
    mean, thesis 2.94; a scalar ``base_e`` common to all pixels, e.g. sky + dark of a frame, is
    sampled with the fast exact :func:`poisson_constant`); clip at the full well; add Gaussian
    read noise; divide by the gain, add the bias and round to integer ADU (this rounding *is* the
    truncation noise, variance g^2/12 in e-^2); clip to the ADC range [0, 2^bits - 1]. Returns
    (adu as float64, saturated mask), saturated where the well or the ADC overflowed.
    """
    mean = np.asarray(mean_e, dtype=np.float64)
    if base_e:
        e = poisson_constant(base_e, mean.shape, rng).astype(np.float64)
    else:
        e = np.zeros(mean.shape)
    nz = np.flatnonzero(mean)                                    # sources: only where they put light
    if nz.size:
        e.ravel()[nz] += rng.poisson(mean.ravel()[nz])
    sat = e >= telescope.full_well_e
    np.minimum(e, telescope.full_well_e, out=e)
    if telescope.read_noise_e > 0:
        e += telescope.read_noise_e * rng.standard_normal(e.shape, dtype=np.float32)
    e *= 1.0 / telescope.gain_e_per_adu
    e += telescope.bias_adu + 0.5
    np.floor(e, out=e)
    sat |= e >= telescope.adc_max_adu
    np.clip(e, 0.0, telescope.adc_max_adu, out=e)
    return e, sat
