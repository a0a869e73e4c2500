"""Source detection: matched filter, threshold, connected components, moments, point/streak class.

The background-subtracted frame is convolved with the PSF (a Gaussian of the
expected width, ``cv2.GaussianBlur``); for white noise the filtered noise is
the pixel RMS times the kernel's L2 norm, so the threshold ``nsigma`` is in
units of the filtered noise. ``cv2.connectedComponentsWithStats`` labels the
pixels above it (8-connected). Per component, flux-weighted first and second
moments of the unfiltered image (``np.bincount`` over the labelled pixels
only) give the isophotal centroid, the axes a >= b, the angle and the
ellipticity 1 - b/a. A uniform trail of length L convolved with a PSF of
width sigma has moments L^2/12 + sigma^2 along and sigma^2 across, so
L = sqrt(12 (a^2 - b^2)); a source is a streak when a/b exceeds
``streak_elongation``. Point sources then get an iterated Gaussian-windowed
centroid (SExtractor's XWIN: x <- x + 2 sum w I (x_i - x) / sum w I with the
window sigma equal to the PSF sigma), whose second moment gives the PSF
width by adaptive moments, sigma^2 = M s^2 / (s^2 - M) - 1/12 (pixel box);
the final centroid is a least-squares fit of the pixel-integrated Gaussian
of that width (:func:`psf_centroid`): a windowed moment sampled at pixel
centres has a pixel-phase bias (~0.002 px at sigma 0.9 px, visible only at
SNR > 500) that the exact model does not.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .background import Background

__all__ = ["Sources", "detect_sources", "windowed_centroid", "psf_centroid", "gaussian_kernel_norm"]


@dataclass
class Sources:
    """Detected sources (arrays of length n). Pixel coordinates 0-based, x = column."""
    x: np.ndarray
    y: np.ndarray
    flux_iso: np.ndarray         # background-subtracted ADU in the isophote
    area: np.ndarray             # pixels
    peak: np.ndarray             # max background-subtracted ADU
    a: np.ndarray                # rms along the major axis, px
    b: np.ndarray
    theta: np.ndarray            # rad, major axis from +x towards +y
    ellipticity: np.ndarray
    length: np.ndarray           # trail length estimate, px (0 for points)
    is_streak: np.ndarray        # bool
    n_saturated: np.ndarray      # saturated pixels in the component
    label: np.ndarray            # id in ``labels``
    labels: np.ndarray           # (ny, nx) int32 segmentation map, 0 = background
    sigma_psf: float             # PSF sigma measured from the point sources (px); NaN if none

    def __len__(self) -> int:
        return int(self.x.size)


def gaussian_kernel_norm(sigma: float) -> float:
    """L2 norm of the normalised 2-D Gaussian kernel that ``cv2.GaussianBlur`` applies for ``sigma``.

    The kernel is the outer product of the 1-D kernel k, so its L2 norm
    sqrt(sum_ij (k_i k_j)^2) is sum_i k_i^2: white noise of RMS s comes out of
    the filter with RMS s * gaussian_kernel_norm(sigma).
    """
    k = cv2.getGaussianKernel(_ksize(sigma), sigma).ravel()
    return float(np.sum(k * k))


def _ksize(sigma: float) -> int:
    return int(2 * np.ceil(3 * sigma) + 1)


def windowed_centroid(img: np.ndarray, x: np.ndarray, y: np.ndarray, sigma_w: float, iters: int = 10,
                      tol: float = 1e-4):
    """Iterated Gaussian-windowed centroids of sources in a background-subtracted image.

    Returns (x, y, m2) with m2 the window-weighted mean second moment (px^2) per source.
    """
    half = int(np.ceil(4 * sigma_w)) + 1
    size = 2 * half + 1
    ny, nx = img.shape
    x = np.asarray(x, float).copy()
    y = np.asarray(y, float).copy()
    off = np.arange(size) - half
    m2 = np.full(x.shape, np.nan)
    for _ in range(iters):
        cx = np.clip(np.rint(x).astype(np.int64), 0, nx - 1)
        cy = np.clip(np.rint(y).astype(np.int64), 0, ny - 1)
        rows = cy[:, None, None] + off[None, :, None]
        cols = cx[:, None, None] + off[None, None, :]
        inside = (rows >= 0) & (rows < ny) & (cols >= 0) & (cols < nx)
        st = img[np.clip(rows, 0, ny - 1), np.clip(cols, 0, nx - 1)]
        st = np.where(inside & np.isfinite(st), st, 0.0)
        dx = (cx[:, None] + off[None, :]) - x[:, None]            # (n, size)
        dy = (cy[:, None] + off[None, :]) - y[:, None]
        wy = np.exp(-0.5 * dy * dy / sigma_w ** 2)
        wx = np.exp(-0.5 * dx * dx / sigma_w ** 2)
        w = wy[:, :, None] * wx[:, None, :] * st
        sw = w.sum(axis=(1, 2))
        ok = sw > 0
        sw = np.where(ok, sw, 1.0)
        ddx = 2 * np.einsum("nij,nj->n", w, dx) / sw
        ddy = 2 * np.einsum("nij,ni->n", w, dy) / sw
        ddx = np.where(ok, np.clip(ddx, -1.0, 1.0), 0.0)
        ddy = np.where(ok, np.clip(ddy, -1.0, 1.0), 0.0)
        x += ddx
        y += ddy
        r2 = dy[:, :, None] ** 2 + dx[:, None, :] ** 2
        m2 = np.where(ok, 0.5 * np.einsum("nij,nij->n", w, r2) / sw, np.nan)
        if np.max(np.abs(ddx) + np.abs(ddy), initial=0.0) < tol:
            break
    return x, y, m2


def psf_centroid(img: np.ndarray, x: np.ndarray, y: np.ndarray, sigma: float, iters: int = 8, tol: float = 1e-5):
    """Least-squares fit of pixel-integrated circular Gaussians (fixed sigma; free x, y, flux) on stamps.

    The model is exact for a Gaussian PSF at any sampling (products of erf
    differences), so unlike a windowed moment it has no pixel-phase bias for
    undersampled stars. Gauss-Newton, vectorized over sources: separable 1-D
    integrals and derivatives, a batched 3 x 3 solve per iteration, steps
    clipped to 0.5 px. ``img`` background-subtracted. Returns (x, y, flux).
    """
    from scipy.special import ndtr
    half = int(np.ceil(3 * sigma)) + 1
    off = np.arange(-half, half + 1)
    ny, nx = img.shape
    x = np.asarray(x, float).copy()
    y = np.asarray(y, float).copy()
    cx = np.clip(np.rint(x).astype(np.int64), 0, nx - 1)
    cy = np.clip(np.rint(y).astype(np.int64), 0, ny - 1)
    rows = cy[:, None, None] + off[None, :, None]
    cols = cx[:, None, None] + off[None, None, :]
    inside = (rows >= 0) & (rows < ny) & (cols >= 0) & (cols < nx)
    d = img[np.clip(rows, 0, ny - 1), np.clip(cols, 0, nx - 1)].astype(np.float64)
    good = inside & np.isfinite(d)
    d = np.where(good, d, 0.0)
    flux = np.maximum(d.sum(axis=(1, 2)), 1e-12)
    phi = lambda t: np.exp(-0.5 * t * t) / np.sqrt(2 * np.pi)   # noqa: E731

    def axis(c, centre):
        lo = ((centre[:, None] + off[None, :] - 0.5) - c[:, None]) / sigma
        hi = lo + 1.0 / sigma
        return ndtr(hi) - ndtr(lo), -(phi(hi) - phi(lo)) / sigma

    for _ in range(iters):
        gx, dgx = axis(x, cx)
        gy, dgy = axis(y, cy)
        base = gy[:, :, None] * gx[:, None, :]
        jac = np.stack([flux[:, None, None] * gy[:, :, None] * dgx[:, None, :],
                        flux[:, None, None] * dgy[:, :, None] * gx[:, None, :], base], axis=-1)
        jac = np.where(good[..., None], jac, 0.0).reshape(x.size, -1, 3)
        res = np.where(good, d - flux[:, None, None] * base, 0.0).reshape(x.size, -1)
        a = np.einsum("npi,npj->nij", jac, jac) + 1e-12 * np.eye(3)
        step = np.linalg.solve(a, np.einsum("npi,np->ni", jac, res)[..., None])[..., 0]
        dx = np.clip(step[:, 0], -0.5, 0.5)
        dy = np.clip(step[:, 1], -0.5, 0.5)
        x += dx
        y += dy
        flux = np.maximum(flux + step[:, 2], 1e-12)
        if np.max(np.abs(dx) + np.abs(dy), initial=0.0) < tol:
            break
    return x, y, flux


def detect_sources(data: np.ndarray, bkg: Background, sigma_psf: float, nsigma: float = 5.0, min_area: int = 5,
                   saturation: float | None = None, streak_elongation: float = 1.6) -> Sources:
    """Detect sources in ``data`` (ADU) above ``nsigma`` times the matched-filter noise."""
    img = np.asarray(data, dtype=np.float32)
    sub = cv2.subtract(img, bkg.level)
    bad = np.isnan(sub)
    if bad.any():
        sub[bad] = 0.0
    k = _ksize(sigma_psf)
    filt = cv2.GaussianBlur(sub, (k, k), sigma_psf, borderType=cv2.BORDER_REPLICATE)
    thresh = cv2.multiply(bkg.rms, float(nsigma * gaussian_kernel_norm(sigma_psf)))
    mask = cv2.compare(filt, thresh, cv2.CMP_GT)
    nlab, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    idx = np.flatnonzero(mask)
    lab = labels.ravel()[idx]
    ny, nx = img.shape
    py, px = np.divmod(idx, nx)
    val = sub.ravel()[idx].astype(np.float64)
    w = np.maximum(val, 0.0)
    cnt = lambda v: np.bincount(lab, weights=v, minlength=nlab)   # noqa: E731
    s0 = cnt(w)
    s0s = np.where(s0 > 0, s0, 1.0)
    mx = cnt(w * px) / s0s
    my = cnt(w * py) / s0s
    dxp = px - mx[lab]
    dyp = py - my[lab]
    cxx = cnt(w * dxp * dxp) / s0s
    cyy = cnt(w * dyp * dyp) / s0s
    cxy = cnt(w * dxp * dyp) / s0s
    flux = cnt(val)
    peak = np.full(nlab, -np.inf)
    np.maximum.at(peak, lab, val)
    if saturation is not None:
        nsat = np.bincount(lab, weights=(img.ravel()[idx] >= saturation).astype(float), minlength=nlab)
    else:
        nsat = np.zeros(nlab)
    area = stats[:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero((np.arange(nlab) > 0) & (area >= min_area) & (s0 > 0))
    tr = 0.5 * (cxx + cyy)
    det = np.sqrt(np.maximum((0.5 * (cxx - cyy)) ** 2 + cxy ** 2, 0.0))
    l1 = tr + det
    l2 = np.maximum(tr - det, 1e-12)
    a = np.sqrt(l1)
    b = np.sqrt(l2)
    theta = 0.5 * np.arctan2(2 * cxy, cxx - cyy)
    is_streak = a / b > streak_elongation
    length = np.where(is_streak, np.sqrt(np.maximum(12 * (l1 - l2), 0.0)), 0.0)
    x = mx.copy()
    y = my.copy()
    pts = keep[~is_streak[keep]]
    sig_meas = np.nan
    if pts.size:
        xw, yw, m2 = windowed_centroid(sub, mx[pts], my[pts], sigma_psf)
        s2 = m2 * sigma_psf ** 2 / np.maximum(sigma_psf ** 2 - m2, 1e-9) - 1.0 / 12.0
        moved = np.hypot(xw - mx[pts], yw - my[pts]) < 2.0
        good = moved & np.isfinite(s2) & (s2 > 0) & (nsat[pts] == 0) & (flux[pts] > 0)
        if np.any(good):
            snr_rank = np.argsort(-peak[pts][good])[: max(5, good.sum() // 2)]
            sig_meas = float(np.sqrt(np.median(s2[good][snr_rank])))
        sig_fit = sig_meas if np.isfinite(sig_meas) else float(np.sqrt(max(sigma_psf ** 2 - 1.0 / 12.0, 0.09)))
        xf, yf, _ = psf_centroid(sub, np.where(moved, xw, mx[pts]), np.where(moved, yw, my[pts]), sig_fit)
        fit_ok = moved & (np.hypot(xf - xw, yf - yw) < 1.0) & (nsat[pts] == 0)
        x[pts] = np.where(fit_ok, xf, np.where(moved, xw, mx[pts]))
        y[pts] = np.where(fit_ok, yf, np.where(moved, yw, my[pts]))
    return Sources(x=x[keep], y=y[keep], flux_iso=flux[keep], area=area[keep].astype(np.int64), peak=peak[keep],
                   a=a[keep], b=b[keep], theta=theta[keep], ellipticity=1 - b[keep] / a[keep], length=length[keep],
                   is_streak=is_streak[keep], n_saturated=nsat[keep].astype(np.int64), label=keep.astype(np.int32),
                   labels=labels, sigma_psf=sig_meas)
