"""Schedule: the night's observing sequence from lcsim_core.schedule (greedy by priority, slew + settle
from the station's mount), conflicts visible, ECSV export, sent to the mount panel."""
from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (QDoubleSpinBox, QFileDialog, QHBoxLayout, QLabel, QPushButton, QSplitter, QVBoxLayout,
                               QWidget)

from . import plots
from .night_view import _table
from .tablemodel import RowsModel

SCHED_COLS = ["satnum", "name", "priority", "start", "end", "duration_s", "slew_deg", "slew_s", "settle_s"]
CONFLICT_COLS = ["name", "priority", "requested_s", "scheduled_s", "dropped", "lost_to"]


class ScheduleView(QWidget):
    def __init__(self, window):
        super().__init__()
        self.win = window
        self.result = None
        self.schedule = None
        self.build_btn = QPushButton("Build schedule (Ctrl+G)")
        self.build_btn.setObjectName("build_schedule")
        self.min_dwell = QDoubleSpinBox()
        self.min_dwell.setRange(0, 3600)
        self.min_dwell.setValue(30)
        self.min_dwell.setPrefix("min dwell ")
        self.min_dwell.setSuffix(" s")
        self.max_dwell = QDoubleSpinBox()
        self.max_dwell.setRange(0, 86400)
        self.max_dwell.setValue(600)
        self.max_dwell.setPrefix("max dwell ")
        self.max_dwell.setSuffix(" s")
        self.max_dwell.setSpecialValueText("max dwell: whole window")
        self.export_btn = QPushButton("Export ECSV… (Ctrl+E)")
        self.send_btn = QPushButton("Send to mount panel")
        self.note = QLabel("Plan the night first (Night tab).")
        self.note.setWordWrap(True)
        self.note.setObjectName("schedule_note")
        top = QHBoxLayout()
        for w in (self.build_btn, self.min_dwell, self.max_dwell, self.export_btn, self.send_btn):
            top.addWidget(w)
        top.addStretch(1)
        self.gantt = pg.PlotWidget(axisItems={"bottom": plots.time_axis()})
        self.gantt.setMouseEnabled(x=True, y=False)
        self.model = RowsModel(SCHED_COLS)
        self.conf_model = RowsModel(CONFLICT_COLS)
        self.table = _table(self.model)
        self.table.setObjectName("schedule_table")
        self.conf_table = _table(self.conf_model)
        lower = QSplitter(Qt.Horizontal)
        w1, w2 = QWidget(), QWidget()
        l1, l2 = QVBoxLayout(w1), QVBoxLayout(w2)
        l1.addWidget(QLabel("Sequence"))
        l1.addWidget(self.table)
        l2.addWidget(QLabel("Conflicts (windows that lost time, and to whom)"))
        l2.addWidget(self.conf_table)
        lower.addWidget(w1)
        lower.addWidget(w2)
        split = QSplitter(Qt.Vertical)
        split.addWidget(self.gantt)
        split.addWidget(lower)
        lay = QVBoxLayout(self)
        lay.addLayout(top)
        lay.addWidget(self.note)
        lay.addWidget(split, 1)
        self.build_btn.clicked.connect(self.build)
        self.export_btn.clicked.connect(lambda: self.export())
        self.send_btn.clicked.connect(self.send)

    def set_plan(self, result):
        self.result = result
        self.build()

    def build(self):
        """Build the schedule (lcsim_core.schedule) in a worker; the view fills in when it is done."""
        if self.result is None:
            self.win.errors.report("plan the night first (Night tab)")
            return None
        from lcsim_core import schedule as S
        result = self.result
        st = result.plan.station
        prio = dict(self.win.station_view.priorities)
        mn, mx = float(self.min_dwell.value()), float(self.max_dwell.value()) or None

        def work(task):
            rate, settle, notes = S.mount_timing(st)
            return S.greedy_schedule(result.plan.windows, S.catalog_pointing(result.catalog, st, result.plan.start, result.plan.stop), priorities=prio,
                                     slew_rate_deg_s=rate, settle_s=settle, min_dwell_s=mn, max_dwell_s=mx,
                                     notes=notes)
        self.build_btn.setEnabled(False)
        self.note.setText("building the schedule…")
        return self.win.run_job(work, "schedule", on_done=self.show_schedule,
                                on_end=lambda: self.build_btn.setEnabled(True))

    def show_schedule(self, sc):
        self.schedule = sc
        self.model.set_table(sc.table(), SCHED_COLS)
        self.conf_model.set_rows(CONFLICT_COLS, [[c[k] for k in CONFLICT_COLS] for c in sc.conflicts],
                                 {i: QColor(255, 210, 210) if c["dropped"] else QColor(255, 240, 200)
                                  for i, c in enumerate(sc.conflicts)})
        self.note.setText(
            f"Greedy by priority (higher first; then earlier, longer windows): each window gets the longest free part "
            f"left by the ones before it, capped at the max dwell. Slew {sc.slew_rate_deg_s:g}°/s (great-circle angle) "
            f"+ settle {sc.settle_s:g} s. {len(sc.observations)} observations, {sc.observed_s / 60:.1f} min observed, "
            f"{len(sc.conflicts)} conflicts. " + " ".join(sc.notes))
        self._draw()
        return sc

    def _draw(self):
        pl = self.gantt.getPlotItem()
        pl.clear()
        p, sc = self.result.plan, self.schedule
        rows = {s: i for i, s in enumerate(p.satnums)}
        w = p.windows
        if len(w):
            y = np.array([rows[int(s)] for s in w["satnum"]], float)
            x0 = np.asarray(w["start"].unix)
            pl.addItem(pg.BarGraphItem(x0=x0, y=y, height=0.7, width=np.maximum(np.asarray(w["end"].unix) - x0, 1),
                                       brush=pg.mkBrush(200, 200, 200), pen=pg.mkPen(None)))
        bad = {c["window"] for c in sc.conflicts}
        if len(w) and bad:
            idx = sorted(bad)
            y = np.array([rows[int(w["satnum"][i])] for i in idx], float)
            x0 = np.asarray(w["start"][idx].unix)
            pl.addItem(pg.BarGraphItem(x0=x0, y=y, height=0.7, width=np.asarray(w["end"][idx].unix) - x0,
                                       brush=pg.mkBrush(None), pen=pg.mkPen((200, 0, 0), width=1.5)))
        if sc.observations:
            y = np.array([rows[o.satnum] for o in sc.observations], float)
            x0 = np.array([o.start.unix for o in sc.observations])
            x1 = np.array([o.end.unix for o in sc.observations])
            pl.addItem(pg.BarGraphItem(x0=x0, y=y, height=0.5, width=x1 - x0, brush=pg.mkBrush(30, 140, 60),
                                       pen=pg.mkPen(None)))
            sl = np.array([o.slew_s + o.settle_s for o in sc.observations])
            pl.addItem(pg.BarGraphItem(x0=x0 - sl, y=y, height=0.5, width=sl, brush=pg.mkBrush(240, 140, 0),
                                       pen=pg.mkPen(None)))
        plots.row_ticks(pl, p.names)
        pl.setYRange(-0.7, len(p.names) - 0.3, padding=0)
        leg = plots.fresh_legend(pl)
        for brush, lab in (((200, 200, 200), "window"), ((30, 140, 60), "scheduled"), ((240, 140, 0), "slew + settle"),
                           ((255, 255, 255), "conflict (red outline)")):
            leg.addItem(pg.BarGraphItem(x=[0], height=[0], width=0, brush=pg.mkBrush(*brush)), lab)

    def export(self, path=None):
        if self.schedule is None:
            self.win.errors.report("no schedule to export: build one first")
            return None
        if path is None:
            path, _ = QFileDialog.getSaveFileName(self, "Export schedule", "schedule.ecsv", "ECSV (*.ecsv)")
            if not path:
                return None
        from lcsim_core.io import write_table
        try:
            out = write_table(self.schedule.table(), path)
        except Exception as exc:  # noqa: BLE001
            self.win.errors.report(exc)
            return None
        self.win.log(f"schedule written to {out}")
        return out

    def send(self):
        if self.schedule is None:
            self.win.errors.report("no schedule to send: build one first")
            return
        self.win.mount_view.set_schedule(self.schedule, self.result.catalog)
        self.win.tabs.setCurrentWidget(self.win.mount_view)
