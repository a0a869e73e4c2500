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
