"""Never silently the wrong source: the failures measured on blind frames (issue 12, items 1-4), reproduced.

Each test builds the situation that went wrong and checks the answer against the frame's known truth:
either the right source is measured, or the row says it may not be (a flag and a lower confidence).
"""
import numpy as np
import pytest

import photometry_truth as pt
from lcsim_core.photometry import (Flags, aperture_photometry, detect_sources, estimate_background,
                                   identify_object)
from lcsim_core.photometry.detect import Sources
from lcsim_core.photometry.identify import streak_filter_peak

SIGMA = 1.0
NOISE = pt.Noise(sky_e=100.0, read_e=3.0, gain=1.0)


def _sources(xy, length, theta, is_streak):
    n = len(xy)
    z = np.zeros(n)
    xy = np.asarray(xy, float)
    return Sources(x=xy[:, 0], y=xy[:, 1], flux_iso=z + 1e4, area=z + 20, peak=z + 500, a=z + 1, b=z + 1,
                   theta=np.asarray(theta, float), ellipticity=z, length=np.asarray(length, float),
                   is_streak=np.asarray(is_streak, bool), n_saturated=z.astype(int), label=np.arange(1, n + 1),
                   labels=np.zeros((4, 4), np.int32), sigma_psf=1.0)


def test_trail_filter_centroid_stays_inside_its_search_circle(rng):
    """Item 1: a 55k e- star just beyond a streak's end pulled the filter's centroid 18.9 px out of its circle."""
    shape = (120, 160)
    model = np.zeros(shape)
    x1, y1, x2, y2 = 60.0, 60.0, 80.0, 60.0                  # 20 px streak, centre (70, 60)
    pt.add_streak(model, x1, y1, x2, y2, 1.2e4, SIGMA)
    pt.add_points(model, np.array([86.0]), np.array([60.0]), np.array([5.5e4]), SIGMA)
    data = pt.expose(model, NOISE, rng)
    level = np.full(shape, NOISE.sky_e, np.float32)
    rms = np.full(shape, np.sqrt(NOISE.sky_e + NOISE.read_e ** 2), np.float32)
    radius = 10.5
    gy, gx = np.mgrid[0:shape[0], 0:shape[1]]
    star = np.hypot(gx - 86.0, gy - 60.0) <= 3.0          # the star's detected pixels
    xs, ys, snr = streak_filter_peak(data, level, rms, 70.1, 60.0, (20.0, 0.0), SIGMA, radius, other=star)
    assert np.hypot(xs - 70.1, ys - 60.0) <= radius
    assert abs(xs - 70.0) < 2.0 and abs(ys - 60.0) < 0.3 and snr > 20     # was 18.9 px off, onto the star


def test_a_far_candidate_past_a_near_shape_misfit_is_flagged():
    """Item 2: the merged blob near the prediction was rejected on shape and a star 14.6 px away was taken
    with confidence 0.91 and no flag. Now the near misfit may hide the object: low confidence, ambiguous."""
    src = _sources([(101.0, 100.0), (114.6, 100.0)], length=[9.0, 0.0], theta=[0.0, 0.0], is_streak=[True, False])
    m = identify_object(src, 100.0, 100.0, (0.0, 0.0), sigma_pos_px=6.7, search_radius_px=40.0)
    assert m.index == 1
    assert m.confidence < 0.6 and m.ambiguous
    # alone, the same far point keeps a high confidence: the drop comes from the near misfit
    alone = identify_object(_sources([(114.6, 100.0)], [0.0], [0.0], [False]), 100.0, 100.0, (0.0, 0.0), 6.7, 40.0)
    assert alone.confidence > 0.85 and not alone.ambiguous


def test_two_comparable_candidates_are_ambiguous_and_one_clear_is_not():
    src = _sources([(103.0, 100.0), (97.0, 100.0)], [0.0, 0.0], [0.0, 0.0], [False, False])
    m = identify_object(src, 100.0, 100.0, (0.0, 0.0), 6.7, 40.0)
    assert m.ambiguous and 0.4 < m.confidence < 0.6
    src = _sources([(101.0, 100.0), (130.0, 100.0)], [0.0, 0.0], [0.0, 0.0], [False, False])
    m = identify_object(src, 100.0, 100.0, (0.0, 0.0), 6.7, 40.0)
    assert not m.ambiguous and m.confidence > 0.9 and m.index == 0


def _pair_frame(rng, sep, ratio, shape=(96, 96), flux=2e4):
    model = np.zeros(shape)
    cx, cy = 44.0, 48.0
    pt.add_points(model, np.array([cx, cx + sep]), np.array([cy, cy]), np.array([flux, flux / ratio]), SIGMA)
    return pt.expose(model, NOISE, rng), (cx, cy), (cx + sep, cy)


@pytest.mark.parametrize("sep,ratio", [(5.0, 1.0), (6.0, 3.0), (9.1, 4.5)])
def test_merged_pairs_are_deblended_and_flagged_as_blends(sep, ratio, rng):
    """Item 4: merged pairs came out as one source with flags 0 and pulls of 7-102."""
    data, a, b = _pair_frame(rng, sep, ratio)
    bkg = estimate_background(data, box=32)
    whole = detect_sources(data, bkg, SIGMA, deblend_mincont=None, gain=1.0)
    src = detect_sources(data, bkg, SIGMA, gain=1.0)
    assert len(whole) == 1 or sep > 8          # the failure: one isophote (well separated pairs were always two)
    assert len(src) == 2
    for truth in (a, b):
        d = np.hypot(src.x - truth[0], src.y - truth[1])
        assert d.min() < 0.35
    assert np.all(src.n_deblended == (2 if len(whole) == 1 else 1))
    ph = aperture_photometry(data, src.x, src.y, 2.5, 6.0, 10.0, 1.0, labels=src.labels, own_label=src.label)
    if sep <= 5.0:                             # the neighbour's pixels reach into the aperture: flagged
        assert np.all(ph.flags & Flags.BLEND)


def test_unsplittable_faint_companion_is_flagged(rng):
    """A real peak too faint for DEBLEND_MINCONT stays inside its neighbour: the source says it is blended."""
    data, a, b = _pair_frame(rng, 8.0, 400.0, flux=4e5)   # companion 0.25 % of the flux, 1000 e-, 8 px away
    bkg = estimate_background(data, box=32)
    src = detect_sources(data, bkg, SIGMA, gain=1.0)
    assert len(src) == 1 and src.blended[0]
    clean, _, _ = _pair_frame(np.random.default_rng(5), 8.0, 1e9, flux=4e5)
    src = detect_sources(clean, estimate_background(clean, box=32), SIGMA, gain=1.0)
    assert len(src) == 1 and not src.blended[0]


def test_deblending_restores_completeness_on_a_crowded_frame():
    """Completeness (true stars with a detection within 1 px) on a crowded frame, with and without deblending."""
    rng = np.random.default_rng(42)
    shape = (256, 256)
    n = 200                                         # ~1 star per 330 px^2: many pairs within 4-8 px
    x = rng.uniform(6, shape[1] - 6, n)
    y = rng.uniform(6, shape[0] - 6, n)
    f = 10 ** rng.uniform(3.5, 5.0, n)
    model = np.zeros(shape)
    pt.add_points(model, x, y, f, SIGMA)
    data = pt.expose(model, NOISE, rng)
    bkg = estimate_background(data, box=32)
    from scipy.spatial import cKDTree

    def completeness(src):
        d, _ = cKDTree(np.column_stack([src.x, src.y])).query(np.column_stack([x, y]))
        return float(np.mean(d < 1.0))

    c0 = completeness(detect_sources(data, bkg, SIGMA, deblend_mincont=None, gain=1.0))
    c1 = completeness(detect_sources(data, bkg, SIGMA, gain=1.0))
    assert c1 > c0 + 0.3 and c1 > 0.85             # measured 0.43 -> 0.86


def test_faint_streak_fragments_keep_a_high_confidence():
    """Item 3: faint streaks (SNR 10-20) detected only as fragments shorter than predicted kept confidence ~0
    and LOW_CONFIDENCE although prediction and measurement were exact; the trail filter's find now sets it."""
    import test_photometry_frames as tf
    from lcsim_core import orbit
    from lcsim_core.paths import TLE_DIR
    from lcsim_core.photometry import frame_from_array, process_frame
    from station_config import load_station
    station = load_station("POGS")
    cat = orbit.Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle").select(["GOES 18"])
    snrs = []
    for seed in range(3):
        data, h, p = tf._frame(cat, station, np.random.default_rng(100 + seed), flux_e=4500.0)
        row = process_frame(frame_from_array(data, h), tf._predictor(cat), tf.CFG, station)
        snrs.append(row["snr"])
        assert row["confidence"] > 0.6 and not row["flags"] & Flags.LOW_CONFIDENCE, (row["confidence"],
                                                                                     row["flag_names"])
        ux, uy = np.array(p.trail_px) / np.hypot(*p.trail_px)
        dx, dy = row["x"] - p.x_mid - 0.8, row["y"] - p.y_mid + 0.5
        assert abs(dx * ux + dy * uy) < 6.0 and abs(-dx * uy + dy * ux) < 1.0      # a 50 px trail at SNR ~12
    assert 8 < np.median(snrs) < 25


def test_point_target_merged_with_a_star_trail_is_never_silently_wrong():
    """Item 2 on a frame: rate tracking, a star trail 4.5x brighter passes 9.1 px from the point target (one
    isophote), another point-like source sits 14.6 px away. The row either measures the target (deblended,
    flagged as a blend) or says it may be the wrong source."""
    import test_photometry_frames as tf
    from lcsim_core import orbit
    from lcsim_core.paths import TLE_DIR
    from lcsim_core.photometry import frame_from_array, process_frame
    from station_config import load_station
    station = load_station("POGS")
    cat = orbit.Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle").select(["GOES 18"])
    rng = np.random.default_rng(21)
    data, h, p = tf._frame(cat, station, rng, tracking="RATE")
    ox, oy = p.x_mid + 0.8, p.y_mid - 0.5                        # where the target really is
    dx, dy = p.trail_px
    ux, uy = np.array([dx, dy]) / np.hypot(dx, dy)
    model = np.zeros(tf.SHAPE)
    sx, sy = ox - 9.1 * uy, oy + 9.1 * ux                         # the star trail's centre, 9.1 px across
    pt.add_streak(model, sx + dx / 2, sy + dy / 2, sx - dx / 2, sy - dy / 2, 4.5 * 6e4, tf.SIGMA)
    pt.add_points(model, np.array([ox + 14.6 * ux]), np.array([oy + 14.6 * uy]), np.array([4e4]), tf.SIGMA)
    data = data + pt.expose(model, pt.Noise(sky_e=0.0, read_e=0.0, gain=tf.GAIN), rng)
    row = process_frame(frame_from_array(data, h), tf._predictor(cat), tf.CFG, station)
    right = np.hypot(row["x"] - ox, row["y"] - oy) < 1.0
    doubt = row["flags"] & (Flags.AMBIGUOUS | Flags.LOW_CONFIDENCE | Flags.NO_MATCH)
    assert right or doubt, (row["x"] - ox, row["y"] - oy, row["flag_names"], row["confidence"])
    if right:
        assert row["flags"] & (Flags.BLEND | Flags.DEBLENDED)      # the trail's light is in its aperture
