"""Errors raised by the mount driver.

Every error names what went wrong in words an operator can act on. A command
refused by a safety rule raises :class:`SafetyError` whose ``rule`` attribute
(and message) names the rule that refused it.
"""
from __future__ import annotations

from lcsim_core.errors import LcsimError


class MountError(LcsimError):
    """Base class of every mount-driver error."""


class TransportError(MountError):
    """The serial exchange itself failed (timeout, lost link, busy beyond retries)."""


class MountTimeout(TransportError):
    """No complete reply within the read timeout."""


class MountBusy(TransportError):
    """The controller kept answering NAK (0x15, busy) beyond the retry limit."""


class Disconnected(TransportError):
    """The serial link is gone (port closed, adapter unplugged, I/O error)."""


class PortBusy(Disconnected):
    """The serial port is held by another program (opened exclusively there, or here)."""


class ProtocolError(MountError):
    """A reply arrived but could not be understood (garbled, out of range)."""


class MountRefused(MountError):
    """The controller itself refused a command (e.g. ``:MS#`` answered 1 or 2)."""


class MountFault(MountError):
    """The driver entered FAULT; motion is refused until the operator clears it."""


class SafetyError(MountError):
    """A command was refused by a safety rule before anything reached the wire.

    ``rule`` is one of the names in :data:`app.mount.safety.RULES`.
    """

    def __init__(self, rule: str, message: str):
        self.rule = rule
        super().__init__(f"refused by safety rule '{rule}': {message}")
