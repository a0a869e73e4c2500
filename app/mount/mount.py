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

from app.mount.capabilities import Capabilities, capabilities
from app.mount.clock import SystemClock
from app.mount.coords import SIDEREAL_RATE, gcrs_dir_to_jnow, icrs_to_jnow, separation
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
    timeout, poll interval and watchdog in real seconds.
    """

    def __init__(self, transport: Transport, safety: SafetyPolicy, *, model: str = "auto", clock=None,
                 max_errors: int = 3, slew_timeout_s: float = 300.0, poll_s: float = 0.05,
                 arrival_tolerance_deg: float = 0.05, watchdog_s: float | None = None,
                 high_precision: bool = True, slew_rate_deg_s: float | None = None):
        self.transport, self.safety, self.site = transport, safety, safety.site
        self.clock = clock or SystemClock()
        if int(max_errors) < 1:
            raise ValueError(f"max_errors must be >= 1, got {max_errors}")
        self.model = model
        self.max_errors, self.slew_timeout_s, self.poll_s = int(max_errors), slew_timeout_s, poll_s
        self.arrival_tolerance = math.radians(arrival_tolerance_deg)
        self.want_high_precision = high_precision
        self._slew_rate_override = slew_rate_deg_s
        self.caps: Capabilities = capabilities("generic-lx200" if model == "auto" else model)
        self.proto = LX200(transport, self.caps)
        self._state = MountState.IDLE
        self._tracking = "sidereal"
        self._rates = (0.0, 0.0)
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
        """Mount for a :class:`station_config.Station`: its [mount] serial settings and model, its safety rules."""
        m = station.mount
        if m is None:
            from lcsim_core.errors import InputError
            raise InputError(f"station {station.name!r} has no [mount] section", source=station.source,
                             field="mount")
        kw.setdefault("model", m.model)
        kw.setdefault("slew_rate_deg_s", m.slew_rate_deg_s)
        return cls(Transport.from_station(m, port), SafetyPolicy.from_station(station), **kw)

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
        """'sidereal', 'lunar', 'solar', 'off' or 'custom'."""
        return self._tracking

    @property
    def rates(self) -> tuple[float, float]:
        """The custom JNow rates (d(RA)/dt, d(Dec)/dt) rad/s in force; (0, 0) unless tracking is 'custom'."""
        return self._rates if self._tracking == "custom" else (0.0, 0.0)

    def _set_state(self, s: MountState) -> None:
        if s != self._state:
            log.info("state %s -> %s", self._state.value, s.value)
            self._state = s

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
            self._cmd("set precision", self.proto.set_precision, self.want_high_precision, retry_ok=False)
            self._cmd("elevation limits", self.proto.set_elevation_limits,
                      math.degrees(self.safety.min_elevation), 90.0)
            hz = self._cmd("tracking rate", self.proto.tracking_rate_hz)
            self._tracking = "off" if hz == 0 else {60.0: "solar", 57.9: "lunar"}.get(round(hz, 1), "sidereal")
            moving = self._cmd("slew progress", self.proto.slewing)
            self._set_state(MountState.SLEWING if moving else
                            MountState.TRACKING if self._tracking != "off" else MountState.IDLE)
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
        stop_sent = False
        if link_lost:
            try:
                self.transport.close()
                self.transport.open()
            except MountError:
                pass
        confirmed = False
        if self.transport.is_open:
            try:
                self.proto.stop()
                stop_sent = True
                confirmed = not self.proto.slewing()
            except MountError:
                pass
        self._set_state(MountState.FAULT)
        moving = was in (MountState.SLEWING, MountState.PARKING, MountState.TRACKING)
        if confirmed:
            tail = "stop (:Q#) sent; the mount reports it is not slewing"
        elif stop_sent:
            tail = "stop (:Q#) sent but not confirmed: THE MOUNT MAY STILL BE MOVING"
        else:
            tail = ("the stop command could not be sent: THE MOUNT MAY STILL BE MOVING"
                    if moving else "the stop command could not be sent (the mount was not slewing)")
        self.fault_reason = f"mount FAULT (was {was.value}): {reason}; {tail}"
        log.error(self.fault_reason)
        raise MountFault(self.fault_reason)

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
            self._set_state(MountState.SLEWING if moving else
                            MountState.TRACKING if self._tracking != "off" else MountState.IDLE)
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

    def check_sky(self, override_sun: bool = False) -> Pointing:
        """Re-check where the mount points now against the sky rules (the sky moves under a still or
        tracking mount: the Sun rises, a target sets). On a violation: stop, turn the drive off where
        the model can, and raise the :class:`SafetyError` naming the rule."""
        with self._op:
            p = self.where_am_i()
            if self._state in (MountState.PARKED, MountState.PARKING, MountState.FAULT):
                return p
            try:
                self.safety.check_motion(p.t_unix, override_sun)
                self.safety.check_target(p.ra, p.dec, p.t_unix, warn=False)
            except SafetyError as e:
                log.error("pointing no longer allowed (%s): stopping the mount", e)
                self._cmd("stop", self.proto.stop)
                self.clear_rates()
                if self.caps.tracking_off:
                    self._cmd("tracking off", self.proto.tracking, False)
                    self._tracking = "off"
                self._set_state(MountState.IDLE if self._tracking == "off" else MountState.TRACKING)
                raise
            return p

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
            self._guard(override_sun)
            t = self.clock.now()
            warnings = self.safety.check_target(ra, dec, t)
            cur_ra = self._cmd("read RA", self.proto.get_ra)
            cur_dec = self._cmd("read Dec", self.proto.get_dec)
            t = self.clock.now()
            dur = self.slew_duration((cur_ra, cur_dec), (ra, dec), t)
            self.safety.check_target(ra, dec, t + dur)
            self.safety.check_path((cur_ra, cur_dec), (ra, dec), t, self.slew_rate, self.caps.mount_type)
            if self._state == MountState.SLEWING or self._cmd("slew progress", self.proto.slewing):
                log.info("aborting the slew in progress before the new goto")
                self._cmd("stop", self.proto.stop)
            self._cmd("set target", self.proto.set_target, ra, dec)
            try:
                self._cmd("goto", self.proto.slew)
            except MountRefused as e:
                log.error("goto refused by the controller: %s", e)
                raise
            self._target = (ra, dec)
            if self._tracking == "custom":
                self._tracking = "sidereal"             # :MS# clears rate offsets on the controllers we know
            self._set_state(MountState.SLEWING)
            log.info("goto JNow RA %.5f deg Dec %.5f deg (%.1f s predicted)", math.degrees(ra),
                     math.degrees(dec), dur)
        if wait:
            return self.wait_for_slew(warnings=warnings)
        return self._pointing(ra, dec, warnings)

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
                    self._set_state(MountState.PARKED if self._state == MountState.PARKING else
                                    MountState.TRACKING if self._tracking != "off" else MountState.IDLE)
                    break
                if time.monotonic() > deadline:
                    self._fault(f"slew still running after the {limit:.0f} s slew timeout")
            time.sleep(self.poll_s)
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
        """``:Q#``: abort slews. Always sent (also in FAULT, best effort)."""
        with self._op:
            if self._state == MountState.FAULT:
                try:
                    self.proto.stop()
                except MountError as e:
                    log.error("stop in FAULT could not be sent: %s", e)
                    raise
                return
            self._cmd("stop", self.proto.stop)
            if self._state == MountState.SLEWING:
                self._set_state(MountState.TRACKING if self._tracking != "off" else MountState.IDLE)

    def set_tracking(self, mode: str, *, override_sun: bool = False) -> None:
        """Tracking 'sidereal', 'lunar', 'solar' or 'off' (off needs a model that can)."""
        with self._op:
            self._guard(override_sun, motion=(mode != "off"))
            if mode == "off":
                self._cmd("tracking off", self.proto.tracking, False)
            else:
                self._cmd("tracking mode", self.proto.set_tracking_mode, mode)
                if self.caps.tracking_on:
                    self._cmd("tracking on", self.proto.tracking, True)
            self._tracking = mode
            if self._state in (MountState.IDLE, MountState.TRACKING):
                self._set_state(MountState.IDLE if mode == "off" else MountState.TRACKING)

    def set_rates(self, ra_rate: float, dec_rate: float, *, lookahead_s: float = 30.0,
                  override_sun: bool = False) -> None:
        """Track at JNow rates d(RA)/dt, d(Dec)/dt (rad/s) where the model offers custom rates.

        The position the rates lead to ``lookahead_s`` ahead must pass the target rules.
        """
        with self._op:
            self._guard(override_sun)
            if not self.caps.custom_rates:
                raise MountRefused(f"mount model {self.caps.model!r} has no custom tracking rates")
            ra = self._cmd("read RA", self.proto.get_ra)
            dec = self._cmd("read Dec", self.proto.get_dec)
            t = self.clock.now()
            self.safety.check_target(ra + ra_rate * lookahead_s,
                                     max(-math.pi / 2, min(math.pi / 2, dec + dec_rate * lookahead_s)),
                                     t + lookahead_s)
            self._cmd("rates", self.proto.set_rates, ra_rate, dec_rate)
            self._tracking = "custom"
            self._rates = (float(ra_rate), float(dec_rate))
            if self._state == MountState.IDLE:
                self._set_state(MountState.TRACKING)

    def clear_rates(self) -> None:
        """Back from custom rates to plain sidereal tracking (zero offsets). Allowed with the Sun up:
        it reduces the motion to the stars' own."""
        with self._op:
            if self._tracking != "custom":
                return
            self._cmd("rates", self.proto.set_rates, 0.0, 0.0)
            self._tracking = "sidereal"

    def park(self, *, wait: bool = True) -> Pointing | None:
        """``:hP#``: slew to the park position and stop. Exempt from the Sun-up rule (parking is the
        safe direction); refused in FAULT."""
        with self._op:
            if self._state == MountState.FAULT:
                raise SafetyError("fault", f"{self.fault_reason}; call clear_fault() after checking the mount")
            if self._state == MountState.PARKED:
                return self.where_am_i()
            self._cmd("stop", self.proto.stop)
            self._cmd("park", self.proto.park)
            self._target = None
            self._set_state(MountState.PARKING)
        return self.wait_for_slew() if wait else None

    def unpark(self, *, override_sun: bool = False) -> Pointing:
        """Leave PARKED (model's unpark command where it has one); clears a watchdog trip when heartbeats are back.

        The unpark command starts the sidereal drive, so it is motion: refused while the Sun is
        up (rule ``sun_up``) unless ``override_sun``."""
        with self._op:
            if self._state == MountState.FAULT:
                raise SafetyError("fault", f"{self.fault_reason}; call clear_fault() after checking the mount")
            if self.watchdog_tripped and self.watchdog_s and time.monotonic() - self._last_beat > self.watchdog_s:
                raise SafetyError("watchdog", "no heartbeat from the controller; cannot unpark")
            if self._state not in (MountState.PARKED, MountState.PARKING):
                self.watchdog_tripped = False
                return self.where_am_i()
            if self.caps.unpark is not None:
                self.safety.check_motion(self.clock.now(), override_sun)
            self.watchdog_tripped = False
            self._cmd("unpark", self.proto.unpark)
            self._tracking = "sidereal" if self.caps.unpark else self._tracking
            self._set_state(MountState.TRACKING if self._tracking != "off" else MountState.IDLE)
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
                    self._cmd("stop", self.proto.stop)
                    self._cmd("park", self.proto.park)
                    self._target = None
                    self._set_state(MountState.PARKING)
                self.wait_for_slew()
            except MountError as e:
                log.error("watchdog could not park the mount: %s", e)
