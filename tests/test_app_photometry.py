"""Photometry view: a synthetic frame (lcsim_core.synth) is measured in a worker and shown with its
detections and aperture; a corrupt FITS in the same folder is a visible bad-frame row, not a crash."""
from __future__ import annotations

import numpy as np
import pytest
from astropy.time import Time, TimeDelta

from test_app_support import make_window, wait_jobs

pytestmark = pytest.mark.timeout(120)


def _synthetic_frame(folder, station, cat):
    from lcsim_core import ccd, frames, orbit, synth
    t0 = Time("2024-06-18T05:00:00", scale="utc")
    tel = ccd.Telescope.from_station(station, pixels=(512, 512))
    dt = tel.integration_time_s
    t = t0 + TimeDelta(np.array([0.0, dt / 2, dt]), format="sec")
    topo = frames.topocentric(orbit.propagate(cat, t).r_gcrs_m[0], t, station.location)
    fr = synth.object_frame(station, np.random.default_rng(11), t_start=t0, ra_rad=topo.ra_rad, dec_rad=topo.dec_rad,
                            az_rad=float(topo.az_rad[1]), el_rad=float(topo.el_rad[1]), irradiance_w_m2=1e-13,
                            tracking="rate", telescope=tel, norad_id=51850, object_name="GOES 18")
    path = folder / "goes18_000.fits"
    synth.write_fits(fr, path)
    return path, fr.header


def test_photometry_view_measures_a_synthetic_frame_and_survives_a_corrupt_one(qtbot, tmp_path):
    from lcsim_core.orbit import Catalog
    from lcsim_core.paths import TLE_DIR
    from station_config import load_station
    station = load_station("pogs")
    cat = Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle").select(["GOES 18"])
    folder = tmp_path / "frames"
    folder.mkdir()
    path, h = _synthetic_frame(folder, station, cat)
    (folder / "broken.fits").write_bytes(b"SIMPLE  =                    T / not really" + b"\x00" * 100)
    win = make_window(qtbot, tmp_path)
    pv = win.photometry_view
    job = pv.start(folder=str(folder), tle=str(TLE_DIR / "celestrak-weather-2024-06-17.tle"), satnum=51850)
    assert job is not None
    wait_jobs(qtbot, win, 90)
    assert pv.table is not None and len(pv.table) == 2
    rows = {r["frame"]: r for r in pv.table}
    good, bad = rows["goes18_000.fits"], rows["broken.fits"]
    assert np.hypot(good["x"] - h["OBJX"], good["y"] - h["OBJY"]) < 0.5, (good["note"], good["flag_names"])
    assert np.isfinite(good["magnitude"])
    from lcsim_core.lightcurve import Flag
    assert bad["flags"] & int(Flag.BAD_FRAME) and bad["note"]                 # a bad-frame row saying why
    assert "broken.fits" in pv.status.text() or "unreadable" in pv.status.text()
    # the shown image: the good frame, its detections and the aperture around the object
    assert pv.frame_view.data is not None and pv.frame_view.data.shape == (512, 512)
    dx, dy = pv.frame_view.detections.getData()
    assert len(dx) >= 1 and np.min(np.hypot(dx - h["OBJX"], dy - h["OBJY"])) < 2
    ax, ay = pv.frame_view.aperture.getData()
    assert np.allclose(np.hypot(ax - good["x"], ay - good["y"]), np.hypot(ax - good["x"], ay - good["y"])[0])
    # the measured curve is plotted
    assert pv.lc.getPlotItem().listDataItems()
    # the corrupt frame's row can be selected without harm
    pv.show_frame(list(rows).index("broken.fits"))
    assert "cannot be shown" in pv.frame_view.title.text()
