"""An image view for FITS frames: zscale + asinh stretch (astropy.visualization), zoom and pan
(pyqtgraph's view box), a cursor readout of pixel, value and RA/Dec (astropy WCS), and markers."""
from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget


def stretch(data: np.ndarray) -> np.ndarray:
    """zscale limits, then asinh (astropy.visualization), as 8-bit grey levels for display."""
    from astropy.visualization import AsinhStretch, ImageNormalize, ZScaleInterval
    norm = ImageNormalize(data, interval=ZScaleInterval(), stretch=AsinhStretch(), clip=True)
    out = norm(data)
    out = np.asarray(np.ma.filled(out, 0.0) if np.ma.isMaskedArray(out) else out, dtype=np.float32)
    # 8-bit for the screen (computed in the worker): Qt then shows it without a per-pixel pass on the UI thread
    return np.round(out * 255.0).astype(np.uint8)


class FrameView(QWidget):
    def __init__(self, parent=None):
        super().__init__(parent)
        self.plot = pg.PlotWidget()
        self.plot.setAspectLocked(True)
        self.plot.setLabel("bottom", "x (pixel, 0-based)")
        self.plot.setLabel("left", "y (pixel)")
        self.image = pg.ImageItem()
        self.plot.addItem(self.image)
        self.stars = pg.ScatterPlotItem(symbol="o", size=14, pen=pg.mkPen((0, 170, 255), width=1.2), brush=None,
                                        name="catalogue stars")
        self.detections = pg.ScatterPlotItem(symbol="s", size=10, pen=pg.mkPen((255, 140, 0), width=1), brush=None,
                                             name="detections")
        self.obj = pg.ScatterPlotItem(symbol="o", size=26, pen=pg.mkPen((255, 0, 0), width=2), brush=None,
                                      name="object")
        self.aperture = pg.PlotDataItem(pen=pg.mkPen((0, 220, 0), width=1.5), name="aperture")
        for it in (self.stars, self.detections, self.obj, self.aperture):
            self.plot.addItem(it)
        leg = self.plot.addLegend(offset=(10, 10))
        for it, lab in ((self.stars, "catalogue stars"), (self.detections, "detections"), (self.obj, "object"),
                        (self.aperture, "aperture")):
            leg.addItem(it, lab)
        self.readout = QLabel("move the cursor over the image")
        self.readout.setObjectName("pixel_readout")
        self.title = QLabel("")
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.title)
        lay.addWidget(self.plot, 1)
        lay.addWidget(self.readout)
        self.data = None
        self.wcs = None
        self.plot.scene().sigMouseMoved.connect(self._moved)

    def set_frame(self, data, display, wcs, title="", stars_xy=None, object_xy=None, detections_xy=None,
                  aperture=None):
        self.data, self.wcs = data, wcs
        # 8-bit grey with no levels: pyqtgraph's direct path (10 ms for 4096^2; 65 ms with levels (0, 255))
        self.image.setImage(display, levels=None if display.dtype == np.uint8 else (0.0, 1.0), autoLevels=False)
        self.stars.setData(*(stars_xy if stars_xy is not None else ([], [])))
        self.detections.setData(*(detections_xy if detections_xy is not None else ([], [])))
        self.obj.setData(*([[object_xy[0]], [object_xy[1]]] if object_xy is not None else ([], [])))
        if aperture is not None:
            x, y, r = aperture
            a = np.linspace(0, 2 * np.pi, 73)
            self.aperture.setData(x + r * np.cos(a), y + r * np.sin(a))
        else:
            self.aperture.setData([], [])
        self.title.setText(title)
        ny, nx = data.shape
        # ImageItem pixel (i, j) covers [i, i+1): shift so that pixel centres sit on integers (astropy origin 0)
        self.image.setRect(-0.5, -0.5, nx, ny)
        self.plot.setRange(xRange=(-0.5, nx - 0.5), yRange=(-0.5, ny - 0.5), padding=0.01)

    def pixel_info(self, x: float, y: float) -> str:
        """Readout text at view position (x, y): pixel, value (ADU), RA/Dec from the WCS."""
        if self.data is None:
            return ""
        i, j = int(round(x)), int(round(y))
        ny, nx = self.data.shape
        if not (0 <= i < nx and 0 <= j < ny):
            return f"x {x:.1f}  y {y:.1f}  (outside the frame)"
        text = f"pixel ({i}, {j})  value {self.data[j, i]:.1f} ADU"
        if self.wcs is not None and self.wcs.has_celestial:
            ra, dec = self.wcs.pixel_to_world_values(x, y)
            from astropy.coordinates import Angle
            text += (f"  RA {Angle(float(ra), 'deg').to_string(unit='hourangle', sep=':', precision=2)}"
                     f"  Dec {Angle(float(dec), 'deg').to_string(unit='deg', sep=':', precision=1, alwayssign=True)}")
        return text

    def _moved(self, pos):
        if self.data is None:
            return
        p = self.plot.getPlotItem().vb.mapSceneToView(pos)
        self.readout.setText(self.pixel_info(p.x(), p.y()))
