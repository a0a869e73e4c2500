"""Inversion and albedo views. The inversion view runs lcsim_core.inversion (the ``lcsim invert`` chain:
load_light_curves -> invert) in a worker and shows the recovered mesh (drawn by lcsim_core.meshview
through the project's moderngl offscreen context, rotatable with the mouse), the EGI, the fit residual,
the observability report, the time per stage and IoU/Hausdorff against a truth. The albedo view runs
lcsim_core.albedo (2FM, DM, solar panel) on a light curve in a worker and can hand its albedo-area to the
planning SNR proxy of that target; a view whose core module is absent says plainly that it is not
available yet."""
from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtGui import QImage, QPixmap
from PySide6.QtWidgets import (QCheckBox, QComboBox, QFileDialog, QGridLayout, QHBoxLayout, QLabel, QLineEdit,
                               QPushButton, QSpinBox, QSplitter, QVBoxLayout, QWidget)

from .session import module_available

WHAT = {"inversion": ("lcsim_core.inversion", "shape inversion (EGI fit, convex reconstruction, concavities) "
                      "of a light curve"),
        "albedo": ("lcsim_core.albedo", "albedo-area estimation of a GEO satellite from its light curve")}


def run_albedo(path, method, station, task):
    """Worker: the same chain as ``lcsim albedo`` (read_lightcurve -> Signature -> estimator)."""
    from lcsim_core import albedo as A
    from lcsim_core.lightcurve import read_lightcurve
    task.report("albedo", 0, 2, "reading the light curve")
    lc = read_lightcurve(path)
    notes: list = []
    sig = A.Signature.from_lightcurve(lc, station=station, notes=notes)
    task.report("albedo", 1, 2, method)
    if method == "2fm":
        res = A.two_facet(sig)
        line = f"body albedo-area (2FM) = {res.aA:.4g} ± {res.aA_err:.2g} m² from {int(res.used.sum())} points"
    elif method == "dm":
        res = A.differential(sig, A.synthetic_catalog())
        notes.append("DM baseline: simulated objects (lcsim_core.albedo.synthetic_catalog), not observations")
        line = f"body albedo-area (DM, {res.signature_type}) = {res.aA:.4g} ± {res.aA_err:.2g} m²"
    else:
        res = A.solar_panel(sig)
        line = f"solar-panel albedo-area (SP) = {res.aA:.4g} ± {res.aA_err:.2g} m², SPO {res.spo_deg:+.2f}°"
    return dict(line=line, notes=notes + list(getattr(res, "notes", [])), aA=float(res.aA),
                aA_err=float(res.aA_err), lpa_deg=np.degrees(sig.lpa), ri=np.asarray(sig.ri),
                satnum=lc.meta.get("satnum") if hasattr(lc, "meta") else None)


# ------------------------------------------------------------------------------------------ inversion
THESIS_BRDF_TEXT = "phong:C_d=0.5,C_s=0.5,n=10"


def run_inversion(path, brdf_text, attitude, truth, settings, task, in_process=True):
    """Pool-thread side: app.qt.invwork.invert_for_view in the worker process (the inversion's long C calls
    hold the interpreter lock: a thread worker stalls the window for seconds), or in this thread."""
    args = (str(path), brdf_text, attitude, truth, dict(settings))
    if in_process:
        from .procworker import worker
        return worker().call("app.qt.invwork.invert_for_view", args, task)
    from .invwork import invert_for_view
    return invert_for_view(*args, progress=task, cancel=task.cancel_event)


class MeshImage(QLabel):
    """The recovered mesh as a picture from lcsim_core.meshview (drawn on the UI thread: the mesh is small,
    a frame takes milliseconds, and the GL context is this thread's own); a mouse drag turns it."""

    def __init__(self):
        super().__init__()
        self.setObjectName("inversion_mesh")
        self.setMinimumSize(260, 260)
        self.setAlignment(Qt.AlignCenter)
        self.setText("no mesh yet")
        self.mesh = None
        self.image = None                 # the last RGB array shown
        from lcsim_core.meshview import rotation_from_drag
        self._drag_rot = rotation_from_drag
        self.rotation = rotation_from_drag(35.0, 50.0)   # a three-quarter view to start with
        self._last = None

    def set_mesh(self, mesh):
        self.mesh = mesh
        self.redraw()

    def redraw(self):
        if self.mesh is None:
            self.image = None
            self.setPixmap(QPixmap())
            self.setText("no mesh yet")
            return
        from lcsim_core.errors import LcsimError
        from lcsim_core.meshview import render_mesh
        w, h = max(self.width(), 260), max(self.height(), 260)
        try:
            img = render_mesh(self.mesh.vertices, self.mesh.faces, self.rotation, (w, h))
        except LcsimError as exc:             # GLUnavailableError: say so in the view
            self.image = None
            self.setText(f"cannot draw the mesh: {exc}")
            return
        self.image = img
        qimg = QImage(img.data, w, h, 3 * w, QImage.Format_RGB888).copy()
        self.setPixmap(QPixmap.fromImage(qimg))

    def drag(self, dx: float, dy: float):
        self.rotation = self._drag_rot(dx, dy, self.rotation)
        self.redraw()

    def mousePressEvent(self, ev):
        self._last = ev.position()

    def mouseMoveEvent(self, ev):
        if self._last is None:
            return
        p = ev.position()
        d = p - self._last
        self._last = p
        self.drag(d.x(), d.y())

    def mouseReleaseEvent(self, ev):
        self._last = None

    def resizeEvent(self, ev):
        super().resizeEvent(ev)
        if self.mesh is not None and self.image is not None and self.image.shape[:2] != (self.height(),
                                                                                          self.width()):
            self.redraw()


def _inversion_rows(r) -> list[tuple[str, str]]:
    """(label, value) rows of the report shown in the view, formatted from the InversionResult."""
    o = r.observability
    rows = [("status", "complete" if r.complete else "INCOMPLETE"),
            ("observations", f"{r.n_obs}" + (f" ({', '.join(f'{k} {v}' for k, v in r.dropped.items())} dropped)"
                                             if r.dropped else "")),
            ("fit residual (RMS / mean Î)", f"{r.fit_residual_rms:.4%}"),
            ("re-simulated residual (RMS / mean Î)", f"{r.residual_rms:.4%}"),
            ("faces initial / merged", f"{len(r.egi_initial.nonzero())} / {len(r.egi_merged)}"),
            ("rank(GᵀG) of candidates", f"{o.get('rank_GtG')} of {o.get('n_normals')}"),
            ("cond(GᵀG)", f"{o.get('cond_GtG', float('nan')):.3g}"),
            ("never lit and seen together", f"{o.get('n_never_lit_and_seen')} "
                                            f"({o.get('fraction_never_lit_and_seen', 0):.1%})"),
            ("merged EGI rank / cond", f"{o.get('merged_rank')} of {o.get('merged_faces')}, "
                                       f"cond {o.get('merged_cond', float('nan')):.3g}"),
            ("closure", str(o.get("closure")))]
    if r.supports is not None:
        rows.append(("supports", f"{r.supports.iterations} iterations, "
                                 f"{'converged' if r.supports.converged else 'NOT converged'}"))
    if r.mesh is not None:
        rows.append(("mesh", f"{len(r.mesh.vertices)} vertices, {len(r.mesh.faces)} faces, "
                             f"volume {r.mesh.volume:.4g} m³, area {r.mesh.area:.4g} m²"))
    if r.iou is not None:
        rows.append(("IoU vs truth", f"{r.iou:.4f}"))
        rows.append(("Hausdorff vs truth (of diameter)", f"{r.hausdorff:.4f}"))
    for k, v in r.timings.items():
        rows.append((f"time: {k}", f"{v:.3f} s"))
    if r.flags:
        rows.append(("flags", ", ".join(r.flags)))
    return rows

class _InversionMixin:
    """The inversion view's widgets and slots (AnalysisView with kind "inversion")."""

    def _build_inversion(self, lay):
        from PySide6.QtWidgets import QTableWidget, QTableWidgetItem  # noqa: F401
        self.path = QLineEdit()
        self.path.setObjectName("inversion_path")
        self.path.setPlaceholderText("light-curve file (lcsim schema; default: the Simulate tab's last light curve)")
        self.pick = QPushButton("Light curve…")
        self.brdf = QLineEdit(THESIS_BRDF_TEXT)
        self.brdf.setToolTip("assumed uniform BRDF, NAME:K=V,... (default: the thesis Phong, C_d 0.5, C_s 0.5, n 10)")
        self.attitude = QLineEdit()
        self.attitude.setPlaceholderText("attitude (only for curves without body vectors): tumble:WX,WY,WZ:J1,J2,J3")
        self.truth = QLineEdit()
        self.truth.setPlaceholderText("truth (optional): bundled model name or .obj")
        self.truth_pick = QPushButton("Truth…")
        self.candidates = QSpinBox()
        self.candidates.setRange(10, 20000)
        self.candidates.setValue(2000)
        self.candidates.setPrefix("candidates ")
        self.concavity = QCheckBox("concavity search (2.7.2)")
        self.concavity.setToolTip("search for a concavity along the closure error of the open EGI (slower)")
        self.run_btn = QPushButton("Invert")
        self.run_btn.setObjectName("inversion_run")
        self.run_btn.setShortcut("Ctrl+I")
        self.save_btn = QPushButton("Save mesh…")
        self.save_btn.setEnabled(False)
        grid = QGridLayout()
        grid.addWidget(self.path, 0, 0, 1, 3)
        grid.addWidget(self.pick, 0, 3)
        grid.addWidget(QLabel("BRDF"), 1, 0)
        grid.addWidget(self.brdf, 1, 1)
        grid.addWidget(self.attitude, 1, 2)
        grid.addWidget(self.candidates, 1, 3)
        grid.addWidget(QLabel("truth"), 2, 0)
        grid.addWidget(self.truth, 2, 1)
        grid.addWidget(self.truth_pick, 2, 2)
        row = QHBoxLayout()
        row.addWidget(self.concavity)
        row.addWidget(self.run_btn)
        row.addWidget(self.save_btn)
        grid.addLayout(row, 2, 3)
        self.message.setText("Shape inversion (lcsim_core.inversion, thesis 2.7.1): EGI by NNLS, cone resampling, "
                             "merging, closure and Little's support problem. The light curve needs body-frame Sun "
                             "and observer vectors, or GCRS vectors with a quaternion column or an attitude.")
        self.mesh_view = MeshImage()
        self.egi_plot = pg.PlotWidget()
        self.egi_plot.setTitle("EGI (merged): area per normal, equal-area map")
        self.egi_plot.setLabel("bottom", "longitude (deg)")
        self.egi_plot.setLabel("left", "sin(latitude)")
        self.egi_plot.setXRange(-180, 180)
        self.egi_plot.setYRange(-1, 1)
        self.res_plot = pg.PlotWidget()
        self.res_plot.setTitle("light curve: data (points) and the recovered mesh (line)")
        self.res_plot.setLabel("bottom", "observation")
        self.res_plot.setLabel("left", "Î (m²)")
        self.res_plot.addLegend()
        self.report_table = QTableWidget(0, 2)
        self.report_table.setObjectName("inversion_report")
        self.report_table.setHorizontalHeaderLabels(["quantity", "value"])
        self.report_table.horizontalHeader().setStretchLastSection(True)
        self.report_table.verticalHeader().hide()
        self.report_table.setEditTriggers(QTableWidget.NoEditTriggers)
        top = QSplitter(Qt.Horizontal)
        top.addWidget(self.mesh_view)
        top.addWidget(self.egi_plot)
        top.addWidget(self.report_table)
        top.setSizes([380, 380, 420])
        body = QSplitter(Qt.Vertical)
        body.addWidget(top)
        body.addWidget(self.res_plot)
        body.setSizes([520, 260])
        lay.addLayout(grid)
        lay.addWidget(self.message)
        lay.addWidget(body, 1)
        self.job = None
        self.in_process = True          # the worker process (app.qt.procworker); False: a pool thread
        st = self.win.settings
        for key, box in (("brdf", self.brdf), ("attitude", self.attitude), ("truth", self.truth)):
            v = st.value(f"inversion/{key}")
            if v is not None:
                box.setText(str(v))
        try:
            self.candidates.setValue(int(st.value("inversion/candidates", 2000)))
        except (TypeError, ValueError):
            pass
        self.pick.clicked.connect(self._pick)
        self.truth_pick.clicked.connect(self._pick_truth)
        self.run_btn.clicked.connect(lambda: self.start())
        self.save_btn.clicked.connect(lambda: self.save_mesh())


    def _pick_truth(self):
        p, _ = QFileDialog.getOpenFileName(self, "Truth mesh", "", "OBJ (*.obj);;All files (*)")
        if p:
            self.truth.setText(p)


    def start_inversion(self, path=None, brdf=None, attitude=None, truth=None, **settings):
        """Run the inversion in a worker. ``settings``: InversionConfig fields (tests pass small candidate
        counts); the candidates box gives n_candidates unless a setting overrides it."""
        path = path or self.path.text().strip() or self._default_path()
        if not path:
            self.message.setText("Choose a light-curve file (or simulate one on the Simulate tab).")
            self.win.errors.report("inversion: choose a light-curve file (or simulate one on the Simulate tab)")
            return None
        self.path.setText(str(path))
        for box, v in ((self.brdf, brdf), (self.attitude, attitude), (self.truth, truth)):
            if v is not None:
                box.setText(str(v))
        st = self.win.settings
        for key, box in (("brdf", self.brdf), ("attitude", self.attitude), ("truth", self.truth)):
            st.setValue(f"inversion/{key}", box.text().strip())
        st.setValue("inversion/candidates", int(self.candidates.value()))
        settings.setdefault("n_candidates", int(self.candidates.value()))
        settings.setdefault("concavity", self.concavity.isChecked())
        args = (str(path), self.brdf.text().strip(), self.attitude.text().strip(), self.truth.text().strip(),
                dict(settings))
        self._inv_error = None

        def work(task):
            from .errors import describe
            from .procworker import RemoteError
            try:
                return run_inversion(*args, task, in_process=self.in_process)
            except RemoteError as exc:   # from the worker process: its message, without the wrapper's name
                from lcsim_core.errors import LcsimError
                self._inv_error = str(exc)
                raise LcsimError(str(exc)) from exc
            except Exception as exc:  # noqa: BLE001 - shown in the view (and the window's message bar)
                self._inv_error = describe(exc)
                raise

        self.run_btn.setEnabled(False)
        self.message.setText(f"inverting {path} …")
        self.job = self.win.run_job(work, "inversion", on_done=self._inv_done, on_end=self._inv_end,
                                    on_cancel=lambda _p: self.message.setText("inversion cancelled: nothing kept"))
        return self.job


    def _inv_end(self):
        self.run_btn.setEnabled(True)
        self.job = None
        if self._inv_error:
            self.message.setText(f"<b>inversion failed:</b> {self._inv_error}")


    def _inv_done(self, out):
        from PySide6.QtWidgets import QTableWidgetItem
        r = out["result"]
        self.result = r
        rows = _inversion_rows(r)
        self.report_table.setRowCount(len(rows))
        for i, (k, v) in enumerate(rows):
            self.report_table.setItem(i, 0, QTableWidgetItem(k))
            self.report_table.setItem(i, 1, QTableWidgetItem(v))
        self.report_table.resizeColumnToContents(0)
        head = f"inversion of {out['path']}: fit residual {r.fit_residual_rms:.4%}, re-simulated {r.residual_rms:.4%}"
        if r.iou is not None:
            head += f"; IoU {r.iou:.4f}, Hausdorff {r.hausdorff:.4f} of the diameter"
        if r.low_observability:
            head += "<br><b>low observability:</b> " + ", ".join(f for f in r.flags if f.startswith("low_obs"))
        self.message.setText(head)
        # EGI: the merged faces on an equal-area (lon, sin lat) map, marker size ~ sqrt(area)
        e = r.egi_merged
        pl = self.egi_plot.getPlotItem()
        pl.clear()
        if len(e):
            n, a = e.normals, e.areas
            keep = a > 0
            lon = np.degrees(np.arctan2(n[keep, 1], n[keep, 0]))
            sl = np.clip(n[keep, 2], -1, 1)
            size = 6 + 30 * np.sqrt(a[keep] / max(a[keep].max(), 1e-300))
            pl.addItem(pg.ScatterPlotItem(lon, sl, size=size, brush=pg.mkBrush(230, 180, 90, 170), pen=pg.mkPen("w")))
        pl = self.res_plot.getPlotItem()
        pl.clear()
        x = np.arange(len(out["ihat"]))
        pl.plot(x, out["ihat"], pen=None, symbol="o", symbolSize=3, name="data Î")
        if out["model"] is not None:
            pl.plot(x, out["model"], pen=pg.mkPen((230, 180, 90), width=2), name="recovered mesh")
        self.mesh_view.set_mesh(r.mesh)
        self.save_btn.setEnabled(r.mesh is not None)


    def save_mesh(self, path=None):
        """Write the recovered mesh through the core's writer (atomic; format from the extension)."""
        r = self.result
        if r is None or r.mesh is None:
            self.win.errors.report("inversion: no mesh to save yet")
            return None
        if path is None:
            path, _ = QFileDialog.getSaveFileName(self, "Save mesh", "shape.obj",
                                                  "OBJ (*.obj);;STL (*.stl);;PLY (*.ply)")
            if not path:
                return None
        from lcsim_core.inversion.pipeline import write_mesh
        try:
            write_mesh(r.mesh, path)
        except Exception as exc:  # noqa: BLE001 - a visible message, never a crash
            self.win.errors.report(exc)
            return None
        self.win.log(f"wrote {path}")
        return path


class AnalysisView(_InversionMixin, QWidget):
    def __init__(self, window, kind: str):
        super().__init__()
        self.win, self.kind = window, kind
        module, what = WHAT[kind]
        self.available = module_available(module)
        self.result = None
        self.message = QLabel()
        self.message.setObjectName(f"{kind}_message")
        self.message.setWordWrap(True)
        lay = QVBoxLayout(self)
        if not self.available:
            self.message.setAlignment(Qt.AlignCenter)
            self.message.setText(f"<h3>Not available yet</h3><p>{what.capitalize()} needs <code>{module}</code>, "
                                 "which is not part of this build yet (another issue is building it). This view will "
                                 "run it on a light curve in a worker once it lands.</p>")
            lay.addWidget(self.message, 1)
            return
        if kind == "inversion":
            self._build_inversion(lay)
            return
        self.path = QLineEdit()
        self.path.setPlaceholderText("light-curve file (lcsim schema; default: the Simulate tab's last light curve)")
        self.pick = QPushButton("Light curve…")
        self.method = QComboBox()
        for k, lab in (("2fm", "two-facet model (2FM)"), ("dm", "differential method (DM)"), ("sp", "solar panel (SP)")):
            self.method.addItem(lab, k)
        self.run_btn = QPushButton("Estimate albedo-area")
        self.run_btn.setObjectName("albedo_run")
        self.use_btn = QPushButton("Use for this target's planning SNR")
        self.use_btn.setEnabled(False)
        row = QHBoxLayout()
        for w in (self.path, self.pick, self.method, self.run_btn, self.use_btn):
            row.addWidget(w)
        self.message.setText("Albedo-area of a nadir-stabilised GEO satellite (lcsim_core.albedo, seed 001) from a "
                             "light curve with its geometry columns. The result can replace the 1 m² Lambertian-"
                             "sphere default of the planning SNR for that target.")
        self.plot = pg.PlotWidget()
        self.plot.setLabel("bottom", "longitudinal phase angle (deg)")
        self.plot.setLabel("left", "radiant intensity (W/sr)")
        lay.addLayout(row)
        lay.addWidget(self.message)
        lay.addWidget(self.plot, 1)
        self.pick.clicked.connect(self._pick)
        self.run_btn.clicked.connect(lambda: self.start())
        self.use_btn.clicked.connect(self.use_result)

    def _pick(self):
        p, _ = QFileDialog.getOpenFileName(self, "Light curve", "", "ECSV (*.ecsv);;All files (*)")
        if p:
            self.path.setText(p)

    def _default_path(self):
        res = getattr(self.win.simulate_view, "result", None)
        if res is not None and res.objects:
            return res.objects[0].paths.get("lightcurve")
        return None

    def start(self, path=None, method=None, **kw):
        if self.kind == "inversion":
            return self.start_inversion(path, **kw)
        path = path or self.path.text().strip() or self._default_path()
        if not path:
            self.win.errors.report("albedo: choose a light-curve file (or simulate one on the Simulate tab)")
            return None
        self.path.setText(str(path))
        if method is not None:
            self.method.setCurrentIndex(self.method.findData(method))
        m = self.method.currentData()
        st = self.win.station_view.station
        self.run_btn.setEnabled(False)
        return self.win.run_job(lambda task: run_albedo(str(path), m, st, task), "albedo", on_done=self._done,
                                on_end=lambda: self.run_btn.setEnabled(True))

    def _done(self, r):
        self.result = r
        self.message.setText(r["line"] + "".join(f"<br>note: {n}" for n in r["notes"]))
        pl = self.plot.getPlotItem()
        pl.clear()
        pl.plot(r["lpa_deg"], r["ri"], pen=None, symbol="o", symbolSize=4)
        self.use_btn.setEnabled(np.isfinite(r["aA"]) and r["aA"] > 0 and r.get("satnum") is not None)

    def use_result(self):
        r = self.result
        if r is None or r.get("satnum") is None:
            return
        sv = self.win.station_view
        sv.albedo[int(r["satnum"])] = float(r["aA"])
        sv._refresh_targets()
        self.win.log(f"planning SNR albedo-area of {r['satnum']} set to {r['aA']:.4g} m² (re-plan to apply)")
