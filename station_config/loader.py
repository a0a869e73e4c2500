"""Load and validate station files (TOML) into the core's station types (:mod:`lcsim_core.station`).

Every field is declared once in :data:`SCHEMA` with its type, unit, allowed
range and default; the loader rejects unknown keys, wrong types, missing
required fields and out-of-range values with an :class:`InputError` that names
the file, the line (where it can be found), the field and the expected unit
and range. Values are stored in the units their field names carry (degrees,
metres, seconds, electrons); callers convert to radians where they need to.
"""
from __future__ import annotations

import math
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lcsim_core.constants import ARCSEC_PER_RAD
from lcsim_core.errors import InputError
from lcsim_core.station import Constraints, HorizonMask, Mount, Sky, Station, Telescope

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

#: Relative tolerance between a given pixel scale and pixel_size / focal_length.
PIXEL_SCALE_RTOL = 5e-3
#: Relative tolerance between a given focal length and f_number * aperture.
FOCAL_RTOL = 5e-3
#: Largest sensor side, pixels (a 65536 x 65536 frame is already ~200 GB to synthesize; the
#: frame memory is estimated again before frames are simulated).
MAX_PIXELS_PER_SIDE = 65536


def preset_dir() -> Path:
    """Directory of the bundled presets (``station_config/presets``)."""
    return Path(__file__).resolve().parent / "presets"


def user_dir() -> Path:
    """User station directory: ``$LCSIM_STATIONS`` or ``~/.config/lcsim/stations``."""
    env = os.environ.get("LCSIM_STATIONS")
    return Path(env).expanduser() if env else Path.home() / ".config" / "lcsim" / "stations"


# --------------------------------------------------------------------------- schema
@dataclass(frozen=True)
class Field:
    """One field of a station file: type, unit, range, default."""

    kind: str                     # "float", "int", "str", "choice", "pixels", "mask"
    unit: str = ""
    lo: float | None = None       # inclusive lower bound unless lo_open
    hi: float | None = None       # inclusive upper bound unless hi_open
    lo_open: bool = False
    hi_open: bool = False
    required: bool = True
    default: Any = None
    choices: tuple = ()

    def expected(self) -> str:
        """Human description of what the field accepts, e.g. 'a number in degrees in [-90, 90]'."""
        if self.kind == "choice":
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind == "str":
            return "a non-empty string"
        if self.kind == "pixels":
            return f"two integers [nx, ny] in [1, {MAX_PIXELS_PER_SIDE}]"
        if self.kind == "mask":
            return "a list of [azimuth_deg, elevation_deg] pairs, azimuth in [0, 360), elevation in [-90, 90]"
        what = "an integer" if self.kind == "int" else "a number"
        if self.unit:
            what += f" in {self.unit}"
        if self.lo is not None or self.hi is not None:
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            what += f" in {'(' if self.lo_open or self.lo is None else '['}{lo}, {hi}{')' if self.hi_open or self.hi is None else ']'}"
        return what


F = Field
#: Mount models the driver knows (app.mount.capabilities.CAPABILITIES; a test keeps the two equal), or "auto".
MOUNT_MODELS = ("auto", "generic-lx200", "lx200-classic", "autostar2", "onstep", "10micron", "lcsim-sim")
#: Default [mount] settle_s: seconds from the end of a slew to the start of an exposure (vibrations
#: damped). An assumption for a 0.35 m fork mount; measure it on the real mount.
MOUNT_SETTLE_S = 2.0
#: Below this a [mount] sun_exclusion_deg needs the explicit opt-out sun_exclusion_off = true.
MIN_SUN_EXCLUSION_DEG = 10.0
SCHEMA: dict[str, dict[str, Field]] = {
    "station": {
        "name": F("str"),
        "latitude_deg": F("float", "degrees (geodetic, WGS-84, north positive)", -90, 90),
        "longitude_deg": F("float", "degrees (east positive)", -180, 360, hi_open=True),
        "height_m": F("float", "metres above the WGS-84 ellipsoid", -500, 9000, required=False),
        "height_msl_m": F("float", "metres above mean sea level", -500, 9000, required=False),
        "geoid_offset_m": F("float", "metres (geoid height above the ellipsoid)", -110, 90, required=False),
    },
    "constraints": {
        "min_elevation_deg": F("float", "degrees", -10, 90, hi_open=True),
        "moon_exclusion_deg": F("float", "degrees", 0, 180),
        "snr_limit": F("float", "(dimensionless)", 0, None),
        "sun_altitude_max_deg": F("float", "degrees", -90, 0, required=False, default=-12.0),
        "horizon_mask": F("mask", required=False),
    },
    "telescope": {
        "aperture_m": F("float", "metres (primary diameter)", 0, 50, lo_open=True),
        "obstruction_m": F("float", "metres (central obstruction diameter)", 0, 50, required=False, default=0.0),
        "focal_length_m": F("float", "metres", 0, 1000, lo_open=True, required=False),
        "f_number": F("float", "(dimensionless)", 0, 1000, lo_open=True, required=False),
        "pixel_size_m": F("float", "metres", 0, 1e-3, lo_open=True),
        "pixels": F("pixels"),
        "pixel_scale_arcsec": F("float", "arcsec per pixel", 0, 3600, lo_open=True, required=False),
        "gain_e_per_adu": F("float", "electrons per ADU", 0, 1e6, lo_open=True),
        "dark_current_e_per_s": F("float", "electrons per pixel per second", 0, 1e6),
        "read_noise_e": F("float", "electrons (standard deviation, not variance)", 0, 1e4),
        "seeing_fwhm_arcsec": F("float", "arcsec", 0, 60, lo_open=True),
        "integration_time_s": F("float", "seconds", 0, 86400, lo_open=True),
        "full_well_e": F("float", "electrons", 0, 1e9, lo_open=True),
        "adc_bits": F("int", "bits", 1, 32),
        "qe_curve": F("str"),
    },
    "sky": {
        "zenith_mpsas": F("float", "mag/arcsec^2", 10, 25),
    },
    "mount": {
        "port": F("str"),
        "baudrate": F("int", "baud", 1, 10_000_000, required=False, default=9600),
        "bytesize": F("choice", required=False, default=8, choices=(5, 6, 7, 8)),
        "parity": F("choice", required=False, default="N", choices=("N", "E", "O", "M", "S")),
        "stopbits": F("choice", required=False, default=1, choices=(1, 1.5, 2)),
        "timeout_s": F("float", "seconds", 0, 3600, lo_open=True, required=False, default=5.0),
        "model": F("choice", choices=MOUNT_MODELS),
        "sun_exclusion_deg": F("float", "degrees", 0, 180, required=False, default=30.0),
        "sun_exclusion_off": F("choice", required=False, default=False, choices=(True, False)),
        "slew_rate_deg_s": F("float", "degrees per second", 0, 100, lo_open=True),
        "settle_s": F("float", "seconds", 0, 600, required=False, default=MOUNT_SETTLE_S),
        "park_az_deg": F("float", "degrees from North through East", 0, 360, hi_open=True, required=False),
        "park_el_deg": F("float", "degrees", -90, 90, required=False),
    },
}
#: Sections that must be present; [mount] is optional (a planning-only station).
REQUIRED_SECTIONS = ("station", "constraints", "telescope", "sky")


# --------------------------------------------------------------------------- loading
class _Ctx:
    """Error context for one file: finds the line of a key for the messages."""

    def __init__(self, source: str, text: str):
        self.source = source
        self.lines = text.splitlines()

    def line_of(self, section: str, key: str | None = None) -> int | None:
        current = None
        for i, raw in enumerate(self.lines, start=1):
            s = raw.strip()
            m = re.match(r"^\[\s*([A-Za-z0-9_.-]+)\s*\]", s)
            if m:
                current = m.group(1)
                if key is None and current == section:
                    return i
                continue
            if key is not None and current == section and re.match(rf"^{re.escape(key)}\s*=", s):
                return i
        return None

    def error(self, section: str, key: str | None, message: str) -> InputError:
        fld = f"{section}.{key}" if key else f"[{section}]"
        return InputError(message, source=self.source, line=self.line_of(section, key), field=fld)


def _check_value(ctx: _Ctx, section: str, key: str, spec: Field, value: Any) -> Any:
    def bad(why: str) -> InputError:
        return ctx.error(section, key, f"{why}; expected {spec.expected()}")

    if spec.kind == "str":
        if not isinstance(value, str) or not value.strip():
            raise bad(f"got {value!r}")
        return value.strip()
    if spec.kind == "choice":
        if isinstance(value, bool) != any(isinstance(c, bool) for c in spec.choices) or value not in spec.choices:
            raise bad(f"got {value!r}")
        return value
    if spec.kind == "pixels":
        if (not isinstance(value, list) or len(value) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) and 0 < v <= MAX_PIXELS_PER_SIDE
                           for v in value)):
            raise bad(f"got {value!r}")
        return (int(value[0]), int(value[1]))
    if spec.kind == "mask":
        return _check_mask(ctx, section, key, spec, value)
    if spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad(f"got {type(value).__name__} {value!r}")
        x = value
    else:  # float: TOML integers are accepted as numbers
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad(f"got {type(value).__name__} {value!r}")
        x = float(value)
        if not math.isfinite(x):
            raise bad(f"got {value!r}")
    if spec.lo is not None and (x < spec.lo or (spec.lo_open and x == spec.lo)):
        raise bad(f"got {value!r}")
    if spec.hi is not None and (x > spec.hi or (spec.hi_open and x == spec.hi)):
        raise bad(f"got {value!r}")
    return x


def _check_mask(ctx: _Ctx, section: str, key: str, spec: Field, value: Any) -> HorizonMask:
    def bad(why: str) -> InputError:
        return ctx.error(section, key, f"{why}; expected {spec.expected()}")

    if not isinstance(value, list) or len(value) == 0:
        raise bad(f"got {value!r}")
    az, el = [], []
    for i, pair in enumerate(value):
        if (not isinstance(pair, list) or len(pair) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pair)):
            raise bad(f"entry {i} is {pair!r}")
        a, e = float(pair[0]), float(pair[1])
        if not (0.0 <= a < 360.0) or not (-90.0 <= e <= 90.0):
            raise bad(f"entry {i} is {pair!r}")
        az.append(a)
        el.append(e)
    if len(set(az)) != len(az):
        raise bad("duplicate azimuths")
    order = np.argsort(az)
    return HorizonMask(tuple(float(az[i]) for i in order), tuple(float(el[i]) for i in order))


def _section(ctx: _Ctx, data: dict, name: str) -> dict[str, Any]:
    raw = data.get(name)
    if not isinstance(raw, dict):
        raise ctx.error(name, None, "section missing" if raw is None else "must be a table")
    schema = SCHEMA[name]
    for key in raw:
        if key not in schema:
            raise ctx.error(name, key, "unknown key; allowed keys: " + ", ".join(schema))
    out: dict[str, Any] = {}
    for key, spec in schema.items():
        if key in raw:
            out[key] = _check_value(ctx, name, key, spec, raw[key])
        elif spec.required:
            raise ctx.error(name, key, f"required field missing; expected {spec.expected()}")
        elif spec.default is not None:
            out[key] = spec.default
    return out


def _check_qe_curve(ctx: _Ctx, name: str) -> None:
    """The named QE curve must exist (and load) now, not later in the middle of a simulation."""
    from lcsim_core import spectra

    try:
        spectra.quantum_efficiency(name)
    except InputError as exc:
        raise ctx.error("telescope", "qe_curve", exc.bare_message) from None


def parse_station(text: str, source: str = "<string>") -> Station:
    """Validate the TOML text of a station file and build a :class:`Station` (a leading UTF-8 BOM,
    as some Windows editors write, is ignored)."""
    if text.startswith("\ufeff"):
        text = text[1:]
    ctx = _Ctx(source, text)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", source=source) from None
    for name in data:
        if name not in SCHEMA:
            raise ctx.error(name, None, "unknown section; allowed: " + ", ".join(f"[{s}]" for s in SCHEMA))
    st = _section(ctx, data, "station")
    cons = _section(ctx, data, "constraints")
    tel = _section(ctx, data, "telescope")
    _check_qe_curve(ctx, tel["qe_curve"])
    sky = _section(ctx, data, "sky")
    mount = _section(ctx, data, "mount") if "mount" in data else None

    if mount is not None:
        _check_mount(ctx, mount)

    # height: ellipsoidal, or MSL plus an explicit geoid offset (h = H + N), not both
    if "height_m" in st:
        if "height_msl_m" in st or "geoid_offset_m" in st:
            raise ctx.error("station", "height_msl_m", "give either height_m (ellipsoidal) or "
                            "height_msl_m + geoid_offset_m, not both")
        height = st["height_m"]
    elif "height_msl_m" in st and "geoid_offset_m" in st:
        height = st["height_msl_m"] + st["geoid_offset_m"]
    else:
        key = "geoid_offset_m" if "height_msl_m" in st else "height_m"
        raise ctx.error("station", key, "required field missing; give height_m (metres above the WGS-84 "
                        "ellipsoid) or height_msl_m together with geoid_offset_m (metres)")

    # optics: focal length from f-number or vice versa; consistency where both are given
    D = tel["aperture_m"]
    if tel["obstruction_m"] >= D:
        raise ctx.error("telescope", "obstruction_m", f"got {tel['obstruction_m']!r}; expected metres in "
                        f"[0, aperture_m={D:g})")
    if "focal_length_m" in tel and "f_number" in tel:
        if abs(tel["focal_length_m"] - tel["f_number"] * D) > FOCAL_RTOL * tel["focal_length_m"]:
            raise ctx.error("telescope", "f_number", f"f_number * aperture_m = {tel['f_number'] * D:g} m "
                            f"disagrees with focal_length_m = {tel['focal_length_m']:g} m")
    elif "focal_length_m" in tel:
        tel["f_number"] = tel["focal_length_m"] / D
    elif "f_number" in tel:
        tel["focal_length_m"] = tel["f_number"] * D
    else:
        raise ctx.error("telescope", "focal_length_m", "required field missing; give focal_length_m "
                        "(metres) or f_number")
    derived_scale = tel["pixel_size_m"] / tel["focal_length_m"] * ARCSEC_PER_RAD
    if "pixel_scale_arcsec" in tel:
        if abs(tel["pixel_scale_arcsec"] - derived_scale) > PIXEL_SCALE_RTOL * derived_scale:
            raise ctx.error("telescope", "pixel_scale_arcsec", f"{tel['pixel_scale_arcsec']:g} arcsec disagrees "
                            f"with pixel_size_m / focal_length_m = {derived_scale:.5g} arcsec "
                            f"(tolerance {PIXEL_SCALE_RTOL:.1%})")
    else:
        tel["pixel_scale_arcsec"] = derived_scale

    return Station(name=st["name"], lat_deg=st["latitude_deg"], lon_deg=st["longitude_deg"], height_m=height,
                   constraints=Constraints(**cons), telescope=Telescope(**tel), sky=Sky(**sky),
                   mount=Mount(**mount) if mount is not None else None, source=source)


def _check_mount(ctx: _Ctx, mount: dict[str, Any]) -> None:
    """Cross-field rules of [mount]: the Sun cone needs a loud opt-out to go below
    MIN_SUN_EXCLUSION_DEG; the park position is both fields or neither."""
    sun = mount.get("sun_exclusion_deg", 30.0)
    if mount.get("sun_exclusion_off"):
        import warnings
        warnings.warn(f"{ctx.source}: [mount] sun_exclusion_off = true: the Sun exclusion cone is "
                      f"{sun:g} deg. THE DRIVER WILL POINT CLOSE TO THE SUN; only for a telescope with a "
                      f"full-aperture solar filter")
    elif sun < MIN_SUN_EXCLUSION_DEG:
        raise ctx.error("mount", "sun_exclusion_deg", f"got {sun!r}: a Sun exclusion cone below "
                        f"{MIN_SUN_EXCLUSION_DEG:g} deg (0 switches it off) needs the explicit opt-out "
                        f"sun_exclusion_off = true in [mount]")
    if ("park_az_deg" in mount) != ("park_el_deg" in mount):
        key = "park_el_deg" if "park_az_deg" in mount else "park_az_deg"
        raise ctx.error("mount", key, "give both park_az_deg and park_el_deg (where the controller parks "
                        "the telescope) or neither")


def _known() -> dict[str, Path]:
    """Station name (file stem, lower case) -> file; user files override presets."""
    found: dict[str, Path] = {}
    for d in (preset_dir(), user_dir()):
        if d.is_dir():
            for p in sorted(d.glob("*.toml")):
                found[p.stem.lower()] = p
    return found


def list_stations() -> list[str]:
    """Names of the available stations (bundled presets plus the user directory), sorted."""
    return sorted(_known())


def scan_stations() -> list[tuple[str, Station | None, InputError | None]]:
    """Every available station file, loaded: ``(name, station, None)`` for a good file and
    ``(name, None, error)`` for a bad one, so one bad file does not hide the others."""
    out = []
    for name in list_stations():
        try:
            out.append((name, load_station(name), None))
        except InputError as exc:
            out.append((name, None, exc))
    return out


def load_station(name_or_path: str | os.PathLike) -> Station:
    """Load a station by preset name (case-insensitive, e.g. ``"pogs"``) or from a TOML file path.

    A name is looked up in the user directory first, then in the bundled presets.
    Raises :class:`InputError` for an unknown name, an unreadable file or any bad field.
    """
    text_name = os.fspath(name_or_path)
    p = Path(text_name).expanduser()
    looks_like_path = p.suffix.lower() == ".toml" or os.sep in text_name or (os.altsep or "\0") in text_name
    if not looks_like_path:
        known = _known()
        if text_name.lower() not in known:
            raise InputError(f"unknown station {text_name!r}; available: {', '.join(sorted(known)) or 'none'} "
                             f"(or give a path to a .toml file; user stations go in {user_dir()})")
        p = known[text_name.lower()]
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError("station file not found", source=str(p)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read station file: {exc}", source=str(p)) from None
    return parse_station(text, source=str(p))
