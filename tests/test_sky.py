"""Sky background against the thesis's stated behaviour and ranges, and against physical limits."""
import math

import numpy as np
import pytest

from lcsim_core import sky, starmap
from tests.test_ccd import pogs_like



def _typical_high_latitude_cell():
    """RA/Dec (rad) of the median-brightness map cell on the galactic latitude 75 deg ring (a random
    cell may hold a single bright star, which dominates a 1 deg^2 mean)."""
    from astropy.coordinates import SkyCoord
    import astropy.units as u
    c = SkyCoord(l=np.arange(0, 360, 5) * u.deg, b=np.full(72, 75.0) * u.deg, frame="galactic").icrs
    v = starmap.load().lookup(c.ra.rad, c.dec.rad)
    i = int(np.argsort(v)[v.size // 2])
    return float(c.ra.rad[i]), float(c.dec.rad[i])


HIGH_RA, HIGH_DEC = _typical_high_latitude_cell()


def dark_geometry(n=1, **kw):
    """Zenith line of sight, Sun 30 deg below the horizon, Moon below the horizon, line of sight at
    ecliptic latitude 60 deg / 120 deg from the Sun, at galactic latitude 75 deg."""
    g = dict(z_obs_rad=np.zeros(n), az_obs_rad=np.zeros(n), sun_zenith_rad=np.full(n, math.radians(120)),
             moon_zenith_rad=np.full(n, math.radians(120)), moon_az_rad=np.zeros(n), moon_phase_rad=np.zeros(n),
             moon_sep_rad=np.full(n, math.radians(120)), ecl_lat_rad=np.full(n, math.radians(60)),
             dlon_sun_rad=np.full(n, math.radians(120)), ra_rad=np.full(n, HIGH_RA), dec_rad=np.full(n, HIGH_DEC))
    g.update(kw)
    return sky.SkyGeometry(**g)


def test_mpsas_radiance_conversion_uses_the_steradian_and_I0():
    # 0 mag/arcsec^2 = I_0 per arcsec^2 = I_0 (648000/pi)^2 per sr (ERRATA 2.75)
    assert sky.mpsas_to_radiance(0.0) == pytest.approx(2.518021002e-8 * (648000 / math.pi) ** 2, rel=1e-9)
    m = np.array([14.0, 18.3, 22.0])
    np.testing.assert_allclose(sky.radiance_to_mpsas(sky.mpsas_to_radiance(m)), m, atol=1e-12)
    # S10: 10th magnitude per deg^2 = 27.78 mag/arcsec^2
    assert sky.s10_to_mpsas(1.0) == pytest.approx(10 + 2.5 * math.log10(3600 ** 2), abs=1e-12)


def test_dark_sky_zenith_is_near_22_mpsas():
    """Moonless, astronomical night, zenith at high ecliptic and galactic latitude, no light pollution:
    the natural sky (airglow + zodiacal + starlight) is ~22 mag/arcsec^2 (thesis 2.5.5.4)."""
    tel = pogs_like()
    b = sky.SkyModel(tel, zenith_mpsas=22.0, skip_fraction=0).rates(dark_geometry())
    assert set(b.terms) == {"airglow", "zodiacal", "starlight"}
    assert "moonlight" in b.skipped and "twilight" in b.skipped and "light_pollution" in b.skipped
    m = float(sky.counts_to_mpsas(b.total, tel)[0])
    assert 21.7 < m < 22.3
    # a light-polluted site is brighter by its excess
    b2 = sky.SkyModel(tel, zenith_mpsas=20.5, skip_fraction=0).rates(dark_geometry())
    assert float(sky.counts_to_mpsas(b2.total, tel)[0]) == pytest.approx(
        float(sky.radiance_to_mpsas(sky.mpsas_to_radiance(20.5) + sky.mpsas_to_radiance(m)
                                    - sky.mpsas_to_radiance(22.0))), abs=1e-6)


def test_twilight_follows_patat():
    gam = np.radians(np.linspace(95, 105, 21))
    total = sky.radiance_to_mpsas(sky.twilight_excess_radiance(gam) + sky.mpsas_to_radiance(22.0))
    g = np.degrees(gam) - 95
    np.testing.assert_allclose(total, 11.84 + 1.518 * g - 0.057 * g ** 2, atol=1e-9)   # thesis 2.85
    # the full model's zenith total in bright twilight is the Patat value (twilight dominates)
    tel = pogs_like()
    for gd in (95.0, 98.0, 100.0):
        b = sky.SkyModel(tel, 22.0).rates(dark_geometry(sun_zenith_rad=np.array([math.radians(gd)])))
        x = gd - 95
        assert float(sky.counts_to_mpsas(b.total, tel)[0]) == pytest.approx(11.84 + 1.518 * x - 0.057 * x * x,
                                                                            abs=0.05)
    # monotone fading, constant before 95 deg, gone after the fit's vertex (108.3 deg)
    tw = sky.twilight_excess_radiance(np.radians(np.linspace(90, 112, 200)))
    assert np.all(np.diff(tw) <= 0)
    assert tw[0] == sky.twilight_excess_radiance(math.radians(95.0))
    assert sky.twilight_excess_radiance(math.radians(108.5)) == 0.0


def test_moonlight_rises_with_phase_and_falls_with_separation():
    zo, daz, zm = math.radians(40), math.radians(20), math.radians(30)
    sep = math.radians(25)
    ph = np.radians([170, 120, 90, 60, 30, 0])
    f = sky.moonlight_spectral_radiance(zo, daz, zm, sep, ph)
    assert np.all(np.diff(f) > 0)
    # separation: lines of sight at the Moon's elevation, moving away in azimuth
    z_moon = math.radians(50)
    d = np.radians(np.linspace(5, 90, 30))
    cos_sep = np.cos(z_moon) ** 2 + np.sin(z_moon) ** 2 * np.cos(d)
    s = sky.moonlight_spectral_radiance(z_moon, d, z_moon, np.arccos(cos_sep), 0.0)
    assert np.all(np.diff(s) < 0)
    # new Moon: nothing; Moon below the horizon: nothing
    assert sky.moonlight_spectral_radiance(zo, daz, zm, sep, math.pi) == 0.0
    assert sky.moonlight_spectral_radiance(zo, daz, math.radians(91), sep, 0.0) == 0.0


def test_lunar_phase_factor_repaired_and_monotone():
    a = np.radians(np.arange(0, 181, 10))
    f = sky.lunar_phase_factor(a)
    assert f[12] == pytest.approx(0.027)                       # ERRATA 5.2.1
    assert np.all(np.diff(f) <= 0) and f[0] == 1.0


def test_daniels_table_repairs():
    # z_obs = 0: azimuth-independent; z_obs = 30, delta_az = 180 interpolated between 20 and 40 deg
    r = sky.daniels_rayleigh(0.0, np.radians([0, 45, 90, 135, 180]), math.radians(30))
    assert np.ptp(r) == 0.0
    assert sky.daniels_rayleigh(math.radians(30), math.pi, math.radians(60)) == pytest.approx(13.0)
    # table nodes are reproduced
    assert sky.daniels_rayleigh(math.radians(80), math.radians(180), math.radians(75)) == pytest.approx(75.0)


def test_zodiacal_light_shape():
    lon = np.radians([180, 150, 120, 90, 60, 30])
    z = sky.zodiacal_s10(0.0, lon)
    assert z[0] > z[1]                                          # Gegenschein
    assert np.all(np.diff(z[2:]) > 0)                            # brighter towards the Sun
    assert sky.zodiacal_s10(math.radians(80), math.pi) < sky.zodiacal_s10(0.0, math.pi)
    assert sky.zodiacal_s10(math.radians(70), 0.0) == pytest.approx(121.0)      # ERRATA 5.2.3 fill
    # nodes reproduced (log interpolation is exact at the nodes)
    assert sky.zodiacal_s10(math.radians(30), math.radians(45)) == pytest.approx(304.0, rel=1e-9)


def test_starlight_map_follows_the_milky_way():
    from astropy.coordinates import SkyCoord
    import astropy.units as u
    m = starmap.load()
    l = np.linspace(0, 359, 72)
    plane = SkyCoord(l=l * u.deg, b=np.zeros_like(l) * u.deg, frame="galactic").icrs
    high = SkyCoord(l=l * u.deg, b=np.full_like(l, 70.0) * u.deg, frame="galactic").icrs
    f_plane = m.lookup(plane.ra.rad, plane.dec.rad, faint_only=True)
    f_high = m.lookup(high.ra.rad, high.dec.rad, faint_only=True)
    assert np.median(f_plane) > 4 * np.median(f_high)
    # unresolved starlight at high latitude: the published dark-site budget has ~15 S10 (Leinert et al.
    # 1998 after Roach & Gordon 1973); within a factor 2
    assert 7.5 < np.median(f_high) < 30
    # bright layer = the catalogue's own flux, cell by cell (one cell recomputed independently)
    cat = starmap.load_catalog()
    sel = (cat["ra"] >= 100) & (cat["ra"] < 101) & (cat["dec"] >= 20) & (cat["dec"] < 21) & (cat["mag"] >= 6)
    area = (math.sin(math.radians(21)) - math.sin(math.radians(20))) * 180 / math.pi
    assert m.bright[110, 100] == pytest.approx(np.sum(10 ** (-0.4 * (cat["mag"][sel] - 10.0))) / area, rel=1e-5)


def test_table_2_3_ranges_at_pogs():
    """Per-term ranges in e-/pix per 10 s exposure over the POGS hemisphere (elevation >= 15 deg).

    Thesis Table 2.3 lists twilight 1e1-1e7, moonlight 0-1e5, airglow 1e3-1e4, zodiacal 1e2-1e4,
    light pollution 1e2-1e3, starlight 1e1-1e2. Twilight, moonlight and starlight land in those
    ranges here (starlight's low end, the galactic poles, is ~1 e-, tens of S10). Airglow, light pollution and zodiacal light come out 1-2 orders below: with the
    unit fixes of ERRATA 2.75/2.84 a 22 mag/arcsec^2 sky gives ~12 e-/pix in 10 s at POGS
    (0.076 m^2, 0.53 arcsec^2 pixels), so a 1e3-1e4 airglow would make the dark sky ~16 mag/arcsec^2,
    contradicting the thesis's own 22. Those terms are tested against the physical values instead.
    """
    from station_config import load_station
    st = load_station("POGS")
    az, el = np.meshgrid(np.radians(np.arange(0, 360, 15)), np.radians(np.arange(15, 91, 5)))
    az, el = az.ravel()[:, None], el.ravel()[:, None]

    def run(t):
        return sky.background_counts(st, [t], az, el, skip_fraction=0).counts(10.0)

    full_moon = run("2022-12-08T06:00:00")       # full Moon high over New Mexico
    dusk = run("2022-12-09T00:20:00")            # Sun 5.5 deg below the horizon
    dark = run("2022-12-23T07:00:00")            # new Moon, midnight
    assert 1e1 <= dusk["twilight"].min() and dusk["twilight"].max() <= 1e7 and dusk["twilight"].max() > 1e3
    assert 1e3 < full_moon["moonlight"].max() <= 1e5
    assert "moonlight" not in dark
    assert 0.3 < dark["starlight"].min() and 1e1 < dark["starlight"].max() < 1e2   # Milky Way reaches 1e1
    # physical ranges (see docstring): airglow 23 mag/arcsec^2 at zenith, x airmass up to ~3.9
    assert 4 < dark["airglow"].min() < 6 and dark["airglow"].max() < 25
    assert 1 < dark["light_pollution"].min() < dark["light_pollution"].max() < 12
    assert 2 < dark["zodiacal"].min() and dark["zodiacal"].max() < 1e2
    # ordering of Table 2.3 at night: moonlight (full) > airglow > starlight (median)
    assert np.median(full_moon["moonlight"]) > np.median(dark["airglow"]) > 0.3 * np.median(dark["starlight"])


def test_terms_switch_off_and_skips_are_reported_and_safe():
    tel = pogs_like()
    geo = dark_geometry(5, moon_zenith_rad=np.full(5, math.radians(60)), moon_phase_rad=np.full(5, math.radians(165)),
                        moon_sep_rad=np.full(5, math.radians(90)))
    model = sky.SkyModel(tel, 21.8, skip_fraction=0.05)
    full = model.rates(geo, skip_fraction=0)
    auto = model.rates(geo)
    assert "moonlight" in auto.skipped and "below" in auto.skipped["moonlight"]   # a thin crescent
    floor = tel.sensor_noise_var_e2 / tel.integration_time_s
    assert full.terms["moonlight"].max() > 0
    assert np.all(np.abs(full.total - auto.total) < 0.05 * floor)
    off = model.rates(geo, terms=("airglow",))
    assert set(off.terms) == {"airglow"} and off.skipped["zodiacal"] == "switched off"
    np.testing.assert_allclose(off.total, full.terms["airglow"])
    from lcsim_core.errors import InputError
    with pytest.raises(InputError):
        sky.SkyModel(tel, terms=("sunlight",))


def test_geometry_from_vectors_matches_astropy():
    """Ecliptic coordinates and RA/Dec of a line of sight against astropy's frames."""
    from astropy.coordinates import SkyCoord, GeocentricMeanEcliptic
    rng = np.random.default_rng(3)
    n = 20
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    m = np.repeat(np.eye(3)[None], n, axis=0)                    # ENU == GCRS axes for this check
    sun = np.tile([1.5e11, 0.0, 0.0], (n, 1))
    g = sky.geometry_from_vectors(v, m, sun)
    c = SkyCoord(x=v[:, 0], y=v[:, 1], z=v[:, 2], representation_type="cartesian", frame="icrs")
    np.testing.assert_allclose(g.dec_rad, c.spherical.lat.rad, atol=1e-12)
    e = SkyCoord(ra=c.spherical.lon, dec=c.spherical.lat, frame="icrs").transform_to(
        GeocentricMeanEcliptic(equinox="J2000"))
    # GCRS vs ICRS origin and frame bias: ~0.02 arcsec; the tables are on a 5-10 deg grid
    np.testing.assert_allclose(g.ecl_lat_rad, e.lat.rad, atol=2e-4)
