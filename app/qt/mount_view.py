"""Mount panel: a serial port (serial.tools.list_ports) or the bundled simulator, status, goto / track /
park / stop, the safety state and every refusal with its reason, "run the schedule", and a log pane of
every exchange (the ``lcsim.mount`` logger, wire exchanges included). Everything goes through
app.mount.Mount (safety rules live in the driver, not here); blocking calls run in a one-thread pool."""
from __future__ import annotations

import logging
import math
import time

from PySide6.QtCore import QObject, Qt, QThreadPool, QTimer, Signal
from PySide6.QtWidgets import (QCheckBox, QComboBox, QDoubleSpinBox, QGridLayout, QGroupBox, QHBoxLayout, QLabel,
                               QLineEdit, QPlainTextEdit, QPushButton, QSplitter, QVBoxLayout, QWidget)

from .jobs import Job
from .night_view import _table
from .tablemodel import RowsModel

RUN_COLS = ["name", "start", "end", "status", "windows", "exposed_s", "stopped_by"]


class _LogBridge(QObject, logging.Handler):
    line = Signal(str, int)

    def __init__(self):
        QObject.__init__(self)
        logging.Handler.__init__(self, logging.DEBUG)
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)-5s %(name)s: %(message)s", "%H:%M:%S"))

    def emit(self, record):  # logging.Handler.emit, any thread
        try:
            self.line.emit(self.format(record), record.levelno)
        except RuntimeError:
            pass


class MountView(QWidget):
    def __init__(self, window):
        super().__init__()
        self.win = window
        self.station = None
        self.mount = None
        self.sim = None
        self.clock = None
        self.schedule = None
        self.catalog = None
        self.refusals: list[str] = []
        self.pool = QThreadPool(self)
        self.pool.setMaxThreadCount(1)
        self._busy = 0
        self._run_job = None

        self.port_box = QComboBox()
        self.port_box.setEditable(True)
        self.port_box.setObjectName("port_box")
        self.refresh_btn = QPushButton("Refresh ports")
        self.sim_btn = QPushButton("Start simulator")
        self.sim_btn.setObjectName("sim_btn")
        self.scale = QDoubleSpinBox()
        self.scale.setRange(1, 1000)
        self.scale.setValue(1)
        self.scale.setPrefix("clock ×")
        self.sim_start = QLineEdit()
        self.sim_start.setPlaceholderText("sim sky time UTC (default: now, or the schedule's start)")
        self.connect_btn = QPushButton("Connect")
        self.connect_btn.setObjectName("connect_btn")
        conn = QGroupBox("Connection")
        cl = QGridLayout(conn)
        cl.addWidget(QLabel("port"), 0, 0)
        cl.addWidget(self.port_box, 0, 1, 1, 2)
        cl.addWidget(self.refresh_btn, 0, 3)
        cl.addWidget(self.sim_btn, 1, 0)
        cl.addWidget(self.scale, 1, 1)
        cl.addWidget(self.sim_start, 1, 2)
        cl.addWidget(self.connect_btn, 1, 3)

        self.status = QLabel("not connected")
        self.status.setObjectName("mount_status")
        self.status.setWordWrap(True)
        self.safety = QLabel("")
        self.safety.setObjectName("mount_safety")
        self.safety.setWordWrap(True)
        self.refusal = QLabel("")
        self.refusal.setObjectName("mount_refusal")
        self.refusal.setWordWrap(True)
        self.refusal.setStyleSheet("color: #b00000; font-weight: bold")
        stat = QGroupBox("Status and safety")
        sl = QVBoxLayout(stat)
        for w in (self.status, self.safety, self.refusal):
            sl.addWidget(w)

        self.az = QDoubleSpinBox()
        self.az.setRange(0, 360)
        self.az.setDecimals(3)
        self.az.setSuffix("° az")
        self.el = QDoubleSpinBox()
        self.el.setRange(-90, 90)
        self.el.setDecimals(3)
        self.el.setValue(45)
        self.el.setSuffix("° el")
        self.ra = QLineEdit()
        self.ra.setPlaceholderText("RA hh:mm:ss (ICRS)")
        self.dec = QLineEdit()
        self.dec.setPlaceholderText("Dec ±dd:mm:ss")
        self.override = QCheckBox("override Sun-up rule")
        self.goto_altaz_btn = QPushButton("Goto az/el")
        self.goto_altaz_btn.setObjectName("goto_altaz")
        self.goto_radec_btn = QPushButton("Goto RA/Dec")
        self.track_btn = QPushButton("Track sidereal")
        self.park_btn = QPushButton("Park")
        self.unpark_btn = QPushButton("Unpark")
        self.stop_btn = QPushButton("STOP (F9)")
        self.stop_btn.setStyleSheet("background: #c00000; color: white; font-weight: bold")
        ctl = QGroupBox("Commands")
        gl = QGridLayout(ctl)
        gl.addWidget(self.az, 0, 0)
        gl.addWidget(self.el, 0, 1)
        gl.addWidget(self.goto_altaz_btn, 0, 2)
        gl.addWidget(self.ra, 1, 0)
        gl.addWidget(self.dec, 1, 1)
        gl.addWidget(self.goto_radec_btn, 1, 2)
        gl.addWidget(self.track_btn, 2, 0)
        gl.addWidget(self.park_btn, 2, 1)
        gl.addWidget(self.unpark_btn, 2, 2)
        gl.addWidget(self.override, 3, 0, 1, 2)
        gl.addWidget(self.stop_btn, 3, 2)

        self.run_model = RowsModel(RUN_COLS)
        self.run_table = _table(self.run_model)
        self.run_btn = QPushButton("Run the schedule")
        self.run_btn.setObjectName("run_schedule")
        self.abort_btn = QPushButton("Abort the run")
        self.sched_label = QLabel("No schedule: build one on the Schedule tab and press 'Send to mount panel'.")
        self.sched_label.setWordWrap(True)
        sched = QGroupBox("Schedule")
        schl = QVBoxLayout(sched)
        r = QHBoxLayout()
        r.addWidget(self.run_btn)
        r.addWidget(self.abort_btn)
        r.addStretch(1)
        schl.addWidget(self.sched_label)
        schl.addLayout(r)
        schl.addWidget(self.run_table)

        self.log_pane = QPlainTextEdit()
        self.log_pane.setObjectName("mount_log")
        self.log_pane.setReadOnly(True)
        self.log_pane.setMaximumBlockCount(5000)
        left = QWidget()
        ll = QVBoxLayout(left)
        for w in (conn, stat, ctl, sched):
            ll.addWidget(w)
        right = QWidget()
        rl = QVBoxLayout(right)
        rl.addWidget(QLabel("Every exchange (lcsim.mount log)"))
        rl.addWidget(self.log_pane)
        split = QSplitter(Qt.Horizontal)
        split.addWidget(left)
        split.addWidget(right)
        lay = QVBoxLayout(self)
        lay.addWidget(split)

        self.bridge = _LogBridge()
        self.bridge.line.connect(self._log_line)
        lg = logging.getLogger("lcsim.mount")
        lg.addHandler(self.bridge)
        if lg.level == logging.NOTSET or lg.level > logging.DEBUG:
            lg.setLevel(logging.DEBUG)
        self.timer = QTimer(self)
        self.timer.setInterval(1000)
        self.timer.timeout.connect(self.poll)

        self.refresh_btn.clicked.connect(self.refresh_ports)
        self.sim_btn.clicked.connect(lambda: self.start_simulator())
        self.connect_btn.clicked.connect(lambda: self.connect_mount())
        self.goto_altaz_btn.clicked.connect(lambda: self.goto_altaz(self.az.value(), self.el.value()))
        self.goto_radec_btn.clicked.connect(self._goto_radec)
        self.track_btn.clicked.connect(lambda: self._op("track", lambda m: m.set_tracking(
            "sidereal", override_sun=self.override.isChecked())))
        self.park_btn.clicked.connect(lambda: self._op("park", lambda m: m.park(wait=True)))
        self.unpark_btn.clicked.connect(lambda: self._op("unpark", lambda m: m.unpark(
            override_sun=self.override.isChecked())))
        self.stop_btn.clicked.connect(self.stop)
        self.stop_btn.setShortcut("F9")
        self.run_btn.clicked.connect(lambda: self.run_schedule())
        self.abort_btn.clicked.connect(self.abort_run)
        self.refresh_ports()

    # ---------------------------------------------------------------- set-up
    def set_station(self, st):
        self.station = st
        if st.mount is not None and self.port_box.findText(st.mount.port) < 0:
            self.port_box.addItem(st.mount.port)

    def refresh_ports(self):
        try:
            from serial.tools import list_ports
            ports = [p.device for p in list_ports.comports()]
        except Exception as exc:  # noqa: BLE001
            self.win.errors.report(exc)
            ports = []
        cur = self.port_box.currentText()
        self.port_box.clear()
        self.port_box.addItems(ports)
        if self.station is not None and self.station.mount is not None and self.station.mount.port not in ports:
            self.port_box.addItem(self.station.mount.port)
        if self.sim is not None:
            self.port_box.addItem(self.sim.port)
        if cur:
            self.port_box.setCurrentText(cur)

    def start_simulator(self, start_unix: float | None = None, scale: float | None = None, **sim_kw):
        """Start app.mount.simulator on a pty with a ScaledClock; the driver will share the clock."""
        from app.mount.clock import ScaledClock
        from app.mount.coords import Site
        from app.mount.simulator import MountSimulator
        if self.station is None:
            self.win.errors.report("choose a station first")
            return None
        try:
            if start_unix is None:
                txt = self.sim_start.text().strip()
                if txt:
                    from lcsim_core.time import as_time
                    start_unix = float(as_time(txt, field="simulator start").unix)
                elif self.schedule is not None and self.schedule.observations:
                    start_unix = float(self.schedule.observations[0].start.unix) - 60.0
                else:
                    start_unix = time.time()
            self.stop_simulator()
            self.clock = ScaledClock(start_unix, float(scale or self.scale.value()))
            self.scale.setValue(self.clock.scale)
            if self.station.mount is not None:
                sim_kw.setdefault("slew_rate_deg_s", self.station.mount.slew_rate_deg_s)
            self.sim = MountSimulator(Site.from_station(self.station), self.clock, **sim_kw)
            port = self.sim.start()
        except Exception as exc:  # noqa: BLE001
            self.win.errors.report(exc)
            return None
        self.refresh_ports()
        self.port_box.setCurrentText(port)
        self.win.log(f"mount simulator on {port} (clock ×{self.clock.scale:g} from "
                     f"{time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime(start_unix))} UTC)")
        return port

    def stop_simulator(self):
        if self.sim is not None:
            self.disconnect_mount()
            self.sim.stop()
            self.sim = None

    def connect_mount(self, port: str | None = None, **mount_kw):
        from app.mount.mount import Mount
        from app.mount.safety import SafetyPolicy
        from app.mount.transport import Transport
        if self.station is None:
            self.win.errors.report("choose a station first")
            return None
        port = port or self.port_box.currentText().strip()
        if not port:
            self.win.errors.report("no port: pick one or start the simulator")
            return None
        self.disconnect_mount()
        m_cfg = self.station.mount
        clock = self.clock if (self.sim is not None and port == self.sim.port) else None
        try:
            kw = dict(model="auto", clock=clock, slew_rate_deg_s=m_cfg.slew_rate_deg_s if m_cfg else None,
                      poll_s=0.02)
            kw.update(mount_kw)
            tkw = {} if m_cfg is None else dict(baudrate=m_cfg.baudrate, bytesize=m_cfg.bytesize, parity=m_cfg.parity,
                                                stopbits=m_cfg.stopbits)
            tkw["timeout_s"] = min(m_cfg.timeout_s if m_cfg else 5.0, 2.0)
            mount = Mount(Transport(port, **tkw), SafetyPolicy.from_station(self.station), **kw)
        except Exception as exc:  # noqa: BLE001
            self.win.errors.report(exc)
            return None
        self.mount = mount
        self.connect_btn.setEnabled(False)
        return self._op("connect", lambda m: m.connect(), on_done=lambda p: (self.connect_btn.setEnabled(True),
                                                                            self.timer.start(), self._show(p)),
                        on_fail=lambda: (self.connect_btn.setEnabled(True), setattr(self, "mount", None)))

    def disconnect_mount(self):
        self.timer.stop()
        if self.mount is not None:
            m, self.mount = self.mount, None
            try:
                m.close()
            except Exception as exc:  # noqa: BLE001
                self.win.log(f"mount close: {exc}")

    def shutdown(self):
        self.abort_run()
        self.pool.waitForDone(3000)
        self.stop_simulator()
        logging.getLogger("lcsim.mount").removeHandler(self.bridge)

    # ---------------------------------------------------------------- operations
    def _op(self, name, fn, on_done=None, on_fail=None):
        """Run fn(mount) on the mount thread; refusals and errors are shown, never raised."""
        if self.mount is None:
            self.win.errors.report(f"{name}: not connected to a mount")
            return None
        mount = self.mount
        job = Job(lambda task: fn(mount), name)
        self._busy += 1

        def done(result):
            self._busy -= 1
            if on_done:
                on_done(result)
            elif result is not None and hasattr(result, "ra"):
                self._show(result)

        def failed(exc, tb):
            self._busy -= 1
            self._error(name, exc, tb)
            if on_fail:
                on_fail()
        job.signals.finished.connect(done)
        job.signals.failed.connect(failed)
        job.signals.cancelled.connect(lambda _p: setattr(self, "_busy", self._busy - 1))
        job.start(self.pool)
        return job

    def _error(self, name, exc, tb=""):
        from app.mount.errors import SafetyError
        if isinstance(exc, SafetyError):
            text = f"{name} REFUSED ({exc.rule}): {exc}"
            self.refusals.append(text)
            self.refusal.setText(text)
            self._log_line(text, logging.ERROR)
        self.win.errors.report(exc if not isinstance(exc, SafetyError) else f"mount: {exc}", tb)

    def goto_altaz(self, az_deg: float, el_deg: float):
        ov = self.override.isChecked()
        return self._op("goto az/el", lambda m: m.goto_altaz(math.radians(az_deg), math.radians(el_deg), wait=True,
                                                             override_sun=ov))

    def _goto_radec(self):
        from astropy.coordinates import Angle
        try:
            ra = Angle(self.ra.text().strip(), unit="hourangle").rad
            dec = Angle(self.dec.text().strip(), unit="deg").rad
        except Exception as exc:  # noqa: BLE001
            self.win.errors.report(f"RA/Dec not readable: {exc}")
            return None
        ov = self.override.isChecked()
        return self._op("goto RA/Dec", lambda m: m.goto(float(ra), float(dec), "icrs", wait=True, override_sun=ov))

    def stop(self):
        """Stop now, on its own thread (not queued behind a running schedule)."""
        import threading
        m = self.mount
        if m is None:
            return
        self.abort_run()

        def go():
            try:
                m.stop()
            except Exception as exc:  # noqa: BLE001
                self.win.errors.report(exc)
        threading.Thread(target=go, name="mount-stop", daemon=True).start()

    def poll(self):
        if self.mount is None or self._busy:
            if self.mount is not None and self._run_job is not None:
                self._show_safety()
            return
        self._op("status", lambda m: m.where_am_i())

    def _show(self, p):
        if p is None:
            return
        from astropy.coordinates import Angle
        m = self.mount
        self.status.setText(
            f"<b>{p.state.value if hasattr(p.state, 'value') else p.state}</b>  model {m.caps.model if m else '?'}  "
            f"tracking {m.tracking_mode if m else '?'}<br>"
            f"JNow RA {Angle(p.ra, 'rad').to_string(unit='hourangle', sep=':', precision=1)}  "
            f"Dec {Angle(p.dec, 'rad').to_string(unit='deg', sep=':', precision=0, alwayssign=True)}  "
            f"az {math.degrees(p.az):.2f}°  el {math.degrees(p.el):.2f}°  at "
            f"{time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime(p.t_unix))} UTC"
            + ("".join(f"<br>warning: {w}" for w in p.warnings)))
        self._show_safety()

    def _show_safety(self):
        m = self.mount
        if m is None:
            return
        try:
            t = m.clock.now()
            saz, salt = m.safety.sun_altaz(t)
        except Exception as exc:  # noqa: BLE001
            self.safety.setText(f"safety state unknown: {exc}")
            return
        sp = m.safety
        up = salt > sp.sun_up
        txt = (f"Sun at {math.degrees(salt):.1f}° (az {math.degrees(saz):.0f}°): "
               + ("<b>Sun up: motion refused (rule sun_up) unless overridden</b>" if up else "motion allowed")
               + f". Rules: elevation ≥ {math.degrees(sp.min_elevation):g}°"
               + (" + horizon mask" if sp.horizon_mask is not None else "")
               + f", Sun exclusion {math.degrees(sp.sun_exclusion):g}°, slew path clear of the Sun cone.")
        if m.state.value == "FAULT":
            txt += f"<br><b>FAULT</b>: {m.fault_reason}"
        self.safety.setText(txt)

    def _log_line(self, text, level):
        if level >= logging.ERROR:
            self.log_pane.appendHtml(f"<span style='color:#b00000'>{_esc(text)}</span>")
        elif level >= logging.WARNING:
            self.log_pane.appendHtml(f"<span style='color:#a06000'>{_esc(text)}</span>")
        else:
            self.log_pane.appendPlainText(text)

    # ---------------------------------------------------------------- schedule
    def set_schedule(self, schedule, catalog):
        self.schedule, self.catalog = schedule, catalog
        rows = [[o.name, o.start, o.end, "pending", 0, 0.0, ""] for o in schedule.observations]
        self.run_model.set_rows(RUN_COLS, rows)
        self.sched_label.setText(f"{len(rows)} observations from the Schedule tab. Run them on the connected mount "
                                 "(the simulator's clock runs the night faster).")

    def run_schedule(self, limit: int | None = None):
        if self.schedule is None:
            self.win.errors.report("no schedule: send one from the Schedule tab")
            return None
        if self.mount is None:
            self.win.errors.report("run the schedule: not connected to a mount")
            return None
        if self._run_job is not None:
            self.win.errors.report("the schedule is already running")
            return None
        from app.mount.tracking import SatelliteTracker, prediction_from_tle
        obs = list(self.schedule.observations)[:limit]
        cat, st, mount = self.catalog, self.station, self.mount
        fov = min(st.telescope.fov_deg)

        def work(task):
            results = []
            for i, o in enumerate(obs):
                task.report("schedule", i, len(obs), o.name)
                now = mount.clock.now()
                t0, t1 = float(o.start.unix), float(o.end.unix)
                if now >= t1:
                    results.append((i, "missed (past its end)", 0, 0.0, ""))
                    task.signals_row(i, "missed (past its end)", 0, 0.0, "")
                    continue
                while mount.clock.now() < t0:
                    task.check()
                    mount.clock.sleep(min(t0 - mount.clock.now(), 10.0 * getattr(mount.clock, "scale", 1.0)))
                task.signals_row(i, "tracking", 0, 0.0, "")
                pred = prediction_from_tle(cat.select([o.satnum]), st.location, t0, t1 + 60.0)
                rep = SatelliteTracker(mount, pred, fov).run(t1, mode="auto")
                row = (i, "done" if rep.stopped_by is None else "stopped", len(rep.windows), rep.exposed_s,
                       rep.stopped_by or "")
                results.append(row)
                task.signals_row(*row)
            task.report("schedule", len(obs), len(obs))
            return results

        job = Job(work, "schedule run")
        job.task.signals_row = lambda *r: job.signals.progress.emit("row", 0, 0, repr(r))
        self._busy += 1

        def progress(stage, done, total, msg):
            if stage == "row":
                i, status, nwin, exposed, stopped = eval(msg)  # noqa: S307 - our own repr of plain values
                self.run_model.raw[i][3:7] = [status, nwin, exposed, stopped]
                self.run_model.layoutChanged.emit()
            else:
                self.sched_label.setText(f"running: {done}/{total} {msg}")

        def end(text):
            self._busy -= 1
            self._run_job = None
            self.sched_label.setText(text)
            self.win.log(text)
        job.signals.progress.connect(progress)
        job.signals.finished.connect(lambda r: end(f"schedule run finished: {len(r)} observations"))
        job.signals.failed.connect(lambda e, tb: (self._error("schedule run", e, tb), end(f"schedule run failed: {e}")))
        job.signals.cancelled.connect(lambda _p: end("schedule run aborted"))
        self._run_job = job
        job.start(self.pool)
        return job

    def abort_run(self):
        if self._run_job is not None:
            self._run_job.cancel()


def _esc(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
