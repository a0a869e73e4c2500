"""pyqtgraph set-up shared by the views (see the package docstring for why pyqtgraph)."""
from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg

pg.setConfigOptions(imageAxisOrder="row-major", antialias=True, background="w", foreground="k")


def time_axis():
    """Bottom axis showing UTC clock time for x in Unix seconds."""
    return pg.DateAxisItem(orientation="bottom", utcOffset=0)


def polar_xy(az_deg, el_deg):
    """Screen position of az/el on a polar plot: radius 90 - el (zenith at the centre), North up, East right."""
    az = np.radians(np.asarray(az_deg, float))
    r = 90.0 - np.asarray(el_deg, float)
    return r * np.sin(az), r * np.cos(az)


def polar_grid(plot: pg.PlotItem):
    plot.setAspectLocked(True)
    plot.hideAxis("left")
    plot.hideAxis("bottom")
    pen = pg.mkPen((170, 170, 170), width=1, style=pg.QtCore.Qt.DashLine)
    a = np.linspace(0, 2 * math.pi, 181)
    for el in (0, 30, 60):
        r = 90 - el
        plot.plot(r * np.sin(a), r * np.cos(a), pen=pen)
        t = pg.TextItem(f"{el}°", color=(120, 120, 120), anchor=(0, 1))
        t.setPos(0, r)
        plot.addItem(t)
    for az, lab in ((0, "N"), (90, "E"), (180, "S"), (270, "W")):
        x, y = polar_xy(az, -8)
        t = pg.TextItem(lab, color=(60, 60, 60), anchor=(0.5, 0.5))
        t.setPos(float(x), float(y))
        plot.addItem(t)
        x0, y0 = polar_xy(az, 0)
        plot.plot([0, float(x0)], [0, float(y0)], pen=pen)
    plot.setRange(xRange=(-100, 100), yRange=(-100, 100))


def color(i: int):
    return pg.intColor(i, hues=12, values=1, maxValue=200)


def fresh_legend(plot: pg.PlotItem, offset=(-10, 10)):
    """The plot's legend, emptied (addLegend returns the existing one, so items would pile up)."""
    leg = plot.addLegend(offset=offset)
    leg.clear()
    return leg


def row_ticks(plot: pg.PlotItem, names):
    """Object names as left-axis ticks, small enough that one per row fits."""
    from PySide6.QtGui import QFont
    ax = plot.getAxis("left")
    f = QFont()
    f.setPointSize(7)
    ax.setStyle(tickFont=f, autoExpandTextSpace=True, hideOverlappingLabels=False)
    ax.setWidth(120)
    ax.setTicks([[(i, str(n)[:20]) for i, n in enumerate(names)]])
