"""What each mount model can do, beyond the LX200 subset every model answers.

The driver looks the model up by the station's ``[mount] model`` or, with
``model = "auto"``, by the product name the controller returns to ``:GVP#``.
The simulator answers ``:GVP#`` with its own model name and accepts only the
commands its entry lists, so tests exercise the fall-backs too.

Entries other than ``lcsim-sim`` are written from the vendors' published
command sets as far as we know them; check an entry against the controller's
manual before trusting its optional commands on hardware (the LX200 subset
itself is common to all of them).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Capabilities:
    """Optional features of one mount model.

    ``tracking_off``/``tracking_on``: commands that stop/start the sidereal drive
    (replying '0'/'1'), or None when the model has none. ``custom_rates``: the
    model takes RA/Dec rate offsets through ``:RRsxxx.xxxx#`` (RA, seconds of RA
    per sidereal second, relative to sidereal) and ``:RDsxxx.xxxx#`` (Dec, arcsec per
    sidereal second). ``satellite_tracking``: the controller can follow a TLE by
    itself (advertised, not used: the driver does it from the prediction).
    ``unpark``: command that leaves the park state, or None. ``mount_type``:
    ``"equatorial"`` (axes hour angle and declination) or ``"altaz"``, which sets
    the path a slew takes (both axes at once, each at ``slew_rate_deg_s``).
    """

    model: str
    description: str
    park: bool = True
    unpark: str | None = None
    tracking_off: str | None = None
    tracking_on: str | None = None
    custom_rates: bool = False
    max_rate_deg_s: float = 0.0
    satellite_tracking: bool = False
    elevation_limits: bool = True
    precision_toggle: bool = True
    mount_type: str = "equatorial"
    slew_rate_deg_s: float = 4.0


CAPABILITIES: dict[str, Capabilities] = {c.model: c for c in [
    Capabilities("generic-lx200", "any LX200-compatible controller: the common subset only",
                 park=True, slew_rate_deg_s=4.0),
    Capabilities("lx200-classic", "Meade LX200 classic (no park release, no tracking off)",
                 park=True, slew_rate_deg_s=8.0),
    Capabilities("autostar2", "Meade Autostar II / LX200GPS", park=True, slew_rate_deg_s=8.0),
    Capabilities("onstep", "OnStep controller", park=True, unpark=":hR#",
                 tracking_off=":Td#", tracking_on=":Te#", slew_rate_deg_s=5.0),
    Capabilities("10micron", "10Micron GM series (rate offsets :RR/:RD, satellite tracking)",
                 park=True, unpark=":PO#", custom_rates=True, max_rate_deg_s=2.0,
                 satellite_tracking=True, slew_rate_deg_s=15.0),
    Capabilities("lcsim-sim", "the lcsim mount simulator (app/mount/simulator.py)",
                 park=True, unpark=":hR#", tracking_off=":Td#", tracking_on=":Te#",
                 custom_rates=True, max_rate_deg_s=2.0, satellite_tracking=False,
                 slew_rate_deg_s=5.0),
]}

#: Product names (``:GVP#`` replies) that map to a table entry.
PRODUCT_NAMES = {"lcsim-sim": "lcsim-sim", "onstep": "onstep", "10micron gm1000hps": "10micron",
                 "10micron gm2000hps": "10micron", "10micron gm3000hps": "10micron",
                 "lx200gps": "autostar2", "autostar": "autostar2", "lx200 classic": "lx200-classic"}


def capabilities(model: str) -> Capabilities:
    """Table entry for ``model`` (case-insensitive); unknown names raise ValueError listing the known ones."""
    key = model.strip().lower()
    key = PRODUCT_NAMES.get(key, key)
    if key not in CAPABILITIES:
        raise ValueError(f"unknown mount model {model!r}; known: {', '.join(sorted(CAPABILITIES))}")
    return CAPABILITIES[key]
