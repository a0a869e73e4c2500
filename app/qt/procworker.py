"""A worker process for the simulation: rendering holds the interpreter lock in long C calls (shader
builds, framebuffer copies; 0.35 s measured at a simulation's start, over 1 s under load), which a
thread worker cannot hide from the UI thread. One spawned process, started at warm-up and kept,
imports the simulation chain once and runs one job at a time; progress comes back on a queue, cancel
is a shared event handed to the core function as its ``cancel=`` (lcsim_core.progress: it stops at the
next poll, keeps the finished objects and raises ``Interrupted`` with them), the result is pickled back.

Also keeps the OpenGL (EGL) context on one thread of one process, as moderngl needs.
"""
from __future__ import annotations

import multiprocessing as mp
import threading
import traceback


class _Stop(KeyboardInterrupt):
    """Cancel inside the worker process for a core function without ``cancel=`` (raised from its
    progress callback; a KeyboardInterrupt so that it keeps its finished work as on Ctrl-C)."""


def _serve(requests, responses, cancel):
    import importlib
    import os
    try:
        os.nice(10)              # background work: the window's process keeps the CPU when cores are short
    except (AttributeError, OSError):
        pass
    try:
        importlib.import_module("lcsim_core.night")          # warm: the first job does not pay the imports
    except Exception:  # noqa: BLE001 - reported by the job that needs it
        pass
    while True:
        item = requests.get()
        if item is None:
            return
        job_id, fn_path, args = item
        cancel.clear()

        def progress(ev, job_id=job_id):
            if hasattr(ev, "stage"):                                   # lcsim_core.progress.ProgressEvent
                label = ev.message if (ev.stage == "simulate" and ev.message) else ev.stage
                msg = (label, ev.done, ev.total or 0, getattr(ev, "item", "") or getattr(ev, "message", ""))
            else:
                msg = (str(ev), 0, 0, "")
            responses.put((job_id, "progress", msg))
        try:
            mod, _, name = fn_path.rpartition(".")
            fn = getattr(importlib.import_module(mod), name)
            result = fn(*args, progress=progress, cancel=cancel.is_set)
        except BaseException as exc:  # noqa: BLE001 - every outcome goes back to the window
            cause = getattr(exc, "cause", None)
            if cause in ("cancelled", "keyboard") or isinstance(exc, KeyboardInterrupt):
                responses.put((job_id, "cancelled", getattr(exc, "result", None)))
            else:
                err = getattr(exc, "error", None) if cause == "error" else None
                e = err if err is not None else exc
                responses.put((job_id, "failed", (type(e).__name__, str(e), traceback.format_exc())))
        else:
            try:
                responses.put((job_id, "done", result))
            except Exception as exc:  # noqa: BLE001 - unpicklable result
                responses.put((job_id, "failed", (type(exc).__name__, str(exc), traceback.format_exc())))


class RemoteError(Exception):
    """An error raised in the worker process (its type name and message kept)."""

    def __init__(self, type_name, message, tb):
        super().__init__(message)
        self.type_name, self.remote_traceback = type_name, tb

    def __str__(self):
        return super().__str__() if self.type_name in ("InputError", "LcsimError") else \
            f"{self.type_name}: {super().__str__()}"


class ProcessWorker:
    """The one simulation process. ``call(fn_path, args, task)`` blocks the calling (pool) thread."""

    def __init__(self):
        self._ctx = mp.get_context("spawn")
        self._lock = threading.Lock()
        self._proc = None
        self._n = 0

    def start(self):
        with self._lock:
            if self._proc is None or not self._proc.is_alive():
                self._req, self._resp = self._ctx.Queue(), self._ctx.Queue()
                self._cancel = self._ctx.Event()
                self._proc = self._ctx.Process(target=_serve, args=(self._req, self._resp, self._cancel),
                                               name="lcsim-sim-worker", daemon=True)
                self._proc.start()
        return self

    def call(self, fn_path: str, args: tuple, task):
        """Run ``fn_path(*args, progress=...)`` in the process; relay progress to ``task``; obey its cancel."""
        import queue
        self.start()
        with self._lock:
            self._n += 1
            job_id = self._n
        self._req.put((job_id, fn_path, args))
        while True:
            if task.cancelled():
                self._cancel.set()
            try:
                jid, kind, payload = self._resp.get(timeout=0.1)
            except queue.Empty:
                if not self._proc.is_alive():
                    raise RuntimeError(f"the simulation process died (exit code {self._proc.exitcode})")
                continue
            if jid != job_id:
                continue
            if kind == "progress":
                task._signals.progress.emit(*[x if i == 0 or i == 3 else int(x) for i, x in enumerate(payload)])
            elif kind == "done":
                return payload
            elif kind == "cancelled":
                from .jobs import Cancelled
                task.partial = payload
                raise Cancelled("cancelled by the user")
            else:
                raise RemoteError(*payload)

    def stop(self):
        if self._proc is not None and self._proc.is_alive():
            try:
                self._req.put(None)
                self._proc.join(2)
            finally:
                if self._proc.is_alive():
                    self._proc.terminate()
        self._proc = None


_WORKER = None


def worker() -> ProcessWorker:
    global _WORKER
    if _WORKER is None:
        _WORKER = ProcessWorker()
    return _WORKER
