"""Workers: run a core call off the UI thread with progress and cancel.

A :class:`Job` runs ``fn(task)`` on a :class:`~PySide6.QtCore.QThreadPool` thread;
``task.report(stage, done, total, message)`` emits ``progress`` (queued to the UI thread),
``task.check()`` raises :class:`Cancelled` once ``cancel()`` was asked, and the result or the
error comes back through ``finished`` / ``failed`` on the UI thread. The same ``task`` is the
``progress=`` callback of the core's long functions (``lcsim_core.progress.ProgressEvent``): cancel
is obeyed at the next report by raising from the callback.
"""
from __future__ import annotations

import threading
import traceback

from PySide6.QtCore import QObject, QRunnable, QThreadPool, Signal


class Cancelled(KeyboardInterrupt):
    """The user cancelled the job (raised inside the worker at the next progress report).

    A KeyboardInterrupt on purpose: core functions that keep their finished work on Ctrl-C
    (``night.simulate_night`` raises ``progress.KeyboardInterrupted`` with the finished objects, files
    intact) then do exactly the same on a cancel from the window."""


from lcsim_core.progress import Cancelled as _CoreCancelled  # noqa: E402

CANCELLED = (Cancelled, _CoreCancelled)


class _Signals(QObject):
    progress = Signal(str, int, int, str)      # stage, done, total, message
    finished = Signal(object)
    failed = Signal(object, str)               # exception, traceback text
    cancelled = Signal(object)                 # partial result or None


class Task:
    """What the worker function sees: ``report`` and ``check``; also callable as a progress callback."""

    def __init__(self, signals: _Signals, cancel: threading.Event):
        self._signals, self.cancel_event = signals, cancel
        self.partial = None

    def cancelled(self) -> bool:
        return self.cancel_event.is_set()

    def check(self) -> None:
        if self.cancel_event.is_set():
            raise Cancelled("cancelled by the user")

    def report(self, stage: str, done: int = 0, total: int = 0, message: str = "") -> None:
        self._signals.progress.emit(str(stage), int(done), int(total), str(message))
        self.check()

    def __call__(self, ev) -> None:
        """A progress callback for core functions (a :class:`lcsim_core.progress.ProgressEvent`)."""
        self.report(ev.stage, ev.done, ev.total or 0, ev.message)


class Job(QRunnable):
    """One unit of long work. Connect to ``signals`` before :meth:`start`."""

    def __init__(self, fn, name: str = "job"):
        super().__init__()
        self.setAutoDelete(False)
        self.fn, self.name = fn, name
        self.signals = _Signals()
        self._cancel = threading.Event()
        self.task = Task(self.signals, self._cancel)
        self.done = threading.Event()

    def cancel(self) -> None:
        self._cancel.set()

    def run(self) -> None:  # worker thread
        try:
            result = self.fn(self.task)
        except CANCELLED:
            self.signals.cancelled.emit(self.task.partial)
        except KeyboardInterrupt as exc:  # progress.KeyboardInterrupted carries the finished part
            self.signals.cancelled.emit(getattr(exc, "result", self.task.partial))
        except BaseException as exc:  # noqa: BLE001 - every error goes to the window
            if _is_interrupted(exc):                 # lcsim_core.progress.Interrupted: partial result kept
                self.signals.cancelled.emit(exc.result)
            elif _is_cancel(exc):
                self.signals.cancelled.emit(getattr(exc, "result", self.task.partial))
            else:
                self.signals.failed.emit(exc, traceback.format_exc())
        else:
            self.signals.finished.emit(result)
        finally:
            self.done.set()

    def start(self, pool: QThreadPool | None = None) -> "Job":
        (pool or QThreadPool.globalInstance()).start(self)
        return self


def _is_interrupted(exc: BaseException) -> bool:
    try:
        from lcsim_core.progress import Interrupted
    except Exception:  # noqa: BLE001
        return False
    return isinstance(exc, Interrupted) and getattr(exc, "cause", "") != "error"


def _is_cancel(exc: BaseException) -> bool:
    c = exc.__cause__ or exc.__context__
    return isinstance(c, CANCELLED) or isinstance(exc, CANCELLED)


class _OneThread:
    """A single Python thread that lives as long as the process and runs jobs in order
    (QThreadPool does not promise the same thread twice, even with one thread and no expiry)."""

    def __init__(self, name):
        import queue
        self._q = queue.Queue()
        self._idle = threading.Event()
        self._idle.set()
        self._t = threading.Thread(target=self._loop, name=name, daemon=True)
        self._t.start()

    def _loop(self):
        while True:
            job = self._q.get()
            self._idle.clear()
            try:
                job.run()
            finally:
                if self._q.empty():
                    self._idle.set()

    def start(self, job):
        self._idle.clear()
        self._q.put(job)

    def waitForDone(self, ms: int = -1) -> bool:
        return self._idle.wait(None if ms < 0 else ms / 1000.0)


_GL_POOL = None


def gl_pool() -> _OneThread:
    """One long-lived worker thread for everything that renders with OpenGL (the simulation).

    ``lcsim_core.render`` keeps one moderngl/EGL context for the process, and an EGL context is
    current on the thread that made it: a simulation on another thread fails with 'cannot create
    buffer'. So every simulation runs on this one thread."""
    global _GL_POOL
    if _GL_POOL is None:
        _GL_POOL = _OneThread("lcsim-gl")
    return _GL_POOL
