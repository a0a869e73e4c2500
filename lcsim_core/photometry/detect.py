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

__all__ = ["Sources", "detect_sources", "windowed_centroid", "psf_centroid", "gaussian_kernel_norm", "flux_radius",
           "sextractor_windowed_centroid"]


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
    xwin: np.ndarray | None = None         # Source Extractor's windowed centroid (``windowed=True``)
    ywin: np.ndarray | None = None
    flux_radius: np.ndarray | None = None  # half-light radius (px) that sets the window
    n_deblended: np.ndarray | None = None  # how many objects the source's isophote was split into (1: none)
    blended: np.ndarray | None = None      # True: the isophote holds more peaks than could be split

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


def _stamps(img: np.ndarray, x: np.ndarray, y: np.ndarray, off: np.ndarray):
    """Square stamps of ``img`` around the pixels nearest (x, y): (stamps (n, k, k) with pixels outside the
    frame or non-finite set to 0, dx (n, k) and dy (n, k) the pixel-centre offsets from (x, y))."""
    ny, nx = img.shape
    cx = np.clip(np.rint(x).astype(np.int64), 0, nx - 1)
    cy = np.clip(np.rint(y).astype(np.int64), 0, ny - 1)
    rows = cy[:, None, None] + off[None, :, None]
    cols = cx[:, None, None] + off[None, None, :]
    inside = (rows >= 0) & (rows < ny) & (cols >= 0) & (cols < nx)
    st = img[np.clip(rows, 0, ny - 1), np.clip(cols, 0, nx - 1)]
    st = np.where(inside & np.isfinite(st), st, 0.0)
    dx = (cx[:, None] + off[None, :]) - x[:, None]
    dy = (cy[:, None] + off[None, :]) - y[:, None]
    return st, dx, dy


def windowed_centroid(img: np.ndarray, x: np.ndarray, y: np.ndarray, sigma_w: float, iters: int = 10,
                      tol: float = 1e-4):
    """Iterated Gaussian-windowed centroids of sources in a background-subtracted image.

    Returns (x, y, m2) with m2 the window-weighted mean second moment (px^2) per source.
    """
    half = int(np.ceil(4 * sigma_w)) + 1
    size = 2 * half + 1
    x = np.asarray(x, float).copy()
    y = np.asarray(y, float).copy()
    off = np.arange(size) - half
    m2 = np.full(x.shape, np.nan)
    for _ in range(iters):
        st, dx, dy = _stamps(img, x, y, off)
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


def flux_radius(img: np.ndarray, x, y, r_max, fraction: float = 0.5, n_radii: int = 24) -> np.ndarray:
    """Radius (px) of the circle about (x, y) holding ``fraction`` of the flux inside ``r_max`` (per source).

    The growth curve is sampled with exact circular apertures
    (:func:`~lcsim_core.photometry.aperture.circular_weights`) at radii spaced
    geometrically from 0.2 px to r_max and interpolated linearly; ``img``
    background-subtracted. NaN where the flux inside r_max is not positive.
    """
    from .aperture import circular_weights
    x = np.atleast_1d(np.asarray(x, float))
    y = np.atleast_1d(np.asarray(y, float))
    r_max = np.broadcast_to(np.asarray(r_max, float), x.shape)
    out = np.full(x.shape, np.nan)
    if x.size == 0:
        return out
    size = int(2 * np.ceil(np.max(r_max)) + 3)
    half = (size - 1) // 2
    cx, cy = np.rint(x).astype(np.int64), np.rint(y).astype(np.int64)
    ny, nx = img.shape
    rows = (cy - half)[:, None, None] + np.arange(size)[None, :, None]
    cols = (cx - half)[:, None, None] + np.arange(size)[None, None, :]
    inside = (rows >= 0) & (rows < ny) & (cols >= 0) & (cols < nx)
    st = img[np.clip(rows, 0, ny - 1), np.clip(cols, 0, nx - 1)].astype(np.float64)
    st = np.where(inside & np.isfinite(st), st, 0.0)
    t = np.geomspace(0.2, 1.0, n_radii)
    radii = t[:, None] * r_max[None, :]                              # (k, n)
    grow = np.stack([np.einsum("nij,nij->n", circular_weights(x, y, rk, cx - half, cy - half, size), st)
                     for rk in radii])
    total = grow[-1]
    target = fraction * total
    above = grow >= target[None, :]
    k = np.argmax(above, axis=0)                                      # first radius reaching the target
    n = np.arange(x.size)
    k0 = np.maximum(k - 1, 0)
    g0, g1 = grow[k0, n], grow[k, n]
    r0, r1 = radii[k0, n], radii[k, n]
    frac = np.where(g1 > g0, (target - g0) / np.where(g1 > g0, g1 - g0, 1.0), 0.0)
    r = np.where(k == 0, radii[0, n] * np.clip(target / np.where(g1 > 0, g1, 1.0), 0.0, 1.0), r0 + frac * (r1 - r0))
    ok = total > 0
    out[ok] = r[ok]
    return out


def sextractor_windowed_centroid(img: np.ndarray, x, y, r_half, iters: int = 16, tol: float = 2e-4):
    """XWIN_IMAGE / YWIN_IMAGE: Source Extractor's windowed centroid (0-based px).

    The Gaussian window has sigma_w = 2 r_half / 2.35 (r_half = FLUX_RADIUS,
    the half-light radius: the FWHM of a Gaussian source), iterated as
    x <- x + 2 sum w I (x_i - x) / sum w I (Source Extractor's manual,
    "Windowed positional parameters"). One window per source, grouped by size.
    """
    x = np.atleast_1d(np.asarray(x, float)).copy()
    y = np.atleast_1d(np.asarray(y, float)).copy()
    sw = 2.0 * np.broadcast_to(np.asarray(r_half, float), x.shape) / 2.35
    ok = np.isfinite(sw) & (sw > 0)
    key = np.where(ok, np.ceil(4 * np.where(ok, sw, 1.0)), 0).astype(int)
    for kk in np.unique(key[ok]):
        sel = np.flatnonzero(ok & (key == kk))
        xs, ys = _windowed_varsigma(img, x[sel], y[sel], sw[sel], iters, tol)
        x[sel], y[sel] = xs, ys
    return x, y


def _windowed_varsigma(img, x, y, sigma_w, iters, tol):
    """Windowed centroid with one window sigma per source (same stamp size for the group)."""
    half = int(np.ceil(4 * np.max(sigma_w))) + 1
    size = 2 * half + 1
    off = np.arange(size) - half
    s2 = (sigma_w ** 2)[:, None]
    for _ in range(iters):
        st, dx, dy = _stamps(img, x, y, off)
        r2 = dy[:, :, None] ** 2 + dx[:, None, :] ** 2
        w = np.exp(-0.5 * r2 / s2[:, :, None]) * (r2 <= (4 * sigma_w[:, None, None]) ** 2) * st
        sw = w.sum(axis=(1, 2))
        good = sw > 0
        sw = np.where(good, sw, 1.0)
        ddx = np.where(good, 2 * np.einsum("nij,nj->n", w, dx) / sw, 0.0)
        ddy = np.where(good, 2 * np.einsum("nij,ni->n", w, dy) / sw, 0.0)
        x = x + ddx
        y = y + ddy
        if np.max(np.abs(ddx) + np.abs(ddy), initial=0.0) < tol:
            break
    return x, y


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


def _deblend_component(u: np.ndarray, f: np.ndarray, own: np.ndarray, nthresh: int, mincont: float,
                       noise_u: float, sigma_psf: float, poisson_u: float | None = None):
    """Multi-threshold split of one isophote (Source Extractor's deblending).

    ``u``: filtered image / detection threshold on the component's box (> 1
    inside), ``f``: filtered image, ``own``: the component's pixels. The
    levels are u > u_max^(l / nthresh), l = 1..nthresh-1 (exponential steps
    between the threshold and the peak). A branch (a connected piece at a
    level) is significant when it carries at least ``mincont`` of the
    component's filtered flux and its peak rises above the level it
    separates at by 5 sigma of the difference of two filtered values there
    (sky noise, plus the source's Poisson noise when ``poisson_u``, the
    gain term, is known; without the gain the rise must also be 10 % of the
    peak). Without this rule a streak's noise bumps would cut it into pieces;
    two equal Gaussian stars 4 sigma apart dip 27 % between their peaks in
    the filtered image. Wherever two or more significant branches
    appear, each is an object of its own (recursively). Pixels outside the
    branches go to the object whose Gaussian (the PSF widened by the
    branch's own spread, scaled to the branch's peak) is highest there, as
    Source Extractor assigns them. Returns (object map 0..k-1 or -1 outside,
    k, unsplit): ``unsplit`` is True when a branch with a real peak (the
    height test passed) carried less than ``mincont`` and was kept inside a
    neighbour: a blend that could not be split.
    """
    from scipy import ndimage
    umax = float(u[own].max())
    if not umax > 1.0:
        return None, 1, False
    levels = umax ** (np.arange(1, nthresh) / nthresh)
    stack = (u[None] > levels[:, None, None]) & own[None]
    struct = np.zeros((3, 3, 3), bool)
    struct[1] = True                                        # 8-connected within a level, none across levels
    lab, nl = ndimage.label(stack, structure=struct)
    if nl < 2:
        return None, 1, False
    flat = lab.ravel()
    fl = np.broadcast_to(f[None], stack.shape).ravel()
    ul = np.broadcast_to(u[None], stack.shape).ravel()
    pix = np.flatnonzero(flat)
    ids = flat[pix]
    flux = np.bincount(ids, weights=fl[pix], minlength=nl + 1)
    peak = np.zeros(nl + 1)
    np.maximum.at(peak, ids, ul[pix])
    level_of = np.zeros(nl + 1, int)
    level_of[ids] = pix // u.size
    # parent: the label one level below at the node's first pixel (levels are nested)
    first = np.full(nl + 1, -1)
    first[ids[::-1]] = pix[::-1]
    parent = np.zeros(nl + 1, int)
    has = first[1:] >= 0
    node = np.arange(1, nl + 1)[has]
    fp = first[node]
    below = fp - u.size
    parent[node] = np.where(level_of[node] > 0, flat[np.maximum(below, 0)], 0)
    children = [[] for _ in range(nl + 1)]
    for n_, p_ in zip(node, parent[node]):
        children[p_].append(n_)
    total = float(f[own].sum())
    # significant: at least mincont of the flux, and a peak rising 5 noise sigma above the level where the
    # branch is first seen apart (a lower bound of its saddle; noise bumps along a streak carry flux, not height)
    lvl_node = levels[level_of]
    if poisson_u is not None:        # sky + the source's own Poisson noise at the separating level (u units)
        noise_node = noise_u * np.sqrt(1.0 + poisson_u * lvl_node)
        sig = (flux >= mincont * total) & (peak - lvl_node > 5 * np.sqrt(2) * noise_node)
    else:
        noise_node = np.full(nl + 1, noise_u)
        sig = (flux >= mincont * total) & (peak - lvl_node > 5 * noise_u) & (peak - lvl_node > 0.1 * peak)
    unsplit = [False]

    def objs(n_):
        kids = children[n_]
        sk = [c for c in kids if sig[c]]
        if len(kids) >= 2 and len(sk) < 2 and sum(1 for c in kids if peak[c] - lvl_node[c] > 5 * np.sqrt(2) * noise_node[c]) >= 2:
            unsplit[0] = True
        if len(sk) >= 2:
            return [o for c in sk for o in objs(c)]
        if len(sk) == 1:
            sub = objs(sk[0])
            return sub if len(sub) > 1 else [n_]
        return [n_]

    out = objs(0)                     # node 0: the whole isophote, its children the branches at the first level
    if len(out) < 2:
        return None, 1, unsplit[0]
    k = len(out)
    ny, nx = u.shape
    obj = np.full(u.shape, -1, np.int32)
    gy, gx = np.mgrid[0:ny, 0:nx]
    score = np.full((k,) + u.shape, -np.inf)
    for i, n_ in enumerate(out):
        m = lab[level_of[n_]] == n_
        obj[m] = i
        w = f[m]
        sw = w.sum()
        mx, my = (w * gx[m]).sum() / sw, (w * gy[m]).sum() / sw
        s2 = sigma_psf ** 2 + 0.5 * ((w * ((gx[m] - mx) ** 2 + (gy[m] - my) ** 2)).sum() / sw)
        score[i] = np.log(max(float(f[m].max()), 1e-30)) - 0.5 * ((gx - mx) ** 2 + (gy - my) ** 2) / s2
    rest = own & (obj < 0)
    obj[rest] = np.argmax(score[:, rest], axis=0)
    obj[~own] = -1
    return obj, k, unsplit[0]


def deblend(labels: np.ndarray, nlab: int, filt: np.ndarray, thresh: np.ndarray, stats: np.ndarray,
            nsigma: float, sigma_psf: float, nthresh: int = 32, mincont: float = 0.005, rms=None,
            gain: float | None = None):
    """Split blended components of ``labels`` in place (multi-threshold, :func:`_deblend_component`).

    Only components holding two or more local maxima of the filtered image
    are examined. Returns (new label count, objects per label, unsplit flag per label).
    """
    import cv2 as _cv2
    peaks = (filt >= _cv2.dilate(filt, np.ones((3, 3), np.uint8))) & (labels > 0)
    npk = np.bincount(labels[peaks], minlength=nlab)
    cand = np.flatnonzero((npk >= 2) & (np.arange(nlab) > 0))
    nobj = [1] * nlab
    unsplit = [False] * nlab
    new_lab = nlab
    for c in cand:
        x0, y0, w, h = (int(v) for v in stats[c, :4])
        sl = (slice(y0, y0 + h), slice(x0, x0 + w))
        own = labels[sl] == c
        f = filt[sl]
        u = np.where(own, f / thresh[sl], 0.0)
        pu = None
        if gain is not None and rms is not None:
            # filtered variance ~ knorm^2 (rms^2 + S / gain) with S ~ the filtered level; in u = f / thresh units
            t_c, r_c = float(np.median(thresh[sl][own])), float(np.median(rms[sl][own]))
            pu = t_c / (gain * r_c * r_c)
        obj, k, uns = _deblend_component(u, f, own, nthresh, mincont, 1.0 / nsigma, sigma_psf, pu)
        unsplit[c] = uns
        if obj is None:
            continue
        sub = labels[sl]
        for i in range(1, k):
            sub[obj == i] = new_lab
            nobj.append(k)
            unsplit.append(uns)
            new_lab += 1
        nobj[c] = k
    return new_lab, np.asarray(nobj), np.asarray(unsplit, bool)


def detect_sources(data: np.ndarray, bkg: Background, sigma_psf: float, nsigma: float = 5.0, min_area: int = 5,
                   saturation: float | None = None, streak_elongation: float = 1.6, deblend_nthresh: int = 32,
                   deblend_mincont: float | None = 0.005, windowed: bool = False,
                   gain: float | None = None) -> Sources:
    """Detect sources in ``data`` (ADU) above ``nsigma`` times the matched-filter noise.

    ``deblend_mincont`` (None: no deblending) and ``deblend_nthresh`` as Source Extractor's
    DEBLEND_MINCONT / DEBLEND_NTHRESH (:func:`deblend`; ``gain`` in e-/ADU adds the sources' Poisson
    noise to its significance test). ``windowed``: also Source Extractor's
    windowed centroids and half-light radii (``xwin``, ``ywin``, ``flux_radius``).
    """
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
    nlab0 = nlab
    nobj = np.ones(nlab, int)
    unsplit = np.zeros(nlab, bool)
    if deblend_mincont is not None and nlab > 1:
        nlab, nobj, unsplit = deblend(labels, nlab, filt, thresh, stats, nsigma, sigma_psf, deblend_nthresh,
                                      deblend_mincont, rms=bkg.rms, gain=gain)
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
    area = np.bincount(lab, minlength=nlab)
    big = np.zeros(nlab, bool)
    big[:nlab0] = stats[:, cv2.CC_STAT_AREA] >= min_area
    big[nlab0:] = True                    # deblended pieces of an isophote that passed min_area
    keep = np.flatnonzero((np.arange(nlab) > 0) & big & (s0 > 0))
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
    xw = yw = rh = None
    if windowed:
        rh = flux_radius(sub, x[keep], y[keep], np.clip(6.0 * a[keep], 4.0, 30.0))
        xw, yw = sextractor_windowed_centroid(sub, x[keep], y[keep], rh)
    return Sources(x=x[keep], y=y[keep], flux_iso=flux[keep], area=area[keep].astype(np.int64), peak=peak[keep],
                   a=a[keep], b=b[keep], theta=theta[keep], ellipticity=1 - b[keep] / a[keep], length=length[keep],
                   is_streak=is_streak[keep], n_saturated=nsat[keep].astype(np.int64), label=keep.astype(np.int32),
                   labels=labels, sigma_psf=sig_meas, xwin=xw, ywin=yw, flux_radius=rh, n_deblended=nobj[keep],
                   blended=unsplit[keep])
