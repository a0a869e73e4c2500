"""Brightness unit conversions (thesis 2.30-2.33, 2.36) against hand-computed values."""
import numpy as np
import pytest

from lcsim_core import units
from lcsim_core.errors import InputError


def test_solar_constant_matches_luminosity_over_sphere():
    # 2.30: I_s = L_sun / (4 pi au^2) with L_sun = 3.828e26 W (IAU 2015 nominal)
    assert units.SOLAR_CONSTANT_W_M2 == pytest.approx(3.828e26 / (4 * np.pi * units.AU_M ** 2), rel=1e-3)


def test_zero_point_and_solar_constant_are_the_iau_2015_pair():
    # IAU 2015 B2: apparent bolometric magnitude zero point f0 = 2.518021002e-8 W/m^2 (the
    # thesis' "Vega" I_0), for which the nominal 1361 W/m^2 Sun is m_bol = -26.832
    assert units.apparent_magnitude(units.SOLAR_CONSTANT_W_M2) == pytest.approx(-26.832, abs=5e-4)


def test_normalized_to_irradiance_and_back():
    # a 1 m^2 normalized irradiance seen from 1 m is the solar constant; from 1000 km 1e-12 of it
    assert units.irradiance_from_normalized(1.0, 1.0) == pytest.approx(1361.0)
    assert units.irradiance_from_normalized(2.0, 1e6) == pytest.approx(2 * 1361.0e-12)
    Ihat = np.array([0.0, 1e-3, 3.7, 250.0])
    r = np.array([4e5, 3.6e7, 4.2e7, 1e6])
    back = units.normalized_from_irradiance(units.irradiance_from_normalized(Ihat, r), r)
    np.testing.assert_allclose(back, Ihat, rtol=1e-14)


def test_sun_distance_scales_inverse_square():
    assert units.irradiance_from_normalized(1.0, 1.0, sun_distance_au=2.0) == pytest.approx(1361.0 / 4)


def test_magnitude_zero_point_and_steps():
    I0 = units.VEGA_ZERO_POINT_W_M2
    assert units.apparent_magnitude(I0) == pytest.approx(0.0, abs=1e-14)
    assert units.apparent_magnitude(I0 / 100.0) == pytest.approx(5.0)     # 5 mag = factor 100
    m = np.array([-3.0, 0.0, 7.5, 15.2])
    np.testing.assert_allclose(units.apparent_magnitude(units.irradiance_from_magnitude(m)), m, atol=1e-12)
    assert np.isinf(units.apparent_magnitude(0.0))


def test_geo_plate_magnitude_by_hand():
    # 1 m^2 normalized irradiance at GEO range 35786 km: I = 1361/r^2, m = -2.5 log10(I/I0)
    r = 35_786e3
    expected = -2.5 * np.log10(1361.0 / r ** 2 / 2.518021002e-8)
    assert units.magnitude_from_normalized(1.0, r) == pytest.approx(expected)
    assert units.normalized_from_magnitude(expected, r) == pytest.approx(1.0)
    assert 10.5 < expected < 11.5          # a 1 m^2 flat plate face-on at GEO is about 11th mag


@pytest.mark.parametrize("call", [
    lambda: units.irradiance_from_normalized(1.0, 0.0),
    lambda: units.irradiance_from_normalized(-1.0, 1.0),
    lambda: units.apparent_magnitude(-1.0),
    lambda: units.irradiance_from_magnitude(np.nan),
    lambda: units.irradiance_from_normalized(1.0, 1.0, sun_distance_au=-1),
])
def test_bad_inputs_raise(call):
    with pytest.raises(InputError):
        call()
