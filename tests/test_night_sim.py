"""lcsim_core.night: the full night simulation against an independent chain, flags, defaults, Ctrl-C."""
from __future__ import annotations

import math

import numpy as np
import pytest
from astropy.table import Table
from astropy.time import Time

from lcsim_core import ccd, night, observe, scene
from lcsim_core.lightcurve import Flag
from lcsim_core.progress import Interrupted
from lcsim_core.errors import InputError
from lcsim_core.orbit import Catalog, parse_tles
from lcsim_core.paths import TLE_DIR
from station_config import load_station

TLE_FILE = TLE_DIR / "celestrak-weather-2024-06-17.tle"
PNG = b"\x89PNG\r\n\x1a\n"
AU_M = 149_597_870_700.0
C_D = 0.05


@pytest.fixture(scope="module")
def station():
    return load_station("pogs")


@pytest.fixture(scope="module")
def catalog():
    return Catalog.from_file(TLE_FILE)


@pytest.fixture(scope="module")
def goes16_cube(station, catalog, tmp_path_factory):
    """GOES 16 as a Lambertian (C_d = 0.05: below saturation) cube with body axes = GCRS axes, over the darkness onset."""
    out = tmp_path_factory.mktemp("goes16")
    res = night.simulate_night(catalog, station, targets=["goes 16"], start="2024-06-17T03:06:00",
                               stop="2024-06-17T03:20:00", model="cube", brdf=f"lambertian:C_d={C_D}",
                               attitude="fixed", rng=np.random.default_rng(7), out_dir=out)
    return res, out


def _independent_counts(tab, station, catalog):
    """Mean object electrons per exposure from skyfield geometry and a hand-written Lambertian cube."""
    from skyfield.api import EarthSatellite, load, load_file, wgs84
    from lcsim_core.ephemeris import kernel_path

    ts = load.timescale(builtin=True)
    t = ts.from_astropy(tab["time"])
    tle = catalog.select([41866]).objects[0].tles[-1]
    sat = EarthSatellite(tle.line1, tle.line2, ts=ts)
    site = wgs84.latlon(station.lat_deg, station.lon_deg, elevation_m=station.height_m)
    eph = load_file(str(kernel_path()))
    r = sat.at(t).position.m.T
    obs = site.at(t).position.m.T
    sun = (eph["sun"] - eph["earth"]).at(t).position.m.T
    to_sun, to_obs = sun - r, obs - r
    d_obs, d_sun = np.linalg.norm(to_obs, axis=1), np.linalg.norm(to_sun, axis=1)
    L, O = to_sun / d_sun[:, None], to_obs / d_obs[:, None]
    normals = np.vstack([np.eye(3), -np.eye(3)])        # cube of edge 2 m: six faces of 4 m^2
    ihat = (4.0 * C_D / np.pi * np.clip(L @ normals.T, 0, None) * np.clip(O @ normals.T, 0, None)).sum(axis=1)
    irr = 1361.0 * ihat / d_obs ** 2 * (AU_M / d_sun) ** 2
    el = (sat - site).at(t).altaz()[0].radians
    tel = station.telescope
    counts = irr * tel.sint(ccd.pickering_airmass(np.pi / 2 - el)) * tel.integration_time_s
    sun_alt = (eph["earth"] + site).at(t).observe(eph["sun"]).apparent().altaz()[0].degrees
    return ihat, counts, sun_alt


def test_geo_window_matches_independent_chain(goes16_cube, station, catalog):
    res, out = goes16_cube
    (obj,) = res.objects
    tab = obj.table
    assert obj.engine == "convex" and obj.resolution is None and obj.expected_rel_error == 0.0
    # one exposure per integration time, the time column at mid-exposure
    dt = station.telescope.integration_time_s
    steps = np.diff(tab["time"].unix)
    assert np.allclose(steps, dt) and abs(tab["time"][0].unix - (tab["time"][0].unix // 60 * 60 + dt / 2)) < 1e-3
    ihat, expected, sun_alt = _independent_counts(tab, station, catalog)
    measured = np.isfinite(np.asarray(tab["counts"], float))
    assert 20 <= measured.sum() < len(tab)              # the window starts before darkness
    assert np.all(np.asarray(tab["f_sun"])[measured] == 1.0)   # GEO in June: never eclipsed
    assert np.all(np.asarray(tab["flags"])[measured] == 0)       # bright, unsaturated
    np.testing.assert_allclose(np.asarray(tab["Ihat"])[measured], ihat[measured], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(tab["mean_counts"])[measured], expected[measured], rtol=2e-3)
    z = (np.asarray(tab["counts"])[measured] - expected[measured]) / np.asarray(tab["counts_err"])[measured]
    assert abs(z.mean()) < 4 / math.sqrt(z.size) and 0.6 < z.std() < 1.5
    mag = observe.magnitude_from_irradiance(np.asarray(tab["irradiance"])[measured])
    np.testing.assert_allclose(np.asarray(tab["magnitude"])[measured], mag)


def test_unobservable_times_flagged_not_faked(goes16_cube, station, catalog):
    res, _ = goes16_cube
    tab = res.objects[0].table
    _, _, sun_alt = _independent_counts(tab, station, catalog)
    flags = np.asarray(tab["flags"])
    lim = station.constraints.sun_altitude_max_deg
    bright = sun_alt > lim + 0.05
    dark = sun_alt < lim - 0.05
    assert bright.sum() >= 5 and dark.sum() >= 20
    assert np.all(flags[bright] & observe.FLAG_NOT_OBSERVABLE) and np.all(flags[bright] & Flag.NOT_DARK)
    for col in ("counts", "counts_err", "irradiance", "magnitude", "snr"):
        assert np.all(np.isnan(np.asarray(tab[col], float)[bright])), col
    assert np.all(flags[dark] & (observe.FLAG_NOT_OBSERVABLE | Flag.NOT_DARK) == 0)


def test_files_written_and_readable(goes16_cube):
    res, out = goes16_cube
    obj = res.objects[0]
    names = sorted(p.name for p in out.iterdir())
    assert names == ["41866_goes_16.ecsv", "41866_goes_16.png", "simulation.ecsv"]
    back = Table.read(out / "41866_goes_16.ecsv")
    for col in ("time", "counts", "counts_err", "irradiance", "magnitude", "snr", "flags", "Ihat",
                "phase_angle", "range", "elevation"):
        assert col in back.colnames
    assert back["range"].unit == "m" and back["irradiance"].unit == "W / m2"
    np.testing.assert_array_equal(np.asarray(back["flags"]), np.asarray(obj.table["flags"]))
    assert back.meta["engine"] == "convex" and back.meta["exposure_s"] == 10.0
    assert (out / "41866_goes_16.png").read_bytes()[:8] == PNG
    summary = Table.read(out / "simulation.ecsv")
    assert list(summary["satnum"]) == [41866] and summary["n_exposures"][0] == len(obj.table)


def test_plan_windows_and_interrupt_keeps_finished_objects(station, catalog, tmp_path):
    from lcsim_core.plan import plan_night

    plan = plan_night(catalog, station, start="2024-06-17T04:00:00", stop="2024-06-17T04:30:00", step_s=60)
    seen = []

    def progress(p):
        seen.append(p)
        if p.data["window"] == 1 and p.done == 0:
            raise KeyboardInterrupt

    with pytest.raises(Interrupted) as ei:
        night.simulate_night(plan, station, catalog=catalog, rng=np.random.default_rng(1), progress=progress,
                             out_dir=tmp_path, max_exposures=4)
    assert isinstance(ei.value, KeyboardInterrupt) and ei.value.cause == "keyboard"
    kept = ei.value.result
    assert kept.interrupted and len(kept.objects) == 1
    first = kept.objects[0]
    files = sorted(p.name for p in tmp_path.iterdir())
    stem = night._slug(first.name, first.satnum)
    assert files == [f"{stem}.ecsv", f"{stem}.png", "simulation.ecsv"]      # no temporaries, nothing of #2
    tab = Table.read(tmp_path / f"{stem}.ecsv")
    assert len(tab) == 4 and (tmp_path / f"{stem}.png").read_bytes()[:8] == PNG
    w = plan.windows[plan.windows["satnum"] == first.satnum][0]
    assert abs(tab["time"][0].unix - (w["start"].unix + 5.0)) < 1e-3        # first exposure at the window start
    assert any("max_exposures" in n for n in kept.notes)
    summary = Table.read(tmp_path / "simulation.ecsv")                        # the summary says: incomplete
    assert summary.meta["complete"] is False and summary.meta["status"].startswith("incomplete (keyboard)")
    assert seen[0].done == 0 and seen[1].done == seen[1].total == 4


def test_default_scenes(catalog):
    geo = catalog.select([41866]).objects[0].tles[-1]
    leo = catalog.select([25338]).objects[0].tles[-1]
    s = scene.default_scene("GOES 16", geo)
    assert s.kind == "GEO" and s.attitude.kind == "nadir" and not s.model.is_convex
    assert [p.tracking for p in s.model.parts] == ["fixed", "sun", "sun"]
    assert scene.default_scene("NOAA 15", leo).kind == "LEO/MEO/HEO"
    rb = scene.default_scene("CZ-3B R/B", geo)
    assert rb.kind == "rocket body/debris" and rb.attitude.kind == "tumble" and rb.model.is_convex
    assert scene.object_kind("FENGYUN 1C DEB", leo) == "rocket body/debris"
    assert scene.object_kind("DEBUT", leo) == "LEO/MEO/HEO"


def test_tumbling_rocket_body_never_renders_and_turns(station, catalog):
    lines = TLE_FILE.read_text().splitlines()
    i = next(k for k, x in enumerate(lines) if x.strip() == "GOES 16")
    cat = Catalog(parse_tles("\n".join(["SL-12 R/B", lines[i + 1], lines[i + 2]])))
    kw = dict(start="2024-06-17T05:00:00", stop="2024-06-17T05:10:00", rng=np.random.default_rng(3))
    tumble = night.simulate_night(cat, station, **kw).objects[0]
    fixed = night.simulate_night(cat, station, attitude="fixed", **kw).objects[0]
    assert tumble.engine == "convex" and tumble.kind == "rocket body/debris" and "tumble" in tumble.attitude
    assert tumble.model == fixed.model == "cylinder"
    a, b = np.asarray(tumble.table["Ihat"], float), np.asarray(fixed.table["Ihat"], float)
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
    # both start from q0 = identity at the attitude epoch (the interval start), then the tumble turns away
    assert abs(a[0] / b[0] - 1) < 0.01 and np.max(np.abs(a / b - 1)) > 0.05
    assert np.ptp(b) / b.mean() < 0.02          # fixed: only the slow GEO geometry changes


@pytest.mark.parametrize("text", ["spin:fast", "tumble:1,2", "wobble", "fixed:0,0,0,0", "tumble:1,0,0:1,-2,3"])
def test_bad_attitude(text):
    with pytest.raises(InputError):
        scene.parse_attitude(text)


def test_option_parsers():
    a = scene.parse_attitude("spin:2:1,0,0")
    assert a.kind == "spin" and math.isclose(a.rate_rad_s, math.radians(2)) and a.axis_body == (1.0, 0.0, 0.0)
    assert scene.parse_attitude("tumble").w0_rad_s == scene.CASE2_W0_RAD_S
    m = scene.parse_brdf("phong:C_d=0.3,C_s=0.5,n=10")
    assert m.brdf.name == "phong" and m.params["n"] == 10.0
    for bad in ("nosuch", "phong:C_d", "lambertian:albedo=0.5"):
        with pytest.raises(InputError):
            scene.parse_brdf(bad)
    with pytest.raises(InputError, match="model file not found"):
        scene.load_scene_model("/nonexistent/thing.obj")
    with pytest.raises(InputError, match="unknown model"):
        scene.load_scene_model("teapot")


def test_frames_carry_the_exposure(station, catalog, tmp_path):
    from astropy.io import fits

    res = night.simulate_night(catalog, station, targets=[41866], start="2024-06-17T05:00:00",
                               stop="2024-06-17T05:00:10", frames=1, rng=np.random.default_rng(5), out_dir=tmp_path)
    obj = res.objects[0]
    (path,) = obj.paths["frames"]
    assert path.parent == tmp_path / "frames"
    row = obj.table[0]
    with fits.open(path) as hd:
        h, data = hd[0].header, hd[0].data.astype(np.float64)
    dt = station.telescope.integration_time_s
    assert abs(row["time"].unix - 0.5 * dt - Time(h["DATE-OBS"], scale="utc").unix) < 1e-3
    assert h["NORADID"] == 41866 and h["TRACKMOD"] == "RATE" and h["EXPTIME"] == dt
    assert math.isclose(h["OBJCNT"], float(row["mean_counts"]))
    # the object's electrons at the frame centre (rate tracking: a point source there)
    x, y = int(round(h["OBJX"])), int(round(h["OBJY"]))
    box = data[y - 8:y + 9, x - 8:x + 9]
    sky_dark = h["SKYLEVEL"] + station.telescope.dark_current_e_per_s * dt
    flux = ((box - h["PEDESTAL"]) * h["GAIN"] - sky_dark).sum()
    sigma = math.sqrt(h["OBJCNT"] + box.size * (sky_dark + h["RDNOISE"] ** 2))
    assert abs(flux - h["OBJCNT"]) < 5 * sigma + 1e-3 * h["OBJCNT"]        # PSF wings beyond 8 px: < 1e-3
    # where the TLE and the frame's WCS put the object at mid-exposure (what the photometry predicts)
    from astropy.wcs import WCS
    from lcsim_core.photometry import predict_track
    cat = Catalog(list(catalog.select([41866]).objects[0].tles))
    pred = predict_track(cat, Time(h["DATE-OBS"], scale="utc"), dt, station.location, WCS(h))
    assert math.hypot(pred.x_mid - h["OBJX"], pred.y_mid - h["OBJY"]) < 0.5


def test_target_without_window_is_simulated_over_the_darkness_flagged(station, catalog):
    from lcsim_core.plan import plan_night

    plan = plan_night(catalog, station, start="2024-06-17T06:00:00", stop="2024-06-17T06:05:00", step_s=60)
    assert not np.any(plan.windows["satnum"] == 28912)                     # METEOSAT-9: below the horizon
    res = night.simulate_night(plan, station, catalog=catalog, targets=["28912"], rng=np.random.default_rng(2))
    tab = res.objects[0].table
    flags = np.asarray(tab["flags"])
    assert len(tab) == 31 and np.all(flags & observe.FLAG_NOT_OBSERVABLE) and np.all(flags & Flag.BELOW_LIMIT)
    assert np.all(np.isnan(np.asarray(tab["counts"], float))) and np.all(np.isnan(np.asarray(tab["Ihat"], float)))
    assert np.all(np.asarray(tab["elevation"]) < 0)
    assert any("no observable window" in n for n in res.notes)


def test_model_from_an_obj_path_and_gl_fallback(station, catalog, tmp_path, monkeypatch):
    import shutil
    from lcsim_core import render
    from lcsim_core.paths import MODEL_DIR

    for f in ("collapsed_cube.obj", "collapsed_cube.mtl"):
        shutil.copy(MODEL_DIR / f, tmp_path / f)
    real = render.normalized_irradiance

    def no_gl(shape, sun, obs, engine="auto", **kw):
        if engine != "convex":
            raise render.GLUnavailableError("no EGL here")
        return real(shape, sun, obs, engine=engine, **kw)

    monkeypatch.setattr(render, "normalized_irradiance", no_gl)
    res = night.simulate_night(catalog, station, targets=[41866], start="2024-06-17T05:00:00",
                               stop="2024-06-17T05:01:00", model=str(tmp_path / "collapsed_cube.obj"),
                               attitude="fixed", rng=np.random.default_rng(4))
    obj = res.objects[0]
    assert obj.engine == "convex" and math.isnan(obj.expected_rel_error)         # concave: no error bound
    assert "WITHOUT shadows" in obj.table.meta["engine_note"]
    assert obj.model.endswith("collapsed_cube.obj") and np.all(np.isfinite(np.asarray(obj.table["Ihat"], float)))


def test_moon_and_shadow_flags_against_skyfield(station, catalog):
    """NOAA 18 leaves the Earth's shadow at ~05:09 UTC; GOES 18 is 8-9 deg from the Moon (2024-06-17)."""
    from skyfield.api import EarthSatellite, load, load_file, wgs84
    from lcsim_core.ephemeris import kernel_path

    res = night.simulate_night(catalog, station, targets=[28654, 51850], start="2024-06-17T05:05:00",
                               stop="2024-06-17T05:11:00", rng=np.random.default_rng(8))
    ts = load.timescale(builtin=True)
    eph = load_file(str(kernel_path()))
    site = wgs84.latlon(station.lat_deg, station.lon_deg, elevation_m=station.height_m)
    noaa, goes = res.objects
    for obj in (noaa, goes):
        tle = catalog.select([obj.satnum]).objects[0].tles[-1]
        sat = EarthSatellite(tle.line1, tle.line2, ts=ts)
        t = ts.from_astropy(obj.table["time"])
        obj.lit = sat.at(t).is_sunlit(eph)
        obj.alt = (sat - site).at(t).altaz()[0].degrees
        moon = (eph["earth"] + site).at(t).observe(eph["moon"])
        obj.sep = (sat - site).at(t).separation_from(moon).degrees
    flags = np.asarray(noaa.table["flags"])
    up = noaa.alt > station.constraints.min_elevation_deg + 0.5
    shadow, sun = up & ~noaa.lit, up & noaa.lit
    edge = np.convolve(noaa.lit.astype(int), [1, -1], "same") != 0                 # +-1 exposure of the exit
    edge |= np.roll(edge, 1) | np.roll(edge, -1)
    assert (shadow & ~edge).sum() >= 10 and (sun & ~edge).sum() >= 5
    assert np.all(flags[shadow & ~edge] & Flag.ECLIPSED)
    assert np.all(np.isnan(np.asarray(noaa.table["counts"], float)[shadow & ~edge]))
    assert np.all(flags[sun & ~edge] & (observe.FLAG_NOT_OBSERVABLE | Flag.ECLIPSED) == 0)
    g = np.asarray(goes.table["flags"])
    assert np.all(goes.sep < station.constraints.moon_exclusion_deg) and np.all(goes.alt > 30)
    assert np.all(g & Flag.MOON) and np.all(g & observe.FLAG_NOT_OBSERVABLE)
    assert np.all(np.isfinite(np.asarray(goes.table["Ihat"], float)))          # the model is there, not measured
    np.testing.assert_allclose(np.asarray(goes.table["moon_sep"]), goes.sep, atol=0.1)
