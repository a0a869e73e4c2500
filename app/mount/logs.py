"""The per-night mount log an operator reads after a night.

:func:`night_log` attaches a file handler to the ``lcsim.mount`` logger (the
wire exchanges on ``lcsim.mount.wire``, states, faults, safety refusals and
tracking windows below it) writing ``mount-YYYY-MM-DD.log`` in a directory,
where the date is the station's local (solar) date of the evening the night
began, so one night is one file. Lines carry UTC timestamps to the millisecond.
"""
from __future__ import annotations

import datetime as dt
import logging
import time
from pathlib import Path

_FMT = "%(asctime)s.%(msecs)03dZ %(levelname)-7s %(name)s: %(message)s"


def night_date(t_unix: float, lon_deg: float) -> dt.date:
    """Local date of the evening of the night containing ``t_unix`` (local solar time minus 12 h)."""
    local = dt.datetime.fromtimestamp(t_unix, dt.timezone.utc) + dt.timedelta(hours=lon_deg / 15.0 - 12.0)
    return local.date()


def night_log(directory, lon_deg: float, t_unix: float | None = None, level: int = logging.INFO) -> Path:
    """Log ``lcsim.mount`` to this night's file in ``directory`` (created); returns its path. Idempotent."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    path = (d / f"mount-{night_date(time.time() if t_unix is None else t_unix, lon_deg):%Y-%m-%d}.log").resolve()
    logger = logging.getLogger("lcsim.mount")
    for h in logger.handlers:
        if isinstance(h, logging.FileHandler) and Path(h.baseFilename) == path:
            return path
    h = logging.FileHandler(path, encoding="utf-8")
    f = logging.Formatter(_FMT, datefmt="%Y-%m-%dT%H:%M:%S")
    f.converter = time.gmtime
    h.setFormatter(f)
    h.setLevel(level)
    logger.addHandler(h)
    if logger.level == logging.NOTSET or logger.level > level:
        logger.setLevel(level)
    return path


def close_night_logs() -> None:
    """Detach and close the file handlers :func:`night_log` added."""
    logger = logging.getLogger("lcsim.mount")
    for h in list(logger.handlers):
        if isinstance(h, logging.FileHandler):
            logger.removeHandler(h)
            h.close()
