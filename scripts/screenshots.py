"""Save a PNG of each view of the desk app into docs/screenshots/, as a user sees it under a real X
server (Xvfb). Run by ``make screenshots`` (scripts/screenshots.sh starts Xvfb).

A fixed, reproducible session: POGS, the bundled catalogue, the night of 2024-06-17 (the TLEs'
epoch), one simulated window with a frame, photometry of that frame, the mount panel driving the
bundled simulator. The inversion view inverts a synthetic light curve of the bundled "gem" (a torque-free
tumble under the thesis Phong, made here with lcsim_core) and scores it against that truth.

``--only NAME`` (e.g. ``--only 06_inversion``) saves just those views, skipping the work the others need.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
OUT = ROOT / "docs" / "screenshots"


def gem_lightcurve(path, n: int = 720, step_s: float = 15.0):
    """A tumbling gem (thesis Table 2.6 ω₀ and J) under a fixed Sun and a slowly moving observer, Î by the
    convex facet sum with the thesis Phong, written in the lcsim light-curve schema."""
    from lcsim_core.lightcurve import write_lightcurve
    from tests.inversion_helpers import tumble_table
    write_lightcurve(tumble_table("gem", n, step_s, start="2024-06-17T10:00:00"), path)
    return path


def inversion_shot(win, pump, shot, tmp):
    iv = win.inversion_view
    win.tabs.setCurrentWidget(iv)
    if getattr(iv, "start_inversion", None) is not None:
        iv.start(path=str(gem_lightcurve(tmp / "gem_tumble.ecsv")), truth="gem")
        pump(lambda: iv.job is None, 300)
        if iv.result is not None:
            iv.mesh_view.drag(25.0, -10.0)
    shot("06_inversion", iv)


def main() -> int:
    only = set()
    if "--only" in sys.argv:
        only = set(sys.argv[sys.argv.index("--only") + 1].split(","))
    if not os.environ.get("DISPLAY") and os.environ.get("QT_QPA_PLATFORM", "") != "offscreen":
        print("screenshots: no X display (run through scripts/screenshots.sh, which starts Xvfb)", file=sys.stderr)
        return 2
    from PySide6.QtCore import QSettings
    from PySide6.QtWidgets import QApplication

    app = QApplication(sys.argv[:1])
    from app.qt.window import MainWindow
    from lcsim_core.paths import TLE_DIR
    tmp = Path(tempfile.mkdtemp(prefix="lcsim-shots-"))
    win = MainWindow(settings=QSettings(str(tmp / "s.ini"), QSettings.IniFormat))
    win.errors.dialogs = False
    win.restore(station="pogs", catalog=str(TLE_DIR / "celestrak-weather-2024-06-17.tle"), date="2024-06-17")
    win.resize(1500, 950)
    win.show()

    def pump(cond=lambda: True, timeout=120.0):
        t0 = time.time()
        for _ in range(40):                  # follow-up jobs start a moment after a plan
            app.processEvents()
            time.sleep(0.02)
        while time.time() - t0 < timeout:
            app.processEvents()
            if not win.jobs and cond():
                break
            time.sleep(0.02)
        for _ in range(20):
            app.processEvents()
            time.sleep(0.01)

    def shot(name, widget=None):
        if only and name not in only:
            return
        OUT.mkdir(parents=True, exist_ok=True)
        if widget is not None:
            win.tabs.setCurrentWidget(widget)
        pump()
        path = OUT / f"{name}.png"
        win.grab().save(str(path))
        print("wrote", path.relative_to(ROOT))

    if only and only <= {"06_inversion"}:
        inversion_shot(win, pump, shot, tmp)
        print("errors shown in the window:", win.errors.messages)
        win.close()
        return 0
    sv = win.station_view
    shot("01_station_targets", sv)
    win.night_view.start_plan()
    pump()
    nv = win.night_view
    # cursor at a GEO window's middle
    nv._window_clicked(nv.windows_model.index(min(2, len(nv.windows_model.raw) - 1), 0))
    shot("02_night", nv)
    shot("03_schedule", win.schedule_view)
    sim = win.simulate_view
    for i in range(sim.window_box.count()):
        if "GOES 16" in sim.window_box.itemText(i):
            sim.window_box.setCurrentIndex(i)
            break
    sim.n_frames.setValue(1)
    sim.max_exp.setValue(90)
    sim.start(out_dir=tmp / "sim")
    pump(lambda: sim.job is None, 300)
    if sim.frames:
        fv = sim.frame_view
        h = sim.frames[0]["header"]
        x, y = float(h["OBJX"]), float(h["OBJY"])
        fv.plot.setRange(xRange=(x - 80, x + 80), yRange=(y - 80, y + 80), padding=0)
        fv.readout.setText(fv.pixel_info(x, y))
    shot("04_simulate", sim)
    pv = win.photometry_view
    frames_dir = tmp / "sim" / "frames"
    if frames_dir.is_dir():
        sat = None
        if sim.result is not None and sim.result.objects:
            sat = sim.result.objects[0].satnum
        pv.start(folder=str(frames_dir), tle=str(TLE_DIR / "celestrak-weather-2024-06-17.tle"), satnum=sat)
        pump(timeout=300)
        if pv.views and pv.views[0].get("aperture"):
            x, y, r = pv.views[0]["aperture"]
            pv.frame_view.plot.setRange(xRange=(x - 40, x + 40), yRange=(y - 40, y + 40), padding=0)
    shot("05_photometry", pv)
    inversion_shot(win, pump, shot, tmp)
    shot("07_albedo", win.albedo_view)
    mv = win.mount_view
    sched = win.schedule_view.schedule
    mv.set_schedule(sched, nv.result.catalog)
    port = mv.start_simulator(start_unix=float(sched.observations[0].start.unix) - 20.0, scale=20.0,
                              slew_rate_deg_s=30.0)
    mv.connect_mount(port)
    pump(lambda: "model" in mv.status.text(), 20)
    mv.goto_altaz(180.0, 50.0)
    pump(lambda: not mv._busy, 10)
    mv.poll()
    pump(lambda: not mv._busy, 5)
    mv.goto_altaz(180.0, 5.0)
    pump(lambda: bool(mv.refusals), 5)
    pump(lambda: False, 2)
    shot("08_mount", mv)
    mv.shutdown()
    print("errors shown in the window:", win.errors.messages)
    win.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
