"""One protocol for long work: progress reports, cancellation and the interruption rule.

Every long function of the core (``plan_night``, ``simulate_night``, ``photometry.process_night``, the
inversion) takes two optional keyword arguments:

``progress``
    a callable receiving one :class:`ProgressEvent` per step (stage name, steps done, steps in total,
    a message). It is called on the worker's own thread; a GUI hands it on to its UI thread (Qt:
    a queued signal). It must not block for long.
``cancel``
    a :class:`threading.Event`, or a zero-argument callable returning True when the work should stop.
    It is polled between steps (at least once per object / frame / chunk of exposures).

The interruption rule, the same for cancel, Ctrl-C (``KeyboardInterrupt``) and an error in mid-run:

1. the work stops promptly: at the next poll of ``cancel`` (the delay is measured in a benchmark);
2. every file on disk is complete (all writers go through :mod:`lcsim_core.io`'s atomic rename);
3. work finished before the interruption is kept (e.g. every finished object of a night), and the run's
   summary file marks the run incomplete, naming the cause;
4. nothing of an unfinished item is left (no orphan frames of an object that was not finished);
5. the function then raises :class:`Interrupted` carrying the partial result and the cause
   (``"cancelled"``, ``"keyboard"`` or ``"error"``); for ``"keyboard"`` it is also a ``KeyboardInterrupt``
   (see :func:`interrupted`), so an unaware caller still stops as Ctrl-C expects.

Functions use a :class:`Task` to do the reporting and polling, so the rule is written once::

    task = Task(progress, cancel)
    for i, obj in enumerate(objects):
        task.check()                           # raises Cancelled when asked to stop
        task.report("simulate", i, len(objects), obj.name)
        ...

The command line turns events into a tqdm bar (tqdm lives only there); the Qt app into a progress bar.
A :class:`Task` is per call and holds no shared state, so one may run in each worker thread.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Optional, Union

__all__ = ["ProgressEvent", "Cancelled", "Interrupted", "RunStopped", "KeyboardInterrupted", "interrupted", "Task",
           "as_cancel", "ProgressFn", "CancelSpec"]


@dataclass(frozen=True)
class ProgressEvent:
    """One progress report: ``done`` of ``total`` steps of ``stage`` (``total`` None when unknown).

    ``item`` names what is being worked on (an object, a frame); ``message`` is free text for a status
    line; ``data`` carries stage-specific details (e.g. the night simulation's window number)."""

    stage: str
    done: int
    total: Optional[int] = None
    message: str = ""
    item: str = ""
    data: Any = None

    @property
    def fraction(self) -> float:
        """done / total in [0, 1], NaN when the total is unknown or zero."""
        if not self.total:
            return float("nan")
        return min(max(self.done / self.total, 0.0), 1.0)


ProgressFn = Callable[[ProgressEvent], None]
CancelSpec = Union[None, threading.Event, Callable[[], bool]]


class Cancelled(Exception):
    """Raised inside long work by :meth:`Task.check` when cancellation was requested."""


class Interrupted(BaseException):
    """A long run stopped before its end (cancel, Ctrl-C or an error), by the interruption rule.

    ``result`` is the partial result (what was finished, and kept on disk); ``cause`` is ``"cancelled"``,
    ``"keyboard"`` or ``"error"``; ``error`` is the exception that stopped it when the cause is an error.
    ``except Interrupted`` catches all three; the concrete classes are :class:`RunStopped` (cancel, error:
    an ``Exception``) and :class:`KeyboardInterrupted` (Ctrl-C: a ``KeyboardInterrupt``, so a bare
    ``except Exception`` never swallows Ctrl-C). Build one with :func:`interrupted`.
    """

    def __init__(self, result: Any, cause: str, error: BaseException | None = None):
        if cause not in ("cancelled", "keyboard", "error"):
            raise ValueError(f"cause must be cancelled, keyboard or error, got {cause!r}")
        self.result, self.cause, self.error = result, cause, error
        what = {"cancelled": "cancelled", "keyboard": "interrupted (Ctrl-C)",
                "error": f"stopped by an error ({type(error).__name__}: {error})" if error else "stopped by an error"}
        super().__init__(f"run {what[cause]}; the finished work is kept")


class RunStopped(Interrupted, Exception):
    """:class:`Interrupted` by a cancel request or an error (an ``Exception``)."""


class KeyboardInterrupted(Interrupted, KeyboardInterrupt):
    """:class:`Interrupted` by Ctrl-C: also a ``KeyboardInterrupt``."""


def interrupted(result: Any, exc: BaseException) -> Interrupted:
    """The :class:`Interrupted` to raise for ``exc`` (Cancelled, KeyboardInterrupt or another exception),
    to be raised ``from exc`` (or ``from None`` for Cancelled / KeyboardInterrupt)."""
    if isinstance(exc, Interrupted):
        return exc
    if isinstance(exc, Cancelled):
        return RunStopped(result, "cancelled")
    if isinstance(exc, KeyboardInterrupt):
        return KeyboardInterrupted(result, "keyboard")
    return RunStopped(result, "error", exc)


def as_cancel(cancel: CancelSpec) -> Callable[[], bool]:
    """A zero-argument predicate for ``cancel`` (None: never; an Event: is_set; a callable: itself)."""
    if cancel is None:
        return lambda: False
    if isinstance(cancel, threading.Event):
        return cancel.is_set
    if callable(cancel):
        return lambda: bool(cancel())
    raise TypeError(f"cancel must be None, a threading.Event or a callable, got {type(cancel).__name__}")


class Task:
    """Progress reporting and cancellation polling for one call of a long function.

    ``progress`` may be None (no reports). Reports are rate-limited to ``min_interval_s`` except the first
    and the last of a stage (``done == total``), so a per-exposure report loop does not flood a GUI.
    """

    def __init__(self, progress: ProgressFn | None = None, cancel: CancelSpec = None, *,
                 min_interval_s: float = 0.05):
        if progress is not None and not callable(progress):
            raise TypeError(f"progress must be a callable or None, got {type(progress).__name__}")
        self._progress = progress
        self._cancelled = as_cancel(cancel)
        self._min_dt = float(min_interval_s)
        self._last: dict[str, float] = {}

    @property
    def cancelled(self) -> bool:
        """True once cancellation was requested."""
        return self._cancelled()

    def check(self) -> None:
        """Raise :class:`Cancelled` when cancellation was requested."""
        if self._cancelled():
            raise Cancelled("cancelled")

    def report(self, stage: str, done: int, total: int | None = None, message: str = "", item: str = "",
               data: Any = None, *, force: bool = False) -> None:
        """Send a :class:`ProgressEvent` (rate-limited per stage unless first, last or ``force``)."""
        if self._progress is None:
            return
        now = time.monotonic()
        last = self._last.get(stage)
        final = total is not None and done >= total
        if not force and not final and last is not None and now - last < self._min_dt:
            return
        self._last[stage] = now
        self._progress(ProgressEvent(stage, int(done), None if total is None else int(total), message, item, data))

    def step(self, stage: str, done: int, total: int | None = None, message: str = "", item: str = "",
             data: Any = None) -> None:
        """:meth:`check`, then :meth:`report`: the usual call between two units of work."""
        self.check()
        self.report(stage, done, total, message, item, data)
