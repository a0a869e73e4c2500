"""Simulate: a window, a model (bundled or .obj), a BRDF and an attitude -> lcsim_core.night.simulate_night
in a worker (progress, cancel); the predicted light curve (magnitude and SNR against time, flags) and
the synthetic FITS frames in the image view."""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import (QComboBox, QFileDialog, QFormLayout, QHBoxLayout, QLabel, QLineEdit, QPushButton,
                               QSpinBox, QSplitter, QVBoxLayout, QWidget)

from . import plots
from .frame_view import FrameView, stretch

ALL_WINDOWS = "__all__"


def simulate(plan, catalog, station, choice, model, brdf, attitude, frames, max_exposures, max_objects, seed, out_dir,
             progress=None, cancel=None):
    """One window (choice = window row) or every planned window (ALL_WINDOWS): lcsim_core.night.simulate_night.
    Runs in the worker process (:mod:`app.qt.procworker`)."""
    from lcsim_core.night import simulate_night
    from lcsim_core.orbit import Catalog
    if isinstance(catalog, str):
        catalog = Catalog.from_text(catalog)
    import inspect
    kw = dict(model=model or None, brdf=brdf or None, attitude=attitude or None, frames=int(frames),
              rng=np.random.default_rng(int(seed)), progress=progress, out_dir=out_dir,
              max_exposures=int(max_exposures) or None)
    if "cancel" in inspect.signature(simulate_night).parameters:
        kw["cancel"] = cancel
    elif cancel is not None:                  # before the protocol: stop from the progress callback
        from .procworker import _Stop

        def relay(ev, _p=progress):
            _p(ev)
            if cancel():
                raise _Stop("cancelled by the user")
        kw["progress"] = relay
    if choice == ALL_WINDOWS:
        res = simulate_night(plan, station, catalog=catalog, max_objects=int(max_objects) or None, **kw)
    else:
        w = plan.windows[int(choice)]
        res = simulate_night(catalog.select([int(w["satnum"])]), station, start=w["start"], stop=w["end"], **kw)
    # the catalogue stars of each frame are looked up here too: the first Gaia load holds the
    # interpreter lock for a second, which the window's process must not feel
    from lcsim_core.synth import read_frame
    stars = {}
    for o in res.objects:
        for path in list(o.paths.get("frames", []))[:FRAME_LIMIT]:
            data, header, wcs = read_frame(path)
            stars[str(path)] = frame_stars(wcs, data.shape, header)
    return res, stars


def run_simulation(plan_result, choice, model, brdf, attitude, frames, max_exposures, max_objects, seed, out_dir,
                   task):
    """The pool-thread side: the simulation in the worker process, then its frames read for display."""
    from .procworker import worker
    task.report("scene", 0, 0, "setting up")
    p = plan_result.plan
    # the catalogue travels as its own element lines (sgp4's Satrec objects do not pickle)
    lines = "\n".join(x for o in plan_result.catalog.objects for t in o.tles
                      for x in ((t.name,) if t.name else ()) + (t.line1, t.line2))
    args = (p, lines, p.station, choice, model, brdf, attitude, frames, max_exposures, max_objects,
            seed, str(out_dir))
    res, stars = worker().call("app.qt.simulate_view.simulate", args, task)
    task.report("frames", 0, 0, "reading frames")
    return res, load_frames(res, task, stars=stars)


FRAME_LIMIT = 12


def load_frames(res, task=None, limit=FRAME_LIMIT, stars=None):
    """Read the result's FITS frames (lcsim_core.synth.read_frame) and stretch them for display."""
    from lcsim_core.synth import read_frame
    out = []
    for o in res.objects:
        for path in list(o.paths.get("frames", []))[:limit]:
            if task is not None:
                task.check()
            data, header, wcs = read_frame(path)
            out.append(dict(path=str(path), name=o.name, data=data, display=stretch(data), wcs=wcs, header=header,
                            stars=(stars or {}).get(str(path)) if stars is not None
                            else frame_stars(wcs, data.shape, header)))
    return out


def frame_stars(wcs, shape, header):
    """Catalogue stars in a frame (lcsim_core.photometry.stars_in_frame, Gaia with proper motion)."""
    from astropy.time import Time

    from lcsim_core.photometry.calibrate import stars_in_frame
    try:
        t = Time(header.get("DATE-MID") or header["DATE-OBS"], scale="utc")
        s = stars_in_frame(wcs, shape, t)
        return np.asarray(s["x"]), np.asarray(s["y"])
    except Exception:  # noqa: BLE001 - markers are a help, not a requirement
        return None


class SimulateView(QWidget):
    def __init__(self, window):
        super().__init__()
        self.win = window
        self.plan_result = None
        self.result = None
        self.frames = []
        self.job = None
        self.state = "idle"
        self.window_box = QComboBox()
        self.window_box.setObjectName("sim_window")
        self.model_box = QComboBox()
        self.model_box.setObjectName("sim_model")
        self.obj_btn = QPushButton("Model .obj…")
        self.brdf = QLineEdit()
        self.brdf.setPlaceholderText("default per material, or e.g. lambertian  |  cook_torrance:roughness=0.3")
        self.attitude = QLineEdit()
        self.attitude.setPlaceholderText("default by object kind, or nadir | fixed | spin:2 | tumble:1")
        self.n_frames = QSpinBox()
        self.n_frames.setRange(0, 20)
        self.n_frames.setValue(1)
        self.max_exp = QSpinBox()
        self.max_exp.setRange(0, 100000)
        self.max_exp.setValue(120)
        self.max_exp.setSpecialValueText("no cap")
        self.max_obj = QSpinBox()
        self.max_obj.setRange(1, 1000)
        self.max_obj.setValue(3)
        self.seed = QSpinBox()
        self.seed.setRange(0, 2 ** 31 - 1)
        self.seed.setValue(1)
        self.run_btn = QPushButton("Simulate (Ctrl+R)")
        self.run_btn.setObjectName("sim_run")
        self.cancel_btn = QPushButton("Cancel")
        self.cancel_btn.setEnabled(False)
        self.status = QLabel("Plan the night first, then pick a window.")
        self.status.setWordWrap(True)
        self.status.setObjectName("sim_status")
        form = QFormLayout()
        form.addRow("window", self.window_box)
        mrow = QHBoxLayout()
        mrow.addWidget(self.model_box, 1)
        mrow.addWidget(self.obj_btn)
        form.addRow("model", mrow)
        form.addRow("BRDF", self.brdf)
        form.addRow("attitude", self.attitude)
        nrow = QHBoxLayout()
        for lab, w in (("frames/window", self.n_frames), ("max exposures/window", self.max_exp),
                       ("max objects", self.max_obj), ("seed", self.seed)):
            nrow.addWidget(QLabel(lab))
            nrow.addWidget(w)
        form.addRow(nrow)
        brow = QHBoxLayout()
        brow.addWidget(self.run_btn)
        brow.addWidget(self.cancel_btn)
        brow.addStretch(1)
        form.addRow(brow)
        form.addRow(self.status)
        self.mag_plot = pg.PlotWidget(axisItems={"bottom": plots.time_axis()})
        self.mag_plot.setObjectName("mag_plot")
        self.mag_plot.setLabel("left", "magnitude")
        self.mag_plot.invertY(True)
        self.snr_plot = pg.PlotWidget(axisItems={"bottom": plots.time_axis()})
        self.snr_plot.setLabel("left", "SNR")
        self.snr_plot.setLabel("bottom", "UTC (mid-exposure)")
        self.snr_plot.setXLink(self.mag_plot)
        self.flag_label = QLabel("")
        self.flag_label.setWordWrap(True)
        self.frame_box = QComboBox()
        self.frame_view = FrameView()
        self.frame_view.setObjectName("sim_frame")

        left = QWidget()
        ll = QVBoxLayout(left)
        ll.addLayout(form)
        ll.addWidget(self.mag_plot, 2)
        ll.addWidget(self.snr_plot, 1)
        ll.addWidget(self.flag_label)
        right = QWidget()
        rl = QVBoxLayout(right)
        rl.addWidget(self.frame_box)
        rl.addWidget(self.frame_view, 1)
        split = QSplitter(Qt.Horizontal)
        split.addWidget(left)
        split.addWidget(right)
        split.setStretchFactor(0, 1)
        split.setStretchFactor(1, 1)
        lay = QVBoxLayout(self)
        lay.addWidget(split)
        self.run_btn.clicked.connect(self.start)
        self.cancel_btn.clicked.connect(self.cancel)
        self.obj_btn.clicked.connect(self._pick_obj)
        self.frame_box.currentIndexChanged.connect(self._show_frame)
        self.model_box.addItem("default (by object kind)", "")
        self.model_box.addItem("box_wing (Sun-tracking panels)", "box_wing")

    def warm_up(self):
        """Import the simulation chain (lcsim_core.night: trimesh, scipy, moderngl; seconds cold) in a worker
        after the window is up, then list the bundled models: the start stays fast and the UI never waits."""
        if getattr(self, "_warm", None) is not None:
            return self._warm
        def load(task):
            from .procworker import worker
            worker().start()                         # the simulation process imports in parallel
            import lcsim_core.night  # noqa: F401  (the chain a simulation needs)
            try:
                from lcsim_core.scene import bundled_models
            except ImportError:      # before the scene module split
                from lcsim_core.night import bundled_models
            return bundled_models()
        self._warm = self.win.run_job(load, "loading the simulation modules", on_done=self._fill_models)
        return self._warm

    def _fill_models(self, names):
        have = {self.model_box.itemData(i) for i in range(self.model_box.count())}
        for m in names:
            if m not in have:
                self.model_box.addItem(m, m)

    def _pick_obj(self):
        path, _ = QFileDialog.getOpenFileName(self, "Model", "", "Wavefront OBJ (*.obj)")
        if path:
            self.model_box.addItem(Path(path).name, path)
            self.model_box.setCurrentIndex(self.model_box.count() - 1)

    def set_plan(self, result):
        self.plan_result = result
        self.window_box.clear()
        w = result.plan.windows
        for i, r in enumerate(w):
            self.window_box.addItem(f"{r['name']} ({r['satnum']})  {r['start'].utc.iso[11:19]}–{r['end'].utc.iso[11:19]}"
                                    f"  peak {r['peak_elevation_deg']:.0f}°", i)
        self.window_box.addItem("every planned window (up to 'max objects')", ALL_WINDOWS)
        self.status.setText(f"{len(w)} windows planned; pick one and simulate.")

    def start(self, out_dir=None):
        if self.plan_result is None or self.window_box.count() == 0:
            self.win.errors.report("plan the night first (Night tab)")
            return None
        if self.job is not None:
            self.win.errors.report("a simulation is already running")
            return None
        choice = self.window_box.currentData()
        out = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="lcsim-sim-"))
        args = (self.plan_result, choice, self.model_box.currentData(), self.brdf.text().strip(),
                self.attitude.text().strip(), self.n_frames.value(), self.max_exp.value(), self.max_obj.value(),
                self.seed.value(), out)
        self.out_dir = out
        self.state = "running"
        self.run_btn.setEnabled(False)
        self.cancel_btn.setEnabled(True)
        self.status.setText(f"simulating into {out} …")
        self.job = self.win.run_job(lambda task: run_simulation(*args, task), "simulate", on_done=self._done,
                                    on_cancel=self._cancelled, on_end=self._end, on_progress=self._progress)
        return self.job

    def cancel(self):
        if self.job is not None:
            self.job.cancel()
            self.status.setText("cancelling… (stops at the next chunk of exposures)")

    def _progress(self, stage, done, total, msg):
        self.status.setText(f"{stage}: {done}/{total} exposures" if total else stage)

    def _end(self):
        self.job = None
        self.run_btn.setEnabled(True)
        self.cancel_btn.setEnabled(False)

    def _done(self, out):
        res, frames = out
        self.state = "done"
        self.show_result(res, frames)

    def _cancelled(self, partial):
        self.state = "cancelled"
        n = len(partial.objects) if partial is not None else 0
        self.result = partial
        self.status.setText(f"INCOMPLETE (cancelled): {n} finished object(s) kept in {self.out_dir}; "
                            "the unfinished one left nothing behind.")
        if partial is not None and partial.objects:
            self.show_result(partial, [], incomplete=True)

    def show_result(self, res, frames, incomplete=False):
        from lcsim_core.lightcurve import Flag
        flag_names = {int(f): f.name.lower() for f in Flag if f.value and (f.value & (f.value - 1)) == 0}
        self.result, self.frames = res, frames
        mp, sp = self.mag_plot.getPlotItem(), self.snr_plot.getPlotItem()
        mp.clear()
        sp.clear()
        plots.fresh_legend(mp)
        flag_counts = {}
        for k, o in enumerate(res.objects):
            t = o.table
            x = np.asarray(t["time"].unix)
            mag, snr, flags = (np.asarray(t[c], float) for c in ("magnitude", "snr", "flags"))
            col = plots.color(k)
            mp.plot(x, mag, pen=pg.mkPen(col, width=1), symbol="o", symbolSize=4, symbolBrush=col, name=o.name,
                    connect="finite")
            if "magnitude_true" in t.colnames:
                mp.plot(x, np.asarray(t["magnitude_true"], float), pen=pg.mkPen(col, style=Qt.DashLine),
                        connect="finite")
            sp.plot(x, snr, pen=pg.mkPen(col), connect="finite")
            fl = flags.astype(int) != 0
            if fl.any():
                fy = np.where(np.isfinite(mag[fl]), mag[fl], np.nanmax(mag) if np.isfinite(mag).any() else 0)
                mp.plot(x[fl], fy, pen=None, symbol="x", symbolSize=9, symbolPen=pg.mkPen((200, 0, 0)))
            for bit, name in flag_names.items():
                n = int(np.sum((flags.astype(int) & int(bit)) != 0))
                if n:
                    flag_counts[name] = flag_counts.get(name, 0) + n
        lim = res.station.constraints.snr_limit
        sp.addItem(pg.InfiniteLine(pos=lim, angle=0, pen=pg.mkPen((200, 0, 0), style=Qt.DashLine),
                                   label=f"SNR limit {lim:g}", labelOpts={"position": 0.05}))
        self.flag_label.setText("flags (red ×): " + (", ".join(f"{k} ×{v}" for k, v in flag_counts.items()) or "none")
                                + ".  Dashed: noise-free magnitude.")
        lines = res.summary().splitlines()
        self.status.setText(("INCOMPLETE (cancelled). " if incomplete or res.interrupted else "") + " | ".join(lines))
        self.frame_box.blockSignals(True)
        self.frame_box.clear()
        for f in frames:
            self.frame_box.addItem(Path(f["path"]).name)
        self.frame_box.blockSignals(False)
        if frames:
            self._show_frame(0)

    def _show_frame(self, i):
        if not (0 <= i < len(self.frames)):
            return
        f = self.frames[i]
        h = f["header"]
        obj = (float(h["OBJX"]), float(h["OBJY"])) if "OBJX" in h and "OBJY" in h else None
        self.frame_view.set_frame(f["data"], f["display"], f["wcs"], title=f"{f['name']}: {Path(f['path']).name} "
                                  "(zscale + asinh; red ○ object, blue ○ Gaia stars)", stars_xy=f["stars"], object_xy=obj)
