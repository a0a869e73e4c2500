"""lcsim_core.orbit: TLE parsing/validation, SatrecArray propagation, TLE histories."""
from __future__ import annotations

import numpy as np
import pytest
from astropy import units as u
from astropy.time import Time
from sgp4.api import WGS72, Satrec

from lcsim_core import time as T
from lcsim_core.errors import InputError
from lcsim_core.orbit import Catalog, parse_tles, propagate, read_tle_file
from lcsim_core.paths import TLE_DIR

WEATHER = TLE_DIR / "celestrak-weather-2024-06-17.tle"
NOAA15 = ("NOAA 15",
          "1 25338U 98030A   24169.93801846  .00000329  00000+0  15393-3 0  9999",
          "2 25338  98.5680 197.0492 0009520 328.5342  31.5268 14.26605440357297")


def checksum(line68: str) -> str:
    """Independent checksum: modulo-10 sum of digits, '-' counts 1."""
    total = 0
    for c in line68[:68]:
        if c.isdigit():
            total += int(c)
        elif c == "-":
            total += 1
    return str(total % 10)


def with_field(line: str, a: int, b: int, text: str) -> str:
    """Replace columns a..b (1-based) by ``text`` and fix the checksum."""
    assert len(text) == b - a + 1
    s = line[:a - 1] + text + line[b:68]
    return s + checksum(s)


def one(name, l1, l2, source="<t>"):
    return parse_tles(f"{name}\n{l1}\n{l2}\n", source)


# ---------------------------------------------------------------- parsing

def test_bundled_weather_file_three_line():
    tles = read_tle_file(WEATHER)
    assert len(tles) == 23
    x = tles[0]
    assert (x.name, x.satnum, x.lineno, x.source) == ("NOAA 15", 25338, 2, str(WEATHER))
    assert x.classification == "U" and x.intl_designator == "98030A"
    assert x.epoch_year == 2024 and x.epoch_day == pytest.approx(169.93801846)
    # epoch day 169.93801846 of 2024 = 2024-06-17 + 0.93801846 d
    ref = Time("2024-06-17T00:00:00", scale="utc") + 0.93801846 * u.day
    assert abs((x.epoch - ref).to_value(u.s)) < 1e-4
    assert x.inclination_deg == 98.568 and x.raan_deg == 197.0492
    assert x.eccentricity == pytest.approx(0.000952) and x.arg_perigee_deg == 328.5342
    assert x.mean_anomaly_deg == 31.5268 and x.mean_motion_rev_day == 14.2660544
    assert x.rev_number == 35729 and x.element_number == 999
    assert x.bstar_per_earth_radius == pytest.approx(0.15393e-3)
    assert x.ndot_rev_day2 == pytest.approx(2 * 0.00000329)
    # the sgp4 library's own reading agrees (independent parser)
    s = Satrec.twoline2rv(x.line1, x.line2, WGS72)
    assert np.degrees(s.inclo) == pytest.approx(x.inclination_deg, abs=1e-12)
    assert np.degrees(s.nodeo) == pytest.approx(x.raan_deg, abs=1e-12)
    assert s.bstar == pytest.approx(x.bstar_per_earth_radius)
    cat = Catalog(tles)
    assert len(cat) == 23 and cat.names[0] == "NOAA 15" and cat.satnums[0] == 25338
    assert cat.select(["NOAA 15", 28654]).names == ["NOAA 15", "NOAA 18"]
    with pytest.raises(InputError, match="unknown object"):
        cat.select(["NOPE"])


def test_two_line_and_space_track_name_formats():
    text = WEATHER.read_text().splitlines()
    two = "\n".join(ln for ln in text if ln[:2] in ("1 ", "2 "))
    a, b = parse_tles(two), read_tle_file(WEATHER)
    assert [x.satnum for x in a] == [x.satnum for x in b]
    assert all(x.name is None for x in a) and a[0].label == "25338"
    named = parse_tles("0 NOAA 15\r\n" + NOAA15[1] + "   \r\n\r\n" + NOAA15[2] + "\t\r\n")
    assert named[0].name == "NOAA 15" and named[0].lineno == 2


def test_alpha5_catalogue_number():
    l1 = with_field(NOAA15[1], 3, 7, "A5338")
    l2 = with_field(NOAA15[2], 3, 7, "A5338")
    assert one("X", l1, l2)[0].satnum == 105338


@pytest.mark.parametrize("mutate, fieldname, lineno", [
    (lambda l1, l2: (l1[:68] + "0", l2), "checksum", 2),
    (lambda l1, l2: (l1, l2[:68] + "1"), "checksum", 3),
    (lambda l1, l2: (l1[:60], l2), "length", 2),
    (lambda l1, l2: (l1 + "12", l2), "length", 2),
    (lambda l1, l2: (l1, with_field(l2, 3, 7, "25339")), "satnum", 3),
    (lambda l1, l2: (l1, with_field(l2, 9, 16, "190.0000")), "inclination", 3),
    (lambda l1, l2: (l1, with_field(l2, 18, 25, "361.0000")), "raan", 3),
    (lambda l1, l2: (l1, with_field(l2, 27, 33, "00x9520")), "eccentricity", 3),
    (lambda l1, l2: (l1, with_field(l2, 27, 33, "-009520")), "eccentricity", 3),
    (lambda l1, l2: (l1, with_field(l2, 35, 42, "400.0000")), "arg perigee", 3),
    (lambda l1, l2: (l1, with_field(l2, 44, 51, " -1.0000")), "mean anomaly", 3),
    (lambda l1, l2: (l1, with_field(l2, 53, 63, " 0.00000000")), "mean motion", 3),
    (lambda l1, l2: (l1, with_field(l2, 53, 63, "25.00000000")), "mean motion", 3),
    (lambda l1, l2: (with_field(l1, 21, 32, "367.00000000"), l2), "epoch day", 2),
    (lambda l1, l2: (with_field(with_field(l1, 19, 20, "23"), 21, 32, "366.50000000"), l2),
     "epoch day", 2),
    (lambda l1, l2: (with_field(l1, 21, 32, "000.50000000"), l2), "epoch day", 2),
    (lambda l1, l2: (with_field(l1, 19, 20, "2x"), l2), "epoch year", 2),
    (lambda l1, l2: (with_field(l1, 54, 61, " 1539a-3"), l2), "bstar", 2),
    # right-justified 4-digit mantissas: sgp4 reads them as NaN (NaN positions, error 0)
    (lambda l1, l2: (with_field(l1, 54, 61, "  1539-3"), l2), "bstar", 2),
    (lambda l1, l2: (with_field(l1, 54, 61, " -1539-3"), l2), "bstar", 2),
    (lambda l1, l2: (with_field(l1, 45, 52, "  1234-5"), l2), "nddot", 2),
    (lambda l1, l2: (with_field(l1, 8, 8, "X"), l2), "classification", 2),
    (lambda l1, l2: (with_field(l1, 9, 9, "9"), l2), "format", 2),
    (lambda l1, l2: (with_field(l1, 1, 1, "1") , with_field(l2, 1, 1, "2")), None, None),
    (lambda l1, l2: (l1.replace("U", "\u00dc"), l2), "format", 2),
])
def test_bad_fields_raise_clear_errors(mutate, fieldname, lineno):
    l1, l2 = mutate(NOAA15[1], NOAA15[2])
    if fieldname is None:  # control: the helper itself produces valid lines
        assert one("NOAA 15", l1, l2)[0].satnum == 25338
        return
    with pytest.raises(InputError) as ei:
        one("NOAA 15", l1, l2, source="cat.tle")
    e = ei.value
    assert (e.source, e.line, e.field) == ("cat.tle", lineno, fieldname), str(e)
    assert str(e).startswith(f"cat.tle, line {lineno}, field '{fieldname}': ")


def test_leap_year_epoch_day_366_is_valid():
    l1 = with_field(NOAA15[1], 21, 32, "366.50000000")  # 2024 is a leap year
    assert one("X", l1, NOAA15[2])[0].epoch.utc.isot.startswith("2024-12-31T12:00")


@pytest.mark.parametrize("text, fieldname, lineno", [
    (f"{NOAA15[0]}\n{NOAA15[1]}\n", "line 2", 2),           # truncated file
    (f"{NOAA15[0]}\n", "line 1", 1),                          # name only
    (f"{NOAA15[0]}\n{NOAA15[2]}\n{NOAA15[1]}\n", "line number", 2),
    (f"{NOAA15[1]}\n{NOAA15[1]}\n", "line number", 2),
    (f"{NOAA15[2]}\n", "line number", 1),
    (f"{NOAA15[0]}\nsome other text\n", "line number", 2),
])
def test_structure_errors(text, fieldname, lineno):
    with pytest.raises(InputError) as ei:
        parse_tles(text, "x.tle")
    assert (ei.value.field, ei.value.line, ei.value.source) == (fieldname, lineno, "x.tle")


def test_file_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_tle_file(tmp_path / "missing.tle")
    p = tmp_path / "empty.tle"
    p.write_text("\n\n")
    with pytest.raises(InputError, match="no element sets"):
        read_tle_file(p)
    p.write_bytes(b"NOAA 15\n\xff\xfe\n")
    with pytest.raises(InputError, match="line 2.*not ASCII"):
        read_tle_file(p)


def test_goes15_history_checksum_defect_is_caught(tmp_path):
    """The shared copy of goes15-history.tle carried checksum 2 on line 2 where the
    modulo-10 digit sum (minus counts 1) is 6 (corrected in data/tle, see its README).
    The parser must name that defect; the corrected bundled file must parse."""
    lines = (TLE_DIR / "goes15-history.tle").read_text().splitlines()
    assert checksum(lines[1]) == lines[1][68] == "6"
    bad = tmp_path / "goes15-history.tle"
    bad.write_text("\n".join([lines[0], lines[1][:68] + "2"] + lines[2:]) + "\n")
    with pytest.raises(InputError, match=r"goes15-history.tle, line 2, field 'checksum'"):
        read_tle_file(bad)
    assert len(read_tle_file(TLE_DIR / "goes15-history.tle")) == 2


def goes15_history() -> Catalog:
    return Catalog.from_file(TLE_DIR / "goes15-history.tle")


# ---------------------------------------------------------------- propagation

def test_propagate_matches_per_object_sgp4():
    cat = Catalog.from_file(WEATHER)
    t = T.time_grid("2024-06-17T00:00", "2024-06-18T00:00", 600)
    st = propagate(cat, t)
    k, n = len(cat), len(t)
    assert st.r_teme_m.shape == (k, n, 3) and st.r_gcrs_m.shape == (k, n, 3)
    assert st.error.shape == (k, n) and st.element_age_days.shape == (k, n)
    utc = t.utc
    for j, obj in enumerate(cat.objects):
        s = Satrec.twoline2rv(obj.tles[0].line1, obj.tles[0].line2, WGS72)
        for i in range(0, n, 17):
            e, r, v = s.sgp4(utc.jd1[i], utc.jd2[i])
            assert e == 0
            assert np.allclose(st.r_teme_m[j, i], np.array(r) * 1e3, rtol=0, atol=1e-6)
            assert np.allclose(st.v_teme_mps[j, i], np.array(v) * 1e3, rtol=0, atol=1e-9)
    # GCRS keeps lengths; element age = t - epoch
    assert np.allclose(np.linalg.norm(st.r_gcrs_m, axis=-1),
                       np.linalg.norm(st.r_teme_m, axis=-1), rtol=1e-14)
    x = cat.objects[0].tles[0]
    assert np.allclose(st.element_age_days[0], (t - x.epoch).to_value(u.day), atol=1e-9)


def test_history_interpolates_between_past_and_future_sets():
    cat = goes15_history()
    obj = cat.objects[0]
    assert len(cat) == 1 and len(obj.tles) == 2 and obj.name == "EWS-G2 (GOES 15)"
    e0, e1 = obj.tles[0].epoch, obj.tles[1].epoch
    t = T.as_time([(e0 - 30 * u.day).isot, e0.isot, (e0 + 0.25 * (e1 - e0)).isot,
                   (e1 - 1 * u.s).isot, (e1 + 3 * u.day).isot])
    st = propagate(cat, t, max_blend_separation_m=None)     # the thesis method as printed
    # brute force: each set alone
    a = propagate(Catalog([obj.tles[0]]), t).r_teme_m[0]
    b = propagate(Catalog([obj.tles[1]]), t).r_teme_m[0]
    # weights from UTC Julian dates: SGP4's own time convention (leap seconds not counted)
    ep = obj.epochs_jd
    w = (T.jd_utc(t) - ep[0]) / (ep[1] - ep[0])
    r = st.r_teme_m[0]
    assert np.allclose(r[0], a[0], atol=1e-6)  # before the first set: first set only
    assert np.allclose(r[4], b[4], atol=1e-6)  # after the last set: last set only
    for i in (1, 2, 3):
        assert np.allclose(r[i], (1 - w[i]) * a[i] + w[i] * b[i], atol=1e-3)
    assert np.allclose(r[1], a[1], atol=1e-6) and np.allclose(r[3], b[3], atol=2.0)
    # age: t minus the nearest set's epoch, signed
    age = st.element_age_days[0]
    assert age[0] == pytest.approx(-30.0, abs=1e-6) and age[1] == pytest.approx(0, abs=1e-6)
    assert age[2] == pytest.approx(T.jd_utc(t[2]) - ep[0], abs=1e-6)
    assert w[2] == pytest.approx(0.25, abs=1e-8)
    assert age[3] == pytest.approx(-1 / 86400, abs=1e-6) and age[4] == pytest.approx(3.0)
    # linear blending of far-apart sets cuts the chord of the orbit (a limitation of the
    # thesis method, fine for sets days apart): here the radius drops well below GEO
    assert np.linalg.norm(r[2]) < 0.99 * np.linalg.norm(a[2])
    # the default guard: where the sets disagree by > 100 km the nearest set is used alone
    g = propagate(cat, t).r_teme_m[0]
    assert np.linalg.norm(a[2] - b[2]) > 100e3
    assert np.allclose(g[2], a[2], atol=1e-3)             # 1/4 of the gap: the 2015 set is nearer
    assert np.allclose(g[3], b[3], atol=1e-3)
    assert np.allclose(g[[0, 1, 4]], r[[0, 1, 4]], atol=1e-6)


def test_history_blends_sets_that_agree():
    """Two GOES 16 sets a day apart (the second: epoch + 1 d, mean anomaly advanced by the
    day's fraction of a revolution) agree to a few km, so the default blends them linearly,
    exactly as the thesis does."""
    l1 = "1 41866U 16071A   24169.85396544 -.00000226  00000+0  00000+0 0  9995"
    l2 = "2 41866   0.0697 254.6263 0000473 177.8557  66.3349  1.00272294 27794"
    m_next = 66.3349 + 360.0 * (1.00272294 % 1.0)
    l1b = with_field(l1, 19, 32, "24170.85396544")
    l2b = with_field(l2, 44, 51, f"{m_next:8.4f}")
    x, y = (parse_tles(f"GOES 16\n{a}\n{b}\n")[0] for a, b in ((l1, l2), (l1b, l2b)))
    both = Catalog([x, y])
    assert len(both.objects) == 1 and len(both.objects[0].tles) == 2
    t_mid = T.as_time(x.epoch + 0.5 * u.day)
    a = propagate(Catalog([x]), t_mid).r_teme_m[0, 0]
    b = propagate(Catalog([y]), t_mid).r_teme_m[0, 0]
    r = propagate(both, t_mid).r_teme_m[0, 0]
    assert 0 < np.linalg.norm(a - b) < 100e3
    assert np.allclose(r, 0.5 * (a + b), atol=1.0)


def test_duplicate_epochs_keep_the_later_set():
    x = NOAA15
    l2b = with_field(x[2], 44, 51, " 99.0000")
    cat = Catalog(parse_tles("\n".join([*x, x[0], x[1], l2b])))
    assert len(cat.objects[0].tles) == 1 and cat.objects[0].tles[0].mean_anomaly_deg == 99.0


def test_sgp4_errors_are_reported_per_state():
    # a huge drag term makes the orbit decay within days: SGP4 reports errors, states NaN
    l1 = with_field(NOAA15[1], 54, 61, " 99999+0")
    cat = Catalog(parse_tles("\n".join(["DECAY", l1, NOAA15[2]])))
    t = T.time_grid("2024-06-18", "2024-07-18", 86400)
    st = propagate(cat, t)
    assert st.error[0, 0] == 0 and st.error[0, -1] != 0
    assert np.all(np.isnan(st.r_gcrs_m[0][st.error[0] != 0]))


# ---------------------------------------------------------------- interpolated fast path

GTO = ("GTO TEST",  # e = 0.73, perigee ~ 200 km, 2.25 rev/day (built here, valid checksums)
       "1 90001U 24001A   24169.50000000  .00000000  00000+0  00000+0 0  9990",
       "2 90001  27.0000  10.0000 7300000 178.0000  10.0000  2.25000000    10")


def _gto_catalog():
    l1, l2 = (ln[:68] + checksum(ln) for ln in GTO[1:])
    return Catalog(parse_tles("\n".join([GTO[0], l1, l2])))


def test_interpolated_path_within_tolerance_of_direct_sgp4(rng):
    from lcsim_core.orbit import replicate_catalog
    base = Catalog(read_tle_file(WEATHER) + list(_gto_catalog().objects[0].tles))
    cat = replicate_catalog(base, 120, rng)  # LEO, GEO (stationary and drifting), HEO, GTO
    t = T.time_grid("2024-06-18T00:00", "2024-06-18T12:00", 10)
    tol = 0.01
    fast = propagate(cat, t)  # default interp_tol_m = 0.01
    ref = propagate(cat, t, interp_tol_m=None)
    err = np.linalg.norm(fast.r_teme_m - ref.r_teme_m, axis=-1).max(axis=1)
    verr = np.linalg.norm(fast.v_teme_mps - ref.v_teme_mps, axis=-1).max(axis=1)
    # SGP4 itself jumps for some near-equatorial deep-space orbits (Lyddane branch switch):
    # detect jumps in the direct states by their 4th differences (smooth orbits: < 0.2 m)
    jump = np.linalg.norm(np.diff(ref.r_teme_m, 4, axis=1), axis=-1).max(axis=1)
    smooth = jump < 1.0
    assert smooth.sum() >= 110
    assert err[smooth].max() < tol and verr[smooth].max() < 1e-3
    assert np.all(err[~smooth] < jump[~smooth])  # bounded by the jump itself
    assert np.array_equal(fast.error, ref.error)
    assert np.allclose(fast.element_age_days, ref.element_age_days)
    # the GTO copies (fast perigee passage) are among the checked
    assert any(n.startswith("GTO TEST") for n, s in zip(cat.names, smooth) if s)


def test_interpolation_steps_are_coarser_than_the_grid():
    from lcsim_core.orbit import interp_step_s
    recs = [o.tles[0].satrec for o in Catalog.from_file(WEATHER).objects]
    h = interp_step_s(recs, 0.01)
    n = np.array([o.tles[0].mean_motion_rev_day for o in Catalog.from_file(WEATHER).objects])
    assert np.all(h[n > 11] > 40) and np.all(h[(n > 0.9) & (n < 1.1)] > 150)


def test_positions_only_mode_gives_the_same_positions():
    cat = Catalog.from_file(WEATHER)
    t = T.time_grid("2024-06-18T00:00", "2024-06-18T02:00", 10)
    a, b = propagate(cat, t), propagate(cat, t, with_velocity=False)
    assert b.v_teme_mps is None and b.v_gcrs_mps is None
    assert np.array_equal(a.r_gcrs_m, b.r_gcrs_m) and np.array_equal(a.error, b.error)
    h = propagate(goes15_history(), t, with_velocity=False)
    assert h.r_gcrs_m.shape == (1, len(t), 3) and h.v_gcrs_mps is None


def test_non_uniform_times_use_direct_sgp4():
    cat = Catalog.from_file(WEATHER)
    t = T.as_time(["2024-06-18T00:00:00", "2024-06-18T00:00:10", "2024-06-18T00:00:25",
                   "2024-06-18T01:00:00"])
    a, b = propagate(cat, t), propagate(cat, t, interp_tol_m=None)
    assert np.array_equal(a.r_teme_m, b.r_teme_m)


def test_interpolated_path_flags_decay_errors():
    l1 = with_field(NOAA15[1], 54, 61, " 99999+0")
    cat = Catalog(parse_tles("\n".join(["DECAY", l1, NOAA15[2]])))
    # 10 s grid around the decay (about 2024-07-03T11:00): LEO nodes every 70 s
    t = T.time_grid("2024-07-03T08:00", "2024-07-03T14:00", 10)
    fast, ref = propagate(cat, t), propagate(cat, t, interp_tol_m=None)
    first_bad = np.argmax(ref.error[0] != 0)
    assert first_bad > 0
    # no error of the direct path is missed, and flags start at most 8 nodes early
    assert np.all(fast.error[ref.error != 0] != 0)
    assert 0 <= first_bad - np.argmax(fast.error[0] != 0) <= 8 * 7
    assert np.all(np.isnan(fast.r_gcrs_m[0, fast.error[0] != 0]))


@pytest.mark.parametrize("yy, year", [("57", 1957), ("99", 1999), ("00", 2000), ("56", 2056)])
def test_epoch_year_pivot_57(yy, year):
    """Two-digit epoch years 57-99 are 19xx, 00-56 are 20xx (the TLE convention; Sputnik 1 flew
    in 1957); the epoch (from sgp4's Julian date) agrees with the parsed year and day."""
    l1 = with_field(NOAA15[1], 19, 20, yy)
    x = one("X", l1, NOAA15[2])[0]
    assert x.epoch_year == year
    with T.quiet_eop():                                  # 2056 is past the leap-second table
        day0 = Time(f"{year}-01-01T00:00:00", scale="utc")
        assert abs((x.epoch - day0).to_value(u.day) - (x.epoch_day - 1.0)) < 1e-8
