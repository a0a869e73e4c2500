"""The Qt desk app (PySide6): a thin view layer over ``lcsim_core``, ``station_config`` and ``app.mount``.

Nothing here computes geometry or physics or reads file formats: every number on screen comes
back from a core call (plan, schedule, simulation, photometry) or from the mount driver.
Long work runs in workers (:mod:`app.qt.jobs`) with progress and cancel, so the window never
freezes; every error lands in the window (:mod:`app.qt.errors`).

Plots use **pyqtgraph**, not matplotlib's Qt backend: the views are interactive (a time
cursor scrubbing a timeline and a polar sky view, zoom/pan over a 4096 x 4096 frame with a
live cursor readout, light curves of thousands of points redrawn on every selection), which
pyqtgraph draws natively in Qt's scene graph at interactive rates, while a matplotlib canvas
redraws the whole figure through Agg on each change (hundreds of ms for such images).
pyqtgraph is pure Python over Qt and numpy (no compiled part of its own) and is what
MountWizzard4, a PySide6 + skyfield observatory app, uses. Static figures the core already
makes (``plot_plan``, ``plot_light_curve``) stay matplotlib and are written to files.

Entry point: ``python -m app.planner`` (``make app``).
"""
