"""The desk app's inversion view against the library: the same light curve inverted by the view (in its
worker) and by lcsim_core.inversion directly gives the same IoU and residuals; the mesh picture is drawn
and turns with a drag; a bad file is a visible message and the view stays usable."""
from __future__ import annotations

import numpy as np
import pytest

from tests.test_app_support import make_window, wait_jobs

SETTINGS = dict(n_candidates=500, resample_budget=600, observability_rank=False)


def _cube_lightcurve(path, n=400, step=20.0):
    """A tumbling 2 m cube (tests/inversion_helpers.tumble_table) written in the light-curve schema."""
    from lcsim_core.lightcurve import write_lightcurve
    from tests.inversion_helpers import tumble_table
    write_lightcurve(tumble_table("cube", n, step), path)
    return path


def _shown(view) -> dict:
    t = view.report_table
    return {t.item(i, 0).text(): t.item(i, 1).text() for i in range(t.rowCount())}


def test_inversion_view_matches_the_library(qtbot, tmp_path):
    from lcsim_core.inversion import invert_light_curves
    from lcsim_core.render import gl_unavailable_reason
    lc = _cube_lightcurve(tmp_path / "cube.ecsv")
    win = make_window(qtbot, tmp_path)
    view = win.inversion_view
    assert view.available
    win.tabs.setCurrentWidget(view)
    # a bad file first: a visible message naming it, and the view stays usable
    bad = tmp_path / "bad.ecsv"
    bad.write_text("this is not a light curve\n")
    n = len(win.errors.messages)
    view.start(path=str(bad), **SETTINGS)
    wait_jobs(qtbot, win, 30)
    qtbot.waitUntil(lambda: len(win.errors.messages) > n, timeout=3000)
    assert "bad.ecsv" in win.errors.messages[-1]
    assert "failed" in view.message.text() and "bad.ecsv" in view.message.text()
    assert view.run_btn.isEnabled() and view.result is None
    # the cube, with a truth
    view.start(path=str(lc), truth="cube", **SETTINGS)
    wait_jobs(qtbot, win, 60)
    qtbot.waitUntil(lambda: view.result is not None, timeout=3000)
    lib = invert_light_curves([str(lc)], "phong:C_d=0.5,C_s=0.5,n=10", truth="cube", **SETTINGS)
    shown = _shown(view)
    assert shown["IoU vs truth"] == f"{lib.iou:.4f}"
    assert shown["Hausdorff vs truth (of diameter)"] == f"{lib.hausdorff:.4f}"
    assert shown["fit residual (RMS / mean Î)"] == f"{lib.fit_residual_rms:.4%}"
    assert shown["re-simulated residual (RMS / mean Î)"] == f"{lib.residual_rms:.4%}"
    assert lib.iou > 0.9                                   # the inversion itself worked on a cube
    assert any(k.startswith("time: ") for k in shown) and "cond(GᵀG)" in shown
    scat = [it for it in view.egi_plot.getPlotItem().items if hasattr(it, "points")]
    assert scat and len(scat[0].points()) == int((lib.egi_merged.areas > 0).sum())
    # the mesh picture: drawn, not blank, and it turns with a drag
    if gl_unavailable_reason() is not None:
        pytest.skip("no GL context: " + gl_unavailable_reason())
    img0 = view.mesh_view.image
    assert img0 is not None and img0.astype(float).var() > 0
    from PySide6.QtCore import QEvent, QPoint, QPointF, Qt
    from PySide6.QtGui import QMouseEvent
    from PySide6.QtWidgets import QApplication
    mv = view.mesh_view
    c = QPoint(mv.width() // 2, mv.height() // 2)
    qtbot.mousePress(mv, Qt.LeftButton, pos=c)
    for k in range(1, 6):
        p = QPointF(c.x() + 12 * k, c.y() + 5 * k)
        QApplication.sendEvent(mv, QMouseEvent(QEvent.MouseMove, p, mv.mapToGlobal(p), Qt.NoButton,
                                               Qt.LeftButton, Qt.NoModifier))
    qtbot.mouseRelease(mv, Qt.LeftButton, pos=QPoint(c.x() + 60, c.y() + 25))
    img1 = mv.image
    assert img1.shape == img0.shape and np.abs(img1.astype(int) - img0.astype(int)).mean() > 1.0
    # Save mesh… through the core's writer
    import trimesh
    out = view.save_mesh(str(tmp_path / "shape.obj"))
    assert out and np.isclose(trimesh.load_mesh(out).volume, lib.mesh.volume, rtol=1e-6)
    # the inputs persist (QSettings): a new window shows the same truth and BRDF
    from PySide6.QtCore import QSettings

    from app.qt.window import MainWindow
    win.settings.sync()
    w2 = MainWindow(settings=QSettings(str(tmp_path / "settings.ini"), QSettings.IniFormat))
    qtbot.addWidget(w2)
    assert w2.inversion_view.truth.text() == "cube"
    assert w2.inversion_view.brdf.text() == "phong:C_d=0.5,C_s=0.5,n=10"


def test_errors_cancel_and_default_path(qtbot, tmp_path):
    from astropy.table import Table

    from lcsim_core.lightcurve import read_lightcurve, write_lightcurve
    lc = _cube_lightcurve(tmp_path / "cube.ecsv", n=200)
    dark = Table(read_lightcurve(lc).table, copy=True)
    dark["irradiance"] = 0.0 * dark["irradiance"]          # no signal: LowObservabilityError in the core
    write_lightcurve(dark, tmp_path / "dark.ecsv")
    win = make_window(qtbot, tmp_path)
    view = win.inversion_view
    n = len(win.errors.messages)
    view.start(path=str(tmp_path / "dark.ecsv"), **SETTINGS)
    wait_jobs(qtbot, win, 30)
    qtbot.waitUntil(lambda: len(win.errors.messages) > n, timeout=3000)
    assert "no signal" in win.errors.messages[-1] and "no signal" in view.message.text()
    assert win.errors.messages[-1].startswith("LowObservabilityError: ")
    assert view.result is None and view.run_btn.isEnabled()
    # a bad BRDF and an unknown truth model: each a visible message naming it
    for kw, word in ((dict(brdf="nosuch:x=1"), "nosuch"),
                     (dict(brdf="lambertian:C_d=0.5", truth="nosuchmodel"), "nosuchmodel")):
        n = len(win.errors.messages)
        view.start(path=str(lc), **kw, **SETTINGS)
        wait_jobs(qtbot, win, 30)
        qtbot.waitUntil(lambda: len(win.errors.messages) > n, timeout=3000)
        assert word in win.errors.messages[-1] and word in view.message.text()
        assert view.result is None and view.run_btn.isEnabled()
    view.truth.setText("")
    view.brdf.setText("phong:C_d=0.5,C_s=0.5,n=10")
    # cancel: the worker stops at its next progress report, nothing is shown as a result
    job = view.start(path=str(lc), n_candidates=4000)
    job.cancel()
    wait_jobs(qtbot, win, 30)
    qtbot.waitUntil(lambda: "cancelled" in view.message.text(), timeout=3000)
    assert view.result is None and view.run_btn.isEnabled()
    # no path given: the Simulate tab's last light curve is the default (as the albedo view does)
    from types import SimpleNamespace
    view.path.setText("")
    win.simulate_view.result = SimpleNamespace(objects=[SimpleNamespace(paths={"lightcurve": str(lc)})])
    view.start(**SETTINGS)
    wait_jobs(qtbot, win, 60)
    qtbot.waitUntil(lambda: view.result is not None, timeout=3000)
    assert view.path.text() == str(lc) and view.result.n_obs == 200
