"""Accuracy of the photometry against known truth (tests/photometry_truth.py frames and stamps)."""
import numpy as np
import pytest
from astropy.time import Time, TimeDelta

import photometry_truth as pt
from lcsim_core.photometry import (Flags, Prediction, aperture_photometry, circular_weights, detect_sources,
                                   enclosed_fraction_circle,
                                   enclosed_fraction_pill, estimate_background, frame_from_array, process_frame)

SIGMA = 0.88                  # POGS: 1.5" seeing at 0.725"/px
SIGMA_EFF = np.sqrt(SIGMA ** 2 + 1 / 12)
FWHM = 2.3548 * SIGMA_EFF
R_AP, R_IN, R_OUT = 1.75 * FWHM, 3 * FWHM, 7 * FWHM
NOISE = pt.Noise(sky_e=150.0, dark_e=30.0, read_e=3.0, gain=2.0)
SIZE = 2 * int(np.ceil(R_OUT)) + 5


def _flux_for_snr(snr: float, n_eff: float) -> float:
    """Aperture signal (e-) of the given SNR, thesis eq 2.71 with the background-estimate term."""
    b = n_eff * (NOISE.sky_e + NOISE.dark_e + NOISE.read_e ** 2 + NOISE.gain ** 2 / 12)
    return 0.5 * (snr ** 2 + np.sqrt(snr ** 4 + 4 * snr ** 2 * b))


def _measure_stamps(n: int, snr: float, rng):
    c = (SIZE - 1) / 2
    x = c + rng.uniform(-0.5, 0.5, n)
    y = c + rng.uniform(-0.5, 0.5, n)
    w = circular_weights(x, y, R_AP, np.zeros(n, int), np.zeros(n, int), SIZE)
    sw, sw2 = w.sum(axis=(1, 2)).mean(), (w * w).sum(axis=(1, 2)).mean()
    n_ann = np.pi * (R_OUT ** 2 - R_IN ** 2)
    n_eff = sw2 + sw * sw / n_ann
    frac = float(enclosed_fraction_circle(R_AP, SIGMA_EFF))
    f_ap = _flux_for_snr(snr, n_eff)                                  # e- in the aperture
    f_tot = f_ap / frac
    stamps = pt.point_stamps(x, y, f_tot, SIGMA, SIZE, NOISE, rng)
    mosaic = stamps.reshape(n * SIZE, SIZE)
    ph = aperture_photometry(mosaic, x, y + SIZE * np.arange(n), R_AP, R_IN, R_OUT, NOISE.gain)
    g = NOISE.gain
    sigma_theory = np.sqrt(f_ap + n_eff * (NOISE.sky_e + NOISE.dark_e + NOISE.read_e ** 2 + g * g / 12)) / g
    return ph, f_tot / g, frac, sigma_theory


@pytest.mark.parametrize("snr", [5.0, 20.0, 100.0, 500.0])
def test_point_flux_bias_scatter_and_pulls(snr, rng):
    n = 10000 if snr == 20.0 else 1000          # SNR 20: the mean must be known to 0.05 % to test 0.3 %
    ph, truth_adu, frac, sig_th = _measure_stamps(n, snr, rng)
    assert np.all(ph.flags == 0)
    total = ph.flux / frac
    bias = total.mean() / truth_adu - 1
    if snr >= 20:
        assert abs(bias) <= 0.003, bias
    scatter = ph.flux.std(ddof=1)
    assert abs(scatter / sig_th - 1) <= 0.10, scatter / sig_th
    pulls = (ph.flux - truth_adu * frac) / ph.flux_err
    assert abs(pulls.std(ddof=1) - 1) <= 0.10, pulls.std()


def test_theory_is_thesis_snr_formula_at_high_snr(rng):
    """At SNR 500 the error model reduces to the object's Poisson noise: sigma -> sqrt(F g)/g."""
    ph, truth_adu, frac, sig_th = _measure_stamps(300, 500.0, rng)
    assert np.median(ph.flux_err) == pytest.approx(sig_th, rel=0.03)


def test_centroids_within_005_px_at_snr_50(rng):
    shape = (256, 256)
    n_eff = np.pi * R_AP ** 2
    flux = _flux_for_snr(50.0, n_eff) / float(enclosed_fraction_circle(R_AP, SIGMA_EFF))
    tf = pt.star_field(shape, 60, (flux, 1.5 * flux), SIGMA, NOISE, rng)
    bkg = estimate_background(tf.data, box=32)
    src = detect_sources(tf.data, bkg, SIGMA_EFF)
    d = np.hypot(src.x[:, None] - tf.stars[:, 0], src.y[:, None] - tf.stars[:, 1])
    j = d.argmin(axis=1)
    ok = d[np.arange(len(src)), j] < 1.0
    assert ok.sum() == 60
    dx = src.x[ok] - tf.stars[j[ok], 0]
    dy = src.y[ok] - tf.stars[j[ok], 1]
    assert np.sqrt(np.mean(dx ** 2 + dy ** 2)) < 0.05
    assert abs(dx.mean()) < 0.015 and abs(dy.mean()) < 0.015
    assert src.sigma_psf == pytest.approx(SIGMA, rel=0.05)
    assert not src.is_streak.any()


@pytest.mark.parametrize("length", [5.0, 15.0, 30.0, 50.0])
def test_streak_flux_bias_below_1_percent(length, rng):
    shape = (200, 200)
    flux = 2.0e5
    fluxes, frac = [], None
    for k in range(12):
        ang = rng.uniform(0, np.pi)
        cx, cy = rng.uniform(80, 120, 2)
        dx, dy = 0.5 * length * np.cos(ang), 0.5 * length * np.sin(ang)
        model = np.zeros(shape)
        pt.add_streak(model, cx - dx, cy - dy, cx + dx, cy + dy, flux, SIGMA)
        data = pt.expose(model, NOISE, rng)
        bkg = estimate_background(data, box=32)
        src = detect_sources(data, bkg, SIGMA_EFF)
        i = int(np.argmax(src.flux_iso))
        assert src.is_streak[i] == (length >= 5.0)
        assert np.hypot(src.x[i] - cx, src.y[i] - cy) < 0.3
        # pill along the predicted trail (the pipeline uses the TLE's), centred on the detection
        ph = aperture_photometry(data, src.x[i], src.y[i], R_AP, R_IN, R_OUT, NOISE.gain,
                                 x1=src.x[i] - dx, y1=src.y[i] - dy, x2=src.x[i] + dx, y2=src.y[i] + dy)
        frac = enclosed_fraction_pill(R_AP, length, SIGMA_EFF)
        fluxes.append(ph.flux[0] / frac)
        assert ph.flags[0] == 0
    bias = np.mean(fluxes) / (flux / NOISE.gain) - 1
    assert abs(bias) <= 0.01, bias


def test_streak_length_and_angle_from_moments(rng):
    shape = (160, 160)
    model = np.zeros(shape)
    pt.add_streak(model, 50, 60, 50 + 30 * np.cos(0.4), 60 + 30 * np.sin(0.4), 3e5, SIGMA)
    data = pt.expose(model, NOISE, rng)
    src = detect_sources(data, estimate_background(data, box=32), SIGMA_EFF)
    i = int(np.argmax(src.flux_iso))
    assert src.is_streak[i]
    assert src.theta[i] == pytest.approx(0.4, abs=0.02)
    assert src.length[i] == pytest.approx(30, abs=3)


def test_zero_point_from_20_plus_gaia_stars_and_calibrated_object(rng):
    """Gaia stars through the WCS give the zero point; the object's magnitude and irradiance follow (2.31)."""
    from station_config import load_station
    from lcsim_core.photometry import I0_VEGA_W_M2
    shape = (1024, 1024)
    wcs = pt.make_wcs(shape, 290.0, 15.0, 6.0, rot_deg=35.0)       # Aquila, in the Milky Way
    t0 = Time("2026-07-01T06:00:00", scale="utc")
    zp_true, exptime, gain = 15.5, 5.0, 1.3
    noise = pt.Noise(sky_e=300, read_e=5, gain=gain, saturation_adu=65535)
    obj_xy, obj_mag = (500.3, 611.7), 8.3
    obj_e = gain * exptime * 10 ** (-0.4 * (obj_mag - zp_true))
    data, stars = pt.catalog_frame(wcs, shape, t0 + TimeDelta(2.5, format="sec"), zp_true, exptime, 1.3, noise,
                                   rng, points=[(*obj_xy, obj_e)])
    assert np.min(np.hypot(stars["x"] - obj_xy[0], stars["y"] - obj_xy[1])) > 30
    h = pt.frame_header(date_obs=t0.isot, exptime=exptime, gain=gain, wcs=wcs)
    fr = frame_from_array(data, h, source="aquila.fits")
    ra, dec = wcs.pixel_to_world_values(*obj_xy)
    pred = Prediction(*obj_xy, *obj_xy, *obj_xy, float(ra), float(dec), 3.6e7, 0.8, 0.1)   # a still point
    row = process_frame(fr, lambda f: pred, station=load_station("POGS"))
    assert row["n_zp_stars"] >= 20
    assert abs(row["zp"] - zp_true) <= 0.02
    assert row["zp_err"] < 0.02
    assert row["calibration"] == "gaia" and row["flags"] == 0, row["flag_names"]
    assert abs(row["magnitude"] - obj_mag) < 3 * row["magnitude_err"] + 0.02
    irr_true = I0_VEGA_W_M2 * 10 ** (-0.4 * obj_mag)
    assert row["irradiance"] == pytest.approx(irr_true, rel=3 * row["irradiance_err"] / irr_true + 0.02)
    assert row["irradiance"] == pytest.approx(I0_VEGA_W_M2 * 10 ** (-0.4 * row["magnitude"]), rel=1e-9)


def test_equal_or_better_than_photutils(rng):
    """Same frame, same apertures: lcsim (mesh background + local annulus) vs photutils Background2D + exact."""
    pytest.importorskip("photutils")
    from photutils.aperture import CircularAperture, aperture_photometry as pu_phot
    from photutils.background import Background2D, MedianBackground
    from astropy.stats import SigmaClip
    shape = (512, 512)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    sky = 150 + 60 * np.sin(xx / 140.0) + 40 * yy / shape[0]
    errs_ours, errs_pu = [], []
    for k in range(3):
        tf = pt.star_field(shape, 150, (3e3, 3e5), SIGMA, NOISE, rng, min_sep=25, sky_map_e=sky)
        x, y, f = tf.stars.T
        frac = float(enclosed_fraction_circle(R_AP, SIGMA_EFF))
        truth = f / NOISE.gain
        bkg = estimate_background(tf.data, box=32)
        src = detect_sources(tf.data, bkg, SIGMA_EFF)
        exclude = src.labels > 0
        ph = aperture_photometry(tf.data, x, y, R_AP, R_IN, R_OUT, NOISE.gain, exclude=exclude)
        errs_ours.append(ph.flux / frac / truth - 1)
        b2 = Background2D(tf.data, (32, 32), filter_size=(3, 3), sigma_clip=SigmaClip(sigma=3.0),
                          bkg_estimator=MedianBackground())
        t = pu_phot(tf.data - b2.background, CircularAperture(np.column_stack([x, y]), r=R_AP), method="exact")
        errs_pu.append(np.asarray(t["aperture_sum"]) / frac / truth - 1)
    eo, ep = np.concatenate(errs_ours), np.concatenate(errs_pu)
    rms_o, rms_p = np.sqrt(np.mean(eo ** 2)), np.sqrt(np.mean(ep ** 2))
    assert rms_o <= rms_p * 1.02, (rms_o, rms_p)
    assert abs(np.median(eo)) <= max(abs(np.median(ep)), 0.002)


def test_cosmic_test_spares_pixel_centred_stars_and_catches_hits(rng):
    """The sharpest real star (centred on a pixel) is never a hit; a one-pixel spike inside the aperture is."""
    shape = (300, 300)
    model = np.zeros(shape)
    gx, gy = np.meshgrid(np.arange(20, 281, 20), np.arange(20, 281, 20))
    pt.add_points(model, gx.ravel(), gy.ravel(), np.full(gx.size, 3e5), SIGMA)
    data = pt.expose(model, NOISE, rng)
    x, y = gx.ravel().astype(float), gy.ravel().astype(float)
    ph = aperture_photometry(data, x, y, R_AP, R_IN, R_OUT, NOISE.gain, sigma_psf=SIGMA_EFF)
    assert not np.any(ph.flags & Flags.COSMIC)
    blank = pt.expose(np.zeros(shape), NOISE, rng)
    blank[y.astype(int), x.astype(int) + 1] += 400.0
    ph = aperture_photometry(blank, x, y, R_AP, R_IN, R_OUT, NOISE.gain, sigma_psf=SIGMA_EFF)
    assert np.all(ph.flags & Flags.COSMIC)


def test_psf_centroid_has_no_pixel_phase_bias(rng):
    """At SNR ~2000 an undersampled star's fitted centre is right to < 0.002 px at every sub-pixel phase."""
    from lcsim_core.photometry.detect import psf_centroid, windowed_centroid
    n, size, c = 400, 21, 10
    x = c + np.linspace(-0.5, 0.5, n)
    y = c + rng.uniform(-0.5, 0.5, n)
    noise = pt.Noise(sky_e=150, dark_e=30, read_e=3, gain=1.0, saturation_adu=1e12)
    st = pt.point_stamps(x, y, 4e6, SIGMA, size, noise, rng).reshape(n * size, size) - 180.0
    off = size * np.arange(n)
    xw, yw, _ = windowed_centroid(st, np.full(n, float(c)), c + off + 0.0, SIGMA_EFF)
    xf, yf, _ = psf_centroid(st, xw, yw, SIGMA)
    assert np.sqrt(np.mean((xf - x) ** 2 + (yf - y - off) ** 2)) < 0.002


def test_zero_point_from_trailed_stars_under_rate_tracking(rng):
    """Rate tracking: the stars trail 25 px (stadia along minus the object's motion), the object is a point."""
    from station_config import load_station
    shape = (1024, 1024)
    wcs = pt.make_wcs(shape, 290.0, 15.0, 6.0, rot_deg=35.0)
    t0 = Time("2026-07-01T06:00:00", scale="utc")
    zp_true, exptime, gain = 17.0, 5.0, 1.3                    # a deeper camera: trails spread the light
    noise = pt.Noise(sky_e=300, read_e=5, gain=gain, saturation_adu=65535)
    obj_xy, obj_mag = (500.3, 611.7), 8.3
    obj_trail = (20.0, 15.0)                                   # object motion against the stars, px
    data, stars = pt.catalog_frame(wcs, shape, t0 + TimeDelta(2.5, format="sec"), zp_true, exptime, 1.3, noise,
                                   rng, star_trail=(-obj_trail[0], -obj_trail[1]),
                                   points=[(*obj_xy, gain * exptime * 10 ** (-0.4 * (obj_mag - zp_true)))])
    h = pt.frame_header(date_obs=t0.isot, exptime=exptime, gain=gain, wcs=wcs, tracking="RATE")
    ra, dec = wcs.pixel_to_world_values(*obj_xy)
    x, y = obj_xy
    pred = Prediction(x - 10.0, y - 7.5, x, y, x + 10.0, y + 7.5, float(ra), float(dec), 3.6e7, 0.8, 0.1)
    row = process_frame(frame_from_array(data, h), lambda f: pred, station=load_station("POGS"))
    assert row["n_zp_stars"] >= 20
    assert abs(row["zp"] - zp_true) <= 0.02
    assert row["calibration"] == "gaia" and row["flags"] == 0, row["flag_names"]
    assert abs(row["magnitude"] - obj_mag) < 3 * row["magnitude_err"] + 0.02
