"""The pipeline on full POGS frames from lcsim_core.synth (another module's renderer, its own truth)."""
import numpy as np
import pytest
from astropy.time import Time, TimeDelta

from lcsim_core import frames, orbit
from lcsim_core.paths import TLE_DIR
from lcsim_core.photometry import Flags, predict_track, process_frame, read_frame
from station_config import load_station


@pytest.fixture(scope="module")
def setup():
    synth = pytest.importorskip("lcsim_core.synth")
    station = load_station("POGS")
    cat = orbit.Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle").select(["GOES 18"])
    return synth, station, cat


def _synth_row(setup, tracking, irr, tmp_path):
    synth, station, cat = setup
    t0 = Time("2024-06-18T05:00:00", scale="utc")
    dt = station.telescope.integration_time_s
    t = t0 + TimeDelta(np.array([0.0, dt / 2, dt]), format="sec")
    topo = frames.topocentric(orbit.propagate(cat, t).r_gcrs_m[0], t, station.location)
    fr = synth.object_frame(station, np.random.default_rng(11), t_start=t0, ra_rad=topo.ra_rad[[0, 2]],
                            dec_rad=topo.dec_rad[[0, 2]], az_rad=float(topo.az_rad[1]), el_rad=float(topo.el_rad[1]),
                            irradiance_w_m2=irr, tracking=tracking, norad_id=51850, object_name="GOES 18")
    path = tmp_path / f"{tracking}.fits"
    synth.write_fits(fr, path)
    frame = read_frame(path, station=station)
    row = process_frame(frame, lambda f: predict_track(cat, f.t_start, f.exposure_s, f.location, f.wcs),
                        station=station)
    return row, fr.header


@pytest.mark.parametrize("tracking", ["sidereal", "rate"])
def test_synth_frame_object_flux_position_and_irradiance(setup, tracking, tmp_path):
    irr = 1.0e-13                                      # W/m^2, ~13.5 mag: SNR ~35 on the POGS sky
    row, h = _synth_row(setup, tracking, irr, tmp_path)
    assert row["tracking"] == tracking and row["confidence"] > 0.9
    assert row["flags"] & ~Flags.SINT_FALLBACK == 0, row["flag_names"]     # too few G <= 10 stars in 0.8 deg
    dx, dy = row["x"] - h["OBJX"], row["y"] - h["OBJY"]
    if tracking == "sidereal":               # a 206 px trail at SNR ~35: the ends fix the centre to ~1 px along it
        ux, uy = np.array([h["OBJRATEX"], h["OBJRATEY"]]) / np.hypot(h["OBJRATEX"], h["OBJRATEY"])
        assert abs(dx * ux + dy * uy) < 3.0 and abs(-dx * uy + dy * ux) < 0.3
    else:
        assert np.hypot(dx, dy) < 0.1
    truth_adu = h["OBJCNT"] / h["GAIN"]
    assert abs(row["flux_adu"] - truth_adu) < 3 * row["flux_err_adu"]
    assert row["flux_err_adu"] / truth_adu < 0.05
    assert abs(row["irradiance"] - irr) < 3 * row["irradiance_err"]


def test_faint_trail_found_by_the_trail_filter(setup, tmp_path):
    """SNR ~5 over a 206 px trail: no single PSF-sized piece passes 5 sigma, the trail filter does."""
    irr = 1.5e-14
    row, h = _synth_row(setup, "sidereal", irr, tmp_path)
    assert "trail filter" in row["note"] and row["confidence"] > 0.9
    assert row["flags"] & ~Flags.SINT_FALLBACK == 0, row["flag_names"]
    assert abs(row["flux_adu"] - h["OBJCNT"] / h["GAIN"]) < 3 * row["flux_err_adu"]
    assert abs(row["irradiance"] - irr) < 3 * row["irradiance_err"]


@pytest.mark.parametrize("el_deg", [90.0, 30.0])
def test_sunlit_object_through_the_gaia_path_with_the_colour_term(setup, el_deg):
    """Item 7: a solar-coloured object calibrated on the frame's Gaia stars (A0V-coloured in the renderer)
    came out 1.4-5.7 % bright at airmass 0-2. Praesepe (RA 130, Dec 20) gives ~20 Gaia stars of G 6-9.5."""
    from lcsim_core import ccd
    from lcsim_core.photometry import PhotometryConfig, Prediction, frame_from_array
    from lcsim_core.photometry.calibrate import colour_correction
    synth, station, _ = setup
    import dataclasses
    tel = dataclasses.replace(ccd.Telescope.from_station(station), pixels=(1536, 1536))   # 0.31 deg: ~10 stars
    x_air = float(ccd.pickering_airmass(np.radians(90.0 - el_deg)))
    irr = 1.0e-12                                          # ~11 mag: SNR ~70 in 0.1 s (stars G > 7 unsaturated)
    dt = 0.1
    t0 = Time("2026-01-15T06:00:00", scale="utc")
    fr = synth.synthesize_frame(tel, np.random.default_rng(3), ra_rad=np.radians(130.1), dec_rad=np.radians(19.7),
                                t_start=t0, exposure_s=dt, tracking="sidereal",
                                object_e=irr * float(tel.sint(x_air)) * dt,
                                background_e_per_pix=30.0, airmass=x_air, station=station, object_name="sunlit")
    frame = frame_from_array(fr.data, fr.header, station=station)
    h = fr.header
    pred = Prediction(h["OBJX"], h["OBJY"], h["OBJX"], h["OBJY"], h["OBJX"], h["OBJY"], 130.1, 19.7, 3.6e7,
                      np.radians(el_deg), 0.5)
    cfg = PhotometryConfig(min_zp_stars=3)
    row = process_frame(frame, lambda f: pred, cfg, station=station)
    assert row["calibration"] == "gaia" and row["n_zp_stars"] >= 3, row["note"]
    assert not row["flags"] & (Flags.SINT_FALLBACK | Flags.NO_CALIBRATION)
    c = float(colour_correction(station, x_air))
    assert row["colour_factor"] == pytest.approx(c)
    assert abs(row["irradiance"] - irr) < 3 * row["irradiance_err"] + 0.005 * irr
    # without the colour term (PhotometryConfig(colour_term=False) gives row / c) the frame reads bright by
    # 1 / c - 1 = 3.6 % (airmass 1) and 5.7 % (airmass 2): the bias the issue measured, reproduced
    raw = row["irradiance"] / c
    assert raw / irr - 1 > 0.5 * (1 / c - 1) and abs(raw - irr) > 2 * row["irradiance_err"]
