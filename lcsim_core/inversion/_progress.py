"""The long-work protocol, from :mod:`lcsim_core.progress` once it is on main.

Until the lead lands ``lcsim_core/progress.py``, this module provides the same names
(``ProgressEvent(stage, done, total, message)``, ``Task(progress, cancel)`` with
``.report``, ``.check`` and ``.step`` (check, then report), ``Cancelled``) so the inversion is written against them.
"""
from __future__ import annotations

try:                                   # the shared contract
    from lcsim_core.progress import Cancelled, ProgressEvent, Task  # noqa: F401
except ImportError:                    # pragma: no cover - until the contract lands
    from dataclasses import dataclass

    from lcsim_core.errors import LcsimError

    class Cancelled(LcsimError):
        """The caller asked the work to stop (cancel event set)."""

    @dataclass(frozen=True)
    class ProgressEvent:
        stage: str
        done: int
        total: int
        message: str = ""

    class Task:
        """Reports progress to ``progress`` (callable or None) and checks ``cancel``
        (a threading.Event, a zero-argument callable returning bool, or None)."""

        def __init__(self, progress=None, cancel=None):
            self.progress, self.cancel = progress, cancel

        def report(self, stage: str, done: int, total: int, message: str = "") -> None:
            if self.progress is not None:
                self.progress(ProgressEvent(stage, int(done), int(total), message))

        def step(self, stage: str, done: int, total: int, message: str = "") -> None:
            self.check()
            self.report(stage, done, total, message)

        def cancelled(self) -> bool:
            c = self.cancel
            if c is None:
                return False
            if hasattr(c, "is_set"):
                return bool(c.is_set())
            return bool(c())

        def check(self) -> None:
            if self.cancelled():
                raise Cancelled("cancelled")
