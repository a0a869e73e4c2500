"""Python's garbage collector runs on the UI thread only while a window is open.

A Qt object caught in a reference cycle is destroyed by whichever thread runs the collector. When that
is a worker thread (a planning or photometry job allocating arrays), the QWidget destructor runs off
the GUI thread and the process can deadlock in shiboken's GIL hand-over: seen in CI as a hung
`test_mount_panel_goto_refusal_and_schedule_run` (the worker stuck in ``QObject::~QObject`` ->
``Shiboken::GilState::acquire`` from ``gc_collect_main``). So, as pyqtgraph's ``GarbageCollector`` does,
automatic collection is switched off while the first window lives and done on a UI-thread timer by
generation thresholds; closing the last window collects once and restores the previous setting.
"""
from __future__ import annotations

import gc

from PySide6.QtCore import QTimer

_users = 0
_timer: QTimer | None = None
_was_enabled = True


def _collect() -> None:
    t0, t1, t2 = gc.get_threshold()
    c0, c1, c2 = gc.get_count()
    if c0 > t0:
        gc.collect(0)
        if c1 > t1:
            gc.collect(1)
            if c2 > t2:
                gc.collect(2)


def acquire(interval_ms: int = 500) -> None:
    """Called on the UI thread by each window as it opens."""
    global _users, _timer, _was_enabled
    if _users == 0:
        _was_enabled = gc.isenabled()
        gc.disable()
        _timer = QTimer()
        _timer.timeout.connect(_collect)
        _timer.start(int(interval_ms))
    _users += 1


def release() -> None:
    """Called on the UI thread by each window as it closes; the last one restores automatic collection."""
    global _users, _timer
    if _users == 0:
        return
    _users -= 1
    if _users == 0:
        if _timer is not None:
            _timer.stop()
            _timer = None
        gc.collect()
        if _was_enabled:
            gc.enable()


def active() -> bool:
    return _users > 0
