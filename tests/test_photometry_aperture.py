"""Exact-overlap apertures and the mesh background, against independent references."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import photometry_truth as pt
from lcsim_core.errors import InputError
from lcsim_core.photometry import circular_weights, estimate_background, pill_weights
from lcsim_core.photometry.background import clipped_stats


@settings(max_examples=40, deadline=None)
@given(x=st.floats(12, 13), y=st.floats(12, 13), r=st.floats(0.3, 9.0))
def test_circle_weights_sum_to_the_disk_area(x, y, r):
    w = circular_weights(x, y, r, 0, 0, 26)[0]
    assert w.sum() == pytest.approx(np.pi * r * r, rel=1e-12, abs=1e-12)
    assert w.min() >= -1e-12 and w.max() <= 1 + 1e-12


def test_circle_weights_match_photutils_exact():
    pytest.importorskip("photutils")
    from photutils.aperture import CircularAperture
    rng = np.random.default_rng(1)
    for _ in range(10):
        x, y, r = rng.uniform(14, 16), rng.uniform(14, 16), rng.uniform(0.5, 8)
        ours = circular_weights(x, y, r, 0, 0, 31)[0]
        ref = CircularAperture((x, y), r).to_mask(method="exact").to_image((31, 31))
        assert np.max(np.abs(ours - ref)) < 1e-9


def _pill_reference(y, r, xa, xb, shape):
    """Horizontal stadium with its ends on pixel edges xa, xb (k + 0.5): disks beyond, strip between."""
    ny, nx = shape
    cols = np.arange(nx)
    rows = np.arange(ny)
    strip = np.clip(np.minimum(rows + 0.5, y + r) - np.maximum(rows - 0.5, y - r), 0, None)
    ref = np.where((cols > xa) & (cols < xb), strip[:, None], 0.0)
    left = circular_weights(xa, y, r, 0, 0, max(shape))[0][:ny, :nx]
    right = circular_weights(xb, y, r, 0, 0, max(shape))[0][:ny, :nx]
    return ref + np.where(cols < xa, left, 0.0) + np.where(cols > xb, right, 0.0)


@pytest.mark.parametrize("y,r", [(15.3, 3.7), (14.0, 2.2), (15.77, 5.0)])
def test_pill_weights_exact_against_disk_plus_strip(y, r):
    xa, xb = 10.5, 27.5
    ref = _pill_reference(y, r, xa, xb, (30, 40))
    w = pill_weights(xa, y, xb, y, r, 0, 0, (30, 40))[0]
    assert np.max(np.abs(w - ref)) < 1e-10
    # the same stadium, segment reversed
    assert np.max(np.abs(pill_weights(xb, y, xa, y, r, 0, 0, (30, 40))[0] - ref)) < 1e-10


@settings(max_examples=30, deadline=None)
@given(ang=st.floats(0, 2 * np.pi), length=st.floats(0, 40), r=st.floats(0.5, 6), cx=st.floats(30, 31),
       cy=st.floats(30, 31))
def test_pill_weights_area_and_range(ang, length, r, cx, cy):
    dx, dy = 0.5 * length * np.cos(ang), 0.5 * length * np.sin(ang)
    w = pill_weights(cx - dx, cy - dy, cx + dx, cy + dy, r, 0, 0, (62, 62))[0]
    assert w.sum() == pytest.approx(2 * r * length + np.pi * r * r, rel=1e-9)
    assert w.min() >= -1e-9 and w.max() <= 1 + 1e-9


def test_zero_length_pill_is_the_circle():
    w = pill_weights(20.3, 19.6, 20.3, 19.6, 4.1, 0, 0, (40, 40))[0]
    assert np.max(np.abs(w - circular_weights(20.3, 19.6, 4.1, 0, 0, 40)[0])) < 1e-10


def test_clipped_stats_match_astropy():
    from astropy.stats import sigma_clipped_stats
    rng = np.random.default_rng(2)
    rows = rng.normal(100, 10, (50, 800))
    rows[:, :20] += rng.uniform(100, 1000, (50, 20))          # sources in the tail
    rows[5, 100:300] = np.nan
    med, mean, std, n = clipped_stats(rows)
    for i in (0, 5, 17):
        m_ref, med_ref, s_ref = sigma_clipped_stats(rows[i][np.isfinite(rows[i])], sigma=3.0, maxiters=10)
        assert med[i] == pytest.approx(med_ref, abs=0.3)
        assert mean[i] == pytest.approx(m_ref, abs=0.3)
        assert std[i] == pytest.approx(s_ref / 0.9733, rel=0.05)   # ours undoes the truncation at 3 sigma
    assert np.all(np.abs(med - 100) < 1.5) and np.all(np.abs(std - 10) < 1.3)


def test_background_map_robust_to_stars_and_streaks(rng):
    shape = (512, 512)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    sky = 200 + 40 * np.sin(xx / 200.0) + 30 * yy / shape[0]
    noise = pt.Noise(sky_e=0.0, read_e=4.0, gain=1.0)
    tf = pt.star_field(shape, 300, (1e3, 1e6), 1.2, noise, rng, streaks=[(40, 60, 480, 420, 5e6)], sky_map_e=sky)
    bkg = estimate_background(tf.data, box=32)
    truth_rms = np.sqrt(sky + 16)
    inner = (slice(32, -32), slice(32, -32))
    err = (bkg.level - sky)[inner] / truth_rms[inner]
    assert np.median(np.abs(err)) < 0.07 and np.percentile(np.abs(err), 99) < 0.3
    assert np.median(bkg.rms[inner] / truth_rms[inner]) == pytest.approx(1.0, abs=0.04)


def test_background_with_nan_block_and_bad_input(rng):
    data = rng.normal(50, 5, (256, 256)).astype(np.float32)
    data[:100, :100] = np.nan
    bkg = estimate_background(data, box=32)
    assert np.all(np.isfinite(bkg.level)) and abs(np.median(bkg.level) - 50) < 0.5
    with pytest.raises(InputError):
        estimate_background(np.full((64, 64), np.nan, np.float32), box=16)
    with pytest.raises(InputError):
        estimate_background(np.zeros((4, 64, 64)))


def test_matched_filter_noise_norm():
    """The detection threshold's noise unit: pure noise through the PSF filter has RMS s * norm."""
    import cv2
    from lcsim_core.photometry.detect import _ksize, gaussian_kernel_norm
    rng = np.random.default_rng(4)
    for sigma in (0.9, 1.5, 3.0):
        noise = rng.normal(0, 1, (512, 512)).astype(np.float32)
        k = _ksize(sigma)
        filt = cv2.GaussianBlur(noise, (k, k), sigma, borderType=cv2.BORDER_REPLICATE)[20:-20, 20:-20]
        assert filt.std() == pytest.approx(gaussian_kernel_norm(sigma), rel=0.03)


def test_background_follows_a_gradient_to_the_frame_edges():
    """Item 5: cv2.resize held the outer half-mesh flat (+-0.28 sigma at the x edges, spurious detections on
    the last column). The natural bicubic spline through the mesh centres extrapolates the gradient."""
    rng = np.random.default_rng(8)
    ny, nx = 256, 320
    yy, xx = np.mgrid[0:ny, 0:nx]
    sky = 1000.0 + 0.08 * xx + 0.05 * yy
    sigma = 10.0
    data = (sky + rng.normal(0.0, sigma, (ny, nx))).astype(np.float32)
    bkg = estimate_background(data, box=64)
    err = bkg.level - sky
    for cols in (slice(0, 8), slice(nx - 8, nx)):
        assert abs(np.mean(err[:, cols])) < 0.05 * sigma
    for rows in (slice(0, 8), slice(ny - 8, ny)):
        assert abs(np.mean(err[rows, :])) < 0.05 * sigma
    assert np.median(bkg.rms) == pytest.approx(sigma, rel=0.03)
