"""Noisy measurements of an object's light curve in postage-stamp mode (thesis 2.102-2.109, fixed).

The light-curve engines give the mean irradiance at the aperture; :func:`simulate_light_curve`
turns it into what a CCD would measure, one exposure per time:

1. mean object electrons ``C_all = SINT(X) I dt`` (2.103; SINT at the line of sight's airmass, so
   atmospheric extinction is included and the recovered irradiance is extinction-corrected);
2. a small stamp around the object: the pixel-integrated PSF times C_all plus the sky background
   and dark current per pixel (2.104), read out with :func:`lcsim_core.ccd.sample_pixels`
   (Poisson, full well, read noise, ADU rounding, ADC range);
3. aperture photometry (ERRATA 2.106): the sum of the object + noise counts over the aperture
   pixels minus the *expected* background and dark counts in those pixels (the background is
   assumed known, as from the millions of sky pixels of a real frame), divided by the PSF
   fraction inside the aperture (aperture correction) to estimate the whole object signal;
4. irradiance (2.107), magnitude (2.108, zero point I_0 = 2.518e-8 W/m^2), the formula SNR
   (2.70-2.71 fixed) and flags.

The aperture is the set of stamp pixels whose centres lie within ``aperture_radius_fwhm`` x FWHM
of the centroid (default 1 FWHM, 94 % of a Gaussian's flux; the thesis's Airy-core area of 2.69
is under one pixel for a seeing-limited 0.36 m telescope and would discard most of the light).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import ccd
from .constants import AU_M, SOLAR_CONSTANT_W_M2, VEGA_ZERO_POINT_W_M2
from .errors import InputError
from .station import Telescope

#: Flag bits of a measurement.
FLAG_SATURATED = 1       #: a pixel in the aperture reached the full well or the ADC maximum
FLAG_LOW_SNR = 2         #: expected SNR at or below the limit
FLAG_NONPOSITIVE = 4     #: measured object counts <= 0 (magnitude undefined: NaN)
FLAG_NOT_OBSERVABLE = 8  #: the caller's ``valid`` mask was False (no measurement: NaN values)


@dataclass
class Measurement:
    """Per-exposure results (arrays of shape (n,)).

    counts_e: measured object electrons (aperture-corrected total); counts_adu: the same in ADU;
    mean_counts_e: the true mean object electrons C_all; irradiance_W_m2: measured irradiance
    at the aperture (outside the atmosphere); magnitude; snr: formula SNR of the mean signal;
    snr_meas: the SNR an observer would compute from the measured counts; sigma_e: formula
    standard deviation of counts_e; background_e_per_pix: sky electrons per pixel per exposure;
    aperture_pix: pixels in the aperture; aperture_fraction: PSF flux fraction in it; flags.
    """

    counts_e: np.ndarray
    counts_adu: np.ndarray
    mean_counts_e: np.ndarray
    irradiance_W_m2: np.ndarray
    magnitude: np.ndarray
    snr: np.ndarray
    snr_meas: np.ndarray
    sigma_e: np.ndarray
    background_e_per_pix: np.ndarray
    aperture_pix: np.ndarray
    aperture_fraction: np.ndarray
    flags: np.ndarray

    def to_table(self, times, **meta):
        """An astropy Table (time, counts_e, counts_adu, irradiance, magnitude, snr, snr_meas, sigma_e,
        mean_counts_e, background_e_per_pix, flags) with units, for ECSV output; ``meta`` goes to
        ``table.meta`` together with the flag bit meanings."""
        import astropy.units as u
        from astropy.table import Table

        e = u.electron
        tab = Table({"time": times, "counts_e": self.counts_e * e, "counts_adu": self.counts_adu * u.adu,
                     "irradiance": self.irradiance_W_m2 * u.W / u.m ** 2, "magnitude": self.magnitude * u.mag,
                     "snr": self.snr, "snr_meas": self.snr_meas, "sigma_e": self.sigma_e * e,
                     "mean_counts_e": self.mean_counts_e * e, "background_e_per_pix": self.background_e_per_pix * e,
                     "flags": self.flags})
        tab.meta["flags"] = {"1": "saturated", "2": "SNR at or below the limit", "4": "measured counts <= 0",
                             "8": "not observable"}
        tab.meta.update(meta)
        return tab


def magnitude_from_irradiance(irradiance_w_m2: np.ndarray) -> np.ndarray:
    """Apparent magnitude -2.5 log10(I / I_0), I_0 = 2.518e-8 W/m^2 (2.108); NaN where I <= 0."""
    i = np.asarray(irradiance_w_m2, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(i > 0, -2.5 * np.log10(np.where(i > 0, i, 1.0) / VEGA_ZERO_POINT_W_M2), np.nan)


def measure(mean_object_e: np.ndarray, background_e_per_pix: np.ndarray, telescope: Telescope,
            rng: np.random.Generator, *, sint: np.ndarray | float | None = None, psf: str = "gaussian",
            aperture_radius_fwhm: float = 1.0, offsets_pix: tuple[np.ndarray, np.ndarray] | None = None,
            snr_limit: float = 0.0, valid: np.ndarray | None = None) -> Measurement:
    """Noisy stamp-mode measurements of n exposures (steps 2-4 of the module docstring).

    mean_object_e (n,): mean object electrons per exposure; background_e_per_pix (n,) sky
    electrons per pixel per exposure (dark current is added from ``telescope``); sint: e-/s per
    W/m^2 used to convert counts back to irradiance (default ``telescope.sint(0)``, i.e. no
    atmosphere); offsets_pix: the object's sub-pixel position (dx, dy) in [-1/2, 1/2) relative to
    the stamp's centre pixel, default uniform random from ``rng``; valid (n,) bool: where False
    nothing is sampled and the outputs are NaN with :data:`FLAG_NOT_OBSERVABLE`.
    """
    c_all = np.atleast_1d(np.asarray(mean_object_e, dtype=np.float64))
    n = c_all.size
    bg = np.broadcast_to(np.asarray(background_e_per_pix, dtype=np.float64), (n,)).copy()
    if np.any(c_all < 0) or np.any(~np.isfinite(c_all)):
        raise InputError("mean object counts must be finite and >= 0", field="mean_object_e")
    if np.any(bg < 0) or np.any(~np.isfinite(bg)):
        raise InputError("background counts must be finite and >= 0", field="background_e_per_pix")
    if aperture_radius_fwhm <= 0:
        raise InputError("aperture radius must be > 0", field="aperture_radius_fwhm")
    ok = np.ones(n, bool) if valid is None else np.broadcast_to(np.asarray(valid, bool), (n,))
    idx = np.nonzero(ok)[0]
    dt = telescope.integration_time_s
    dark = telescope.dark_current_e_per_s * dt
    fwhm_pix = telescope.fwhm_arcsec() / telescope.pixel_scale_arcsec
    r_ap = aperture_radius_fwhm * fwhm_pix
    half = int(math.ceil(r_ap + 0.5))
    if offsets_pix is None:
        dx = rng.uniform(-0.5, 0.5, idx.size)
        dy = rng.uniform(-0.5, 0.5, idx.size)
    else:
        dx = np.broadcast_to(np.asarray(offsets_pix[0], float), (n,))[idx]
        dy = np.broadcast_to(np.asarray(offsets_pix[1], float), (n,))[idx]
    stamp = ccd.psf_stamp(telescope, dx, dy, half, psf)                 # (m, S, S) flux fractions
    grid = np.arange(-half, half + 1, dtype=np.float64)
    mask = (grid[None, None, :] - dx[:, None, None]) ** 2 + (grid[None, :, None] - dy[:, None, None]) ** 2 <= r_ap ** 2
    n_ap = mask.sum(axis=(1, 2)).astype(np.float64)
    frac = np.where(mask, stamp, 0.0).sum(axis=(1, 2))
    mean_pix = c_all[idx, None, None] * stamp + (bg[idx] + dark)[:, None, None]
    adu, sat = ccd.sample_pixels(mean_pix, telescope, rng)
    g = telescope.gain_e_per_adu
    ap_sum_e = np.where(mask, (adu - telescope.bias_adu) * g, 0.0).sum(axis=(1, 2))
    s_ap = ap_sum_e - n_ap * (bg[idx] + dark)
    noise_var = n_ap * (bg[idx] + dark + telescope.read_noise_e ** 2 + g * g / 12.0)

    def full(v):
        out = np.full(n, np.nan)
        out[idx] = v
        return out

    counts = full(s_ap / frac)
    snr_mean = full(ccd.snr(frac * c_all[idx], bg[idx], n_ap, dark, telescope.read_noise_e, g))
    with np.errstate(invalid="ignore", divide="ignore"):
        snr_meas = full(s_ap / np.sqrt(np.maximum(s_ap, 0.0) + noise_var))
        sigma = full(np.sqrt(frac * c_all[idx] + noise_var) / frac)
    s = telescope.sint(0.0) if sint is None else sint
    irr = counts / (np.broadcast_to(np.asarray(s, dtype=np.float64), (n,)) * dt)
    flags = np.zeros(n, dtype=np.int32)
    flags[~ok] |= FLAG_NOT_OBSERVABLE
    satur = np.zeros(n, bool)
    satur[idx] = np.any(sat & mask, axis=(1, 2))
    flags[satur] |= FLAG_SATURATED
    flags[ok & ~(snr_mean > snr_limit)] |= FLAG_LOW_SNR
    flags[ok & ~(counts > 0)] |= FLAG_NONPOSITIVE
    return Measurement(counts, counts / g, np.where(ok, c_all, np.nan), irr, magnitude_from_irradiance(irr),
                       snr_mean, snr_meas, sigma, bg, full(n_ap), full(frac), flags)


def simulate_light_curve(irradiance_w_m2: np.ndarray, telescope: Telescope, rng: np.random.Generator, *,
                         background_e_per_pix_s: np.ndarray | float = 0.0, airmass: np.ndarray | float = 0.0,
                         valid: np.ndarray | None = None, snr_limit: float = 0.0, psf: str = "gaussian",
                         aperture_radius_fwhm: float = 1.0) -> Measurement:
    """Noisy stamp-mode light curve from the mean irradiance at the aperture (thesis 2.102-2.109).

    irradiance_w_m2 (n,): mean object irradiance outside the atmosphere (the engines' output,
    already including f_Sun); background_e_per_pix_s (n,) or scalar: sky rate, e.g.
    ``sky.background_counts(...).total``; airmass (n,) of the line of sight (0: no atmosphere);
    valid (n,): observable mask (e.g. from the constraints). One exposure of
    ``telescope.integration_time_s`` per entry. See :func:`measure` for the outputs.
    """
    irr = np.atleast_1d(np.asarray(irradiance_w_m2, dtype=np.float64))
    n = irr.size
    x = np.broadcast_to(np.asarray(airmass, dtype=np.float64), (n,))
    s = telescope.sint_fast(x)
    ok = np.isfinite(irr) & (irr >= 0) if valid is None else np.asarray(valid, bool) & np.isfinite(irr) & (irr >= 0)
    dt = telescope.integration_time_s
    c_all = np.where(ok, np.where(np.isfinite(irr), irr, 0.0) * s * dt, 0.0)
    bg = np.broadcast_to(np.asarray(background_e_per_pix_s, dtype=np.float64), (n,)) * dt
    return measure(c_all, bg, telescope, rng, sint=s, psf=psf, aperture_radius_fwhm=aperture_radius_fwhm,
                   snr_limit=snr_limit, valid=ok)


def station_light_curve(station, t, az_rad: np.ndarray, el_rad: np.ndarray, irradiance_w_m2: np.ndarray,
                        rng: np.random.Generator, *, valid: np.ndarray | None = None,
                        telescope: Telescope | None = None, sky_terms: tuple[str, ...] | None = None,
                        psf: str = "gaussian", geometry=None) -> tuple[Measurement, "object"]:
    """Stamp-mode light curve of one object seen from ``station`` at times t (n).

    az_rad, el_rad (n,): the object's topocentric azimuth and elevation; irradiance_w_m2 (n,): its mean
    irradiance outside the atmosphere (engine output incl. f_Sun); valid (n,): observable mask (e.g.
    ``ConstraintResult.observable[k]``). The sky background comes from
    :func:`lcsim_core.sky.background_counts` along the line of sight, the airmass from Pickering, the SNR
    limit from the station's constraints. ``geometry``: a :class:`~lcsim_core.geometry.SceneGeometry` at
    these times whose pointing is (az_rad, el_rad): its station frame, lines of sight and airmass are
    used instead of being computed again. Returns (Measurement, the sky Background).
    """
    from . import sky

    tel = Telescope.from_station(station) if telescope is None else telescope
    az = np.atleast_1d(np.asarray(az_rad, dtype=np.float64))
    el = np.atleast_1d(np.asarray(el_rad, dtype=np.float64))
    if geometry is None:
        x, kw = ccd.pickering_airmass(np.pi / 2 - el), {}
    else:
        x = geometry.airmass
        kw = dict(frame=geometry.frame, airmass=x[None, :], los_enu=geometry.los_enu[None], los_gcrs=geometry.los_gcrs[None])
    bg = sky.background_counts(station, t, az[None, :], el[None, :], telescope=tel, terms=sky_terms, **kw)
    meas = simulate_light_curve(irradiance_w_m2, tel, rng, background_e_per_pix_s=bg.total[0], airmass=x,
                                valid=valid, snr_limit=station.constraints.snr_limit, psf=psf)
    return meas, bg


def expected_snr(irradiance_w_m2: np.ndarray, telescope: Telescope, background_e_per_pix_s: np.ndarray,
                 airmass: np.ndarray | float = 0.0, aperture_radius_fwhm: float = 1.0) -> np.ndarray:
    """Formula SNR (no sampling) of an object of mean irradiance I, shape of the broadcast inputs.

    Uses a centred Gaussian PSF's aperture: the pixel count and flux fraction of the aperture of
    :func:`measure` for a source at a pixel centre.
    """
    dt = telescope.integration_time_s
    fwhm_pix = telescope.fwhm_arcsec() / telescope.pixel_scale_arcsec
    r_ap = aperture_radius_fwhm * fwhm_pix
    half = int(math.ceil(r_ap + 0.5))
    st = ccd.gaussian_stamp(np.zeros(1), np.zeros(1), telescope.sigma_pix(), half)[0]
    g = np.arange(-half, half + 1)
    mask = g[None, :] ** 2 + g[:, None] ** 2 <= r_ap ** 2
    n_ap, frac = float(mask.sum()), float(st[mask].sum())
    irr = np.asarray(irradiance_w_m2, dtype=np.float64)
    sig = frac * np.where(np.isfinite(irr), irr, 0.0) * telescope.sint_fast(np.asarray(airmass, float)) * dt
    bg = np.asarray(background_e_per_pix_s, dtype=np.float64) * dt
    return ccd.snr(sig, bg, n_ap, telescope.dark_current_e_per_s * dt, telescope.read_noise_e,
                   telescope.gain_e_per_adu)


def lambert_sphere_irradiance(r_obj_m: np.ndarray, r_sun_m: np.ndarray, r_obs_m: np.ndarray,
                              albedo_area_m2: np.ndarray | float, f_sun: np.ndarray | float = 1.0) -> np.ndarray:
    """Irradiance [W/m^2] at the observer from a diffuse (Lambertian) sphere of albedo x cross-section
    ``albedo_area_m2``: ``I_sun f_sun (rho A) 2/(3 pi^2) [sin phi + (pi - phi) cos phi] / d^2``, with the
    Sun-object-observer phase angle phi and the object-observer distance d (positions (..., 3) m,
    broadcast; I_sun = 1361 W/m^2 (1 AU / r_sun)^2 at the object's distance r_sun from the Sun, as in
    the night simulation). The generic brightness model of the planning SNR hook."""
    to_sun = np.asarray(r_sun_m, float) - r_obj_m
    to_obs = np.asarray(r_obs_m, float) - r_obj_m
    d = np.linalg.norm(to_obs, axis=-1)
    cphi = np.einsum("...i,...i->...", to_sun, to_obs) / (np.linalg.norm(to_sun, axis=-1) * d)
    phi = np.arccos(np.clip(cphi, -1.0, 1.0))
    phase = 2.0 / (3.0 * np.pi ** 2) * (np.sin(phi) + (np.pi - phi) * np.cos(phi))
    i_sun = SOLAR_CONSTANT_W_M2 * (AU_M / np.linalg.norm(to_sun, axis=-1)) ** 2
    return i_sun * np.asarray(f_sun) * np.asarray(albedo_area_m2) * phase / d ** 2


def make_snr_fn(station, *, telescope: Telescope | None = None, albedo_area_m2=1.0, sky_terms=None,
                aperture_radius_fwhm: float = 1.0, irradiance_fn=None):
    """An ``snr_fn(objects, t, geometry) -> snr (k, n)`` for :func:`lcsim_core.constraints.evaluate` and
    :func:`lcsim_core.plan` (the SNR hook; thesis 2.99).

    At the geometry's candidate points only (elsewhere the SNR is 0), it computes the object's mean
    irradiance - ``irradiance_fn(objects, t, geometry) -> (k, n)`` W/m^2 if given, else a Lambertian
    sphere (:func:`lambert_sphere_irradiance`) of ``albedo_area_m2`` (a number, or a mapping from an
    object's name or satnum to a number, default 1 m^2: about magnitude 12.7 at GEO range) times
    the penumbra fraction - the sky background at the line of sight from :class:`lcsim_core.sky.SkyModel`
    (station site brightness, Sun and Moon from the geometry's frame), the airmass, and returns the
    formula SNR of :func:`expected_snr` for one exposure of the station's integration time.
    """
    from . import sky

    tel = Telescope.from_station(station) if telescope is None else telescope
    model = sky.SkyModel.for_station(station, telescope=tel, terms=sky_terms)

    def _albedo(objects, k):
        if not hasattr(albedo_area_m2, "get"):
            return np.full(k, float(albedo_area_m2))
        out = np.ones(k)
        for i, o in enumerate(list(objects) if objects is not None else []):
            for key in (getattr(o, "satnum", None), getattr(o, "name", None), o):
                try:
                    if key is not None and key in albedo_area_m2:
                        out[i] = float(albedo_area_m2[key])
                        break
                except TypeError:
                    continue
        return out

    def snr_fn(objects, t, geometry):
        cand = np.asarray(geometry.candidate, bool)
        out = np.zeros(cand.shape)
        ki, ni = np.nonzero(cand)
        if ki.size == 0:
            return out
        fr = geometry.frame
        r_obj = geometry.r_obj_m[ki, ni]
        if irradiance_fn is not None:
            irr = np.asarray(irradiance_fn(objects, t, geometry), float)[ki, ni]
        else:
            fs = np.nan_to_num(geometry.f_sun[ki, ni], nan=0.0)
            irr = lambert_sphere_irradiance(r_obj, fr.r_sun_m[ni], fr.r_obs_m[ni], _albedo(objects, cand.shape[0])[ki],
                                            fs)
        el, az = geometry.el_rad[ki, ni], geometry.az_rad[ki, ni]
        geo = sky.geometry_from_azel(az, el, fr.gcrs_to_enu[ni], fr.r_sun_m[ni] - fr.r_obs_m[ni],
                                     fr.r_moon_m[ni] - fr.r_obs_m[ni], fr.r_moon_m[ni], fr.r_sun_m[ni])
        x = ccd.pickering_airmass(np.pi / 2 - el)                  # once: the sky and the extinction share it
        bg = model.rates(geo, airmass=x).total
        out[ki, ni] = expected_snr(irr, tel, bg, airmass=x, aperture_radius_fwhm=aperture_radius_fwhm)
        return out

    return snr_fn
