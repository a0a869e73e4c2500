"""Mount driver: LX200 over pyserial, safety rules, satellite tracking, and a pty simulator.

The hardware edge of the project (``lcsim_core`` never imports serial). Layers:
:mod:`~app.mount.transport` (serial exchanges), :mod:`~app.mount.protocol`
(LX200 commands), :mod:`~app.mount.mount` (state machine + safety),
:mod:`~app.mount.tracking` (satellites), :mod:`~app.mount.simulator` (the mock),
:mod:`~app.mount.capabilities`, :mod:`~app.mount.coords` (JNow), :mod:`~app.mount.logs`.
"""
from app.mount.capabilities import CAPABILITIES, Capabilities, capabilities
from app.mount.clock import ScaledClock, SystemClock
from app.mount.coords import Site
from app.mount.errors import (Disconnected, MountBusy, MountError, MountFault, MountRefused, MountTimeout,
                              ProtocolError, SafetyError, TransportError)
from app.mount.logs import night_log
from app.mount.mount import Mount, MountState, Pointing
from app.mount.safety import RULES, SafetyPolicy
from app.mount.tracking import Prediction, SatelliteTracker, TrackReport, Window
from app.mount.transport import Transport

__all__ = ["Mount", "MountState", "Pointing", "Transport", "SafetyPolicy", "RULES", "Site", "Capabilities",
           "CAPABILITIES", "capabilities", "Prediction", "SatelliteTracker", "TrackReport", "Window",
           "ScaledClock", "SystemClock", "night_log", "MountError", "TransportError", "MountTimeout",
           "MountBusy", "Disconnected", "ProtocolError", "MountRefused", "MountFault", "SafetyError"]
