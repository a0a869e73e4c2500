"""Station and targets: station presets or a user file, the telescope and constraint values; the target
list (bundled catalogue, a TLE file or pasted lines) with element age, stale marks, search, priority
and the planning SNR's albedo-area per target."""
from __future__ import annotations

from PySide6.QtCore import QSortFilterProxyModel, Qt, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (QComboBox, QDateEdit, QFileDialog, QGroupBox, QHBoxLayout, QHeaderView,
                               QLabel, QLineEdit, QPlainTextEdit, QPushButton, QSplitter, QTableView, QVBoxLayout,
                               QWidget)

from .session import DEFAULT_ALBEDO_AREA_M2, DEFAULT_PRIORITY, bundled_tle_files, target_rows
from .tablemodel import RowsModel

STALE = QColor(255, 220, 200)

TARGET_HEADERS = ["satnum", "name", "priority", "albedo-area m2", "element age d", "stale", "epoch", "TLEs"]


class StationView(QWidget):
    station_changed = Signal(object)
    catalog_changed = Signal(object)

    def __init__(self, window):
        super().__init__()
        self.win = window
        self.station = None
        self.catalog = None
        self.priorities: dict[int, float] = {}
        self.albedo: dict[int, float] = {}

        # ---- station
        self.station_box = QComboBox()
        self.station_box.setObjectName("station_box")
        self.station_file_btn = QPushButton("Station file…")
        self.station_info = QLabel()
        self.station_info.setObjectName("station_info")
        self.station_info.setTextInteractionFlags(Qt.TextSelectableByMouse)
        self.station_info.setWordWrap(True)
        self.station_info.setAlignment(Qt.AlignTop | Qt.AlignLeft)
        sbox = QGroupBox("Station")
        sl = QVBoxLayout(sbox)
        row = QHBoxLayout()
        row.addWidget(QLabel("preset"))
        row.addWidget(self.station_box, 1)
        row.addWidget(self.station_file_btn)
        sl.addLayout(row)
        sl.addWidget(self.station_info, 1)

        # ---- targets
        self.source_box = QComboBox()
        self.source_box.setObjectName("source_box")
        self.tle_file_btn = QPushButton("TLE file…")
        self.paste = QPlainTextEdit()
        self.paste.setPlaceholderText("…or paste 2- or 3-line TLEs here and press 'Use pasted'")
        self.paste.setMaximumHeight(90)
        self.paste_btn = QPushButton("Use pasted")
        self.date = QDateEdit()
        self.date.setCalendarPopup(True)
        self.date.setDisplayFormat("yyyy-MM-dd")
        self.date.setObjectName("night_date")
        self.search = QLineEdit()
        self.search.setPlaceholderText("search name or NORAD number")
        self.search.setObjectName("search")
        self.model = RowsModel(TARGET_HEADERS)
        self.model.editable = {2, 3}
        self.model.on_edit = self._edit
        self.proxy = QSortFilterProxyModel()
        self.proxy.setSourceModel(self.model)
        self.proxy.setFilterCaseSensitivity(Qt.CaseInsensitive)
        self.proxy.setFilterKeyColumn(-1)
        self.table = QTableView()
        self.table.setModel(self.proxy)
        self.table.setSortingEnabled(True)
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeToContents)
        self.table.horizontalHeader().setStretchLastSection(True)
        self.target_note = QLabel()
        self.target_note.setWordWrap(True)
        tbox = QGroupBox("Targets")
        tl = QVBoxLayout(tbox)
        r1 = QHBoxLayout()
        r1.addWidget(QLabel("catalogue"))
        r1.addWidget(self.source_box, 1)
        r1.addWidget(self.tle_file_btn)
        r1.addWidget(QLabel("night of"))
        r1.addWidget(self.date)
        tl.addLayout(r1)
        r2 = QHBoxLayout()
        r2.addWidget(self.paste, 1)
        r2.addWidget(self.paste_btn)
        tl.addLayout(r2)
        tl.addWidget(self.search)
        tl.addWidget(self.table, 1)
        tl.addWidget(self.target_note)

        split = QSplitter(Qt.Horizontal)
        split.addWidget(sbox)
        split.addWidget(tbox)
        split.setStretchFactor(1, 2)
        lay = QVBoxLayout(self)
        lay.addWidget(split)

        self.station_box.activated.connect(lambda _i: self.load_station(self.station_box.currentData()))
        self.station_file_btn.clicked.connect(self._pick_station)
        self.source_box.activated.connect(lambda _i: self.load_catalog(self.source_box.currentData()))
        self.tle_file_btn.clicked.connect(self._pick_tle)
        self.paste_btn.clicked.connect(lambda: self.load_catalog_text(self.paste.toPlainText()))
        self.search.textChanged.connect(self.proxy.setFilterFixedString)
        self.date.dateChanged.connect(lambda _d: self._refresh_targets())

    # ---------------------------------------------------------------- station
    def fill_presets(self):
        from station_config import list_stations
        self.station_box.clear()
        for name in list_stations():
            self.station_box.addItem(name, name)

    def load_station(self, name_or_path) -> bool:
        from station_config import load_station
        try:
            st = load_station(name_or_path)
        except Exception as exc:  # noqa: BLE001 - shown, the previous station stays
            self.win.errors.report(exc)
            return False
        self.station = st
        key = str(name_or_path)
        if self.station_box.findData(key) < 0:
            self.station_box.addItem(f"{st.name} ({key})", key)
        self.station_box.setCurrentIndex(self.station_box.findData(key))
        self.station_info.setText(station_html(st))
        self.win.settings.setValue("station", key)
        self.station_changed.emit(st)
        return True

    def _pick_station(self):
        path, _ = QFileDialog.getOpenFileName(self, "Station file", "", "Station TOML (*.toml);;All files (*)")
        if path:
            self.load_station(path)

    # ---------------------------------------------------------------- targets
    def fill_sources(self):
        self.source_box.clear()
        for p in bundled_tle_files():
            self.source_box.addItem(f"bundled: {p.name}", str(p))

    def load_catalog(self, path) -> bool:
        from lcsim_core.orbit import Catalog
        try:
            cat = Catalog.from_file(path)
            if len(cat) == 0:
                raise ValueError(f"{path}: no TLEs in the file")
        except Exception as exc:  # noqa: BLE001
            self.win.errors.report(exc)
            return False
        key = str(path)
        if self.source_box.findData(key) < 0:
            self.source_box.addItem(key, key)
        self.source_box.setCurrentIndex(self.source_box.findData(key))
        self.win.settings.setValue("catalog", key)
        self._set_catalog(cat)
        return True

    def load_catalog_text(self, text: str) -> bool:
        from lcsim_core.orbit import Catalog
        try:
            cat = Catalog.from_text(text)
            if len(cat) == 0:
                raise ValueError("the pasted text holds no TLEs")
        except Exception as exc:  # noqa: BLE001
            self.win.errors.report(exc)
            return False
        self._set_catalog(cat)
        return True

    def _pick_tle(self):
        path, _ = QFileDialog.getOpenFileName(self, "TLE file", "", "TLE (*.tle *.txt);;All files (*)")
        if path:
            self.load_catalog(path)

    def _set_catalog(self, cat):
        self.catalog = cat
        self._refresh_targets()
        self.catalog_changed.emit(cat)

    def night_date(self) -> str:
        return self.date.date().toString("yyyy-MM-dd")

    def _refresh_targets(self):
        if self.catalog is None:
            return
        try:
            rows = target_rows(self.catalog, self.night_date())
        except Exception as exc:  # noqa: BLE001
            self.win.errors.report(exc)
            return
        from lcsim_core.plan import STALE_WARN_DAYS
        data, colors, tips = [], {}, {}
        for i, r in enumerate(rows):
            data.append([r["satnum"], r["name"], self.priorities.get(r["satnum"], DEFAULT_PRIORITY),
                         self.albedo.get(r["satnum"], DEFAULT_ALBEDO_AREA_M2), r["age_days"],
                         "STALE" if r["stale"] else "", r["epoch"], r["n_tle"]])
            if r["stale"]:
                colors[i] = STALE
                tips[i] = f"elements {abs(r['age_days']):.0f} d from the night (> {STALE_WARN_DAYS:g} d): fetch fresh TLEs"
        self.model.set_rows(TARGET_HEADERS, data, colors, tips)
        n_stale = sum(r["stale"] for r in rows)
        self.target_note.setText(
            f"{len(rows)} objects; element age = night date minus the newest epoch "
            f"({n_stale} stale, > {STALE_WARN_DAYS:g} d, shaded). Priority (higher first) drives the schedule; "
            "albedo-area is the Lambertian-sphere proxy the planning SNR uses (edit per target; default "
            f"{DEFAULT_ALBEDO_AREA_M2:g} m²).")

    def _edit(self, row, col, value) -> bool:
        try:
            v = float(value)
            if not v == v or (col == 3 and v <= 0):
                raise ValueError
        except (TypeError, ValueError):
            what = "priority" if col == 2 else "albedo-area (m², > 0)"
            self.win.errors.report(f"{what}: {value!r} is not a valid number")
            return False
        sat = self.model.raw[row][0]
        (self.priorities if col == 2 else self.albedo)[sat] = v
        self.model.raw[row][col] = v
        return True

    def set_priority(self, satnum: int, value: float):
        self.priorities[int(satnum)] = float(value)
        self._refresh_targets()


def station_html(st) -> str:
    c, t = st.constraints, st.telescope
    m = st.mount
    mask = "none" if c.horizon_mask is None else f"{len(c.horizon_mask.az_deg)} points"
    fov = t.fov_deg
    rows = [("name", st.name), ("file", st.source),
            ("latitude / longitude", f"{st.lat_deg:.4f}° N, {st.lon_deg:.4f}° E"), ("height (WGS-84)", f"{st.height_m:.0f} m"),
            ("<b>constraints</b>", ""), ("min elevation", f"{c.min_elevation_deg:g}°"), ("horizon mask", mask),
            ("Moon exclusion", f"{c.moon_exclusion_deg:g}°"), ("SNR limit", f"{c.snr_limit:g}"),
            ("darkness: Sun below", f"{c.sun_altitude_max_deg:g}°"),
            ("<b>telescope</b>", ""), ("aperture / obstruction", f"{t.aperture_m:.4g} m / {t.obstruction_m:.4g} m"),
            ("focal length", f"{t.focal_length_m:.4g} m (f/{t.f_number:.3g})"),
            ("sensor", f"{t.pixels[0]} × {t.pixels[1]} px of {t.pixel_size_m * 1e6:.3g} µm"),
            ("pixel scale / field", f"{t.pixel_scale_arcsec:.4g}″ / {fov[0]:.3f}° × {fov[1]:.3f}°"),
            ("gain, read noise, dark", f"{t.gain_e_per_adu:g} e⁻/ADU, {t.read_noise_e:g} e⁻, {t.dark_current_e_per_s:g} e⁻/px/s"),
            ("full well, ADC", f"{t.full_well_e:.0f} e⁻, {t.adc_bits} bit"),
            ("seeing, exposure", f"{t.seeing_fwhm_arcsec:g}″, {t.integration_time_s:g} s"), ("QE curve", t.qe_curve),
            ("sky (zenith)", f"{st.sky.zenith_mpsas:g} mag/arcsec²")]
    if m is not None:
        rows += [("<b>mount</b>", ""), ("model / port", f"{m.model} on {m.port}"),
                 ("slew rate", f"{m.slew_rate_deg_s:g}°/s"),
                 ("settle", f"{getattr(m, 'settle_s', None)} s" if getattr(m, "settle_s", None) is not None
                  else "not in the file (schedule assumes lcsim_core.schedule.DEFAULT_SETTLE_S)"),
                 ("Sun exclusion", f"{m.sun_exclusion_deg:g}°")]
    return "<table>" + "".join(f"<tr><td>{k}&nbsp;&nbsp;</td><td>{v}</td></tr>" for k, v in rows) + "</table>"
