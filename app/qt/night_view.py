"""Night view: plan (lcsim_core.plan.plan_night in a worker), a timeline per target with darkness and
Moon-up shaded and windows as bars, reasons for the unobservable, a polar az/el sky with the horizon
mask, the Moon and the tracks, a scrubbing time cursor, and each constraint's value at the cursor."""
from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (QCheckBox, QDoubleSpinBox, QHBoxLayout, QHeaderView, QLabel, QPushButton, QSlider,
                               QSplitter, QTableView, QTabWidget, QVBoxLayout, QWidget)

from . import plots
from .session import DEFAULT_ALBEDO_AREA_M2, DEFAULT_STEP_S
from .tablemodel import RowsModel

WINDOW_COLS = ["satnum", "name", "start", "end", "duration_s", "peak_elevation_deg", "min_moon_sep_deg",
               "sunlit_fraction", "element_age_days", "snr"]
OBJECT_COLS = ["satnum", "name", "n_windows", "observable_s", "element_age_days", "stale", "reason"]
READ_COLS = ["name", "el °", "limit °", "f_Sun", "Moon sep °", "Moon limit °", "SNR proxy (- where geometry fails)",
             "SNR limit", "dark",
             "observable"]
BAD = QColor(255, 225, 225)
GOOD = QColor(225, 245, 225)


class NightView(QWidget):
    planned = Signal(object)

    def __init__(self, window):
        super().__init__()
        self.win = window
        self.result = None
        self.index = 0
        self.job = None

        self.plan_btn = QPushButton("Plan the night (Ctrl+P)")
        self.plan_btn.setObjectName("plan_btn")
        self.step = QDoubleSpinBox()
        self.step.setRange(1, 600)
        self.step.setValue(DEFAULT_STEP_S)
        self.step.setSuffix(" s step")
        self.use_snr = QCheckBox("SNR constraint")
        self.use_snr.setChecked(True)
        self.summary = QLabel("No plan yet: choose a station and targets, then plan.")
        self.summary.setWordWrap(True)
        self.summary.setObjectName("plan_summary")
        self.snr_note = QLabel(
            "<i>Planning SNR is a proxy:</i> each target is a Lambertian sphere of the albedo-area set on the "
            f"Station &amp; targets tab (default {DEFAULT_ALBEDO_AREA_M2:g} m²; lcsim_core.observe.make_snr_fn), "
            "not the object's shape model. Use the Simulate tab for the model's light curve.")
        self.snr_note.setWordWrap(True)
        top = QHBoxLayout()
        top.addWidget(self.plan_btn)
        top.addWidget(self.step)
        top.addWidget(self.use_snr)
        top.addWidget(self.summary, 1)

        # timeline
        self.timeline = pg.PlotWidget(axisItems={"bottom": plots.time_axis()})
        self.timeline.setObjectName("timeline")
        self.timeline.setLabel("bottom", "UTC")
        self.timeline.showGrid(x=True, y=False, alpha=0.3)
        self.timeline.setMouseEnabled(x=True, y=False)
        self.cursor = pg.InfiniteLine(angle=90, movable=True, pen=pg.mkPen((200, 0, 0), width=2))
        self.cursor.sigPositionChanged.connect(self._cursor_moved)
        # polar
        self.polar = pg.PlotWidget()
        self.polar.setObjectName("polar")
        plots.polar_grid(self.polar.getPlotItem())
        self.polar_items = []
        # time slider
        self.slider = QSlider(Qt.Horizontal)
        self.slider.setObjectName("time_slider")
        self.slider.valueChanged.connect(self.set_index)
        self.time_label = QLabel("-")
        # tables
        self.windows_model = RowsModel(WINDOW_COLS)
        self.objects_model = RowsModel(OBJECT_COLS)
        self.readout_model = RowsModel(READ_COLS)
        self.windows_table = _table(self.windows_model)
        self.windows_table.setObjectName("windows_table")
        self.objects_table = _table(self.objects_model)
        self.readout_table = _table(self.readout_model)
        self.windows_table.clicked.connect(self._window_clicked)
        tabs = QTabWidget()
        tabs.addTab(self.readout_table, "Constraints at the cursor")
        tabs.addTab(self.windows_table, "Windows")
        tabs.addTab(self.objects_table, "Objects (why not observable)")
        self.lower_tabs = tabs

        left = QWidget()
        ll = QVBoxLayout(left)
        ll.setContentsMargins(0, 0, 0, 0)
        ll.addWidget(self.timeline, 1)
        srow = QHBoxLayout()
        srow.addWidget(QLabel("time"))
        srow.addWidget(self.slider, 1)
        srow.addWidget(self.time_label)
        ll.addLayout(srow)
        upper = QSplitter(Qt.Horizontal)
        upper.addWidget(left)
        upper.addWidget(self.polar)
        upper.setStretchFactor(0, 3)
        upper.setStretchFactor(1, 2)
        vsplit = QSplitter(Qt.Vertical)
        vsplit.addWidget(upper)
        vsplit.addWidget(tabs)
        vsplit.setStretchFactor(0, 3)
        vsplit.setStretchFactor(1, 2)
        lay = QVBoxLayout(self)
        lay.addLayout(top)
        lay.addWidget(self.snr_note)
        lay.addWidget(vsplit, 1)
        self.plan_btn.clicked.connect(self.start_plan)

    # ---------------------------------------------------------------- planning
    def start_plan(self):
        sv = self.win.station_view
        if sv.station is None or sv.catalog is None:
            self.win.errors.report("choose a station and a target catalogue first")
            return None
        from . import session
        cat, st, date = sv.catalog, sv.station, sv.night_date()
        step, snr = float(self.step.value()), self.use_snr.isChecked()
        albedo = dict(sv.albedo)
        self.plan_btn.setEnabled(False)
        self.summary.setText(f"planning the night of {date} at {st.name}…")
        self.job = self.win.run_job(lambda task: session.plan(cat, st, date, step, albedo, snr, task), "plan",
                                    on_done=self.show_result, on_end=lambda: self.plan_btn.setEnabled(True))
        return self.job

    def show_result(self, result):
        self.result = result
        p = result.plan
        self.windows_model.set_table(p.windows, WINDOW_COLS)
        colors = {i: (GOOD if r["reason"] == "observable" else BAD) for i, r in enumerate(p.objects)}
        self.objects_model.set_table(p.objects, OBJECT_COLS, colors)
        dark = ("darkness " + p.dark_start.utc.iso[11:16] + "–" + p.dark_stop.utc.iso[11:16] + " UTC"
                if p.dark_start is not None else "no darkness")
        warn = "".join(f"<br><b>warning:</b> {w}" for w in p.warnings)
        self.summary.setText(f"{p.station.name}, night of {p.start.utc.iso[:10]}: {dark}; {len(p.windows)} windows "
                             f"for {int(np.sum(p.objects['n_windows'] > 0))} of {len(p.names)} objects; "
                             f"SNR {'evaluated (proxy)' if p.snr_evaluated else 'not evaluated'}{warn}")
        self._draw_timeline()
        self._draw_polar_static()
        self.slider.blockSignals(True)
        self.slider.setRange(0, len(p.times) - 1)
        self.slider.blockSignals(False)
        dk = np.nonzero(p.dark)[0]
        mid = int(dk[len(dk) // 2]) if dk.size else 0
        self.set_index(mid)
        self.planned.emit(result)

    def _unix(self):
        return np.asarray(self.result.plan.times.unix)

    def _draw_timeline(self):
        p, tr = self.result.plan, self.result.tracks
        x = self._unix()
        pl = self.timeline.getPlotItem()
        pl.clear()
        k = len(p.names)
        # darkness and Moon-up shading (full height)
        for mask, col, lab in ((p.dark, (40, 40, 90, 45), "dark"), (tr.moon_el_deg > 0, (230, 200, 0, 60), "Moon up")):
            for a, b in _runs(mask):
                r = pg.LinearRegionItem((x[a], x[min(b, len(x) - 1)]), movable=False, brush=pg.mkBrush(*col),
                                        pen=pg.mkPen(None))
                r.setZValue(-10)
                pl.addItem(r)
        # windows as bars
        win = p.windows
        if len(win):
            rows = {s: i for i, s in enumerate(p.satnums)}
            y = np.array([rows[int(s)] for s in win["satnum"]], float)
            x0 = np.asarray(win["start"].unix)
            w = np.maximum(np.asarray(win["end"].unix) - x0, p.step_s)
            bars = pg.BarGraphItem(x0=x0, y=y, height=0.6, width=w, brush=pg.mkBrush(30, 140, 60), pen=pg.mkPen(None))
            pl.addItem(bars)
        # reasons for the unobservable
        reasons = dict(zip(np.asarray(p.objects["satnum"]), p.objects["reason"]))
        for i, (s, n) in enumerate(zip(p.satnums, p.names)):
            if reasons.get(s) != "observable":
                t = pg.TextItem(str(reasons.get(s)), color=(150, 40, 40), anchor=(0, 0.5))
                t.setPos(x[0], i)
                pl.addItem(t)
        plots.row_ticks(pl, p.names)
        pl.addItem(self.cursor)
        pl.setYRange(-0.7, k - 0.3, padding=0)
        pl.setXRange(x[0], x[-1], padding=0.01)
        leg = plots.fresh_legend(pl)
        leg.addItem(pg.BarGraphItem(x=[0], height=[0], width=0, brush=pg.mkBrush(30, 140, 60)), "observable window")
        leg.addItem(pg.BarGraphItem(x=[0], height=[0], width=0, brush=pg.mkBrush(40, 40, 90, 90)), "darkness")
        leg.addItem(pg.BarGraphItem(x=[0], height=[0], width=0, brush=pg.mkBrush(230, 200, 0, 120)), "Moon up")

    def _draw_polar_static(self):
        pl = self.polar.getPlotItem()
        for it in self.polar_items:
            pl.removeItem(it)
        self.polar_items = []
        p, tr, st = self.result.plan, self.result.tracks, self.result.plan.station
        az = np.linspace(0, 360, 361)
        lim = np.degrees(st.constraints.elevation_limit_rad(np.radians(az)))
        x, y = plots.polar_xy(az, lim)
        self._add_polar(pl.plot(x, y, pen=pg.mkPen((150, 60, 0), width=2), name="elevation limit / horizon mask",
                                fillLevel=None))
        for j in range(len(p.names)):
            el = np.where(tr.el_deg[j] > 0, tr.el_deg[j], np.nan)
            if not np.isfinite(el).any():
                continue
            x, y = plots.polar_xy(tr.az_deg[j], el)
            obs = np.where(p.observable[j], 1.0, np.nan)
            self._add_polar(pl.plot(x, y, pen=pg.mkPen(plots.color(j), width=1, style=Qt.DotLine), connect="finite"))
            self._add_polar(pl.plot(x * obs, y * obs, pen=pg.mkPen(plots.color(j), width=3), connect="finite"))
        mel = np.where(tr.moon_el_deg > 0, tr.moon_el_deg, np.nan)
        x, y = plots.polar_xy(tr.moon_az_deg, mel)
        self._add_polar(pl.plot(x, y, pen=pg.mkPen((200, 170, 0), width=1, style=Qt.DashLine), connect="finite"))
        self.polar_now = pg.ScatterPlotItem(size=9, pen=pg.mkPen("k"))
        self.polar_moon = pg.ScatterPlotItem(size=16, brush=pg.mkBrush(240, 210, 40), pen=pg.mkPen((120, 100, 0)))
        self.polar_labels = []
        self._add_polar(self.polar_now)
        self._add_polar(self.polar_moon)

    def _add_polar(self, item):
        if item.scene() is None:
            self.polar.getPlotItem().addItem(item)
        self.polar_items.append(item)
        return item

    # ---------------------------------------------------------------- cursor
    def _cursor_moved(self):
        if self.result is None:
            return
        x = self._unix()
        i = int(np.clip(np.searchsorted(x, self.cursor.value()), 0, len(x) - 1))
        if i != self.index:
            self.slider.setValue(i)

    def set_index(self, i: int):
        if self.result is None:
            return
        p, tr = self.result.plan, self.result.tracks
        i = int(np.clip(i, 0, len(p.times) - 1))
        self.index = i
        if self.slider.value() != i:
            self.slider.blockSignals(True)
            self.slider.setValue(i)
            self.slider.blockSignals(False)
        x = self._unix()
        self.cursor.blockSignals(True)
        self.cursor.setValue(x[i])
        self.cursor.blockSignals(False)
        self.time_label.setText(p.times[i].utc.iso[:19] + " UTC" + ("  dark" if p.dark[i] else "  not dark"))
        # polar markers
        up = tr.el_deg[:, i] > 0
        px, py = plots.polar_xy(tr.az_deg[up, i], tr.el_deg[up, i])
        brushes = [pg.mkBrush(plots.color(j)) for j in np.nonzero(up)[0]]
        self.polar_now.setData(px, py, brush=brushes)
        for t in self.polar_labels:
            self.polar.getPlotItem().removeItem(t)
        self.polar_labels = []
        for j, xx, yy in zip(np.nonzero(up)[0], px, py):
            t = pg.TextItem(p.names[j][:14], color=plots.color(j), anchor=(0, 1))
            t.setPos(float(xx), float(yy))
            self.polar.getPlotItem().addItem(t)
            self.polar_labels.append(t)
        if tr.moon_el_deg[i] > 0:
            mx, my = plots.polar_xy([tr.moon_az_deg[i]], [tr.moon_el_deg[i]])
            self.polar_moon.setData(mx, my)
        else:
            self.polar_moon.setData([], [])
        self._readout(i)

    def _readout(self, i):
        from . import session
        try:
            rows = session.readout(self.result, i)
        except Exception as exc:  # noqa: BLE001
            self.win.errors.report(exc)
            return
        data, colors = [], {}
        for k, r in enumerate(rows):
            data.append([r["name"], r["el_deg"], r["el_limit_deg"], r["f_sun"], r["moon_sep_deg"], r["moon_limit_deg"],
                         r["snr"], r["snr_limit"], r["dark"], r["observable"]])
            colors[k] = GOOD if r["observable"] else BAD
        self.readout_model.set_rows(READ_COLS, data, colors)

    def _window_clicked(self, index):
        if self.result is None:
            return
        w = self.result.plan.windows[index.row()]
        mid = 0.5 * (w["start"].unix + w["end"].unix)
        x = self._unix()
        self.set_index(int(np.clip(np.searchsorted(x, mid), 0, len(x) - 1)))
        self.lower_tabs.setCurrentIndex(0)


def _runs(mask):
    """(start, end) index pairs of the True runs of a boolean array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(int))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0] - 1))


def _table(model):
    v = QTableView()
    v.setModel(model)
    v.setSelectionBehavior(QTableView.SelectRows)
    v.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeToContents)
    v.horizontalHeader().setStretchLastSection(True)
    v.verticalHeader().setDefaultSectionSize(20)
    return v
