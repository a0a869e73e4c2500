"""BRDF stress (issue 16): at extreme parameters (exponents n -> 0 and 1e4, roughness -> its minimum)
and extreme geometry (N.L -> 0, N.O -> 0, mirror, retro and opposite directions) every model is finite
and non-negative; the models declared energy conserving stay energy-bounded there, and the printed
models' violation near grazing is still reported by check_brdf (not hidden)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lcsim_core.brdf import GRAZING_COS, REGISTRY, check_brdf, get_brdf

# parameter sets at the edges of each model's range (C's at their largest sum the model allows)
EXTREMES = {
    "lambertian": [{"C_d": 1.0}, {"C_d": 0.0}],
    "phong": [{"C_d": 0.5, "C_s": 0.5, "n": n} for n in (0.0, 1e-6, 1e4)],
    "phong_modified": [{"C_d": 0.5, "C_s": 0.5, "n": n} for n in (0.0, 1e-6, 1e4)],
    "blinn_phong": [{"C_d": 0.5, "C_s": 0.5, "n": n} for n in (0.0, 1e-6, 1e4)],
    "glossy": [{"C_d": 0.5, "C_s": 0.5, "sigma": s} for s in (1e-6, 1e-3, np.pi)],
    "cook_torrance": [{"C_d": 0.3, "C_s": 0.5, "roughness": r} for r in (1e-4, 1e-2, 1.0)]
    + [{"C_d": 0.3, "C_s": 0.5, "roughness": 1e-4, "refractive_index": 1.5}],
    "oren_nayar": [{"C_d": 1.0, "roughness": r} for r in (0.0, 1e-6, np.pi / 2)],
    "ashikhmin_shirley": [{"C_d": 0.5, "C_s": 0.5, "n_u": n} for n in (0.0, 1e-6, 1e4)]
    + [{"C_d": 0.5, "C_s": 0.5, "n_u": 1e4, "n_v": 0.0}],
    "lambert_mirror": [{"C_d": 0.5, "C_s": 0.5, "width_rad": w} for w in (1e-5, 1e-2, 1.0)],
    "gaussian_panel": [{"C_d": 0.0, "C_s": 1.0, "sigma": s} for s in (1e-3, 0.1, 1.5)]
    + [{"C_d": 0.5, "C_s": 0.5, "sigma": 1e-3}],
}


def _build(name, params):
    if name == "cook_torrance" and "refractive_index" in params:
        return get_brdf(name, fresnel="full", **params)
    return get_brdf(name, **params)


CASES = [(name, p) for name, ps in EXTREMES.items() for p in ps]


def test_every_registered_model_is_covered():
    assert set(EXTREMES) == set(REGISTRY)


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _edge_geometry():
    """Sun/observer pairs at the edges: grazing (N.L, N.O -> 0 and = 0), mirror, retro, normal, opposite."""
    g = []
    for eps in (0.0, 1e-12, 1e-8, 1e-4):
        graze = [np.sqrt(1 - eps ** 2), 0.0, eps]
        g += [(graze, [0, 0, 1]), ([0, 0, 1], graze), (graze, graze),                     # retro at grazing
              (graze, [-graze[0], 0, graze[2]]), (graze, [0, graze[0], graze[2]])]         # mirror, sideways
    g += [([0, 0, 1], [0, 0, 1]), ([0.6, 0, 0.8], [-0.6, 0, 0.8]), ([0.6, 0, 0.8], [0.6, 0, 0.8])]
    g += [([1, 0, 0], [-1, 0, 0]), ([0, 0, 1], [0, 0, -1])]                               # L = -O
    L = _unit([a for a, _ in g])
    O = _unit([b for _, b in g])
    return L, O


@pytest.mark.parametrize("name, params", CASES, ids=[f"{n}-{i}" for i, (n, _) in enumerate(CASES)])
def test_finite_and_non_negative_at_the_edges(name, params):
    brdf = _build(name, params)
    N = np.array([[0.0, 0.0, 1.0]])
    L, O = _edge_geometry()
    fr = brdf.fr(N, L, O)
    g = brdf.g(N, L, O)
    assert np.all(np.isfinite(fr)) and np.all(fr >= 0.0), (fr.ravel())
    assert np.all(np.isfinite(g)) and np.all(g >= 0.0)
    nl, no = L[:, 2], O[:, 2]
    assert np.all(g[(nl <= 0) | (no <= 0), 0] == 0.0)           # G vanishes when either side is dark
    # cosines below GRAZING_COS count as 0 (documented: no flicker from rounding signs)
    cl, co = np.where(nl >= GRAZING_COS, nl, 0.0), np.where(no >= GRAZING_COS, no, 0.0)
    np.testing.assert_allclose(g[:, 0], fr[:, 0] * cl * co, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("name, params", [c for c in CASES if REGISTRY[c[0]].energy_conserving],
                         ids=lambda x: str(x))
def test_declared_conserving_models_stay_energy_bounded_at_the_edges(name, params):
    rep = check_brdf(_build(name, params), n_dirs=200, n_theta=7, theta_i=np.radians([0, 45, 80, 89, 89.9]))
    assert rep.positive and rep.energy_conserving, rep


@pytest.mark.parametrize("name, params", [("phong", {"C_d": 0.0, "C_s": 1.0, "n": 0.26}),
                                          ("blinn_phong", {"C_d": 0.0, "C_s": 1.0, "n": 1.0}),
                                          ("glossy", {"C_d": 0.0, "C_s": 1.0, "sigma": 0.3})])
def test_printed_models_violation_near_grazing_is_reported(name, params):
    rep = check_brdf(_build(name, params), n_dirs=200, theta_i=np.radians([0.0, 89.0]))
    assert rep.positive and not rep.energy_conserving
    assert rep.albedo[0] <= 1.0 + 1e-3 < rep.albedo[-1]         # fine head-on, > 1 at grazing


@settings(max_examples=200, derandomize=True, deadline=None, database=None)
@given(st.sampled_from(sorted(REGISTRY)), st.floats(0.0, 1.0), st.floats(-1.0, 1.0), st.floats(0, 2 * np.pi),
       st.floats(0, 2 * np.pi), st.sampled_from([0.0, 1e-9, 1e-3, 1.0, 30.0, 1e4]))
def test_random_directions_finite_non_negative(name, zl, zo_signed, pl, po, expo):
    spec = REGISTRY[name]._param_spec
    params = {}
    for key, (default, lo, hi, _) in spec.items():
        if key in ("C_d", "C_s"):
            params[key] = min(0.5, hi)
        elif key in ("n", "n_u"):
            params[key] = expo
        elif key == "roughness" or key == "sigma" or key == "width_rad":
            params[key] = float(np.clip(expo / 1e4, lo, hi))
        elif default is None:
            params[key] = lo
    brdf = get_brdf(name, **params)
    sl = np.sqrt(max(0.0, 1 - zl * zl))
    L = np.array([[sl * np.cos(pl), sl * np.sin(pl), zl]])
    zo = zo_signed
    so = np.sqrt(max(0.0, 1 - zo * zo))
    O = np.array([[so * np.cos(po), so * np.sin(po), zo]])
    N = np.array([[0.0, 0.0, 1.0]])
    fr, g = brdf.fr(N, L, O), brdf.g(N, L, O)
    assert np.all(np.isfinite(fr)) and np.all(fr >= 0) and np.all(np.isfinite(g)) and np.all(g >= 0)
    if zo <= 0 or zl <= 0:
        assert g[0, 0] == 0.0
