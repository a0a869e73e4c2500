"""The exposure chain of a simulation: one object at a chunk of mid-exposure times -> a light-curve table.

:func:`simulate_exposures` runs steps 2-7 of :mod:`lcsim_core.night` on one
:class:`~lcsim_core.geometry.SceneGeometry` (computed once per chunk and handed to each step):

2. geometry: SGP4 -> GCRS, the station frame (Sun and Moon once), the constraints, the unit vectors,
   the sky's line of sight and its airmass (:func:`lcsim_core.geometry.scene_geometry`);
3. attitude quaternions at the times where Î is wanted (:func:`lcsim_core.scene.attitude_quaternions`)
   and the body-frame unit vectors (:meth:`SceneGeometry.with_attitude`);
4. Î from the body-frame vectors (:func:`lcsim_core.render.normalized_irradiance`, engine "auto");
5. irradiance at the aperture ``I = f_Sun I_s Î / r^2`` (thesis 2.102 with 2.36, the solar constant
   scaled to the object's distance from the Sun);
6. sky background along the line of sight and the stamp-mode noisy measurement with SINT at the
   airmass (:func:`lcsim_core.observe.station_light_curve`, on the same geometry);
7. flags (:class:`lcsim_core.lightcurve.Flag`): the measurement bits plus, where nothing was measured,
   one bit per failed constraint.

:func:`write_frames` renders FITS frames of chosen exposures (:mod:`lcsim_core.synth`).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import astropy.units as u
from astropy.table import Table
from astropy.time import Time

from . import observe, orbit, render, units
from .constants import AU_M
from .geometry import SceneGeometry, scene_geometry
from .lightcurve import Flag
from .scene import Scene, attitude_quaternions
from .station import Telescope

__all__ = ["simulate_exposures", "write_frames"]


#: Fidelity from the noise (lcsim_core.render.fidelity_irradiance), opt-in (``simulate_night(fidelity=)``,
#: ``lcsim night --fidelity``): a concave model's Î is rendered only as finely, and as often, as keeps its
#: error under this fraction of each exposure's photometric sigma. Off (0) by default: on the default
#: night it is closer to a full-fidelity render than the default engine (median 0.19 sigma vs 0.58 sigma)
#: but its many small render calls made the night 1.26x SLOWER in wall time on this 2-core llvmpipe
#: machine (tests/bench/RESULTS.md), so the default renders every exposure at the engine's default.
FIDELITY_FRACTION = 0.0
#: the budget ``--fidelity`` uses when given without a value
FIDELITY_DEFAULT_ON = 0.1
#: tile resolutions the night may use, cheapest first (an exposure whose budget 256 px cannot meet is
#: rendered there and flagged over budget in the decisions)
FIDELITY_RESOLUTIONS = (64, 128, 256)


def _fidelity_render(model, sun_b, obs_b, geom, ix, station, t_mid, telescope, fraction):
    """Î by :func:`lcsim_core.render.fidelity_irradiance` with each exposure's sigma in Î units: from
    the formula SNR (:func:`lcsim_core.observe.expected_snr`, no random draws) of the sky background
    along the line of sight and the brightness, first of the unshadowed facet sum (an upper bound of
    Î), then, where the rendered Î asks for more, of the rendered Î."""
    x = geom.airmass
    bg = _background(station, t_mid, geom, telescope)[ix]
    scale = units.irradiance_from_normalized(geom.f_sun[ix], geom.obs_dist_m[ix], sun_distance_au=geom.sun_dist_m[ix] / AU_M)

    def sigma_of(ihat):
        irr = np.maximum(ihat, 0.0) * scale
        snr = observe.expected_snr(irr, telescope, bg, airmass=x[ix])
        with np.errstate(divide="ignore", invalid="ignore"):
            sig = np.where((snr > 0) & np.isfinite(snr), np.maximum(ihat, 0.0) / snr, np.inf)
        floor = 1e-9 * max(float(np.max(ihat)), 1e-30)     # dark steps: a tiny absolute budget
        return np.where(np.isfinite(sig), np.maximum(sig, floor), floor)

    upper = render.convex_irradiance(model, sun_b, obs_b)
    lc = render.fidelity_irradiance(model, sun_b, obs_b, sigma_of(upper), fraction=fraction,
                                    resolutions=FIDELITY_RESOLUTIONS)
    sig = sigma_of(lc.Ihat)
    if np.any((lc.decisions["estimate"] > fraction * sig) & ~lc.decisions["over_budget"]):
        lc = render.fidelity_irradiance(model, sun_b, obs_b, sig, fraction=fraction,
                                        resolutions=FIDELITY_RESOLUTIONS)
    return lc


def _background(station, t_mid, geom, telescope):
    """Sky rate per pixel (n,) e-/s along the line of sight, as station_light_curve computes it."""
    from . import sky
    x = geom.airmass
    return sky.background_counts(station, t_mid, geom.pointing_az_rad[None, :], geom.pointing_el_rad[None, :],
                                 telescope=telescope, frame=geom.frame, airmass=x[None, :],
                                 los_enu=geom.los_enu[None], los_gcrs=geom.los_gcrs[None]).total[0]


def simulate_exposures(obj: orbit.CatalogObject, scene: Scene, t_mid: Time, station, telescope: Telescope,
                       rng: np.random.Generator, *, t_ref: Time, fidelity: float | None = None
                       ) -> tuple[Table, render.LightCurveResult | None, SceneGeometry]:
    """The light curve of one object at mid-exposure times ``t_mid`` (module docstring); ``t_ref`` is the
    attitude epoch. Returns (table in the light-curve schema's columns, the engine's result or None when
    nothing needed rendering, the chunk's geometry)."""
    n = len(t_mid)
    states = orbit.propagate(orbit.Catalog(list(obj.tles)), t_mid, with_velocity=True)
    geom = scene_geometry(states, t_mid, station)
    res = geom.result
    need, ix = geom.need, geom.ix
    ihat = np.full(n, np.nan)
    irr_true = np.full(n, np.nan)
    lc = None
    notes = {}
    v = None if geom.v_obj_mps is None else geom.v_obj_mps[ix]
    q = attitude_quaternions(scene.attitude, (t_mid[ix] - t_ref).to_value(u.s), geom.r_obj_m[ix], v, scene.model) \
        if ix.size else np.zeros((0, 4))
    geom = geom.with_attitude(q)
    if ix.size:
        sun_b, obs_b = geom.sun_body[ix], geom.obs_body[ix]
        try:
            frac = FIDELITY_FRACTION if fidelity is None else float(fidelity)
            if frac and not scene.model.is_convex:
                lc = _fidelity_render(scene.model, sun_b, obs_b, geom, ix, station, t_mid, telescope, frac)
                notes["engine_decisions"] = lc.decisions["reason"]
            else:
                lc = render.normalized_irradiance(scene.model, sun_b, obs_b, engine="auto")
        except render.GLUnavailableError as exc:       # no GL: facet sum without shadows, said so
            lc = render.normalized_irradiance(scene.model, sun_b, obs_b, engine="convex")
            notes["engine_note"] = f"shadowed engine unavailable ({exc}); convex facet sum WITHOUT shadows"
        ihat[ix] = lc.Ihat
        irr_true[ix] = units.irradiance_from_normalized(lc.Ihat * geom.f_sun[ix], geom.obs_dist_m[ix],
                                                        sun_distance_au=geom.sun_dist_m[ix] / AU_M)
    ok = geom.observable
    meas, bg = observe.station_light_curve(station, t_mid, geom.pointing_az_rad, geom.pointing_el_rad,
                                           np.where(need, irr_true, 0.0), rng, valid=ok, telescope=telescope,
                                           geometry=geom)
    notes["background_terms"] = ", ".join(bg.terms)
    notes["background_skipped"] = "; ".join(f"{k}: {v}" for k, v in bg.skipped.items())
    dt = telescope.integration_time_s
    flags = meas.flags.copy()
    nob = ~ok
    flags[nob & ~res.valid[0]] |= Flag.NO_ORBIT
    flags[nob & ~res.dark] |= Flag.NOT_DARK
    flags[nob & res.valid[0] & ~res.above[0]] |= Flag.BELOW_LIMIT
    flags[nob & need & ~res.sunlit[0]] |= Flag.ECLIPSED
    flags[nob & need & ~res.moon_ok[0]] |= Flag.MOON
    with np.errstate(invalid="ignore", divide="ignore"):
        mag_err = 2.5 / math.log(10.0) * meas.sigma_e / meas.counts_e
        irr_err = meas.sigma_e / (telescope.sint_fast(geom.airmass) * dt)
    mag_err = np.where(meas.counts_e > 0, mag_err, np.nan)
    e = u.electron
    w_m2 = u.W / u.m ** 2
    tab = Table({
        "time": t_mid,
        "counts": meas.counts_e * e, "counts_err": meas.sigma_e * e, "mean_counts": meas.mean_counts_e * e,
        "irradiance": meas.irradiance_W_m2 * w_m2, "irradiance_true": irr_true * w_m2,
        "magnitude": meas.magnitude * u.mag, "magnitude_err": mag_err * u.mag,
        "magnitude_true": observe.magnitude_from_irradiance(irr_true) * u.mag,
        "snr": meas.snr, "flags": flags,
        "Ihat": ihat * u.m ** 2, "f_sun": geom.f_sun,
        "phase_angle": np.degrees(np.where(need, geom.phase_rad, np.nan)) * u.deg, "range": geom.range_m * u.m,
        "elevation": np.degrees(geom.el_rad) * u.deg, "azimuth": np.degrees(geom.az_rad) * u.deg,
        "moon_sep": np.degrees(geom.moon_sep_rad) * u.deg, "airmass": np.where(need, geom.airmass, np.nan),
        "background": np.where(need, meas.background_e_per_pix, np.nan) * e,
        # the schema's added columns: geometry for later analysis, no second propagation needed
        "exposure_s": np.full(n, dt) * u.s, "irradiance_err": irr_err * w_m2,
        "sun_gcrs": geom.sun_gcrs, "obs_gcrs": geom.obs_gcrs, "vel_gcrs": geom.vel_gcrs,
        "sun_body": geom.sun_body, "obs_body": geom.obs_body, "quaternion": geom.quaternion,
    })
    tab.meta.update(notes)
    return tab, lc, geom


def write_frames(tab: Table, idx: np.ndarray, az_rad: np.ndarray, el_rad: np.ndarray, obj, station,
                 telescope: Telescope, rng, out: Path, stem: str, task=None) -> list[Path]:
    """FITS frames of the exposures ``idx`` of ``tab`` (:func:`lcsim_core.synth.object_frame`, rate
    tracking: the object a point at the centre, the stars streaking), each written atomically.
    ``az_rad``/``el_rad``: the object's pointing per row of ``tab`` (the geometry's, not read back from
    the table's degrees). ``task``: a :class:`~lcsim_core.progress.Task` polled before each frame."""
    from . import frames, synth

    dt = telescope.integration_time_s
    cat = orbit.Catalog(list(obj.tles))
    paths = []
    for k in idx:
        if task is not None:
            task.check()
        t_start = tab["time"][k] - 0.5 * dt * u.s
        ends = t_start + np.array([0.0, 0.5 * dt, dt]) * u.s           # start, mid-exposure (frame centre), end
        r = orbit.propagate(cat, ends, with_velocity=False, interp_tol_m=None).r_gcrs_m[0]
        top = frames.topocentric(r, ends, station.location)
        fr = synth.object_frame(station, rng, t_start=t_start, ra_rad=top.ra_rad, dec_rad=top.dec_rad,
                                az_rad=float(az_rad[k]), el_rad=float(el_rad[k]),
                                irradiance_w_m2=float(tab["irradiance_true"][k]), tracking="rate",
                                telescope=telescope, object_name=str(obj.name), norad_id=int(obj.satnum))
        p = out / "frames" / f"{stem}_{k:05d}.fits"
        synth.write_fits(fr, p)
        paths.append(p)
    return paths
