"""Synthetic light curves for the inversion tests: a torque-free tumble (thesis Table 2.6
ω₀ and J) under a fixed Sun and a slowly moving observer, rendered with the convex engine."""
from __future__ import annotations

import numpy as np

from lcsim_core.attitude import quat_rotate, torque_free
from lcsim_core.inversion.input import prepare

W0 = [0.04082483, 0.08164966, 0.04082483]     # thesis Table 2.6, rad/s
J = np.diag([1.0, 2.0, 3.0])


def tumble_geometry(n: int = 1080, step_s: float = 10.0, phase0: float = 0.4, dphase: float = 0.6):
    t = np.arange(n) * step_s
    q, _ = torque_free([0, 0, 0, 1], W0, J, t)
    sun = np.broadcast_to([1.0, 0.0, 0.0], (n, 3))
    ang = phase0 + dphase * t / max(t[-1], 1.0)
    obs = np.column_stack([np.cos(ang), np.sin(ang), 0.2 * np.ones(n)])
    obs /= np.linalg.norm(obs, axis=1)[:, None]
    return quat_rotate(q, sun), quat_rotate(q, obs)


def light_curve(shape, brdf, n: int = 1080, step_s: float = 10.0, engine: str = "convex", resolution=None):
    from lcsim_core.render import normalized_irradiance
    L, O = tumble_geometry(n, step_s)
    ihat = normalized_irradiance(shape, L, O, engine=engine, resolution=resolution).Ihat
    return prepare(L, O, ihat=ihat)
