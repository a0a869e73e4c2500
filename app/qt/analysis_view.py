"""Inversion and albedo views. The albedo view runs lcsim_core.albedo (2FM, DM, solar panel) on a light
curve in a worker and can hand its albedo-area to the planning SNR proxy of that target; a view whose
core module is absent says plainly that it is not available yet."""
from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import (QComboBox, QFileDialog, QHBoxLayout, QLabel, QLineEdit, QPushButton, QVBoxLayout,
                               QWidget)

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


class AnalysisView(QWidget):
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
        if kind != "albedo":
            self.message.setText(f"{module} is installed; this build of the desk app does not wire {what} yet.")
            lay.addWidget(self.message, 1)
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

    def start(self, path=None, method=None):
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
