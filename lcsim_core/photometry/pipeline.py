"""Frame -> measurement, and a night of frames -> a light-curve file written after every frame.

One frame: background and RMS maps, detection, tracking mode (header or the
stars' shapes), the object's predicted track, identification, for a trailed
object the trail-matched filter (centre, fragments, faint trails the point
filter misses), aperture photometry of the object and of the catalogue stars
(circles for points, stadia along the expected trail for streaks), aperture
correction to total flux, zero point from the stars (or the SINT fallback),
magnitude and irradiance. Whatever goes wrong in one frame becomes flags and
a note in its row; the night goes on.

The light-curve file is rewritten whole after each frame (atomically, by
``lcsim_core.io.write_table``): O(n^2) in rows, ~30 ms per write at 1,000
rows, small next to a frame's processing.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from astropy.table import Table
from scipy.special import erf

from ..errors import InputError
from ..io import write_table
from .background import estimate_background
from .calibrate import (I0_VEGA_W_M2, fit_zero_point, irradiance_from_flux, irradiance_from_sint,
                        magnitude_from_flux, match_nearest, stars_in_frame)
from .detect import detect_sources
from .fitsframe import Frame, read_frame
from .identify import Prediction, identify_object, predict_track, streak_filter_peak
from .measure import Flags, aperture_photometry, enclosed_fraction_circle, enclosed_fraction_pill

__all__ = ["PhotometryConfig", "process_frame", "process_night", "LightCurveWriter", "COLUMNS"]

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

    def __post_init__(self):
        s = self.sint_e_per_s_per_w_m2
        if s is not None and not (np.isfinite(s) and s > 0):
            raise InputError(f"SINT must be a positive number of e-/s per W/m^2, got {s!r}",
                             field="sint_e_per_s_per_w_m2")
        if int(self.min_zp_stars) != self.min_zp_stars or self.min_zp_stars < 1:
            raise InputError(f"the zero point needs at least 1 star, got {self.min_zp_stars!r}", field="min_zp_stars")


COLUMNS = ["frame", "t_start", "t_mid", "mjd_mid", "exposure_s", "tracking", "x", "y", "flux_adu", "flux_err_adu",
           "mag", "mag_err", "irradiance_w_m2", "irradiance_err_w_m2", "zp", "zp_err", "n_zp_stars", "calibration",
           "flags", "flag_names", "confidence", "distance_px", "fwhm_px", "background_adu", "note"]


def _empty_row(frame_name: str) -> dict:
    row = {c: np.nan for c in COLUMNS}
    row.update(frame=frame_name, t_start="", t_mid="", tracking="", calibration="none", flags=0, flag_names="",
               n_zp_stars=0, confidence=0.0, note="")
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


def process_frame(frame: Frame, predict=None, config: PhotometryConfig | None = None, station=None) -> dict:
    """Measure the object in one frame. ``predict(frame) -> Prediction`` (or None: no identification)."""
    cfg = config or PhotometryConfig()
    row = _empty_row(Path(frame.source).name)
    row.update(t_start=frame.t_start.utc.isot, t_mid=frame.t_mid.utc.isot, mjd_mid=float(frame.t_mid.utc.mjd),
               exposure_s=frame.exposure_s)
    flags = 0
    notes = []
    data = frame.data
    finite = np.isfinite(data)
    if finite.mean() < 0.5:
        raise InputError(f"{100 * (1 - finite.mean()):.0f} % of the pixels are NaN or infinite", source=frame.source,
                         field="data")
    if not np.any(data[finite] != data[finite][0]):
        raise InputError(f"the frame is constant ({data[finite][0]:g} everywhere)", source=frame.source, field="data")

    bkg = estimate_background(data, box=cfg.mesh_px)
    fwhm_hdr = frame.header.get("FWHM") if frame.header is not None else None     # arcsec, optional
    try:
        fwhm_hdr = float(fwhm_hdr) if fwhm_hdr is not None else None
    except (TypeError, ValueError):
        fwhm_hdr = None
    if fwhm_hdr is not None and not (np.isfinite(fwhm_hdr) and fwhm_hdr > 0):
        fwhm_hdr = None
    if frame.header is not None and "FWHM" in frame.header and fwhm_hdr is None:
        notes.append(f"header FWHM {frame.header['FWHM']!r} ignored (not a positive number of arcsec)")
    if fwhm_hdr is not None and frame.wcs is not None:
        sigma0 = fwhm_hdr / _pixel_scale_arcsec(frame.wcs) / FWHM_PER_SIGMA
    elif station is not None:
        sigma0 = station.telescope.seeing_fwhm_arcsec / station.telescope.pixel_scale_arcsec / FWHM_PER_SIGMA
    else:
        sigma0 = cfg.default_fwhm_px / FWHM_PER_SIGMA
    sigma0 = max(sigma0, 0.6)
    src = detect_sources(data, bkg, sigma0, nsigma=cfg.detect_nsigma, min_area=cfg.min_area,
                         saturation=frame.saturation_adu, gain=frame.gain_e_per_adu)
    sigma_eff = float(np.sqrt(src.sigma_psf ** 2 + 1.0 / 12.0)) if np.isfinite(src.sigma_psf) else sigma0
    fwhm = FWHM_PER_SIGMA * sigma_eff
    row.update(fwhm_px=fwhm)
    r_ap = cfg.aperture_fwhm * fwhm
    r_in, r_out = (k * fwhm for k in cfg.annulus_fwhm)

    tracking = frame.tracking
    if tracking is None:
        bright = src.peak > 20 * np.median(bkg.rms)
        tracking = "rate" if bright.sum() and np.mean(src.is_streak[bright]) > 0.5 else "sidereal"
        notes.append(f"tracking inferred: {tracking}")
    row.update(tracking=tracking)

    pred: Prediction | None = None
    if predict is not None and frame.wcs is not None:
        try:
            pred = predict(frame)
        except InputError as exc:
            notes.append(f"no prediction: {exc}")
    if pred is None:
        flags |= Flags.NO_PREDICTION

    # trail vectors (px over the exposure) of the object and of the stars, relative to the pixel grid
    if pred is not None:
        obj_trail = pred.trail_px if tracking == "sidereal" else (0.0, 0.0)
        star_trail = (0.0, 0.0) if tracking == "sidereal" else (-pred.trail_px[0], -pred.trail_px[1])
    else:
        obj_trail = (0.0, 0.0)
        st = src.is_streak
        star_trail = (0.0, 0.0)
        if tracking == "rate" and st.any():
            ang = 0.5 * np.angle(np.median(np.exp(2j * src.theta[st])))
            ln = float(np.median(src.length[st]))
            star_trail = (ln * np.cos(ang), ln * np.sin(ang))

    stars = None
    if frame.wcs is not None:
        stars = stars_in_frame(frame.wcs, data.shape, frame.t_mid)
    star_xy = np.column_stack([stars["x"], stars["y"]]) if stars is not None else np.zeros((0, 2))

    obj = -1
    if pred is not None:
        scale = _pixel_scale_arcsec(frame.wcs)
        m = identify_object(src, pred.x_mid, pred.y_mid, obj_trail, cfg.sigma_pos_arcsec / scale,
                            cfg.search_radius_arcsec / scale, star_xy=star_xy, star_radius_px=cfg.star_match_px)
        obj = m.index
        row.update(confidence=m.confidence, distance_px=m.distance_px)
        if obj < 0:
            flags |= Flags.NO_MATCH
            row.update(x=pred.x_mid, y=pred.y_mid)
        elif m.confidence < cfg.min_confidence:
            flags |= Flags.LOW_CONFIDENCE

    # a trailed object (sidereal tracking): the trail-matched filter centres it, and finds it when the point
    # filter saw only fragments or nothing
    obj_xy = (float(src.x[obj]), float(src.y[obj])) if obj >= 0 else None
    long_trail = pred is not None and tracking == "sidereal" and np.hypot(*obj_trail) >= 2 * fwhm
    if long_trail:
        near = obj_xy if obj_xy is not None else (pred.x_mid, pred.y_mid)
        radius = 0.5 * np.hypot(*obj_trail) + fwhm if obj_xy is not None else cfg.search_radius_arcsec / scale
        xs, ys, snr = streak_filter_peak(data, bkg.level, bkg.rms, *near, obj_trail, sigma_eff, radius)
        if obj_xy is not None and np.isfinite(xs):
            obj_xy = (xs, ys)
        elif obj_xy is None and np.isfinite(snr) and snr > cfg.detect_nsigma:
            d = float(np.hypot(xs - pred.x_mid, ys - pred.y_mid))
            like = np.exp(-0.5 * (d * scale / cfg.sigma_pos_arcsec) ** 2)
            conf = float(like / (like + np.exp(-4.5)))
            obj_xy = (xs, ys)
            flags &= ~Flags.NO_MATCH
            flags |= Flags.LOW_CONFIDENCE if conf < cfg.min_confidence else 0
            row.update(confidence=conf, distance_px=d)
            notes.append(f"found by the trail filter (SNR {snr:.1f})")

    # catalogue stars: detected ones at their measured centres (never the object), the others forced at the
    # catalogue position moved by the median detection offset (WCS zero-point error)
    si, sj = match_nearest(src.x, src.y, star_xy[:, 0], star_xy[:, 1], cfg.star_match_px + 0.5 * np.hypot(*star_trail))
    keep = si != obj
    si, sj = si[keep], sj[keep]
    shift = (np.median(src.x[si] - star_xy[sj, 0]), np.median(src.y[si] - star_xy[sj, 1])) if si.size >= 3 else (0, 0)
    forced = np.setdiff1d(np.arange(len(star_xy)), sj)
    has_obj = obj_xy is not None
    if has_obj:
        forced = forced[np.hypot(star_xy[forced, 0] - obj_xy[0], star_xy[forced, 1] - obj_xy[1]) > r_out]
    ny, nx = data.shape
    fx, fy = star_xy[forced, 0] + shift[0], star_xy[forced, 1] + shift[1]
    inside = (fx > r_out) & (fx < nx - 1 - r_out) & (fy > r_out) & (fy < ny - 1 - r_out)
    forced, fx, fy = forced[inside], fx[inside], fy[inside]
    flab = src.labels[np.rint(fy).astype(int), np.rint(fx).astype(int)]
    star_x = np.concatenate([src.x[si], fx])
    star_y = np.concatenate([src.y[si], fy])
    star_cat = np.concatenate([sj, forced]).astype(int)
    star_lab = np.concatenate([src.label[si], flab]).astype(int)

    exclude = cv2.dilate((src.labels > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    trails = [obj_trail] * has_obj + [star_trail] * star_cat.size
    cx = np.concatenate([[obj_xy[0]] if has_obj else [], star_x])
    cy = np.concatenate([[obj_xy[1]] if has_obj else [], star_y])
    own = np.concatenate([[src.label[obj] if obj >= 0 else 0] if has_obj else [], star_lab]).astype(int)[:, None]
    if has_obj and long_trail:
        # a faint trail breaks into fragments under the point filter: every fragment on it is the object's own
        on = _seg_dist(src.x, src.y, cx[0] - obj_trail[0] / 2, cy[0] - obj_trail[1] / 2,
                       cx[0] + obj_trail[0] / 2, cy[0] + obj_trail[1] / 2) < r_ap
        on[si] = False                      # catalogue stars on the trail stay blends
        frags = src.label[on]
        own = np.tile(own, (1, max(frags.size, 1)))
        own[0, :frags.size] = frags
    if cx.size:
        tx = np.array([t[0] for t in trails])
        ty = np.array([t[1] for t in trails])
        is_pill = np.hypot(tx, ty) >= 1.0
        x1 = np.where(is_pill, cx - tx / 2, np.nan)
        y1 = np.where(is_pill, cy - ty / 2, np.nan)
        x2 = np.where(is_pill, cx + tx / 2, np.nan)
        y2 = np.where(is_pill, cy + ty / 2, np.nan)
        ph = aperture_photometry(data, cx, cy, r_ap, r_in, r_out, frame.gain_e_per_adu, x1=x1, y1=y1, x2=x2, y2=y2,
                                 saturation=frame.saturation_adu,
                                 sigma_pix=bkg.rms[np.clip(np.rint(cy).astype(int), 0, data.shape[0] - 1),
                                         np.clip(np.rint(cx).astype(int), 0, data.shape[1] - 1)],
                                 exclude=exclude, sigma_psf=sigma_eff, labels=src.labels, own_label=own)
        frac = np.array([enclosed_fraction_pill(r_ap, float(np.hypot(a, b)), sigma_eff) if p
                         else float(enclosed_fraction_circle(r_ap, sigma_eff)) for a, b, p in zip(tx, ty, is_pill)])
        total = ph.flux / frac
        total_err = ph.flux_err / frac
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
        if obj >= 0 and _merged_star(src, obj, f, float(np.hypot(*obj_trail)), sigma_eff, float(ph.sigma_pix[0])):
            of |= Flags.BLEND
        flags |= of
        row.update(x=float(cx[0]), y=float(cy[0]), flux_adu=f, flux_err_adu=fe,
                   background_adu=float(ph.background[0]))
        if zp is not None and zp.ok and zp.n >= cfg.min_zp_stars:
            mag, mag_err = magnitude_from_flux(f, fe, frame.exposure_s, zp.zp, zp.err)
            irr, irr_err = irradiance_from_flux(f, fe, frame.exposure_s, zp.zp, zp.err)
            row.update(mag=float(mag), mag_err=float(mag_err), irradiance_w_m2=float(irr),
                       irradiance_err_w_m2=float(irr_err), calibration="gaia")
        else:
            sint = _sint_for(cfg, station, pred.el_rad if pred is not None else np.nan)
            if sint is not None:
                irr, irr_err = irradiance_from_sint(f, fe, frame.exposure_s, frame.gain_e_per_adu, sint)
                irr, irr_err = float(irr), float(irr_err)
                mag = -2.5 * np.log10(irr / I0_VEGA_W_M2) if irr > 0 else np.nan
                mag_err = 2.5 / np.log(10) * irr_err / irr if irr > 0 else np.nan
                row.update(mag=mag, mag_err=mag_err, irradiance_w_m2=irr, irradiance_err_w_m2=irr_err,
                           calibration="sint")
                flags |= Flags.SINT_FALLBACK
            else:
                flags |= Flags.NO_CALIBRATION
    row.update(flags=int(flags), flag_names=Flags.describe(flags), note="; ".join(notes))
    return row


class LightCurveWriter:
    """Accumulates rows and rewrites the light-curve file atomically after each one (ECSV, or by extension)."""

    def __init__(self, path):
        self.path = Path(path)
        self.rows: list[dict] = []

    def append(self, row: dict) -> None:
        self.rows.append(row)
        write_table(self.table(), self.path)

    def table(self) -> Table:
        t = Table(rows=[[r[c] for c in COLUMNS] for r in self.rows], names=COLUMNS) if self.rows else \
            Table(names=COLUMNS)
        t.meta["comments"] = ["lcsim photometry light curve: flux in ADU (aperture-corrected, total), "
                              "irradiance in W/m^2 (Vega I0 = 2.518021002e-8 W/m^2 for magnitude 0), "
                              "times UTC (mid-exposure in t_mid/mjd_mid); flags: " +
                              ", ".join(f"{b}={n}" for b, n in Flags.NAMES.items())]
        return t


def process_night(frame_paths, out_path, tle=None, satnum=None, station=None, allow_station_defaults: bool = False,
                  config: PhotometryConfig | None = None, progress: bool = False) -> Table:
    """Measure every frame and keep ``out_path`` up to date after each (a crash keeps what is done).

    ``tle``: an ``orbit.Catalog``, a list of TLEs or a TLE file path. A frame that cannot be read or measured
    gives a BAD_FRAME row with the reason in ``note``.
    """
    from .. import orbit
    catalog = None
    if tle is not None:
        catalog = tle if isinstance(tle, orbit.Catalog) else (
            orbit.Catalog(tle) if isinstance(tle, (list, tuple)) else orbit.Catalog.from_file(tle))

    def predict(fr: Frame) -> Prediction:
        loc = fr.location if fr.location is not None else getattr(station, "location", None)
        if loc is None:
            raise InputError("no site position: SITELAT/SITELONG in the header or a station", source=fr.source)
        return predict_track(catalog, fr.t_start, fr.exposure_s, loc, fr.wcs, satnum=satnum)

    writer = LightCurveWriter(out_path)
    paths = list(frame_paths)
    it = paths
    if progress:
        from tqdm import tqdm
        it = tqdm(paths, unit="frame", desc="photometry")
    for p in it:
        try:
            fr = read_frame(p, station=station, allow_station_defaults=allow_station_defaults)
            row = process_frame(fr, predict if catalog is not None else None, config, station)
        except Exception as exc:  # one bad frame must not stop the night; its row says why
            row = _empty_row(Path(p).name)
            row.update(flags=Flags.BAD_FRAME, flag_names=Flags.describe(Flags.BAD_FRAME),
                       note=f"{type(exc).__name__}: {exc}")
        writer.append(row)
    return writer.table()
