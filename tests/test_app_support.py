"""Shared rig for the desk-app tests (no tests here): a window with its own settings file, no dialogs,
POGS + the bundled catalogue + a fixed night, and helpers that wait on its workers."""
from __future__ import annotations

import time

import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")
pytest.importorskip("pytestqt")

NIGHT = "2024-06-17"          # the bundled TLEs' epoch: elements are fresh for this night
STEP_S = 60.0


def make_window(qtbot, tmp_path, plan=False):
    from PySide6.QtCore import QSettings

    from app.qt.window import MainWindow
    from lcsim_core.paths import TLE_DIR
    settings = QSettings(str(tmp_path / "settings.ini"), QSettings.IniFormat)
    win = MainWindow(settings=settings)
    win.errors.dialogs = False
    qtbot.addWidget(win)
    win.restore(station="pogs", catalog=str(TLE_DIR / "celestrak-weather-2024-06-17.tle"), date=NIGHT)
    win.night_view.step.setValue(STEP_S)
    win.show()
    if plan:
        win.night_view.start_plan()
        wait_jobs(qtbot, win, 60)
    return win


def wait_jobs(qtbot, win, timeout_s: float):
    qtbot.waitUntil(lambda: not win.jobs, timeout=int(timeout_s * 1000))
    qtbot.wait(50)


def wait_until(qtbot, cond, timeout_s: float):
    qtbot.waitUntil(cond, timeout=int(timeout_s * 1000))


class Ticker:
    """A UI-thread QTimer recording when it fired: the longest gap is the longest UI stall."""

    def __init__(self, interval_ms=20):
        from PySide6.QtCore import QTimer
        self.times = []
        self.timer = QTimer()
        self.timer.setInterval(interval_ms)
        self.timer.timeout.connect(lambda: self.times.append(time.perf_counter()))

    def start(self):
        self.times = [time.perf_counter()]
        self.timer.start()

    def stop(self) -> float:
        self.timer.stop()
        self.times.append(time.perf_counter())
        return max(b - a for a, b in zip(self.times[:-1], self.times[1:]))
