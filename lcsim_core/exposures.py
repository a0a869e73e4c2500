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

__all__ = ["simulate_exposures", "write_frames", "clip_engine", "describe_budget"]


#: Fidelity from the noise, on by default (``simulate_night(fidelity=)``, ``lcsim night --fidelity F``):
#: the error budget of Î as a fraction of each exposure's photometric sigma. For a model the exact
#: polygon-clipping engine (:mod:`lcsim_core.clip`) covers (every non-convex model: the night's
#: box-wing, concave meshes with the compiled kernel), :func:`lcsim_core.budget.budget_irradiance`
#: runs it only at nodes and where the interpolated shadow deficit would err by more than this (0: the
#: exact engine at every exposure, the full path). Without numba, concave models fall back to the raster
#: engine, and only an explicit ``fidelity`` switches them to :func:`lcsim_core.render.fidelity_irradiance`.
FIDELITY_FRACTION = 0.1
#: the budget ``--fidelity`` uses when given without a value
FIDELITY_DEFAULT_ON = 0.1
#: tile resolutions the night may use, cheapest first (an exposure whose budget 256 px cannot meet is
#: rendered there and flagged over budget in the decisions)
FIDELITY_RESOLUTIONS = (64, 128, 256)


def _sigma_fn(geom, ix, station, t_mid, telescope):
    """``sigma_of(ihat) -> (len(ix),)``: each exposure's photometric sigma in Î units (m²) for a
    brightness ``ihat``, from the formula SNR (:func:`lcsim_core.observe.expected_snr`, no random
    draws) of that brightness against the sky background along the line of sight at the airmass.
    Dark exposures get a tiny absolute floor (1e-9 of the brightest)."""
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

    return sigma_of


def clip_engine(model):
    """The exact engine for ``model`` as ``fn(sun_b, obs_b) -> LightCurveResult``
    (:func:`lcsim_core.render.normalized_irradiance` with ``engine="clip"``), or None where engine
    "auto" would not take it (assemblies of closed convex parts always; other concave models when
    the compiled kernel is available)."""
    if not render._auto_clip(model):        # the same rule as engine="auto"
        return None

    def run(sun_b, obs_b):
        return render.normalized_irradiance(model, sun_b, obs_b, engine="clip")
    return run


def _budget_render(model, exact, sun_b, obs_b, geom, ix, station, t_mid, telescope, fraction):
    """Î of a model the exact engine covers: every exposure exact (``fraction`` 0, the full path) or
    :func:`lcsim_core.budget.budget_irradiance` with each exposure's sigma. Returns (result, Î error
    estimate per exposure (m²), the decision line for the table's meta)."""
    from . import budget

    n = len(ix)
    if not fraction:
        lc = exact(sun_b, obs_b)
        est = np.zeros(n) if lc.error_estimate is None else np.asarray(lc.error_estimate)
        return lc, est, {"engine": lc.engine, "engine_error": float(lc.expected_rel_error), "fraction": 0.0,
                         "n": n, "exact": n, "nodes": n, "refined": 0, "intervals": 0, "refined_intervals": 0,
                         "stride": 1, "worst_sigma": 0.0}
    res = budget.budget_irradiance(model, sun_b, obs_b, _sigma_fn(geom, ix, station, t_mid, telescope), exact,
                                   fraction=fraction, runs=budget.consecutive_runs(ix))
    lc = render.LightCurveResult(res.Ihat, res.engine, None, res.engine_error, error_estimate=res.estimate,
                                 method="polygon clipping at nodes, shadow deficit interpolated",
                                 decisions={"exact": res.exact, "estimate": res.estimate, "budget": res.budget,
                                            "stats": res.stats})
    with np.errstate(divide="ignore", invalid="ignore"):
        worst = float(np.max(np.where(res.budget > 0, res.estimate / res.budget, 0.0))) * fraction if n else 0.0
    return lc, res.estimate, {"engine": res.engine, "engine_error": res.engine_error, "fraction": float(fraction),
                              "n": n, "exact": int(res.exact.sum()), "worst_sigma": worst, **{
                                  k: res.stats[k] for k in ("nodes", "refined", "intervals", "refined_intervals",
                                                            "stride")}}


def describe_budget(parts: list[dict]) -> str:
    """One line for a light curve's meta from the chunks' :func:`_budget_render` records: the engine,
    where it ran, what was interpolated, the estimated error against the budget."""
    tot = {k: sum(p[k] for p in parts) for k in ("n", "exact", "nodes", "refined", "intervals", "refined_intervals")}
    p0 = parts[0]
    err = max(p["engine_error"] for p in parts)
    if not p0["fraction"]:
        return (f"{p0['engine']} (exact polygon clipping) at every one of {tot['n']} exposures (fidelity 0: "
                f"no skips); the engine's own relative error <= {err:.1e}")
    worst = max(p["worst_sigma"] for p in parts)
    interp = tot["n"] - tot["exact"]
    return (f"{p0['engine']} (exact polygon clipping) at {tot['exact']} of {tot['n']} exposures: nodes every "
            f"{p0['stride']} consecutive exposures and their midpoints ({tot['nodes']}), plus every exposure of "
            f"the {tot['refined_intervals']} of {tot['intervals']} node intervals whose interpolation estimate "
            f"exceeded the budget ({tot['refined']}); {interp} exposures ({interp / max(tot['n'], 1):.0%}) "
            f"interpolated (the shadow deficit under the exact unshadowed facet sum, linear between exact "
            f"exposures): estimated error at most {worst:.3f} sigma, budget {p0['fraction']:g} sigma "
            f"(fidelity); column Ihat_error holds the estimate per exposure; the engine's own relative "
            f"error <= {err:.1e}")


def _fidelity_render(model, sun_b, obs_b, geom, ix, station, t_mid, telescope, fraction):
    """Î by :func:`lcsim_core.render.fidelity_irradiance` with each exposure's sigma in Î units
    (:func:`_sigma_fn`): first of the unshadowed facet sum (an upper bound of Î), then, where the
    rendered Î asks for more, of the rendered Î."""
    sigma_of = _sigma_fn(geom, ix, station, t_mid, telescope)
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
    ihat_err = np.full(n, np.nan)              # the engine's estimated error of Î per exposure, where it has one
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
            exact = None if scene.model.is_convex else clip_engine(scene.model)
            if exact is not None:
                lc, ihat_err[ix], notes["_budget"] = _budget_render(
                    scene.model, exact, sun_b, obs_b, geom, ix, station, t_mid, telescope, frac)
            elif fidelity and not scene.model.is_convex:
                lc = _fidelity_render(scene.model, sun_b, obs_b, geom, ix, station, t_mid, telescope, frac)
                notes["engine_decisions"] = lc.decisions["reason"]
            else:
                lc = render.normalized_irradiance(scene.model, sun_b, obs_b, engine="auto")
                if lc.error_estimate is not None:
                    ihat_err[ix] = lc.error_estimate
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
        "Ihat": ihat * u.m ** 2, "Ihat_error": ihat_err * u.m ** 2, "f_sun": geom.f_sun,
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
