"""Aperture photometry with exact-overlap circles and stadia, local annuli, honest errors and flags.

Flux: F = sum_i w_i (d_i - b) over the aperture weights w (exact overlap),
with b the sigma-clipped mean (4 sigma about the median, iterated; see
background.clipped_stats) of the annulus pixels not
claimed by any detected source. The mean, not the median: the expected
value in the aperture is the background's mean, and a median is biased by
the sky's Poisson skew (+1/3 ADU at 100 e-, which over 30 pixels is ~1 % of
an SNR-20 flux).

Error (in ADU, g = gain e-/ADU), thesis eq 2.71 for fractional weights plus
the error of the background estimate:

    var F = max(F, 0) / g + sigma_pix^2 * (sum w^2 + (sum w)^2 / n_annulus)

sigma_pix^2 (sky + dark Poisson, read noise, ADU rounding) is measured: the
background RMS map at the source when given (thousands of pixels), else the
annulus' clipped variance. For integer weights sum w^2 = n_pix as in 2.71.

Aperture correction to total flux uses a Gaussian PSF of the measured width
(the stars of the frame get the same correction, so the zero point absorbs
what a non-Gaussian PSF leaves): 1 - exp(-r^2 / 2 sigma^2) for a circle; for
a stadium the trail's points are averaged (Gauss-Legendre along the
segment) over the mass of a Gaussian inside the rectangle (erf, exact) and
inside the two end half-disks (polar Gauss-Legendre quadrature).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import erf, ndtr

from .aperture import circular_weights, pill_weights
from ..lightcurve import Flag
from .background import clipped_stats

__all__ = ["Flags", "Photometry", "aperture_photometry", "enclosed_fraction_circle", "enclosed_fraction_pill"]


# The flag bits: the light-curve schema's registry (one bit per meaning for simulated and measured curves)
Flags = Flag


@dataclass
class Photometry:
    """Per-aperture results (arrays of length n), fluxes in ADU (not yet aperture-corrected)."""
    flux: np.ndarray
    flux_err: np.ndarray
    background: np.ndarray       # per-pixel background level used (ADU)
    sigma_pix: np.ndarray        # per-pixel background noise used (ADU)
    area: np.ndarray             # sum of weights (px)
    n_annulus: np.ndarray
    flags: np.ndarray            # int, Flags bits


_GL_U = np.polynomial.legendre.leggauss(48)
_GL_R = np.polynomial.legendre.leggauss(24)
_GL_P = np.polynomial.legendre.leggauss(48)


def enclosed_fraction_circle(r, sigma) -> np.ndarray:
    """Fraction of a circular Gaussian (sigma) inside a concentric circle of radius r."""
    return 1.0 - np.exp(-0.5 * (np.asarray(r, float) / sigma) ** 2)


def enclosed_fraction_pill(r: float, length: float, sigma: float) -> float:
    """Fraction of a uniform trail of ``length`` convolved with a Gaussian inside its stadium of radius r."""
    if length <= 1e-9:
        return float(enclosed_fraction_circle(r, sigma))
    h = 0.5 * length
    tu, wu = _GL_U
    u = tu * h                                                  # trail points, centred segment
    rect = (ndtr((h - u) / sigma) - ndtr((-h - u) / sigma)) * erf(r / (np.sqrt(2) * sigma))
    tr, wr = _GL_R
    tp, wp = _GL_P
    rho = 0.5 * r * (tr + 1)
    phi = 0.5 * np.pi * tp                                      # half-disk beyond +h: phi in (-pi/2, pi/2)
    pu = h + rho[:, None] * np.cos(phi)[None, :]
    pv = rho[:, None] * np.sin(phi)[None, :]
    jac = (0.5 * r) * (0.5 * np.pi) * (wr[:, None] * wp[None, :]) * rho[:, None]
    g = np.exp(-0.5 * ((pu[None] - u[:, None, None]) ** 2 + pv[None] ** 2) / sigma ** 2) / (2 * np.pi * sigma ** 2)
    cap_plus = np.sum(g * jac[None], axis=(1, 2))
    frac = rect + cap_plus + cap_plus[::-1]                     # the -h cap mirrors the +h cap
    return float(0.5 * np.sum(wu * frac))


def _gather(arr: np.ndarray, rows: np.ndarray, cols: np.ndarray, fill):
    """arr[rows, cols] for broadcast index arrays, ``fill`` outside the frame; also the inside mask."""
    ny, nx = arr.shape
    inside = (rows >= 0) & (rows < ny) & (cols >= 0) & (cols < nx)
    v = np.ravel(arr).take(rows * nx + cols, mode="clip")
    return (v if inside.all() else np.where(inside, v, fill)), inside


def _sharp_hits(st: np.ndarray, bkg: np.ndarray, sig: np.ndarray, sigma_psf: float, region: np.ndarray) -> np.ndarray:
    """True where a pixel in ``region`` is sharper than any PSF of width sigma_psf allows.

    For a PSF centred on a pixel the brightest 4-neighbour holds at least
    ``ratio`` of the centre pixel (pixel-integrated Gaussian). A hit is a
    pixel > 5 sigma whose brightest 4-neighbour stays 3 sigma below half that.
    """
    c = erf(0.5 / (np.sqrt(2) * sigma_psf))
    nb = 0.5 * (erf(1.5 / (np.sqrt(2) * sigma_psf)) - erf(0.5 / (np.sqrt(2) * sigma_psf)))
    ratio = nb / c
    v = np.nan_to_num(st - bkg[:, None, None], nan=0.0)
    p = np.pad(v, ((0, 0), (1, 1), (1, 1)), mode="edge")
    mx4 = np.maximum(np.maximum(p[:, :-2, 1:-1], p[:, 2:, 1:-1]), np.maximum(p[:, 1:-1, :-2], p[:, 1:-1, 2:]))
    s = sig[:, None, None]
    hit = (v > 5 * s) & (mx4 + 3 * s < 0.5 * ratio * v) & region
    return np.any(hit, axis=(1, 2))


def aperture_photometry(data: np.ndarray, x, y, r: float, r_in: float, r_out: float, gain: float, *,
                        x2=None, y2=None, x1=None, y1=None, saturation: float | None = None,
                        sigma_pix=None, exclude: np.ndarray | None = None, sigma_psf: float | None = None,
                        labels: np.ndarray | None = None, own_label=None, background=None) -> Photometry:
    """Photometry of n apertures on ``data`` (raw ADU).

    Points: circles of radius r at (x, y). Streaks: give the segment ends
    (x1, y1)-(x2, y2) (arrays, NaN for a point) for stadia of radius r; the
    annulus is then the stadium ring r_in..r_out. Annulus pixels are those
    whose centre lies in the ring (for circles, the ring around the nearest
    pixel centre: a fixed offset list, so no annulus stamps are built).
    ``exclude`` (bool frame) marks pixels kept out of the annulus (other
    sources); ``labels`` and ``own_label`` (n,) or (n, k): the labels that
    belong to each source, e.g. a streak's fragments) give the segmentation
    map for the blend flag; ``sigma_psf`` enables the cosmic-ray test; ``sigma_pix`` (ADU,
    per source) overrides the annulus noise estimate.

    ``background``: a global background instead of the annuli (Source
    Extractor's BACKPHOTO_TYPE GLOBAL): a 2-D map (ADU, the frame's shape,
    subtracted pixel by pixel) or one level per source. Its own error is
    neglected (a mesh map averages thousands of pixels), so the variance is
    max(F, 0) / g + sigma_pix^2 sum w^2; ``sigma_pix`` should then be given (the
    RMS map at the source), else the annulus' clipped scatter is used.
    """
    data = np.asarray(data)
    x = np.atleast_1d(np.asarray(x, float))
    y = np.atleast_1d(np.asarray(y, float))
    n = x.size
    if x1 is None:
        x1 = y1 = x2 = y2 = np.full(n, np.nan)
    x1, y1, x2, y2 = (np.atleast_1d(np.asarray(v, float)) for v in (x1, y1, x2, y2))
    streak = np.isfinite(x1)
    out = {k: np.full(n, np.nan) for k in ("flux", "flux_err", "background", "sigma_pix", "area", "n_annulus")}
    flags = np.zeros(n, dtype=np.int64)
    own = np.asarray(0 if own_label is None else own_label)
    own_all = np.broadcast_to(own, own.shape) if own.ndim == 2 else np.broadcast_to(own.reshape(-1, 1), (n, 1))
    sig_all = None if sigma_pix is None else np.broadcast_to(np.asarray(sigma_pix, float), (n,))
    for sel in (np.flatnonzero(~streak), np.flatnonzero(streak)):
        if sel.size == 0:
            continue
        if not streak[sel[0]]:
            size = int(2 * np.ceil(r) + 3)
            half = (size - 1) // 2
            cx, cy = np.rint(x[sel]).astype(np.int64), np.rint(y[sel]).astype(np.int64)
            x0, y0 = cx - half, cy - half
            w = circular_weights(x[sel], y[sel], r, x0, y0, size)
            shape = (size, size)
            ro = int(np.ceil(r_out))
            oy, ox = np.mgrid[-ro:ro + 1, -ro:ro + 1]
            in_ring = (np.hypot(ox, oy) >= r_in) & (np.hypot(ox, oy) <= r_out)
            arow = cy[:, None] + oy[in_ring][None, :]
            acol = cx[:, None] + ox[in_ring][None, :]
            ring = np.ones(arow.shape, dtype=bool)
        else:
            xs1, ys1, xs2, ys2 = x1[sel], y1[sel], x2[sel], y2[sel]
            ext = np.ceil(r_out) + 2
            x0 = np.floor(np.minimum(xs1, xs2) - ext).astype(np.int64)
            y0 = np.floor(np.minimum(ys1, ys2) - ext).astype(np.int64)
            shape = (int(np.max(np.ceil(np.abs(ys2 - ys1) + 2 * ext)) + 1),
                     int(np.max(np.ceil(np.abs(xs2 - xs1) + 2 * ext)) + 1))
            w = pill_weights(xs1, ys1, xs2, ys2, r, x0, y0, shape)
            gy, gx = np.mgrid[0:shape[0], 0:shape[1]]
            px = (x0[:, None, None] + gx) - xs1[:, None, None]
            py = (y0[:, None, None] + gy) - ys1[:, None, None]
            dx, dy = (xs2 - xs1)[:, None, None], (ys2 - ys1)[:, None, None]
            ll = dx * dx + dy * dy
            t = np.clip((px * dx + py * dy) / np.where(ll > 0, ll, 1.0), 0.0, 1.0)
            dist = np.hypot(px - t * dx, py - t * dy)
            ring = ((dist >= r_in) & (dist <= r_out)).reshape(sel.size, -1)
            arow = np.broadcast_to((y0[:, None, None] + gy).reshape(sel.size, -1), ring.shape)
            acol = np.broadcast_to((x0[:, None, None] + gx).reshape(sel.size, -1), ring.shape)
        rows = y0[:, None, None] + np.arange(shape[0])[None, :, None]
        cols = x0[:, None, None] + np.arange(shape[1])[None, None, :]
        st, inside = _gather(data, rows, cols, np.nan)
        st = st.astype(np.float64)
        if background is None or sig_all is None:         # the annulus is needed (level or noise)
            av, ain = _gather(data, arow, acol, np.nan)
            av = av.astype(np.float64)
            ann_ok = np.isfinite(av) & ring
            if exclude is not None:
                ex, _ = _gather(exclude, arow, acol, True)
                ann_ok &= ~ex
            _, mean, std, nann = clipped_stats(np.where(ann_ok, av, np.nan), nsigma=4.0)
            mean, var = np.nan_to_num(mean), np.nan_to_num(std) ** 2
            bad_ann = np.any(~ain & ring, axis=1)
        else:
            mean = var = np.zeros(sel.size)
            nann = np.zeros(sel.size)
            bad_ann = np.zeros(sel.size, bool)
        bad_ap = np.any((w > 0) & ~np.isfinite(st), axis=(1, 2))
        sw = w.sum(axis=(1, 2))
        sw2 = (w * w).sum(axis=(1, 2))
        sp2 = var if sig_all is None else sig_all[sel] ** 2
        if background is None:
            bpix = mean[:, None, None]
            ann_term = sw * sw / np.maximum(nann, 1)
            edge = bad_ap | bad_ann | (nann < 5)
        else:
            bg = np.asarray(background, float)
            if bg.ndim == 2:
                bpix, _ = _gather(bg, rows, cols, np.nan)
                bpix = np.nan_to_num(bpix.astype(np.float64))
            else:
                bpix = np.broadcast_to(bg, (n,))[sel][:, None, None]
            mean = np.sum(w * bpix, axis=(1, 2)) / np.where(sw > 0, sw, 1.0)
            ann_term = 0.0
            edge = bad_ap | np.any((w > 0) & ~inside, axis=(1, 2))
        f = np.sum(np.where(w > 0, w * (np.nan_to_num(st) - bpix), 0.0), axis=(1, 2))
        ferr = np.sqrt(np.maximum(f, 0.0) / gain + sp2 * (sw2 + ann_term))
        fl = np.where(edge, Flags.EDGE, 0)
        if saturation is not None:
            fl |= np.where(np.any((w > 0) & (np.nan_to_num(st) >= saturation), axis=(1, 2)), Flags.SATURATED, 0)
        if labels is not None:
            lab, _ = _gather(labels, rows, cols, 0)
            other = (w > 0) & (lab > 0) & np.all(lab[..., None] != own_all[sel][:, None, None, :], axis=-1)
            fl |= np.where(np.any(other, axis=(1, 2)), Flags.BLEND, 0)
        if sigma_psf is not None:
            fl |= np.where(_sharp_hits(st, mean, np.sqrt(sp2), sigma_psf, w > 0), Flags.COSMIC, 0)
        for k, v in (("flux", f), ("flux_err", ferr), ("background", mean), ("sigma_pix", np.sqrt(sp2)),
                     ("area", sw), ("n_annulus", nann)):
            out[k][sel] = v
        flags[sel] = fl
    return Photometry(flags=flags, **out)
