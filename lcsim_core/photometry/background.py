"""Spatially varying background and RMS maps from sigma-clipped mesh statistics.

The frame is cut into ``box`` x ``box`` meshes (padded with NaN to a whole
number of meshes). In each mesh the pixels on a ``step`` x ``step`` sub-grid
are sorted once; iterative sigma clipping then costs only comparisons
against the sorted rows: the clipped set is always a contiguous run of the
sorted values, so its median is an index lookup and its mean and variance
come from running sums. The clipped standard deviation is corrected for the
truncation of a Gaussian at +-nsigma. Stars and streaks sit in the upper
tail and are clipped away; meshes with less than half of their sampled
pixels left (a bright star, the frame edge, NaNs) are replaced by the median
of their valid neighbours. The mesh maps are median-filtered (OpenCV,
``filter_size`` meshes) and brought to full resolution with bicubic
interpolation (bilinear for the RMS) by ``cv2.resize``, whose half-pixel
convention puts each mesh value at its mesh's centre.

``step = 2`` samples 1/4 of the pixels (1,024 per 64^2 mesh): the statistical
error of a mesh median is then 1.25 sigma / 32 = 0.04 sigma of one pixel,
negligible for detection thresholds; the photometry takes its background
from local annuli anyway.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import erf

from ..errors import InputError

__all__ = ["Background", "estimate_background", "clipped_stats"]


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


def _fill_bad(grid: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """Replace bad meshes by the median of valid ones within growing square neighbourhoods."""
    out = grid.copy()
    if not bad.any():
        return out
    if bad.all():
        raise InputError("no mesh of the frame has enough valid background pixels", field="data")
    valid = ~bad
    my, mx = grid.shape
    for i, j in zip(*np.nonzero(bad)):
        for rad in range(1, max(my, mx) + 1):
            sl = (slice(max(i - rad, 0), i + rad + 1), slice(max(j - rad, 0), j + rad + 1))
            v = grid[sl][valid[sl]]
            if v.size:
                out[i, j] = np.median(v)
                break
    return out


def estimate_background(data: np.ndarray, box: int = 64, filter_size: int = 3, nsigma: float = 3.0,
                        iters: int = 10, step: int = 2, mask: np.ndarray | None = None) -> Background:
    """Background and RMS maps of a 2-D frame (ADU). ``mask`` True = pixel not to be used (NaNs always are)."""
    img = np.asarray(data, dtype=np.float32)
    if img.ndim != 2:
        raise InputError(f"a frame must be 2-D, got shape {img.shape}", field="data")
    ny, nx = img.shape
    if ny < box or nx < box:
        box = max(min(ny, nx) // 2, 4)
    sub = img[::step, ::step]
    if mask is not None:
        sub = np.where(mask[::step, ::step], np.nan, sub)
    b = box // step
    my, mx = -(-sub.shape[0] // b), -(-sub.shape[1] // b)
    pad = np.full((my * b, mx * b), np.nan, dtype=np.float32)
    pad[:sub.shape[0], :sub.shape[1]] = sub
    rows = pad.reshape(my, b, mx, b).transpose(0, 2, 1, 3).reshape(my * mx, b * b)
    med, _, std, n = clipped_stats(rows, nsigma, iters)
    nsampled = np.sum(np.isfinite(rows), axis=1)
    bad = (n < 0.5 * np.maximum(nsampled, 1)) | (nsampled < 0.25 * b * b) | ~np.isfinite(med) | ~np.isfinite(std)
    bad = bad.reshape(my, mx)
    lev = _fill_bad(med.reshape(my, mx), bad).astype(np.float32)
    rms = _fill_bad(std.reshape(my, mx), bad).astype(np.float32)
    if filter_size > 1 and min(my, mx) >= filter_size:
        k = 5 if filter_size >= 5 else 3
        lev = cv2.medianBlur(lev, k)
        rms = cv2.medianBlur(rms, k)
    # full resolution: mesh (i, j) centred on padded pixel rows i*box..(i+1)*box
    full_shape = (mx * box, my * box)
    level = cv2.resize(lev, full_shape, interpolation=cv2.INTER_CUBIC)[:ny, :nx]
    rmsmap = cv2.resize(rms, full_shape, interpolation=cv2.INTER_LINEAR)[:ny, :nx]
    rmsmap = np.maximum(rmsmap, np.float32(1e-6))
    return Background(level=np.ascontiguousarray(level), rms=np.ascontiguousarray(rmsmap), mesh_level=lev,
                      mesh_rms=rms, box=box, global_level=float(np.median(lev)), global_rms=float(np.median(rms)))
