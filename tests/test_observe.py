"""Stamp-mode measurements: Monte Carlo scatter and bias against the SNR formula (thesis 2.70-2.71 fixed)."""
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from lcsim_core import observe, spectra, units
from lcsim_core.station import Telescope
from lcsim_core.constants import SOLAR_CONSTANT_W_M2, VEGA_ZERO_POINT_W_M2
from tests.test_ccd import pogs_like

N = 10_000


def _counts_for_snr(tel, target, bg):
    z = (np.zeros(1), np.zeros(1))
    rng = np.random.default_rng(0)
    return brentq(lambda c: observe.measure(np.array([c]), bg, tel, rng, offsets_pix=z).snr[0] - target, 1.0, 1e9)


@pytest.mark.parametrize("target", [3, 10, 30, 100, 300, 1000])
def test_scatter_matches_formula_and_mean_is_unbiased(target, rng):
    # unsaturated sensor (deep well, 32-bit ADC) so the formula's regime holds up to SNR 1000
    tel = pogs_like(full_well_e=1e9, adc_bits=32)
    bg = 12.0                                                      # e-/pix per exposure (dark sky, POGS)
    c = _counts_for_snr(tel, target, bg)
    off = (np.zeros(N), np.zeros(N))
    m = observe.measure(np.full(N, c), bg, tel, rng, offsets_pix=off)
    assert m.snr[0] == pytest.approx(target, rel=1e-9)
    sigma = m.sigma_e[0]
    assert sigma == pytest.approx(c / target, rel=1e-9)             # formula sigma of the total counts
    assert np.std(m.counts_e, ddof=1) == pytest.approx(sigma, rel=0.03)
    # bias: 0.3 % where the test can resolve it (sigma of the mean < 0.1 %), else 4 sigma of the mean
    tol = max(0.003 * c, 4 * sigma / math.sqrt(N)) if target < 10 else 0.003 * c
    assert abs(np.mean(m.counts_e) - c) < tol


def test_random_centroids_normalised_residuals(rng):
    tel = pogs_like()
    c = np.full(N, 5000.0)
    m = observe.measure(c, 30.0, tel, rng)
    z = (m.counts_e - c) / m.sigma_e
    assert np.std(z) == pytest.approx(1.0, rel=0.03)
    assert abs(np.mean(z)) < 4 / math.sqrt(N)
    assert np.all((m.aperture_fraction > 0.85) & (m.aperture_fraction < 0.97))


def test_light_curve_recovers_irradiance_and_magnitude(rng):
    tel = pogs_like()
    mag = np.linspace(12.5, 15.5, 2000)            # brighter than ~11.5 saturates POGS in 10 s
    irr = VEGA_ZERO_POINT_W_M2 * 10 ** (-0.4 * mag)
    lc = observe.simulate_light_curve(irr, tel, rng, background_e_per_pix_s=2.0, airmass=1.5)
    ok = lc.flags == 0
    assert ok.mean() > 0.99
    # irradiance is extinction-corrected: unbiased relative to the input
    rel = (lc.irradiance_W_m2[ok] - irr[ok]) / irr[ok]
    assert abs(np.mean(rel)) < 4 * np.std(rel) / math.sqrt(ok.sum())
    assert np.median(np.abs(lc.magnitude[ok] - mag[ok])) < 0.01
    # counts include extinction: fewer than outside the atmosphere
    assert np.all(lc.mean_counts_e < irr * tel.sint(0.0) * tel.integration_time_s)
    from astropy.time import Time
    import astropy.units as u
    tab = lc.to_table(Time("2024-01-01T00:00:00") + np.arange(mag.size) * 10 * u.s, station="TEST")
    assert tab["irradiance"].unit == u.W / u.m ** 2 and tab.meta["station"] == "TEST" and len(tab) == mag.size


def test_flags_and_invalid_points(rng):
    tel = pogs_like()
    irr = np.array([1e-14, 1e-20, 1e-9, 1e-14])
    valid = np.array([True, True, True, False])
    lc = observe.simulate_light_curve(irr, tel, rng, background_e_per_pix_s=2.0, snr_limit=3.0, valid=valid)
    assert lc.flags[0] == 0
    assert lc.flags[1] & observe.FLAG_LOW_SNR
    assert lc.flags[2] & observe.FLAG_SATURATED                 # 1e-9 W/m^2 is about magnitude 3.5
    assert lc.flags[3] == observe.FLAG_NOT_OBSERVABLE and np.isnan(lc.counts_e[3])


def test_expected_snr_matches_measure_for_a_centred_source(rng):
    tel = pogs_like()
    irr = np.array([3e-16, 3e-15, 3e-14])
    s = observe.expected_snr(irr, tel, 1.5, airmass=1.2)
    c = irr * tel.sint_fast(np.full(3, 1.2)) * tel.integration_time_s
    m = observe.measure(c, 1.5 * tel.integration_time_s, tel, rng, offsets_pix=(np.zeros(3), np.zeros(3)))
    np.testing.assert_allclose(s, m.snr, rtol=1e-12)
    assert np.all(np.diff(s) > 0)


def test_bad_inputs_raise():
    from lcsim_core.errors import InputError
    tel = pogs_like()
    with pytest.raises(InputError):
        observe.measure(np.array([-1.0]), 1.0, tel, np.random.default_rng(0))
    with pytest.raises(InputError):
        observe.measure(np.array([1.0]), 1.0, tel, np.random.default_rng(0), aperture_radius_fwhm=0)


def test_lambert_sphere_matches_a_facet_integration():
    """The diffuse-sphere phase law against a direct sum over the sphere's surface elements
    (Lambertian BRDF rho/pi, irradiance rho/pi E cos(i) cos(o) dA / d^2)."""
    R, rho, d = 1.3, 0.25, 4.0e7
    nth, nph = 800, 1600
    th = (np.arange(nth) + 0.5) * np.pi / nth
    ph = (np.arange(nph) + 0.5) * 2 * np.pi / nph
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    n = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1)
    dA = R * R * np.sin(TH) * (np.pi / nth) * (2 * np.pi / nph)
    for phase_deg in (0.0, 35.0, 90.0, 150.0):
        a = math.radians(phase_deg)
        s = np.array([1.0, 0.0, 0.0])
        o = np.array([math.cos(a), math.sin(a), 0.0])
        ref = SOLAR_CONSTANT_W_M2 * rho / np.pi * np.sum(np.clip(n @ s, 0, None) * np.clip(n @ o, 0, None) * dA) / d ** 2
        got = observe.lambert_sphere_irradiance(np.zeros(3), s * 1.496e11, o * d, rho * math.pi * R * R)
        assert got == pytest.approx(ref, rel=2e-3)
        # the solar irradiance at the object's own distance from the Sun (1 AU here; inverse square)
        far = observe.lambert_sphere_irradiance(np.zeros(3), s * 1.01 * units.AU_M, o * d, rho * math.pi * R * R)
        assert far == pytest.approx(ref / 1.01 ** 2, rel=2e-3)


def test_airy_psf_stamp_mode_is_unbiased(rng):
    tel = pogs_like(seeing_fwhm_arcsec=0.01)                  # diffraction-limited telescope
    c = np.full(4000, 2e4)
    m = observe.measure(c, 5.0, tel, rng, psf="airy", aperture_radius_fwhm=3.0)
    z = (m.counts_e - c) / m.sigma_e
    assert abs(np.mean(z)) < 4 / math.sqrt(c.size) and np.std(z) == pytest.approx(1.0, rel=0.05)


def test_snr_hook_in_the_constraints():
    """make_snr_fn plugs into constraints.evaluate: SNR evaluated, GEO objects of 1 m^2 albedo-area have
    the SNR of expected_snr for their Lambertian-sphere irradiance, and a larger albedo-area raises it."""
    from station_config import load_station
    from lcsim_core import constraints, orbit
    from lcsim_core.paths import TLE_DIR
    from lcsim_core.time import time_grid
    st = load_station("POGS")
    cat = orbit.Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle")
    t = time_grid("2024-06-18T05:00:00", "2024-06-18T09:00:00", 1800)
    states = orbit.propagate(cat, t)
    fn = observe.make_snr_fn(st)
    res = constraints.evaluate(states, t, st, objects=cat.objects, snr_fn=fn)
    assert res.snr_evaluated and res.geometry.candidate.any()
    snr = fn(cat.objects, t, res.geometry)
    k, n = np.argwhere(res.geometry.candidate)[0]
    g = res.geometry
    fr = g.frame
    irr = observe.lambert_sphere_irradiance(g.r_obj_m[k, n], fr.r_sun_m[n], fr.r_obs_m[n], 1.0, g.f_sun[k, n])
    from lcsim_core import sky, ccd
    bg = sky.background_counts(st, t[n:n + 1], np.array([g.az_rad[k, n]]), np.array([g.el_rad[k, n]])).total
    tel = Telescope.from_station(st)
    ref = observe.expected_snr(irr, tel, bg[0], airmass=ccd.pickering_airmass(np.pi / 2 - g.el_rad[k, n]))
    assert snr[k, n] == pytest.approx(float(ref), rel=1e-6)
    assert np.all(snr[~g.candidate] == 0)
    big = observe.make_snr_fn(st, albedo_area_m2={cat.objects[k].satnum: 100.0})(cat.objects, t, g)
    assert big[k, n] > 5 * snr[k, n]


def test_station_light_curve_uses_the_sky_model(rng):
    """station_light_curve = simulate_light_curve with the sky model's background and the Pickering airmass."""
    from station_config import load_station
    from lcsim_core import sky, ccd
    from astropy.time import Time
    import astropy.units as u
    st = load_station("POGS")
    t = Time("2022-12-23T07:00:00") + np.arange(50) * 10 * u.s
    az, el = np.full(50, 3.0), np.linspace(0.4, 1.2, 50)
    irr = np.full(50, 1e-15)
    m, bg = observe.station_light_curve(st, t, az, el, irr, np.random.default_rng(5))
    ref = sky.background_counts(st, t, az[None], el[None]).total[0] * 10.0
    np.testing.assert_allclose(m.background_e_per_pix, ref, rtol=1e-12)
    tel = Telescope.from_station(st)
    np.testing.assert_allclose(m.mean_counts_e, irr * tel.sint(ccd.pickering_airmass(np.pi / 2 - el)) * 10.0,
                               rtol=1e-4)
    assert np.all(m.flags == 0)
