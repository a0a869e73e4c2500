"""The Meade LX200 command subset, as typed calls over a :class:`Transport`.

Angles in and out are radians, JNow (see :mod:`app.mount.coords`). Precision
follows the controller: :meth:`LX200.set_precision` reads ``:GR#``, toggles with
``:U#`` when needed and verifies. Commands beyond the common subset (tracking
off, unpark, rate offsets) come from the model's
:class:`~app.mount.capabilities.Capabilities` and raise
:class:`~app.mount.errors.MountRefused` on a model without them.
"""
from __future__ import annotations

import math

from app.mount.capabilities import Capabilities, capabilities
from app.mount.coords import format_dec, format_ra, parse_dec, parse_ra
from app.mount.errors import MountRefused, ProtocolError
from app.mount.transport import Reply, Transport
from lcsim_core.constants import SIDEREAL_SECOND  # noqa: F401 (also used by the simulator)

#: ``:GT#`` tracking frequencies (Hz of the 60 Hz-based LX200 drive) per mode.
TRACK_HZ = {"sidereal": 60.1, "solar": 60.0, "lunar": 57.9}
_TRACK_CMD = {"sidereal": ":TQ#", "lunar": ":TL#", "solar": ":TS#"}


class LX200:
    """Typed LX200 commands. Not thread-safe by itself beyond the transport's per-exchange lock."""

    def __init__(self, transport: Transport, caps: Capabilities | None = None):
        self.t = transport
        self.caps = caps or capabilities("generic-lx200")
        self.high_precision: bool | None = None

    # ---------------------------------------------------------------- identity / precision
    def product_name(self, timeout_s: float | None = None) -> str:
        """``:GVP#`` product name."""
        return self.t.exchange(":GVP#", Reply.STRING, timeout_s).strip()

    def set_precision(self, high: bool = True) -> bool:
        """Make the controller use high (or low) precision; returns the precision in force."""
        _, now_high = parse_ra(self.t.exchange(":GR#"))
        if now_high != high and self.caps.precision_toggle:
            self.t.exchange(":U#", Reply.NONE)
            _, now_high = parse_ra(self.t.exchange(":GR#"))
        self.high_precision = now_high
        return now_high

    # ---------------------------------------------------------------- position
    def get_ra(self) -> float:
        """``:GR#``: current JNow RA, rad."""
        ra, high = parse_ra(self.t.exchange(":GR#"))
        self.high_precision = high
        return ra

    def get_dec(self) -> float:
        """``:GD#``: current JNow Dec, rad."""
        dec, _ = parse_dec(self.t.exchange(":GD#"))
        return dec

    def target_text(self, ra: float, dec: float) -> tuple[str, str]:
        """The ``:Sr``/``:Sd`` commands that :meth:`set_target` would send for (ra, dec) now."""
        high = self.high_precision if self.high_precision is not None else True
        return f":Sr{format_ra(ra, high)}#", f":Sd{format_dec(dec, high)}#"

    def encode_target(self, ra: float, dec: float) -> tuple[float, float]:
        """(ra, dec) rad as the controller will receive them: rounded to the wire format in force
        (high precision 1 s of RA / 1 arcsec, low 0.1 min of RA / 1 arcmin)."""
        r, d = self.target_text(ra, dec)
        return parse_ra(r[3:-1])[0], parse_dec(d[3:-1].replace("*", "\xdf"))[0]

    def encode_rates(self, ra_rate_rad_s: float, dec_rate_rad_s: float) -> tuple[float, float]:
        """Rate offsets (rad/s) as the controller will receive them (``:RR``/``:RD`` to 4 decimals);
        MountRefused beyond the model's limit."""
        cmds = self._rate_commands(ra_rate_rad_s, dec_rate_rad_s)
        ra_s, dec_as = float(cmds[0][3:-1]), float(cmds[1][3:-1])
        return (math.radians(ra_s / 240.0) / SIDEREAL_SECOND, math.radians(dec_as / 3600.0) / SIDEREAL_SECOND)

    def set_target(self, ra: float, dec: float) -> None:
        """``:Sr``/``:Sd`` at the current precision; a '0' reply raises :class:`MountRefused`."""
        for cmd in self.target_text(ra, dec):
            r = self.t.exchange(cmd, Reply.CHAR)
            if r != "1":
                if r == "0":
                    raise MountRefused(f"controller rejected target {cmd!r} (reply '0')")
                raise ProtocolError(f"unexpected reply {r!r} to {cmd!r} (expected '0' or '1')")

    def slew(self) -> None:
        """``:MS#`` goto the target: '0' = slewing; '1'/'2' (below horizon / above upper limit) raise MountRefused."""
        r = self.t.exchange(":MS#", Reply.GOTO)
        if r == "0":
            return
        if r[:1] == "1" and "park" in r.lower():
            raise MountRefused(f"controller refused the goto: the mount is parked ({r[1:].strip()!r}); "
                               f"unpark it first (lcsim mount unpark)")
        if r[:1] == "1":
            raise MountRefused(f"controller refused the goto: below its horizon limit ({r[1:].strip()!r})")
        if r[:1] == "2":
            raise MountRefused(f"controller refused the goto: above its upper limit ({r[1:].strip()!r})")
        raise ProtocolError(f"unexpected reply {r!r} to ':MS#' (expected 0, 1<text> or 2<text>)")

    def sync(self) -> str:
        """``:CM#`` sync on the target; returns the controller's message."""
        return self.t.exchange(":CM#", Reply.STRING)

    def stop(self) -> None:
        """``:Q#`` abort all slews."""
        self.t.exchange(":Q#", Reply.NONE)

    def slewing(self) -> bool:
        """``:D#`` slew progress: True while the bar string is non-empty."""
        return self.t.exchange(":D#", Reply.STRING).strip() != ""

    # ---------------------------------------------------------------- tracking
    def set_tracking_mode(self, mode: str) -> None:
        """``:TQ#`` sidereal, ``:TL#`` lunar, ``:TS#`` solar."""
        if mode not in _TRACK_CMD:
            raise ValueError(f"tracking mode {mode!r}: expected one of {', '.join(_TRACK_CMD)}")
        self.t.exchange(_TRACK_CMD[mode], Reply.NONE)

    def tracking_rate_hz(self) -> float:
        """``:GT#`` tracking frequency (60.1 sidereal, 60.0 solar, 57.9 lunar, 0 off)."""
        r = self.t.exchange(":GT#")
        try:
            return float(r.strip())
        except ValueError:
            raise ProtocolError(f"cannot read tracking rate reply {r!r} (expected TT.T)") from None

    def tracking(self, on: bool) -> None:
        """Start/stop the drive with the model's command; MountRefused where it has none."""
        cmd = self.caps.tracking_on if on else self.caps.tracking_off
        if cmd is None:
            raise MountRefused(f"mount model {self.caps.model!r} has no command to turn tracking "
                               f"{'on' if on else 'off'}")
        r = self.t.exchange(cmd, Reply.CHAR)
        if r != "1":
            raise MountRefused(f"controller rejected {cmd!r} (reply {r!r})")

    def _rate_commands(self, ra_rate_rad_s: float, dec_rate_rad_s: float) -> tuple[str, str]:
        if not (math.isfinite(ra_rate_rad_s) and math.isfinite(dec_rate_rad_s)):
            raise ValueError(f"rate offsets must be finite, got ({ra_rate_rad_s!r}, {dec_rate_rad_s!r})")
        if not self.caps.custom_rates:
            raise MountRefused(f"mount model {self.caps.model!r} has no custom tracking rates")
        lim = math.radians(self.caps.max_rate_deg_s)
        if max(abs(ra_rate_rad_s), abs(dec_rate_rad_s)) > lim:
            raise MountRefused(f"rate offset ({math.degrees(ra_rate_rad_s):.3f}, "
                               f"{math.degrees(dec_rate_rad_s):.3f}) deg/s beyond the mount's "
                               f"{self.caps.max_rate_deg_s} deg/s")
        # RA in seconds of RA per sidereal second, Dec in arcsec per sidereal second.
        ra_s = math.degrees(ra_rate_rad_s) * 240.0 * SIDEREAL_SECOND
        dec_as = math.degrees(dec_rate_rad_s) * 3600.0 * SIDEREAL_SECOND
        return f":RR{ra_s:+09.4f}#", f":RD{dec_as:+09.4f}#"

    def set_rates(self, ra_rate_rad_s: float, dec_rate_rad_s: float) -> None:
        """Rate offsets from sidereal (``:RR``/``:RD``): RA as d(RA)/dt relative to sidereal, rad/s."""
        for cmd in self._rate_commands(ra_rate_rad_s, dec_rate_rad_s):
            r = self.t.exchange(cmd, Reply.CHAR)
            if r != "1":
                raise MountRefused(f"controller rejected {cmd!r} (reply {r!r})")

    # ---------------------------------------------------------------- limits and park
    def set_elevation_limits(self, lower_deg: float, upper_deg: float = 90.0) -> None:
        """``:Sh``/``:So`` lowest and highest elevation the controller will slew to."""
        if not self.caps.elevation_limits:
            return
        for cmd in (f":Sh{_signed2(lower_deg)}#", f":So{_signed2(upper_deg)}#"):
            r = self.t.exchange(cmd, Reply.CHAR)
            if r != "1":
                raise MountRefused(f"controller rejected elevation limit {cmd!r} (reply {r!r})")

    def park(self) -> None:
        """``:hP#`` slew to the park position and stop."""
        if not self.caps.park:
            raise MountRefused(f"mount model {self.caps.model!r} cannot park")
        self.t.exchange(":hP#", Reply.NONE)

    def unpark(self) -> None:
        """Leave the park state with the model's command (no-op where the model has none)."""
        if self.caps.unpark is None:
            return
        r = self.t.exchange(self.caps.unpark, Reply.CHAR)
        if r != "1":
            raise MountRefused(f"controller rejected {self.caps.unpark!r} (reply {r!r})")


def _signed2(deg: float) -> str:
    d = int(round(deg))
    return f"{d:02d}" if d >= 0 else f"-{-d:02d}"


