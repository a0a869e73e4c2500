"""A mount simulator that speaks the LX200 subset on a pseudo-terminal.

:class:`MountSimulator` opens a pty pair (``os.openpty``), serves the protocol
on the master side in a thread, and exposes the slave's device name
(:attr:`MountSimulator.port`) for the driver to open exactly as it would open
a USB serial adapter. It emulates an equatorial fork mount: both axes (hour
angle and declination) slew at once, each at ``slew_rate_deg_s`` of sky time,
straight from start to target without crossing the anti-meridian (the same
path model :func:`app.mount.safety.slew_path` predicts). After a goto it
settles within ``pointing_error_arcsec`` of the target. It tracks at sidereal,
solar or lunar rate, or not at all, adds ``drift_arcsec_s`` of RA drift while
tracking, honours rate offsets (``:RR``/``:RD``) where its model has them, and
refuses gotos outside its elevation limits (``:Sh``/``:So``) with the LX200
replies 1/2.

Time is the shared clock's sky time, so a :class:`~app.mount.clock.ScaledClock`
makes the simulated mount move ``scale`` times faster than real time.

Faults are injected with :meth:`MountSimulator.inject`: ``"timeout"`` (the
next command is lost: no reply, not executed), ``"garble"`` (executed, reply
replaced by garbage), ``"nak"`` (answered 0x15 busy, not executed), and
:meth:`MountSimulator.disconnect` (the link dies; the mount keeps moving).
Every byte received is kept in :attr:`MountSimulator.rx` with the commands
parsed from it in :attr:`MountSimulator.commands`; the true pointing is
recorded in :attr:`MountSimulator.trajectory` (every physics step of at most
``max_step_s``, the last ``trajectory_len`` of them).

Options: ``park_altaz_deg`` (where ``:hP#`` goes; default the celestial pole);
``sun_limit_deg``, a Sun rule of the simulator's own (``:MS#`` to a target closer
than that to the Sun answers "1Too close to the Sun#"), off by default, because many
real controllers have none and the driver's tests must show the driver is the guard.
:meth:`MountSimulator.open_local` with :class:`app.mount.transport.LocalTransport`
serves the same protocol in-process, without the pty (fast property tests).
"""
from __future__ import annotations

import collections
import logging
import math
import os
import select
import threading
import time
import tty

import numpy as np

from app.mount.capabilities import Capabilities, capabilities
from app.mount.coords import (SIDEREAL_RATE, TWO_PI, Site, altaz_to_hadec, format_ra, parse_dec, parse_ra,
                              wrap_2pi, wrap_pi)
from app.mount.errors import ProtocolError
from app.mount.protocol import SIDEREAL_SECOND, TRACK_HZ

log = logging.getLogger("lcsim.mount.sim")

SOLAR_RATE = TWO_PI / 86400.0
LUNAR_RATE = TWO_PI / 89428.3
_GARBAGE = b"\xa5Z?\x03#"
_FAULTS = ("timeout", "garble", "nak")


class MountSimulator:
    """LX200 mount simulator on a pty (see the module docstring)."""

    def __init__(self, site: Site, clock, *, model: str = "lcsim-sim", slew_rate_deg_s: float | None = None,
                 pointing_error_arcsec: float = 0.5, drift_arcsec_s: float = 0.0,
                 lower_limit_deg: float = 0.0, upper_limit_deg: float = 90.0, high_precision: bool = False,
                 tick_s: float = 0.005, max_step_s: float = 0.1, seed: int = 0,
                 trajectory_len: int = 500_000, park_altaz_deg: tuple[float, float] | None = None,
                 sun_limit_deg: float | None = None):
        self.site, self.clock = site, clock
        try:
            self.caps: Capabilities = capabilities(model)
        except ValueError as e:
            from lcsim_core.errors import InputError
            raise InputError(str(e), field="model") from None
        rate = slew_rate_deg_s if slew_rate_deg_s is not None else self.caps.slew_rate_deg_s
        if not (math.isfinite(rate) and 0 < rate <= 100):
            from lcsim_core.errors import InputError
            raise InputError(f"slew rate {rate!r} deg/s: expected a number in (0, 100] degrees per second",
                             field="slew_rate_deg_s")
        self.slew_rate = math.radians(rate)
        self.pointing_error = math.radians(pointing_error_arcsec / 3600.0)
        self.drift = math.radians(drift_arcsec_s / 3600.0)
        self.lower_limit, self.upper_limit = math.radians(lower_limit_deg), math.radians(upper_limit_deg)
        self.high_precision = high_precision
        self.tick_s, self.max_step_s = tick_s, max_step_s
        self._rng = np.random.default_rng(seed)
        self._lock = threading.RLock()
        if park_altaz_deg is None:                # the celestial pole (a fork mount's usual park)
            pole = math.copysign(math.pi / 2, site.lat_deg if site.lat_deg != 0 else 1.0)
            self.park_hadec = (0.0, pole)
        else:
            h, d = altaz_to_hadec(math.radians(park_altaz_deg[0]), math.radians(park_altaz_deg[1]), site.lat)
            self.park_hadec = (float(h), float(d))
        self.sun_limit = None if sun_limit_deg is None else math.radians(sun_limit_deg)
        self.sun_refusals = 0
        self._sun_key = None
        self._sun_radec = (0.0, 0.0)
        self.ha, self.dec = self.park_hadec
        self.tracking: str | None = "sidereal"
        self._rate_mode = "sidereal"
        self.rate_ra = self.rate_dec = 0.0
        self.target = (0.0, 0.0)
        self.slewing = False
        self.parking = False
        self.parked = False
        self._t = clock.now()
        self.rx = bytearray()
        self.rx_log: list[tuple[float, bytes]] = []
        self.commands: list[tuple[float, str, str | None]] = []
        self.trajectory: collections.deque = collections.deque(maxlen=trajectory_len)
        self._faults: collections.deque = collections.deque()
        self._buf = b""
        self._sink: bytearray | None = None
        self._local = self._local_up = False
        self._master = self._slave = None
        self.port: str | None = None
        self._thread: threading.Thread | None = None
        self._running = False

    # ------------------------------------------------------------------ life cycle
    def start(self) -> str:
        """Open the pty and serve it in a daemon thread; returns the device path of the slave."""
        with self._lock:                         # anchors the sidereal time (astropy) before serving
            self._advance(self.clock.now())
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._running = True
        self._thread = threading.Thread(target=self._serve, name="mount-sim", daemon=True)
        self._thread.start()
        log.info("mount simulator (%s) on %s", self.caps.model, self.port)
        return self.port

    def stop(self) -> None:
        """Stop serving and close the pty."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close_fds()

    def __enter__(self) -> "MountSimulator":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def disconnect(self) -> None:
        """Kill the link (as an unplugged adapter): the driver's next read/write fails; motion goes on."""
        with self._lock:
            self._close_fds()
            self._local_up = False
        log.info("simulated disconnect")

    def _close_fds(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def inject(self, kind: str, count: int = 1) -> None:
        """Queue ``count`` faults of ``kind`` ("timeout", "garble", "nak") for the next commands."""
        if kind not in _FAULTS:
            raise ValueError(f"unknown fault {kind!r}; expected one of {', '.join(_FAULTS)} "
                             f"(or call disconnect())")
        with self._lock:
            self._faults.extend([kind] * int(count))

    # ------------------------------------------------------------------ truth for tests
    def position(self) -> tuple[float, float, float]:
        """(sky time, true JNow RA, true JNow Dec) now."""
        with self._lock:
            self._advance(self.clock.now())
            return self._t, float(wrap_2pi(self.site.last(self._t) - self.ha)), self.dec

    def sent_commands(self, since: int = 0) -> list[str]:
        """Commands received (in order) from index ``since`` on."""
        with self._lock:
            return [c for _, c, _ in self.commands[since:]]

    def trajectory_arrays(self):
        """True pointing history: (t, ra, dec) arrays (sky time, JNow rad)."""
        with self._lock:
            a = np.array(self.trajectory, dtype=float).reshape(-1, 3)
        return a[:, 0], a[:, 1], a[:, 2]

    # ------------------------------------------------------------------ physics
    def _advance(self, now: float) -> None:
        dt = now - self._t
        t_ref, lst_ref = self._t, float(self.site.last(self._t))   # LAST is linear over an advance

        def lst(t):
            return (lst_ref + SIDEREAL_RATE * (t - t_ref)) % TWO_PI
        rec = self.trajectory.append
        while dt > 1e-9:
            h = min(dt, self.max_step_s)
            self._step(self._t + h, h, lst(self._t + h))
            self._t += h
            dt -= h
            if dt > 1e-9:
                rec((self._t, (lst(self._t) - self.ha) % TWO_PI, self.dec))
        rec((self._t, (lst(self._t) - self.ha) % TWO_PI, self.dec))

    def _step(self, t_end: float, h: float, lst_end: float) -> None:
        if self.slewing:
            if self.parking:
                ha_t, dec_t = self.park_hadec
            else:
                ha_t, dec_t = (lst_end - self.target[0] + math.pi) % TWO_PI - math.pi, self.target[1]
            step = self.slew_rate * h
            ha = (self.ha + math.pi) % TWO_PI - math.pi
            dha, ddec = ha_t - ha, dec_t - self.dec
            self.ha = ha + math.copysign(min(abs(dha), step), dha)
            self.dec += math.copysign(min(abs(ddec), step), ddec)
            if abs(dha) <= step and abs(ddec) <= step:
                self.slewing = False
                if self.parking:
                    self.parking, self.parked, self.tracking = False, True, None
                else:
                    e = self._rng.uniform(-1.0, 1.0, 2) * self.pointing_error / math.sqrt(2)
                    self.ha += e[0] / max(math.cos(self.dec), 1e-6)
                    self.dec = max(-math.pi / 2, min(math.pi / 2, self.dec + e[1]))
            return
        if self.parked or self.tracking is None:
            return
        rate = {"sidereal": SIDEREAL_RATE, "solar": SOLAR_RATE, "lunar": LUNAR_RATE}[self.tracking]
        # ha = LST - RA; tracking at `rate` means RA changes at (SIDEREAL_RATE - rate) + offsets.
        self.ha += (rate - self.rate_ra - self.drift) * h
        self.dec = max(-math.pi / 2, min(math.pi / 2, self.dec + self.rate_dec * h))

    # ------------------------------------------------------------------ serving
    def _serve(self) -> None:
        while self._running:
            master = self._master
            if master is None:
                time.sleep(self.tick_s)
                with self._lock:
                    self._advance(self.clock.now())
                continue
            try:
                r, _, _ = select.select([master], [], [], self.tick_s)
                data = os.read(master, 4096) if r else b""
            except (OSError, ValueError):
                data = b""
                if self._master is not None and self._running:
                    time.sleep(self.tick_s)
            with self._lock:
                self._advance(self.clock.now())
                if data:
                    self._receive(data)

    def _receive(self, data: bytes) -> None:
        self.rx += data
        self.rx_log.append((time.monotonic(), bytes(data)))
        self._buf += data
        while self._buf:
            if self._buf[0] == 0x06:            # ACK: alignment query
                self._buf = self._buf[1:]
                self._reply(b"P", "<ACK>")
                continue
            start = self._buf.find(b":")
            if start < 0:
                self._buf = b""
                return
            end = self._buf.find(b"#", start)
            if end < 0:
                self._buf = self._buf[start:]
                return
            cmd = self._buf[start:end + 1].decode("latin-1")
            self._buf = self._buf[end + 1:]
            fault = self._faults.popleft() if self._faults else None
            self.commands.append((self._t, cmd, fault))
            if fault == "timeout":
                continue
            if fault == "nak":
                self._write(b"\x15")
                continue
            reply = self._handle(cmd)
            if fault == "garble":
                reply = _GARBAGE
            if reply:
                self._write(reply)

    def _reply(self, b: bytes, what: str) -> None:
        self.commands.append((self._t, what, None))
        self._write(b)

    def _write(self, b: bytes) -> None:
        if self._sink is not None:
            self._sink += b
            return
        if self._master is None:
            return
        try:
            os.write(self._master, b)
        except OSError:
            pass

    def _handle(self, cmd: str) -> bytes | None:
        body = cmd[1:-1]
        c = self.caps
        now_ra = float(wrap_2pi(self.site.last(self._t) - self.ha))
        if body == "GR":
            return (format_ra(now_ra, self.high_precision) + "#").encode()
        if body == "GD":
            return self._dec_text(self.dec).encode("latin-1")
        if body == "U":
            self.high_precision = not self.high_precision
            return None
        if body.startswith("Sr"):
            try:
                self.target = (parse_ra(body[2:])[0], self.target[1])
                return b"1"
            except ProtocolError:
                return b"0"
        if body.startswith("Sd"):
            try:
                self.target = (self.target[0], parse_dec(body[2:])[0])
                return b"1"
            except ProtocolError:
                return b"0"
        if body == "MS":
            if self.parked:
                return b"1Mount parked#"
            _, el = self.site.jnow_to_altaz(self.target[0], self.target[1], self._t)
            if el < self.lower_limit:
                return b"1Object Below Horizon#"
            if el > self.upper_limit:
                return b"2Object Below Higher#"
            if self.sun_limit is not None and self._sun_sep(*self.target) < self.sun_limit:
                self.sun_refusals += 1
                return b"1Too close to the Sun#"
            self.slewing, self.parking = True, False
            self.rate_ra = self.rate_dec = 0.0
            return b"0"
        if body == "CM":
            self.ha = float(wrap_pi(self.site.last(self._t) - self.target[0]))
            self.dec = self.target[1]
            return b"Coordinates     matched.        #"
        if body in ("Q", "Qe", "Qw", "Qn", "Qs"):
            self.slewing = self.parking = False
            return None
        if body in ("TQ", "TL", "TS"):
            self._rate_mode = {"TQ": "sidereal", "TL": "lunar", "TS": "solar"}[body]
            if self.tracking is not None or c.tracking_on is None:   # selects the rate; starts no drive
                self.tracking = self._rate_mode                      # where the model can switch it off
            return None
        if body == "GT":
            return f"{TRACK_HZ[self.tracking] if self.tracking else 0.0:04.1f}#".encode()
        if c.tracking_on and cmd == c.tracking_on:
            if self.parked:
                return b"0"
            self.tracking = self._rate_mode
            return b"1"
        if c.tracking_off and cmd == c.tracking_off:
            self.tracking = None
            self.rate_ra = self.rate_dec = 0.0
            return b"1"
        if c.custom_rates and body[:2] in ("RR", "RD"):
            try:
                v = float(body[2:])
            except ValueError:
                return b"0"
            rad_s = math.radians(v / (240.0 if body[:2] == "RR" else 3600.0)) / SIDEREAL_SECOND
            if abs(rad_s) > math.radians(c.max_rate_deg_s) or self.parked:
                return b"0"
            if body[:2] == "RR":
                self.rate_ra = rad_s
            else:
                self.rate_dec = rad_s
            if self.tracking is None:
                self.tracking = "sidereal"
            return b"1"
        if body[:2] in ("Sh", "So"):
            try:
                v = math.radians(float(body[2:]))
            except ValueError:
                return b"0"
            if body[:2] == "Sh":
                self.lower_limit = v
            else:
                self.upper_limit = v
            return b"1"
        if body in ("Gh", "Go"):
            v = self.lower_limit if body == "Gh" else self.upper_limit
            return f"{round(math.degrees(v)):+03d}*#".encode()
        if body == "hP" and c.park:
            self.slewing, self.parking = True, True
            self.rate_ra = self.rate_dec = 0.0
            return None
        if c.unpark and cmd == c.unpark:
            self.parked = False
            self.tracking = "sidereal"
            return b"1"
        if body == "D":
            return b"\x7f#" if self.slewing else b"#"
        if body == "GVP":
            return (c.model + "#").encode()
        return None                              # unknown commands get no reply, as on real controllers

    def _sun_sep(self, ra: float, dec: float) -> float:
        """The simulator's own Sun rule (an option, as some controllers have one): astropy's Sun, hourly."""
        key = math.floor(self._t / 3600.0)
        if key != self._sun_key:
            import astropy.units as u
            from astropy.coordinates import TETE, get_sun
            from astropy.time import Time
            tt = Time(key * 3600.0 + 1800.0, format="unix")
            c = get_sun(tt).transform_to(TETE(obstime=tt, location=self.site.location))
            self._sun_key, self._sun_radec = key, (c.ra.to_value(u.rad), c.dec.to_value(u.rad))
        sra, sdec = self._sun_radec
        c = math.sin(dec) * math.sin(sdec) + math.cos(dec) * math.cos(sdec) * math.cos(ra - sra)
        return math.acos(max(-1.0, min(1.0, c)))

    # ------------------------------------------------------------------ in-process link
    def open_local(self) -> None:
        """Serve an in-process link (:class:`app.mount.transport.LocalTransport`) instead of the pty."""
        with self._lock:
            self._advance(self.clock.now())
            self._local = self._local_up = True

    def local_exchange(self, data: bytes) -> bytes:
        """Bytes in, reply bytes out, synchronously (the in-process link). OSError when disconnected."""
        with self._lock:
            if not (self._local and self._local_up):
                raise OSError(5, "simulated link is down")
            self._advance(self.clock.now())
            self._sink = bytearray()
            try:
                self._receive(data)
                return bytes(self._sink)
            finally:
                self._sink = None

    def _dec_text(self, dec: float) -> str:
        deg = math.degrees(dec)
        sign = "-" if deg < 0 else "+"
        if self.high_precision:
            s = int(round(abs(deg) * 3600.0))
            return f"{sign}{s // 3600:02d}\xdf{s % 3600 // 60:02d}'{s % 60:02d}#"
        m = int(round(abs(deg) * 60.0))
        return f"{sign}{m // 60:02d}\xdf{m % 60:02d}#"
