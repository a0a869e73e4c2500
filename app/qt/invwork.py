"""The inversion view's work, Qt-free so that the worker process (app.qt.procworker) imports it cheaply.

The inversion holds the interpreter lock in long C calls (seconds of UI stall measured with a thread
worker: see the report of issue 14 item 6), so the view runs it in the worker process like the simulation.
"""
from __future__ import annotations

import numpy as np


def invert_for_view(path, brdf_text, attitude, truth, settings, progress=None, cancel=None):
    """The same chain as ``lcsim invert`` (load_light_curves -> load_truth -> invert), plus the re-simulated
    light curve of the recovered mesh for the residual plot. Runs in the worker process; a cancel raises
    a KeyboardInterrupt there (procworker reports it as cancelled)."""
    from lcsim_core.inversion import metrics
    from lcsim_core.inversion.pipeline import THESIS_BRDF, invert, load_light_curves, load_truth
    from lcsim_core.progress import Cancelled, ProgressEvent
    from lcsim_core.scene import parse_brdf
    if progress is not None:
        progress(ProgressEvent("reading", 0, 4, "reading the light curve"))
    try:
        data = load_light_curves(str(path), attitude=attitude or None)
        brdf = parse_brdf(brdf_text).brdf if brdf_text else THESIS_BRDF()
        truth_mesh = load_truth(truth) if truth else None
        result = invert(data, brdf, truth=truth_mesh, progress=progress, cancel=cancel, **settings)
    except Cancelled:
        raise KeyboardInterrupt("cancelled by the user") from None
    model = None
    if result.mesh is not None:
        model = metrics.simulate(result.mesh, data.sun_body, data.obs_body, brdf)
    return dict(result=result, ihat=np.asarray(data.ihat), model=model, path=str(path))
