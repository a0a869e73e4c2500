"""Station presets and the validating loader."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
import astropy.units as u

from lcsim_core.errors import InputError
from station_config import list_stations, load_station, preset_dir
from station_config.loader import parse_station

POGS_TEXT = (preset_dir() / "pogs.toml").read_text()


def _edit(text: str, key: str, new_line: str | None) -> str:
    """Replace (or delete, new_line=None) the line 'key = ...' in a station text."""
    pat = re.compile(rf"^{re.escape(key)}\s*=.*$", re.M)
    assert pat.search(text), key
    return pat.sub("" if new_line is None else new_line, text, count=1)


def test_pogs_matches_thesis_tables():
    s = load_station("POGS")
    # Table 2.5
    assert (s.lat_deg, s.lon_deg) == (32.9, -105.533)
    assert s.constraints.min_elevation_deg == 15 and s.constraints.moon_exclusion_deg == 30
    assert s.constraints.snr_limit == 3
    # Table 5.1, read-noise variance 9 -> sigma 3 (ERRATA)
    t = s.telescope
    assert t.read_noise_e == 3.0 and t.read_noise_e ** 2 == 9.0
    assert t.aperture_m == 0.3556 and t.obstruction_m == 0.172466 and t.f_number == 7.2
    assert t.focal_length_m == pytest.approx(7.2 * 0.3556)
    assert t.pixels == (4096, 4096) and t.pixel_size_m == 9.009e-6
    # sensor dimension 0.03690 m (Table 5.1)
    assert t.pixels[0] * t.pixel_size_m == pytest.approx(0.03690, abs=1e-5)
    # MSL + geoid offset -> ellipsoidal height; EarthLocation round trip (independent: astropy)
    assert s.height_m == pytest.approx(2225.0 - 23.0)
    lon, lat, h = s.location.to_geodetic("WGS84")
    assert lat.to_value(u.deg) == pytest.approx(32.9, abs=1e-12)
    assert lon.to_value(u.deg) == pytest.approx(-105.533, abs=1e-12)
    assert h.to_value(u.m) == pytest.approx(2202.0, abs=1e-6)
    assert s.mount.baudrate == 9600 and s.mount.sun_exclusion_deg == 30
    assert "pogs" in list_stations()


def test_derived_pixel_scale_when_absent():
    s = parse_station(_edit(POGS_TEXT, "pixel_scale_arcsec", None))
    assert s.telescope.pixel_scale_arcsec == pytest.approx(9.009e-6 / (7.2 * 0.3556) * 206264.806247, rel=1e-9)


@pytest.mark.parametrize("key, line, field, hint", [
    ("aperture_m", "aperture_m = -0.3", "telescope.aperture_m", "metres"),
    ("aperture_m", 'aperture_m = "big"', "telescope.aperture_m", "metres"),
    ("latitude_deg", "latitude_deg = 95.0", "station.latitude_deg", "[-90, 90]"),
    ("adc_bits", "adc_bits = 16.5", "telescope.adc_bits", "integer"),
    ("parity", 'parity = "X"', "mount.parity", "one of"),
    ("pixel_scale_arcsec", "pixel_scale_arcsec = 0.9", "telescope.pixel_scale_arcsec", "disagrees"),
    ("obstruction_m", "obstruction_m = 0.4", "telescope.obstruction_m", "aperture_m"),
    ("snr_limit", None, "constraints.snr_limit", "required"),
    ("seeing_fwhm_arcsec", "seeing_fwhm_arcsec = 0", "telescope.seeing_fwhm_arcsec", "arcsec"),
])
def test_bad_fields_name_file_field_and_expectation(key, line, field, hint):
    with pytest.raises(InputError) as ei:
        parse_station(_edit(POGS_TEXT, key, line), source="bad.toml")
    msg = str(ei.value)
    assert ei.value.field == field and ei.value.source == "bad.toml"
    assert "bad.toml" in msg and field in msg and hint in msg
    if line is not None:  # the line number points at the offending line
        assert POGS_TEXT.splitlines()[ei.value.line - 1].startswith(key)


def test_unknown_key_and_section():
    with pytest.raises(InputError, match=r"telescope\.aperture_inch.*unknown key") as ei:
        parse_station(POGS_TEXT.replace("aperture_m = 0.35560", "aperture_m = 0.35560\naperture_inch = 14"),
                      source="x.toml")
    assert ei.value.line is not None
    with pytest.raises(InputError, match=r"\[weather\].*unknown section"):
        parse_station(POGS_TEXT + "\n[weather]\nclouds = 0\n")


def test_height_options_are_exclusive_and_required():
    both = POGS_TEXT.replace("geoid_offset_m = -23.0", "geoid_offset_m = -23.0\nheight_m = 2200.0")
    with pytest.raises(InputError, match="not both"):
        parse_station(both)
    with pytest.raises(InputError, match="geoid_offset_m"):
        parse_station(_edit(POGS_TEXT, "geoid_offset_m", None))


def test_bad_toml_and_unknown_name(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[station\nname = 1")
    with pytest.raises(InputError, match="broken.toml.*TOML"):
        load_station(p)
    with pytest.raises(InputError, match="unknown station 'nowhere'.*pogs"):
        load_station("nowhere")
    with pytest.raises(InputError, match="not found"):
        load_station(tmp_path / "missing.toml")


def test_user_directory_overrides_and_adds(tmp_path, monkeypatch):
    monkeypatch.setenv("LCSIM_STATIONS", str(tmp_path))
    (tmp_path / "pogs.toml").write_text(POGS_TEXT.replace("min_elevation_deg = 15.0", "min_elevation_deg = 20.0"))
    (tmp_path / "dome.toml").write_text(POGS_TEXT.replace('name = "POGS"', 'name = "Dome"'))
    assert load_station("pogs").constraints.min_elevation_deg == 20.0
    assert load_station("dome").name == "Dome"
    assert {"pogs", "dome"} <= set(list_stations())


def test_horizon_mask_periodic_interpolation():
    text = POGS_TEXT.replace("sun_altitude_max_deg = -12.0",
                             "sun_altitude_max_deg = -12.0\nhorizon_mask = [[350, 30], [10, 10], [180, 20]]")
    c = parse_station(text).constraints
    az = np.radians([0.0, 350.0, 10.0, 95.0, 180.0, 265.0])
    # hand interpolation: 0 deg lies halfway between 350 (30) and 10 (10) across North -> 20
    expect_mask = np.radians([20.0, 30.0, 10.0, 15.0, 20.0, 25.0])
    np.testing.assert_allclose(c.horizon_mask(az), expect_mask, atol=1e-12)
    # the effective limit never goes below the fixed 15 deg
    np.testing.assert_allclose(c.elevation_limit_rad(az), np.maximum(expect_mask, math.radians(15)), atol=1e-12)
    with pytest.raises(InputError, match="horizon_mask.*entry 1"):
        parse_station(POGS_TEXT.replace("sun_altitude_max_deg = -12.0",
                                        "sun_altitude_max_deg = -12.0\nhorizon_mask = [[0, 10], [400, 10]]"))
