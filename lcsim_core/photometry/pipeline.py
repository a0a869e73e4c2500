"""Frame -> measurement, and a night of frames -> a light-curve file written after every frame.

One frame (:func:`process_frame`), in steps, each a function of its own:
:func:`check_frame` (enough finite, non-constant pixels), the background
and RMS maps, :func:`first_psf_sigma` (header FWHM, station seeing or the
default) and the detection, :func:`tracking_mode` (header or the stars'
shapes), :func:`trail_vectors` (object and star trails over the exposure),
:func:`identify` (the object among the detections, with its confidence and
ambiguity), :func:`refine_trailed` (the trail-matched filter: centre,
fragments, faint trails the point filter misses), :func:`star_apertures`
(catalogue stars, detected or forced), :func:`measure_apertures` (circles
for points, stadia along the expected trail for streaks, aperture correction
to total flux), the zero point from the stars, and :func:`calibrate_object`
(magnitude and irradiance, Gaia or the SINT fallback). Whatever goes wrong
in one frame becomes flags (:class:`lcsim_core.lightcurve.Flag`) and a note
in its row; the night goes on.

Rows follow the light-curve schema (:mod:`lcsim_core.lightcurve`: time,
counts, irradiance, magnitude, snr, flags, confidence, frame and, from the
TLE prediction, range, phase angle, airmass, elevation, azimuth and the
GCRS unit vectors sun_gcrs, obs_gcrs, vel_gcrs), plus the measurement's own
columns (pixel position, ADU flux, zero point, FWHM, note). A NaN
irradiance or magnitude always comes with a flag saying why.

The light-curve file is rewritten whole after each frame (atomically, by
``lcsim_core.lightcurve.write_lightcurve``): O(n^2) in rows, ~30 ms per
write at 1,000 rows, small next to a frame's processing.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from astropy.table import Table
from scipy.special import erf

from ..errors import InputError
from ..lightcurve import Flag
from ..progress import Task, interrupted
from .background import estimate_background
from .calibrate import (I0_VEGA_W_M2, colour_correction, fit_zero_point, irradiance_from_flux, irradiance_from_sint,
                        match_nearest, stars_in_frame)
from .detect import detect_sources
from .fitsframe import Frame, read_frame
from .identify import Prediction, identify_object, predict_track, streak_filter_peak
from .measure import aperture_photometry, enclosed_fraction_circle, enclosed_fraction_pill

Flags = Flag        # the registry; photometry.measure.Flags is the same class

__all__ = ["PhotometryConfig", "process_frame", "process_night", "LightCurveWriter", "COLUMNS", "MEASURED_COLUMNS",
           "check_frame", "first_psf_sigma", "tracking_mode", "trail_vectors", "identify", "refine_trailed",
           "star_apertures", "measure_apertures", "calibrate_object"]

FWHM_PER_SIGMA = 2.0 * np.sqrt(2.0 * np.log(2.0))


@dataclass
class PhotometryConfig:
    """Tunable settings (pixel sizes in units of the measured FWHM where so named)."""
    aperture_fwhm: float = 1.75            # aperture radius / FWHM (encloses 99.9 % of a Gaussian)
    annulus_fwhm: tuple[float, float] = (3.0, 7.0)
    detect_nsigma: float = 5.0
    min_area: int = 5
    mesh_px: int = 64
    sigma_pos_arcsec: float = 20.0          # prediction uncertainty (TLE), 1 sigma
    search_radius_arcsec: float = 120.0
    min_confidence: float = 0.6            # a tie between two candidates scores <= 0.5
    star_match_px: float = 3.0
    min_zp_stars: int = 3
    zp_min_snr: float = 10.0                # fainter stars would bias log(flux) (and add little)
    g_to_instrument: float = 0.0
    sint_e_per_s_per_w_m2: float | None = None   # fallback calibration; else from the station if given
    default_fwhm_px: float = 2.5
    # predicted brightness range of the object (W/m^2 at the aperture), e.g. from a simulation; a measured
    # irradiance outside it (by more than 3 sigma) is flagged FLUX_INCONSISTENT and halves the confidence
    expected_irradiance_w_m2: tuple[float, float] | None = None
    # the solar-vs-A0V colour term on the Gaia path (needs the station's telescope and the object's elevation)
    colour_term: bool = True

    def __post_init__(self):
        s = self.sint_e_per_s_per_w_m2
        if s is not None and not (np.isfinite(s) and s > 0):
            raise InputError(f"SINT must be a positive number of e-/s per W/m^2, got {s!r}",
                             field="sint_e_per_s_per_w_m2")
        if int(self.min_zp_stars) != self.min_zp_stars or self.min_zp_stars < 1:
            raise InputError(f"the zero point needs at least 1 star, got {self.min_zp_stars!r}", field="min_zp_stars")
        e = self.expected_irradiance_w_m2
        if e is not None and not (len(e) == 2 and np.all(np.isfinite(e)) and 0 <= e[0] <= e[1]):
            raise InputError(f"the expected irradiance range must be two finite numbers 0 <= low <= high, got {e!r}",
                             field="expected_irradiance_w_m2")


#: the pre-schema column layout (files of the first ``lcsim photometry``); ``lightcurve.from_table`` converts
#: such files, and tests forge them from this list and :func:`_empty_row`
COLUMNS = ["frame", "t_start", "t_mid", "mjd_mid", "exposure_s", "tracking", "x", "y", "flux_adu", "flux_err_adu",
           "mag", "mag_err", "irradiance_w_m2", "irradiance_err_w_m2", "zp", "zp_err", "n_zp_stars", "calibration",
           "flags", "flag_names", "confidence", "distance_px", "fwhm_px", "background_adu", "note"]


def _empty_row(frame_name: str) -> dict:
    """A row of the pre-schema layout (:data:`COLUMNS`)."""
    row = {c: np.nan for c in COLUMNS}
    row.update(frame=frame_name, t_start="", t_mid="", tracking="", calibration="none", flags=0, flag_names="",
               n_zp_stars=0, confidence=0.0, note="")
    return row


#: columns of a measured light curve: the schema's (lcsim_core.lightcurve.COLUMNS) then the measurement's own
MEASURED_COLUMNS = ["time", "exposure_s", "counts", "counts_err", "irradiance", "irradiance_err", "magnitude",
                    "magnitude_err", "snr", "flags", "confidence", "frame", "range", "phase_angle", "airmass",
                    "elevation", "azimuth", "sun_gcrs", "obs_gcrs", "vel_gcrs",
                    "t_start", "tracking", "x", "y", "flux_adu", "flux_err_adu", "zp", "zp_err", "n_zp_stars",
                    "calibration", "colour_factor", "flag_names", "distance_px", "fwhm_px", "background_adu", "note"]
_UNITS = {"exposure_s": "s", "counts": "electron", "counts_err": "electron", "irradiance": "W / m2",
          "irradiance_err": "W / m2", "magnitude": "mag", "magnitude_err": "mag", "range": "m", "phase_angle": "deg",
          "elevation": "deg", "azimuth": "deg"}
_NO_TIME = "2000-01-01T00:00:00"      # a frame whose time could not be read (flagged BAD_FRAME | NOT_OBSERVABLE)


def new_row(frame_name: str) -> dict:
    """A measured row with nothing measured yet (NaN values, zero flags)."""
    row = {c: np.nan for c in MEASURED_COLUMNS}
    row.update(time=_NO_TIME, frame=frame_name, t_start="", tracking="", calibration="none", flags=0, flag_names="",
               n_zp_stars=0, confidence=0.0, note="", sun_gcrs=np.full(3, np.nan), obs_gcrs=np.full(3, np.nan),
               vel_gcrs=np.full(3, np.nan))
    return row


def _seg_dist(px, py, x1, y1, x2, y2) -> np.ndarray:
    """Distance of point(s) (px, py) to segments (x1, y1)-(x2, y2)."""
    dx, dy = x2 - x1, y2 - y1
    ll = dx * dx + dy * dy
    t = np.clip(((px - x1) * dx + (py - y1) * dy) / np.where(ll > 0, ll, 1.0), 0.0, 1.0)
    return np.hypot(px - (x1 + t * dx), py - (y1 + t * dy))


def _merged_star(src, i: int, flux: float, length: float, sigma: float, sigma_pix: float) -> bool:
    """A star merged into the object's own component (so no second label to see).

    On a trail of line density F / L the brightest pixel holds at most
    (F / L) erf(0.5 / (sqrt(2) sigma)); a star on the trail makes a peak well
    above that. A point object should be round: elongation a / b > 1.3 means
    a second source inside the isophote.
    """
    if length >= 1.0:
        expected = flux / length * erf(0.5 / (np.sqrt(2) * sigma))
        return bool(src.peak[i] > 1.5 * expected + 5 * sigma_pix)
    return bool(src.a[i] / src.b[i] > 1.3)


def _pixel_scale_arcsec(wcs) -> float:
    from astropy.wcs.utils import proj_plane_pixel_scales
    return float(np.mean(proj_plane_pixel_scales(wcs.celestial)) * 3600.0)


def _sint_for(config: PhotometryConfig, station, elevation_rad: float) -> float | None:
    if config.sint_e_per_s_per_w_m2 is not None:
        return float(config.sint_e_per_s_per_w_m2)
    if station is None:
        return None
    from ..ccd import Telescope, pickering_airmass
    zen = 0.5 * np.pi - (elevation_rad if np.isfinite(elevation_rad) else 0.5 * np.pi)
    return float(Telescope.from_station(station).sint(float(pickering_airmass(np.array([zen]))[0])))


def check_frame(frame: Frame) -> np.ndarray:
    """The frame's pixels with every non-finite one (NaN, +-inf) as NaN; InputError if too few are usable."""
    data = np.asarray(frame.data, dtype=np.float32)
    finite = np.isfinite(data)
    if finite.mean() < 0.5:
        raise InputError(f"{100 * (1 - finite.mean()):.0f} % of the pixels are NaN or infinite", source=frame.source,
                         field="data")
    if not finite.all():
        data = np.where(finite, data, np.float32(np.nan))          # +-inf masked like NaN
    if not np.any(data[finite] != data[finite][0]):
        raise InputError(f"the frame is constant ({data[finite][0]:g} everywhere)", source=frame.source, field="data")
    return data


def first_psf_sigma(frame: Frame, station, cfg: PhotometryConfig, notes: list) -> float:
    """First guess of the PSF sigma (px): header FWHM (arcsec), else the station's seeing, else the default."""
    try:
        fwhm_hdr = frame.header.get("FWHM") if frame.header is not None else None     # arcsec, optional
        fwhm_hdr = float(fwhm_hdr) if fwhm_hdr is not None and not isinstance(fwhm_hdr, bool) else None
    except (TypeError, ValueError, OverflowError):          # astropy's VerifyError is a ValueError
        fwhm_hdr = None
    if fwhm_hdr is not None and not (np.isfinite(fwhm_hdr) and fwhm_hdr > 0):
        fwhm_hdr = None
    if frame.header is not None and "FWHM" in frame.header and fwhm_hdr is None:
        notes.append("header FWHM ignored (not a positive number of arcsec)")
    if fwhm_hdr is not None and frame.wcs is not None:
        sigma0 = fwhm_hdr / _pixel_scale_arcsec(frame.wcs) / FWHM_PER_SIGMA
    elif station is not None:
        sigma0 = station.telescope.seeing_fwhm_arcsec / station.telescope.pixel_scale_arcsec / FWHM_PER_SIGMA
    else:
        sigma0 = cfg.default_fwhm_px / FWHM_PER_SIGMA
    return max(sigma0, 0.6)


def tracking_mode(frame: Frame, src, bkg, notes: list) -> str:
    """The header's tracking mode, else "rate" when most bright detections are trails."""
    if frame.tracking is not None:
        return frame.tracking
    bright = src.peak > 20 * np.median(bkg.rms)
    tracking = "rate" if bright.sum() and np.mean(src.is_streak[bright]) > 0.5 else "sidereal"
    notes.append(f"tracking inferred: {tracking}")
    return tracking


def trail_vectors(pred: Prediction | None, tracking: str, src):
    """(object trail, star trail): displacement over the exposure (dx, dy) px relative to the pixel grid."""
    if pred is not None:
        obj_trail = pred.trail_px if tracking == "sidereal" else (0.0, 0.0)
        star_trail = (0.0, 0.0) if tracking == "sidereal" else (-pred.trail_px[0], -pred.trail_px[1])
        return obj_trail, star_trail
    st = src.is_streak
    star_trail = (0.0, 0.0)
    if tracking == "rate" and st.any():
        ang = 0.5 * np.angle(np.median(np.exp(2j * src.theta[st])))
        ln = float(np.median(src.length[st]))
        star_trail = (ln * np.cos(ang), ln * np.sin(ang))
    return (0.0, 0.0), star_trail


def identify(src, pred: Prediction, obj_trail, star_xy, scale: float, cfg: PhotometryConfig):
    """The object among the detections: (Match, flags)."""
    m = identify_object(src, pred.x_mid, pred.y_mid, obj_trail, cfg.sigma_pos_arcsec / scale,
                        cfg.search_radius_arcsec / scale, star_xy=star_xy, star_radius_px=cfg.star_match_px)
    flags = 0
    if m.index < 0:
        flags |= Flags.NO_MATCH
    else:
        if m.confidence < cfg.min_confidence:
            flags |= Flags.LOW_CONFIDENCE
        if m.ambiguous:
            flags |= Flags.AMBIGUOUS
    return m, flags


def refine_trailed(data, bkg, src, pred: Prediction, m, obj_trail, sigma_eff: float, fwhm: float, r_ap: float,
                   scale: float, cfg: PhotometryConfig, notes: list):
    """The trail-matched filter on a trailed object: (position or None, confidence, distance, flags to clear,
    flags to set).

    With a detection, the filter's peak within half a trail + 1 FWHM of it gives the centre (never outside
    that circle). A faint trail is often detected only as fragments shorter than predicted, whose shape
    likelihood is then ~0; when the filter finds the whole trail there (SNR above the detection threshold), the
    confidence is recomputed for the filtered trail, whose shape is the prediction's by construction, against
    the candidates that are not pieces of it. Without a detection the filter searches the whole search circle.
    """
    obj = m.index if m is not None else -1
    obj_xy = (float(src.x[obj]), float(src.y[obj])) if obj >= 0 else None
    near = obj_xy if obj_xy is not None else (pred.x_mid, pred.y_mid)
    radius = 0.5 * np.hypot(*obj_trail) + fwhm if obj_xy is not None else cfg.search_radius_arcsec / scale
    other = None
    if obj_xy is not None:
        # sources off the line through the detection along the predicted trail are not the object's fragments
        tx, ty = obj_trail
        off = _seg_dist(src.x, src.y, obj_xy[0] - tx, obj_xy[1] - ty, obj_xy[0] + tx, obj_xy[1] + ty) >= r_ap
        lab_off = np.zeros(int(src.labels.max()) + 1, bool)
        lab_off[src.label[off]] = True
        other = lab_off[src.labels]
    xs, ys, snr = streak_filter_peak(data, bkg.level, bkg.rms, *near, obj_trail, sigma_eff, radius, other=other)
    conf = m.confidence if m is not None else 0.0
    dist = m.distance_px if m is not None else np.nan
    clear = set_ = 0
    if not (np.isfinite(snr) and snr > cfg.detect_nsigma):
        return obj_xy, conf, dist, clear, set_
    d = float(np.hypot(xs - pred.x_mid, ys - pred.y_mid))
    like = float(np.exp(-0.5 * (d * scale / cfg.sigma_pos_arcsec) ** 2))
    rest = 0.0
    if m is not None and m.candidates is not None and m.candidates.size:
        c = m.candidates
        on = _seg_dist(src.x[c], src.y[c], xs - obj_trail[0] / 2, ys - obj_trail[1] / 2,
                       xs + obj_trail[0] / 2, ys + obj_trail[1] / 2) < r_ap
        rest = float(np.sum(m.likelihood[~on]))
    conf_f = like / (like + np.exp(-4.5) + rest)
    if obj_xy is not None:
        obj_xy = (xs, ys)
        if conf_f > conf:
            conf = conf_f
            dist = d
            if conf >= cfg.min_confidence:
                clear |= Flags.LOW_CONFIDENCE
    else:
        obj_xy = (xs, ys)
        conf, dist = conf_f, d
        clear |= Flags.NO_MATCH
        set_ |= Flags.LOW_CONFIDENCE if conf < cfg.min_confidence else 0
        notes.append(f"found by the trail filter (SNR {snr:.1f})")
    return obj_xy, conf, dist, clear, set_


def star_apertures(src, star_xy, obj: int, obj_xy, star_trail, r_out: float, shape, cfg: PhotometryConfig):
    """Catalogue stars to measure: detected ones at their measured centres (never the object), the others forced
    at the catalogue position moved by the median detection offset (WCS zero-point error).
    Returns (x, y, catalogue index, own label)."""
    si, sj = match_nearest(src.x, src.y, star_xy[:, 0], star_xy[:, 1], cfg.star_match_px + 0.5 * np.hypot(*star_trail))
    keep = si != obj
    si, sj = si[keep], sj[keep]
    shift = (np.median(src.x[si] - star_xy[sj, 0]), np.median(src.y[si] - star_xy[sj, 1])) if si.size >= 3 else (0, 0)
    forced = np.setdiff1d(np.arange(len(star_xy)), sj)
    if obj_xy is not None:
        forced = forced[np.hypot(star_xy[forced, 0] - obj_xy[0], star_xy[forced, 1] - obj_xy[1]) > r_out]
    ny, nx = shape
    fx, fy = star_xy[forced, 0] + shift[0], star_xy[forced, 1] + shift[1]
    inside = (fx > r_out) & (fx < nx - 1 - r_out) & (fy > r_out) & (fy < ny - 1 - r_out)
    forced, fx, fy = forced[inside], fx[inside], fy[inside]
    flab = src.labels[np.rint(fy).astype(int), np.rint(fx).astype(int)]
    return (np.concatenate([src.x[si], fx]), np.concatenate([src.y[si], fy]),
            np.concatenate([sj, forced]).astype(int), np.concatenate([src.label[si], flab]).astype(int), si)


def measure_apertures(data, bkg, src, frame: Frame, cx, cy, trails, own, r_ap, r_in, r_out, sigma_eff: float):
    """Aperture photometry of the object (first, when present) and the stars, corrected to total flux.
    Returns (Photometry, total flux ADU, its error)."""
    tx = np.array([t[0] for t in trails])
    ty = np.array([t[1] for t in trails])
    is_pill = np.hypot(tx, ty) >= 1.0
    x1 = np.where(is_pill, cx - tx / 2, np.nan)
    y1 = np.where(is_pill, cy - ty / 2, np.nan)
    x2 = np.where(is_pill, cx + tx / 2, np.nan)
    y2 = np.where(is_pill, cy + ty / 2, np.nan)
    exclude = cv2.dilate((src.labels > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    ph = aperture_photometry(data, cx, cy, r_ap, r_in, r_out, frame.gain_e_per_adu, x1=x1, y1=y1, x2=x2, y2=y2,
                             saturation=frame.saturation_adu,
                             sigma_pix=bkg.rms[np.clip(np.rint(cy).astype(int), 0, data.shape[0] - 1),
                                     np.clip(np.rint(cx).astype(int), 0, data.shape[1] - 1)],
                             exclude=exclude, sigma_psf=sigma_eff, labels=src.labels, own_label=own)
    frac = np.array([enclosed_fraction_pill(r_ap, float(np.hypot(a, b)), sigma_eff) if p
                     else float(enclosed_fraction_circle(r_ap, sigma_eff)) for a, b, p in zip(tx, ty, is_pill)])
    return ph, ph.flux / frac, ph.flux_err / frac


def calibrate_object(row: dict, f: float, fe: float, frame: Frame, zp, pred, station, cfg: PhotometryConfig) -> int:
    """Counts, SNR, magnitude and irradiance of the object into ``row``; returns the flags it adds.

    A flux <= 0 keeps its (linear) irradiance and gets NONPOSITIVE with magnitude NaN; no calibration at all
    gives NO_CALIBRATION. Outside ``cfg.expected_irradiance_w_m2`` by more than 3 sigma: FLUX_INCONSISTENT.
    """
    flags = 0
    g = frame.gain_e_per_adu
    row.update(counts=f * g, counts_err=fe * g, snr=f / fe if fe > 0 else np.nan)
    if not f > 0:
        flags |= Flags.NONPOSITIVE
    irr = irr_err = np.nan
    if zp is not None and zp.ok and zp.n >= cfg.min_zp_stars:
        irr, irr_err = (float(v) for v in irradiance_from_flux(f, fe, frame.exposure_s, zp.zp, zp.err))
        if cfg.colour_term and station is not None:
            el = pred.el_rad if pred is not None and np.isfinite(pred.el_rad) else np.nan
            if np.isfinite(el):
                from ..ccd import pickering_airmass
                c = float(colour_correction(station, pickering_airmass(np.array([0.5 * np.pi - el]))[0]))
                irr, irr_err = irr * c, irr_err * c
                row["colour_factor"] = c
        mag = -2.5 * np.log10(irr / I0_VEGA_W_M2) if irr > 0 else np.nan
        rel = np.hypot(fe / f, 0.4 * np.log(10) * zp.err) if f > 0 else np.nan
        row.update(magnitude=mag, magnitude_err=2.5 / np.log(10) * rel, calibration="gaia")
    else:
        sint = _sint_for(cfg, station, pred.el_rad if pred is not None else np.nan)
        if sint is not None:
            irr, irr_err = (float(v) for v in irradiance_from_sint(f, fe, frame.exposure_s, g, sint))
            mag = -2.5 * np.log10(irr / I0_VEGA_W_M2) if irr > 0 else np.nan
            mag_err = 2.5 / np.log(10) * irr_err / irr if irr > 0 else np.nan
            row.update(magnitude=mag, magnitude_err=mag_err, calibration="sint")
            flags |= Flags.SINT_FALLBACK
        else:
            flags |= Flags.NO_CALIBRATION
    row.update(irradiance=irr, irradiance_err=irr_err)
    e = cfg.expected_irradiance_w_m2
    if e is not None and np.isfinite(irr) and not (e[0] - 3 * irr_err <= irr <= e[1] + 3 * irr_err):
        flags |= Flags.FLUX_INCONSISTENT
    return flags


def _geometry(row: dict, pred: Prediction) -> None:
    from ..ccd import pickering_airmass
    row.update(range=pred.range_m, elevation=float(np.degrees(pred.el_rad)), azimuth=float(np.degrees(pred.az_rad)),
               phase_angle=pred.phase_angle_deg,
               airmass=float(pickering_airmass(np.array([0.5 * np.pi - pred.el_rad]))[0]))
    for k in ("sun_gcrs", "obs_gcrs", "vel_gcrs"):
        v = getattr(pred, k)
        if v is not None:
            row[k] = np.asarray(v, float)


def process_frame(frame: Frame, predict=None, config: PhotometryConfig | None = None, station=None) -> dict:
    """Measure the object in one frame (module notes). ``predict(frame) -> Prediction`` (or None: no
    identification). Returns one row (:data:`MEASURED_COLUMNS`)."""
    cfg = config or PhotometryConfig()
    row = new_row(Path(frame.source).name)
    row.update(time=frame.t_mid.utc.isot, t_start=frame.t_start.utc.isot, exposure_s=frame.exposure_s)
    flags = 0
    notes: list[str] = []
    data = check_frame(frame)

    bkg = estimate_background(data, box=cfg.mesh_px)
    sigma0 = first_psf_sigma(frame, station, cfg, notes)
    src = detect_sources(data, bkg, sigma0, nsigma=cfg.detect_nsigma, min_area=cfg.min_area,
                         saturation=frame.saturation_adu, gain=frame.gain_e_per_adu)
    sigma_eff = float(np.sqrt(src.sigma_psf ** 2 + 1.0 / 12.0)) if np.isfinite(src.sigma_psf) else sigma0
    fwhm = FWHM_PER_SIGMA * sigma_eff
    row.update(fwhm_px=fwhm)
    r_ap = cfg.aperture_fwhm * fwhm
    r_in, r_out = (k * fwhm for k in cfg.annulus_fwhm)
    tracking = tracking_mode(frame, src, bkg, notes)
    row.update(tracking=tracking)

    pred: Prediction | None = None
    if predict is not None and frame.wcs is not None:
        try:
            pred = predict(frame)
        except InputError as exc:
            notes.append(f"no prediction: {exc}")
    if pred is None:
        flags |= Flags.NO_PREDICTION
    else:
        _geometry(row, pred)
    obj_trail, star_trail = trail_vectors(pred, tracking, src)

    stars = stars_in_frame(frame.wcs, data.shape, frame.t_mid) if frame.wcs is not None else None
    star_xy = np.column_stack([stars["x"], stars["y"]]) if stars is not None else np.zeros((0, 2))

    obj, m, scale = -1, None, None
    if pred is not None:
        scale = _pixel_scale_arcsec(frame.wcs)
        m, fl = identify(src, pred, obj_trail, star_xy, scale, cfg)
        flags |= fl
        obj = m.index
        row.update(confidence=m.confidence, distance_px=m.distance_px)
        if obj < 0:
            row.update(x=pred.x_mid, y=pred.y_mid)
    obj_xy = (float(src.x[obj]), float(src.y[obj])) if obj >= 0 else None
    long_trail = pred is not None and tracking == "sidereal" and np.hypot(*obj_trail) >= 2 * fwhm
    if long_trail:
        obj_xy, conf, dist, clear, set_ = refine_trailed(data, bkg, src, pred, m, obj_trail, sigma_eff, fwhm, r_ap,
                                                        scale, cfg, notes)
        flags = (flags & ~clear) | set_
        row.update(confidence=conf, distance_px=dist)

    star_x, star_y, star_cat, star_lab, star_det = star_apertures(src, star_xy, obj, obj_xy, star_trail, r_out,
                                                                   data.shape, cfg)
    has_obj = obj_xy is not None
    trails = [obj_trail] * has_obj + [star_trail] * star_cat.size
    cx = np.concatenate([[obj_xy[0]] if has_obj else [], star_x])
    cy = np.concatenate([[obj_xy[1]] if has_obj else [], star_y])
    own = np.concatenate([[src.label[obj] if obj >= 0 else 0] if has_obj else [], star_lab]).astype(int)[:, None]
    if has_obj and long_trail:
        # a faint trail breaks into fragments under the point filter: every fragment on it is the object's own
        on = _seg_dist(src.x, src.y, cx[0] - obj_trail[0] / 2, cy[0] - obj_trail[1] / 2,
                       cx[0] + obj_trail[0] / 2, cy[0] + obj_trail[1] / 2) < r_ap
        on[star_det] = False                # catalogue stars on the trail stay blends
        frags = src.label[on]
        own = np.tile(own, (1, max(frags.size, 1)))
        own[0, :frags.size] = frags
    if cx.size:
        ph, total, total_err = measure_apertures(data, bkg, src, frame, cx, cy, trails, own, r_ap, r_in, r_out,
                                                 sigma_eff)
    zp = None
    if star_cat.size:
        off = 1 if has_obj else 0
        ok = (ph.flags[off:] == 0) & (total[off:] > cfg.zp_min_snr * total_err[off:])
        zp = fit_zero_point(total[off:][ok], total_err[off:][ok], frame.exposure_s, stars["g"][star_cat][ok],
                            min_stars=cfg.min_zp_stars, g_to_instrument=cfg.g_to_instrument)
        row.update(n_zp_stars=zp.n)
        if zp.ok:
            row.update(zp=zp.zp, zp_err=zp.err)

    if has_obj:
        f, fe = float(total[0]), float(total_err[0])
        of = int(ph.flags[0])
        # a catalogue star on the object's aperture (stars trail along star_trail)
        if len(star_xy):
            ox1, oy1 = cx[0] - obj_trail[0] / 2, cy[0] - obj_trail[1] / 2
            ox2, oy2 = cx[0] + obj_trail[0] / 2, cy[0] + obj_trail[1] / 2
            near = _seg_dist(star_xy[:, 0], star_xy[:, 1], ox1, oy1, ox2, oy2) - 0.5 * np.hypot(*star_trail)
            if np.any(near < r_ap + fwhm):
                of |= Flags.BLEND
        if obj >= 0:
            if _merged_star(src, obj, f, float(np.hypot(*obj_trail)), sigma_eff, float(ph.sigma_pix[0])):
                of |= Flags.BLEND
            if src.n_deblended is not None and src.n_deblended[obj] > 1:
                of |= Flags.DEBLENDED
            if src.blended is not None and src.blended[obj]:
                of |= Flags.BLEND
        flags |= of
        row.update(x=float(cx[0]), y=float(cy[0]), flux_adu=f, flux_err_adu=fe,
                   background_adu=float(ph.background[0]))
        flags |= calibrate_object(row, f, fe, frame, zp, pred, station, cfg)
        if flags & Flags.FLUX_INCONSISTENT:
            row["confidence"] = 0.5 * row["confidence"]
            if row["confidence"] < cfg.min_confidence:
                flags |= Flags.LOW_CONFIDENCE
    row.update(flags=int(flags), flag_names=Flags.describe(flags), note="; ".join(notes))
    return row


class LightCurveWriter:
    """Accumulates rows and rewrites the light-curve file atomically after each one
    (:func:`lcsim_core.lightcurve.write_lightcurve`: ECSV, or by extension)."""

    def __init__(self, path, meta: dict | None = None):
        self.path = Path(path)
        self.rows: list[dict] = []
        self.meta = dict(meta or {})

    def append(self, row: dict) -> None:
        self.rows.append(row)
        self.write()

    def write(self, **meta) -> None:
        from ..lightcurve import write_lightcurve
        self.meta.update(meta)
        write_lightcurve(self.table(), self.path)

    def table(self) -> Table:
        from astropy.time import Time
        cols = {}
        n = len(self.rows)
        for c in MEASURED_COLUMNS:
            vals = [r[c] for r in self.rows]
            if c == "time":
                cols[c] = Time(vals, scale="utc") if n else Time([], format="isot", scale="utc")
            elif c in ("sun_gcrs", "obs_gcrs", "vel_gcrs"):
                cols[c] = np.array(vals, float).reshape(n, 3)
            elif c in ("flags", "n_zp_stars"):
                cols[c] = np.array(vals, np.int64)
            elif c in ("frame", "t_start", "tracking", "calibration", "flag_names", "note"):
                cols[c] = np.array(vals, dtype=str) if n else np.array([], dtype=str)
            else:
                cols[c] = np.array(vals, float)
        t = Table(cols)
        for c, unit in _UNITS.items():
            t[c].unit = unit
        t.meta.update(kind="measured", **self.meta)
        t.meta["comments"] = ["lcsim photometry light curve (lcsim_core.lightcurve schema): time = UTC mid-exposure; "
                              "counts in e- (aperture-corrected, total), irradiance in W/m^2 at the aperture; "
                              "flux_adu in ADU; range, phase_angle, airmass, elevation, azimuth and the GCRS unit "
                              "vectors from the TLE prediction; flags: see flag_bits"]
        return t


def _bad_frame_time(path, rows) -> str:
    """A time for a frame that could not be measured: its DATE-OBS when readable, else the previous frame's
    (so the row sorts into the night), else a placeholder (the row is NOT_OBSERVABLE either way)."""
    try:
        from astropy.io import fits
        from astropy.time import Time
        v = fits.getheader(path).get("DATE-OBS")
        return Time(str(v).strip(), scale="utc").isot
    except Exception:  # anything unreadable: fall back
        return rows[-1]["time"] if rows else _NO_TIME


def _check_out_path(out_path, frame_paths) -> Path:
    """The output must be a file of a table format, and never one of the inputs."""
    out = Path(out_path)
    if out.is_dir():
        raise InputError("the light-curve output is a directory; give a file name such as lc.ecsv", source=str(out),
                         field="out")
    if out.suffix.lower() not in (".ecsv", ".fits", ".fit", ".fts"):
        raise InputError(f"cannot write a light curve as {out.suffix or '(no extension)'!r}: use .ecsv or .fits "
                         "(it holds vector columns)", source=str(out), field="out")
    target = out.resolve()
    for p in frame_paths:
        if Path(p).resolve() == target:
            raise InputError("the light-curve output would overwrite an input frame", source=str(out), field="out")
    return out


def process_night(frame_paths, out_path, tle=None, satnum=None, station=None, allow_station_defaults: bool = False,
                  config: PhotometryConfig | None = None, progress=None, cancel=None) -> Table:
    """Measure every frame and keep ``out_path`` up to date after each (a crash keeps what is done).

    ``tle``: an ``orbit.Catalog``, a list of TLEs or a TLE file path. A frame that cannot be read or measured
    gives a BAD_FRAME row with the reason in ``note``. ``progress`` / ``cancel``: :mod:`lcsim_core.progress`
    (one "photometry" event per frame). Interrupted (cancel, Ctrl-C, an error outside a frame): the file keeps
    every finished frame with ``meta['complete'] = False`` and the cause, then
    :class:`lcsim_core.progress.Interrupted` is raised carrying the table so far.
    """
    from .. import orbit
    paths = [str(p) for p in frame_paths]
    out = _check_out_path(out_path, paths)
    catalog = None
    if tle is not None:
        catalog = tle if isinstance(tle, orbit.Catalog) else (
            orbit.Catalog(tle) if isinstance(tle, (list, tuple)) else orbit.Catalog.from_file(tle))

    def predict(fr: Frame) -> Prediction:
        loc = fr.location if fr.location is not None else getattr(station, "location", None)
        if loc is None:
            raise InputError("no site position: SITELAT/SITELONG in the header or a station", source=fr.source)
        return predict_track(catalog, fr.t_start, fr.exposure_s, loc, fr.wcs, satnum=satnum)

    meta = {"station": getattr(station, "name", None), "frames": len(paths), "complete": False}
    if catalog is not None and len(catalog) >= 1:
        sel = catalog.select([satnum]) if satnum is not None else catalog
        if len(sel) == 1:
            meta.update(satnum=int(sel.satnums[0]), name=str(sel.names[0]))
    writer = LightCurveWriter(out, meta)
    task = Task(progress, cancel)
    try:
        task.report("photometry", 0, len(paths))
        for i, p in enumerate(paths):
            task.check()
            try:
                fr = read_frame(p, station=station, allow_station_defaults=allow_station_defaults)
                row = process_frame(fr, predict if catalog is not None else None, config, station)
            except Exception as exc:  # one bad frame must not stop the night; its row says why
                row = new_row(Path(p).name)
                bad = Flags.BAD_FRAME | Flags.NOT_OBSERVABLE
                row.update(flags=int(bad), flag_names=Flags.describe(bad), note=f"{type(exc).__name__}: {exc}",
                           time=_bad_frame_time(p, writer.rows))
            writer.rows.append(row)
            writer.write(frames_done=i + 1, complete=i + 1 == len(paths))
            # one event per frame, as documented: a frame is long work, and the rate limit would
            # drop the report of a frame measured within 50 ms of the previous one
            task.report("photometry", i + 1, len(paths), item=Path(p).name, force=True)
        if not paths:
            writer.write(frames_done=0, complete=True)
    except (Exception, KeyboardInterrupt) as exc:
        cause = interrupted(None, exc)
        writer.write(complete=False, stopped=cause.cause, frames_done=len(writer.rows))
        raise interrupted(writer.table(), exc) from (exc if cause.cause == "error" else None)
    return writer.table()
