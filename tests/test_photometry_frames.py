"""FITS frames in, light curve out: keywords, bad frames, identification, flags, the night file and the CLI."""
import numpy as np
import pytest
from astropy.io import fits
from astropy.table import Table
from astropy.time import Time, TimeDelta

import photometry_truth as pt
from lcsim_core import orbit
from lcsim_core.errors import InputError
from lcsim_core.lightcurve import read_lightcurve
from lcsim_core.photometry import (Flags, PhotometryConfig, frame_from_array, predict_track, process_frame,
                                   process_night, read_frame)
from lcsim_core.paths import TLE_DIR
from station_config import load_station

SHAPE = (400, 400)
SCALE = 3.0                        # arcsec/px
SIGMA = 1.1
GAIN = 1.5
T0 = Time("2024-06-18T05:00:00", scale="utc")
EXP = 10.0


@pytest.fixture(scope="module")
def station():
    return load_station("POGS")


@pytest.fixture(scope="module")
def goes18():
    return orbit.Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle").select(["GOES 18"])


def _wcs_on_object(cat, station, t, offset_px=(30.0, -20.0), scale=SCALE):
    w0 = pt.make_wcs(SHAPE, 0.0, 0.0, scale)
    p = predict_track(cat, t, EXP, station.location, w0)
    ra0 = p.ra_deg + offset_px[0] * scale / 3600 / np.cos(np.radians(p.dec_deg))
    wcs = pt.make_wcs(SHAPE, ra0, p.dec_deg + offset_px[1] * scale / 3600, scale, rot_deg=15.0)
    return wcs, predict_track(cat, t, EXP, station.location, wcs)


def _frame(cat, station, rng, t=T0, flux_e=6e4, tracking="SIDEREAL", extra_points=(), hot=None,
           offset_px=(30.0, -20.0), header_drop=(), pos_error_px=(0.8, -0.5)):
    wcs, p = _wcs_on_object(cat, station, t, offset_px)
    noise = pt.Noise(sky_e=200, read_e=3, gain=GAIN, saturation_adu=65535)
    ex, ey = pos_error_px
    model = np.zeros(SHAPE)
    dx, dy = p.trail_px
    if tracking == "SIDEREAL":
        pt.add_streak(model, p.x_start + ex, p.y_start + ey, p.x_end + ex, p.y_end + ey, flux_e, SIGMA)
        star_trail = (0.0, 0.0)
    else:
        pt.add_points(model, p.x_mid + ex, p.y_mid + ey, flux_e, SIGMA)
        star_trail = (-dx, -dy)
    field = np.random.default_rng(7)         # the same background stars in every frame
    sx, sy = field.uniform(20, SHAPE[1] - 20, 25), field.uniform(20, SHAPE[0] - 20, 25)
    far = np.hypot(sx - p.x_mid, sy - p.y_mid) > 40
    for x, y, f in zip(sx[far], sy[far], field.uniform(2e4, 2e5, 25)[far]):
        pt.add_streak(model, x - star_trail[0] / 2, y - star_trail[1] / 2, x + star_trail[0] / 2,
                      y + star_trail[1] / 2, f, SIGMA)
    for x, y, f in extra_points:
        pt.add_points(model, x, y, f, SIGMA)
    data = pt.expose(model, noise, rng)
    if hot is not None:
        data[int(round(p.y_mid + ey + hot[1])), int(round(p.x_mid + ex + hot[0]))] += hot[2]
    h = pt.frame_header(date_obs=t.isot, exptime=EXP, gain=GAIN, tracking=tracking, wcs=wcs)
    h["SITELAT"], h["SITELONG"], h["SITEELEV"] = station.lat_deg, station.lon_deg, station.height_m
    for k in header_drop:
        del h[k]
    return data, h, p


def _predictor(cat):
    return lambda fr: predict_track(cat, fr.t_start, fr.exposure_s, fr.location, fr.wcs)


CFG = PhotometryConfig(sint_e_per_s_per_w_m2=1.0e10)


# ------------------------------------------------------------------ reading

def test_read_frame_keywords_and_mid_exposure_time(tmp_path, goes18, station, rng):
    data, h, _ = _frame(goes18, station, rng)
    path = tmp_path / "f.fits"
    pt.write_fits(path, data, h)
    fr = read_frame(path)
    assert fr.exposure_s == EXP and fr.gain_e_per_adu == GAIN and fr.read_noise_e == 3.0
    assert fr.tracking == "sidereal" and fr.saturation_adu == 65535
    assert abs((fr.t_mid - T0).to_value("s") - EXP / 2) < 1e-6
    assert fr.wcs is not None and fr.location is not None
    assert fr.pointing_deg[0] == pytest.approx(h["RA"])


def test_missing_keywords_are_named_or_filled_from_station(tmp_path, goes18, station, rng):
    data, h, _ = _frame(goes18, station, rng, header_drop=("EXPTIME", "GAIN", "RDNOISE"))
    path = tmp_path / "f.fits"
    pt.write_fits(path, data, h)
    with pytest.raises(InputError) as e:
        read_frame(path)
    assert "EXPTIME" in str(e.value) and "GAIN" in str(e.value) and "f.fits" in str(e.value)
    fr = read_frame(path, station=station, allow_station_defaults=True)
    assert fr.exposure_s == station.telescope.integration_time_s
    assert fr.gain_e_per_adu == station.telescope.gain_e_per_adu
    assert {"EXPTIME", "GAIN", "RDNOISE"} <= set(fr.filled)


def test_missing_wcs_and_date(tmp_path, goes18, station, rng):
    data, h, _ = _frame(goes18, station, rng)
    bare = fits.Header({"EXPTIME": 5.0, "GAIN": 1.0, "RA": "13:21:30", "DEC": "-05:06:00"})
    path = tmp_path / "bare.fits"
    pt.write_fits(path, data, bare)
    with pytest.raises(InputError) as e:
        read_frame(path)
    assert "DATE-OBS" in str(e.value) and "WCS" in str(e.value)
    bare["DATE-OBS"] = T0.isot
    pt.write_fits(path, data, bare)
    fr = read_frame(path, station=station, allow_station_defaults=True)
    assert fr.wcs is not None
    assert fr.pointing_deg == pytest.approx((200.375, -5.1))


@pytest.mark.parametrize("ra, dec", [("13 21 30", "-05 06 00"), ("13h21m30s", "-5d06m00s"), (200.375, -5.1),
                                     ("200.375", "-5.1"), ("200d22m30s", "-05:06:00")])
@pytest.mark.parametrize("keys", [("RA", "DEC"), ("OBJCTRA", "OBJCTDEC")])
def test_pointing_keywords_sexagesimal_hours_or_degrees(ra, dec, keys, rng):
    """A sexagesimal RA string is hours (MaxIm DL / ACP write RA and OBJCTRA as '13 21 30'), a number degrees."""
    h = fits.Header({"DATE-OBS": T0.isot, "EXPTIME": 5.0, "GAIN": 1.0, keys[0]: ra, keys[1]: dec})
    fr = frame_from_array(rng.normal(100, 5, (32, 32)), h, station=load_station("POGS"), allow_station_defaults=True)
    assert fr.pointing_deg == pytest.approx((200.375, -5.1))


def test_site_without_elevation_takes_the_station_height(rng):
    """SITELAT/SITELONG without SITEELEV: the station's height (2 km of height is ~10 arcsec at GEO), said so."""
    st = load_station("POGS")
    h = fits.Header({"DATE-OBS": T0.isot, "EXPTIME": 5.0, "GAIN": 1.0, "SITELAT": st.lat_deg,
                     "SITELONG": st.lon_deg})
    h.update(pt.make_wcs((32, 32), 200.0, -5.0, 1.0).to_header())
    fr = frame_from_array(rng.normal(100, 5, (32, 32)), h, station=st)
    assert fr.location.height.to_value("m") == pytest.approx(st.height_m, abs=1e-3)
    assert any(f.startswith("SITEELEV") for f in fr.filled)
    assert frame_from_array(rng.normal(100, 5, (32, 32)), h).location.height.to_value("m") == pytest.approx(0, abs=1e-3)
    h["SITEELEV"] = 1000.0
    assert frame_from_array(rng.normal(100, 5, (32, 32)), h, station=st).location.height.to_value("m") == \
        pytest.approx(1000.0, abs=1e-3)
    h["SITELAT"] = "somewhere"
    with pytest.raises(InputError) as e:
        frame_from_array(rng.normal(100, 5, (32, 32)), h, source="s.fits")
    assert e.value.field == "SITELAT"


def test_bad_pointing_string_names_the_field(rng):
    h = fits.Header({"DATE-OBS": T0.isot, "EXPTIME": 5.0, "GAIN": 1.0, "RA": "north-ish", "DEC": "-05 06 00"})
    with pytest.raises(InputError) as e:
        frame_from_array(rng.normal(100, 5, (32, 32)), h, source="x.fits")
    assert e.value.field == "RA" and "x.fits" in str(e.value)


@pytest.mark.parametrize("bad", ["zeros", "nan", "cube", "tiny"])
def test_bad_frames_give_clear_errors(bad, goes18, station, rng):
    data, h, _ = _frame(goes18, station, rng)
    if bad == "zeros":
        data = np.zeros_like(data)
    elif bad == "nan":
        data = np.full_like(data, np.nan)
    elif bad == "cube":
        data = np.stack([data, data])
    else:
        data = data[:8, :8]
    with pytest.raises(InputError):
        fr = frame_from_array(data, h)
        process_frame(fr, _predictor(goes18), CFG, station)


# ----------------------------------------------------------- identification

def test_sidereal_frame_object_streak_identified_and_calibrated(goes18, station, rng):
    data, h, p = _frame(goes18, station, rng)
    row = process_frame(frame_from_array(data, h), _predictor(goes18), CFG, station)
    assert row["flags"] & ~(Flags.SINT_FALLBACK) == 0, row["flag_names"]
    assert row["confidence"] > 0.9
    assert np.hypot(row["x"] - p.x_mid - 0.8, row["y"] - p.y_mid + 0.5) < 0.5
    truth = 6e4 / GAIN
    assert row["flux_adu"] == pytest.approx(truth, abs=4 * row["flux_err_adu"])
    irr = GAIN * row["flux_adu"] / (1.0e10 * EXP)
    assert row["irradiance"] == pytest.approx(irr, rel=1e-9)
    assert row["calibration"] == "sint" and np.isfinite(row["magnitude"])


@pytest.mark.parametrize("fwhm", ["n/a", -1.0, 0.0])
def test_bad_optional_fwhm_keyword_is_ignored_with_a_note(fwhm, goes18, station, rng):
    """FWHM is only a first guess: a bad value must not turn the frame into a bad frame."""
    data, h, p = _frame(goes18, station, rng)
    h["FWHM"] = fwhm
    row = process_frame(frame_from_array(data, h), _predictor(goes18), CFG, station)
    assert "header FWHM" in row["note"] and row["confidence"] > 0.9
    assert row["flags"] & ~(Flags.SINT_FALLBACK) == 0, row["flag_names"]


def test_rate_tracking_object_is_the_point_among_star_trails(goes18, station, rng):
    data, h, p = _frame(goes18, station, rng, tracking="RATE")
    del h["TRACKING"]                                 # inferred from the trailed stars
    row = process_frame(frame_from_array(data, h), _predictor(goes18), CFG, station)
    assert row["tracking"] == "rate"
    assert row["confidence"] > 0.9
    assert np.hypot(row["x"] - p.x_mid - 0.8, row["y"] - p.y_mid + 0.5) < 0.1
    assert row["flux_adu"] == pytest.approx(6e4 / GAIN, abs=4 * row["flux_err_adu"])


def test_object_outside_the_frame_is_a_flagged_row(goes18, station, rng):
    data, h, p = _frame(goes18, station, rng, offset_px=(400.0, 300.0))
    row = process_frame(frame_from_array(data, h), _predictor(goes18), CFG, station)
    assert row["flags"] & Flags.NO_MATCH
    assert row["confidence"] == 0.0 and np.isnan(row["flux_adu"])


def test_two_candidates_lower_the_confidence(goes18, station, rng):
    """Two equal streaks 8 px either side of the prediction: a coin toss, so confidence ~0.5 and flagged."""
    data, h, p = _frame(goes18, station, rng, pos_error_px=(0.0, -8.0))
    model = np.zeros(SHAPE)
    pt.add_streak(model, p.x_start, p.y_start + 8.0, p.x_end, p.y_end + 8.0, 6e4, SIGMA)
    data = data + pt.expose(model, pt.Noise(sky_e=0.0, read_e=0.0, gain=GAIN), rng)
    row = process_frame(frame_from_array(data, h), _predictor(goes18), CFG, station)
    assert 0.4 < row["confidence"] < 0.6
    assert row["flags"] & Flags.LOW_CONFIDENCE


# -------------------------------------------------------------------- flags

def test_saturated_object_is_flagged(goes18, station, rng):
    data, h, _ = _frame(goes18, station, rng, flux_e=5e7)
    row = process_frame(frame_from_array(data, h), _predictor(goes18), CFG, station)
    assert row["flags"] & Flags.SATURATED


def test_cosmic_ray_hit_on_the_object_is_flagged(goes18, station, rng):
    data, h, _ = _frame(goes18, station, rng, hot=(1.0, 0.0, 3000.0))
    row = process_frame(frame_from_array(data, h), _predictor(goes18), CFG, station)
    assert row["flags"] & Flags.COSMIC
    clean, h2, _ = _frame(goes18, station, rng)
    assert not process_frame(frame_from_array(clean, h2), _predictor(goes18), CFG, station)["flags"] & Flags.COSMIC


def test_star_on_the_object_is_a_blend(goes18, station, rng):
    _, _, p = _frame(goes18, station, rng)
    data, h, _ = _frame(goes18, station, rng, extra_points=[(p.x_mid + 0.8 + 3.0, p.y_mid - 0.5 + 4.0, 3e4)])
    row = process_frame(frame_from_array(data, h), _predictor(goes18), CFG, station)
    assert row["flags"] & Flags.BLEND


# ---------------------------------------------------------------- the night

def _night(tmp_path, goes18, station, rng):
    paths = []
    for k in range(4):
        t = T0 + TimeDelta(60.0 * k, format="sec")
        data, h, _ = _frame(goes18, station, rng, t=t)
        paths.append(tmp_path / f"f{k}.fits")
        pt.write_fits(paths[-1], data, h)
    bad = tmp_path / "zeros.fits"
    pt.write_fits(bad, np.zeros(SHAPE, np.float32), h)
    junk = tmp_path / "junk.fits"
    junk.write_text("not a fits file")
    nohdr = tmp_path / "nohdr.fits"
    pt.write_fits(nohdr, data, fits.Header())
    return paths[:2] + [bad, junk, nohdr] + paths[2:]


def test_night_light_curve_survives_bad_frames(tmp_path, goes18, station, rng):
    paths = _night(tmp_path, goes18, station, rng)
    out = tmp_path / "lc.ecsv"
    tab = process_night(paths, out, tle=goes18, station=station, config=CFG)
    lc = read_lightcurve(out)                          # the schema's reader validates it
    back = lc.table
    assert len(back) == len(paths) == len(tab) and lc.kind == "measured" and back.meta["complete"]
    bad = (np.asarray(back["flags"]) & Flags.BAD_FRAME) > 0
    assert bad.tolist() == [False, False, True, True, True, False, False]
    assert list(lc.observable) == (~bad).tolist()
    good = back[~bad]
    assert np.all(good["confidence"] > 0.9)
    assert np.all(np.diff(good["time"].mjd) > 0)
    assert np.all(np.abs(back["time"].mjd - back["time"].mjd[0]) < 0.1)     # bad frames sort into the night
    flags = np.asarray(back["flags"])
    for col in ("irradiance", "magnitude", "counts"):                         # never a NaN without a flag
        assert np.all(np.isfinite(np.asarray(back[col], float)) | (flags != 0))
    # the geometry columns from the TLE prediction: unit vectors, and the phase angle between the first two
    sun, obs = lc.sun_gcrs[~bad], lc.obs_gcrs[~bad]
    assert np.allclose(np.linalg.norm(sun, axis=1), 1) and np.allclose(np.linalg.norm(lc.vel_gcrs[~bad], axis=1), 1)
    assert np.allclose(np.degrees(np.arccos(np.sum(sun * obs, axis=1))), good["phase_angle"], atol=1e-9)
    assert np.all((lc.range_m[~bad] > 3.5e7) & (lc.range_m[~bad] < 4.2e7))          # GOES 18 from POGS
    assert np.all(good["airmass"] >= 1) and np.all(np.isnan(lc.sun_gcrs[bad]))
    assert np.allclose(good["flux_adu"], 6e4 / GAIN, atol=4 * np.max(good["flux_err_adu"]))
    assert "missing FITS keyword" in back["note"][4]


def test_night_file_is_written_after_every_frame(tmp_path, goes18, station, rng, monkeypatch):
    """Ctrl-C in the middle leaves the rows done so far in a complete file, marked incomplete."""
    import lcsim_core.photometry.pipeline as pl
    paths = _night(tmp_path, goes18, station, rng)[:2]
    out = tmp_path / "lc.ecsv"
    real = pl.process_frame
    calls = []

    def crash_second(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(pl, "process_frame", crash_second)
    with pytest.raises(KeyboardInterrupt) as info:
        process_night(paths, out, tle=goes18, station=station, config=CFG)
    assert info.value.cause == "keyboard" and len(info.value.result) == 1
    back = Table.read(out)
    assert len(back) == 1 and back.meta["complete"] is False and back.meta["stopped"] == "keyboard"


def test_night_reports_progress_and_stops_on_cancel(tmp_path, goes18, station, rng):
    import threading
    from lcsim_core.progress import Interrupted
    paths = _night(tmp_path, goes18, station, rng)[:3]
    out = tmp_path / "lc.ecsv"
    stop = threading.Event()
    events = []

    def progress(ev):
        events.append(ev)
        if ev.done == 1:
            stop.set()                     # ask to stop once the first frame is done

    with pytest.raises(Interrupted) as info:
        process_night(paths, out, tle=goes18, station=station, config=CFG, progress=progress, cancel=stop)
    assert info.value.cause == "cancelled"
    assert [e.done for e in events] == [0, 1] and all(e.total == 3 and e.stage == "photometry" for e in events)
    back = Table.read(out)
    assert len(back) == 1 and back.meta["complete"] is False and back.meta["frames"] == 3


def test_output_never_overwrites_an_input_and_must_be_a_table_file(tmp_path, goes18, station, rng):
    paths = _night(tmp_path, goes18, station, rng)[:1]
    before = paths[0].read_bytes()
    for out, what in ((paths[0], "overwrite an input"), (tmp_path, "directory"), (tmp_path / "lc.xyz", ".xyz"),
                      (tmp_path / "lc.csv", ".csv")):
        with pytest.raises(InputError, match=what):
            process_night(paths, out, tle=goes18, station=station, config=CFG)
    assert paths[0].read_bytes() == before and not (tmp_path / "lc.xyz").exists()


def test_cli(tmp_path, goes18, station, rng, capsys):
    from app.cli import main
    paths = _night(tmp_path, goes18, station, rng)
    out = tmp_path / "lc.ecsv"
    tle = TLE_DIR / "celestrak-weather-2024-06-17.tle"
    rc = main(["photometry", *map(str, paths), "--tle", str(tle), "--object", "GOES 18", "--out", str(out),
               "--sint", "1e10", "--no-progress"])
    assert rc == 0
    tab = Table.read(out)
    assert len(tab) == len(paths)
    assert "bad frames 3" in capsys.readouterr().err
    rc = main(["photometry", str(paths[0]), "--tle", str(tle), "--out", str(out)])
    assert rc == 2
    assert "--object" in capsys.readouterr().err
    for opt, val in (("--sint", "0"), ("--sint", "-1e10"), ("--min-stars", "0")):
        out2 = tmp_path / f"bad{opt}{val}.ecsv"
        rc = main(["photometry", str(paths[0]), "--tle", str(tle), "--object", "GOES 18", "--out", str(out2),
                   f"{opt}={val}"])
        assert rc == 2 and opt in capsys.readouterr().err and not out2.exists()


def test_config_rejects_a_nonpositive_sint():
    for kw in ({"sint_e_per_s_per_w_m2": 0.0}, {"sint_e_per_s_per_w_m2": float("nan")}, {"min_zp_stars": 0}):
        with pytest.raises(InputError) as e:
            PhotometryConfig(**kw)
        assert e.value.field == next(iter(kw))


def test_predicted_track_matches_skyfield(goes18, station):
    """TLE -> pixels: the start/mid/end RA/Dec through the WCS agree with skyfield's topocentric ICRS radec."""
    sf = pytest.importorskip("skyfield.api")
    wcs, p = _wcs_on_object(goes18, station, T0)
    tle = goes18.objects[0].tles[-1]
    ts = sf.load.timescale(builtin=True)
    sat = sf.EarthSatellite(tle.line1, tle.line2, ts=ts)
    site = sf.wgs84.latlon(station.lat_deg, station.lon_deg, elevation_m=station.height_m)
    for frac, (x, y) in zip((0.0, 0.5, 1.0), ((p.x_start, p.y_start), (p.x_mid, p.y_mid), (p.x_end, p.y_end))):
        t = T0 + TimeDelta(frac * EXP, format="sec")
        ra, dec, _ = (sat - site).at(ts.from_astropy(t)).radec()
        xs, ys = wcs.world_to_pixel_values(ra._degrees, dec.degrees)
        assert np.hypot(x - xs, y - ys) * SCALE < 3.0          # arcsec
    assert np.hypot(*p.trail_px) * SCALE == pytest.approx(15.04 * EXP, rel=0.02)   # GEO: ~15"/s against the stars
