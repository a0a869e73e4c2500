"""The desk app's inversion view: the UI thread's longest stall while a 2,000-candidate inversion of a
tumbling gem (720 points, truth: the bundled gem) runs in the worker process vs in a pool thread, and the
cost of one mesh redraw on the UI thread (a drag). Run: QT_QPA_PLATFORM=offscreen python
tests/bench/bench_app_inversion.py"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main():
    import os
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "scripts"))
    import numpy as np
    from PySide6.QtCore import QSettings, QTimer
    from PySide6.QtWidgets import QApplication
    app = QApplication([])
    from app.qt.window import MainWindow
    from screenshots import gem_lightcurve
    tmp = Path(tempfile.mkdtemp())
    win = MainWindow(settings=QSettings(str(tmp / "s.ini"), QSettings.IniFormat))
    win.errors.dialogs = False
    win.show()
    lc = gem_lightcurve(tmp / "gem.ecsv")
    iv = win.inversion_view
    lines = []
    for mode in (True, False):
        iv.in_process = mode
        ticks = []
        t = QTimer()
        t.timeout.connect(lambda: ticks.append(time.perf_counter()))
        t.start(20)
        t0 = time.perf_counter()
        iv.start(path=str(lc), truth="gem")
        while iv.job is not None or time.perf_counter() - t0 < 0.5:
            app.processEvents()
            time.sleep(0.005)
        t1 = time.perf_counter()
        t.stop()
        g = np.diff([x for x in ticks if t0 <= x <= t1])
        lines.append(f"{'worker process' if mode else 'pool thread   '}: inversion {t1 - t0:.2f} s, UI timer (20 ms) "
              f"gaps: max {g.max() * 1e3:.0f} ms, p99 {np.percentile(g, 99) * 1e3:.0f} ms; IoU {iv.result.iou:.4f}")
    mv = iv.mesh_view
    s = time.perf_counter()
    for _ in range(20):
        mv.drag(5, 2)
    lines.append(f"mesh redraw on the UI thread: {(time.perf_counter() - s) / 20 * 1e3:.1f} ms per frame at "
          f"{mv.width()}x{mv.height()} ({len(iv.result.mesh.faces)} faces)")
    lines.append(f"errors shown: {win.errors.messages}")
    text = "\n".join(lines)
    print(text)
    out = ROOT / "tests" / "bench" / "results"
    out.mkdir(exist_ok=True)
    (out / "app_inversion.md").write_text("# desk app inversion view\n\n```\n" + text + "\n```\n")


if __name__ == "__main__":
    main()
