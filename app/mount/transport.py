"""Serial transport for LX200-style controllers (pyserial).

One :class:`Transport` owns one port, opened with ``serial.serial_for_url`` so
a device path (``/dev/ttyUSB0``, a pseudo-terminal slave) and pyserial URLs
(``loop://``) both work. Each :meth:`Transport.exchange` holds the port lock
for the whole write-and-read, flushes stale input before writing, reads with a
deadline (never longer than the timeout), and retries a bounded number of
times while the controller answers NAK (0x15, busy). Every exchange is logged
(command, reply, duration) on the ``lcsim.mount.wire`` logger; see
:mod:`app.mount.logs` for the per-night log file.
"""
from __future__ import annotations

import enum
import errno
import logging
import math
import os
import threading
import time

import serial

from app.mount.errors import Disconnected, MountBusy, MountTimeout, PortBusy

try:                      # a pty or USB adapter that vanishes makes tcdrain raise termios.error,
    import termios        # which is not an OSError
    _LINK_ERRORS: tuple = (serial.SerialException, OSError, termios.error)
except ImportError:       # pragma: no cover - Windows
    _LINK_ERRORS = (serial.SerialException, OSError)

log = logging.getLogger("lcsim.mount.wire")

NAK = 0x15
ACK = 0x06
_POLL_S = 0.02


class Reply(enum.Enum):
    """How a command's reply ends."""

    NONE = "none"        #: no reply (``:Q#``, ``:hP#``, ``:TQ#`` ...)
    CHAR = "char"        #: one character (``:Sr`` -> '1'/'0')
    STRING = "string"    #: text terminated by '#'
    GOTO = "goto"        #: ``:MS#``: '0' alone, or '1<text>#' / '2<text>#'

    def complete(self, buf: bytes) -> bool:
        """True when ``buf`` holds a whole reply of this kind."""
        if self is Reply.NONE:
            return True
        if self is Reply.CHAR:
            return len(buf) >= 1
        if self is Reply.STRING:
            return b"#" in buf
        return buf[:1] == b"0" or b"#" in buf


class Transport:
    """Thread-safe command/reply exchanges over one serial port.

    Parameters mirror the station file's ``[mount]`` section (9600 8N1, 5 s
    timeout by default). ``nak_retries`` bounds the retries on a NAK reply,
    ``nak_backoff_s`` is the wait between them.
    """

    def __init__(self, port: str, *, baudrate: int = 9600, bytesize: int = 8, parity: str = "N",
                 stopbits: float = 1, timeout_s: float = 5.0, nak_retries: int = 5,
                 nak_backoff_s: float = 0.1, exclusive: bool = True):
        timeout_s = float(timeout_s)
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be a positive number of seconds, got {timeout_s!r}")
        if not (isinstance(port, str) and port.strip()):
            raise ValueError(f"port must be a non-empty device path or URL, got {port!r}")
        if int(baudrate) <= 0:
            raise ValueError(f"baudrate must be > 0, got {baudrate!r}")
        self.exclusive = exclusive
        self.port, self.baudrate, self.bytesize = port, int(baudrate), int(bytesize)
        self.parity, self.stopbits, self.timeout_s = parity, stopbits, float(timeout_s)
        self.nak_retries, self.nak_backoff_s = int(nak_retries), float(nak_backoff_s)
        self._ser: serial.SerialBase | None = None
        self._lock = threading.Lock()

    @classmethod
    def from_station(cls, mount_cfg, port: str | None = None, **kw) -> "Transport":
        """Transport from a station's ``[mount]`` section (``station.mount``); ``port`` overrides its port."""
        return cls(port or mount_cfg.port, baudrate=mount_cfg.baudrate, bytesize=mount_cfg.bytesize,
                   parity=mount_cfg.parity, stopbits=mount_cfg.stopbits,
                   timeout_s=mount_cfg.timeout_s, **kw)

    # ------------------------------------------------------------------ open / close
    def open(self) -> None:
        """Open the port (idempotent). Raises :class:`Disconnected` naming the port on failure."""
        with self._lock:
            if self._ser is not None and self._ser.is_open:
                return
            kw = dict(baudrate=self.baudrate, bytesize=self.bytesize, parity=self.parity, stopbits=self.stopbits,
                      timeout=min(_POLL_S, self.timeout_s), write_timeout=self.timeout_s)
            if self.exclusive and os.name == "posix" and "://" not in self.port:
                kw["exclusive"] = True           # flock(LOCK_EX | LOCK_NB): a second client is refused
            try:
                self._ser = serial.serial_for_url(self.port, **kw)
            except (serial.SerialException, OSError, ValueError) as e:
                self._ser = None
                text = str(e)
                if "exclusively lock" in text or getattr(e, "errno", None) in (errno.EAGAIN, errno.EBUSY):
                    raise PortBusy(f"mount port {self.port} is busy: another program (another lcsim, a "
                                   f"planetarium or the mount's vendor tool) has it open; close that "
                                   f"first ({text})") from e
                raise Disconnected(f"cannot open mount port {self.port}: {e}") from e
            log.info("opened %s (%d %d%s%g, timeout %.3g s)", self.port, self.baudrate, self.bytesize,
                     self.parity, self.stopbits, self.timeout_s)

    def close(self) -> None:
        """Close the port (idempotent)."""
        with self._lock:
            if self._ser is not None:
                try:
                    self._ser.close()
                finally:
                    self._ser = None
                    log.info("closed %s", self.port)

    @property
    def is_open(self) -> bool:
        """True while the port is open."""
        return self._ser is not None and self._ser.is_open

    # ------------------------------------------------------------------ exchange
    def exchange(self, command: str, reply: Reply = Reply.STRING, timeout_s: float | None = None) -> str:
        """Send ``command`` and return its reply text (without the trailing '#').

        Raises :class:`MountTimeout` when no complete reply arrives within the
        timeout, :class:`MountBusy` after ``nak_retries`` NAKs, :class:`Disconnected`
        when the port fails. Never blocks longer than about
        ``(nak_retries + 1) * timeout`` (one timeout when there is no NAK). A command
        without a reply (``Reply.NONE``) is written and not read back, so a NAK to it
        goes unseen (it is flushed before the next command).
        """
        timeout = self.timeout_s if timeout_s is None else float(timeout_s)
        raw = command.encode("ascii")
        with self._lock:
            ser = self._ser
            if ser is None or not ser.is_open:
                raise Disconnected(f"mount port {self.port} is not open (command {command!r})")
            for attempt in range(self.nak_retries + 1):
                t0 = time.monotonic()
                try:
                    ser.reset_input_buffer()
                    ser.write(raw)
                    ser.flush()
                    buf = b"" if reply is Reply.NONE else self._read(ser, reply, t0, timeout, command)
                except _LINK_ERRORS as e:
                    log.error("%s  -> link lost: %s", command, e)
                    raise Disconnected(f"serial link {self.port} lost during {command!r}: {e}") from e
                dt = time.monotonic() - t0
                if buf[:1] == bytes([NAK]):
                    log.warning("%s  <- NAK (busy), attempt %d/%d (%.3f s)", command, attempt + 1,
                                self.nak_retries + 1, dt)
                    time.sleep(self.nak_backoff_s)
                    continue
                text = buf.decode("latin-1")
                if reply in (Reply.STRING, Reply.GOTO) and "#" in text:
                    text = text[:text.index("#")]
                log.info("%s  <- %r (%.3f s)", command, text if reply is not Reply.NONE else "", dt)
                return text
            raise MountBusy(f"mount answered busy (NAK) {self.nak_retries + 1} times to {command!r}")

    def _read(self, ser, reply: Reply, t0: float, timeout: float, command: str) -> bytes:
        deadline = t0 + timeout
        buf = b""
        while True:
            one = reply is Reply.CHAR or (reply is Reply.GOTO and not buf)
            chunk = ser.read(1 if one else max(1, ser.in_waiting))
            if chunk:
                buf += chunk
                if buf[:1] == bytes([NAK]) or reply.complete(buf):
                    return buf
            if time.monotonic() >= deadline:
                log.error("%s  <- timeout, partial %r", command, buf)
                raise MountTimeout(f"no complete reply to {command!r} from {self.port} within "
                                   f"{timeout:.3g} s (received {buf!r})")


class _LocalPort:
    """A pyserial-like port whose other end is a :class:`~app.mount.simulator.MountSimulator` in
    this process: each write is handed to the simulator, its reply becomes readable at once."""

    def __init__(self, sim):
        self.sim = sim
        self._buf = bytearray()
        self.is_open = True

    @property
    def in_waiting(self) -> int:
        return len(self._buf)

    def reset_input_buffer(self) -> None:
        self._buf.clear()

    def write(self, data: bytes) -> int:
        if not self.is_open:
            raise OSError(9, "port closed")
        self._buf += self.sim.local_exchange(bytes(data))
        return len(data)

    def flush(self) -> None:
        pass

    def read(self, n: int = 1) -> bytes:
        out = bytes(self._buf[:n])
        del self._buf[:n]
        if not out:
            time.sleep(0.001)
        return out

    def close(self) -> None:
        self.is_open = False


class LocalTransport(Transport):
    """The :class:`Transport` protocol over an in-process link to a simulator (no pty, no thread):
    the same framing, NAK retries, timeouts and logging, for fast tests with a
    :class:`~app.mount.clock.VirtualClock`. ``sim.disconnect()`` makes the link fail as a lost port."""

    def __init__(self, sim, **kw):
        kw.setdefault("timeout_s", 0.2)
        super().__init__("sim://local", exclusive=False, **kw)
        self.sim = sim

    def open(self) -> None:
        with self._lock:
            if self._ser is not None and self._ser.is_open:
                return
            if self.sim._master is None and not self.sim._local:
                self.sim.open_local()
            if not self.sim._local_up:
                raise Disconnected(f"cannot open mount port {self.port}: the simulated link is down")
            self._ser = _LocalPort(self.sim)
