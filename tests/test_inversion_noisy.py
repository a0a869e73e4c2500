"""Noisy multi-night inversion (thesis 2.7.3): uncertainty, spherical weights, SDF merge."""
from __future__ import annotations

import numpy as np
import trimesh

from lcsim_core.brdf import reflectance_matrix
from lcsim_core.inversion import metrics
from lcsim_core.inversion.input import prepare
from lcsim_core.inversion.noisy import face_uncertainty, invert_nights, sdf_merge, sphere_weights
from lcsim_core.inversion.pipeline import THESIS_BRDF, invert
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


def test_weighted_trimmed_mean_against_numpy_and_scipy(rng):
    from scipy.stats import trim_mean

    from lcsim_core.inversion.noisy import weighted_trimmed_mean
    v = rng.normal(size=(50, 8))
    ones = np.ones_like(v)
    w = rng.uniform(0.1, 2.0, v.shape)
    assert np.allclose(weighted_trimmed_mean(v, w, 0.0), np.average(v, axis=1, weights=w))
    # equal weights, 8 values: trimming 1/4 of the weight drops 2 values at each end
    assert np.allclose(weighted_trimmed_mean(v, ones, 0.25), trim_mean(v, 0.25, axis=1))
    v7 = v[:, :7]
    assert np.allclose(weighted_trimmed_mean(v7, np.ones_like(v7), 0.5), np.median(v7, axis=1))
    # a value carrying more than half the weight is the weighted median
    w2 = ones.copy()
    w2[:, 3] = 10.0
    assert np.allclose(weighted_trimmed_mean(v, w2, 0.5), v[:, 3])
    # scaling all weights changes nothing
    assert np.allclose(weighted_trimmed_mean(v, w, 0.25), weighted_trimmed_mean(v, 7.0 * w, 0.25))


def test_midmean_merge_rejects_an_outlier_shape_that_the_mean_keeps():
    cube = trimesh.creation.box(extents=(2, 2, 2))
    tall = trimesh.creation.box(extents=(2, 2, 3.2))          # one wrong candidate of five
    shapes = [cube, cube, cube, cube, tall]
    mid = sdf_merge(shapes, resolution=40)
    mean = sdf_merge(shapes, resolution=40, statistic="mean")
    # the SDF mean moves the +-z faces by 1/5 of 0.6 m; the midmean keeps the cube's
    assert abs(mean.bounds[1, 2] - (1.0 + 0.6 / 5)) < 0.03
    assert abs(mid.bounds[1, 2] - 1.0) < 0.03
    assert metrics.iou(mid, cube) > 0.97 > metrics.iou(mean, cube) + 0.03
    # two shapes: the midmean is the mean (each holds half the weight)
    two_mid = sdf_merge([cube, tall], resolution=40)
    two_mean = sdf_merge([cube, tall], resolution=40, statistic="mean")
    assert abs(two_mid.volume - two_mean.volume) < 1e-9 * two_mean.volume


def test_multi_night_degenerate_nights_are_skipped_or_errors(rng):
    import pytest

    from lcsim_core.errors import InputError
    from lcsim_core.inversion.pipeline import LowObservabilityError
    truth = load_model("cube").mesh
    brdf = THESIS_BRDF()
    L, O = tumble_geometry(200, 36.0)
    good = prepare(L, O, ihat=reflectance_matrix(truth.face_normals, L, O, brdf) @ truth.area_faces)
    zeros = prepare(L, O, ihat=np.zeros(200))
    kw = dict(resolution=32, n_candidates=300, resample_budget=300, observability_rank=False)
    res = invert_nights([zeros, good, good], brdf, truth=truth, **kw)
    assert list(res.skipped) == [0] and "no signal" in res.skipped[0]
    assert res.night_index == [1, 2] and "nights_without_shape:1" in res.flags
    assert res.merged_iou > 0.95
    # one geometry repeated all night: a rank-1 night gives a shape flagged low-observability;
    # the merge keeps it flagged and the midmean keeps the other nights' shape
    Lr, Or = L.copy(), O.copy()
    Lr[:], Or[:] = L[0], O[0]
    same = prepare(Lr, Or, ihat=np.full(200, 1.0))
    res = invert_nights([good, same, good], brdf, truth=truth, **kw)
    assert res.nights[1].low_observability and "low_observability:some_nights" in res.flags
    assert res.report()["merged_nights"] == [0, 2] and res.merged_iou > 0.95
    # merged all the same when asked: the flagged night's per-night-scaled weights let it spoil the shape
    res_all = invert_nights([good, same, good], brdf, truth=truth, exclude_low_observability=False, **kw)
    assert res_all.report()["merged_nights"] == [0, 1, 2] and res_all.merged_iou < res.merged_iou
    only = invert_nights([same], brdf, **kw)
    assert "low_observability:all_nights" in only.flags
    with pytest.raises(LowObservabilityError, match="no night gave a shape"):
        invert_nights([zeros, zeros], brdf, **kw)
    with pytest.raises(InputError):
        invert_nights([], brdf, **kw)
    with pytest.raises(InputError, match="merge statistic"):
        invert_nights([good], brdf, statistic="mode", **kw)
    with pytest.raises(ValueError, match="> 0"):
        sdf_merge([truth, truth], [lambda X: np.full(len(X), np.nan), None], resolution=24)


def test_nan_geometry_rows_are_dropped_and_counted():
    import pytest

    from lcsim_core.errors import InputError
    L, O = tumble_geometry(60, 36.0)
    L[5] = np.nan
    O[7, 1] = np.inf
    d = prepare(L, O, ihat=np.ones(60))
    assert d.dropped == {"nan_geometry": 2} and len(d) == 58
    with pytest.raises(InputError, match="no usable points"):
        prepare(np.full((4, 3), np.nan), O[:4], ihat=np.ones(4))


def test_reduced_noise_boundary_with_the_ccd_model():
    """Reduced Fig 2.48 (the full one: tests/bench section F): cubes at GEO range through the project's
    CCD model; the big cube inverts well, the small one (mean SNR near the limit) loses most of its
    points to the SNR cut and comes out far worse."""
    from lcsim_core import units
    from lcsim_core.ccd import Telescope
    from lcsim_core.observe import simulate_light_curve
    from station_config import load_station

    st = load_station("POGS")
    tel = Telescope.from_station(st)
    L, O = tumble_geometry(400, 27.0)
    brdf = THESIS_BRDF()
    cube = load_model("cube").mesh                     # 2 m
    base = reflectance_matrix(cube.face_normals, L, O, brdf) @ cube.area_faces
    rng_m = np.full(400, 3.6e7)
    out = {}
    for width in (0.03, 0.2):
        ihat = base * (width / 2.0) ** 2
        irr = units.irradiance_from_normalized(ihat, rng_m)
        ious, snrs = [], []
        for seed in range(2):
            meas = simulate_light_curve(irr, tel, np.random.default_rng(seed), background_e_per_pix_s=50.0,
                                        airmass=1.2, snr_limit=st.constraints.snr_limit)
            d = prepare(L, O, irradiance=meas.irradiance_W_m2, range_m=rng_m, snr=meas.snr,
                        snr_limit=st.constraints.snr_limit)
            snrs.append(np.mean(meas.snr))
            r = invert(d, brdf, truth=cube, n_candidates=400, resample_budget=400, merge_angle_rad=np.pi / 8,
                       observability_rank=False)
            ious.append(r.iou)
        out[width] = (np.mean(snrs), np.median(ious), d.dropped.get("below_snr_limit", 0))
    (snr_s, iou_s, low_s), (snr_b, iou_b, low_b) = out[0.03], out[0.2]
    assert snr_b > 10 * snr_s                         # SNR grows about as width^2 here
    assert low_s > 100 and low_b == 0                 # the small cube's faint points are cut
    assert iou_b > 0.9 and iou_b > iou_s + 0.15, out
