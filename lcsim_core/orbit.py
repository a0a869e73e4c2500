"""Two-line element sets: parsing with full validation, catalogs with TLE histories, and
vectorized SGP4 propagation (sgp4's ``SatrecArray``, WGS-72 constants as the TLE standard).

Parsing (:func:`parse_tles`, :func:`read_tle_file`) accepts 2-line and 3-line (named; an
optional ``"0 "`` prefix on the name line as Space-Track writes it) sets, blank lines between
sets, trailing whitespace and CR/LF line ends. Every element set is checked column by column
(line numbers '1'/'2', 69 columns, the blanks between fields, matching catalogue numbers,
modulo-10 checksums with '-' counting 1, field formats and ranges, epoch) and any problem
raises :class:`~lcsim_core.errors.InputError` naming the file, the line number and the field.

Propagation (:func:`propagate`) follows thesis section 2.1.1 for TLE histories: each time is
propagated from the nearest past and the nearest future element set of that object and the
positions are interpolated linearly in time; with one neighbour only (before the first or
after the last epoch) that set is used alone. Where the two sets' positions disagree by more
than ``max_blend_separation_m`` (default 100 km) the linear blend would cut the chord of the
orbit (two GEO sets years apart put a blend thousands of km inside the orbit), so the nearest
set is used alone there; 100 km of disagreement bounds the chord's radial dip to d²/(8r),
under 0.2 km for any Earth orbit. The element age at each time is reported.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from astropy.time import Time
from sgp4.api import SGP4_ERRORS, WGS72, Satrec, SatrecArray

from .errors import InputError
from .frames import apply_matrix, teme_to_gcrs_matrix
from .time import as_time, quiet_eop

__all__ = ["TLE", "parse_tles", "read_tle_file", "Catalog", "CatalogObject", "OrbitStates",
           "replicate_catalog", "interp_step_s",
           "propagate", "SGP4_ERRORS", "MAX_MEAN_MOTION_REV_DAY"]

TLE_LINE_LENGTH = 69
MAX_MEAN_MOTION_REV_DAY = 20.0
"""Upper limit accepted for the mean motion: an orbit grazing the surface makes ~17 rev/day."""

_ALPHA5 = "ABCDEFGHJKLMNPQRSTUVWXYZ"  # I and O are not used


@dataclass(frozen=True, eq=False)
class TLE:
    """One validated element set. Angles in degrees as in the TLE, mean motion in rev/day.

    ``epoch`` is the UTC epoch (astropy ``Time``), ``epoch_jd``/``epoch_fr`` its two-part
    Julian date; ``lineno`` the file line of line 1; ``satrec`` the sgp4 ``Satrec`` (WGS-72).
    """

    name: str | None
    satnum: int
    line1: str
    line2: str
    source: str
    lineno: int
    classification: str
    intl_designator: str
    epoch_year: int
    epoch_day: float
    ndot_rev_day2: float
    nddot_rev_day3: float
    bstar_per_earth_radius: float
    ephemeris_type: int
    element_number: int
    inclination_deg: float
    raan_deg: float
    eccentricity: float
    arg_perigee_deg: float
    mean_anomaly_deg: float
    mean_motion_rev_day: float
    rev_number: int
    satrec: Satrec = field(repr=False)

    @property
    def epoch_jd(self) -> float:
        """Whole part of the UTC Julian date of the epoch (days)."""
        return self.satrec.jdsatepoch

    @property
    def epoch_fr(self) -> float:
        """Fractional part of the UTC Julian date of the epoch (days)."""
        return self.satrec.jdsatepochF

    @cached_property
    def epoch(self) -> Time:
        """Epoch of the elements, astropy Time (UTC)."""
        with quiet_eop():
            return Time(self.epoch_jd, self.epoch_fr, format="jd", scale="utc")

    @property
    def label(self) -> str:
        """Name if the set had one, else the catalogue number."""
        return self.name if self.name else str(self.satnum)


def _checksum(line: str) -> int:
    return sum(int(c) if c in "0123456789" else (1 if c == "-" else 0) for c in line[:68]) % 10


class _Line:
    """Field reader for one TLE line; errors name file, line number, field and columns."""

    def __init__(self, text: str, source: str, lineno: int, which: str):
        self.text, self.source, self.lineno, self.which = text, source, lineno, which

    def fail(self, fieldname: str, msg: str):
        raise InputError(msg, source=self.source, line=self.lineno, field=fieldname)

    def cols(self, a: int, b: int) -> str:
        """Columns a..b (1-based, inclusive)."""
        return self.text[a - 1:b]

    def match(self, a: int, b: int, pattern: str, fieldname: str, expected: str) -> str:
        s = self.cols(a, b)
        if not re.fullmatch(pattern, s):
            self.fail(fieldname, f"columns {a}-{b} of TLE line {self.which} read {s!r}; "
                                 f"expected {expected}")
        return s

    def number(self, a: int, b: int, fieldname: str, lo: float, hi: float, *,
               hi_open: bool = False, unit: str = "") -> float:
        s = self.match(a, b, r" *[+-]?(\d+\.?\d*|\.\d+) *", fieldname, "a decimal number")
        v = float(s)
        if not (lo <= v and (v < hi if hi_open else v <= hi)):
            self.fail(fieldname, f"value {v:g}{unit} is out of range "
                                 f"[{lo:g}, {hi:g}{')' if hi_open else ']'}")
        return v

    def exp_number(self, a: int, b: int, fieldname: str) -> float:
        """Implied-decimal exponent field such as ' 15393-3' (= 0.15393e-3)."""
        s = self.match(a, b, r" *[+-]? *\d{1,5}[+-]\d", fieldname,
                       "an implied-decimal number with exponent such as ' 12345-3'")
        body = s.replace(" ", "")
        sign = -1.0 if body[0] == "-" else 1.0
        body = body.lstrip("+-")
        return sign * float("0." + body[:-2]) * 10.0 ** int(body[-2:])

    def integer(self, a: int, b: int, fieldname: str, *, blank_ok: bool = True) -> int:
        s = self.match(a, b, r" *\d*" if blank_ok else r" *\d+", fieldname,
                       "digits (right-justified)")
        return int(s) if s.strip() else 0

    def blank(self, col: int):
        if self.text[col - 1] != " ":
            self.fail("format", f"column {col} of TLE line {self.which} must be blank, "
                                f"found {self.text[col - 1]!r}")


def _satnum(line: _Line) -> int:
    s = line.match(3, 7, r"[ \d]{4}\d|[A-HJ-NP-Z]\d{4}", "satnum",
                   "a catalogue number (5 digits, or Alpha-5: letter + 4 digits)")
    if s[0] in _ALPHA5:
        return (10 + _ALPHA5.index(s[0])) * 10000 + int(s[1:])
    return int(s.replace(" ", "0"))


def _parse_pair(name: str | None, l1: str, l2: str, source: str, n1: int, n2: int) -> TLE:
    """Validate and parse one element set (lines already stripped of trailing whitespace)."""
    a = _Line(l1, source, n1, "1")
    b = _Line(l2, source, n2, "2")
    for ln in (a, b):
        if not ln.text.isascii() or not ln.text.isprintable():
            ln.fail("format", f"TLE line {ln.which} contains non-ASCII or control characters")
        if len(ln.text) != TLE_LINE_LENGTH:
            ln.fail("length", f"TLE line {ln.which} has {len(ln.text)} characters, expected "
                              f"{TLE_LINE_LENGTH} (truncated or malformed line?)")
        if ln.text[0] != ln.which:
            ln.fail("line number", f"expected TLE line number '{ln.which}' in column 1, found "
                                   f"{ln.text[0]!r}")
        found, want = int(ln.text[68]) if ln.text[68] in "0123456789" else None, \
            _checksum(ln.text)
        if found is None:
            ln.fail("checksum", f"column 69 must be the checksum digit, found {ln.text[68]!r}")
        if found != want:
            ln.fail("checksum", f"checksum of TLE line {ln.which} is {want} but the line says "
                                f"{found} (modulo-10 sum of digits, '-' counts 1)")
    for col in (2, 9, 18, 33, 44, 53, 62, 64):
        a.blank(col)
    for col in (2, 8, 17, 26, 34, 43, 52):
        b.blank(col)
    satnum = _satnum(a)
    if _satnum(b) != satnum:
        b.fail("satnum", f"catalogue number {b.cols(3, 7).strip()} on line 2 does not match "
                         f"{a.cols(3, 7).strip()} on line 1")
    classification = a.match(8, 8, r"[UCS ]", "classification", "'U', 'C', 'S' or blank")
    intl = a.match(10, 17, r"[ A-Z0-9]{8}", "intl designator",
                   "an international designator (letters, digits, blanks)").strip()
    yy = int(a.match(19, 20, r"\d\d", "epoch year", "two digits"))
    year = 1900 + yy if yy >= 57 else 2000 + yy
    leap = (year % 4 == 0 and year % 100 != 0) or year % 400 == 0
    day = a.number(21, 32, "epoch day", 1.0, 367.0 if leap else 366.0, hi_open=True)
    ndot = a.number(34, 43, "ndot", -1.0, 1.0)  # rev/day^2 / 2; |value| >= 1 is not a real orbit
    nddot = a.exp_number(45, 52, "nddot")
    bstar = a.exp_number(54, 61, "bstar")
    eph = a.match(63, 63, r"[ \d]", "ephemeris type", "a digit or blank")
    elnum = a.integer(65, 68, "element number")
    incl = b.number(9, 16, "inclination", 0.0, 180.0, unit=" deg")
    raan = b.number(18, 25, "raan", 0.0, 360.0, unit=" deg")
    ecc_s = b.match(27, 33, r" *\d+", "eccentricity", "7 digits with implied leading decimal "
                                                      "point (e.g. 0009520)")
    ecc = float("0." + ecc_s.replace(" ", "0"))
    argp = b.number(35, 42, "arg perigee", 0.0, 360.0, unit=" deg")
    mo = b.number(44, 51, "mean anomaly", 0.0, 360.0, unit=" deg")
    nmean = b.number(53, 63, "mean motion", 0.0, MAX_MEAN_MOTION_REV_DAY, unit=" rev/day")
    if nmean <= 0.0:
        b.fail("mean motion", "mean motion must be positive (rev/day)")
    revnum = b.integer(64, 68, "rev number")

    sat = Satrec.twoline2rv(l1, l2, WGS72)
    if sat.error:
        b.fail("elements", f"SGP4 rejects these elements: {SGP4_ERRORS.get(sat.error, '?')} "
                           f"(code {sat.error})")
    # sgp4 re-reads the columns itself: make sure it saw the same numbers. The drag terms
    # are compared relatively (they are small): sgp4 reads a right-justified 4-digit BSTAR
    # such as '  1027-3' as NaN, which would propagate to NaN positions with error code 0.
    rev_day_per_rad_min = 1440.0 / (2 * np.pi)
    mismatch = [nm for nm, x, y, scale in (
        ("inclination", np.degrees(sat.inclo), incl, 1.0), ("eccentricity", sat.ecco, ecc, 1.0),
        ("mean motion", sat.no_kozai * rev_day_per_rad_min, nmean, 1.0),
        ("epoch day", sat.epochdays, day, 1.0),
        ("ndot", sat.ndot * 1440.0 * rev_day_per_rad_min, ndot, 0.0),
        ("nddot", sat.nddot * 1440.0 ** 2 * rev_day_per_rad_min, nddot, 0.0),
        ("bstar", sat.bstar, bstar, 0.0))
        if not abs(x - y) <= 1e-9 * max(scale, abs(y)) + 1e-300]
    if mismatch or sat.satnum != satnum:
        where = mismatch[0] if mismatch else "satnum"
        (a if where in ("epoch day", "ndot", "nddot", "bstar") else b).fail(
            where, "the sgp4 library reads this field differently from the TLE columns; "
                   "the line is not in the standard fixed-column format")
    return TLE(name=name, satnum=satnum, line1=l1, line2=l2, source=source, lineno=n1,
               classification=classification.strip() or "U", intl_designator=intl,
               epoch_year=year, epoch_day=day, ndot_rev_day2=2.0 * ndot,
               nddot_rev_day3=6.0 * nddot, bstar_per_earth_radius=bstar,
               ephemeris_type=int(eph) if eph.strip() else 0, element_number=elnum,
               inclination_deg=incl, raan_deg=raan, eccentricity=ecc, arg_perigee_deg=argp,
               mean_anomaly_deg=mo, mean_motion_rev_day=nmean, rev_number=revnum, satrec=sat)


def _is_line(text: str, which: str) -> bool:
    return len(text) >= 2 and text[0] == which and text[1] == " "


#: Lines between two progress reports of :func:`parse_tles`.
PROGRESS_EVERY_LINES = 30_000


def parse_tles(text: str, source: str = "<string>", progress=None) -> list[TLE]:
    """Parse 2-line and 3-line element sets from ``text``; ``source`` names it in errors.

    A name line is any line that is not a TLE line 1/2 and is followed by a line 1; a
    leading ``"0 "`` on it is dropped; a leading UTF-8 byte-order mark is ignored. Raises
    :class:`InputError` on the first problem. ``progress`` (the :mod:`lcsim_core.progress`
    protocol) gets a ``ProgressEvent("read TLE", done_lines, total_lines, item=source)`` every
    :data:`PROGRESS_EVERY_LINES` lines and at the end (a 200 MB file has ~3.8 M lines).
    """
    if not isinstance(text, str):
        raise InputError(f"expected text, got {type(text).__name__}", source=source)
    if text.startswith("\ufeff"):
        text = text[1:]
    lines = [(i + 1, ln.rstrip()) for i, ln in enumerate(text.splitlines())]
    lines = [(n, ln) for n, ln in lines if ln.strip()]
    out: list[TLE] = []
    i = 0
    next_report = PROGRESS_EVERY_LINES
    if progress is not None:
        from .progress import ProgressEvent
    while i < len(lines):
        if progress is not None and i >= next_report:
            progress(ProgressEvent("read TLE", i, len(lines), item=source))
            next_report = i + PROGRESS_EVERY_LINES
        n0, ln0 = lines[i]
        name = None
        full_line1 = _is_line(ln0, "1") and len(ln0) == TLE_LINE_LENGTH
        if not _is_line(ln0, "1") or (not full_line1 and i + 1 < len(lines)
                                       and _is_line(lines[i + 1][1], "1")):
            if _is_line(ln0, "2"):
                raise InputError("TLE line 2 without a preceding line 1", source=source,
                                 line=n0, field="line number")
            name = ln0.strip()
            if name.startswith("0 "):
                name = name[2:].strip()
            if not name.isprintable():
                raise InputError("name line contains control characters", source=source,
                                 line=n0, field="name")
            i += 1
            if i >= len(lines):
                raise InputError(f"name line {name!r} is not followed by a TLE (truncated file?)",
                                 source=source, line=n0, field="line 1")
            n0, ln0 = lines[i]
            if not _is_line(ln0, "1"):
                raise InputError(f"expected TLE line 1 (starting '1 ') after the name line, "
                                 f"found {ln0[:20]!r}", source=source, line=n0,
                                 field="line number")
        if i + 1 >= len(lines):
            raise InputError("TLE line 1 is not followed by line 2 (truncated file?)",
                             source=source, line=n0, field="line 2")
        n1, ln1 = lines[i + 1]
        if not _is_line(ln1, "2"):
            raise InputError(f"expected TLE line 2 (starting '2 ') after line 1, found "
                             f"{ln1[:20]!r}", source=source, line=n1, field="line number")
        out.append(_parse_pair(name, ln0, ln1, source, n0, n1))
        i += 2
    if progress is not None:
        progress(ProgressEvent("read TLE", len(lines), len(lines), item=source))
    return out


_BOM = b"\xef\xbb\xbf"


def read_tle_file(path, progress=None) -> list[TLE]:
    """Read a 2-line or 3-line TLE file (ASCII; a leading UTF-8 BOM is ignored); errors name the
    file and line. ``progress``: see :func:`parse_tles`."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise InputError("TLE file not found", source=str(p)) from None
    except OSError as exc:
        raise InputError(f"cannot read TLE file: {exc.strerror}", source=str(p)) from None
    body = raw[len(_BOM):] if raw.startswith(_BOM) else raw
    try:
        text = body.decode("ascii", errors="strict")
    except UnicodeDecodeError as exc:
        line = body[:exc.start].count(b"\n") + 1
        raise InputError("TLE file is not ASCII text", source=str(p), line=line,
                         field="encoding") from None
    tles = parse_tles(text, source=str(p), progress=progress)
    if not tles:
        raise InputError("no element sets in TLE file", source=str(p))
    return tles


@dataclass
class CatalogObject:
    """One object: its catalogue number, display name and element sets sorted by epoch."""

    satnum: int
    name: str
    tles: list[TLE]

    @cached_property
    def epochs_jd(self) -> np.ndarray:
        """UTC Julian dates of the element sets (float64, ~20 microsecond resolution)."""
        return np.array([x.epoch_jd + x.epoch_fr for x in self.tles])


class Catalog:
    """Element sets grouped by catalogue number (TLE histories), in first-seen order.

    Sets with the same object and the same epoch are duplicates: the later one in the input
    wins. ``objects`` lists :class:`CatalogObject`; ``names`` and ``satnums`` are parallel lists.
    """

    def __init__(self, tles):
        groups: dict[int, dict[float, TLE]] = {}
        for x in tles:
            groups.setdefault(x.satnum, {})[x.epoch_jd + x.epoch_fr] = x
        self.objects: list[CatalogObject] = []
        for satnum, by_epoch in groups.items():
            ordered = [by_epoch[k] for k in sorted(by_epoch)]
            self.objects.append(CatalogObject(satnum, ordered[-1].label, ordered))

    @classmethod
    def from_file(cls, path, progress=None) -> "Catalog":
        """Catalog of all element sets in a TLE file (``progress``: see :func:`read_tle_file`)."""
        return cls(read_tle_file(path, progress=progress))

    @classmethod
    def from_text(cls, text: str, source: str = "<string>") -> "Catalog":
        return cls(parse_tles(text, source))

    def __len__(self) -> int:
        return len(self.objects)

    def __iter__(self):
        return iter(self.objects)

    @property
    def names(self) -> list[str]:
        return [o.name for o in self.objects]

    @property
    def satnums(self) -> list[int]:
        return [o.satnum for o in self.objects]

    def select(self, keys) -> "Catalog":
        """Sub-catalog of the objects whose satnum or name is in ``keys`` (InputError if one
        is unknown)."""
        want = list(keys)
        by = {o.satnum: o for o in self.objects} | {o.name: o for o in self.objects}
        missing = [k for k in want if k not in by]
        if missing:
            raise InputError(f"unknown object(s) {missing}; catalog has {self.names}",
                             field="object")
        return Catalog([x for k in want for x in by[k].tles])


def _with_checksum(line68: str) -> str:
    return line68[:68] + str(_checksum(line68))


def replicate_catalog(catalog: Catalog, n_objects: int, rng: np.random.Generator, *,
                      spread_deg: float = 20.0, first_satnum: int = 80000) -> Catalog:
    """A synthetic catalog of ``n_objects`` for load tests: copies of the latest element set
    of each object (round robin) with RAAN and mean anomaly shifted uniformly within
    +-``spread_deg`` and new catalogue numbers from ``first_satnum``. The lines are rewritten
    with valid checksums and parsed again, so every set passes the full validation."""
    if n_objects < 0 or first_satnum + n_objects > 100000:
        raise InputError("replicate_catalog: need 0 <= n_objects and satnums below 100000",
                         field="n_objects")
    base = [o.tles[-1] for o in catalog.objects]
    text = []
    for i in range(n_objects):
        x = base[i % len(base)]
        raan = (x.raan_deg + rng.uniform(-spread_deg, spread_deg)) % 360.0
        mo = (x.mean_anomaly_deg + rng.uniform(-spread_deg, spread_deg)) % 360.0
        sat = f"{first_satnum + i:05d}"
        l1 = _with_checksum(x.line1[:2] + sat + x.line1[7:68])
        l2 = (x.line2[:2] + sat + x.line2[7:17] + f"{raan:8.4f}" + x.line2[25:43]
              + f"{mo:8.4f}" + x.line2[51:68])
        text += [f"{x.label} #{i}", l1, _with_checksum(l2)]
    return Catalog(parse_tles("\n".join(text), source="<replicate_catalog>"))


@dataclass
class OrbitStates:
    """SGP4 states of k objects at n times.

    r_gcrs_m, v_gcrs_mps: (k, n, 3) in m and m/s (NaN where SGP4 failed; the velocities are
    None with ``propagate(..., with_velocity=False)``); r_teme_m, v_teme_mps: the same in
    TEME, computed on first access; error: (k, n) SGP4 error codes (0 = ok, see
    ``SGP4_ERRORS``); element_age_days: (k, n), time minus the epoch of the nearest element set
    used (positive: elements older than t); t: the times (n); satnums, names: per object;
    teme_to_gcrs: the rotation matrices (n, 3, 3) at t.
    """

    t: Time
    satnums: list[int]
    names: list[str]
    r_gcrs_m: np.ndarray
    v_gcrs_mps: np.ndarray | None
    error: np.ndarray
    element_age_days: np.ndarray
    teme_to_gcrs: np.ndarray = field(repr=False)

    @cached_property
    def r_teme_m(self) -> np.ndarray:
        """Positions (k, n, 3) in TEME, m."""
        return apply_matrix(np.swapaxes(self.teme_to_gcrs, 1, 2), self.r_gcrs_m)

    @cached_property
    def v_teme_mps(self) -> np.ndarray | None:
        """Velocities (k, n, 3) in TEME (rotated like positions), m/s; None if not computed."""
        if self.v_gcrs_mps is None:
            return None
        return apply_matrix(np.swapaxes(self.teme_to_gcrs, 1, 2), self.v_gcrs_mps)


def _sgp4(satrecs: list[Satrec], jd: np.ndarray, fr: np.ndarray,
          mat: np.ndarray | None = None):
    """SatrecArray propagation: (R, n) errors, (R, n, 3) km and km/s, in TEME, or rotated by
    ``mat`` (n, 3, 3) when given."""
    e, r, v = SatrecArray(satrecs).sgp4(jd, fr)
    if mat is not None:
        r, v = apply_matrix(mat, r), apply_matrix(mat, v)
    return e, r, v


def _teme_to_gcrs_at(jd: np.ndarray, fr: np.ndarray) -> np.ndarray:
    with quiet_eop():
        return teme_to_gcrs_matrix(Time(jd, fr, format="jd", scale="utc"))


_MU_WGS72_M3_S2 = 398600.8e9
_LAGRANGE_NODES = 8  # degree-7 interpolation on nodes -3..4 around each interval
# max over [0, 1] of |prod_{j=-3..4} (x - j)| / 8!  (at x = 1/2)
_LAGRANGE_CONST = (3.5 * 2.5 * 1.5 * 0.5) ** 2 / 40320.0
_INTERP_SAFETY = 1000.0  # margin for eccentric orbits and SGP4 perturbations (see tests)


def interp_step_s(satrecs: list[Satrec], tol_m: float) -> np.ndarray:
    """Largest node spacing (s) per element set for which degree-7 Lagrange interpolation of
    SGP4 positions stays within ``tol_m`` metres.

    Error model: ``C r_p (w_p h)**8`` with the perigee radius ``r_p``, the perigee angular
    rate ``w_p = sqrt(mu (1 + e) / r_p**3)`` and ``C`` the 8-point Lagrange constant times a
    safety factor of 1000 that covers the faster-growing derivatives of eccentric orbits; the
    tests check the real error against direct SGP4 for LEO, GEO, HEO and GTO orbits.
    """
    n_rad_s = np.array([s.no_kozai for s in satrecs], dtype=float) / 60.0
    ecc = np.array([s.ecco for s in satrecs], dtype=float)
    a_m = (_MU_WGS72_M3_S2 / n_rad_s ** 2) ** (1 / 3)
    rp = a_m * (1.0 - ecc)
    wp = np.sqrt(_MU_WGS72_M3_S2 * (1.0 + ecc) / rp ** 3)
    h = (tol_m / (_LAGRANGE_CONST * _INTERP_SAFETY * rp)) ** 0.125 / wp
    # deep-space resonance (SDP4 dsinit: 1-day for 0.8-1.2 rev/day, 12-h for 1.89-2.11
    # rev/day with e >= 0.5): the resonance integrator is piecewise polynomial in time
    # (720 min steps) and its higher derivatives jump, so use a quarter of the step there
    rev_day = n_rad_s * 86400.0 / (2 * np.pi)
    resonant = ((rev_day > 0.8) & (rev_day < 1.2)) | ((rev_day > 1.89) & (rev_day < 2.11)
                                                     & (ecc >= 0.5))
    return np.where(resonant, 0.25 * h, h)


def _lagrange_weights(q: int) -> np.ndarray:
    """Weights (q, 8) of nodes -3..4 for positions x = p/q (p = 0..q-1) inside interval
    [0, 1]."""
    nodes = np.arange(_LAGRANGE_NODES) - 3.0
    x = np.arange(q) / q
    w = np.empty((q, _LAGRANGE_NODES))
    for j, xj in enumerate(nodes):
        others = np.delete(nodes, j)
        w[:, j] = np.polyval(np.poly(others) / np.prod(xj - others), x)
    return w


def _uniform_step_s(jd: np.ndarray, fr: np.ndarray) -> float | None:
    """The step (s) if the times are a uniform increasing grid (to 1 microsecond), else None."""
    if len(jd) < 3:
        return None
    t_s = ((jd - jd[0]) + (fr - fr[0])) * 86400.0
    d = np.diff(t_s)
    step = (t_s[-1] - t_s[0]) / (len(t_s) - 1)
    if step <= 0 or np.abs(d - step).max() > 1e-6:
        return None
    return float(step)


def _sgp4_gcrs(satrecs: list[Satrec], jd: np.ndarray, fr: np.ndarray, mat: np.ndarray,
               tol_m: float | None, with_velocity: bool = True):
    """SGP4 states rotated to GCRS (``mat``: TEME -> GCRS at the times), km and km/s.

    With ``tol_m`` and a uniform time grid, SGP4 runs only on a coarser node grid (an integer
    multiple q of the time step) per group of element sets, the node states are rotated to
    GCRS there (the rotation changes only by precession-nutation, so M(t) r(t) is as smooth
    as r(t)) and interpolated with degree-7 Lagrange polynomials. A set is propagated
    directly where q would be below 4. A state gets the worst SGP4 error code of the 8 nodes
    that make it. Without ``with_velocity`` the velocities are None."""
    n, nrec = len(jd), len(satrecs)
    step = _uniform_step_s(jd, fr) if tol_m is not None else None
    q = np.zeros(nrec, dtype=np.int64)
    if step is not None and nrec:
        ratio = interp_step_s(satrecs, tol_m) / step
        q = np.where(ratio >= 4, np.minimum(np.floor(ratio), n), 0).astype(np.int64)
    err = np.empty((nrec, n), dtype=np.uint8)
    r = np.empty((nrec, n, 3))
    v = np.empty((nrec, n, 3)) if with_velocity else None
    direct = np.flatnonzero(q == 0)
    if len(direct):
        e_d, r_d, v_d = _sgp4([satrecs[i] for i in direct], jd, fr, mat)
        err[direct], r[direct] = e_d, r_d
        if with_velocity:
            v[direct] = v_d
    for qg in np.unique(q[q > 0]):
        rows = np.flatnonzero(q == qg)
        h_days = qg * step / 86400.0
        m = -(-n // qg)  # intervals
        k = np.arange(m + _LAGRANGE_NODES - 1) - 3.0  # node k sits at t0 + (k - 3) h
        jd_n, fr_n = np.full(len(k), jd[0]), fr[0] + k * h_days
        e_n, r_n, v_n = _sgp4([satrecs[i] for i in rows], jd_n, fr_n,
                              _teme_to_gcrs_at(jd_n, fr_n))
        w = _lagrange_weights(int(qg))
        win_e = np.lib.stride_tricks.sliding_window_view(e_n, _LAGRANGE_NODES, axis=1)
        err[rows] = np.repeat(win_e.max(axis=-1), qg, axis=1)[:, :n]
        for src, dst in ((r_n, r), (v_n, v))[:2 if with_velocity else 1]:
            win = np.lib.stride_tricks.sliding_window_view(src, _LAGRANGE_NODES, axis=1)
            out = np.matmul(w, np.swapaxes(win, 2, 3))  # (q, 8) @ (R, m, 8, 3) -> (R, m, q, 3)
            dst[rows] = out.reshape(len(rows), m * qg, 3)[:, :n]
    return err, r, v


def propagate(catalog: Catalog, t, *, interp_tol_m: float | None = 0.01,
              with_velocity: bool = True, max_blend_separation_m: float | None = 100e3) -> OrbitStates:
    """Propagate every object of ``catalog`` to times ``t`` with SGP4 (WGS-72), rotate to GCRS.

    TLE histories: per time, the nearest past and future element sets are propagated and the
    states interpolated linearly in time between their epochs (thesis 2.1.1); one neighbour
    only: that set alone. Where the two sets' positions are more than
    ``max_blend_separation_m`` apart (None: no limit, the thesis as printed) the nearest set
    is used alone (see the module docstring).

    Fast path: when ``t`` is a uniform grid (as :func:`lcsim_core.time.time_grid` makes) and
    ``interp_tol_m`` is not None, SGP4 runs on a coarser node grid per element set and the
    states are interpolated (degree-7 Lagrange) to ``t``; positions stay within
    ``interp_tol_m`` metres of direct SGP4 (tested; the error model is conservative, real
    errors are 10-1000x smaller) except within a few node steps of a discontinuity of SGP4
    itself (seen: an 18 m jump for a near-equatorial GEO in the deep-space Lyddane branch),
    where the error is bounded by the jump. Tolerances below ~1 cm are limited by SGP4's own
    few-millimetre jumps at the 720 min steps of the deep-space resonance integrator.
    ``interp_tol_m=None`` propagates every time directly.

    ``with_velocity=False`` skips the velocities (``v_teme_mps``/``v_gcrs_mps`` are None):
    less time and memory for planning, which needs positions only.
    """
    if isinstance(catalog, (list, tuple)):
        catalog = Catalog(catalog)
    t = as_time(t)
    t = t.reshape(-1) if t.isscalar else t.ravel()
    with quiet_eop():
        utc = t.utc
    jd, fr = np.asarray(utc.jd1, dtype=np.float64), np.asarray(utc.jd2, dtype=np.float64)
    tjd = jd + fr
    k, n = len(catalog), len(jd)

    # Rows to propagate: row j is object j's first needed set, extra sets of histories go
    # after row k-1. lut maps an object's set index to its row (-1: not needed).
    satrecs: list[Satrec] = []
    extras: list[Satrec] = []
    plans = []
    for obj in catalog.objects:
        satrecs.append(obj.tles[0].satrec)
        if len(obj.tles) == 1:
            plans.append(None)
            continue
        ep = obj.epochs_jd
        past = np.searchsorted(ep, tjd, side="right") - 1
        fut = past + 1
        used = np.unique(np.concatenate([past[past >= 0], fut[fut < len(ep)]]))
        lut = np.full(len(ep), -1)
        lut[used[0]] = len(satrecs) - 1
        satrecs[-1] = obj.tles[used[0]].satrec
        for i in used[1:]:
            lut[i] = k + len(extras)
            extras.append(obj.tles[i].satrec)
        plans.append((past, fut, lut))
    mat = teme_to_gcrs_matrix(t)
    if k:
        err, r_km, v_kms = _sgp4_gcrs(satrecs + extras, jd, fr, mat,
                                      None if interp_tol_m is None else float(interp_tol_m),
                                      with_velocity)
    else:
        err, r_km, v_kms = np.zeros((0, n), np.uint8), np.zeros((0, n, 3)), np.zeros((0, n, 3))
    if not with_velocity:
        v_kms = None

    r, e = r_km[:k], err[:k].astype(np.int16)
    v = None if v_kms is None else v_kms[:k]
    age = np.empty((k, n))
    cols = np.arange(n)
    for j, (obj, plan) in enumerate(zip(catalog.objects, plans)):
        if plan is None:
            age[j] = (jd - obj.tles[0].epoch_jd) + (fr - obj.tles[0].epoch_fr)
            continue
        past, fut, lut = plan
        ep = obj.epochs_jd
        has_p, has_f = past >= 0, fut < len(ep)
        both = has_p & has_f
        p_i = np.where(has_p, past, fut)  # one neighbour only: both indices name it
        f_i = np.where(has_f, fut, past)
        nearest = np.where(np.abs(tjd - ep[p_i]) <= np.abs(tjd - ep[f_i]), p_i, f_i)
        if max_blend_separation_m is not None:
            sep_km = np.linalg.norm(r_km[lut[p_i], cols] - r_km[lut[f_i], cols], axis=-1)
            far = both & ~(sep_km <= max_blend_separation_m / 1e3)   # NaN (SGP4 error) too
            p_i, f_i, both = np.where(far, nearest, p_i), np.where(far, nearest, f_i), both & ~far
        rp, rf = lut[p_i], lut[f_i]
        w = np.where(both, (tjd - ep[p_i]) / np.where(both, ep[f_i] - ep[p_i], 1.0), 0.0)
        r[j] = (1.0 - w[:, None]) * r_km[rp, cols] + w[:, None] * r_km[rf, cols]
        if v is not None:
            v[j] = (1.0 - w[:, None]) * v_kms[rp, cols] + w[:, None] * v_kms[rf, cols]
        e_p, e_f = err[rp, cols], err[rf, cols]
        e[j] = np.where((w < 1.0) & (e_p != 0), e_p, np.where(w > 0.0, e_f, 0))
        age[j] = tjd - ep[nearest]

    bad = e != 0
    out = []
    for x in (r, v):
        if x is not None:
            x = x if len(x) == len(r_km) else np.ascontiguousarray(x)  # drop history extras
            x *= 1e3  # km -> m in place
            x[bad] = np.nan  # sgp4 returns numbers for some failures (e.g. decayed)
        out.append(x)
    return OrbitStates(t=t, satnums=catalog.satnums, names=catalog.names, r_gcrs_m=out[0],
                       v_gcrs_mps=out[1], error=e, element_age_days=age, teme_to_gcrs=mat)
