"""Synthetic light curves for the inversion tests: a torque-free tumble (thesis Table 2.6
ω₀ and J) under a fixed Sun and a slowly moving observer, rendered with the convex engine."""
from __future__ import annotations

import numpy as np

from lcsim_core.attitude import quat_rotate, torque_free
from lcsim_core.inversion.input import prepare

W0 = [0.04082483, 0.08164966, 0.04082483]     # thesis Table 2.6, rad/s
J = np.diag([1.0, 2.0, 3.0])


def _tumble(n: int, step_s: float, phase0: float = 0.4, dphase: float = 0.6):
    """Times (s), attitude quaternions and the inertial Sun / observer unit vectors of the tumble."""
    t = np.arange(n) * step_s
    q, _ = torque_free([0, 0, 0, 1], W0, J, t)
    sun = np.broadcast_to([1.0, 0.0, 0.0], (n, 3)).copy()
    ang = phase0 + dphase * t / max(t[-1], 1.0)
    obs = np.column_stack([np.cos(ang), np.sin(ang), 0.2 * np.ones(n)])
    obs /= np.linalg.norm(obs, axis=1)[:, None]
    return t, q, sun, obs


def tumble_geometry(n: int = 1080, step_s: float = 10.0, phase0: float = 0.4, dphase: float = 0.6):
    _, q, sun, obs = _tumble(n, step_s, phase0, dphase)
    return quat_rotate(q, sun), quat_rotate(q, obs)


def tumble_table(model: str = "cube", n: int = 500, step_s: float = 20.0, start: str = "2023-03-26T05:00:00",
                 body: bool = True):
    """The tumble's light curve as a table in the lcsim light-curve schema: Î of a bundled model by the
    convex facet sum with the thesis Phong, as irradiance at 38,000 km, with the body-frame Sun/observer
    vectors (``body``) or the inertial ones in the GCRS columns (for an attitude given separately)."""
    import astropy.units as u
    from astropy.table import Table
    from astropy.time import Time

    from lcsim_core.brdf import reflectance_matrix
    from lcsim_core.inversion.pipeline import THESIS_BRDF
    from lcsim_core.models import load_model
    from lcsim_core.units import irradiance_from_normalized

    t, q, sun, obs = _tumble(n, step_s)
    L, O = quat_rotate(q, sun), quat_rotate(q, obs)
    s = load_model(model)
    ihat = reflectance_matrix(s.normals, L, O, THESIS_BRDF()) @ s.areas
    r = np.full(n, 3.8e7)
    tab = Table()
    tab["time"] = Time(start, scale="utc") + t * u.s
    tab["irradiance"] = irradiance_from_normalized(ihat, r)
    tab["range"] = r
    tab["f_sun"] = np.ones(n)
    tab["flags"] = np.zeros(n, dtype=np.int32)
    if body:
        tab["sun_body"], tab["obs_body"] = L, O
    else:
        tab["sun_gcrs"], tab["obs_gcrs"] = sun, obs
    return tab


def light_curve(shape, brdf, n: int = 1080, step_s: float = 10.0, engine: str = "convex", resolution=None):
    from lcsim_core.render import normalized_irradiance
    L, O = tumble_geometry(n, step_s)
    ihat = normalized_irradiance(shape, L, O, engine=engine, resolution=resolution).Ihat
    return prepare(L, O, ihat=ihat)


def table26_data(shape):
    """Noiseless Î of ``shape`` (with its own materials) on the thesis Table 2.6 geometry (GOES 15 from
    POGS, 2023-03-26 05:00 UTC, 1,080 samples at 10 s, the bundled goes15-2023.tle): the reproductions'
    own geometry and light curve (tests/bench/bench_inversion.py ``geometry``, ``noiseless``); the
    samples in the Earth's shadow are not observable."""
    import sys
    from pathlib import Path
    bench = str(Path(__file__).resolve().parent / "bench")
    if bench not in sys.path:
        sys.path.insert(0, bench)
    import bench_inversion
    return bench_inversion.noiseless(bench_inversion.geometry(), shape)
