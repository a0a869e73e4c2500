"""Where the object should be (TLE -> SGP4 -> topocentric RA/Dec -> WCS pixels) and which detection it is.

Prediction: the object's topocentric (GCRS-axes) RA/Dec from
``lcsim_core.orbit.propagate`` and ``lcsim_core.frames.topocentric`` at the
exposure's start, middle and end, through the frame's WCS to pixels. Under
sidereal tracking the WCS holds the stars still and the object trails from
the start to the end position; under rate tracking the telescope follows the
object, which stays a point at its mid-exposure position, and the stars trail
by minus the object's motion.

Identification: each detection within the search radius gets a likelihood
``exp(-d^2 / 2 s^2) * shape`` with d its distance from the predicted
position, s the position uncertainty, and ``shape`` the agreement of its
trail (length, angle) with the predicted one; detections that coincide with
a catalogue star are down-weighted 100-fold. The confidence of the best is
its share of the total likelihood including a "not detected" hypothesis
worth a 3-sigma offset, so a lone detection at the predicted spot scores
near 1 and two equal candidates near 0.5 each.

Never silently the wrong source: a detection closer to the prediction than
the chosen one but rejected on its shape may be the object merged with
something else (a star on a point target makes an elongated blob that
looks like neither); each such detection adds a "the object is hidden in
it" hypothesis worth half its position likelihood, so a far candidate
picked past a near misfit loses its confidence. ``Match.ambiguous`` is set
when a second candidate (or such a hidden-object hypothesis) holds at least
a tenth of the best one's likelihood.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from astropy.time import Time, TimeDelta

from .detect import Sources

__all__ = ["Prediction", "predict_track", "Match", "identify_object", "streak_filter_peak"]


@dataclass
class Prediction:
    """Predicted pixel track over the exposure (0-based px) and sky position at mid-exposure."""
    x_start: float
    y_start: float
    x_mid: float
    y_mid: float
    x_end: float
    y_end: float
    ra_deg: float
    dec_deg: float
    range_m: float
    el_rad: float
    element_age_days: float
    az_rad: float = float("nan")
    sun_gcrs: np.ndarray | None = None      # unit vector object -> Sun at mid-exposure (GCRS)
    obs_gcrs: np.ndarray | None = None      # unit vector object -> observer
    vel_gcrs: np.ndarray | None = None      # unit vector of the object's GCRS velocity

    @property
    def phase_angle_deg(self) -> float:
        """Sun-object-observer angle at mid-exposure (deg); NaN without the geometry."""
        if self.sun_gcrs is None or self.obs_gcrs is None:
            return float("nan")
        return float(np.degrees(np.arccos(np.clip(np.dot(self.sun_gcrs, self.obs_gcrs), -1.0, 1.0))))

    @property
    def trail_px(self) -> tuple[float, float]:
        """Object displacement over the exposure, (dx, dy) px, relative to the stars."""
        return self.x_end - self.x_start, self.y_end - self.y_start


def predict_track(catalog, t_start: Time, exposure_s: float, location, wcs, satnum=None) -> Prediction:
    """Predict the object's pixel track in a frame. ``catalog``: an ``orbit.Catalog`` (one object or ``satnum``)."""
    from .. import frames, orbit
    from ..errors import InputError
    cat = catalog if isinstance(catalog, orbit.Catalog) else orbit.Catalog(catalog)
    if satnum is not None:
        cat = cat.select([satnum])
    if len(cat) != 1:
        raise InputError(f"the TLE file holds {len(cat)} objects {cat.names}; name the object", field="object")
    t = t_start + TimeDelta(np.array([0.0, 0.5, 1.0]) * exposure_s, format="sec")
    st = orbit.propagate(cat, t)
    if np.any(st.error[0] != 0) or not np.all(np.isfinite(st.r_gcrs_m[0])):
        raise InputError(f"SGP4 failed for {cat.names[0]} at {t_start.isot} (error codes {st.error[0].tolist()})",
                         field="tle")
    topo = frames.topocentric(st.r_gcrs_m[0], t, location)
    ra = np.degrees(topo.ra_rad)
    dec = np.degrees(topo.dec_rad)
    x, y = wcs.world_to_pixel_values(ra, dec)
    x, y = np.asarray(x, float), np.asarray(y, float)
    # the geometry columns of the light curve (lcsim_core.lightcurve), at mid-exposure
    from ..ephemeris import sun_gcrs
    r = st.r_gcrs_m[0, 1]
    unit = lambda v: v / np.linalg.norm(v)                   # noqa: E731
    sun = unit(sun_gcrs(t[1:2])[0] - r)
    obs = unit(frames.station_gcrs(location, t[1:2])[0] - r)
    vel = unit(st.v_gcrs_mps[0, 1]) if st.v_gcrs_mps is not None else None
    return Prediction(x[0], y[0], x[1], y[1], x[2], y[2], float(ra[1]), float(dec[1]), float(topo.range_m[1]),
                      float(topo.el_rad[1]), float(st.element_age_days[0, 1]), az_rad=float(topo.az_rad[1]),
                      sun_gcrs=sun, obs_gcrs=obs, vel_gcrs=vel)


@dataclass
class Match:
    """Result of the identification: index into the sources (-1: none), confidence in [0, 1]."""
    index: int
    confidence: float
    distance_px: float
    n_candidates: int
    ambiguous: bool = False
    candidates: np.ndarray | None = None    # indices into the sources within the search radius
    likelihood: np.ndarray | None = None    # their likelihoods (position x shape)


def identify_object(sources: Sources, x_pred: float, y_pred: float, expected_trail: tuple[float, float],
                    sigma_pos_px: float, search_radius_px: float, star_xy: np.ndarray | None = None,
                    star_radius_px: float = 2.0) -> Match:
    """Pick the detection consistent with the prediction (module notes). ``expected_trail`` (dx, dy) px."""
    if len(sources) == 0:
        return Match(-1, 0.0, np.nan, 0)
    d = np.hypot(sources.x - x_pred, sources.y - y_pred)
    cand = np.flatnonzero(d <= search_radius_px)
    if cand.size == 0:
        return Match(-1, 0.0, float(d.min()), 0)
    lp = float(np.hypot(*expected_trail))
    lm = sources.length[cand]
    s_len = max(2.0, 0.2 * lp)
    shape = np.exp(-0.5 * ((lm - lp) / s_len) ** 2)
    if lp > 3.0:
        ang_p = np.arctan2(expected_trail[1], expected_trail[0])
        dang = np.angle(np.exp(2j * (sources.theta[cand] - ang_p))) / 2
        shape = shape * np.where(sources.is_streak[cand], np.exp(-0.5 * (dang / 0.15) ** 2), 1.0)
    if star_xy is not None and len(star_xy):
        from scipy.spatial import cKDTree
        ds, _ = cKDTree(star_xy).query(np.column_stack([sources.x[cand], sources.y[cand]]))
        shape = shape * np.where(ds <= star_radius_px, 0.01, 1.0)
    pos = np.exp(-0.5 * (d[cand] / sigma_pos_px) ** 2)
    like = pos * shape
    none = np.exp(-0.5 * 9.0)
    best = int(np.argmax(like))
    # nearer detections rejected on shape: the object may be merged into one of them
    hidden = 0.5 * pos * ((pos > pos[best]) & (np.arange(cand.size) != best))
    conf = float(like[best] / (like.sum() + none + hidden.sum()))
    others = np.concatenate([np.delete(like, best), hidden])
    ambiguous = bool(others.size and others.max() >= 0.1 * like[best])
    return Match(int(cand[best]), conf, float(d[cand[best]]), int(cand.size), ambiguous, cand, like)


def _trail_kernel(trail: tuple[float, float], sigma: float) -> np.ndarray:
    """Unit-sum image of the PSF (Gaussian sigma) swept along ``trail`` (dx, dy) px: the streak's matched filter."""
    dx, dy = trail
    half = int(np.ceil(0.5 * max(abs(dx), abs(dy)) + 4 * sigma)) + 1
    size = 2 * half + 1
    k = np.zeros((size, size), np.float32)
    m = max(int(np.ceil(4 * np.hypot(dx, dy))), 1)
    t = (np.arange(m) + 0.5) / m - 0.5
    px, py = half + t * dx, half + t * dy
    x0, y0 = np.floor(px).astype(int), np.floor(py).astype(int)
    fx, fy = px - x0, py - y0
    for ox, oy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(k, (y0 + oy, x0 + ox), wgt.astype(np.float32))          # bilinear splat of the segment
    ks = int(2 * np.ceil(3 * sigma) + 1)
    k = cv2.GaussianBlur(k, (ks, ks), sigma)
    return k / k.sum()


def streak_filter_peak(data: np.ndarray, level: np.ndarray, rms: np.ndarray, x: float, y: float,
                       trail: tuple[float, float], sigma: float, radius: float,
                       other: np.ndarray | None = None) -> tuple[float, float, float]:
    """Centre of a streak of known trail near (x, y): the peak of the trail-matched filter within ``radius``.

    ``data`` is the frame, ``level`` and ``rms`` its background maps. The filter (the PSF swept
    along the predicted trail, ``cv2.filter2D``) collects the whole trail's
    signal, so a faint streak that the point filter breaks into fragments
    still gives one clean peak at its midpoint; the centroid of the filtered
    image above half the peak gives the sub-pixel position, taken only over
    the connected part inside the search circle (the centroid stays within
    ``radius`` of (x, y)); ``other`` (bool, frame-sized) marks the pixels
    of other sources, and filtered pixels more than 5 % of whose value
    comes from them are left out of the peak search and of the centroid,
    which then uses only pixels whose mirror image about the peak is used
    too (a bright star beside the trail must not pull the centre onto
    itself). Returns (x, y,
    SNR of the peak: filtered value / (pixel RMS x the kernel's L2 norm)),
    NaNs when the search box is off the frame.
    """
    k = _trail_kernel(trail, sigma)
    half = k.shape[0] // 2
    ny, nx = data.shape
    pad = int(np.ceil(radius)) + half + 2
    xa, xb = max(int(np.floor(x)) - pad, 0), min(int(np.ceil(x)) + pad + 1, nx)
    ya, yb = max(int(np.floor(y)) - pad, 0), min(int(np.ceil(y)) + pad + 1, ny)
    if xb - xa < 3 or yb - ya < 3:
        return np.nan, np.nan, np.nan
    cut = np.nan_to_num(np.asarray(data[ya:yb, xa:xb], np.float32) - level[ya:yb, xa:xb])
    f = cv2.filter2D(cut, -1, k, borderType=cv2.BORDER_CONSTANT)
    gy, gx = np.mgrid[ya:yb, xa:xb]
    inside = np.hypot(gx - x, gy - y) <= radius
    # the highest local maximum inside the circle (not a point on its rim climbing towards a brighter
    # source outside); none: the highest point
    knorm = np.sqrt(np.sum(k.astype(np.float64) ** 2))
    snr_map = f / (rms[ya:yb, xa:xb] * knorm)
    usable = inside
    if other is not None:
        # pixels whose filtered value takes light from another source (its pixels under the kernel)
        oc = np.where(np.asarray(other[ya:yb, xa:xb], bool), cut, np.float32(0.0))
        contam = cv2.filter2D(oc, -1, k, borderType=cv2.BORDER_CONSTANT)
        touched = contam > 0.05 * np.maximum(f - contam, 0.0)
        if (inside & ~touched).any():
            usable = inside & ~touched
    i, j = np.unravel_index(int(np.argmax(np.where(usable, f, -np.inf))), f.shape)
    # sub-pixel: the filtered trail is symmetric about its centre, so the centroid of its top half
    # (the connected region above half the peak, within half a trail + 1 sigma of it) is the centre, whatever
    # the trail's angle
    reach = np.hypot(gx - (xa + j), gy - (ya + i)) <= 0.5 * np.hypot(*trail) + sigma
    keep = usable & reach
    if keep is not inside:            # keep only pixels whose mirror image about the peak is kept too (symmetry)
        rr, cc = np.mgrid[0:f.shape[0], 0:f.shape[1]]
        mr, mc = 2 * i - rr, 2 * j - cc
        ok = (mr >= 0) & (mr < f.shape[0]) & (mc >= 0) & (mc < f.shape[1])
        keep = keep & ok & keep[np.clip(mr, 0, f.shape[0] - 1), np.clip(mc, 0, f.shape[1] - 1)]
    top = np.where(keep, np.maximum(f - 0.5 * f[i, j], 0.0), 0.0)
    _, lab = cv2.connectedComponents((top > 0).astype(np.uint8), connectivity=8)
    top = np.where(lab == lab[i, j], top, 0.0)
    snr = float(snr_map[i, j])
    return float(np.sum(top * gx) / np.sum(top)), float(np.sum(top * gy) / np.sum(top)), float(snr)
