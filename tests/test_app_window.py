"""The desk app's window: the plan it shows is plan_night's, bad inputs give visible messages and the
window stays usable, the not-yet-built views say so, settings persist."""
from __future__ import annotations

import numpy as np
import pytest

from test_app_support import NIGHT, STEP_S, make_window, wait_jobs

pytestmark = pytest.mark.timeout(120)


def test_plan_in_the_window_equals_plan_night(qtbot, tmp_path):
    from lcsim_core.observe import make_snr_fn
    from lcsim_core.orbit import Catalog
    from lcsim_core.paths import TLE_DIR
    from lcsim_core.plan import plan_night
    from station_config import load_station

    win = make_window(qtbot, tmp_path, plan=True)
    assert win.errors.messages == []
    st = load_station("pogs")
    ref = plan_night(Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle"), st, start=NIGHT, step_s=STEP_S,
                     snr_fn=make_snr_fn(st))
    m = win.night_view.windows_model
    assert len(m.raw) == len(ref.windows) > 5
    assert m.column("satnum") == [int(s) for s in ref.windows["satnum"]]
    assert m.column("name") == list(ref.windows["name"])
    assert [t.utc.isot for t in m.column("start")] == [t.utc.isot for t in ref.windows["start"]]
    assert [t.utc.isot for t in m.column("end")] == [t.utc.isot for t in ref.windows["end"]]
    assert np.allclose(m.column("peak_elevation_deg"), ref.windows["peak_elevation_deg"], rtol=0, atol=1e-9)
    assert m.column("snr") == list(ref.windows["snr"])
    om = win.night_view.objects_model
    assert om.column("reason") == list(ref.objects["reason"])
    # the readout at a window's middle: every constraint passes there (plan_night said observable)
    win.night_view.windows_table.selectRow(0)
    win.night_view._window_clicked(win.night_view.windows_model.index(0, 0))
    i = win.night_view.index
    row = [r for r in win.night_view.readout_model.raw if r[0] == ref.windows["name"][0]][0]
    el, lim, fsun, sep, moon_lim, snr, snr_lim = row[1:8]
    assert ref.observable[list(ref.names).index(row[0]), i]
    assert el > lim and fsun > 0 and sep > moon_lim and snr > snr_lim
    # the tracks' elevation is plan_night's elevation
    assert np.allclose(win.night_view.result.tracks.el_deg, ref.elevation_deg, atol=1e-6, equal_nan=True)
    assert "proxy" in win.night_view.snr_note.text() and "Lambertian sphere" in win.night_view.snr_note.text()


def test_schedule_from_the_window_and_export(qtbot, tmp_path):
    from astropy.table import Table
    win = make_window(qtbot, tmp_path, plan="inject")
    sv = win.schedule_view
    assert sv.schedule is not None and len(sv.model.raw) == len(sv.schedule.observations) > 3
    out = sv.export(tmp_path / "sched.ecsv")
    t = Table.read(out)
    assert list(t["satnum"]) == [o.satnum for o in sv.schedule.observations]
    assert "settle" in sv.note.text()
    # a priority change on the targets tab reorders who wins a conflict
    if sv.schedule.conflicts:
        c = sv.schedule.conflicts[0]
        win.station_view.set_priority(c["satnum"], 10)
        sv.build()
        wait_jobs(qtbot, win, 60)
        assert any(o.satnum == c["satnum"] for o in sv.schedule.observations)


def test_bad_inputs_give_visible_messages_and_the_app_stays_usable(qtbot, tmp_path):
    win = make_window(qtbot, tmp_path)
    bad_station = tmp_path / "bad.toml"
    bad_station.write_text("[station]\nname = 'X'\nlatitude_deg = 132.0\nlongitude_deg = 0\nheight_m = 0\n")
    assert not win.station_view.load_station(str(bad_station))
    qtbot.waitUntil(lambda: bool(win.errors.messages), timeout=2000)
    assert "bad.toml" in win.errors.messages[-1]
    assert "bad.toml" in win.error_label.text()
    assert win.station_view.station.name == "POGS"            # the previous station stays
    bad_tle = tmp_path / "bad.tle"
    bad_tle.write_text("GOES X\n1 41866U 16071A   24169.85396544 -.00000226  00000+0  00000+0 0  9999\n"
                       "2 41866   0.0697 254.6263 0000473 177.8557  66.3349  1.00272294 27794\n")
    n = len(win.errors.messages)
    assert not win.station_view.load_catalog(str(bad_tle))
    qtbot.waitUntil(lambda: len(win.errors.messages) > n, timeout=2000)
    assert "bad.tle" in win.errors.messages[-1] and "line 2" in win.errors.messages[-1]
    assert not win.station_view.load_catalog_text("this is not a TLE")
    qtbot.waitUntil(lambda: len(win.errors.messages) > n + 1, timeout=2000)
    # still usable: plan the night with the previous station and catalogue
    win.night_view.start_plan()
    wait_jobs(qtbot, win, 60)
    assert len(win.night_view.windows_model.raw) > 5


def test_uncaught_exception_goes_to_the_window(qtbot, tmp_path):
    import sys
    win = make_window(qtbot, tmp_path)
    old = sys.excepthook
    try:
        win.errors.install()
        try:
            raise RuntimeError("boom in a slot")
        except RuntimeError:
            sys.excepthook(*sys.exc_info())
        qtbot.waitUntil(lambda: any("boom in a slot" in m for m in win.errors.messages), timeout=2000)
    finally:
        sys.excepthook = old
    assert "boom in a slot" in win.messages.toPlainText()


def test_analysis_views_say_not_available_or_report_bad_input(qtbot, tmp_path):
    from app.qt.session import module_available
    win = make_window(qtbot, tmp_path)
    for view, mod in ((win.inversion_view, "lcsim_core.inversion"), (win.albedo_view, "lcsim_core.albedo")):
        if module_available(mod):
            assert view.available
            # wired: a bad light curve is a visible message
            bad = tmp_path / "bad.ecsv"
            bad.write_text("not a light curve\n")
            n = len(win.errors.messages)
            view.start(path=str(bad))
            wait_jobs(qtbot, win, 30)
            qtbot.waitUntil(lambda: len(win.errors.messages) > n, timeout=3000)
            assert "bad.ecsv" in win.errors.messages[-1] or "light" in win.errors.messages[-1].lower()
        else:
            assert "Not available yet" in view.message.text() and mod in view.message.text()


def test_settings_persist(qtbot, tmp_path):
    win = make_window(qtbot, tmp_path)
    win.night_view.step.setValue(120)
    win.tabs.setCurrentIndex(2)
    win.close()
    from PySide6.QtCore import QSettings

    from app.qt.window import MainWindow
    w2 = MainWindow(settings=QSettings(str(tmp_path / "settings.ini"), QSettings.IniFormat))
    w2.errors.dialogs = False
    qtbot.addWidget(w2)
    w2.restore()
    assert w2.station_view.station.name == "POGS"
    assert w2.station_view.night_date() == NIGHT
    assert w2.night_view.step.value() == 120 and w2.tabs.currentIndex() == 2
    assert "celestrak-weather" in w2.station_view.source_box.currentData()


def test_garbage_is_collected_on_the_ui_thread_while_a_window_lives(qtbot, tmp_path):
    """While a window is open automatic collection is off (a Qt object in a cycle collected by a worker
    thread deadlocked a test in CI) and a UI-thread timer collects instead; closing the last window
    restores it, so the rest of a process (the other tests) runs with the collector on."""
    import gc

    from app.qt import gcguard
    from test_app_support import make_window

    assert gc.isenabled()
    win = make_window(qtbot, tmp_path)
    assert gcguard.active() and not gc.isenabled()

    class Cycle:
        pass
    a = Cycle()
    a.me = a
    import weakref
    ref = weakref.ref(a)
    del a
    for _ in range(gc.get_threshold()[0] + 10):      # past the gen-0 threshold: the timer will collect
        Cycle()
        [[]]
    qtbot.waitUntil(lambda: ref() is None, timeout=5000)
    win.close()
    assert not gcguard.active() and gc.isenabled()
