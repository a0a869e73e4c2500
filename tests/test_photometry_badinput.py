"""Bad input to the photometry (issue 16's photometry items): keywords, pixels, coordinate systems, fuzzed headers."""
import warnings

import numpy as np
import pytest
from astropy.coordinates import SkyCoord
from astropy.io import fits
from astropy.wcs.utils import fit_wcs_from_points
from hypothesis import HealthCheck, example, given, settings, strategies as st

import photometry_truth as pt
from lcsim_core.errors import InputError
from lcsim_core.photometry import Flags, PhotometryConfig, frame_from_array
from lcsim_core.photometry.pipeline import calibrate_object, check_frame, new_row

SHAPE = (64, 64)


def _data(seed=1):
    return np.random.default_rng(seed).normal(100.0, 10.0, SHAPE).astype(np.float32)


def _header(**extra):
    h = pt.frame_header(wcs=pt.make_wcs(SHAPE, 150.0, 20.0, 3.0, rot_deg=10.0))
    for k, v in extra.items():
        h[k] = v
    return h


def _with_card(key, raw):
    """The header with ``key``'s card written as raw text (``GAIN    = NaN``), as a file may hold it."""
    h = _header(**{key: 1.0})
    text = h.tostring()
    i = text.index(f"{key:<8}=")
    text = text[:i] + f"{key:<8}= {raw:>20}".ljust(80) + text[i + 80:]
    return fits.Header.fromstring(text)


@pytest.mark.parametrize("key", ["GAIN", "EXPTIME", "RDNOISE", "SATURATE"])
@pytest.mark.parametrize("raw", ["NaN", "1e400", "-5.0", "'nan'", "'inf'", "'-Infinity'"])
def test_nonfinite_or_negative_keywords_are_errors_naming_the_keyword(key, raw):
    """Before: GAIN inf halved the magnitude error, GAIN nan was 'measured' with mag NaN, RDNOISE nan and
    SATURATE nan or -5 were accepted (and a bare NaN card was a traceback)."""
    with pytest.raises(InputError) as info:
        frame_from_array(_data(), _with_card(key, raw))
    assert info.value.field == key and "\n" not in str(info.value)


def test_zero_gain_exposure_saturation_are_errors_zero_read_noise_is_not():
    for key in ("GAIN", "EXPTIME", "SATURATE"):
        with pytest.raises(InputError, match="positive"):
            frame_from_array(_data(), _header(**{key: 0.0}))
    assert frame_from_array(_data(), _header(RDNOISE=0.0)).read_noise_e == 0.0


def test_an_infinite_pixel_is_masked_like_nan():
    """Before: one +inf pixel made the whole frame a bad frame."""
    d = _data()
    d[10, 20] = np.inf
    d[30, 5] = -np.inf
    d[40, 40] = np.nan
    out = check_frame(frame_from_array(d, _header()))
    assert np.isnan(out[10, 20]) and np.isnan(out[30, 5]) and np.isnan(out[40, 40])
    assert np.isfinite(out).sum() == out.size - 3


def test_cdelt_zero_is_its_own_field_in_one_line():
    with pytest.raises(InputError) as info:
        frame_from_array(_data(), _header(CDELT1=0.0))
    assert info.value.field == "CDELT1" and "\n" not in str(info.value)


def _equivalent_header(frame: str, **keys):
    """A TAN header in another celestial system describing the same pixels -> sky as the ICRS one."""
    w = pt.make_wcs(SHAPE, 150.0, 20.0, 3.0, rot_deg=10.0)
    gx, gy = np.meshgrid(np.linspace(0, 63, 8), np.linspace(0, 63, 8))
    sky = w.pixel_to_world(gx.ravel(), gy.ravel()).transform_to(frame)
    other = fit_wcs_from_points((gx.ravel(), gy.ravel()), SkyCoord(sky), projection="TAN")
    h = _header()
    for k in list(h.keys()):
        if k in w.to_header():
            del h[k]
    h.update(other.to_header())
    for k, v in keys.items():
        h[k] = v
    return w, h


@pytest.mark.parametrize("frame,keys", [("galactic", {}), ("fk4", {"RADESYS": "FK4", "EQUINOX": 1950.0})])
def test_other_celestial_systems_are_converted_to_icrs(frame, keys):
    """Before: CTYPE GLON/GLAT or RADESYS FK4 / EQUINOX 1950 gave the same result as ICRS (values taken as RA/Dec)."""
    from astropy.coordinates import FK4
    if frame == "fk4":
        frame = FK4(equinox="B1950")
    w, h = _equivalent_header(frame, **keys)
    assert h["CTYPE1"].startswith("GLON") if keys == {} else h["RADESYS"] == "FK4"
    fr = frame_from_array(_data(), h)
    x, y = np.meshgrid(np.arange(0, 64, 7.0), np.arange(0, 64, 7.0))
    ra, dec = fr.wcs.pixel_to_world_values(x.ravel(), y.ravel())
    ra0, dec0 = w.pixel_to_world_values(x.ravel(), y.ravel())
    sep = SkyCoord(ra, dec, unit="deg").separation(SkyCoord(ra0, dec0, unit="deg")).arcsec
    assert sep.max() < 0.03 * 3.0                     # 0.03 px at 3"/px
    assert any("converted" in f for f in fr.filled)
    # the raw header values are not ICRS: read as RA/Dec they would be degrees off
    assert abs(h["CRVAL1"] - 150.0) > 0.1 or abs(h["CRVAL2"] - 20.0) > 0.1


@pytest.mark.parametrize("flux", [0.0, -50.0])
def test_zero_or_negative_flux_is_flagged_never_a_silent_nan(flux):
    fr = frame_from_array(_data(), _header())
    cfg = PhotometryConfig(sint_e_per_s_per_w_m2=1e10)
    row = new_row("x.fits")
    flags = calibrate_object(row, flux, 30.0, fr, None, None, None, cfg)
    assert flags & Flags.NONPOSITIVE and np.isnan(row["magnitude"])
    assert np.isfinite(row["irradiance"]) and row["irradiance"] <= 0          # linear: stays usable in a sum
    no_cal = new_row("x.fits")
    flags = calibrate_object(no_cal, 100.0, 30.0, fr, None, None, None, PhotometryConfig())
    assert np.isnan(no_cal["irradiance"]) and flags & Flags.NO_CALIBRATION


# ------------------------------------------------------------------ fuzz

_KEYS = ["DATE-OBS", "TIME-OBS", "UT", "EXPTIME", "EXPOSURE", "GAIN", "EGAIN", "RDNOISE", "SATURATE", "BIASLEV",
         "TRACKING", "RA", "DEC", "OBJCTRA", "OBJCTDEC", "SITELAT", "SITELONG", "SITEELEV", "NORADID", "OBJECT",
         "CTYPE1", "CTYPE2", "CRVAL1", "CRVAL2", "CRPIX1", "CRPIX2", "CDELT1", "CDELT2", "CD1_1", "CD1_2", "CD2_1",
         "CD2_2", "RADESYS", "EQUINOX", "FWHM", "BITPIX", "BZERO"]
_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10 ** 12, 10 ** 12), st.booleans(),
    st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=24),
    st.sampled_from(["RA---TAN", "DEC--TAN", "GLON-TAN", "GLAT-TAN", "RA---SIN", "ELON-TAN", "FK4", "FK5", "ICRS",
                     "GAPPT", "2026-12-13T03:00:00", "2026-13-45", "12:30:00", "-12 30 00", "SIDEREAL", "rate",
                     "", "nan", "inf", "1e400"]))


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(changes=st.dictionaries(st.sampled_from(_KEYS), st.one_of(_values, st.none()), max_size=8))
@example(changes={"SATURATE": None, "BITPIX": "", "BZERO": 32768})   # found by the fuzzer: int("")
def test_fuzzed_headers_raise_only_input_error(changes):
    """Valid headers with up to 8 keywords replaced by random values or removed: a Frame or an InputError."""
    h = _header(SITELAT=32.9, SITELONG=-105.5, SITEELEV=2200.0, TRACKING="SIDEREAL")
    for k, v in changes.items():
        if v is None:
            h.remove(k, ignore_missing=True)
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                h[k] = v
                h.tostring()              # a value astropy cannot write as a card is not a header a file holds
        except (ValueError, TypeError, OverflowError):
            h.remove(k, ignore_missing=True)
    try:
        fr = frame_from_array(_data(), h)
    except InputError as exc:
        assert str(exc) and exc.field is None or isinstance(exc.field, str)
        return
    assert fr.exposure_s > 0 and np.isfinite(fr.exposure_s) and fr.gain_e_per_adu > 0
    assert fr.saturation_adu is None or (np.isfinite(fr.saturation_adu) and fr.saturation_adu > 0)
    if fr.wcs is not None:
        ra, dec = fr.wcs.pixel_to_world_values(31.5, 31.5)
        assert np.isfinite(ra) or np.isnan(ra)     # may be off the projection, never an exception
