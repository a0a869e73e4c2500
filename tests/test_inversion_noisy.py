"""Noisy multi-night inversion (thesis 2.7.3): uncertainty, spherical weights, SDF merge."""
from __future__ import annotations

import numpy as np
import trimesh

from lcsim_core.brdf import reflectance_matrix
from lcsim_core.inversion import metrics
from lcsim_core.inversion.input import prepare
from lcsim_core.inversion.noisy import face_uncertainty, invert_nights, sdf_merge, sphere_weights
from lcsim_core.inversion.pipeline import THESIS_BRDF
from lcsim_core.models import load_model

from tests.inversion_helpers import tumble_geometry


def test_uncertainty_quantity_and_quality_errata_2_137():
    # Sun and observer always above +z: the -z face is never lit -> quantity uncertainty 1
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    el = np.radians(40)
    L = np.column_stack([np.cos(el) * np.cos(t), np.cos(el) * np.sin(t), np.full_like(t, np.sin(el))])
    O = np.column_stack([np.cos(el) * np.cos(t + 0.3), np.cos(el) * np.sin(t + 0.3), np.full_like(t, np.sin(el))])
    cube = trimesh.creation.box(extents=(2, 2, 2))
    brdf = THESIS_BRDF()
    G = reflectance_matrix(cube.face_normals, L, O, brdf)
    ihat = G @ cube.area_faces
    u = face_uncertainty(cube, prepare(L, O, ihat=ihat), brdf)
    bottom = cube.face_normals[:, 2] < -0.5
    top = cube.face_normals[:, 2] > 0.5
    assert np.allclose(u["u_quant"][bottom], 1.0)
    assert np.all(u["u_quant"][top] < 0.2)
    # no noise: the whole-model residual is zero everywhere -> quality term flat (0)
    assert np.allclose(u["u_qual"], 0.0)
    # noise only while the +x face is bright: its quality uncertainty is the largest
    px = cube.face_normals[:, 0] > 0.5
    bright = G[:, px].sum(axis=1) > np.percentile(G[:, px].sum(axis=1), 80)
    noisy = ihat + np.where(bright, 0.3 * ihat.mean(), 0.0)
    u2 = face_uncertainty(cube, prepare(L, O, ihat=noisy), brdf)
    assert u2["u_qual"][px].min() > u2["u_qual"][~px & ~bottom].max() - 1e-12
    assert np.all((u2["u"] >= 0) & (u2["u"] <= 1))


def test_sphere_weights_take_the_nearest_reference_errata_2_140(rng):
    ref = rng.normal(size=(40, 3))
    w = rng.uniform(0, 1, 40)
    q = rng.normal(size=(500, 3)) * rng.uniform(0.1, 3, (500, 1))          # any radius
    got = sphere_weights(ref, w, q)
    refu = ref / np.linalg.norm(ref, axis=1)[:, None]
    qu = q / np.linalg.norm(q, axis=1)[:, None]
    assert np.array_equal(got, w[np.argmax(qu @ refu.T, axis=1)])


def test_sdf_merge_of_equal_shapes_and_weighted_halves():
    cube = trimesh.creation.box(extents=(2, 2, 2))
    same = sdf_merge([cube, cube], resolution=48)
    assert same.is_watertight and metrics.iou(same, cube, align=False) > 0.95
    ico = trimesh.creation.icosahedron().apply_scale(1.3)
    fa = lambda X: np.where(X[:, 0] > 0, 1.0, 1e-3)        # noqa: E731  cube on +x, icosahedron on -x
    fb = lambda X: np.where(X[:, 0] > 0, 1e-3, 1.0)        # noqa: E731
    m = sdf_merge([cube, ico], [fa, fb], resolution=48)
    assert abs(m.bounds[1, 0] - 1.0) < 0.06                # the cube's +x face
    assert abs(m.bounds[0, 0] + ico.vertices[:, 0].max()) < 0.08
    # 50/50: in between the two solids
    half = sdf_merge([cube, ico], resolution=48)
    assert cube.volume > half.volume > ico.volume * 0.98


def test_multi_night_merge_is_better_than_the_median_night(rng):
    truth = load_model("cylinder").mesh
    brdf = THESIS_BRDF()
    nights = []
    for k in range(4):
        L, O = tumble_geometry(300, 36.0, phase0=0.3 + 0.25 * k, dphase=0.4)
        ihat = reflectance_matrix(truth.face_normals, L, O, brdf) @ truth.area_faces
        sigma = 0.08 * np.sqrt(ihat * ihat.mean()) + 0.02 * ihat.mean()
        nights.append(prepare(L, O, ihat=np.maximum(ihat + sigma * rng.normal(size=300), 0.0)))
    res = invert_nights(nights, brdf, truth=truth, resolution=48, n_candidates=500, resample_budget=500,
                        observability_rank=False)
    assert res.merged.is_watertight
    assert res.merged_iou > np.median(res.night_iou), res.report()
    assert len(res.uncertainties) == len(res.nights) == 4
