"""lcsim_core.ephemeris (spiceypy + DE421) against astropy (jplephem reading the same DE421
file) and skyfield."""
from __future__ import annotations

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import get_body, get_body_barycentric, solar_system_ephemeris

from lcsim_core import ephemeris as E
from lcsim_core import time as T
from lcsim_core.errors import InputError

from geometry_helpers import POGS
from geometry_helpers import angle_arcsec as _angle_arcsec


@pytest.fixture(scope="module")
def times():
    # a month at 6 h steps plus a night at 10 min: covers all lunar phases
    return T.as_time(np.concatenate([
        T.time_grid("2024-06-01", "2024-07-01", 6 * 3600).isot,
        T.time_grid("2024-06-17T02:00", "2024-06-17T12:00", 600).isot]))


@pytest.fixture(scope="module")
def de421():
    with solar_system_ephemeris.set(str(E.kernel_path())):
        yield


@pytest.mark.parametrize("body", ["sun", "moon"])
def test_geocentric_geometric_matches_de421(times, de421, body):
    mine = E.body_gcrs(body, times)
    ref = (get_body_barycentric(body, times) -
           get_body_barycentric("earth", times)).xyz.to_value(u.m).T
    assert mine.shape == (len(times), 3)
    assert np.abs(mine - ref).max() < 1.0  # metres; required 1 km
    assert np.allclose(E.sun_gcrs(times) if body == "sun" else E.moon_gcrs(times), mine)


def test_geocentric_matches_skyfield_de421(times):
    from skyfield.api import Loader
    load = Loader(str(E.kernel_path().parent))
    eph = load("de421.bsp")
    ts = load.timescale(builtin=True)
    tsf = ts.tt_jd(T.jd_tt(times))
    for name, body in (("SUN", "sun"), ("MOON", "moon")):
        ref = (eph[body] - eph["earth"]).at(tsf).position.m.T
        assert np.abs(E.body_gcrs(name, times) - ref).max() < 1.0


@pytest.mark.parametrize("body", ["sun", "moon"])
def test_apparent_topocentric_matches_astropy_get_body(times, de421, body):
    """LT+S from the station = astropy's get_body(body, t, location): astrometric light-time
    position plus annual and diurnal aberration, on GCRS axes. Required: 1 arcsec."""
    mine = E.body_gcrs(body, times, abcorr="LT+S", observer=POGS)
    ref = get_body(body, times, POGS).cartesian.xyz.to_value(u.m).T
    assert _angle_arcsec(mine, ref).max() < 0.05
    # the corrections matter: geometric differs by the ~20 arcsec aberration (Sun) and the
    # ~0.5-1 arcsec light-time + aberration (Moon)
    geo = E.body_gcrs(body, times, observer=POGS)
    assert _angle_arcsec(geo, ref).max() > (15.0 if body == "sun" else 0.3)
    # the topocentric geometric vector is the geocentric one minus the station
    from lcsim_core.frames import station_gcrs
    assert np.abs(geo - (E.body_gcrs(body, times) - station_gcrs(POGS, times))).max() < 1e-3


def test_geocentric_corrections_have_physical_size(times):
    # Light time alone moves the Sun only by its barycentric motion (~12 m/s over 499 s,
    # ~0.01 arcsec); stellar aberration adds v_earth/c = 29.8 km/s / c ~ 20.5 arcsec
    # (annual aberration constant 20.4955 arcsec; Earth's speed varies 29.3-30.3 km/s).
    g = E.sun_gcrs(times)
    lt = E.sun_gcrs(times, abcorr="LT")
    app = E.sun_gcrs(times, abcorr="LT+S")
    assert _angle_arcsec(g, lt).max() < 0.03
    ab = _angle_arcsec(lt, app)
    assert np.all((ab > 20.0) & (ab < 21.0))
    # Moon: SPICE's LT alone includes the Earth's 30 km/s barycentric motion over the 1.3 s
    # light time (~20 arcsec), which stellar aberration cancels; LT+S leaves the Moon's
    # geocentric motion, ~1 km/s x 1.28 s / 384,000 km ~ 0.7 arcsec.
    m_app = _angle_arcsec(E.moon_gcrs(times), E.moon_gcrs(times, abcorr="LT+S"))
    assert np.all((m_app > 0.5) & (m_app < 0.9))


def test_errors_are_clear():
    with pytest.raises(InputError, match="field 'name'.*PLUTO X"):
        E.body_gcrs("PLUTO X", "2024-06-17")
    with pytest.raises(InputError, match="outside the DE421"):
        E.sun_gcrs("2100-01-01")
    with pytest.raises(InputError, match="field 'abcorr'"):
        E.sun_gcrs("2024-06-17", abcorr="XYZ")
    assert E.sun_gcrs("2024-06-17").shape == (1, 3)
