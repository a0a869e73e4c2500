"""Clocks for the mount driver and the simulator.

Sky time (what the Sun, the sidereal time and the predictions depend on) comes
from a clock object with ``now() -> float`` (UTC seconds since the Unix epoch)
and ``sleep(seconds_of_sky_time)``. :class:`SystemClock` is the wall clock;
:class:`ScaledClock` starts at a chosen instant and runs ``scale`` times faster
than real time, so a ten-minute pass simulates in seconds. The driver and the
simulator share one clock in tests. Serial read timeouts and the heartbeat
watchdog always use real (monotonic) time: they guard the software, not the sky.
"""
from __future__ import annotations

import threading
import time


class SystemClock:
    """Wall-clock UTC time."""

    scale = 1.0

    def now(self) -> float:
        """Current UTC time, Unix seconds."""
        return time.time()

    def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` of sky time (real time here)."""
        if seconds > 0:
            time.sleep(seconds)


class ScaledClock:
    """Sky time starting at ``start_unix`` and running ``scale`` times faster than real time.

    >>> c = ScaledClock(1.0e9, scale=100.0)
    >>> abs(c.now() - 1.0e9) < 10.0
    True
    """

    def __init__(self, start_unix: float, scale: float = 1.0):
        if scale <= 0:
            raise ValueError(f"time scale must be > 0, got {scale}")
        self.start_unix = float(start_unix)
        self.scale = float(scale)
        self._m0 = time.monotonic()
        self._lock = threading.Lock()

    def now(self) -> float:
        """Current sky time, Unix seconds."""
        with self._lock:
            return self.start_unix + (time.monotonic() - self._m0) * self.scale

    def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` of sky time (``seconds / scale`` of real time)."""
        if seconds > 0:
            time.sleep(seconds / self.scale)


class VirtualClock:
    """Sky time that moves only when someone sleeps on it: ``sleep(s)`` returns at once, ``s`` later.

    For tests of long sky intervals (hours of dawn, hundreds of random scenarios) with the
    in-process link (:class:`app.mount.transport.LocalTransport`): the driver's real-time
    polls (:meth:`pause`) advance it by ``pause_scale`` sky seconds per real second asked.
    """

    scale = float("inf")

    def __init__(self, start_unix: float, pause_scale: float = 20.0):
        self._t = float(start_unix)
        self.start_unix = float(start_unix)
        self.pause_scale = float(pause_scale)
        self._lock = threading.Lock()

    def now(self) -> float:
        """Current sky time, Unix seconds."""
        with self._lock:
            return self._t

    def sleep(self, seconds: float) -> None:
        """Advance sky time by ``seconds`` (no real waiting)."""
        if seconds > 0:
            with self._lock:
                self._t += float(seconds)

    def pause(self, real_s: float) -> None:
        """A real-time poll interval: advances sky time by ``real_s * pause_scale``."""
        self.sleep(real_s * self.pause_scale)


def pause(clock, real_s: float) -> None:
    """Wait ``real_s`` real seconds between polls (a :class:`VirtualClock` advances instead)."""
    p = getattr(clock, "pause", None)
    if p is not None:
        p(real_s)
    else:
        time.sleep(real_s)
