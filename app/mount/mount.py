"""The mount as the application sees it: a state machine above the LX200 protocol.

States: IDLE, SLEWING, TRACKING, PARKING, PARKED, FAULT. Every motion command
passes the safety rules first (:mod:`app.mount.safety`); a refusal raises
:class:`~app.mount.errors.SafetyError` naming the rule, and nothing reaches
the wire. A new goto aborts (``:Q#``) a slew in progress first.

Protocol errors (timeouts, garbled replies, NAK beyond the transport's
retries) are retried; after ``max_errors`` consecutive ones the driver sends a
stop, enters FAULT and raises :class:`~app.mount.errors.MountFault` whose
message says whether the stop got through or the mount may still be moving. A
lost link is a FAULT at once. In FAULT all motion is refused until
:meth:`Mount.clear_fault`.

Every motion the driver commands is checked as a swept path, not only at its end
point: a slew along the path the mount will take (:func:`app.mount.safety.slew_path`),
then the tracking, rate offsets or resting (drive off) it leaves the mount in, over the
look-ahead ``lookahead_s`` with the Sun moving, against the Sun cone and the horizon
(:meth:`SafetyPolicy.check_swept`). Targets and rates are checked as they will be encoded
on the wire (the controller's precision). The operator's ``override_sun`` lifts only the
daylight rule (``sun_up``), never the Sun cone. Rate offsets are zeroed whenever tracking
stops, changes mode or is refused, and ``rates``/``tracking_mode`` report what was last
commanded. :meth:`Mount.check_sky`, called periodically while the driver is in charge,
re-checks the look-ahead from the current pointing and makes the mount safe (offsets off,
drive off, or a resting pointing) before a rule would be crossed; ``dawn_lead_s`` before
sunrise (without the override) it secures the mount for the day (:meth:`Mount.secure`):
parks where the park position is clear of the Sun's path for the next 24 h, else moves to
a resting pointing that is and turns the drive off. :meth:`Mount.emergency_stop` (used on
Ctrl-C, on unexpected errors and by a ``with Mount(...)`` block) always attempts ``:Q#`` and
zero offsets and says plainly whether they got through.

With ``watchdog_s`` set, the controller (the planner, the night runner) must
call :meth:`Mount.heartbeat` at least that often (real seconds); when it
stops, the watchdog thread stops the mount and parks it, and motion stays
refused (rule ``watchdog``) until heartbeats resume and the operator unparks.
"""
from __future__ import annotations

import enum
import logging
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from app.mount.capabilities import Capabilities, capabilities
from app.mount.clock import SystemClock, pause
from app.mount.coords import DRIVE_RATES, SIDEREAL_RATE, altaz_to_hadec, gcrs_dir_to_jnow, icrs_to_jnow, separation
from app.mount.errors import (Disconnected, MountError, MountFault, MountRefused, ProtocolError,
                              SafetyError, TransportError)
from app.mount.protocol import LX200
from app.mount.safety import SafetyPolicy, slew_path
from app.mount.transport import Transport
from lcsim_core.errors import InputError

log = logging.getLogger("lcsim.mount")


def _check_direction(lon: float, lat: float, lon_name: str, lat_name: str) -> tuple[float, float]:
    """(lon, lat) as floats; InputError for a non-finite value or |lat| > 90 deg (which would
    otherwise alias to another direction: el 100 deg is el 80 deg on the opposite azimuth)."""
    lon, lat = float(lon), float(lat)
    if not (math.isfinite(lon) and math.isfinite(lat)):
        raise InputError(f"target {lon_name} {lon!r}, {lat_name} {lat!r}: not a finite angle",
                         field=lon_name if not math.isfinite(lon) else lat_name)
    if abs(lat) > math.pi / 2:
        raise InputError(f"target {lat_name} {math.degrees(lat):g} deg is outside [-90, 90] deg",
                         field=lat_name)
    return lon, lat


class MountState(str, enum.Enum):
    """Driver states."""

    IDLE = "IDLE"
    SLEWING = "SLEWING"
    TRACKING = "TRACKING"
    PARKING = "PARKING"
    PARKED = "PARKED"
    FAULT = "FAULT"


@dataclass(frozen=True)
class Pointing:
    """Where the mount points: JNow RA/Dec and az/el (rad) at sky time ``t_unix``."""

    t_unix: float
    ra: float
    dec: float
    az: float
    el: float
    state: MountState
    warnings: tuple[str, ...] = ()

    def __str__(self) -> str:
        from app.mount.coords import format_dec, format_ra
        return (f"{self.state.value}: RA {format_ra(self.ra, True)} Dec {format_dec(self.dec, True)} (JNow), "
                f"az {math.degrees(self.az):.3f} deg el {math.degrees(self.el):.3f} deg")


class Mount:
    """Mount driver (see the module docstring).

    ``model="auto"`` asks the controller's product name (``:GVP#``) and falls
    back to the common LX200 subset. Times: sky time from ``clock``; the slew
    timeout, poll interval and watchdog in real seconds; ``lookahead_s``,
    ``dawn_lead_s`` and ``rest_span_s`` in sky seconds. ``park_altaz_deg`` is where the
    controller's park (``:hP#``) puts the telescope, (az, el) degrees, or None when unknown.
    """

    def __init__(self, transport: Transport, safety: SafetyPolicy, *, model: str = "auto", clock=None,
                 max_errors: int = 3, slew_timeout_s: float = 300.0, poll_s: float = 0.05,
                 arrival_tolerance_deg: float = 0.05, watchdog_s: float | None = None,
                 high_precision: bool = True, slew_rate_deg_s: float | None = None,
                 lookahead_s: float = 60.0, dawn_lead_s: float = 600.0, rest_span_s: float = 86400.0,
                 park_altaz_deg: tuple[float, float] | None = None):
        self.transport, self.safety, self.site = transport, safety, safety.site
        self.clock = clock or SystemClock()
        if int(max_errors) < 1:
            raise ValueError(f"max_errors must be >= 1, got {max_errors}")
        for name, v in (("slew_timeout_s", slew_timeout_s), ("poll_s", poll_s), ("lookahead_s", lookahead_s),
                        ("rest_span_s", rest_span_s), ("arrival_tolerance_deg", arrival_tolerance_deg)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        if not (math.isfinite(dawn_lead_s) and dawn_lead_s >= 0):
            raise ValueError(f"dawn_lead_s must be >= 0, got {dawn_lead_s!r}")
        if slew_rate_deg_s is not None and not (math.isfinite(slew_rate_deg_s) and slew_rate_deg_s > 0):
            raise ValueError(f"slew_rate_deg_s must be a positive number, got {slew_rate_deg_s!r}")
        if watchdog_s is not None and not (math.isfinite(watchdog_s) and watchdog_s > 0):
            raise ValueError(f"watchdog_s must be a positive number or None, got {watchdog_s!r}")
        self.model = model
        self.max_errors, self.slew_timeout_s, self.poll_s = int(max_errors), slew_timeout_s, poll_s
        self.arrival_tolerance = math.radians(arrival_tolerance_deg)
        self.want_high_precision = high_precision
        self._slew_rate_override = slew_rate_deg_s
        self.lookahead_s, self.dawn_lead_s, self.rest_span_s = lookahead_s, dawn_lead_s, rest_span_s
        self.park_altaz = (None if park_altaz_deg is None else
                           (math.radians(park_altaz_deg[0]), math.radians(park_altaz_deg[1])))
        self.caps: Capabilities = capabilities("generic-lx200" if model == "auto" else model)
        self.proto = LX200(transport, self.caps)
        self._state = MountState.IDLE
        self._tracking = "sidereal"                      # the drive: sidereal, lunar, solar or off
        self._rates = (0.0, 0.0)                         # rate offsets in force, as encoded on the wire
        self._target: tuple[float, float] | None = None
        self._errors = 0
        self.fault_reason: str | None = None
        self._op = threading.RLock()
        self.watchdog_s = watchdog_s
        self._last_beat = time.monotonic()
        self.watchdog_tripped = False
        self._wd_thread: threading.Thread | None = None
        self._wd_stop = threading.Event()

    @classmethod
    def from_station(cls, station, port: str | None = None, **kw) -> "Mount":
        """Mount for a :class:`station_config.Station`: its [mount] serial settings, model, park
        position, its safety rules."""
        m = station.mount
        if m is None:
            raise InputError(f"station {station.name!r} has no [mount] section", source=station.source,
                             field="mount")
        kw.setdefault("model", m.model)
        kw.setdefault("slew_rate_deg_s", m.slew_rate_deg_s)
        paz, pel = getattr(m, "park_az_deg", None), getattr(m, "park_el_deg", None)
        if paz is not None and pel is not None:
            kw.setdefault("park_altaz_deg", (paz, pel))
        return cls(Transport.from_station(m, port), SafetyPolicy.from_station(station), **kw)

    def __enter__(self) -> "Mount":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        """Leaving a ``with`` block on an error or an interruption attempts a stop first."""
        try:
            if exc_type is not None and not issubclass(exc_type, (SafetyError, MountFault)):
                self.emergency_stop(f"{exc_type.__name__} in the controlling program")
        finally:
            self.close()

    # ------------------------------------------------------------------ properties
    @property
    def state(self) -> MountState:
        """Current driver state."""
        return self._state

    @property
    def slew_rate(self) -> float:
        """Slew rate used for path checks and leapfrog planning, rad/s."""
        return math.radians(self._slew_rate_override or self.caps.slew_rate_deg_s)

    @property
    def tracking_mode(self) -> str:
        """'sidereal', 'lunar', 'solar', 'off', or 'custom' while rate offsets are in force."""
        return "custom" if self._rates != (0.0, 0.0) else self._tracking

    @property
    def drive(self) -> str:
        """The drive mode under any offsets: 'sidereal', 'lunar', 'solar' or 'off'."""
        return self._tracking

    @property
    def rates(self) -> tuple[float, float]:
        """The rate offsets (d(RA)/dt, d(Dec)/dt) rad/s last commanded, as encoded on the wire; (0, 0) when none."""
        return self._rates

    def _set_state(self, s: MountState) -> None:
        if s != self._state:
            log.info("state %s -> %s", self._state.value, s.value)
            self._state = s

    def _rest_state(self) -> MountState:
        return MountState.TRACKING if self.tracking_mode != "off" else MountState.IDLE

    # ------------------------------------------------------------------ connection
    def connect(self) -> Pointing:
        """Open the port, identify the model, set precision and elevation limits; returns the position."""
        with self._op:
            self.transport.open()
            self.site.last(self.clock.now())            # anchor the sidereal time before talking
            if self.model == "auto":
                try:
                    name = self.proto.product_name(timeout_s=min(1.0, self.transport.timeout_s))
                    self.caps = capabilities(name)
                except (TransportError, ValueError) as e:
                    log.warning("model not identified (%s); using the common LX200 subset", e)
                    self.caps = capabilities("generic-lx200")
                self.proto.caps = self.caps
            log.info("mount model %s (%s)", self.caps.model, self.caps.description)
            if self.safety.sun_exclusion_off:
                log.error("SUN EXCLUSION CONE %.1f DEG (station opt-out sun_exclusion_off)",
                          math.degrees(self.safety.sun_exclusion))
            self._cmd("set precision", self.proto.set_precision, self.want_high_precision, retry_ok=False)
            self._cmd("elevation limits", self.proto.set_elevation_limits,
                      math.degrees(self.safety.min_elevation), 90.0)
            hz = self._cmd("tracking rate", self.proto.tracking_rate_hz)
            self._tracking = "off" if hz == 0 else {60.0: "solar", 57.9: "lunar"}.get(round(hz, 1), "sidereal")
            if self.caps.custom_rates and self._tracking != "off":
                try:                                    # unknown offsets from an earlier session: zero them
                    self._cmd("zero rate offsets", self.proto.set_rates, 0.0, 0.0)
                except MountRefused as e:               # e.g. parked: the controller holds no offsets
                    log.info("rate offsets not zeroed at connect (%s)", e)
            self._rates = (0.0, 0.0)
            moving = self._cmd("slew progress", self.proto.slewing)
            self._set_state(MountState.SLEWING if moving else self._rest_state())
        if self.watchdog_s:
            self._start_watchdog()
        return self.where_am_i()

    def close(self) -> None:
        """Stop the watchdog and close the port (the mount is left as it is)."""
        self._wd_stop.set()
        if self._wd_thread is not None:
            self._wd_thread.join(timeout=2.0)
        self.transport.close()

    # ------------------------------------------------------------------ error accounting
    def _cmd(self, what: str, fn, *args, retry_ok: bool = True):
        """Run one protocol call; count consecutive errors; FAULT after ``max_errors`` or a lost link."""
        while True:
            try:
                r = fn(*args)
                self._errors = 0
                return r
            except Disconnected as e:
                self._fault(f"serial link lost during {what}: {e}", link_lost=True)
            except (TransportError, ProtocolError) as e:
                self._errors += 1
                log.warning("protocol error %d/%d during %s: %s", self._errors, self.max_errors, what, e)
                if self._errors >= self.max_errors:
                    self._fault(f"{self._errors} consecutive protocol errors (last during {what}: {e})")
                if not retry_ok:
                    raise

    def _fault(self, reason: str, link_lost: bool = False):
        was = self._state
        if link_lost:
            try:
                self.transport.close()
                self.transport.open()
            except MountError:
                pass
        moving = was in (MountState.SLEWING, MountState.PARKING, MountState.TRACKING)
        self._set_state(MountState.FAULT)
        tail = self._stop_attempt(moving)
        self.fault_reason = f"mount FAULT (was {was.value}): {reason}; {tail}"
        log.error(self.fault_reason)
        raise MountFault(self.fault_reason)

    def _stop_attempt(self, moving: bool = True) -> str:
        """Send ``:Q#`` and zero the rate offsets, without retries or fault accounting; say what got through."""
        stop_sent = confirmed = False
        why = ""
        if not self.transport.is_open:
            try:
                self.transport.open()
            except MountError as e:
                why = f" ({e})"
        if self.transport.is_open:
            try:
                self.proto.stop()
                stop_sent = True
            except (MountError, OSError) as e:
                why = f" ({e})"
        rates_tail = ""
        if stop_sent and self.caps.custom_rates and self._rates != (0.0, 0.0):
            try:
                self.proto.set_rates(0.0, 0.0)
                self._rates = (0.0, 0.0)
                rates_tail = "; rate offsets zeroed"
            except (MountError, OSError) as e:
                rates_tail = f"; THE RATE OFFSETS COULD NOT BE ZEROED ({e}): THE MOUNT MAY STILL BE MOVING AT THEM"
        elif self._rates != (0.0, 0.0):
            rates_tail = "; the rate offsets could not be zeroed"
        if stop_sent:
            try:
                confirmed = not self.proto.slewing()
            except (MountError, OSError):
                pass
        if confirmed:
            return "stop (:Q#) sent; the mount reports it is not slewing" + rates_tail
        if stop_sent:
            return "stop (:Q#) sent but not confirmed: THE MOUNT MAY STILL BE MOVING" + rates_tail
        if moving or self._rates != (0.0, 0.0):
            return f"the stop command could not be sent{why}: THE MOUNT MAY STILL BE MOVING"
        return f"the stop command could not be sent{why} (the mount was not slewing)"

    def emergency_stop(self, reason: str) -> str:
        """Best-effort stop for interruptions and unexpected errors: ``:Q#``, zero offsets, confirm.
        Never raises; logs and returns a sentence that says plainly what got through."""
        got = self._op.acquire(timeout=2.0)
        try:
            moving = self._state in (MountState.SLEWING, MountState.PARKING, MountState.TRACKING)
            tail = self._stop_attempt(moving)
            if "not slewing" in tail and self._state in (MountState.SLEWING, MountState.PARKING):
                self._set_state(self._rest_state())
                self._target = None
        except Exception as e:                          # noqa: BLE001 - this path must not raise
            tail = f"the stop attempt failed ({e!r}): THE MOUNT MAY STILL BE MOVING"
        finally:
            if got:
                self._op.release()
        log.error("%s: %s", reason, tail)
        return tail

    def clear_fault(self) -> Pointing:
        """Operator action: reconnect if needed, check the link with a position read, leave FAULT."""
        with self._op:
            if self._state != MountState.FAULT:
                return self.where_am_i()
            if not self.transport.is_open:
                self.transport.open()
            self._errors = 0
            ra = self.proto.get_ra()
            dec = self.proto.get_dec()
            moving = self.proto.slewing()
            log.warning("fault cleared by operator (was: %s)", self.fault_reason)
            self.fault_reason = None
            self._set_state(MountState.SLEWING if moving else self._rest_state())
            return self._pointing(ra, dec)

    # ------------------------------------------------------------------ guards
    def _guard(self, override_sun: bool = False, motion: bool = True) -> None:
        if self._state == MountState.FAULT:
            raise SafetyError("fault", f"{self.fault_reason}; call clear_fault() after checking the mount")
        if self.watchdog_tripped:
            raise SafetyError("watchdog", "the controller's heartbeat stopped and the watchdog parked the "
                                          "mount; resume heartbeats and unpark")
        if self._state in (MountState.PARKED, MountState.PARKING):
            raise SafetyError("parked", f"the mount is {self._state.value}; unpark first")
        if motion:
            self.safety.check_motion(self.clock.now(), override_sun)

    def motion_model(self, ra0: float, dec0: float, t0: float, drive: str | None = None, rates=None):
        """``(fn, speed)``: where the mount points at times t >= t0 from JNow (ra0, dec0) with the given
        drive ('sidereal', 'lunar', 'solar', 'off'; default the one in force) and rate offsets
        (default those in force), and a bound on its angular speed against the stars (rad/s)."""
        drive = self._tracking if drive is None else drive
        r_ra, r_dec = self._rates if rates is None else rates
        if drive == "off":                              # fixed in hour angle: the sky turns under it
            return (lambda t: (ra0 + SIDEREAL_RATE * (np.asarray(t) - t0), np.full(np.shape(t), dec0)),
                    SIDEREAL_RATE)
        d_ra = SIDEREAL_RATE - DRIVE_RATES[drive] + r_ra

        def fn(t):
            dt = np.asarray(t) - t0
            return ra0 + d_ra * dt, np.clip(dec0 + r_dec * dt, -math.pi / 2, math.pi / 2)
        return fn, abs(d_ra) + abs(r_dec)

    def _check_swept(self, ra0, dec0, t0, what: str, drive=None, rates=None, span_s=None) -> None:
        fn, speed = self.motion_model(ra0, dec0, t0, drive, rates)
        self.safety.check_swept(fn, t0, self.lookahead_s if span_s is None else span_s, speed, what)

    # ------------------------------------------------------------------ position
    def _pointing(self, ra: float, dec: float, warnings=()) -> Pointing:
        t = self.clock.now()
        az, el = self.site.jnow_to_altaz(ra, dec, t)
        return Pointing(t, ra, dec, float(az), float(el), self._state, tuple(warnings))

    def where_am_i(self) -> Pointing:
        """Read the position (``:GR#``/``:GD#``): JNow RA/Dec and az/el."""
        with self._op:
            ra = self._cmd("read RA", self.proto.get_ra)
            dec = self._cmd("read Dec", self.proto.get_dec)
            return self._pointing(ra, dec)

    def check_sky(self, override_sun: bool = False, lookahead_s: float | None = None) -> Pointing:
        """Re-check the commanded motion from where the mount points now, over the look-ahead (the sky
        moves under a still or tracking mount: the Sun rises, a target sets). Call it more often than
        ``lookahead_s``. Without ``override_sun``, from ``dawn_lead_s`` before sunrise the mount is
        secured for the day (:meth:`secure`). When the look-ahead would cross the Sun cone or the
        horizon: zero the offsets, then turn the drive off, then move to a resting pointing clear of
        the Sun's path, whichever first makes the look-ahead safe; then raise the
        :class:`SafetyError` naming the rule and what was done."""
        with self._op:
            p = self.where_am_i()
            if self._state in (MountState.PARKED, MountState.PARKING, MountState.FAULT, MountState.SLEWING):
                return p                                 # a slew's path was checked when it was commanded
            if not override_sun:
                rise = self.safety.sun_rises_within(p.t_unix, self.dawn_lead_s)
                if rise is not None:
                    when = "is up" if rise == 0 else f"rises within {rise / 60.0:.1f} min"
                    log.error("the Sun %s: securing the mount for the day", when)
                    how = self.secure(f"the Sun {when}")
                    raise SafetyError("sun_up", f"the Sun {when}; {how}")
            try:
                self.safety.check_target(p.ra, p.dec, p.t_unix, warn=False, label="the pointing")
                self._check_swept(p.ra, p.dec, p.t_unix, f"the current motion ({self.tracking_mode})",
                                  span_s=lookahead_s)
            except SafetyError as e:
                log.error("pointing no longer allowed (%s): making the mount safe", e)
                how = self._make_safe(p, lookahead_s)
                raise SafetyError(e.rule, f"{str(e).split(': ', 1)[1]}; {how}") from None
            return p

    def _make_safe(self, p: Pointing, lookahead_s=None) -> str:
        """Escalate until the look-ahead from ``p`` is safe: offsets off, drive off, resting pointing."""
        self._cmd("stop", self.proto.stop)
        done = []

        def safe_now(motion: str) -> bool:
            """True (and the state set) when the pointing, moving as ``motion``, is clear for the look-ahead."""
            try:
                self.safety.check_target(p.ra, p.dec, p.t_unix, warn=False)
                self._check_swept(p.ra, p.dec, p.t_unix, motion, span_s=lookahead_s)
            except SafetyError:
                return False
            self._set_state(self._rest_state())
            return True

        if self._rates != (0.0, 0.0):
            self._zero_rates()
            done.append("rate offsets zeroed")
            if safe_now("tracking"):
                return "; ".join(done)
        if self._tracking != "off" and self.caps.tracking_off:
            self._cmd("tracking off", self.proto.tracking, False)
            self._tracking = "off"
            done.append("drive turned off")
            if safe_now("resting"):
                return "; ".join(done)
        done.append(self.secure("the look-ahead crosses a rule"))
        return "; ".join(done)

    # ------------------------------------------------------------------ securing (dawn)
    def rest_is_clear(self, az: float, el: float, t0: float) -> float:
        """Clearance (rad) of a resting pointing (az, el fixed, drive off) from the Sun's path over the
        next ``rest_span_s``, minus the cone: > 0 means the Sun's path misses it by that much."""
        ha, dec = altaz_to_hadec(az, el, self.site.lat)
        return float(self.safety.rest_sun_clearance(ha, dec, t0, self.rest_span_s)[0]) - self.safety.sun_exclusion

    def secure(self, reason: str = "securing the mount") -> str:
        """The dawn procedure: leave the mount at rest where the Sun's path misses it for ``rest_span_s``.

        Parks where the park position (``park_altaz_deg``) is clear of the Sun's path for that long
        (a zenith park in the tropics is not) and the way there clear of the cone; else slews to
        the resting pointing with the largest clearance whose slew path is clear and turns the drive
        off; a model that can do neither with a known-safe result is parked with a loud warning
        (park position unknown), or raises SafetyError ``no_safe_rest``. Exempt from ``sun_up``.
        Returns what was done, in words."""
        with self._op:
            if self._state == MountState.FAULT:
                raise SafetyError("fault", f"{self.fault_reason}; call clear_fault() after checking the mount")
            if self._state in (MountState.PARKED, MountState.PARKING):
                if self._state == MountState.PARKING:
                    self.wait_for_slew()
                return "the mount is parked"
            self._cmd("stop", self.proto.stop)
            if self._rates != (0.0, 0.0):
                self._zero_rates()
            self._set_state(self._rest_state())
            p = self.where_am_i()
            t = p.t_unix
            start = (p.ra, p.dec)
            cone = self.safety.sun_exclusion
            lim_now = float(self.safety.elevation_limit(p.az))
            path_horizon = p.el >= lim_now
            if self.caps.park and self.park_altaz is not None:
                paz, pel = self.park_altaz
                clear = self.rest_is_clear(paz, pel, t)
                if clear > self.safety.rest_margin:
                    pra, pdec = self.site.altaz_to_jnow(paz, pel, t)
                    try:
                        self.safety.check_path(start, (float(pra), float(pdec)), t, self.slew_rate,
                                               self.caps.mount_type,
                                               horizon=path_horizon and pel >= self.safety.elevation_limit(paz))
                        self._park_now()
                        msg = (f"{reason}: parked at az {math.degrees(paz):.1f} deg, el {math.degrees(pel):.1f} deg; "
                               f"the Sun's path misses it by {math.degrees(clear + cone):.1f} deg over the next "
                               f"{self.rest_span_s / 3600:.0f} h")
                        log.warning(msg)
                        return msg
                    except SafetyError as e:
                        log.warning("not parking: %s", e)
                else:
                    log.warning("the park position (az %.1f, el %.1f deg) is not safe today: the Sun's path passes "
                                "%.1f deg from it", math.degrees(paz), math.degrees(pel),
                                math.degrees(clear + cone))
            if self.caps.tracking_off:
                A, E, C = self.safety.rest_candidates(t, self.rest_span_s)
                for az, el, c in zip(A, E, C):
                    ra, dec = (float(x) for x in self.site.altaz_to_jnow(az, el, t))
                    dur = self.slew_duration(start, (ra, dec), t)
                    ra, dec = (float(x) for x in self.site.altaz_to_jnow(az, el, t + dur))
                    ra, dec = self.proto.encode_target(ra, dec)
                    try:
                        self.safety.check_path(start, (ra, dec), t, self.slew_rate, self.caps.mount_type,
                                               horizon=path_horizon)
                    except SafetyError:
                        continue
                    self._goto_checked(ra, dec, override_sun=True, securing=True)
                    self.wait_for_slew()
                    self._cmd("tracking off", self.proto.tracking, False)
                    self._tracking = "off"
                    self._set_state(self._rest_state())
                    q = self.where_am_i()
                    msg = (f"{reason}: moved to rest at az {math.degrees(q.az):.1f} deg, el {math.degrees(q.el):.1f} "
                           f"deg with the drive off; the Sun's path misses it by {math.degrees(c):.1f} deg over "
                           f"the next {self.rest_span_s / 3600:.0f} h")
                    log.warning(msg)
                    return msg
            if self.caps.park and self.park_altaz is None:
                self._park_now()
                msg = (f"{reason}: parked; THE PARK POSITION IS NOT KNOWN TO THE DRIVER AND WAS NOT CHECKED "
                       f"against the Sun's path (set park_az_deg / park_el_deg in the station's [mount])")
                log.error(msg)
                return msg
            msg = (f"{reason}: no resting pointing clear of the Sun's path for the next "
                   f"{self.rest_span_s / 3600:.0f} h could be reached (model {self.caps.model}); the mount is "
                   f"stopped at az {math.degrees(p.az):.1f} deg, el {math.degrees(p.el):.1f} deg: SECURE IT BY HAND")
            log.error(msg)
            raise SafetyError("no_safe_rest", msg)

    # ------------------------------------------------------------------ goto
    def goto(self, ra: float, dec: float, frame: str = "icrs", *, wait: bool = True,
             override_sun: bool = False) -> Pointing:
        """Slew to RA/Dec (rad) in ``frame``: 'icrs' (catalogue star), 'gcrs' (topocentric direction in
        GCRS axes, as ``lcsim_core.frames.topocentric`` gives for satellites) or 'jnow'."""
        ra, dec = _check_direction(ra, dec, "ra", "dec")
        t = self.clock.now()
        if frame == "icrs":
            ra, dec = (float(x) for x in icrs_to_jnow(ra, dec, t, self.site))
        elif frame == "gcrs":
            ra, dec = (float(x) for x in gcrs_dir_to_jnow(ra, dec, t))
        elif frame != "jnow":
            raise ValueError(f"frame {frame!r}: expected 'icrs', 'gcrs' or 'jnow'")
        return self.goto_jnow(ra, dec, wait=wait, override_sun=override_sun)

    def goto_altaz(self, az: float, el: float, *, wait: bool = True, override_sun: bool = False) -> Pointing:
        """Slew to azimuth/elevation (rad) as they will be when the slew ends (the mount then tracks)."""
        az, el = _check_direction(az, el, "az", "el")
        cur = self.where_am_i()
        t = self.clock.now()
        ra, dec = self.site.altaz_to_jnow(az, el, t)
        dur = self.slew_duration((cur.ra, cur.dec), (float(ra), float(dec)), t)
        ra, dec = self.site.altaz_to_jnow(az, el, t + dur)
        return self.goto_jnow(float(ra), float(dec), wait=wait, override_sun=override_sun)

    def slew_duration(self, start, end, t_unix: float) -> float:
        """Predicted slew time (sky seconds) from JNow ``start`` to ``end``."""
        ts, _, _ = slew_path(start, end, t_unix, self.site, self.slew_rate, self.caps.mount_type)
        return float(ts[-1] - ts[0])

    def goto_jnow(self, ra: float, dec: float, *, wait: bool = True, override_sun: bool = False) -> Pointing:
        """Slew to JNow RA/Dec (rad) after every safety rule passed; see :meth:`goto`."""
        ra, dec = _check_direction(ra, dec, "ra", "dec")
        with self._op:
            warnings = self._goto_checked(ra, dec, override_sun=override_sun)
        if wait:
            return self.wait_for_slew(warnings=warnings)
        return self._pointing(*self._target, warnings)

    def _goto_checked(self, ra: float, dec: float, *, override_sun: bool, securing: bool = False):
        """Check everything about a goto, then send it. ``securing``: the dawn procedure's own slew
        (exempt from ``sun_up``, as parking is; every other rule holds)."""
        self._guard(override_sun, motion=not securing)
        t = self.clock.now()
        warnings = self.safety.check_target(ra, dec, t)
        ra_w, dec_w = self.proto.encode_target(ra, dec)
        sr, sd = self.proto.target_text(ra, dec)
        label = f"target as encoded for the wire ({sr} {sd})"
        self.safety.check_target(ra_w, dec_w, t, warn=False, label=label)
        cur_ra = self._cmd("read RA", self.proto.get_ra)
        cur_dec = self._cmd("read Dec", self.proto.get_dec)
        t = self.clock.now()
        dur = self.slew_duration((cur_ra, cur_dec), (ra_w, dec_w), t)
        self.safety.check_target(ra_w, dec_w, t + dur, warn=False, label=label + " on arrival")
        self.safety.check_path((cur_ra, cur_dec), (ra_w, dec_w), t, self.slew_rate, self.caps.mount_type)
        if not securing:
            self._check_swept(ra_w, dec_w, t + dur, f"{self._tracking} tracking after the slew", rates=(0.0, 0.0))
        if self._state == MountState.SLEWING or self._cmd("slew progress", self.proto.slewing):
            log.info("aborting the slew in progress before the new goto")
            self._cmd("stop", self.proto.stop)
        if self._rates != (0.0, 0.0):
            self._zero_rates()
        self._cmd("set target", self.proto.set_target, ra_w, dec_w)
        try:
            self._cmd("goto", self.proto.slew)
        except MountRefused as e:
            log.error("goto refused by the controller: %s", e)
            raise
        self._target = (ra_w, dec_w)
        self._set_state(MountState.SLEWING)
        log.info("goto JNow RA %.5f deg Dec %.5f deg (%.1f s predicted)", math.degrees(ra_w),
                 math.degrees(dec_w), dur)
        return warnings

    def wait_for_slew(self, timeout_s: float | None = None, warnings=()) -> Pointing:
        """Poll ``:D#`` until the slew ends; check the arrival; returns the position.

        A slew stopped by another caller (:meth:`stop`) ends the wait without the arrival check.
        A slew still running after ``timeout_s`` (real seconds, default ``slew_timeout_s``)
        is stopped and raises MountFault.
        """
        limit = self.slew_timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + limit
        t_done = None
        while True:
            with self._op:
                if self._state not in (MountState.SLEWING, MountState.PARKING):
                    break                               # stopped from elsewhere
                if not self._cmd("slew progress", self.proto.slewing):
                    t_done = self.clock.now()
                    self._set_state(MountState.PARKED if self._state == MountState.PARKING else self._rest_state())
                    break
                if time.monotonic() > deadline:
                    self._fault(f"slew still running after the {limit:.0f} s slew timeout")
            pause(self.clock, self.poll_s)
        p = self.where_am_i()
        if t_done is not None and self._state != MountState.PARKED and self._target is not None:
            ra_t = self._target[0]
            if self._tracking == "off":                 # the drive is off: the sky moves on after arrival
                ra_t += SIDEREAL_RATE * (p.t_unix - t_done)
            miss = float(separation(p.ra, p.dec, ra_t, self._target[1]))
            if self._state in (MountState.TRACKING, MountState.IDLE) and miss > self.arrival_tolerance:
                raise MountError(f"slew ended {math.degrees(miss) * 3600:.0f} arcsec from the target "
                                 f"(tolerance {math.degrees(self.arrival_tolerance) * 3600:.0f} arcsec)")
        return Pointing(p.t_unix, p.ra, p.dec, p.az, p.el, p.state, tuple(warnings))

    # ------------------------------------------------------------------ other commands
    def sync(self, ra: float, dec: float, frame: str = "icrs") -> Pointing:
        """Tell the controller it points at RA/Dec (``:Sr``/``:Sd`` + ``:CM#``)."""
        ra, dec = _check_direction(ra, dec, "ra", "dec")
        if frame not in ("icrs", "gcrs", "jnow"):
            raise ValueError(f"frame {frame!r}: expected 'icrs', 'gcrs' or 'jnow'")
        with self._op:
            self._guard(motion=False)
            t = self.clock.now()
            if frame == "icrs":
                ra, dec = (float(x) for x in icrs_to_jnow(ra, dec, t, self.site))
            elif frame == "gcrs":
                ra, dec = (float(x) for x in gcrs_dir_to_jnow(ra, dec, t))
            self._cmd("set target", self.proto.set_target, ra, dec)
            msg = self._cmd("sync", self.proto.sync)
            log.info("synced on JNow RA %.5f Dec %.5f deg: %s", math.degrees(ra), math.degrees(dec), msg.strip())
        return self.where_am_i()

    def stop(self) -> None:
        """``:Q#``: abort slews, and zero any rate offsets. Always sent (also in FAULT, best effort)."""
        with self._op:
            if self._state == MountState.FAULT:
                try:
                    self.proto.stop()
                    if self.caps.custom_rates and self._rates != (0.0, 0.0):
                        self.proto.set_rates(0.0, 0.0)
                        self._rates = (0.0, 0.0)
                except MountError as e:
                    log.error("stop in FAULT could not be sent: %s", e)
                    raise
                return
            self._cmd("stop", self.proto.stop)
            if self._rates != (0.0, 0.0):
                self._zero_rates()
            if self._state in (MountState.SLEWING, MountState.TRACKING, MountState.IDLE):
                self._set_state(self._rest_state())

    def _zero_rates(self) -> None:
        if not self.caps.custom_rates:
            self._rates = (0.0, 0.0)
            return
        self._cmd("zero rate offsets", self.proto.set_rates, 0.0, 0.0)
        self._rates = (0.0, 0.0)

    def set_tracking(self, mode: str, *, override_sun: bool = False) -> None:
        """Drive 'sidereal', 'lunar', 'solar' or 'off' (off needs a model that can); zeroes any rate
        offsets first. A drive mode is motion: its look-ahead from the current pointing must pass
        the Sun cone and the horizon. Turning the drive off is not checked here (it stops the
        motion; the Sun's approach to a resting pointing is :meth:`check_sky`'s and :meth:`secure`'s)."""
        if mode not in DRIVE_RATES:
            raise ValueError(f"tracking mode {mode!r}: expected one of {', '.join(DRIVE_RATES)}")
        with self._op:
            self._guard(override_sun, motion=(mode != "off"))
            if mode == "off" and not self.caps.tracking_off:
                raise MountRefused(f"mount model {self.caps.model!r} has no command to turn tracking off")
            if mode != "off" and self._state != MountState.SLEWING:
                p = self.where_am_i()
                self._check_swept(p.ra, p.dec, p.t_unix, f"{mode} tracking", drive=mode, rates=(0.0, 0.0))
            if self._rates != (0.0, 0.0):
                self._zero_rates()
            if mode == "off":
                self._cmd("tracking off", self.proto.tracking, False)
            else:
                self._cmd("tracking mode", self.proto.set_tracking_mode, mode)
                if self.caps.tracking_on:
                    self._cmd("tracking on", self.proto.tracking, True)
            self._tracking = mode
            if self._state in (MountState.IDLE, MountState.TRACKING):
                self._set_state(self._rest_state())

    def set_rates(self, ra_rate: float, dec_rate: float, *, lookahead_s: float = 30.0,
                  override_sun: bool = False) -> None:
        """Track at JNow rate offsets d(RA)/dt, d(Dec)/dt (rad/s) where the model offers custom rates.

        The whole swept path the rates (as encoded on the wire) lead to over
        max(``lookahead_s``, the driver's ``lookahead_s``) must stay out of the Sun cone and above
        the horizon, the Sun moving as it does. A refusal leaves the offsets as they were.
        """
        with self._op:
            self._guard(override_sun)
            if not self.caps.custom_rates:
                raise MountRefused(f"mount model {self.caps.model!r} has no custom tracking rates")
            q_ra, q_dec = self.proto.encode_rates(float(ra_rate), float(dec_rate))
            drive = "sidereal" if self._tracking == "off" else self._tracking
            ra = self._cmd("read RA", self.proto.get_ra)
            dec = self._cmd("read Dec", self.proto.get_dec)
            t = self.clock.now()
            self.safety.check_target(ra, dec, t, warn=False, label="the pointing")
            self._check_swept(ra, dec, t, f"tracking at offsets ({math.degrees(q_ra):.4f}, "
                              f"{math.degrees(q_dec):.4f}) deg/s", drive=drive, rates=(q_ra, q_dec),
                              span_s=max(float(lookahead_s), self.lookahead_s))
            if self._tracking == "off":
                self._cmd("tracking mode", self.proto.set_tracking_mode, drive)
                if self.caps.tracking_on:
                    self._cmd("tracking on", self.proto.tracking, True)
                self._tracking = drive
            try:
                self._cmd("rates", self.proto.set_rates, q_ra, q_dec)
            except MountRefused:
                self._zero_rates()                      # one axis may have been taken: none in force
                raise
            self._rates = (q_ra, q_dec)
            if self._state == MountState.IDLE:
                self._set_state(MountState.TRACKING)

    def clear_rates(self) -> None:
        """Zero the rate offsets (back to the drive's own rate). Allowed with the Sun up and in any state
        but FAULT: it reduces the motion."""
        with self._op:
            if self._rates != (0.0, 0.0):
                self._zero_rates()
            if self._state in (MountState.IDLE, MountState.TRACKING):
                self._set_state(self._rest_state())

    def _park_now(self, wait: bool = True) -> None:
        """Stop, zero the offsets and send park (the caller holds ``_op``); ``wait``: until it arrives."""
        self._cmd("stop", self.proto.stop)
        if self._rates != (0.0, 0.0):
            self._zero_rates()
        self._cmd("park", self.proto.park)
        self._target = None
        self._set_state(MountState.PARKING)
        if wait:
            self.wait_for_slew()

    def park(self, *, wait: bool = True) -> Pointing | None:
        """``:hP#``: slew to the park position and stop. Exempt from the Sun-up rule (parking is the
        safe direction); refused in FAULT, and (where the park position is known) when the way
        there crosses the Sun cone."""
        with self._op:
            if self._state == MountState.FAULT:
                raise SafetyError("fault", f"{self.fault_reason}; call clear_fault() after checking the mount")
            if self._state == MountState.PARKED:
                return self.where_am_i()
            if self.park_altaz is not None and self._state != MountState.PARKING:
                p = self.where_am_i()
                pra, pdec = self.site.altaz_to_jnow(*self.park_altaz, p.t_unix)
                self.safety.check_path((p.ra, p.dec), (float(pra), float(pdec)), p.t_unix, self.slew_rate,
                                       self.caps.mount_type, horizon=False)
            self._cmd("stop", self.proto.stop)
            if self._rates != (0.0, 0.0):
                self._zero_rates()
            self._cmd("park", self.proto.park)
            self._target = None
            self._set_state(MountState.PARKING)
        return self.wait_for_slew() if wait else None

    def unpark(self, *, override_sun: bool = False, assume_parked: bool = False) -> Pointing:
        """Leave PARKED (model's unpark command where it has one); clears a watchdog trip when heartbeats are back.

        The unpark command starts the sidereal drive, so it is motion: refused while the Sun is
        up (rule ``sun_up``) unless ``override_sun``, and its look-ahead from the park position
        must pass the Sun cone and the horizon. ``assume_parked``: send the unpark command even
        though this session did not park the mount (LX200 has no "are you parked" query: a new
        session after ``lcsim mount park`` cannot know)."""
        with self._op:
            if self._state == MountState.FAULT:
                raise SafetyError("fault", f"{self.fault_reason}; call clear_fault() after checking the mount")
            if self.watchdog_tripped and self.watchdog_s and time.monotonic() - self._last_beat > self.watchdog_s:
                raise SafetyError("watchdog", "no heartbeat from the controller; cannot unpark")
            if self._state not in (MountState.PARKED, MountState.PARKING) and not assume_parked:
                self.watchdog_tripped = False
                return self.where_am_i()
            if self.caps.unpark is not None:
                self.safety.check_motion(self.clock.now(), override_sun)
                p = self.where_am_i()
                self._check_swept(p.ra, p.dec, p.t_unix, "sidereal tracking from the park position",
                                  drive="sidereal", rates=(0.0, 0.0))
            self.watchdog_tripped = False
            self._cmd("unpark", self.proto.unpark)
            self._tracking = "sidereal" if self.caps.unpark else self._tracking
            self._rates = (0.0, 0.0)
            self._set_state(self._rest_state())
        return self.where_am_i()

    # ------------------------------------------------------------------ watchdog
    def heartbeat(self) -> None:
        """Called by the controller at least every ``watchdog_s`` real seconds."""
        self._last_beat = time.monotonic()

    def _start_watchdog(self) -> None:
        self._last_beat = time.monotonic()
        self._wd_stop.clear()
        self._wd_thread = threading.Thread(target=self._watch, name="mount-watchdog", daemon=True)
        self._wd_thread.start()

    def _watch(self) -> None:
        period = min(0.05, self.watchdog_s / 4.0)
        while not self._wd_stop.wait(period):
            if self.watchdog_tripped or time.monotonic() - self._last_beat <= self.watchdog_s:
                continue
            if self._state in (MountState.PARKED, MountState.PARKING):
                continue
            self.watchdog_tripped = True
            log.error("no heartbeat for %.1f s: watchdog stops and parks the mount", self.watchdog_s)
            try:
                with self._op:
                    if self._state == MountState.FAULT:
                        self.proto.stop()
                        continue
                    self._park_now(wait=False)
                self.wait_for_slew()                 # outside the lock: a heartbeat may read meanwhile
            except MountError as e:
                log.error("watchdog could not park the mount: %s", e)
