"""The window's model, usable without a window: station, targets, plan, schedule.

Each method is a call into ``lcsim_core`` / ``station_config``; the views show what comes back.
"""
from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

DEFAULT_STEP_S = 60.0
#: Default Lambertian-sphere albedo-area of the planning SNR proxy, m^2 (``make_snr_fn``'s default).
DEFAULT_ALBEDO_AREA_M2 = 1.0
DEFAULT_PRIORITY = 1.0


def bundled_tle_files() -> list[Path]:
    from lcsim_core.paths import TLE_DIR
    return sorted(Path(TLE_DIR).glob("*.tle"))


def module_available(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


@dataclass
class Tracks:
    """Per target and time of the plan grid: az, el (deg), f_Sun, Moon separation (deg); Moon az/el."""

    az_deg: np.ndarray
    el_deg: np.ndarray
    f_sun: np.ndarray
    moon_sep_deg: np.ndarray
    moon_az_deg: np.ndarray
    moon_el_deg: np.ndarray
    sun_el_deg: np.ndarray
    limit_deg: np.ndarray


@dataclass
class PlanResult:
    plan: object
    tracks: Tracks
    snr_fn: object
    catalog: object
    albedo: dict
    timings: dict = field(default_factory=dict)


def target_rows(catalog, when) -> list[dict]:
    """One dict per catalogue object: satnum, name, n_tle, epoch, element age at ``when`` (days), stale."""
    from lcsim_core.plan import STALE_WARN_DAYS
    from lcsim_core.time import as_time
    t = as_time(when)
    rows = []
    for o in catalog.objects:
        last = o.tles[-1]
        age = float((t - last.epoch).to_value("day"))
        rows.append(dict(satnum=o.satnum, name=o.name, n_tle=len(o.tles), epoch=last.epoch.utc.iso[:19],
                         age_days=age, stale=abs(age) > STALE_WARN_DAYS, source=str(last.source)))
    return rows


def plan(catalog, station, date, step_s=DEFAULT_STEP_S, albedo=None, use_snr=True, task=None) -> PlanResult:
    """Plan the coming night from ``date`` (lcsim_core.plan.plan_night) and the tracks for the views."""
    import time

    from lcsim_core.observe import make_snr_fn
    from lcsim_core.plan import plan_night

    t0 = time.perf_counter()
    albedo = dict(albedo or {})
    if task is not None:
        task.report("planning", 0, 3, "plan_night")
    snr_fn = make_snr_fn(station, albedo_area_m2=albedo or DEFAULT_ALBEDO_AREA_M2) if use_snr else None
    p = plan_night(catalog, station, start=date, step_s=step_s, snr_fn=snr_fn)
    t1 = time.perf_counter()
    if task is not None:
        task.report("tracks", 1, 3, "az/el tracks")
    tracks = compute_tracks(catalog, station, p)
    if task is not None:
        task.report("done", 3, 3)
    return PlanResult(p, tracks, snr_fn, catalog, albedo,
                      timings=dict(plan_s=t1 - t0, tracks_s=time.perf_counter() - t1))


def compute_tracks(catalog, station, p) -> Tracks:
    """Every constraint's value over the plan grid (constraints.evaluate(full=True)), for the views."""
    from lcsim_core import constraints as C
    from lcsim_core.orbit import propagate

    frame = C.station_frame(p.times, station)
    states = propagate(catalog, p.times, with_velocity=False)
    res = C.evaluate(states, p.times, station, frame=frame, sun_alt_max_deg=p.sun_alt_max_deg, full=True)
    g = res.geometry
    moon = frame.r_moon_m[None]
    mel, _ = C.elevation_rad(moon, frame)
    maz = C.azimuth_rad(moon, frame)
    az = g.az_rad
    lim = station.constraints.elevation_limit_rad(az)
    valid = res.valid
    return Tracks(az_deg=np.degrees(np.where(valid, az, np.nan)), el_deg=np.degrees(np.where(valid, g.el_rad, np.nan)),
                  f_sun=np.where(valid, g.f_sun, np.nan), moon_sep_deg=np.degrees(g.moon_sep_rad),
                  moon_az_deg=np.degrees(maz[0]), moon_el_deg=np.degrees(mel[0]),
                  sun_el_deg=np.degrees(frame.sun_alt_rad), limit_deg=np.degrees(lim))


def readout(result: PlanResult, index: int) -> list[dict]:
    """Each constraint's value for every target at plan time ``index``: elevation vs limit, f_Sun,
    Moon separation vs exclusion, SNR (the plan's SNR proxy) vs limit, darkness."""
    from lcsim_core import constraints as C
    from lcsim_core.orbit import propagate

    p, tr, st = result.plan, result.tracks, result.plan.station
    cons = st.constraints
    t = p.times[index:index + 1]
    snr = np.full(len(p.names), np.nan)
    cand = np.zeros(len(p.names), bool)
    if result.snr_fn is not None:
        states = propagate(result.catalog, t, with_velocity=False, interp_tol_m=None)
        res = C.evaluate(states, t, st, objects=result.catalog.objects, snr_fn=result.snr_fn,
                         sun_alt_max_deg=p.sun_alt_max_deg)
        cand = np.asarray(res.geometry.candidate[:, 0])
        snr = np.asarray(result.snr_fn(result.catalog.objects, t, res.geometry))[:, 0]
    rows = []
    dark = bool(p.dark[index])
    for j, (sat, name) in enumerate(zip(p.satnums, p.names)):
        rows.append(dict(satnum=sat, name=name, el_deg=float(tr.el_deg[j, index]), el_limit_deg=float(tr.limit_deg[j, index]),
                         above=bool(tr.el_deg[j, index] > tr.limit_deg[j, index]), f_sun=float(tr.f_sun[j, index]),
                         moon_sep_deg=float(tr.moon_sep_deg[j, index]), moon_limit_deg=cons.moon_exclusion_deg,
                         snr=float(snr[j]) if cand[j] else np.nan, snr_limit=cons.snr_limit,
                         dark=dark, observable=bool(p.observable[j, index])))
    return rows

