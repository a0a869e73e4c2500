"""Fuzz the TLE parser (hypothesis, derandomized): whatever the text, parse_tles either
returns element sets or raises the documented InputError, never anything else; valid sets
built from random in-range fields parse back to the same numbers."""
from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lcsim_core.errors import InputError
from lcsim_core.orbit import parse_tles
from lcsim_core.paths import TLE_DIR

SETTINGS = settings(max_examples=600, derandomize=True, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow])

BASE = (TLE_DIR / "celestrak-weather-2024-06-17.tle").read_text().splitlines()[:6]
TLE_CHARS = st.sampled_from(list("0123456789 +-.ABCUSZ\t\u00e9\x00"))


def fix_checksum(line: str) -> str:
    if len(line) < 69:
        return line
    total = sum(int(c) if c in "0123456789" else (c == "-") for c in line[:68])
    return line[:68] + str(total % 10) + line[69:]


def parse_or_input_error(text: str):
    try:
        return parse_tles(text, "fuzz.tle")
    except InputError as exc:
        assert exc.source == "fuzz.tle" and str(exc)
        return None


@SETTINGS
@given(st.text(max_size=400))
def test_arbitrary_text(text):
    parse_or_input_error(text)


@st.composite
def mutated(draw):
    """The bundled 3-line sets with random edits; checksums repaired half of the time so
    the field checks behind the checksum are reached."""
    lines = list(BASE)
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(lines) - 1))
        ln = lines[i]
        pos = draw(st.integers(0, max(0, len(ln))))
        op = draw(st.sampled_from(["replace", "insert", "delete", "truncate", "drop_line"]))
        if op == "replace" and pos < len(ln):
            ln = ln[:pos] + draw(TLE_CHARS) + ln[pos + 1:]
        elif op == "insert":
            ln = ln[:pos] + draw(TLE_CHARS) + ln[pos:]
        elif op == "delete":
            ln = ln[:pos] + ln[pos + 1:]
        elif op == "truncate":
            ln = ln[:pos]
        elif op == "drop_line" and len(lines) > 1:
            del lines[i]
            continue
        lines[i] = ln
    if draw(st.booleans()):
        lines = [fix_checksum(ln) if ln[:2] in ("1 ", "2 ") else ln for ln in lines]
    return "\n".join(lines) + draw(st.sampled_from(["", "\n", "\r\n", "  \n\n"]))


@SETTINGS
@given(mutated())
def test_mutated_sets(text):
    out = parse_or_input_error(text)
    if out is not None:  # accepted: every set must be physically valid
        for x in out:
            assert 0 <= x.inclination_deg <= 180 and 0 <= x.eccentricity < 1
            assert 0 < x.mean_motion_rev_day < 20 and np.isfinite(x.bstar_per_earth_radius)
            # sgp4 propagates what it read itself: the same drag terms (not NaN)
            assert abs(x.satrec.bstar - x.bstar_per_earth_radius) <= 1e-9 * abs(x.bstar_per_earth_radius)
            xpdotp = 1440.0 / (2 * np.pi)
            assert abs(x.satrec.ndot * 1440.0 * xpdotp - x.ndot_rev_day2 / 2) <= 1e-9 * abs(x.ndot_rev_day2)
            assert abs(x.satrec.nddot * 1440.0 ** 2 * xpdotp - x.nddot_rev_day3 / 6) <= 1e-9 * abs(x.nddot_rev_day3)
            assert len(x.line1) == 69 and len(x.line2) == 69


@st.composite
def field_mutated(draw):
    """Same-length character replacements inside lines 1/2 with the checksum repaired: every
    example reaches the column-by-column field validation."""
    lines = list(BASE[:3])
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.sampled_from([1, 2]))
        pos = draw(st.integers(0, 67))
        lines[i] = fix_checksum(lines[i][:pos] + draw(TLE_CHARS) + lines[i][pos + 1:])
    return "\n".join(lines)


@SETTINGS
@given(field_mutated())
def test_field_mutations(text):
    test_mutated_sets.hypothesis.inner_test(text)


def _fmt_exp(v: float) -> str:
    """TLE implied-decimal exponent format, e.g. 1.5393e-4 -> ' 15393-3'."""
    if v == 0:
        return " 00000+0"
    exp = int(np.floor(np.log10(abs(v)))) + 1
    mant = int(round(abs(v) / 10.0 ** exp * 1e5))
    if mant == 100000:
        mant, exp = 10000, exp + 1
    return f"{'-' if v < 0 else ' '}{mant:05d}{'-' if exp < 0 else '+'}{abs(exp)}"


@SETTINGS
@given(satnum=st.integers(1, 99999), year=st.integers(0, 99),
       day=st.floats(1.0, 365.99999999), ndot=st.floats(-0.0099, 0.0099),
       bstar=st.floats(-0.9, 0.9).filter(lambda b: b == 0 or 1e-8 < abs(b)),
       incl=st.floats(0, 180), raan=st.floats(0, 359.9999), ecc=st.integers(0, 9999999),
       argp=st.floats(0, 359.9999), mo=st.floats(0, 359.9999), n=st.floats(0.05, 16.9),
       rev=st.integers(0, 99999),
       name=st.text(st.characters(min_codepoint=33, max_codepoint=126), min_size=1,
                    max_size=24))
def test_valid_random_sets_round_trip(satnum, year, day, ndot, bstar, incl, raan, ecc, argp,
                                      mo, n, rev, name):
    nd = ("-" if ndot < 0 else " ") + f"{abs(ndot):.8f}"[1:]  # ' .00000329' / '-.00000329'
    l1 = (f"1 {satnum:05d}U 98030A   {year:02d}{day:012.8f} {nd:>10s} "
          f"{_fmt_exp(0.0)} {_fmt_exp(bstar)} 0  999")
    l2 = (f"2 {satnum:05d} {incl:8.4f} {raan:8.4f} {ecc:07d} {argp:8.4f} {mo:8.4f} "
          f"{n:11.8f}{rev:5d}")
    l1, l2 = fix_checksum(l1 + "0"), fix_checksum(l2 + "0")
    assert len(l1) == 69 and len(l2) == 69, (l1, l2)
    if name[:2] in ("1 ", "2 "):
        name = "X" + name
    try:
        (x,) = parse_tles(f"{name}\n{l1}\n{l2}\n", "gen.tle")
    except InputError as exc:
        # the only legitimate refusal of in-range fields: SGP4 itself rejects the orbit
        # (e.g. perigee inside the Earth for a slow, eccentric orbit)
        assert exc.field == "elements", str(exc)
        return
    assert x.satnum == satnum and x.name == name.strip()
    assert x.inclination_deg == float(f"{incl:8.4f}")
    assert x.eccentricity == ecc / 1e7
    assert x.mean_motion_rev_day == float(f"{n:11.8f}")
    assert abs(x.epoch_day - float(f"{day:012.8f}")) < 1e-12
