"""Night planning: which catalog objects are observable from a station, when, and why not.

:func:`plan_night` finds the coming night (the next interval with the Sun at or below the
altitude limit at the station), propagates every object, evaluates the observer constraints
(:mod:`lcsim_core.constraints`) on the time grid and returns a :class:`NightPlan` with the
observable windows per object and, for objects never observable, the reason.

Speed: the per-time geometry (station, Sun, Moon, rotation matrices) is computed once for
all objects; objects are propagated and evaluated in batches (``chunk``) to bound memory,
with :func:`lcsim_core.orbit.propagate`'s interpolated fast path on the uniform grid; the
Moon and penumbra geometry is only evaluated where an object is above the limit in darkness
(:func:`lcsim_core.constraints.evaluate`).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import astropy.units as u
from astropy.table import Table
from astropy.time import Time
from sgp4.api import SGP4_ERRORS

from . import constraints as C
from .errors import InputError
from .io import check_memory, save_figure, write_table
from .orbit import TLE, Catalog, propagate
from .progress import Cancelled, CancelSpec, ProgressFn, Task, interrupted
from .time import as_time, quiet_eop, time_grid

#: Element sets older than this (days, |t - epoch|) are flagged in the plan.
STALE_WARN_DAYS = 30.0
#: The ``reason`` of an object that has at least one window.
OBSERVABLE = "observable"
#: How far ahead :func:`coming_night` looks for darkness, hours.
NIGHT_SEARCH_H = 36.0
#: The coarse grid of the darkness search, s (shorter darkness is found at the Sun's altitude minima).
NIGHT_COARSE_S = 300.0
#: The largest planning step, s: a LEO pass lasts minutes, so a coarser grid judges objects on a
#: handful of samples (the step must also be shorter than the planned interval).
MAX_STEP_S = 3600.0
#: Memory of a plan (measured with tracemalloc on the bundled catalog, 2024, numpy 1.26/astropy 6):
#: per time step (station frame, Sun, Moon, grid), per object-step inside a batch of ``chunk``
#: objects (positions, geometry, constraint masks) and per object-step kept for the whole plan
#: (elevation float64 + observable bool).
PLAN_BYTES_PER_STEP = 400.0
PLAN_BYTES_PER_BATCH_OBJECT_STEP = 160.0
PLAN_BYTES_PER_OBJECT_STEP = 9.0


def plan_memory_bytes(n_objects: int, n_steps: int, chunk: int = 128) -> float:
    """Estimated peak memory (bytes) of :func:`plan_night` for ``n_objects`` on ``n_steps`` times,
    with a 25 % margin over the measured coefficients (see :data:`PLAN_BYTES_PER_STEP`)."""
    k, n = float(n_objects), float(n_steps)
    return 1.25 * n * (PLAN_BYTES_PER_STEP + PLAN_BYTES_PER_BATCH_OBJECT_STEP * min(k, chunk)
                       + PLAN_BYTES_PER_OBJECT_STEP * k)


@dataclass(frozen=True)
class Night:
    """The darkness :func:`find_night` found: ``start``, ``stop`` (1-s edges) and whether it was cut:
    ``cut_start`` (it was already dark at the search start) and ``cut_stop`` (still dark at the
    search limit, e.g. polar night)."""

    start: Time
    stop: Time
    cut_start: bool
    cut_stop: bool
    search_h: float


# --------------------------------------------------------------------------- night interval
def coming_night(station, date=None, sun_alt_max_deg: float | None = None,
                 search_h: float = NIGHT_SEARCH_H) -> tuple[Time, Time]:
    """(start, end) of the next interval, from ``date`` (default now, UTC), with the Sun's
    geometric altitude at or below ``sun_alt_max_deg`` (default: the station's limit) at the station.

    If it is already dark at ``date`` the night starts at ``date``. Edges are found to 1 s,
    also for darkness shorter than the search grid (see :func:`find_night`). A night still
    running ``search_h`` hours later ends there (polar night; :func:`find_night` says so).
    Raises :class:`InputError` when there is no darkness in that span.
    """
    night = find_night(station, date, sun_alt_max_deg, search_h)
    return night.start, night.stop


def find_night(station, date=None, sun_alt_max_deg: float | None = None,
               search_h: float = NIGHT_SEARCH_H) -> Night:
    """The coming darkness as a :class:`Night` (see :func:`coming_night`).

    The Sun's altitude is sampled every :data:`NIGHT_COARSE_S`. Around every local minimum of
    those samples that is not dark, the 1-s samples between its neighbours are checked too, so a
    darkness shorter than the grid (a few minutes near the summer solstice at 54-55 deg N) is found,
    with its edges to the second. The edges of a longer darkness are refined on 1-s grids. At most
    three Sun evaluations (the grid, the minima, both edges together), two for an ordinary night.
    """
    t0 = Time.now() if date is None else as_time(date, field="date")
    lim = station.constraints.sun_altitude_max_deg if sun_alt_max_deg is None else sun_alt_max_deg
    lim_rad = math.radians(lim)
    span = float(search_h) * 3600.0
    step = int(NIGHT_COARSE_S)

    with quiet_eop():
        def dark_at(sec):                # dark (Sun at or below the limit) at these offsets, s
            sec = np.asarray(sec, dtype=float)
            return C.sun_altitude_rad(t0 + sec * u.s, station) <= lim_rad, sec

        s = np.arange(0.0, span + 0.5, NIGHT_COARSE_S)
        alt = C.sun_altitude_rad(t0 + s * u.s, station)
        dark = alt <= lim_rad
        # darkness between coarse samples: only near a local minimum of the altitude that is not dark
        mins = [i for i in range(1, s.size - 1)
                if not dark[i] and alt[i] <= alt[i - 1] and alt[i] <= alt[i + 1]]
        short = []                       # (first dark s, last dark s) found between coarse samples
        if mins:
            grids = [np.arange(s[i - 1] + 1, s[i + 1]) for i in mins]
            d, sec = dark_at(np.concatenate(grids))
            for part_d, part_s in zip(np.split(d, np.cumsum([g.size for g in grids])[:-1]),
                                      np.split(sec, np.cumsum([g.size for g in grids])[:-1])):
                if part_d.any():
                    idx = np.flatnonzero(part_d)
                    short.append((float(part_s[idx[0]]), float(part_s[idx[-1]])))
        if not dark.any() and not short:
            raise InputError(f"no darkness (Sun at or below {lim:g} deg) at {station.name} within "
                             f"{search_h:g} h after {t0.utc.isot[:19]} UTC", field="date")
        i = int(np.argmax(dark)) if dark.any() else None
        if short and (i is None or short[0][0] < s[i]):          # a short darkness comes first
            a0, a1 = short[0]
            return Night(t0 + a0 * u.s, t0 + a1 * u.s, cut_start=False, cut_stop=False, search_h=float(search_h))
        after = np.nonzero(~dark[i:])[0]
        j = None if after.size == 0 else i + int(after[0])
        grids = ([np.arange(s[i - 1] + 1, s[i] + 1)] if i > 0 else []) + \
                ([np.arange(s[j - 1], s[j])] if j is not None else [])
        if grids:                        # both edges on 1-s grids in one evaluation
            d, sec = dark_at(np.concatenate(grids))
            parts = list(zip(np.split(d, [grids[0].size]), np.split(sec, [grids[0].size])))[:len(grids)]
        start_s = 0.0
        if i > 0:
            pd, ps = parts[0]
            start_s = float(ps[int(np.argmax(pd))])                # first dark second
        if j is None:
            stop_s, cut_stop = float(s[-1]), True
        else:
            pd, ps = parts[-1]
            stop_s, cut_stop = float(ps[np.flatnonzero(pd)[-1]]), False   # last dark second
        return Night(t0 + start_s * u.s, t0 + stop_s * u.s, cut_start=i == 0, cut_stop=cut_stop,
                     search_h=float(search_h))


# --------------------------------------------------------------------------- the plan
@dataclass
class NightPlan:
    """A planned night.

    start/stop: the planned interval (UTC); dark_start/dark_stop: the darkness inside it (None
    if none); times (n); step_s; satnums, names (k); elevation_deg (k, n) (NaN where SGP4
    failed); observable (k, n); dark (n,); windows: one row per observable window (start, end:
    first and last observable sample; duration_s = end - start, so a one-sample window has 0 s
    while the object's observable_s counts samples x step), peak_elevation_deg, min_moon_sep_deg, sunlit_fraction = mean f_Sun in the
    window, element_age_days at the window start, snr = 'not evaluated' or 'passed');
    objects: one row per object with its window count, total observable time, element age at
    mid-night, stale flag and ``reason`` (:data:`OBSERVABLE` when it has a window); warnings: lines to show.
    """

    station: Any
    start: Time
    stop: Time
    dark_start: Time | None
    dark_stop: Time | None
    times: Time
    step_s: float
    satnums: list[int]
    names: list[str]
    elevation_deg: np.ndarray
    observable: np.ndarray
    dark: np.ndarray
    windows: Table
    objects: Table
    snr_evaluated: bool
    sun_alt_max_deg: float
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """A human-readable summary table (one line per object)."""
        st = self.station
        lines = [f"Night plan for {st.name} ({st.lat_deg:.3f} N, {st.lon_deg:.3f} E), Sun <= {self.sun_alt_max_deg:g} deg",
                 f"  interval {self.start.utc.iso[:19]} .. {self.stop.utc.iso[:19]} UTC, step {self.step_s:g} s, "
                 f"{len(self.names)} objects",
                 ("  darkness " + self.dark_start.utc.iso[:19] + " .. " + self.dark_stop.utc.iso[:19] + " UTC")
                 if self.dark_start is not None else "  no darkness in the interval",
                 "  constraints: elevation > {:g} deg{}, Moon > {:g} deg, sunlit (f_Sun > 0); SNR: {}".format(
                     st.constraints.min_elevation_deg, " + horizon mask" if st.constraints.horizon_mask else "",
                     st.constraints.moon_exclusion_deg,
                     "evaluated" if self.snr_evaluated else "NOT EVALUATED (no SNR model supplied)")]
        lines += [f"  WARNING: {w}" for w in self.warnings]
        lines.append(f"  age d: element age at mid-interval (negative: epoch after it); '!' older than {STALE_WARN_DAYS:g} d")
        hdr = f"{'object':<26}{'satnum':>7}{'win':>5}{'first start':>21}{'total min':>10}{'peak el':>8}{'age d':>8}  reason"
        lines += ["", hdr, "-" * len(hdr)]
        w = self.windows
        for row in self.objects:
            sel = w[w["satnum"] == row["satnum"]] if len(w) else w
            first = sel["start"][0].utc.iso[:19] if len(sel) else "-"
            peak = f"{np.max(sel['peak_elevation_deg']):.1f}" if len(sel) else "-"
            stale = "!" if row["stale"] else ""
            lines.append(f"{str(row['name'])[:25]:<26}{row['satnum']:>7}{row['n_windows']:>5}{first:>21}"
                         f"{row['observable_s'] / 60:>10.1f}{peak:>8}{row['element_age_days']:>7.1f}{stale:1}"
                         f"  {'' if row['reason'] == OBSERVABLE else row['reason']}")
        return "\n".join(lines)

    def write(self, out_dir: str | os.PathLike, *, plot: bool = True, plots=None) -> dict[str, Path]:
        """Write ``windows.ecsv``, ``objects.ecsv`` and (``plot``) ``elevation.png`` into ``out_dir``
        atomically. Returns the paths by kind. ``plots``: a :class:`~lcsim_core.plotworker.PlotWorker`
        that draws the figure (in a second process; on disk after its ``wait()``); None: drawn here."""
        out = Path(out_dir)
        meta = {"station": self.station.name, "start": self.start.utc.isot, "stop": self.stop.utc.isot,
                "step_s": self.step_s, "sun_alt_max_deg": self.sun_alt_max_deg,
                "snr": "evaluated" if self.snr_evaluated else "not evaluated",
                "warnings": list(self.warnings)}
        self.windows.meta.update(meta)
        self.objects.meta.update(meta)
        paths = {"windows": write_table(self.windows, out / "windows.ecsv"),
                 "objects": write_table(self.objects, out / "objects.ecsv")}
        if plot and plots is not None:
            from .plotworker import plan_png
            plots.submit(plan_png, self, out / "elevation.png")
            paths["plot"] = out / "elevation.png"
        elif plot:
            paths["plot"] = save_figure(plot_plan(self), out / "elevation.png", dpi=110)
        return paths


def as_catalog(catalog) -> Catalog:
    """A Catalog from a Catalog, a TLE file path or a list of TLE; InputError otherwise."""
    if isinstance(catalog, Catalog):
        return catalog
    if isinstance(catalog, (str, os.PathLike)):
        return Catalog.from_file(catalog)
    if isinstance(catalog, Sequence) and all(isinstance(x, TLE) for x in catalog):
        return Catalog(list(catalog))
    raise InputError(f"catalog must be a Catalog, a list of TLE or a TLE file path, got {type(catalog).__name__}")


def plan_night(catalog, station, start=None, stop=None, step_s: float = 10.0,
               sun_alt_max_deg: float | None = None, *, snr_fn: C.SnrFn | None = None,
               max_element_age_days: float | None = None, interp_tol_m: float | None = 0.01,
               chunk: int = 128, progress: ProgressFn | None = None, cancel: CancelSpec = None) -> NightPlan:
    """Plan the observations of ``catalog`` (Catalog, list of TLE or TLE file path) from ``station``.

    Interval: ``start`` and ``stop`` (anything :func:`~lcsim_core.time.as_time` reads) if both
    are given; otherwise the coming night from ``start`` (default now), see :func:`coming_night`.
    ``step_s``: grid step, s. ``sun_alt_max_deg``: darkness limit, deg (default: the station's
    ``constraints.sun_altitude_max_deg``, -12 at POGS). ``snr_fn``: optional SNR
    model ``snr_fn(objects, times, geometry) -> (k, n)`` (see :func:`constraints.evaluate`);
    without it the SNR is reported as not evaluated. ``max_element_age_days``: objects whose
    elements are older are excluded with the reason 'stale elements' (default: only flagged
    when older than :data:`STALE_WARN_DAYS`). ``interp_tol_m``: position tolerance of the
    interpolated SGP4 fast path (None: SGP4 at every step), see :func:`~lcsim_core.orbit.propagate`.
    ``chunk``: objects per batch (bounds memory: about 0.16 kB per object and time step in a
    batch, plus 0.4 kB per time step and 9 B per object-step for the whole plan, measured; see
    :func:`plan_memory_bytes`). A request whose estimate exceeds the memory budget
    (:func:`lcsim_core.io.check_memory`) is refused with the figure before anything is allocated.
    ``step_s`` must be at most :data:`MAX_STEP_S` and shorter than the interval.
    ``progress``/``cancel``: the long-work protocol (:mod:`lcsim_core.progress`; stage "plan", one event
    per chunk of objects, cancellation polled between chunks). Planning writes nothing, so an
    interruption raises :class:`~lcsim_core.progress.Interrupted` with ``result`` None.
    """
    cat = as_catalog(catalog)
    if len(cat) == 0:
        raise InputError("the catalog has no objects")
    if not (np.isfinite(step_s) and 0 < step_s <= MAX_STEP_S):
        raise InputError(f"step must be a number of seconds in (0, {MAX_STEP_S:g}], got {step_s}", field="step")
    if sun_alt_max_deg is None:
        sun_alt_max_deg = station.constraints.sun_altitude_max_deg
    if not (np.isfinite(sun_alt_max_deg) and -90.0 <= sun_alt_max_deg <= 0.0):
        raise InputError(f"the darkness limit must be a Sun altitude in [-90, 0] deg, got {sun_alt_max_deg}",
                         field="sun_alt")
    if max_element_age_days is not None and not (np.isfinite(max_element_age_days) and max_element_age_days >= 0):
        raise InputError(f"must be a number of days >= 0, got {max_element_age_days}", field="max_age")
    night = None
    if start is not None and stop is not None:
        t_start, t_stop = as_time(start, field="start"), as_time(stop, field="stop")
    else:
        if stop is not None:
            raise InputError("give stop together with start (or neither, for the coming night)", field="stop")
        night = find_night(station, start, sun_alt_max_deg)
        t_start, t_stop = night.start, night.stop
    with quiet_eop():
        span_s = float((t_stop - t_start).to_value(u.s))
    if not span_s >= 0:
        raise InputError(f"stop {t_stop.utc.isot} is before start {t_start.utc.isot}", field="stop")
    if step_s > span_s:
        raise InputError(f"step {step_s:g} s is longer than the planned interval ({span_s:.4g} s, "
                         f"{t_start.utc.isot[:19]} .. {t_stop.utc.isot[:19]} UTC): every object would be "
                         "judged on one sample", field="step")
    n_est, k = int(math.floor(span_s / step_s + 1e-9)) + 1, len(cat)      # as time_grid counts
    n_txt = f"{n_est}" if n_est < 10 ** 12 else f"{float(n_est):.3g}"
    check_memory(plan_memory_bytes(k, n_est, chunk), f"a plan of {k} objects x {n_txt} time steps "
                 f"({span_s / 3600:.3g} h at {step_s:g} s)", field="step",
                 hint="use a larger step or a shorter interval")
    times = time_grid(t_start, t_stop, step_s)
    n = len(times)
    frame = C.station_frame(times, station)

    elevation = np.full((k, n), np.nan)
    observable = np.zeros((k, n), dtype=bool)
    rows: list[dict] = []
    objects: list[dict] = []
    snr_evaluated = snr_fn is not None
    stale_lim = max_element_age_days
    dark = frame.sun_alt_rad <= math.radians(sun_alt_max_deg)
    starts = range(0, k, chunk)
    task = Task(progress, cancel)
    for i_chunk, c0 in enumerate(starts):
        try:
            task.step("plan", i_chunk, len(starts), f"planning {len(cat)} objects")
        except Cancelled as exc:
            raise interrupted(None, exc) from None
        sl = slice(c0, min(c0 + chunk, k))
        fine = propagate(Catalog([x for o in cat.objects[sl] for x in o.tles]), times, interp_tol_m=interp_tol_m)
        res = C.evaluate(fine, times, station, frame=frame, objects=cat.objects[sl], snr_fn=snr_fn,
                         sun_alt_max_deg=sun_alt_max_deg)
        g = res.geometry
        obs = res.observable.copy()
        age_mid = fine.element_age_days[:, n // 2]
        excluded = np.zeros(obs.shape[0], dtype=bool)
        if stale_lim is not None:      # elements too far from the night, before (old) or after it (future epoch)
            excluded = np.abs(age_mid) > stale_lim
            obs[excluded] = False
        elevation[sl] = np.degrees(np.where(res.valid, g.el_rad, np.nan))
        observable[sl] = obs
        rows += _windows(obs, g, fine.element_age_days, step_s, c0, cat, snr_evaluated)
        for j in range(obs.shape[0]):
            obj = cat.objects[c0 + j]
            reason = (_stale_reason(age_mid[j], stale_lim) if excluded[j]
                      else _reason(j, res, fine.error[j], station, sun_alt_max_deg))
            objects.append({"satnum": obj.satnum, "name": obj.name, "n_windows": 0,
                            "observable_s": float(obs[j].sum()) * step_s,
                            "element_age_days": float(age_mid[j]),
                            "stale": bool(abs(age_mid[j]) > STALE_WARN_DAYS), "reason": reason})
    task.report("plan", len(starts), len(starts), f"planning {len(cat)} objects")
    windows = _window_table(rows, times)
    obj_table = Table(rows=objects, names=["satnum", "name", "n_windows", "observable_s", "element_age_days",
                                           "stale", "reason"])
    if len(windows):
        counts = {s: int(c) for s, c in zip(*np.unique(np.asarray(windows["satnum"]), return_counts=True))}
        obj_table["n_windows"] = [counts.get(int(s), 0) for s in obj_table["satnum"]]
    obj_table["observable_s"].unit = u.s
    obj_table["element_age_days"].unit = u.day

    warnings = []
    if night is not None and night.cut_stop:
        warnings.append(f"darkness lasts beyond the {night.search_h:g} h search limit (polar night?): the night "
                        f"was cut at {t_stop.utc.isot[:19]} UTC; give --date/--hours (start/stop) to plan further")
    ages = np.asarray(obj_table["element_age_days"], dtype=float)
    old, future = ages > STALE_WARN_DAYS, ages < -STALE_WARN_DAYS
    if np.any(old):
        warnings.append(f"element sets are up to {ages[old].max():.0f} days old ({int(old.sum())} of "
                        f"{k} objects > {STALE_WARN_DAYS:g} d): predicted positions may be off by tens to "
                        f"thousands of km; fetch fresh TLEs before observing")
    if np.any(future):
        warnings.append(f"element epochs up to {-ages[future].min():.0f} days AFTER the night ({int(future.sum())} "
                        f"of {k} objects > {STALE_WARN_DAYS:g} d): propagating backwards this far is as unreliable "
                        f"as old elements; use elements from before the night")
    if not snr_evaluated:
        warnings.append("SNR not evaluated (no SNR model supplied): windows are geometric only")
    dark_idx = np.nonzero(dark)[0]
    return NightPlan(station=station, start=times[0], stop=times[-1],
                     dark_start=times[dark_idx[0]] if dark_idx.size else None,
                     dark_stop=times[dark_idx[-1]] if dark_idx.size else None,
                     times=times, step_s=float(step_s), satnums=cat.satnums, names=cat.names,
                     elevation_deg=elevation, observable=observable, dark=dark, windows=windows,
                     objects=obj_table, snr_evaluated=snr_evaluated, sun_alt_max_deg=float(sun_alt_max_deg),
                     warnings=warnings)


def _windows(obs: np.ndarray, g: C.Geometry, age: np.ndarray, step_s: float, offset: int,
             cat: Catalog, snr_evaluated: bool) -> list[dict]:
    """Contiguous runs of ``obs`` (k, n) with their statistics; start/end as sample indices."""
    k, n = obs.shape
    pad = np.zeros((k, n + 2), dtype=np.int8)
    pad[:, 1:-1] = obs
    d = np.diff(pad, axis=1)
    oi, s_idx = np.nonzero(d == 1)
    _, e_idx = np.nonzero(d == -1)          # same row order as the starts (row-major scan)
    e_idx = e_idx - 1                       # last observable sample
    out = []
    for j, s, e in zip(oi, s_idx, e_idx):
        obj = cat.objects[offset + j]
        out.append({"satnum": obj.satnum, "name": obj.name, "start": int(s), "end": int(e),
                    "duration_s": (e - s) * step_s,
                    "peak_elevation_deg": float(np.degrees(np.max(g.el_rad[j, s:e + 1]))),
                    "min_moon_sep_deg": float(np.degrees(np.min(g.moon_sep_rad[j, s:e + 1]))),
                    "sunlit_fraction": float(np.mean(g.f_sun[j, s:e + 1])),
                    "element_age_days": float(age[j, s]),
                    "snr": "passed" if snr_evaluated else "not evaluated"})
    return out


_WINDOW_COLS = [("satnum", int, None), ("name", str, None), ("start", None, None), ("end", None, None),
                ("duration_s", float, u.s), ("peak_elevation_deg", float, u.deg),
                ("min_moon_sep_deg", float, u.deg), ("sunlit_fraction", float, None),
                ("element_age_days", float, u.day), ("snr", str, None)]


def _window_table(rows: list[dict], times: Time) -> Table:
    t = Table()
    for name, dtype, unit in _WINDOW_COLS:
        if name in ("start", "end"):
            t[name] = times[np.array([r[name] for r in rows], dtype=int)]
        else:
            t[name] = np.array([r[name] for r in rows], dtype=dtype if rows else (dtype or float))
            if unit is not None:
                t[name].unit = unit
    return t


def _stale_reason(age_days: float, limit: float) -> str:
    """The reason of an object excluded for its element epoch (``age_days`` < 0: epoch after the night)."""
    if age_days < 0:
        return f"stale elements (epoch {-age_days:.0f} d after the night > {limit:g} d)"
    return f"stale elements ({age_days:.0f} d old > {limit:g} d)"


def _reason(j: int, res: C.ConstraintResult, err: np.ndarray, station, sun_alt_max_deg: float) -> str:
    """Why object j (a row of ``res``; ``err`` its SGP4 codes) is never observable; 'observable' when it is.

    The constraints are tried in the order darkness, propagation, elevation, shadow, Moon,
    SNR, each among the samples that passed the ones before."""
    if res.observable[j].any():
        return OBSERVABLE
    cons, dark, g = station.constraints, res.dark, res.geometry
    if not dark.any():
        return f"never during darkness (Sun never below {sun_alt_max_deg:g} deg in the interval)"
    vd = res.valid[j] & dark
    if not vd.any():
        codes, counts = np.unique(err[dark & (err != 0)], return_counts=True)
        code = int(codes[np.argmax(counts)]) if codes.size else 0
        return f"SGP4 error {code} during darkness: {SGP4_ERRORS.get(code, 'non-finite position')}"
    up = res.above[j] & dark
    if not up.any():
        peak = np.degrees(np.max(g.el_rad[j][vd]))
        mask = " and horizon mask" if cons.horizon_mask is not None else ""
        return f"never above elevation limit ({cons.min_elevation_deg:g} deg{mask}) during darkness (peak {peak:.1f} deg)"
    lit = up & res.sunlit[j]
    if not lit.any():
        return "always in Earth shadow while above the limit in darkness"
    if not (lit & res.moon_ok[j]).any():
        sep = np.degrees(np.min(g.moon_sep_rad[j][lit]))
        return f"always too close to the Moon (min separation {sep:.1f} deg < {cons.moon_exclusion_deg:g} deg)"
    return f"below the SNR limit ({cons.snr_limit:g}) whenever the geometry allows"


# --------------------------------------------------------------------------- plot
#: Time bins per row of the plan figure: the 11 in figure at 110 dpi is ~1200 pixels wide, so more
#: samples than this cannot be seen (each bin is drawn by its min and max elevation).
PLOT_BINS = 1500


def _decimate(n: int, bins: int = PLOT_BINS) -> np.ndarray | None:
    """Bin edges (indices) splitting ``n`` samples into at most ``bins`` bins; None when n <= 2 bins."""
    if n <= 2 * bins:
        return None
    return np.unique(np.linspace(0, n, bins + 1).round().astype(int))


def _binned(edges: np.ndarray | None, x: np.ndarray, how: str) -> np.ndarray:
    """``x`` (n,) reduced per bin of ``edges``: 'minmax' -> (2 m,) min, max interleaved (NaN-aware);
    'any' -> (2 m,) each bin's any() twice; 'first' -> (2 m,) the bin's first and last element."""
    if edges is None:
        return x
    lo, hi = edges[:-1], edges[1:]
    if how == "minmax":
        with np.errstate(invalid="ignore"):
            v = np.where(np.isfinite(x), x, np.nan)
            mn = np.fmin.reduceat(v, lo)
            mx = np.fmax.reduceat(v, lo)
        return np.column_stack([mn, mx]).ravel()
    if how == "any":
        a = np.logical_or.reduceat(np.asarray(x, dtype=bool), lo)
        return np.repeat(a, 2)
    return np.column_stack([x[lo], x[hi - 1]]).ravel()


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True in ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[0::2], d[1::2] - 1))


def _spans(x: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """The x intervals where ``mask`` holds, each sample covering the half steps to its neighbours
    (what ``fill_between(..., step="mid")`` shades)."""
    if len(x) == 0:
        return []
    mid = np.concatenate([[x[0]], 0.5 * (x[1:] + x[:-1]), [x[-1]]])
    return [(mid[i], mid[j + 1]) for i, j in _runs(mask)]


#: height of one object's row in the plan figure's data units: 90 deg of elevation and a gap
PLOT_ROW = 110.0


def plot_plan(plan: NightPlan, max_objects: int = 40):
    """Figure: elevation against time per object (one row per object), observable windows shaded,
    the elevation limit dashed, darkness outside the grey bands. At most ``max_objects`` rows
    (the objects with the most observable time first, then by peak elevation). Long grids are
    drawn per time bin (:data:`PLOT_BINS`, min and max elevation of each), what the figure can show.

    The rows are bands of one Axes (each 0-90 deg, :data:`PLOT_ROW` apart, the first object on top)
    rather than one Axes per object: the same picture, but a 23-object night drew in ~0.5 s instead
    of ~2 s (matplotlib's per-Axes cost: its creation, tick objects, date conversions). The shading
    is one rectangle collection per kind, the frames and limit lines one line each."""
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure
    import matplotlib.dates as mdates
    from matplotlib.ticker import FixedLocator, FixedFormatter
    from matplotlib.transforms import Bbox, TransformedBbox

    k = len(plan.names)
    total = plan.observable.sum(axis=1)
    peak = np.nanmax(np.where(np.isfinite(plan.elevation_deg), plan.elevation_deg, -90.0), axis=1) if k else []
    order = np.lexsort((-np.asarray(peak), -total))[:max_objects]
    rows = max(len(order), 1)
    fig = Figure(figsize=(11, 1.0 + 0.55 * rows))
    ax = fig.subplots()
    edges = _decimate(len(plan.times))
    idx = _binned(edges, np.arange(len(plan.times)), "first")
    with quiet_eop():
        x = mdates.date2num(plan.times[idx].utc.datetime64)
    lim = plan.station.constraints.min_elevation_deg
    not_dark = _binned(edges, ~plan.dark, "any")
    offs = [(rows - 1 - r) * PLOT_ROW for r in range(rows)]
    x0, x1 = (x[0], x[-1]) if len(x) else (0.0, 1.0)
    for r, j in enumerate(order):                    # first: the elevation lines (one per object), each
        line, = ax.plot(x, _binned(edges, plan.elevation_deg[j], "minmax") + offs[r], color="tab:blue",
                        linewidth=0.9)                # clipped to its row's 0-90 deg band
        line.set_clip_box(TransformedBbox(Bbox([[x0, offs[r]], [x1, offs[r] + 90]]), ax.transData))
    grey, green = [], []
    for r in range(rows):
        o = offs[r]
        grey += [[(a, o), (b, o), (b, o + 90), (a, o + 90)] for a, b in _spans(x, not_dark)]
    for r, j in enumerate(order):
        o = offs[r]
        green += [[(a, o), (b, o), (b, o + 90), (a, o + 90)]
                  for a, b in _spans(x, _binned(edges, plan.observable[j], "any"))]
    ax.add_collection(PolyCollection(grey, facecolors="0.85", edgecolors="none", linewidths=0, zorder=0.5))
    ax.add_collection(PolyCollection(green, facecolors="tab:green", alpha=0.35, edgecolors="none", linewidths=0,
                                     zorder=0.6))
    nan = np.nan
    frame_x = np.tile([x0, x1, x1, x0, x0, nan], rows)
    frame_y = np.concatenate([[o, o, o + 90, o + 90, o, nan] for o in offs])
    ax.plot(frame_x, frame_y, color="black", linewidth=0.8)
    ax.plot(np.tile([x0, x1, nan], rows), np.concatenate([[o + lim, o + lim, nan] for o in offs]),
            color="tab:red", linestyle="--", linewidth=0.7)
    for edge in (plan.dark_start, plan.dark_stop):
        if edge is not None:
            xe = mdates.date2num(edge.utc.datetime64)
            ax.plot(np.tile([xe, xe, nan], rows), np.concatenate([[o, o + 90, nan] for o in offs]),
                    color="0.3", linewidth=0.8)
    ax.set_ylim(-5, offs[0] + 95)
    ax.set_xlim(x0, x1)
    for side in ax.spines.values():
        side.set_visible(False)
    ticks = [o + e for o in offs for e in (0, 45, 90)]
    ax.yaxis.set_major_locator(FixedLocator(ticks))
    ax.yaxis.set_major_formatter(FixedFormatter(["0", "45", "90"] * rows))
    ax.tick_params(axis="y", labelsize=6)
    ax.tick_params(axis="x", labelsize=6)
    trans = ax.get_yaxis_transform()
    for r, j in enumerate(order):
        ax.text(-0.032, offs[r] + 45, str(plan.names[j])[:18], transform=trans, ha="right", va="center", fontsize=7)
    ax.xaxis_date()
    ax.xaxis.set_major_locator(mdates.AutoDateLocator())
    ax.xaxis.set_major_formatter(mdates.DateFormatter("%H:%M"))
    ax.set_xlabel("UTC on " + plan.start.utc.iso[:10] + "  (green: observable, grey: not dark, "
                  f"vertical lines: darkness begins/ends, dashed: {lim:g} deg limit)", fontsize=8)
    title = (f"{plan.station.name}: elevation (deg) of {len(order)} of {k} objects, "
             f"step {plan.step_s:g} s, Sun <= {plan.sun_alt_max_deg:g} deg"
             + ("" if plan.snr_evaluated else "; SNR not evaluated"))
    fig.suptitle(title, fontsize=9)
    fig.subplots_adjust(left=0.16, right=0.98, top=1 - 0.5 / (1.0 + 0.55 * rows), bottom=0.6 / (1.0 + 0.55 * rows))
    return fig
