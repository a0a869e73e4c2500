"""Reading FITS frames: data, exposure, times, gain, WCS, tracking mode, pointing, site.

Keywords read (first one present wins):

| quantity | keywords | if absent |
| --- | --- | --- |
| exposure start (UTC) | DATE-OBS (ISO; a date only is joined with TIME-OBS or UT) | required |
| exposure, s | EXPTIME, EXPOSURE | required (station: integration_time_s) |
| gain, e-/ADU | GAIN, EGAIN | required (station: gain_e_per_adu) |
| read noise, e- | RDNOISE, READNOIS | station read_noise_e, else not used (the noise is measured) |
| saturation, ADU | SATURATE, SATLEVEL | station min(full well / gain, 2^bits - 1); else the integer type's maximum |
| bias pedestal, ADU | BIASLEV, PEDESTAL | 0 (a pedestal cancels in the local background anyway) |
| tracking | TRACKING, TRACKMOD: SIDEREAL or RATE (TARGET, OBJECT) | inferred from the star shapes |
| WCS | the FITS WCS keywords (astropy.wcs, celestial) | required (station: a north-up TAN WCS from the pointing and the pixel scale) |
| pointing, deg | RA, DEC (degrees or sexagesimal), OBJCTRA, OBJCTDEC | the WCS centre |
| site | SITELAT, SITELONG (deg, east +), SITEELEV (m) | the station's location (SITEELEV alone: the station's height, else 0) |
| object | NORADID, OBJECT | chosen by the caller |
| PSF FWHM, arcsec | FWHM (used by the pipeline as the first guess) | the station's seeing, else 2.5 px |

The mid-exposure time is DATE-OBS + EXPTIME / 2. A frame without a required
keyword raises :class:`InputError` naming every missing keyword; with
``allow_station_defaults=True`` and a station, the station preset fills
them and ``Frame.filled`` lists what was filled.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from astropy import units as u
from astropy.coordinates import Angle, EarthLocation
from astropy.io import fits
from astropy.time import Time, TimeDelta
from astropy.wcs import WCS, FITSFixedWarning

from ..errors import InputError

__all__ = ["Frame", "read_frame", "frame_from_array"]


@dataclass
class Frame:
    """One exposure. ``data`` float32 ADU (bias pedestal included as recorded)."""
    data: np.ndarray
    exposure_s: float
    t_start: Time
    gain_e_per_adu: float
    wcs: WCS | None
    tracking: str | None                 # "sidereal", "rate" or None (infer from the stars)
    read_noise_e: float | None = None
    saturation_adu: float | None = None
    bias_adu: float = 0.0
    pointing_deg: tuple[float, float] | None = None
    location: EarthLocation | None = None
    object_id: str | None = None
    source: str = "<array>"
    filled: list[str] = field(default_factory=list)
    header: fits.Header | None = None

    @property
    def t_mid(self) -> Time:
        """Mid-exposure time (UTC)."""
        return self.t_start + TimeDelta(0.5 * self.exposure_s, format="sec")

    @property
    def shape(self) -> tuple[int, int]:
        return self.data.shape


def _value(h: fits.Header, key: str, src: str = "<header>"):
    """``h[key]``; an unparsable card (e.g. ``GAIN = NaN``, which FITS does not allow) is an InputError."""
    try:
        return h[key]
    except (fits.VerifyError, ValueError) as exc:
        raise InputError(f"unparsable card ({' '.join(str(exc).split())[:80]}); FITS values must be numbers "
                         "or quoted strings (NaN and Inf are not FITS numbers)", source=src, field=key) from None


def _first(h: fits.Header, *keys, src: str = "<header>"):
    for k in keys:
        if k in h and _value(h, k, src) not in (None, ""):
            return _value(h, k, src)
    return None


def _angle_deg(v, hours: bool) -> float:
    if isinstance(v, (int, float, np.floating)):
        return float(v)
    s = str(v).strip()
    try:
        return float(s)
    except ValueError:
        return Angle(s, unit=u.hourangle if hours else u.deg).to_value(u.deg)


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _tan_wcs(shape, ra_deg: float, dec_deg: float, scale_arcsec: float) -> WCS:
    ny, nx = shape
    w = WCS(naxis=2)
    w.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    w.wcs.crval = [ra_deg, dec_deg]
    w.wcs.crpix = [(nx + 1) / 2.0, (ny + 1) / 2.0]
    w.wcs.cdelt = [-scale_arcsec / 3600.0, scale_arcsec / 3600.0]
    return w


def _tracking(v, source: str) -> str:
    s = str(v).strip().lower()
    if s in ("sidereal", "star", "stars"):
        return "sidereal"
    if s in ("rate", "target", "object", "satellite"):
        return "rate"
    raise InputError(f"tracking mode {v!r}: expected SIDEREAL or RATE", source=source, field="TRACKING")


_POSITIVE = ("EXPTIME", "EXPOSURE", "GAIN", "EGAIN", "SATURATE", "SATLEVEL")


def _read_wcs(h: fits.Header, shape, src: str, filled: list):
    """The celestial WCS in ICRS (None when the header has none). One-line errors naming the keyword.

    A frame in another celestial system (CTYPE GLON/GLAT, RADESYS FK4 with EQUINOX 1950, ...) is converted:
    a TAN WCS in ICRS is fitted (astropy.wcs.utils.fit_wcs_from_points) to a grid of the frame's pixels
    mapped through astropy's frame transformations; kept when it reproduces them to 0.01 px, else refused.
    """
    if "CTYPE1" not in h:
        return None
    for k in ("CDELT1", "CDELT2"):
        if k in h:
            raw = _value(h, k, src)
            try:
                v = float(raw)
            except (TypeError, ValueError):
                raise InputError(f"{raw!r} is not a number", source=src, field=k) from None
            if not np.isfinite(v) or v == 0:
                raise InputError(f"{raw!r}: the pixel scale must be a non-zero number (deg/px)", source=src,
                                 field=k)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # FITSFixedWarning and friends: the header is judged below
        try:
            wcs = WCS(h, naxis=2)
            if not wcs.has_celestial:
                return None
            wcs = wcs.celestial
            wcs.wcs.set()
        except Exception as exc:  # astropy/wcslib raise several types for broken WCS headers
            msg = " ".join(str(exc).split())
            msg = msg.split("ERROR")[-1].split(":", 1)[-1].strip() if "wcslib" in msg or "ERROR" in msg else msg
            raise InputError(f"unreadable WCS: {msg[:160]}", source=src, field="CTYPE1") from None
    from astropy.wcs.utils import wcs_to_celestial_frame
    try:
        frame = wcs_to_celestial_frame(wcs)
    except ValueError as exc:
        raise InputError(f"celestial system not understood ({' '.join(str(exc).split())[:120]})", source=src,
                         field="RADESYS") from None
    name = frame.name
    equinox = getattr(frame, "equinox", None)
    if name == "icrs" or (name == "fk5" and equinox is not None and abs(equinox.jyear - 2000.0) < 1e-6):
        return wcs                       # FK5 J2000 is ICRS to 20 mas (0.01 px at 2"/px)
    from astropy.coordinates import SkyCoord
    from astropy.wcs.utils import fit_wcs_from_points
    ny, nx = shape
    gx, gy = np.meshgrid(np.linspace(0, nx - 1, 9), np.linspace(0, ny - 1, 9))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            world = wcs.pixel_to_world(gx.ravel(), gy.ravel()).transform_to("icrs")
            fit = fit_wcs_from_points((gx.ravel(), gy.ravel()), SkyCoord(world), projection="TAN")
            bx, by = fit.world_to_pixel(world)
        except Exception as exc:  # the transformation or the fit failed: refuse, saying why
            raise InputError(f"cannot convert the {name} WCS to ICRS ({type(exc).__name__}: "
                             f"{' '.join(str(exc).split())[:100]})", source=src, field="RADESYS") from None
    err = float(np.max(np.hypot(bx - gx.ravel(), by - gy.ravel())))
    if not err < 0.01:
        raise InputError(f"the {name} WCS cannot be converted to an ICRS TAN WCS (residual {err:.3g} px)",
                         source=src, field="RADESYS")
    filled.append(f"WCS converted from {name}{f' {equinox.value}' if equinox is not None else ''} to ICRS "
                  f"(TAN fit, max residual {err:.1e} px)")
    return fit


def _check_data(data, source: str) -> np.ndarray:
    if data is None:
        raise InputError("no image data in the primary HDU or any extension", source=source, field="data")
    arr = np.asarray(data)
    if arr.ndim != 2 or min(arr.shape) < 16:
        raise InputError(f"a frame must be a 2-D image of at least 16 x 16 pixels, got shape {arr.shape}",
                         source=source, field="data")
    return arr.astype(np.float32)


def read_frame(path, station=None, allow_station_defaults: bool = False, hdu: int | None = None) -> Frame:
    """Read a FITS frame. Missing required keywords -> :class:`InputError` naming them (see module table)."""
    src = str(path)
    try:
        with fits.open(path, memmap=False) as hl:
            if hdu is None:
                hdu = next((i for i, h in enumerate(hl) if getattr(h, "data", None) is not None
                            and getattr(h.data, "ndim", 0) >= 1), 0)
            header = hl[hdu].header.copy()
            data = hl[hdu].data
            data = None if data is None else np.array(data)
    except (OSError, ValueError, IndexError) as exc:
        raise InputError(f"not a readable FITS file ({exc})", source=src) from exc
    data = _check_data(data, src)
    return _from_header(data, header, src, station, allow_station_defaults)


def frame_from_array(data: np.ndarray, header: fits.Header, station=None, allow_station_defaults: bool = False,
                     source: str = "<array>") -> Frame:
    """A :class:`Frame` from an array and a header (same rules as :func:`read_frame`)."""
    return _from_header(_check_data(data, source), header, source, station, allow_station_defaults)


def _from_header(data, h: fits.Header, src: str, station, allow: bool) -> Frame:
    tel = getattr(station, "telescope", None) if (allow and station is not None) else None
    missing, filled = [], []

    date = _first(h, "DATE-OBS", src=src)
    t_start = None
    if date is None:
        missing.append("DATE-OBS")
    else:
        s = str(date).strip()
        if "T" not in s and ":" not in s:
            tod = _first(h, "TIME-OBS", "UT", src=src)
            s = f"{s}T{tod}" if tod is not None else s
        try:
            t_start = Time(s, format="isot" if "T" in s else None, scale="utc")
        except ValueError as exc:
            raise InputError(f"DATE-OBS {date!r} is not an ISO date-time", source=src, field="DATE-OBS") from exc

    def need(keys, attr, fill=None):
        v = _first(h, *keys, src=src)
        if v is not None:
            key = next(k for k in keys if k in h and _value(h, k, src) not in (None, ""))
            if isinstance(v, bool):
                raise InputError(f"{v!r} is not a number", source=src, field=key)
            try:
                x = float(v)
            except (TypeError, ValueError, OverflowError) as exc:
                raise InputError(f"{v!r} is not a number", source=src, field=key) from exc
            if not np.isfinite(x):
                raise InputError(f"{v!r} is not a finite number", source=src, field=key)
            if x < 0 or (x == 0 and key in _POSITIVE):
                raise InputError(f"{x:g} must be {'positive' if key in _POSITIVE else 'non-negative'}",
                                 source=src, field=key)
            return x
        if tel is not None and (attr or fill):
            filled.append(keys[0])
            return float(fill() if fill else getattr(tel, attr))
        if attr is not None:
            missing.append(keys[0])
        return None

    exposure = need(("EXPTIME", "EXPOSURE"), "integration_time_s")
    gain = need(("GAIN", "EGAIN"), "gain_e_per_adu")
    read_noise = need(("RDNOISE", "READNOIS"), None, (lambda: tel.read_noise_e) if tel is not None else None)
    sat = need(("SATURATE", "SATLEVEL"), None,
               (lambda: min(tel.full_well_e / tel.gain_e_per_adu, 2 ** int(tel.adc_bits) - 1)) if tel is not None else None)
    bias = _first(h, "BIASLEV", "PEDESTAL", src=src)
    if bias is not None:
        try:
            bias = float(bias)
        except (TypeError, ValueError, OverflowError) as exc:
            raise InputError(f"{bias!r} is not a number", source=src, field="BIASLEV") from exc
        if not np.isfinite(bias):
            raise InputError(f"{bias!r} is not a finite number", source=src, field="BIASLEV")

    wcs = _read_wcs(h, data.shape, src, filled)

    ra = _first(h, "RA", "OBJCTRA", src=src)
    dec = _first(h, "DEC", "OBJCTDEC", src=src)
    pointing = None
    if ra is not None and dec is not None:
        # a sexagesimal RA string ('12:30:00', '12 30 00.0' as MaxIm DL / ACP write RA and OBJCTRA) is in
        # hours unless it carries a degree mark; a plain number is degrees
        hours = isinstance(ra, str) and not _is_number(ra) and not any(c in ra.lower() for c in "d\u00b0")
        try:
            pointing = (_angle_deg(ra, hours=hours), _angle_deg(dec, hours=False))
        except ValueError as exc:
            raise InputError(f"pointing RA {ra!r} / DEC {dec!r} is not an angle ({exc})", source=src,
                             field="RA") from exc
    if wcs is None:
        if tel is not None and pointing is not None:
            wcs = _tan_wcs(data.shape, *pointing, tel.pixel_scale_arcsec)
            filled.append("WCS (north-up TAN from RA/DEC and the station pixel scale)")
        else:
            missing.append("WCS (CTYPE1/CTYPE2, CRVAL, CRPIX, CD or CDELT)")
    if pointing is None and wcs is not None:
        c = wcs.pixel_to_world_values((data.shape[1] - 1) / 2.0, (data.shape[0] - 1) / 2.0)
        pointing = (float(c[0]), float(c[1]))

    if missing:
        hint = "" if allow else " (or allow the station preset's values)"
        raise InputError(f"missing FITS keyword(s): {', '.join(missing)}{hint}", source=src, field=missing[0])
    if not (np.isfinite(exposure) and exposure > 0):
        raise InputError(f"exposure {exposure} s must be positive", source=src, field="EXPTIME")
    if not (np.isfinite(gain) and gain > 0):
        raise InputError(f"gain {gain} e-/ADU must be positive", source=src, field="GAIN")

    trk = _first(h, "TRACKING", "TRACKMOD", src=src)
    tracking = _tracking(trk, src) if trk is not None else None

    if sat is None and "BZERO" in h and _bitpix(h, src) == 16:
        sat = 65535.0
    lat, lon = _first(h, "SITELAT", "LAT-OBS", src=src), _first(h, "SITELONG", "LONG-OBS", src=src)
    location = None
    if lat is not None and lon is not None:
        elev = _first(h, "SITEELEV", "ALT-OBS", src=src)
        if elev is None:
            # a 2 km height error moves a GEO object by ~10 arcsec: take the station's height when given
            elev = getattr(station, "height_m", 0.0) if station is not None else 0.0
            filled.append("SITEELEV" + (" (station height)" if station is not None else " (0 m)"))
        try:
            lon_d, lat_d, elev_m = _angle_deg(lon, False), _angle_deg(lat, False), float(elev)
            if not (np.isfinite([lon_d, lat_d, elev_m]).all() and abs(lat_d) <= 90 and abs(elev_m) < 1e5):
                raise ValueError("not a place on the Earth")
            location = EarthLocation.from_geodetic(lon_d * u.deg, lat_d * u.deg, elev_m * u.m)
        except (TypeError, ValueError, OverflowError) as exc:
            raise InputError(f"site SITELAT {lat!r} / SITELONG {lon!r} / SITEELEV {elev!r} is not a location ({exc})",
                             source=src, field="SITELAT") from exc
    elif station is not None:
        location = station.location
    obj = _first(h, "NORADID", "OBJECT", src=src)
    return Frame(data=data, exposure_s=exposure, t_start=t_start, gain_e_per_adu=gain, wcs=wcs, tracking=tracking,
                 read_noise_e=read_noise, saturation_adu=sat, bias_adu=float(bias or 0.0), pointing_deg=pointing,
                 location=location, object_id=None if obj is None else str(obj).strip(), source=src,
                 filled=filled, header=h)


def _bitpix(h, src) -> int:
    """The header's BITPIX as an int (0 when absent); a value that is not an integer is bad input."""
    v = h.get("BITPIX", 0)
    try:
        return int(v)
    except (TypeError, ValueError) as exc:
        raise InputError(f"BITPIX {v!r} is not an integer", source=src, field="BITPIX") from exc
