"""Night planning: coming night, Hermite nodes, windows against skyfield, reasons, SNR hook."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import astropy.units as u
from astropy.coordinates import AltAz, get_body
from astropy.time import Time

from lcsim_core import constraints as C
from lcsim_core.errors import InputError
from lcsim_core.orbit import Catalog
from lcsim_core.paths import TLE_DIR
from lcsim_core.plan import coming_night, plan_night
from lcsim_core.time import time_grid
from station_config import load_station, preset_dir
from station_config.loader import parse_station

TLE_FILE = TLE_DIR / "celestrak-weather-2024-06-17.tle"


@pytest.fixture(scope="module")
def pogs():
    return load_station("pogs")


@pytest.fixture(scope="module")
def catalog():
    return Catalog.from_file(TLE_FILE)


def _tle_checksum(line: str) -> str:
    return str(sum(int(c) if c.isdigit() else (1 if c == "-" else 0) for c in line[:68]) % 10)


def test_coming_night_edges(pogs):
    start, stop = coming_night(pogs, "2024-06-17T00:00:00", -12.0)
    # June at 33 N: astronomical-ish darkness (-12) starts ~03:16 UTC and lasts ~7.5 h
    assert 3.0 < (start.utc.mjd % 1) * 24 < 3.6 and 7.0 < (stop - start).to_value("h") < 8.0
    alt = np.degrees(C.sun_altitude_rad(time_grid(start - 1 * u.s, start, 1.0), pogs))
    assert alt[0] > -12.0 >= alt[-1]
    # independent: astropy's Sun altitude at the edges is -12 deg to within the 1 s refinement
    for t in (start, stop):
        a = get_body("sun", t, pogs.location).transform_to(AltAz(obstime=t, location=pogs.location, pressure=0 * u.hPa))
        assert a.alt.deg == pytest.approx(-12.0, abs=0.01)
    # already dark at the given time: the night starts there
    inside = start + 2 * u.h
    s2, e2 = coming_night(pogs, inside, -12.0)
    assert abs((s2 - inside).to_value("s")) < 1e-3 and abs((e2 - stop).to_value("s")) < 2.0
    # no darkness: midsummer above the Arctic circle
    arctic = parse_station((preset_dir() / "pogs.toml").read_text().replace("latitude_deg = 32.900", "latitude_deg = 78.0"))
    with pytest.raises(InputError, match="no darkness"):
        coming_night(arctic, "2024-06-17T00:00:00", -12.0)


def test_batches_do_not_change_the_plan(pogs, catalog):
    kw = dict(start="2024-06-17T04:00:00", stop="2024-06-17T06:00:00", step_s=30.0)
    one = plan_night(catalog, pogs, **kw)
    many = plan_night(catalog, pogs, chunk=5, **kw)
    np.testing.assert_array_equal(one.observable, many.observable)
    np.testing.assert_allclose(one.elevation_deg, many.elevation_deg, rtol=0, atol=1e-9)  # einsum order
    assert list(one.objects["reason"]) == list(many.objects["reason"]) and len(one.windows) == len(many.windows)


def test_windows_agree_with_skyfield(pogs, catalog):
    """Observable samples against an independent skyfield computation (topocentric altitude,
    is_sunlit with DE421, Moon separation, Sun altitude). Differences are allowed only within
    two samples of a transition (skyfield's is_sunlit is the line to the Sun's centre, ours is
    any part of the disk: the penumbra lasts ~10 s in LEO)."""
    from skyfield.api import EarthSatellite, load, wgs84
    import skyfield_data
    plan = plan_night(catalog, pogs, start="2024-06-17T03:20:00", stop="2024-06-17T09:00:00", step_s=20.0)
    ts = load.timescale()
    eph = load(str(Path(skyfield_data.__file__).parent / "data" / "de421.bsp"))
    jd = plan.times.utc.jd1 + plan.times.utc.jd2
    t = ts.utc(2024, 6, 17, 0, 0, (jd - 2460478.5) * 86400.0)
    topos = wgs84.latlon(pogs.lat_deg, pogs.lon_deg, pogs.height_m)
    obs = eph["earth"] + topos
    dark = obs.at(t).observe(eph["sun"]).apparent().altaz()[0].degrees <= -12.0
    moon = obs.at(t).observe(eph["moon"]).apparent()
    total = 0
    for j, o in enumerate(catalog):
        sat = EarthSatellite(o.tles[0].line1, o.tles[0].line2, ts=ts)
        topo = (sat - topos).at(t)
        ref = ((topo.altaz()[0].degrees > 15.0) & dark & sat.at(t).is_sunlit(eph)
               & (topo.separation_from(moon).degrees > 30.0))
        diff = np.nonzero(ref != plan.observable[j])[0]
        edges = np.nonzero(np.diff(ref.astype(int)))[0]
        for i in diff:
            assert edges.size and np.min(np.abs(edges - i)) <= 2, (o.name, i)
        total += ref.sum()
    assert total > 1000          # the scene has plenty of observable samples


def test_reasons(pogs, catalog):
    sub = catalog.select([28912, 33591])            # METEOSAT-9 (below the horizon), NOAA 19 (LEO)
    plan = plan_night(sub, pogs, start="2024-06-17T04:00:00", stop="2024-06-17T06:00:00", step_s=30.0)
    r = dict(zip(plan.objects["satnum"], plan.objects["reason"]))
    assert r[28912].startswith("never above elevation limit (15 deg)")
    assert r[33591] == "observable" and plan.objects["n_windows"][1] >= 1
    # daytime only
    day = plan_night(sub, pogs, start="2024-06-17T18:00:00", stop="2024-06-17T19:00:00", step_s=60.0)
    assert all(x.startswith("never during darkness") for x in day.objects["reason"])
    assert len(day.windows) == 0
    # a station that excludes the whole sky around the Moon
    moony = parse_station((preset_dir() / "pogs.toml").read_text().replace("moon_exclusion_deg = 30.0",
                                                                           "moon_exclusion_deg = 180.0"))
    geo = catalog.select([41866])
    m = plan_night(geo, moony, start="2024-06-17T04:00:00", stop="2024-06-17T05:00:00", step_s=60.0)
    assert m.objects["reason"][0].startswith("always too close to the Moon")
    # stale elements: excluded when a limit is given, flagged otherwise
    old = plan_night(geo, pogs, start="2026-12-14T03:00:00", stop="2026-12-14T04:00:00", step_s=60.0)
    assert old.objects["stale"][0] and old.objects["reason"][0] == "observable" and any("days old" in w for w in old.warnings)
    ex = plan_night(geo, pogs, start="2026-12-14T03:00:00", stop="2026-12-14T04:00:00", step_s=60.0,
                    max_element_age_days=30)
    assert ex.objects["reason"][0].startswith("stale elements") and len(ex.windows) == 0


def test_earth_shadow_and_sgp4_error_reasons(pogs):
    # a decaying object (high drag, 16.2 rev/day): SGP4 fails within days of its epoch
    l1 = "1 99999U 24001A   24169.50000000  .01000000  00000+0  50000-2 0  999"
    l2 = "2 99999  51.6000 100.0000 0005000  90.0000 270.0000 16.20000000 1000"
    cat = Catalog.from_text(f"DECAYING\n{l1}{_tle_checksum(l1)}\n{l2}{_tle_checksum(l2)}\n")
    plan = plan_night(cat, pogs, start="2024-06-27T04:00:00", stop="2024-06-27T06:00:00", step_s=60.0)
    assert plan.objects["reason"][0].startswith("SGP4 error 1 during darkness")
    # December at POGS: sun-synchronous NOAA 18 passes only in the Earth's shadow around midnight
    noaa = Catalog.from_file(TLE_FILE).select([28654])
    s = plan_night(noaa, pogs, start="2026-12-14T05:00:00", stop="2026-12-14T09:00:00", step_s=30.0)
    assert s.objects["reason"][0] == "always in Earth shadow while above the limit in darkness"


def test_window_statistics_and_snr_hook(pogs, catalog):
    geo = catalog.select([41866, 43013])             # GOES 16 (GEO), NOAA 20 (LEO)
    kw = dict(start="2024-06-17T04:00:00", stop="2024-06-17T09:30:00", step_s=20.0)
    plan = plan_night(geo, pogs, **kw)
    w = plan.windows
    assert len(w) >= 2 and set(w["snr"]) == {"not evaluated"} and not plan.snr_evaluated
    for row in w:
        j = plan.satnums.index(row["satnum"])
        i0 = int(round((row["start"] - plan.times[0]).to_value("s") / 20.0))
        i1 = int(round((row["end"] - plan.times[0]).to_value("s") / 20.0))
        assert plan.observable[j, i0:i1 + 1].all()
        assert (i0 == 0 or not plan.observable[j, i0 - 1]) and (i1 == len(plan.times) - 1 or not plan.observable[j, i1 + 1])
        assert row["peak_elevation_deg"] == pytest.approx(np.nanmax(plan.elevation_deg[j, i0:i1 + 1]))
        assert row["duration_s"] == pytest.approx((i1 - i0) * 20.0)
        assert row["min_moon_sep_deg"] > 30.0 and 0.0 < row["sunlit_fraction"] <= 1.0
    # the hook: a model that fails everything leaves no window and says why; one that passes
    # everything keeps the geometric windows and marks them passed
    calls = []

    def fails(objects, times, geometry):
        calls.append((len(objects), geometry.el_rad.shape))
        return np.zeros(geometry.el_rad.shape)

    none = plan_night(geo, pogs, snr_fn=fails, **kw)
    assert calls == [(2, (2, len(plan.times)))]
    assert len(none.windows) == 0 and all(r.startswith("below the SNR limit") for r in none.objects["reason"])
    ok = plan_night(geo, pogs, snr_fn=lambda o, t, g: np.full(g.el_rad.shape, 1e3), **kw)
    np.testing.assert_array_equal(ok.observable, plan.observable)
    assert set(ok.windows["snr"]) == {"passed"}


def test_bad_inputs(pogs, catalog):
    with pytest.raises(InputError, match="step"):
        plan_night(catalog, pogs, start="2024-06-17T04:00:00", stop="2024-06-17T05:00:00", step_s=0)
    with pytest.raises(InputError, match="stop together with start"):
        plan_night(catalog, pogs, stop="2024-06-17T05:00:00")
    with pytest.raises(InputError, match="TLE file not found"):
        plan_night("/nonexistent.tle", pogs, start="2024-06-17T04:00:00")


def _at_latitude(lat_deg: float, extra: str = ""):
    text = (preset_dir() / "pogs.toml").read_text().replace("latitude_deg = 32.900", f"latitude_deg = {lat_deg}")
    return parse_station(text.replace("sun_altitude_max_deg = -12.0", extra) if extra else text)


@pytest.mark.parametrize("lat, day", [(32.9, "2024-06-17"), (65.0, "2024-03-20"), (78.0, "2024-12-21")])
def test_coming_night_from_any_time_of_day(lat, day):
    """From every third hour of a day: the night returned starts at the given time if it is dark
    then, else at the first dark second after it (the Sun's altitude crosses the limit there);
    it ends at the last dark second. 78 N at the December solstice: the Sun peaks at -11.4 deg,
    so the nights are ~22 h long with a short break around local noon."""
    st = _at_latitude(lat)
    for h in range(0, 24, 3):
        t0 = Time(day) + h * u.h
        start, stop = coming_night(st, t0, -12.0)
        alt = np.degrees(C.sun_altitude_rad(Time([start - 1 * u.s, start, stop, stop + 1 * u.s]), st))
        assert (start - t0).to_value("s") >= -1e-6 and (start - t0).to_value("h") < 24.0
        assert alt[1] <= -12.0 and alt[2] <= -12.0 and alt[3] > -12.0
        assert abs((start - t0).to_value("s")) < 1e-6 or alt[0] > -12.0
        assert 0.5 < (stop - start).to_value("h") < 24.0


def test_no_darkness_at_65_north_in_summer_is_a_clear_error():
    north = _at_latitude(65.0)
    cat = Catalog.from_file(TLE_FILE).select([41866])
    with pytest.raises(InputError, match=r"field 'date': no darkness \(Sun at or below -12 deg\) .* within 36 h"):
        plan_night(cat, north, start="2024-06-21T00:00:00")
    # the Sun dips only to -1.6 deg there (90 - 65 - 23.44): a -1 deg limit finds a short "night"
    start, stop = coming_night(north, "2024-06-21T00:00:00", -1.0)
    assert 0.0 < (stop - start).to_value("h") < 4.0
    with pytest.raises(InputError, match="no darkness"):
        coming_night(north, "2024-06-21T00:00:00", -2.0)


def test_plan_uses_the_station_darkness_limit_by_default(catalog):
    st18 = _at_latitude(32.9, "sun_altitude_max_deg = -18.0")
    geo = catalog.select([41866])
    plan = plan_night(geo, st18, start="2024-06-17T00:00:00", step_s=60.0)      # the coming night
    assert plan.sun_alt_max_deg == -18.0
    alt = np.degrees(C.sun_altitude_rad(plan.times, st18))
    np.testing.assert_array_equal(plan.dark, alt <= -18.0)
    assert plan.dark.all() and alt[0] == pytest.approx(-18.0, abs=0.01)          # night edges at -18
    assert plan_night(geo, st18, start="2024-06-17T04:00:00", stop="2024-06-17T05:00:00", step_s=60.0,
                      sun_alt_max_deg=-12.0).sun_alt_max_deg == -12.0
