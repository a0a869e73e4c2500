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


def small_station_file(directory) -> str:
    """POGS with a 512 x 512 sensor (same optics and pixels): frames 64x smaller, the plan unchanged."""
    from station_config import load_station
    src = open(load_station("pogs").source).read().replace("pixels = [4096, 4096]", "pixels = [512, 512]")
    assert "pixels = [512, 512]" in src
    path = directory / "pogs512.toml"
    path.write_text(src)
    return str(path)


_PLANS: dict = {}


def planned(station_path: str):
    """One plan per station file for the whole test session (the window test checks the click path)."""
    key = open(station_path).read() if station_path != "pogs" else "pogs"
    if key not in _PLANS:
        from app.qt import session
        from lcsim_core.orbit import Catalog
        from lcsim_core.paths import TLE_DIR
        from station_config import load_station
        _PLANS[key] = session.plan(Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle"),
                                   load_station(station_path), NIGHT, STEP_S)
    return _PLANS[key]


def make_window(qtbot, tmp_path, plan=False, station="pogs"):
    """plan: False, True (click Plan and wait) or "inject" (show the session's cached plan, as the
    worker would hand it over)."""
    from PySide6.QtCore import QSettings

    from app.qt.window import MainWindow
    from lcsim_core.paths import TLE_DIR
    settings = QSettings(str(tmp_path / "settings.ini"), QSettings.IniFormat)
    win = MainWindow(settings=settings)
    win.errors.dialogs = False
    qtbot.addWidget(win)
    win.restore(station=station, catalog=str(TLE_DIR / "celestrak-weather-2024-06-17.tle"), date=NIGHT)
    win.night_view.step.setValue(STEP_S)
    win.show()
    if plan == "inject":
        result = planned(station)
        assert win.station_view.station == result.plan.station
        win.night_view.show_result(result)
        wait_jobs(qtbot, win, 60)
    elif plan:
        win.night_view.start_plan()
        wait_jobs(qtbot, win, 60)
    return win


def wait_jobs(qtbot, win, timeout_s: float):
    """Until no worker job runs (the plan's follow-ups start 0.3-0.6 s after it: wait past them too)."""
    qtbot.wait(700)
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
