"""Photometry: a folder of FITS frames (real or simulated) and a TLE -> lcsim_core.photometry.process_night
in a worker with progress; the image with detections, the identified object and its aperture; the
measured light curve over the prediction (the Simulate tab's) with residuals."""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (QFileDialog, QHBoxLayout, QLabel, QLineEdit, QPushButton, QSplitter, QVBoxLayout,
                               QWidget)

from . import plots
from .frame_view import FrameView, stretch
from .night_view import _table
from .tablemodel import RowsModel

ROW_COLS = ["frame", "time", "x", "y", "magnitude", "magnitude_err", "calibration", "n_zp_stars", "confidence",
            "flag_names", "note"]
FITS_GLOBS = ("*.fits", "*.fit", "*.fts", "*.fits.gz")


def frame_paths(folder) -> list[Path]:
    d = Path(folder)
    return sorted({p for g in FITS_GLOBS for p in d.glob(g)})


def run_photometry(paths, tle, station, out_path, task, satnum=None):
    """Worker: lcsim_core.photometry.process_night over the frames (its progress and cancel protocol; a bad
    frame is a bad_frame row), then each frame's overlays (background, detections, aperture)."""
    from lcsim_core.photometry import PhotometryConfig, process_night
    from lcsim_core.photometry.background import estimate_background
    from lcsim_core.photometry.detect import detect_sources
    from lcsim_core.photometry.fitsframe import read_frame

    cfg = PhotometryConfig()
    if out_path is None:
        out_path = Path(tempfile.mkdtemp(prefix="lcsim-phot-")) / "photometry.ecsv"
    relay = lambda ev: task._signals.progress.emit(ev.stage, int(ev.done), int(ev.total or 0),  # noqa: E731
                                                   str(ev.message or ev.item))
    table = process_night(paths, out_path, tle=tle, satnum=satnum, station=station, config=cfg, progress=relay,
                          cancel=task.cancel_event)
    views = []
    for i, (p, row) in enumerate(zip(paths, table)):
        task.report("overlays", i, len(paths), Path(p).name)
        view = dict(path=str(p))
        try:
            fr = read_frame(p, station=station)
            bkg = estimate_background(fr.data, box=cfg.mesh_px)
            fwhm = float(row["fwhm_px"]) if np.isfinite(row["fwhm_px"]) else cfg.default_fwhm_px
            src = detect_sources(fr.data, bkg, fwhm / 2.3548, nsigma=cfg.detect_nsigma, min_area=cfg.min_area)
            view.update(data=fr.data, display=stretch(fr.data), wcs=fr.wcs, det=(np.asarray(src.x), np.asarray(src.y)),
                        aperture=(float(row["x"]), float(row["y"]), cfg.aperture_fwhm * fwhm)
                        if np.isfinite(row["x"]) else None)
        except Exception as exc:  # noqa: BLE001 - the row already says why the frame is bad
            view.update(data=None, error=f"{type(exc).__name__}: {exc}")
        views.append(view)
    table.meta["written_to"] = str(out_path)
    return table, views


class PhotometryView(QWidget):
    def __init__(self, window):
        super().__init__()
        self.win = window
        self.table = None
        self.views = []
        self.folder = QLineEdit()
        self.folder.setPlaceholderText("folder of FITS frames")
        self.folder_btn = QPushButton("Frames folder…")
        self.tle = QLineEdit()
        self.tle.setPlaceholderText("TLE file (default: the current catalogue)")
        self.tle_btn = QPushButton("TLE…")
        self.object = QLineEdit()
        self.object.setPlaceholderText("object: NORAD number (needed when the TLE file holds several)")
        self.run_btn = QPushButton("Extract photometry")
        self.run_btn.setObjectName("phot_run")
        self.status = QLabel("Open a folder of frames (a simulation's frames/ folder works).")
        self.status.setWordWrap(True)
        self.status.setObjectName("phot_status")
        top = QHBoxLayout()
        for w in (self.folder, self.folder_btn, self.tle, self.tle_btn, self.object, self.run_btn):
            top.addWidget(w)
        self.model = RowsModel(ROW_COLS)
        self.rows = _table(self.model)
        self.rows.setObjectName("phot_table")
        self.rows.clicked.connect(lambda ix: self.show_frame(ix.row()))
        self.frame_view = FrameView()
        self.lc = pg.PlotWidget(axisItems={"bottom": plots.time_axis()})
        self.lc.setLabel("left", "magnitude")
        self.lc.invertY(True)
        self.res = pg.PlotWidget(axisItems={"bottom": plots.time_axis()})
        self.res.setLabel("left", "measured − predicted (mag)")
        self.res.setXLink(self.lc)
        right = QSplitter(Qt.Vertical)
        right.addWidget(self.lc)
        right.addWidget(self.res)
        right.addWidget(self.rows)
        split = QSplitter(Qt.Horizontal)
        split.addWidget(self.frame_view)
        split.addWidget(right)
        lay = QVBoxLayout(self)
        lay.addLayout(top)
        lay.addWidget(self.status)
        lay.addWidget(split, 1)
        self.folder_btn.clicked.connect(self._pick_folder)
        self.tle_btn.clicked.connect(self._pick_tle)
        self.run_btn.clicked.connect(lambda: self.start())
        last = self.win.settings.value("frames_folder")
        if last:
            self.folder.setText(str(last))

    def _pick_folder(self):
        d = QFileDialog.getExistingDirectory(self, "Frames folder", self.folder.text())
        if d:
            self.folder.setText(d)

    def _pick_tle(self):
        path, _ = QFileDialog.getOpenFileName(self, "TLE file", "", "TLE (*.tle *.txt);;All files (*)")
        if path:
            self.tle.setText(path)

    def start(self, folder=None, tle=None, satnum=None):
        folder = folder or self.folder.text().strip()
        if folder:
            self.folder.setText(str(folder))
        paths = frame_paths(folder) if folder and Path(folder).is_dir() else []
        if not paths:
            self.win.errors.report(f"no FITS frames in {folder or '(no folder chosen)'}")
            return None
        self.win.settings.setValue("frames_folder", str(folder))
        tle = tle or self.tle.text().strip() or self.win.station_view.catalog
        if satnum is not None:
            self.object.setText(str(satnum))
        txt = self.object.text().strip()
        try:
            satnum = int(txt) if txt else None
        except ValueError:
            self.win.errors.report(f"object {txt!r}: give the NORAD catalogue number")
            return None
        station = self.win.station_view.station
        import os
        out = Path(folder) / "photometry.ecsv" if os.access(folder, os.W_OK) else None
        self.run_btn.setEnabled(False)
        self.status.setText(f"measuring {len(paths)} frame(s)…")
        return self.win.run_job(lambda task: run_photometry(paths, tle, station, out, task, satnum), "photometry",
                                on_done=self._done, on_end=lambda: self.run_btn.setEnabled(True),
                                on_cancel=self._cancelled,
                                on_progress=lambda s, d, t, m: self.status.setText(f"{s} {d}/{t}: {m}"))

    def _done(self, out):
        table, views = out
        self.table, self.views = table, views
        from lcsim_core.lightcurve import Flag
        colors = {i: QColor(255, 220, 220) for i, r in enumerate(table)
                  if int(r["flags"]) & int(Flag.BAD_FRAME) or not np.isfinite(r["magnitude"])}
        self.model.set_table(table, [c for c in ROW_COLS if c in table.colnames], colors)
        n_bad = int(sum(1 for v in views if v.get("data") is None))
        n_ok = int(np.sum(np.isfinite(np.asarray(table["magnitude"], float))))
        notes = [f"{r['frame']}: {r['note']}" for r in table if r["note"]]
        self.status.setText(f"{len(table)} frame(s): {n_ok} measured, {n_bad} unreadable; light curve in "
                            f"{table.meta.get('written_to', '?')}"
                            + ("".join(f"<br>{n}" for n in notes[:5])))
        self._plot()
        first = next((i for i, v in enumerate(views) if v.get("data") is not None), None)
        if first is not None:
            self.show_frame(first)
        for n in notes:
            if "Error" in n:
                self.win.log("photometry: " + n)

    def _cancelled(self, partial):
        n = 0 if partial is None else len(partial)
        self.status.setText(f"INCOMPLETE (cancelled): {n} finished frame(s) kept in the light-curve file")
        if partial is not None and len(partial):
            self.table, self.views = partial, []
            self.model.set_table(partial, [c for c in ROW_COLS if c in partial.colnames])
            self._plot()

    def _plot(self):
        lc, rs = self.lc.getPlotItem(), self.res.getPlotItem()
        lc.clear()
        rs.clear()
        plots.fresh_legend(lc)
        t = self.table
        ok = np.isfinite(np.asarray(t["magnitude"], float))
        if not ok.any():
            return
        from astropy.time import Time
        x = Time(t["time"][ok]).unix
        mag = np.asarray(t["magnitude"], float)[ok]
        err = np.nan_to_num(np.asarray(t["magnitude_err"], float)[ok])
        lc.addItem(pg.ErrorBarItem(x=x, y=mag, height=2 * err, pen=pg.mkPen((60, 60, 60))))
        lc.plot(x, mag, pen=None, symbol="o", symbolSize=6, symbolBrush=(20, 90, 200), name="measured")
        pred = self._prediction()
        if pred is not None:
            px, pm = pred
            lc.plot(px, pm, pen=pg.mkPen((200, 60, 0)), name="predicted (Simulate tab, noise-free)")
            inside = (x >= px.min()) & (x <= px.max())
            if inside.any():
                r = mag[inside] - np.interp(x[inside], px, pm)
                rs.addItem(pg.InfiniteLine(pos=0, angle=0, pen=pg.mkPen((150, 150, 150))))
                rs.addItem(pg.ErrorBarItem(x=x[inside], y=r, height=2 * err[inside], pen=pg.mkPen((60, 60, 60))))
                rs.plot(x[inside], r, pen=None, symbol="o", symbolSize=6, symbolBrush=(20, 90, 200))

    def _prediction(self):
        res = getattr(self.win.simulate_view, "result", None)
        if res is None or not res.objects:
            return None
        t = res.objects[0].table
        col = "magnitude_true" if "magnitude_true" in t.colnames else "magnitude"
        m = np.asarray(t[col], float)
        ok = np.isfinite(m)
        if not ok.any():
            return None
        return np.asarray(t["time"].unix)[ok], m[ok]

    def show_frame(self, i):
        if not (0 <= i < len(self.views)):
            return
        v = self.views[i]
        if v.get("data") is None:
            self.frame_view.title.setText(f"{Path(v['path']).name}: cannot be shown ({v.get('error', '')})")
            return
        ap = v.get("aperture")
        self.frame_view.set_frame(v["data"], v["display"], v["wcs"],
                                  title=f"{Path(v['path']).name} (□ detections, red ○ object, green ○ aperture)",
                                  detections_xy=v["det"], object_xy=ap[:2] if ap else None, aperture=ap)
