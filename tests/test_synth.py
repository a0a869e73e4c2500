"""Synthetic frames: stars where the WCS puts the catalogue, counts equal to catalogue magnitudes within
noise, streak geometry, background noise statistics, FITS header round trip."""
import math

import numpy as np
import pytest
from astropy.coordinates import SkyCoord
import astropy.units as u
from astropy.time import Time

from lcsim_core import starmap, synth
from tests.test_ccd import pogs_like

FIELD = SkyCoord(l=30 * u.deg, b=4 * u.deg, frame="galactic").icrs      # star-rich field
T0 = "2024-03-01T05:00:00"


def small_telescope(**kw):
    """1024 x 1024 pixels of 4 arcsec (1.14 deg field), 8 arcsec seeing: sigma = 0.85 pix; no saturation."""
    base = dict(pixels=(1024, 1024), pixel_scale_arcsec=4.0, seeing_fwhm_arcsec=8.0, full_well_e=1e12, adc_bits=32,
                integration_time_s=1.0)
    base.update(kw)
    return pogs_like(**base)


def catalogue_pixels(w, t_mid, stars):
    """Catalogue positions at the epoch (linear proper motion, computed here independently) -> pixels."""
    dt = t_mid.jyear - 2016.0
    dec = stars["dec"] + stars["pmdec"] * dt / 3.6e6
    ra = stars["ra"] + stars["pmra"] * dt / 3.6e6 / np.cos(np.radians(stars["dec"]))
    return w.world_to_pixel(SkyCoord(ra=ra * u.deg, dec=dec * u.deg, frame="icrs"))


def _frame(tmp_path, rng, **kw):
    tel = kw.pop("telescope", small_telescope())
    fr = synth.synthesize_frame(tel, rng, ra_rad=FIELD.ra.rad, dec_rad=FIELD.dec.rad, t_start=T0, **kw)
    path = tmp_path / "frame.fits"
    synth.write_fits(fr, path)
    data, hdr, w = synth.read_frame(path)
    return tel, fr, data, hdr, w


def _isolated(x, y, nx, ny, sep=14.0, edge=12.0):
    d = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    np.fill_diagonal(d, np.inf)
    return (d.min(axis=1) > sep) & (x > edge) & (x < nx - 1 - edge) & (y > edge) & (y < ny - 1 - edge)


def _moments(img, x0, y0, half):
    yy, xx = np.mgrid[-half:half + 1, -half:half + 1]
    cx, cy = int(round(x0)), int(round(y0))
    cut = img[cy - half:cy + half + 1, cx - half:cx + half + 1]
    s = cut.sum()
    mx, my = (cut * (xx + cx)).sum() / s, (cut * (yy + cy)).sum() / s
    return s, mx, my, cut, xx + cx - mx, yy + cy - my


def test_star_positions_and_counts_match_the_catalogue(tmp_path, rng):
    bg = 40.0
    tel, fr, data, hdr, w = _frame(tmp_path, rng, background_e_per_pix=bg, airmass=1.3)
    assert hdr["NSTARS"] >= 15
    t_mid = Time(hdr["DATE-MID"], scale="utc")
    cat = starmap.load_catalog()
    # catalogue stars that should be in the frame, found from the header's WCS alone
    near = cat[np.abs(cat["dec"] - math.degrees(FIELD.dec.rad)) < 1.0]
    px, py = catalogue_pixels(w, t_mid, near)
    mg = 5 * tel.sigma_pix()                                      # stars just outside still spill light in
    inside = (px > -mg) & (px < 1023 + mg) & (py > -mg) & (py < 1023 + mg)
    assert inside.sum() == hdr["NSTARS"]
    np.testing.assert_allclose(np.sort(px[inside]), np.sort(fr.stars["x"]), atol=1e-6)
    px, py, g = px[inside], py[inside], near["mag"][inside].astype(float)
    iso = _isolated(px, py, 1024, 1024)
    assert iso.sum() >= 10
    level = tel.bias_adu + (bg + tel.dark_current_e_per_s * tel.integration_time_s) / tel.gain_e_per_adu
    img = (data - level) * tel.gain_e_per_adu                     # electrons above the expected background
    noise_pix = bg + tel.dark_current_e_per_s + tel.read_noise_e ** 2 + tel.gain_e_per_adu ** 2 / 12
    checked = 0
    for x0, y0, m in zip(px[iso], py[iso], g[iso]):
        s, mx, my, cut, dx, dy = _moments(img, x0, y0, 6)
        expected = float(tel.bint(1.3)) * 10 ** (-0.4 * m) * tel.integration_time_s
        sigma = math.sqrt(expected + cut.size * noise_pix)
        assert abs(s - expected) < 4 * sigma                      # counts = catalogue magnitude within noise
        # centroid error of a Gaussian with N electrons: sigma_psf / sqrt(N) (+ background)
        assert math.hypot(mx - x0, my - y0) < 0.05
        checked += 1
    assert checked >= 10


def test_rate_tracking_streaks_stars_about_their_wcs_position(tmp_path, rng):
    rate = (6.0, 2.5)                                             # object rate relative to the stars, pix/s
    tel, fr, data, hdr, w = _frame(tmp_path, rng, tracking="rate", object_rate_pix_s=rate, object_e=2e6,
                                   telescope=small_telescope(integration_time_s=4.0, read_noise_e=0.0,
                                                             dark_current_e_per_s=0.0), background_e_per_pix=0.0)
    assert hdr["TRACKMOD"] == "RATE"
    L = math.hypot(*rate) * 4.0
    assert hdr["STRKLEN"] == pytest.approx(L)
    img = (data - tel.bias_adu) * tel.gain_e_per_adu
    x, y = np.asarray(fr.stars["x"]), np.asarray(fr.stars["y"])
    bright = _isolated(x, y, 1024, 1024, sep=40.0, edge=30.0) & (np.asarray(fr.stars["counts_e"]) > 2e5)
    assert bright.sum() >= 3
    u_ = np.array(rate) / math.hypot(*rate)
    s2 = tel.sigma_pix() ** 2 + 1 / 12                              # PSF + pixel-box variance
    for x0, y0 in zip(x[bright], y[bright]):
        s, mx, my, cut, dx, dy = _moments(img, x0, y0, 22)
        assert math.hypot(mx - x0, my - y0) < 0.05                  # streak midpoint = WCS position
        var_along = (cut * (dx * u_[0] + dy * u_[1]) ** 2).sum() / s
        assert math.sqrt(12 * (var_along - s2)) == pytest.approx(L, rel=0.01)   # uniform segment: L^2/12
    # the tracked object is a point at (OBJX, OBJY)
    s, mx, my, *_ = _moments(img, hdr["OBJX"], hdr["OBJY"], 6)
    assert math.hypot(mx - hdr["OBJX"], my - hdr["OBJY"]) < 0.01
    assert s == pytest.approx(2e6, rel=0.01)


def test_sidereal_object_streak_length(tmp_path, rng):
    tel = small_telescope(integration_time_s=10.0, read_noise_e=0.0, dark_current_e_per_s=0.0)
    tel_, fr, data, hdr, w = _frame(tmp_path, rng, tracking="sidereal", object_rate_pix_s=(-3.0, 0.0),
                                    object_e=5e6, object_xy=(300.3, 700.6), telescope=tel, stars=False)
    assert hdr["NSTARS"] == 0 and hdr["TRACKMOD"] == "SIDEREAL"
    img = (data - tel.bias_adu) * tel.gain_e_per_adu
    s, mx, my, cut, dx, dy = _moments(img, 300.3, 700.6, 24)
    assert s == pytest.approx(5e6, rel=0.003)
    assert (mx, my) == pytest.approx((300.3, 700.6), abs=0.01)
    var_x = (cut * dx ** 2).sum() / s
    assert math.sqrt(12 * (var_x - tel.sigma_pix() ** 2 - 1 / 12)) == pytest.approx(30.0, rel=0.01)


def test_background_noise_statistics_and_header(tmp_path, rng):
    tel = small_telescope(pixels=(512, 512), gain_e_per_adu=2.0, read_noise_e=5.0)
    bg = 200.0
    tel_, fr, data, hdr, w = _frame(tmp_path, rng, stars=False, background_e_per_pix=bg, telescope=tel,
                                    object_name="TEST-OBJ", exposure_s=3.0)
    mean_e = bg + tel.dark_current_e_per_s * 3.0
    assert data.mean() == pytest.approx(tel.bias_adu + mean_e / 2.0, abs=0.05)
    # variance in ADU^2: (Poisson + read^2) / g^2 + 1/12 (rounding)
    assert data.var() == pytest.approx((mean_e + 25.0) / 4.0 + 1 / 12, rel=0.02)
    for key in ("DATE-OBS", "EXPTIME", "RA_PNT", "DEC_PNT", "RA", "DEC", "TRACKMOD", "GAIN", "PEDESTAL", "SATURATE",
                "CTYPE1", "CRVAL1", "OBJECT", "SKYLEVEL"):
        assert key in hdr
    assert hdr["DATE-OBS"].startswith("2024-03-01T05:00:00") and hdr["EXPTIME"] == 3.0
    assert hdr["GAIN"] == 2.0 and hdr["OBJECT"] == "TEST-OBJ"
    assert hdr["RA_PNT"] == pytest.approx(FIELD.ra.deg) and w.wcs.ctype[0] == "RA---TAN"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]      # atomic write left no temp


def test_saturation_in_frames(rng):
    tel = pogs_like(pixels=(256, 256))
    fr = synth.synthesize_frame(tel, rng, ra_rad=1.0, dec_rad=0.3, t_start=T0, object_e=5e6, stars=False)
    # full well 1e5 e- at gain 1 plus the bias exceeds the 16-bit ADC: the core clips at 65535
    assert fr.data.max() == tel.adc_max_adu
    assert fr.saturated.sum() >= 5 and np.all(fr.data[fr.saturated] == tel.adc_max_adu)
    assert fr.data.dtype == np.uint16


def test_saturate_keyword_is_the_level_where_pixels_clip(rng):
    """Gain 2: the 1e5 e- well clips at ~50100 ADU, well below the 16-bit ADC; SATURATE must say so, so the
    photometry flags a saturated object (the ADC maximum 65535 would hide it)."""
    tel = pogs_like(pixels=(128, 128), gain_e_per_adu=2.0)
    fr = synth.synthesize_frame(tel, rng, ra_rad=1.0, dec_rad=0.3, t_start=T0, object_e=5e6, stars=False)
    sat = fr.header["SATURATE"]
    assert sat < tel.adc_max_adu and fr.saturated.sum() >= 5
    assert np.all(fr.data[fr.saturated] >= sat)                   # every clipped pixel is at or above it
    assert np.mean(fr.data[~fr.saturated] >= sat) < 1e-3           # and (almost) nothing else
    assert synth.saturate_adu(pogs_like()) == pogs_like().adc_max_adu   # gain 1: the ADC clips first


def test_object_frame_rates_and_counts(rng):
    """object_frame: an object moving east (RA increasing) moves to smaller x (east left) at the rate given
    by the RA change, its counts are irradiance x SINT(X) x dt, and the sky comes from the background model."""
    from station_config import load_station
    from lcsim_core import ccd
    st = load_station("POGS")
    tel = small_telescope(pixels=(256, 256), integration_time_s=10.0)
    dra = math.radians(30.0 / 3600)                                 # 30 arcsec in 10 s along RA at dec 0
    fr = synth.object_frame(st, rng, t_start="2023-01-20T06:00:00", ra_rad=np.array([1.0, 1.0 + dra]),
                            dec_rad=np.array([0.0, 0.0]), az_rad=math.radians(180), el_rad=math.radians(50),
                            irradiance_w_m2=1e-15, tracking="sidereal", telescope=tel, stars=False)
    h = fr.header
    assert h["OBJRATEX"] == pytest.approx(-30.0 / 4.0 / 10.0, rel=1e-4) and abs(h["OBJRATEY"]) < 1e-4
    x = float(ccd.pickering_airmass(math.radians(40)))
    assert h["OBJCNT"] == pytest.approx(1e-15 * float(tel.sint(x)) * 10.0, rel=1e-4)
    assert h["AIRMASS"] == pytest.approx(x) and h["SKYLEVEL"] > 0


def test_photometry_reader_reads_synthetic_frames(tmp_path, rng):
    """The photometry side's FITS reader understands the synthetic frames' keywords."""
    from lcsim_core.photometry.fitsframe import read_frame
    tel = small_telescope(pixels=(128, 128), gain_e_per_adu=1.5)
    fr = synth.synthesize_frame(tel, rng, ra_rad=FIELD.ra.rad, dec_rad=FIELD.dec.rad, t_start=T0, tracking="rate",
                                object_e=1e4, background_e_per_pix=20.0, stars=False, norad_id=43226)
    path = tmp_path / "f.fits"
    synth.write_fits(fr, path)
    f = read_frame(path)
    assert f.exposure_s == 1.0 and f.gain_e_per_adu == 1.5 and f.tracking == "rate"
    assert f.bias_adu == tel.bias_adu and abs((f.t_start - Time(T0)).sec) < 1e-6
    assert f.pointing_deg == pytest.approx((FIELD.ra.deg, FIELD.dec.deg))
    assert str(f.object_id) == "43226"


def test_synthetic_faint_stars_follow_the_star_count_model(tmp_path, rng):
    """Drawn faint stars: their summed flux per deg^2 equals the map's integrated light between the two
    magnitudes, and frames with them carry the right counts in the header and the truth table."""
    m = starmap.load()
    ra0, dec0 = FIELD.ra.rad, FIELD.dec.rad
    hw = math.radians(2.0)
    ra, dec, g = starmap.draw_faint_stars(rng, ra0, dec0, hw, 10.0, 14.0)
    assert g.min() >= 10.0 - 0.03 and g.max() <= 14.0 + 0.03
    flux_s10 = np.sum(10 ** (-0.4 * (g - 10.0))) / (2 * math.degrees(hw)) ** 2
    ref = float(m.faint_s10(ra0, dec0, 10.0) - m.faint_s10(ra0, dec0, 14.0))
    n_exp = (np.sum(m.counts_per_mag(ra0, dec0, np.arange(10.025, 14.0, 0.05)))) * 0.05 * (2 * math.degrees(hw)) ** 2
    assert abs(g.size - n_exp) < 5 * math.sqrt(n_exp)
    assert flux_s10 == pytest.approx(ref, rel=5 / math.sqrt(g.size) + 0.05)
    # in a frame
    tel = small_telescope(pixels=(512, 512))
    fr = synth.synthesize_frame(tel, rng, ra_rad=ra0, dec_rad=dec0, t_start=T0, faint_stars_to_mag=13.0,
                                background_e_per_pix=10.0)
    ids = np.asarray(fr.stars["source_id"])
    assert fr.header["NFAINT"] == np.sum(ids == -1) > 0 and fr.header["NSTARS"] == np.sum(ids >= 0)
    faint = ids == -1
    assert np.all(fr.stars["mag"][faint] > 9.97) and fr.header["FAINTLIM"] == 13.0
    # the sky model's remaining starlight excludes them: smaller than the whole faint layer
    from lcsim_core import sky
    from tests.test_sky import dark_geometry
    g1 = dark_geometry(ra_rad=np.array([ra0]), dec_rad=np.array([dec0]))
    s_all = sky.SkyModel(tel, starlight_faint_only=True, skip_fraction=0).rates(g1, terms=("starlight",)).total
    s_13 = sky.SkyModel(tel, starlight_from_mag=13.0, skip_fraction=0).rates(g1, terms=("starlight",)).total
    assert float(s_13[0] / s_all[0]) == pytest.approx(float(m.faint_s10(ra0, dec0, 13.0) / m.faint_s10(ra0, dec0)),
                                                      rel=1e-5)


def test_object_frame_centres_a_fast_leo_object_at_its_mid_exposure_position(rng):
    """With (start, mid, end) positions the drawn object sits where the frame's WCS and the TLE put it at
    mid-exposure (the photometry's prediction), even for a LEO pass whose sky track curves within the
    exposure (the mean of the start and end positions is off by tens of px there)."""
    from astropy.time import TimeDelta
    from station_config import load_station
    from lcsim_core import frames, orbit
    from lcsim_core.paths import TLE_DIR
    from lcsim_core.photometry import predict_track
    st = load_station("POGS")
    cat = orbit.Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle").select(["NOAA 19"])
    t = Time("2024-06-17T00:00:00", scale="utc") + TimeDelta(np.arange(0.0, 86400.0, 20.0), format="sec")
    top = frames.topocentric(orbit.propagate(cat, t).r_gcrs_m[0], t, st.location)
    k = int(np.flatnonzero(np.degrees(top.el_rad) > 25.0)[0])       # rising, low: the track curves most
    tel = small_telescope(pixels=(256, 256), integration_time_s=10.0, pixel_scale_arcsec=0.72545)
    ts = t[k] + TimeDelta([0.0, 5.0, 10.0], format="sec")
    tp = frames.topocentric(orbit.propagate(cat, ts).r_gcrs_m[0], ts, st.location)
    fr = synth.object_frame(st, rng, t_start=ts[0], ra_rad=tp.ra_rad, dec_rad=tp.dec_rad, az_rad=float(tp.az_rad[1]),
                            el_rad=float(tp.el_rad[1]), irradiance_w_m2=1e-13, tracking="rate", telescope=tel,
                            stars=False)
    pred = predict_track(cat, ts[0], 10.0, st.location, fr.wcs)
    assert math.hypot(pred.x_mid - fr.header["OBJX"], pred.y_mid - fr.header["OBJY"]) < 0.5
    # the rate is the start -> end motion on the frame's WCS
    assert fr.header["OBJRATEX"] * 10.0 == pytest.approx(pred.x_end - pred.x_start, abs=0.5)
    assert fr.header["OBJRATEY"] * 10.0 == pytest.approx(pred.y_end - pred.y_start, abs=0.5)
    two = synth.object_frame(st, rng, t_start=ts[0], ra_rad=tp.ra_rad[[0, 2]], dec_rad=tp.dec_rad[[0, 2]],
                             az_rad=float(tp.az_rad[1]), el_rad=float(tp.el_rad[1]), irradiance_w_m2=1e-13,
                             tracking="rate", telescope=tel, stars=False)
    p2 = predict_track(cat, ts[0], 10.0, st.location, two.wcs)
    off2 = math.hypot(p2.x_mid - two.header["OBJX"], p2.y_mid - two.header["OBJY"])
    assert off2 > 20.0                                # why three are needed (61 px at this pass)
