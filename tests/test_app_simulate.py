"""Simulate view: simulate_night runs in a worker while the UI thread keeps ticking; cancel keeps the
finished objects (files complete), leaves nothing of the unfinished one, and marks the run incomplete."""
from __future__ import annotations

import numpy as np
import pytest

from test_app_support import Ticker, make_window, small_station_file, wait_jobs

pytestmark = pytest.mark.timeout(180)


def _pick_window(sv, name_part):
    for i in range(sv.window_box.count()):
        if name_part in sv.window_box.itemText(i):
            sv.window_box.setCurrentIndex(i)
            return i
    raise AssertionError(name_part)


def test_simulation_runs_in_a_worker_and_the_ui_keeps_ticking(qtbot, tmp_path):
    win = make_window(qtbot, tmp_path, plan="inject", station=small_station_file(tmp_path))
    sv = win.simulate_view
    _pick_window(sv, "NOAA 18")
    sv.n_frames.setValue(1)
    sv.max_exp.setValue(24)
    tick = Ticker(20)
    tick.start()
    job = sv.start(out_dir=tmp_path / "sim")
    assert job is not None
    wait_jobs(qtbot, win, 120)
    gap = tick.stop()
    assert win.errors.messages == [], win.errors.messages
    assert sv.state == "done"
    assert gap < 1.0, f"UI thread stalled {gap:.2f} s"
    assert len(tick.times) > 20
    res = sv.result
    assert len(res.objects) == 1 and res.objects[0].name == "NOAA 18"
    tab = res.objects[0].table
    # the curve on screen is the simulation's
    item = [c for c in sv.mag_plot.getPlotItem().listDataItems() if c.name() == "NOAA 18"][0]
    x, y = item.getData()
    assert np.allclose(x, tab["time"].unix) and np.allclose(y, np.asarray(tab["magnitude"], float), equal_nan=True)
    # a frame is shown with the object marker at its header position and a WCS readout
    assert sv.frames and sv.frame_view.data is not None
    h = sv.frames[0]["header"]
    ox, oy = sv.frame_view.obj.getData()
    assert ox[0] == pytest.approx(h["OBJX"]) and oy[0] == pytest.approx(h["OBJY"])
    text = sv.frame_view.pixel_info(h["OBJX"], h["OBJY"])
    assert "RA" in text and "Dec" in text and "value" in text
    from astropy.coordinates import SkyCoord
    ra, dec = sv.frames[0]["wcs"].pixel_to_world_values(h["OBJX"], h["OBJY"])
    assert SkyCoord(ra, dec, unit="deg").separation(SkyCoord(h["RA"], h["DEC"], unit="deg")).arcsec < 5


def test_cancel_keeps_finished_objects_and_nothing_of_the_unfinished(qtbot, tmp_path):
    from astropy.table import Table
    win = make_window(qtbot, tmp_path, plan="inject")
    sv = win.simulate_view
    sv.window_box.setCurrentIndex(sv.window_box.count() - 1)      # every planned window
    sv.n_frames.setValue(0)
    sv.max_exp.setValue(12)
    sv.max_obj.setValue(6)
    out = tmp_path / "sim"
    job = sv.start(out_dir=out)
    seen = []

    def on_progress(stage, done, total, msg):
        seen.append(stage)
        if stage.startswith("window 3/"):
            job.cancel()
    job.signals.progress.connect(on_progress)
    wait_jobs(qtbot, win, 150)
    qtbot.wait(200)
    assert sv.state == "cancelled", (sv.state, seen[-3:], win.errors.messages)
    assert "INCOMPLETE" in sv.status.text()
    res = sv.result
    assert res is not None and res.interrupted
    finished = {o.satnum for o in res.objects}
    assert 1 <= len(finished) < 6
    files = sorted(p.name for p in out.glob("*.ecsv") if p.name != "simulation.ecsv")
    assert len(files) == len(finished)                           # nothing of the unfinished one
    for p in out.glob("*.ecsv"):
        Table.read(p)                                            # every file on disk complete
    summary = Table.read(out / "simulation.ecsv")
    assert set(int(s) for s in summary["satnum"]) == finished
    assert win.errors.messages == []
