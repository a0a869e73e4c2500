"""Satellite tracking on top of :class:`app.mount.mount.Mount`.

The object's predicted track is a callable ``t_unix (array) -> (a, b)`` in
radians, wrapped in a :class:`Prediction` that says what the pair means:
``"gcrs"`` (topocentric RA/Dec in GCRS axes, as ``lcsim_core.frames.topocentric``
returns), ``"jnow"`` or ``"altaz"`` (azimuth from North clockwise, elevation).
Tests feed synthetic tracks; the command line builds one from a TLE.

Modes (``"auto"`` picks one):

* ``"geo"`` for objects (nearly) fixed in the Earth-fixed frame: point at the
  object, then turn the drive off where the model can (the object then stays
  in the field), else track at its apparent rate with rate offsets, else keep
  sidereal tracking and re-point whenever it has drifted a quarter field.
* ``"leapfrog"`` for moving objects: slew ahead along the predicted track,
  wait while the object crosses the field, repeat.
* ``"rates"`` for moving objects where the model offers custom RA/Dec rates:
  acquire, then update the rates from the prediction (with a proportional
  correction of the measured offset) every ``update_s``.

Exposure windows (sky-time intervals when the object is predicted inside the
field, ``margin`` inside its edge, computed against the position the mount
reports) are handed to ``on_window`` as they open and collected in the report.
The tracker beats the mount's heartbeat in its loop.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from app.mount.coords import gcrs_dir_to_jnow, separation, wrap_pi
from app.mount.errors import MountError, SafetyError
from app.mount.mount import MountState

log = logging.getLogger("lcsim.mount.track")

_SKIP_RULES = ("horizon", "sun_exclusion", "slew_path")


@dataclass
class Prediction:
    """A predicted track: ``fn(t_unix array) -> (a, b)`` rad, with ``kind`` 'gcrs', 'jnow' or 'altaz'."""

    fn: object
    kind: str = "gcrs"

    def __post_init__(self):
        if self.kind not in ("gcrs", "jnow", "altaz"):
            raise ValueError(f"prediction kind {self.kind!r}: expected 'gcrs', 'jnow' or 'altaz'")

    def jnow(self, t_unix, site):
        """JNow RA/Dec (rad) at time(s) t."""
        t = np.atleast_1d(np.asarray(t_unix, float))
        a, b = self.fn(t)
        a, b = np.asarray(a, float), np.asarray(b, float)
        if self.kind == "altaz":
            return site.altaz_to_jnow(a, b, t)
        if self.kind == "gcrs":
            return gcrs_dir_to_jnow(a, b, t)
        return a, b

    def altaz(self, t_unix, site):
        """Azimuth / elevation (rad) at time(s) t."""
        t = np.atleast_1d(np.asarray(t_unix, float))
        if self.kind == "altaz":
            a, b = self.fn(t)
            return np.asarray(a, float), np.asarray(b, float)
        ra, dec = self.jnow(t, site)
        return site.jnow_to_altaz(ra, dec, t)


@dataclass
class Window:
    """An exposure window: the object is predicted inside the field from ``start`` to ``end`` (sky Unix s)
    with the mount at JNow ``ra``/``dec`` (at ``start``)."""

    start: float
    end: float
    ra: float
    dec: float
    mode: str
    cut_short: bool = False

    @property
    def duration(self) -> float:
        """Length in seconds."""
        return self.end - self.start


@dataclass
class TrackReport:
    """What a track did."""

    mode: str
    windows: list[Window] = field(default_factory=list)
    gotos: int = 0
    rate_updates: int = 0
    skipped: list[str] = field(default_factory=list)
    stopped_by: str | None = None

    @property
    def exposed_s(self) -> float:
        """Total window time, seconds."""
        return sum(w.duration for w in self.windows)


class _SkyStop(Exception):
    """The sky rules stopped the mount during a track (carries the SafetyError)."""

    def __init__(self, error: SafetyError):
        super().__init__(str(error))
        self.error = error


class SatelliteTracker:
    """Follow a predicted object with a connected :class:`~app.mount.mount.Mount`.

    ``fov_deg`` is the full field of view (the smaller side); windows need the
    object within ``(1 - margin) * fov/2`` of the field centre. ``override_sun`` is the
    operator's Sun-up override, passed to every motion command.
    """

    def __init__(self, mount, prediction: Prediction, fov_deg: float, *, on_window=None, margin: float = 0.2,
                 geo_rate_deg_s: float = 1e-3, settle_s: float = 0.5, check_s: float = 30.0,
                 update_s: float = 1.0, override_sun: bool = False):
        if fov_deg <= 0:
            raise ValueError(f"fov_deg must be > 0, got {fov_deg}")
        self.mount, self.pred = mount, prediction
        self.site, self.clock = mount.site, mount.clock
        self.half_fov = math.radians(fov_deg) / 2.0
        self.radius = (1.0 - margin) * self.half_fov
        self.on_window = on_window
        self.geo_rate = math.radians(geo_rate_deg_s)
        self.settle_s, self.check_s, self.update_s = settle_s, check_s, update_s
        self.override_sun = override_sun
        self._overhead = 0.0

    # ------------------------------------------------------------------ helpers
    def _check_sky(self):
        try:
            return self.mount.check_sky(self.override_sun)
        except SafetyError as e:
            raise _SkyStop(e) from e

    def apparent_rate(self, t0: float, t1: float, frame: str = "altaz") -> float:
        """Largest angular rate (rad/s) of the object over [t0, t1] in alt/az (``frame='altaz'``) or JNow."""
        t = np.linspace(t0, t1, 41)
        a, b = (self.pred.altaz(t, self.site) if frame == "altaz" else self.pred.jnow(t, self.site))
        sep = separation(a[:-1], b[:-1], a[1:], b[1:])
        return float(np.max(sep / np.diff(t)))

    def classify(self, t0: float, t1: float) -> str:
        """'geo' when the object is nearly fixed in alt/az over [t0, t1], else 'moving'."""
        return "geo" if self.apparent_rate(t0, t1) < self.geo_rate else "moving"

    def _point(self, t: float):
        ra, dec = self.pred.jnow(t, self.site)
        return float(ra[0]), float(dec[0])

    def _pointing_model(self, ra0: float, dec0: float, t0: float):
        """Where the mount will point at times t, given its reading (ra0, dec0) at t0 and its tracking."""
        if self.mount.tracking_mode == "off":
            lst0 = float(self.site.last(t0))
            return lambda t: (ra0 + self.site.last(t) - lst0, np.full(np.shape(t), dec0))
        if self.mount.tracking_mode == "custom":
            r_ra, r_dec = self.mount.rates
            return lambda t: (ra0 + r_ra * (np.asarray(t) - t0), dec0 + r_dec * (np.asarray(t) - t0))
        return lambda t: (np.full(np.shape(t), ra0), np.full(np.shape(t), dec0))

    def _predict_window(self, t_from: float, t_to: float, mode: str):
        """First interval in [t_from, t_to] with the object within the window radius of the mount's pointing."""
        p = self.mount.where_am_i()
        t_from = max(t_from, p.t_unix)
        if t_to <= t_from:
            return None
        rate = max(self.apparent_rate(t_from, t_to, "jnow"), 1e-7)
        dt = min(1.0, 0.02 * self.half_fov / rate, max((t_to - t_from) / 5000.0, 1e-3))
        dt = max(dt, (t_to - t_from) / 20000.0)
        t = np.arange(t_from, t_to + dt, dt)
        ora, odec = self.pred.jnow(t, self.site)
        mra, mdec = self._pointing_model(p.ra, p.dec, p.t_unix)(t)
        inside = separation(ora, odec, mra, mdec) < self.radius
        if not inside.any():
            return None
        i0 = int(np.argmax(inside))
        rest = ~inside[i0:]
        i1 = i0 + (int(np.argmax(rest)) if rest.any() else len(rest))
        end = min(t[i1 - 1], t_to)
        if end <= t[i0]:
            return None
        return Window(float(t[i0]), float(end), p.ra, p.dec, mode)

    def _report(self, report: TrackReport, w: Window) -> None:
        report.windows.append(w)
        log.info("exposure window %.1f s from %.1f (%s)", w.duration, w.start, w.mode)
        if self.on_window is not None:
            self.on_window(w)

    def _goto(self, report: TrackReport, t_aim: float) -> bool:
        """Goto the predicted position at ``t_aim``; False when a sky rule refuses it (recorded)."""
        ra, dec = self._point(t_aim)
        t_cmd = self.clock.now()
        try:
            cur = self.mount.where_am_i()
            dur = self.mount.slew_duration((cur.ra, cur.dec), (ra, dec), cur.t_unix)
            self.mount.goto_jnow(ra, dec, wait=True, override_sun=self.override_sun)
        except SafetyError as e:
            if e.rule not in _SKIP_RULES:
                raise
            report.skipped.append(f"{t_aim:.1f}: {e}")
            log.info("aim point at %.1f skipped: %s", t_aim, e)
            return False
        report.gotos += 1
        late = self.clock.now() - (t_cmd + dur)
        self._overhead = max(0.0, 0.5 * self._overhead + 0.5 * late)
        return True

    def _aim_time(self, lead_s: float) -> float:
        """Aim time such that the slew (predicted, plus measured overhead and settling) ends ``lead_s`` before it."""
        cur = self.mount.where_am_i()
        now = cur.t_unix
        t_aim = now + self.settle_s + self._overhead + lead_s
        for _ in range(4):
            dur = self.mount.slew_duration((cur.ra, cur.dec), self._point(t_aim), now)
            t_aim = now + dur + self.settle_s + self._overhead + lead_s
        return t_aim

    # ------------------------------------------------------------------ run
    def run(self, t_end: float, mode: str = "auto") -> TrackReport:
        """Track until sky time ``t_end``; returns the :class:`TrackReport`."""
        now = self.clock.now()
        if mode == "auto":
            if self.classify(now, t_end) == "geo":
                mode = "geo"
            else:
                mode = "rates" if self.mount.caps.custom_rates else "leapfrog"
        if mode not in ("geo", "leapfrog", "rates"):
            raise ValueError(f"tracking mode {mode!r}: expected auto, geo, leapfrog or rates")
        log.info("tracking in %s mode until %.1f", mode, t_end)
        report = TrackReport(mode)
        try:
            {"geo": self._run_geo, "leapfrog": self._run_leapfrog, "rates": self._run_rates}[mode](t_end, report)
        except _SkyStop as stop:
            e = stop.error
            report.stopped_by = str(e)                     # check_sky made the mount safe
            if report.windows and report.windows[-1].end > self.clock.now():
                report.windows[-1].end, report.windows[-1].cut_short = self.clock.now(), True
            log.error("track ended: %s", e)
        except SafetyError:                                 # refused before anything was sent
            raise
        except BaseException as e:                          # Ctrl-C, a failing prediction, a bug: stop first
            if self.mount.state != MountState.FAULT:
                self.mount.emergency_stop(f"track interrupted by {type(e).__name__}: {e}")
            raise
        finally:
            if self.mount.state != MountState.FAULT and self.mount.rates != (0.0, 0.0):
                try:
                    self.mount.clear_rates()
                except MountError as e:
                    log.error("could not clear the custom rates: %s", e)
        return report

    def _run_geo(self, t_end: float, report: TrackReport) -> None:
        caps = self.mount.caps
        while self.clock.now() < t_end:
            self.mount.heartbeat()
            if self.mount.tracking_mode == "custom":
                self.mount.clear_rates()
            if not self._goto(report, self._aim_time(0.0)):
                self.clock.sleep(self.check_s)
                continue
            if caps.tracking_off:
                self.mount.set_tracking("off")
            elif caps.custom_rates:
                t = self.clock.now()
                (r0, d0), (r1, d1) = self._point(t), self._point(t + 60.0)
                self.mount.set_rates(float(wrap_pi(r1 - r0)) / 60.0, (d1 - d0) / 60.0,
                                     override_sun=self.override_sun)
            now = self.clock.now()
            w = self._predict_window(now, t_end, "geo")
            if w is None or w.start > now + self.settle_s + 1.0:
                log.info("object not in the field after the slew (late arrival): re-pointing")
                continue                                   # pointing too late for this aim: aim again
            self._report(report, w)
            while self.clock.now() < w.end:
                self.clock.sleep(min(self.check_s, w.end - self.clock.now()))
                self.mount.heartbeat()
                p = self._check_sky()
                ora, odec = self._point(p.t_unix)
                sep = float(separation(ora, odec, p.ra, p.dec))
                if sep > self.radius / 2.0 and p.t_unix < t_end:
                    w.end, w.cut_short = max(w.start, min(w.end, p.t_unix)), sep > self.radius   # the slew ends it
                    log.info("object %.1f arcsec off centre: re-pointing", math.degrees(sep) * 3600)
                    break

    def _run_leapfrog(self, t_end: float, report: TrackReport) -> None:
        while self.clock.now() < t_end:
            self.mount.heartbeat()
            now = self.clock.now()
            rate = max(self.apparent_rate(now, min(now + 30.0, t_end), "jnow"), 1e-7)
            half_cross = self.radius / rate
            t_aim = self._aim_time(half_cross)
            if t_aim > t_end:
                break
            if not self._goto(report, t_aim):
                self.clock.sleep(max(2.0 * half_cross, 1.0))
                continue
            w = self._predict_window(self.clock.now(), t_aim + 2.0 * half_cross, "leapfrog")
            if w is None:
                log.warning("object missed the field after the slew (late by overhead %.2f s)", self._overhead)
                continue
            self._report(report, w)
            self.clock.sleep(w.end - self.clock.now())

    def _run_rates(self, t_end: float, report: TrackReport) -> None:
        while self.clock.now() < t_end:
            self.mount.heartbeat()
            if not self._goto(report, self._aim_time(0.0)):
                self.clock.sleep(self.update_s)
                continue
            w = None
            while self.clock.now() < t_end:
                p = self._check_sky()
                ora, odec = self._point(p.t_unix)
                sep = float(separation(ora, odec, p.ra, p.dec))
                if w is None and sep < self.radius:
                    w = Window(p.t_unix, t_end, p.ra, p.dec, "rates")
                    self._report(report, w)
                elif w is not None and sep > self.radius:
                    w.end, w.cut_short = p.t_unix, True
                    log.warning("object left the field while rate tracking (%.0f arcsec): re-acquiring",
                                math.degrees(sep) * 3600)
                    break
                h = self.update_s
                (ra1, dec1) = self._point(p.t_unix + h)
                ra_rate = float(wrap_pi(ra1 - p.ra)) / h
                dec_rate = (dec1 - p.dec) / h
                lim = math.radians(self.mount.caps.max_rate_deg_s)
                try:
                    self.mount.set_rates(max(-lim, min(lim, ra_rate)), max(-lim, min(lim, dec_rate)),
                                         lookahead_s=h, override_sun=self.override_sun)
                except SafetyError as e:
                    if e.rule not in _SKIP_RULES:
                        raise
                    report.skipped.append(f"{p.t_unix:.1f}: {e}")
                    if w is not None:
                        w.end, w.cut_short = p.t_unix, True
                    self.mount.clear_rates()                  # the refused rates' predecessors too
                    self._check_sky()                         # and what is left must be safe as well
                    break
                report.rate_updates += 1
                self.mount.heartbeat()
                self.clock.sleep(h)


def prediction_from_tle(catalog, location, t0_unix: float, t1_unix: float, step_s: float = 1.0) -> Prediction:
    """Prediction ('gcrs') for the first object of an :class:`lcsim_core.orbit.Catalog`, from SGP4.

    The object is propagated on a grid over [t0, t1] (``lcsim_core.orbit.propagate``), its
    topocentric line of sight taken from ``lcsim_core.frames.topocentric`` and interpolated
    with a cubic spline (componentwise, renormalised), so the tracker can ask any time.
    """
    from astropy.time import Time
    from scipy.interpolate import CubicSpline

    from lcsim_core.frames import topocentric
    from lcsim_core.orbit import propagate

    n = max(4, int(math.ceil((t1_unix - t0_unix) / step_s)) + 1)
    tg = np.linspace(t0_unix, t1_unix, n)
    t = Time(tg, format="unix", scale="utc")
    states = propagate(catalog, t)
    if np.any(states.error[0] != 0):
        from sgp4.api import SGP4_ERRORS

        from lcsim_core.errors import InputError
        code = int(states.error[0][states.error[0] != 0][0])
        raise InputError(f"SGP4 fails for {states.names[0]} within the requested interval: "
                         f"{SGP4_ERRORS.get(code, 'error')} (code {code})", field="tle")
    los = topocentric(states.r_gcrs_m[0], t, location).los_gcrs
    spline = CubicSpline(tg, los, axis=0)

    def fn(tq):
        v = spline(np.clip(np.asarray(tq, float), tg[0], tg[-1]))
        v /= np.linalg.norm(v, axis=-1, keepdims=True)
        return np.arctan2(v[..., 1], v[..., 0]) % (2 * math.pi), np.arcsin(np.clip(v[..., 2], -1.0, 1.0))

    return Prediction(fn, "gcrs")
