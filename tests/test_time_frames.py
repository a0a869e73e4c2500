"""lcsim_core.time and lcsim_core.frames against astropy's frame graph and skyfield."""
from __future__ import annotations

import datetime as dt
import warnings

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import (GCRS, ITRS, TEME, AltAz, CartesianRepresentation,
                                 EarthLocation)
from astropy.time import Time
from astropy.utils import iers

from lcsim_core import frames as F
from lcsim_core import time as T
from lcsim_core.errors import InputError
from lcsim_core.orbit import Catalog, propagate
from lcsim_core.paths import TLE_DIR

from geometry_helpers import ARCSEC, POGS
from geometry_helpers import angle_arcsec as _angle_arcsec


# ---------------------------------------------------------------- time

def test_as_time_inputs():
    ref = Time("2024-06-17T03:00:00", scale="utc")
    assert abs((T.as_time("2024-06-17T03:00:00") - ref).to_value(u.s)) < 1e-9
    assert abs((T.as_time(dt.datetime(2024, 6, 17, 3)) - ref).to_value(u.s)) < 1e-9
    aware = dt.datetime(2024, 6, 17, 5, tzinfo=dt.timezone(dt.timedelta(hours=2)))
    assert abs((T.as_time(aware) - ref).to_value(u.s)) < 1e-9
    assert T.as_time(["2024-06-17", "2024-06-18"]).shape == (2,)
    assert T.as_time(ref) is ref
    with pytest.raises(InputError, match="field 'date': cannot read 'tomorrow'"):
        T.as_time("tomorrow", field="date")


def test_time_grid():
    g = T.time_grid("2024-06-17T00:00", "2024-06-17T12:00", 10)
    assert len(g) == 4321
    assert abs((g[-1] - Time("2024-06-17T12:00")).to_value(u.s)) < 1e-6
    assert np.allclose(np.diff((g - g[0]).to_value(u.s)), 10.0, atol=1e-6)
    assert len(T.time_grid("2024-06-17T00:00", "2024-06-17T00:00:25", 10)) == 3
    with pytest.raises(InputError, match="positive"):
        T.time_grid("2024-06-17", "2024-06-18", 0)
    with pytest.raises(InputError, match="before start"):
        T.time_grid("2024-06-18", "2024-06-17", 10)


def test_et_against_spice_reference():
    # ET of 2000-01-01T12:00:00 UTC is 64.183927 s in SPICE (NAIF Time tutorial). SPICE's
    # DELTET model of TDB-TT is a one-term approximation good to ~30 us; astropy/erfa use
    # the full series, so 5e-5 s is the honest tolerance.
    assert abs(T.et("2000-01-01T12:00:00") - 64.183927) < 5e-5
    assert abs(T.et(Time("2000-01-01T12:00:00", scale="tdb"))) < 1e-6
    # vectorized and consistent with TT - UTC over a day
    e = T.et(T.time_grid("2024-06-17", "2024-06-18", 3600))
    assert e.shape == (25,) and np.allclose(np.diff(e), 3600.0, atol=1e-5)


def test_jd_and_gmst():
    t = Time("2000-01-01T12:00:00", scale="ut1")
    assert T.jd_tt(Time("2000-01-01T12:00:00", scale="tt")) == 2451545.0
    # IAU 1982 GMST at J2000.0 UT1: 18h 41m 50.54841 s (Aoki et al. 1982 constant term)
    assert abs(T.gmst_rad(t, "IAU1982") - (67310.54841 / 86400 * 2 * np.pi)) < 1e-9
    # IAU 2006 GMST differs from 1982 by < 0.1 s of time near 2000
    assert abs(T.gmst_rad(t) - T.gmst_rad(t, "IAU1982")) < 0.1 / 86400 * 2 * np.pi
    # against skyfield's independent GMST 1982
    from skyfield.sgp4lib import theta_GMST1982
    tt = Time("2024-06-17T12:34:56", scale="utc")
    theta, _ = theta_GMST1982(tt.ut1.jd1, tt.ut1.jd2)
    assert abs(np.angle(np.exp(1j * (theta - T.gmst_rad(tt, "IAU1982"))))) < 1e-10
    with pytest.raises(InputError, match="GMST model"):
        T.gmst_rad(t, "bogus")


def test_check_eop_warns_once_past_table_and_astropy_stays_offline():
    assert iers.conf.auto_download is False
    T._warned.clear()
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        assert T.check_eop(T.time_grid("2024-06-17", "2024-06-18", 3600)) is False
        t_late = T.time_grid("2030-01-01", "2030-01-02", 3600)
        # frames and time conversions past the table work and only warn through check_eop
        m = F.teme_to_gcrs_matrix(t_late)
        F.gcrs_to_itrs_matrix(t_late)
        T.et(t_late)
        assert T.check_eop(t_late) is True
    msgs = [str(w.message) for w in rec]
    assert np.all(np.isfinite(m))
    assert len(msgs) == 1, msgs
    assert issubclass(rec[0].category, T.EOPWarning)
    assert "\n" not in msgs[0]
    assert "past the bundled IERS table" in msgs[0] and "arcsec" in msgs[0] and " m " in msgs[0]
    T._warned.clear()


# ---------------------------------------------------------------- frames vs astropy graph

@pytest.fixture(scope="module")
def times():
    return T.time_grid("2024-06-17T00:00", "2024-06-18T00:00", 1800)


def test_teme_to_gcrs_matches_astropy_graph(times, rng):
    r = rng.normal(size=(len(times), 3)) * 2e7
    ref = TEME(CartesianRepresentation(r.T * u.m), obstime=times).transform_to(
        GCRS(obstime=times)).cartesian.xyz.to_value(u.m).T
    assert np.abs(F.teme_to_gcrs(r, times) - ref).max() < 1e-6  # metres at 2e7 m
    m = F.teme_to_gcrs_matrix(times)
    assert np.allclose(m @ np.swapaxes(m, 1, 2), np.eye(3), atol=1e-14)
    # many objects at once: (k, n, 3)
    rk = np.stack([r, 2 * r])
    assert np.allclose(F.teme_to_gcrs(rk, times)[1], 2 * F.teme_to_gcrs(r, times), atol=1e-6)


def test_itrs_gcrs_and_station_match_astropy(times, rng):
    r = rng.normal(size=(len(times), 3)) * 1e7
    ref = GCRS(CartesianRepresentation(r.T * u.m), obstime=times).transform_to(
        ITRS(obstime=times)).cartesian.xyz.to_value(u.m).T
    assert np.abs(F.apply_matrix(F.gcrs_to_itrs_matrix(times), r) - ref).max() < 1e-6
    st_ref = POGS.get_gcrs_posvel(times)[0].xyz.to_value(u.m).T
    assert np.abs(F.station_gcrs(POGS, times) - st_ref).max() < 1e-6


def test_enu_is_geodetic_and_orthonormal():
    lat, lon = POGS.lat.to_value(u.rad), POGS.lon.to_value(u.rad)
    e = F.enu_matrix(lat, lon)
    assert np.allclose(e @ e.T, np.eye(3), atol=1e-15) and np.isclose(np.linalg.det(e), 1.0)
    # Up is the ellipsoid normal: the direction in which the geodetic height grows
    hi = EarthLocation.from_geodetic(POGS.lon, POGS.lat, POGS.height + 1000 * u.m)
    up = np.array([(hi.x - POGS.x).to_value(u.m), (hi.y - POGS.y).to_value(u.m),
                   (hi.z - POGS.z).to_value(u.m)]) / 1000.0
    assert np.allclose(e[2], up, atol=1e-9)
    # North points to increasing latitude
    no = EarthLocation.from_geodetic(POGS.lon, POGS.lat + 1e-4 * u.deg, POGS.height)
    dn = F.station_itrs(no) - F.station_itrs(POGS)
    assert np.allclose(e[1], dn / np.linalg.norm(dn), atol=1e-6)


def test_topocentric_matches_astropy_altaz(times, rng):
    r = rng.normal(size=(len(times), 3)) * 1e7 + F.station_gcrs(POGS, times) * 2
    tp = F.topocentric(r, times, POGS)
    rel_itrs = F.apply_matrix(F.gcrs_to_itrs_matrix(times), r) - F.station_itrs(POGS)
    aa = ITRS(CartesianRepresentation(rel_itrs.T * u.m), obstime=times,
              location=POGS).transform_to(AltAz(obstime=times, location=POGS))
    assert np.abs(aa.alt.rad - tp.el_rad).max() < 1e-6 * ARCSEC
    daz = np.angle(np.exp(1j * (aa.az.rad - tp.az_rad)))
    assert np.abs(daz * np.cos(tp.el_rad)).max() < 1e-6 * ARCSEC
    assert np.allclose(aa.distance.to_value(u.m), tp.range_m, rtol=1e-12)
    # RA/Dec are the GCRS-axes direction of the station-to-object vector
    los = np.stack([np.cos(tp.dec_rad) * np.cos(tp.ra_rad), np.cos(tp.dec_rad) *
                    np.sin(tp.ra_rad), np.sin(tp.dec_rad)], -1)
    assert _angle_arcsec(los, r - F.station_gcrs(POGS, times)).max() < 1e-6
    assert np.all((tp.az_rad >= 0) & (tp.az_rad < 2 * np.pi))


def test_azimuth_convention_north_clockwise():
    t = Time(["2024-06-17T00:00:00"])
    enu = F.enu_matrix(POGS.lat.to_value(u.rad), POGS.lon.to_value(u.rad))
    st = F.station_itrs(POGS)
    m = F.itrs_to_gcrs_matrix(t)
    for d_enu, az, el in [((0, 1, 0), 0, 0), ((1, 0, 0), 90, 0), ((0, -1, 0), 180, 0),
                          ((-1, 0, 1), 270, 45)]:
        target_itrs = st + 1e6 * enu.T @ np.array(d_enu, float)
        tp = F.topocentric(F.apply_matrix(m, target_itrs), t, POGS)
        assert np.degrees(tp.az_rad[0]) == pytest.approx(az, abs=1e-9)
        assert np.degrees(tp.el_rad[0]) == pytest.approx(el, abs=1e-9)


# ---------------------------------------------------------------- satellites vs skyfield

def _skyfield_timescale_with_astropy_eop():
    """A skyfield Timescale built from the very IERS table astropy uses (UT1-UTC and polar
    motion), so both sides share Earth-orientation data."""
    from skyfield.data import iers as sfiers
    from skyfield.timelib import Timescale
    tab = iers.earth_orientation_table.get()
    mjd = np.asarray(tab["MJD"].value, float)
    dut1 = np.asarray(tab["UT1_UTC"].to_value(u.s), float)
    tt, delta_t, leap_dates, leap_offsets = sfiers.build_timescale_arrays(mjd, dut1)
    ts = Timescale((tt, delta_t), leap_dates, leap_offsets)
    sfiers.install_polar_motion_table(ts, {
        "utc_mjd": mjd, "x_arcseconds": np.asarray(tab["PM_x"].to_value(u.arcsec)),
        "y_arcseconds": np.asarray(tab["PM_y"].to_value(u.arcsec))})
    return ts


def _skyfield_enu(sat, topos, tsf):
    alt, az, dist = (sat - topos).at(tsf).altaz()
    ca = np.cos(alt.radians)
    return np.stack([ca * np.sin(az.radians), ca * np.cos(az.radians),
                     np.sin(alt.radians)], -1), dist.m


def test_bundled_tles_azel_match_skyfield_at_pogs():
    """24 h at 60 s, every bundled TLE: geometric topocentric directions agree with skyfield's
    ``(sat - topos).at(t).altaz()`` to < 0.01 arcsec (required: 1 arcsec GEO/HEO, 5 arcsec
    LEO) once skyfield uses the same IERS table (UT1-UTC and polar motion).

    Explained residual: skyfield's default builtin timescale has no polar motion; then the
    satellite's Earth-fixed position is rotated by the pole offset (~0.2-0.4 arcsec) while
    the station is not, giving ~4 arcsec for LEO and ~0.3-0.5 arcsec for GEO/HEO (checked
    below). The remaining mas-level differences are precession-nutation implementations
    (skyfield's equinox-based IAU 2000A vs erfa's CIO-based IAU 2006/2000A)."""
    from skyfield.api import EarthSatellite, load, wgs84
    cat = Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle")
    t = T.time_grid("2024-06-17T12:00", "2024-06-18T12:00", 60)
    states = propagate(cat, t)
    assert not states.error.any()
    tp = F.topocentric(states.r_gcrs_m, t, POGS)

    ts = _skyfield_timescale_with_astropy_eop()
    secs = np.arange(len(t)) * 60.0
    tsf = ts.utc(2024, 6, 17, 12, 0, secs)
    topos = wgs84.latlon(32.900, -105.533, elevation_m=2225.0)
    kinds = {"LEO": 0, "GEO": 0, "HEO": 0}
    for j, obj in enumerate(cat.objects):
        x = obj.tles[0]
        enu, dist = _skyfield_enu(EarthSatellite(x.line1, x.line2, x.name, ts), topos, tsf)
        err = _angle_arcsec(enu, tp.los_enu[j]).max()
        kind = ("LEO" if x.mean_motion_rev_day > 11 else
                "HEO" if x.eccentricity > 0.3 else "GEO")
        kinds[kind] += 1
        assert err < {"LEO": 5.0, "GEO": 1.0, "HEO": 1.0}[kind]
        assert err < 0.01, (obj.name, err)
        assert np.abs(dist - tp.range_m[j]).max() < 0.01  # metres
    assert kinds["LEO"] >= 5 and kinds["GEO"] >= 5 and kinds["HEO"] == 2

    # The residual without shared polar motion is the pole offset (explanation above).
    tsb = load.timescale(builtin=True)
    tbf = tsb.utc(2024, 6, 17, 12, 0, secs)
    leo = cat.objects[0].tles[0]
    enu, _ = _skyfield_enu(EarthSatellite(leo.line1, leo.line2, leo.name, tsb), topos, tbf)
    no_pm = _angle_arcsec(enu, tp.los_enu[0]).max()
    assert 1.0 < no_pm < 10.0


def test_eop_cache_gives_astropy_own_table(tmp_path, monkeypatch):
    """The parsed-IERS cache (lcsim_core.time.load_eop_table) against astropy's own reading of the
    bundled files: the cached table is written on first use and, loaded again, equals a fresh parse
    column by column; a damaged cache file falls back to the parse."""
    import subprocess
    import sys

    import numpy as np
    from astropy.utils import iers

    env = {**__import__("os").environ, "LCSIM_CACHE": str(tmp_path)}
    code = ("from lcsim_core import time as T; from astropy.utils import iers; import numpy as np; "
            "t = T.load_eop_table(); print(len(t), float(np.nansum(t['UT1_UTC'].value)))")
    first = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    files = list(tmp_path.glob("iers_auto_*.pickle"))
    assert len(files) == 1
    second = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert first.stdout == second.stdout                        # from the cache the same values
    import pickle
    cached = pickle.loads(files[0].read_bytes())
    fresh = iers.IERS_Auto.read()                               # astropy's parse, independent of the cache
    assert cached.colnames == fresh.colnames and len(cached) == len(fresh)
    for c in fresh.colnames:
        a, b = np.asarray(getattr(fresh[c], "value", fresh[c])), np.asarray(getattr(cached[c], "value", cached[c]))
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), c
    files[0].write_bytes(b"not a pickle")
    third = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert third.stdout == first.stdout


def test_et_of_many_times_matches_astropy_tdb_everywhere():
    """lcsim_core.time.et interpolates TDB - TT between nodes for long increasing grids: against astropy's
    TDB at every one of a night's 10 s exposures (and an irregular grid), within 1 us (float64 rounding
    of ~9e8 s is 1e-7 s); short or unordered inputs take astropy's path unchanged."""
    import numpy as np
    from astropy import units as u
    from astropy.time import Time

    from lcsim_core import time as T

    rng = np.random.default_rng(4)
    for dt in (np.full(5000, 10.0), rng.uniform(1, 600, 3000)):
        t = Time("2026-12-14T00:54:47", scale="utc") + np.cumsum(dt) * u.s
        ref = Time(t.jd1, t.jd2, format="jd", scale="utc").tdb
        want = ((ref.jd1 - T.J2000_JD) + ref.jd2) * 86400.0
        assert np.max(np.abs(T.et(t) - want)) < 1e-6
    short = Time("2026-12-14T00:00:00") + np.arange(10) * u.min
    tdb = short.tdb
    assert np.array_equal(T.et(short), ((tdb.jd1 - T.J2000_JD) + tdb.jd2) * 86400.0)
