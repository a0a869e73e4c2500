"""Spatially varying background and RMS maps from mesh statistics, as Source Extractor and SEP make them.

The frame is cut into ``box`` x ``box`` meshes (padded with NaN to a whole
number of meshes). Per mesh (:func:`mesh_mode`), Source Extractor's
estimator (Bertin & Arnouts 1996; the algorithm of SEP's ``backstat`` /
``backguess``): mean and standard deviation of the valid pixels, a first cut
at mean +- 2 sigma, then a histogram of bin width 10 sigma / n_levels over
mean +- 5 sigma, clipped iteratively at median +- 3 sigma until sigma
converges (the median interpolated inside its bin). The level is the mode estimate ``2.5 median - 1.5 mean`` when
``|mean - median| < 0.3 sigma`` (an uncrowded mesh), else the median
(``estimator="median"`` always takes the clipped median). The histogram is
not built: the mesh values are sorted once (numpy's SIMD sort), so every
clipped set is a contiguous run whose count, median, mean and variance come
from binary searches and running sums (float32, centred on the mesh median).

Why the mode and not the clipped median (measured on Source Extractor's own
real frame, tests/data/sep): faint sources skew the sky's distribution
upwards, and the clipped median of that frame's quantized data sat +3.4 ADU
(0.05 sigma) above Source Extractor's map, 267 ADU over a 10 px aperture,
2.3 % of an S/N-20 flux; the mode estimator matches its map to 0.002
sigma (tests/test_photometry_real.py).

Meshes with fewer than half of their pixels valid (NaN, masked, outside the
frame) take the mean of the nearest valid meshes. The mesh maps are median
filtered over ``filter_size`` meshes, the window shrinking symmetrically at
the map's edges (as SEP's ``filterback``), and brought to full resolution by
a natural bicubic spline through the mesh centres (tensor product of
``scipy.interpolate.CubicSpline(bc_type="natural")``, the spline SEP's
``makebackspline`` builds; extrapolated beyond the outer centres with the
end segments' cubics, so the map follows a gradient to the frame's edges).
scipy's RectBivariateSpline would use not-a-knot ends and differ from Source
Extractor near the edges. The spline is linear in the mesh values, so the
full map is ``W_y @ M @ W_x^T`` with the two basis matrices (one BLAS call).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.interpolate import CubicSpline
from scipy.special import erf

from ..errors import InputError

__all__ = ["Background", "estimate_background", "clipped_stats", "mesh_mode"]


@dataclass
class Background:
    """Background level and per-pixel RMS maps (ADU), plus the mesh grids they came from."""
    level: np.ndarray            # (ny, nx) float32
    rms: np.ndarray              # (ny, nx) float32
    mesh_level: np.ndarray       # (my, mx)
    mesh_rms: np.ndarray
    box: int
    global_level: float
    global_rms: float


def _clip_correction(nsigma: float) -> float:
    """std of a unit Gaussian truncated at +-nsigma (to undo the clipping bias on sigma)."""
    k = nsigma
    phi = np.exp(-0.5 * k * k) / np.sqrt(2 * np.pi)
    mass = erf(k / np.sqrt(2))
    return float(np.sqrt(1 - 2 * k * phi / mass))


def _count_below(s: np.ndarray, v: np.ndarray, n: np.ndarray, inclusive: bool) -> np.ndarray:
    """Per row of sorted ``s`` (first ``n`` entries valid): how many values are < v (or <= v). Binary search."""
    lo = np.zeros(s.shape[0], dtype=np.int64)
    hi = n.astype(np.int64)
    rix = np.arange(s.shape[0])
    while np.any(lo < hi):
        mid = (lo + hi) // 2
        val = s[rix, np.minimum(mid, s.shape[1] - 1)]
        go = (val <= v) if inclusive else (val < v)
        go &= lo < hi
        stay = (lo < hi) & ~go
        lo = np.where(go, mid + 1, lo)
        hi = np.where(stay, mid, hi)
    return lo


def clipped_stats(rows: np.ndarray, nsigma: float = 3.0, iters: int = 10):
    """Sigma-clipped median, mean, standard deviation and count of each row of ``rows`` (m, k); NaN = missing.

    Clipping is about the median at +-nsigma std. Returns (median, mean, std, n) arrays of shape (m,).
    Rows are sorted once; see the module notes.
    """
    s = np.sort(rows, axis=1)                                      # NaNs sort to the end
    m, k = s.shape
    nvalid = np.count_nonzero(np.isfinite(s), axis=1)
    # running sums of values centred on each row's middle value: float32 keeps its precision there
    ref = s[np.arange(m), np.maximum(nvalid - 1, 0) // 2].astype(np.float32)[:, None]
    s_f = np.where(np.isfinite(s), s - ref, np.float32(0.0)).astype(np.float32)
    c1 = np.zeros((m, k + 1), dtype=np.float32)
    c2 = np.zeros((m, k + 1), dtype=np.float32)
    np.cumsum(s_f, axis=1, out=c1[:, 1:])
    np.cumsum(s_f * s_f, axis=1, out=c2[:, 1:])
    rix = np.arange(m)
    lo = np.zeros(m, dtype=np.int64)
    hi = nvalid.astype(np.int64)
    corr = _clip_correction(nsigma)
    for it in range(iters + 1):
        n = hi - lo
        nn = np.maximum(n, 1)
        med = 0.5 * (s_f[rix, np.minimum(lo + (nn - 1) // 2, k - 1)] + s_f[rix, np.minimum(lo + nn // 2, k - 1)])
        mean = (c1[rix, hi] - c1[rix, lo]).astype(np.float64) / nn
        var = np.maximum((c2[rix, hi] - c2[rix, lo]) / nn - mean * mean, 0.0) * nn / np.maximum(nn - 1, 1)
        std = np.sqrt(var) / (corr if it > 0 else 1.0)
        if it == iters:
            break
        lo_new = _count_below(s_f, med - nsigma * std, nvalid, inclusive=False)
        hi_new = _count_below(s_f, med + nsigma * std, nvalid, inclusive=True)
        if it > 0 and np.array_equal(lo_new, lo) and np.array_equal(hi_new, hi):
            break
        lo, hi = lo_new, hi_new
    med = np.where(n > 0, med + ref[:, 0], np.nan)
    mean = np.where(n > 0, mean + ref[:, 0], np.nan)
    std = np.where(n > 1, std, np.nan)
    return med, mean, std, n


def mesh_mode(rows: np.ndarray, npix_mesh: np.ndarray | int, estimator: str = "mode", inplace: bool = False):
    """Source Extractor's background level and sigma of each row of ``rows`` (m, k); NaN = missing.

    ``npix_mesh``: the number of frame pixels in each mesh (a mesh with fewer
    than half of them valid is bad). Returns (level, sigma, bad) arrays of
    shape (m,). ``inplace``: ``rows`` (float32) may be sorted in place. Module notes for the algorithm; the clipping works on the
    sorted values instead of Source Extractor's histogram, whose bins are
    10 sigma / n_pix wide (0.0025 sigma for a 64^2 mesh), so the two differ
    by less than half a bin.
    """
    if estimator not in ("mode", "median"):
        raise ValueError(f"estimator must be 'mode' or 'median', got {estimator!r}")
    s = np.array(rows, dtype=np.float32, copy=not inplace)
    s.sort(axis=1)                                                 # NaNs sort to the end
    m, k = s.shape
    rix = np.arange(m)
    nvalid = np.count_nonzero(np.isfinite(s), axis=1)
    bad = (nvalid < 0.5 * np.broadcast_to(np.asarray(npix_mesh, float), (m,))) | (nvalid < 2)
    nn = np.maximum(nvalid, 1)
    ref = s[rix, (nn - 1) // 2].astype(np.float64)
    sc = s
    sc -= ref[:, None].astype(np.float32)                          # in place: the sorted copy is ours
    np.nan_to_num(sc, copy=False, nan=0.0)
    c1 = np.zeros((m, k + 1), np.float32)
    c2 = np.zeros((m, k + 1), np.float32)
    np.cumsum(sc, axis=1, out=c1[:, 1:])
    np.cumsum(sc * sc, axis=1, out=c2[:, 1:])

    def stats(lo, hi):
        n = hi - lo
        nz = np.maximum(n, 1)
        mean = (c1[rix, hi] - c1[rix, lo]).astype(np.float64) / nz
        var = np.maximum((c2[rix, hi] - c2[rix, lo]).astype(np.float64) / nz - mean * mean, 0.0)
        return n, mean, np.sqrt(var)

    zero = np.zeros(m, np.int64)
    _, mean, sig = stats(zero, nvalid.astype(np.int64))
    lo = _count_below(sc, mean - 2 * sig, nvalid, inclusive=False)        # first pass: mean +- 2 sigma
    hi = _count_below(sc, mean + 2 * sig, nvalid, inclusive=True)
    n, mean, sig = stats(lo, hi)
    bad |= n < 1
    lo = _count_below(sc, mean - 5 * sig, nvalid, inclusive=False)        # the histogram's range
    hi = _count_below(sc, mean + 5 * sig, nvalid, inclusive=True)
    sig_prev = np.ones(m)
    sig = np.full(m, np.inf)
    med = mea = np.zeros(m)
    active = ~bad
    for _ in range(100):
        n, mea_new, sig_new = stats(lo, hi)
        nz = np.maximum(n, 1)
        med_new = 0.5 * (sc[rix, np.minimum(lo + (nz - 1) // 2, k - 1)] + sc[rix, np.minimum(lo + nz // 2, k - 1)])
        sig_prev = np.where(active, sig, sig_prev)
        sig = np.where(active, sig_new, sig)
        med = np.where(active, med_new, med)
        mea = np.where(active, mea_new, mea)
        active &= (np.abs(sig / np.where(sig_prev > 0, sig_prev, 1.0) - 1.0) > 1e-4) & (sig > 0)
        if not active.any():
            break
        lo = np.where(active, _count_below(sc, med - 3 * sig, nvalid, inclusive=False), lo)
        hi = np.where(active, _count_below(sc, med + 3 * sig, nvalid, inclusive=True), hi)
    if estimator == "mode":
        crowded = np.abs(mea - med) >= 0.3 * np.where(sig > 0, sig, 1.0)
        lev = np.where(sig > 0, np.where(crowded, med, 2.5 * med - 1.5 * mea), mea)
    else:
        lev = np.where(sig > 0, med, mea)
    level = np.where(bad, np.nan, lev + ref)
    return level, np.where(bad, np.nan, sig), bad


def _fill_bad(grid: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """Replace bad meshes by the mean of the nearest valid ones (SEP's ``filterback``)."""
    out = grid.copy()
    if not bad.any():
        return out
    if bad.all():
        raise InputError("no mesh of the frame has enough valid background pixels", field="data")
    vi, vj = np.nonzero(~bad)
    bi, bj = np.nonzero(bad)
    d2 = (bi[:, None] - vi[None, :]) ** 2 + (bj[:, None] - vj[None, :]) ** 2
    near = d2 == d2.min(axis=1, keepdims=True)
    out[bi, bj] = (near * grid[vi, vj][None, :]).sum(axis=1) / near.sum(axis=1)
    return out


def _median_filter_shrinking(grid: np.ndarray, size: int) -> np.ndarray:
    """Median over (2h+1)^2 meshes, the half-width shrinking symmetrically at the edges (SEP's rule)."""
    my, mx = grid.shape
    h = size // 2
    out = grid.copy()
    if h < 1:
        return out
    hy = np.minimum(np.minimum(np.arange(my), my - 1 - np.arange(my)), h)
    hx = np.minimum(np.minimum(np.arange(mx), mx - 1 - np.arange(mx)), h)
    for ay in np.unique(hy):
        for ax in np.unique(hx):
            if ay == 0 and ax == 0:
                continue
            rows, cols = np.flatnonzero(hy == ay), np.flatnonzero(hx == ax)
            win = sliding_window_view(grid, (2 * ay + 1, 2 * ax + 1))        # window [i, j] starts at (i, j)
            sub = win[(rows - ay)[:, None], (cols - ax)[None, :]]
            out[np.ix_(rows, cols)] = np.median(sub.reshape(rows.size, cols.size, -1), axis=-1)
    return out


def spline_basis(n_px: int, n_mesh: int, box: int) -> np.ndarray:
    """(n_px, n_mesh) matrix of the natural cubic spline through mesh centres (i + 0.5) box - 0.5."""
    if n_mesh == 1:
        return np.ones((n_px, 1), np.float32)
    centres = (np.arange(n_mesh) + 0.5) * box - 0.5
    if n_mesh == 2:                                   # a natural spline through 2 points is the line
        t = (np.arange(n_px) - centres[0]) / (centres[1] - centres[0])
        return np.column_stack([1 - t, t]).astype(np.float32)
    return CubicSpline(centres, np.eye(n_mesh), bc_type="natural", extrapolate=True)(np.arange(n_px)).astype(
        np.float32)


def estimate_background(data: np.ndarray, box: int = 64, filter_size: int = 3, nsigma: float = 3.0,
                        iters: int = 10, step: int = 1, mask: np.ndarray | None = None,
                        estimator: str = "mode") -> Background:
    """Background and RMS maps of a 2-D frame (ADU). ``mask`` True = pixel not to be used (NaN/inf always are).

    ``estimator``: "mode" (Source Extractor's, default) or "median" (its clipped median). ``step`` > 1
    samples every step-th pixel in both axes (faster, 1/step more noise per mesh). ``nsigma`` and
    ``iters`` are kept for the call signature; Source Extractor's estimator fixes its cuts (2, 5, 3 sigma).
    """
    img = np.asarray(data, dtype=np.float32)
    if img.ndim != 2:
        raise InputError(f"a frame must be 2-D, got shape {img.shape}", field="data")
    ny, nx = img.shape
    if ny < box or nx < box:
        box = max(min(ny, nx) // 2, 4)
    step = max(int(step), 1)
    sub = img[::step, ::step]
    bad_px = ~np.isfinite(sub)
    if mask is not None:
        bad_px |= np.asarray(mask, bool)[::step, ::step]
    if bad_px.any():
        sub = np.where(bad_px, np.float32(np.nan), sub)
    b = -(-box // step)
    my, mx = -(-ny // box), -(-nx // box)
    if sub.shape == (my * b, mx * b):
        pad = sub
    else:
        pad = np.full((my * b, mx * b), np.nan, dtype=np.float32)
        hy, hx = min(sub.shape[0], my * b), min(sub.shape[1], mx * b)
        pad[:hy, :hx] = sub[:hy, :hx]
    rows = np.ascontiguousarray(pad.reshape(my, b, mx, b).transpose(0, 2, 1, 3)).reshape(my * mx, b * b)
    if np.shares_memory(rows, data):
        rows = rows.copy()                                      # sorted in place below: never the caller's frame
    # frame pixels (sampled) per mesh, so partial edge meshes are judged on what they hold
    cy = np.minimum(np.arange(1, my + 1) * b, sub.shape[0]) - np.arange(my) * b
    cx = np.minimum(np.arange(1, mx + 1) * b, sub.shape[1]) - np.arange(mx) * b
    npix_mesh = (cy[:, None] * cx[None, :]).ravel()
    if rows.size >= 2_000_000 and rows.shape[0] >= 4:
        # two threads (numpy's sort and cumsum release the GIL): the meshes are independent
        from concurrent.futures import ThreadPoolExecutor
        h = rows.shape[0] // 2
        with ThreadPoolExecutor(2) as ex:
            parts = list(ex.map(lambda sl: mesh_mode(rows[sl], npix_mesh[sl], estimator=estimator, inplace=True),
                                (slice(0, h), slice(h, None))))
        lev, rms, bad = (np.concatenate([p[i] for p in parts]) for i in range(3))
    else:
        lev, rms, bad = mesh_mode(rows, npix_mesh, estimator=estimator, inplace=True)
    bad = bad.reshape(my, mx)
    lev = _fill_bad(lev.reshape(my, mx), bad)
    rms = _fill_bad(rms.reshape(my, mx), bad)
    if filter_size > 1:
        lev = _median_filter_shrinking(lev, filter_size)
        rms = _median_filter_shrinking(rms, filter_size)
    lev = lev.astype(np.float32)
    rms = rms.astype(np.float32)
    wy, wx = spline_basis(ny, my, box), spline_basis(nx, mx, box)
    level = (wy @ lev) @ wx.T
    rmsmap = np.maximum((wy @ rms) @ wx.T, np.float32(1e-6))
    return Background(level=np.ascontiguousarray(level), rms=np.ascontiguousarray(rmsmap), mesh_level=lev,
                      mesh_rms=rms, box=box, global_level=float(np.median(lev)), global_rms=float(np.median(rms)))
