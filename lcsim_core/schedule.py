"""A night's observing sequence from the plan's windows: greedy by priority, with slew and settle time.

:func:`greedy_schedule` turns observable windows (``NightPlan.windows``) into a sequence of
observations for one telescope, which can point at one object at a time:

* **What it optimises.** Priority first, then observed time: the windows are taken in order of
  the object's priority (higher first; ties: the earlier window first, then the longer one),
  and each is given the longest part of its window that is still free once the observations
  already placed, and the slews to and from them, are kept. It is a greedy, not an optimum:
  a high-priority object always gets all of its window that the higher ones leave, so no
  lower-priority observation ever displaces a higher one (the property the operator relies
  on), but the total observed time can fall short of the best packing (see the tests for a
  brute-force comparison on small nights).
* **Slew and settle.** Between two observations the mount moves by the great-circle angle
  between the two objects' topocentric directions at the switch (``astropy`` angular
  separation; both axes move at once, so the larger axis difference, which the
  great-circle angle bounds from below for small moves, may be slower on a real alt-az
  mount) at ``slew_rate_deg_s``, then waits ``settle_s``. The station file's ``[mount]``
  gives ``slew_rate_deg_s``; ``settle_s`` comes from ``[mount] settle_s`` when the station has
  it, else :data:`DEFAULT_SETTLE_S`.
* **Conflicts.** Every window that got less than all of its time is listed with the
  observation(s) it lost to (``conflicts``), and one that got nothing (or less than
  ``min_dwell_s``) is marked ``dropped``.

The pointing at a time comes from ``pointing(satnum, t) -> (az_rad, el_rad)``;
:func:`catalog_pointing` builds it from a catalogue (SGP4 + the station's topocentric frame).
No Qt, no serial: the desk app shows and exports what this module returns.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import astropy.units as u
import numpy as np
from astropy.table import Table
from astropy.time import Time

from .errors import InputError

__all__ = ["DEFAULT_SETTLE_S", "DEFAULT_SLEW_RATE_DEG_S", "Observation", "Schedule", "greedy_schedule",
           "catalog_pointing", "mount_timing"]

#: Settle time after a slew when the station has no ``[mount]`` settle time at all (no ``[mount]``
#: section, or a loader without ``settle_s``), s. A stated assumption (typical of small
#: German-equatorial and fork mounts: a few seconds of ringing after a slew at a few deg/s);
#: the station file's ``[mount] settle_s`` takes precedence.
DEFAULT_SETTLE_S = 5.0
#: Slew rate when the station has no ``[mount]`` section at all, deg/s (a stated assumption).
DEFAULT_SLEW_RATE_DEG_S = 4.0


@dataclass
class Observation:
    """One scheduled observation: object, interval (``start``/``end`` Time, UTC), the window it
    came from (``window``: row index into the windows table), priority, and the slew that
    precedes it (``slew_deg``, ``slew_s`` + ``settle_s``; 0 for the first)."""

    satnum: int
    name: str
    priority: float
    window: int
    start: Time
    end: Time
    window_start: Time
    window_end: Time
    slew_deg: float = 0.0
    slew_s: float = 0.0
    settle_s: float = 0.0

    @property
    def duration_s(self) -> float:
        """Observed time, s."""
        return float((self.end - self.start).sec)


@dataclass
class Schedule:
    """The sequence (``observations``, in time order), the settings it was built with, and
    ``conflicts``: one dict per window that lost time (window, satnum, name, priority,
    requested_s, scheduled_s, dropped, lost_to: names of the observations in the way)."""

    observations: list
    conflicts: list
    slew_rate_deg_s: float
    settle_s: float
    min_dwell_s: float
    notes: list = field(default_factory=list)

    @property
    def observed_s(self) -> float:
        """Total observed time, s."""
        return float(sum(o.duration_s for o in self.observations))

    def table(self) -> Table:
        """One row per observation (ECSV-ready; write with :func:`lcsim_core.io.write_table`)."""
        names = ["satnum", "name", "priority", "window", "start", "end", "duration_s", "slew_deg", "slew_s",
                 "settle_s", "window_start", "window_end"]
        rows = [[o.satnum, o.name, o.priority, o.window, o.start.utc.isot, o.end.utc.isot, o.duration_s,
                 o.slew_deg, o.slew_s, o.settle_s, o.window_start.utc.isot, o.window_end.utc.isot]
                for o in self.observations]
        t = Table(rows=rows, names=names) if rows else Table(
            names=names, dtype=[int, str, float, int, str, str, float, float, float, float, str, str])
        if rows:
            for c in ("start", "end", "window_start", "window_end"):
                t[c] = Time(list(t[c]), scale="utc")
        for c, unit in (("duration_s", "s"), ("slew_deg", "deg"), ("slew_s", "s"), ("settle_s", "s")):
            t[c].unit = unit
        t.meta.update(slew_rate_deg_s=self.slew_rate_deg_s, settle_s=self.settle_s, min_dwell_s=self.min_dwell_s,
                      method="greedy by priority (see lcsim_core.schedule)", notes=list(self.notes),
                      conflicts=[{k: (v if not isinstance(v, np.generic) else v.item()) for k, v in c.items()}
                                 for c in self.conflicts])
        return t


def mount_timing(station) -> tuple[float, float, list[str]]:
    """(slew_rate_deg_s, settle_s, notes) from the station's ``[mount]``, with the defaults stated."""
    notes = []
    m = getattr(station, "mount", None)
    if m is None:
        notes.append(f"station has no [mount]: slew rate {DEFAULT_SLEW_RATE_DEG_S:g} deg/s assumed")
        rate = DEFAULT_SLEW_RATE_DEG_S
    else:
        rate = float(m.slew_rate_deg_s)
    settle = getattr(m, "settle_s", None) if m is not None else None
    if settle is None:
        notes.append(f"no [mount] settle_s in the station file: {DEFAULT_SETTLE_S:g} s assumed")
        settle = DEFAULT_SETTLE_S
    return rate, float(settle), notes


def catalog_pointing(catalog, station, start=None, stop=None, step_s: float = 10.0
                     ) -> Callable[[int, Time], tuple[float, float]]:
    """``pointing(satnum, t) -> (az_rad, el_rad)`` of a catalogue object from the station (SGP4, true
    topocentric direction as the planner computes it).

    With ``start``/``stop`` (the night's interval) each object is propagated once on a ``step_s`` grid
    and its topocentric unit vector interpolated with a cubic spline (renormalised): the direction
    error is ~ (omega step)^4 / 384 rad, under 1e-5 rad for a LEO pass at 1 deg/s and 10 s steps, far
    below what a slew time notices; a time outside the interval is evaluated exactly. Without an
    interval every call propagates exactly (a few ms to tens of ms each)."""
    from scipy.interpolate import CubicSpline

    from . import constraints as C
    from .orbit import propagate
    from .plan import as_catalog
    from .time import as_time, time_grid

    cat = as_catalog(catalog)
    cache: dict = {}
    splines: dict = {}
    t0 = t1 = None
    if start is not None and stop is not None:
        t0, t1 = as_time(start).utc, as_time(stop).utc

    frames: dict = {}

    def azel(satnum, tt, grid_key=None):
        st = propagate(cat.select([int(satnum)]), tt, interp_tol_m=None if len(tt) < 8 else 0.01,
                       with_velocity=False)
        if grid_key is None:
            frame = C.station_frame(tt, station)
        else:                                     # one station frame (Sun, Moon, rotations) for every object
            if grid_key not in frames:
                frames[grid_key] = C.station_frame(tt, station)
            frame = frames[grid_key]
        el, _ = C.elevation_rad(st.r_gcrs_m, frame)
        az = C.azimuth_rad(st.r_gcrs_m, frame)
        return az[0], el[0]

    def pointing(satnum: int, t: Time) -> tuple[float, float]:
        sat = int(satnum)
        if t0 is not None and t0.jd <= t.utc.jd <= t1.jd:
            if sat not in splines:
                grid = time_grid(t0, t1 + step_s * u.s, step_s)
                az, el = azel(sat, grid, grid_key="grid")
                enu = np.stack([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)], axis=-1)
                splines[sat] = (float(grid[0].jd), CubicSpline((grid.jd - grid[0].jd) * 86400.0, enu, axis=0))
            jd0, spl = splines[sat]
            v = spl((float(t.utc.jd) - jd0) * 86400.0)
            v = v / np.linalg.norm(v)
            return float(np.arctan2(v[0], v[1]) % (2 * math.pi)), float(np.arcsin(np.clip(v[2], -1.0, 1.0)))
        key = (sat, round(float(t.utc.jd) * 86400.0, 3))
        if key not in cache:
            az, el = azel(sat, Time([t.utc.isot], scale="utc"))
            cache[key] = (float(az[0]), float(el[0]))
        return cache[key]

    return pointing


def _separation_deg(a, b) -> float:
    from astropy.coordinates import angular_separation
    return math.degrees(float(angular_separation(a[0], a[1], b[0], b[1])))


def greedy_schedule(windows: Table, pointing: Callable[[int, Time], tuple[float, float]], *,
                    priorities: dict | None = None, slew_rate_deg_s: float = DEFAULT_SLEW_RATE_DEG_S,
                    settle_s: float = DEFAULT_SETTLE_S, min_dwell_s: float = 30.0,
                    max_dwell_s: float | None = None, notes: list | None = None) -> Schedule:
    """Schedule ``windows`` (a ``NightPlan.windows`` table: satnum, name, start, end) greedily by priority.

    ``priorities``: satnum (or name) -> number, higher first (default 1 each; 0 or less: not
    scheduled). ``pointing(satnum, t) -> (az_rad, el_rad)``. ``slew_rate_deg_s`` > 0,
    ``settle_s`` >= 0, ``min_dwell_s`` >= 0: shorter pieces are not worth a slew and are dropped;
    ``max_dwell_s``: at most this long per window (None: the whole free part), placed at the
    earliest free time of the free piece chosen, so the rest of a long window stays for others.
    See the module docstring for what it optimises.
    """
    if not (np.isfinite(slew_rate_deg_s) and slew_rate_deg_s > 0):
        raise InputError(f"slew rate must be > 0 deg/s, got {slew_rate_deg_s}", field="mount.slew_rate_deg_s")
    if not (np.isfinite(settle_s) and settle_s >= 0):
        raise InputError(f"settle time must be >= 0 s, got {settle_s}", field="mount.settle_s")
    if not (np.isfinite(min_dwell_s) and min_dwell_s >= 0):
        raise InputError(f"minimum dwell must be >= 0 s, got {min_dwell_s}", field="min_dwell_s")
    if max_dwell_s is not None and not (np.isfinite(max_dwell_s) and max_dwell_s >= max(min_dwell_s, 1e-9)):
        raise InputError(f"maximum dwell must be >= the minimum ({min_dwell_s:g} s), got {max_dwell_s}",
                         field="max_dwell_s")
    prio = priorities or {}

    def p_of(row) -> float:
        for key in (int(row["satnum"]), str(row["name"])):
            if key in prio:
                return float(prio[key])
        return 1.0

    rows = []
    for i, w in enumerate(windows):
        p = p_of(w)
        if p <= 0:
            continue
        t0, t1 = Time(w["start"]).utc, Time(w["end"]).utc
        rows.append((i, int(w["satnum"]), str(w["name"]), p, t0, t1))
    # priority high first, then earlier start, then longer window
    rows.sort(key=lambda r: (-r[3], r[4].jd, -(r[5] - r[4]).sec))

    placed: list[Observation] = []        # kept sorted by start
    conflicts = []

    def slew(a: Observation, b_sat: int, t: Time) -> tuple[float, float]:
        """(angle deg, slew + settle s) between observation a's object and object b at time t."""
        pa = pointing(a.satnum, t)
        pb = pointing(b_sat, t)
        ang = _separation_deg(pa, pb)
        return ang, ang / slew_rate_deg_s + settle_s

    for i, sat, name, p, t0, t1 in rows:
        requested = float((t1 - t0).sec)
        if max_dwell_s is not None:
            requested = min(requested, float(max_dwell_s))
        best = None
        # free gaps between the observations already placed
        bounds = [None] + placed + [None]
        for prev, nxt in zip(bounds[:-1], bounds[1:]):
            start, ang_in, dt_in = t0, 0.0, 0.0
            if prev is not None:
                ang_in, dt_in = slew(prev, sat, prev.end)
                start = max(t0, prev.end + dt_in * u.s, key=lambda x: x.jd)
            end = t1
            if nxt is not None:
                _, dt_out = slew(nxt, sat, nxt.start)
                end = min(t1, nxt.start - dt_out * u.s, key=lambda x: x.jd)
            dur = float((end - start).sec)
            if max_dwell_s is not None and dur > max_dwell_s:
                dur, end = float(max_dwell_s), start + float(max_dwell_s) * u.s
            if dur > 0 and dur >= min_dwell_s and (best is None or dur > best[0]):
                best = (dur, start, end, prev, nxt, ang_in, dt_in)
        lost_to = sorted({o.name for o in placed if o.start.jd < t1.jd and o.end.jd > t0.jd}
                         | ({best[3].name} if best and best[3] is not None and best[1].jd > t0.jd else set())
                         | ({best[4].name} if best and best[4] is not None and best[2].jd < t1.jd else set()))
        if best is None:
            conflicts.append(dict(window=i, satnum=sat, name=name, priority=p, requested_s=requested,
                                  scheduled_s=0.0, dropped=True, lost_to=", ".join(lost_to) or "minimum dwell"))
            continue
        dur, start, end, prev, nxt, ang_in, dt_in = best
        obs = Observation(sat, name, p, i, start, end, t0, t1, slew_deg=ang_in if prev is not None else 0.0,
                          slew_s=(dt_in - settle_s) if prev is not None else 0.0,
                          settle_s=settle_s if prev is not None else 0.0)
        placed.append(obs)
        placed.sort(key=lambda o: o.start.jd)
        # the next observation's incoming slew is now from this one
        k = placed.index(obs)
        if k + 1 < len(placed):
            nx = placed[k + 1]
            ang, dt = slew(obs, nx.satnum, obs.end)
            nx.slew_deg, nx.slew_s, nx.settle_s = ang, dt - settle_s, settle_s
        if dur < requested - 1e-6:
            conflicts.append(dict(window=i, satnum=sat, name=name, priority=p, requested_s=requested,
                                  scheduled_s=dur, dropped=False, lost_to=", ".join(lost_to) or "slew/settle"))
    return Schedule(placed, conflicts, float(slew_rate_deg_s), float(settle_s), float(min_dwell_s),
                    notes=list(notes or []))

