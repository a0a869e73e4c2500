"""The main window: tabs over one session, a message pane, a progress bar with cancel, QSettings."""
from __future__ import annotations

import datetime as dt
import time

from PySide6.QtCore import QDate, QSettings, Qt, QThreadPool, QTimer
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (QDockWidget, QLabel, QMainWindow, QPlainTextEdit, QProgressBar, QPushButton,
                               QTabWidget)

from .errors import ErrorSink
from .jobs import Job

TABS = ["Station && targets", "Night", "Schedule", "Simulate", "Photometry", "Inversion", "Albedo", "Mount"]


class MainWindow(QMainWindow):
    def __init__(self, settings: QSettings | None = None, errors: ErrorSink | None = None):
        super().__init__()
        from . import gcguard
        gcguard.acquire()                    # garbage collection on this (the UI) thread only: see gcguard
        self._gc_held = True
        self.setWindowTitle("lcsim planner")
        self.settings = settings or QSettings("lcsim", "planner")
        self.errors = errors or ErrorSink(self)
        self.errors.window = self
        self.pool = QThreadPool(self)
        self.pool.setMaxThreadCount(2)
        self.jobs: list[Job] = []

        from .night_view import NightView
        from .station_view import StationView
        self.station_view = StationView(self)
        self.night_view = NightView(self)
        self.tabs = QTabWidget()
        self.tabs.setObjectName("tabs")
        self.tabs.addTab(self.station_view, TABS[0])
        self.tabs.addTab(self.night_view, TABS[1])
        self._lazy = {}
        from .schedule_view import ScheduleView
        from .simulate_view import SimulateView
        from .photometry_view import PhotometryView
        from .analysis_view import AnalysisView
        from .mount_view import MountView
        self.schedule_view = ScheduleView(self)
        self.simulate_view = SimulateView(self)
        self.photometry_view = PhotometryView(self)
        self.inversion_view = AnalysisView(self, "inversion")
        self.albedo_view = AnalysisView(self, "albedo")
        self.mount_view = MountView(self)
        for v, name in ((self.schedule_view, TABS[2]), (self.simulate_view, TABS[3]), (self.photometry_view, TABS[4]),
                        (self.inversion_view, TABS[5]), (self.albedo_view, TABS[6]), (self.mount_view, TABS[7])):
            self.tabs.addTab(v, name)
        self.setCentralWidget(self.tabs)
        # the schedule (a worker) starts once the drawn night view had its first paint
        # (the schedule view is the timer's context: a window closed within the 300 ms cancels it, so the
        # callback never reaches a deleted view)
        self.night_view.planned.connect(
            lambda r: QTimer.singleShot(300, self.schedule_view, lambda: self.schedule_view.set_plan(r)))
        self.night_view.planned.connect(self.simulate_view.set_plan)
        self.station_view.station_changed.connect(self.mount_view.set_station)

        # messages
        self.messages = QPlainTextEdit()
        self.messages.setObjectName("messages")
        self.messages.setReadOnly(True)
        self.messages.setMaximumBlockCount(2000)
        dock = QDockWidget("Messages", self)
        dock.setObjectName("messages_dock")
        dock.setWidget(self.messages)
        dock.setFeatures(QDockWidget.DockWidgetMovable | QDockWidget.DockWidgetFloatable)
        self.addDockWidget(Qt.BottomDockWidgetArea, dock)
        self.resizeDocks([dock], [110], Qt.Vertical)
        self.error_label = QLabel()
        self.error_label.setObjectName("error_label")
        self.error_label.setStyleSheet("color: #a00000")
        self.progress = QProgressBar()
        self.progress.setMaximumWidth(260)
        self.progress.setTextVisible(True)
        self.progress.hide()
        self.cancel_btn = QPushButton("Cancel (Esc)")
        self.cancel_btn.hide()
        self.cancel_btn.clicked.connect(self.cancel_jobs)
        self.statusBar().addWidget(self.error_label, 1)
        self.statusBar().addPermanentWidget(self.progress)
        self.statusBar().addPermanentWidget(self.cancel_btn)
        self._shortcuts()
        self.resize(1400, 900)

    # ---------------------------------------------------------------- start-up
    def restore(self, station=None, catalog=None, date=None):
        """Fill the presets and restore the last session (QSettings) or the given choices."""
        sv = self.station_view
        sv.fill_presets()
        sv.fill_sources()
        g = self.settings.value("geometry")
        if g is not None:
            self.restoreGeometry(g)
        d = date or self.settings.value("date") or dt.date.today().isoformat()
        sv.date.setDate(QDate.fromString(str(d), "yyyy-MM-dd"))
        self.settings.setValue("date", sv.night_date())
        sv.date.dateChanged.connect(lambda q: self.settings.setValue("date", q.toString("yyyy-MM-dd")))
        st = station or self.settings.value("station") or "pogs"
        if not sv.load_station(st) and st != "pogs":
            sv.load_station("pogs")
        cat = catalog or self.settings.value("catalog") or (sv.source_box.itemData(0) if sv.source_box.count() else None)
        if cat and not sv.load_catalog(cat) and sv.source_box.count():
            sv.load_catalog(sv.source_box.itemData(0))
        step = self.settings.value("step_s")
        if step is not None:
            try:
                self.night_view.step.setValue(float(step))
            except (TypeError, ValueError):
                pass
        self.night_view.step.valueChanged.connect(lambda v: self.settings.setValue("step_s", float(v)))
        tab = self.settings.value("tab")
        if tab is not None:
            try:
                self.tabs.setCurrentIndex(int(tab))
            except (TypeError, ValueError):
                pass
        self.tabs.currentChanged.connect(lambda i: self.settings.setValue("tab", int(i)))
        # the simulation chain (seconds of imports, a worker process) loads once the window is idle:
        # after the first plan is drawn, or when the Simulate tab is opened, whichever comes first
        self.night_view.planned.connect(lambda _r: QTimer.singleShot(600, self.simulate_view.warm_up))
        self.tabs.currentChanged.connect(lambda i: self.tabs.widget(i) is self.simulate_view
                                         and self.simulate_view.warm_up())

    def _shortcuts(self):
        def add(seq, fn, text):
            a = QAction(text, self)
            a.setShortcut(QKeySequence(seq))
            a.triggered.connect(fn)
            self.addAction(a)
            return a
        add("Ctrl+P", lambda: (self.tabs.setCurrentWidget(self.night_view), self.night_view.start_plan()), "Plan")
        add("Ctrl+R", lambda: (self.tabs.setCurrentWidget(self.simulate_view), self.simulate_view.start()), "Simulate")
        add("Ctrl+G", lambda: (self.tabs.setCurrentWidget(self.schedule_view), self.schedule_view.build()), "Schedule")
        add("Ctrl+E", lambda: self.schedule_view.export(), "Export schedule")
        add("Ctrl+O", lambda: self.station_view._pick_tle(), "Open TLE file")
        add("Ctrl+Shift+O", lambda: self.station_view._pick_station(), "Open station file")
        add("Ctrl+F", lambda: (self.tabs.setCurrentWidget(self.station_view), self.station_view.search.setFocus()),
            "Search targets")
        add("Esc", self.cancel_jobs, "Cancel")
        add("Ctrl+Q", self.close, "Quit")
        for i in range(len(TABS)):
            add(f"Ctrl+{i + 1}", lambda i=i: self.tabs.setCurrentIndex(i), TABS[i].replace("&&", "&"))

    # ---------------------------------------------------------------- messages
    _closed = False

    def log(self, text: str):
        if self._closed:
            return
        self.messages.appendPlainText(time.strftime("%H:%M:%S ") + text)

    def show_error(self, text: str, details: str = ""):
        self.error_label.setText(text)
        self.log("ERROR: " + text)

    # ---------------------------------------------------------------- jobs
    def run_job(self, fn, name, on_done=None, on_end=None, on_cancel=None, on_progress=None, pool=None) -> Job:
        job = Job(fn, name)
        self.jobs.append(job)
        self.progress.setRange(0, 0)
        self.progress.setFormat(name)
        self.progress.show()
        self.cancel_btn.show()
        t0 = time.perf_counter()

        def progress(stage, done, total, msg):
            if total > 0:
                self.progress.setRange(0, total)
                self.progress.setValue(done)
            self.progress.setFormat(f"{name}: {stage} %v/%m" if total > 0 else f"{name}: {stage}")
            if on_progress:
                on_progress(stage, done, total, msg)

        def end():
            if job in self.jobs:
                self.jobs.remove(job)
            if not self.jobs:
                self.progress.hide()
                self.cancel_btn.hide()
            if on_end:
                on_end()

        def done(result):
            self.log(f"{name} finished in {time.perf_counter() - t0:.1f} s")
            try:
                if on_done:
                    on_done(result)
            except Exception as exc:  # noqa: BLE001
                import traceback
                self.errors.report(exc, traceback.format_exc())
            end()

        def failed(exc, tb):
            self.errors.report(exc, tb)
            end()

        def cancelled(partial):
            self.log(f"{name} cancelled after {time.perf_counter() - t0:.1f} s")
            try:
                if on_cancel:
                    on_cancel(partial)
            finally:
                end()

        def unless_closed(fn):
            # a job that ends after the window closed (its widgets may be deleted) reports to no one
            def call(*a):
                if not self._closed:
                    fn(*a)
            return call

        job.signals.progress.connect(unless_closed(progress))
        job.signals.finished.connect(unless_closed(done))
        job.signals.failed.connect(unless_closed(failed))
        job.signals.cancelled.connect(unless_closed(cancelled))
        job.start(pool or self.pool)
        return job

    def cancel_jobs(self):
        for j in list(self.jobs):
            j.cancel()
        if self.jobs:
            self.log("cancel requested")

    def closeEvent(self, ev):
        self._closed = True
        self.settings.setValue("geometry", self.saveGeometry())
        self.settings.sync()
        self.cancel_jobs()
        self.mount_view.shutdown()
        self.pool.waitForDone(5000)
        if self._gc_held:                    # the workers are done: automatic collection may come back
            from . import gcguard
            self._gc_held = False
            gcguard.release()
        # the simulation process (app.qt.procworker) stays for the process's life: app.py stops it at quit
        super().closeEvent(ev)
