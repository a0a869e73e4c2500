"""Fuzz the station TOML and OBJ/MTL loaders (hypothesis, derandomized, >= 500 cases each): whatever the
file, the loader returns a valid object or raises the documented InputError naming the file, never anything
else. Plus the TLE parser's byte-order mark and progress reports (its text fuzzing is test_tle_fuzz.py)."""
from __future__ import annotations

import math
import re
import tempfile
import warnings
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lcsim_core.errors import InputError
from lcsim_core.orbit import parse_tles, read_tle_file
from lcsim_core.paths import TLE_DIR
from station_config import preset_dir
from station_config.loader import MAX_PIXELS_PER_SIDE, SCHEMA, parse_station

SETTINGS = settings(max_examples=500, derandomize=True, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
POGS = (preset_dir() / "pogs.toml").read_text()
TLE_TEXT = (TLE_DIR / "celestrak-weather-2024-06-17.tle").read_text()


# ------------------------------------------------------------------ station TOML
def _station_or_input_error(text: str):
    try:
        st_ = parse_station(text, source="fuzz.toml")
    except InputError as exc:
        assert exc.source == "fuzz.toml" and str(exc) and "\n" not in str(exc).strip()
        return None
    # whatever loads satisfies the schema's ranges
    assert -90 <= st_.lat_deg <= 90 and -180 <= st_.lon_deg < 360 and math.isfinite(st_.height_m)
    tel = st_.telescope
    assert all(1 <= p <= MAX_PIXELS_PER_SIDE for p in tel.pixels)
    assert tel.aperture_m > tel.obstruction_m >= 0 and tel.focal_length_m > 0
    assert -90 <= st_.constraints.sun_altitude_max_deg <= 0
    return st_


TOML_VALUES = st.one_of(
    st.integers(-10**12, 10**12).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(lambda x: repr(x).replace("inf", "inf").replace("nan", "nan")),
    st.sampled_from(["nan", "inf", "-inf", "+inf", "true", "false", '""', '"krag"', '"x"', "[]", "[1]",
                     "[4096, 4096]", "[0, 1]", "[1e9, 1]", "[[0, 10], [90, 20]]", "[[400, 1]]", "{}", "1979-05-27",
                     "'\\u00e9'", '"\\ufeff"', "0x10", "1_000"]),
    st.text(alphabet="0123456789.-+e[]{},\"' xn", max_size=12),
)
KEYS = [(sec, key) for sec, fields in SCHEMA.items() for key in fields]


@SETTINGS
@given(st.text(max_size=300))
def test_station_arbitrary_text(text):
    _station_or_input_error(text)


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(KEYS), TOML_VALUES), min_size=1, max_size=3),
       st.integers(0, 60), st.booleans())
def test_station_field_mutations(changes, drop_line, bom):
    text = POGS
    for (sec, key), value in changes:
        pat = re.compile(rf"^{re.escape(key)}\s*=.*$", re.M)
        if pat.search(text):
            text = pat.sub(lambda m: f"{key} = {value}", text, count=1)
        else:                                   # an optional field: add it to its section
            text = text.replace(f"[{sec}]\n", f"[{sec}]\n{key} = {value}\n", 1)
    lines = text.splitlines()
    if drop_line < len(lines) and drop_line % 3 == 0:
        del lines[drop_line]
    text = ("\ufeff" if bom else "") + "\n".join(lines) + "\n"
    _station_or_input_error(text)


def test_station_bom_is_ignored_and_an_error_still_names_the_line():
    a = parse_station(POGS, "a.toml")
    b = parse_station("\ufeff" + POGS, "b.toml")
    assert (a.lat_deg, a.telescope, a.constraints) == (b.lat_deg, b.telescope, b.constraints)
    bad = "\ufeff" + POGS.replace("pixels = [4096, 4096]", "pixels = [4096, 70000]")
    try:
        parse_station(bad, "b.toml")
    except InputError as exc:
        assert exc.line == POGS.splitlines().index("pixels = [4096, 4096]") + 1 and exc.field == "telescope.pixels"
    else:
        raise AssertionError("70000 pixels per side accepted")


# ------------------------------------------------------------------ OBJ / MTL
_DIR = tempfile.TemporaryDirectory(prefix="lcsim-fuzz-obj-")     # one directory, files rewritten per case


def _load(obj_text: str, mtl_text: str | None, **kw):
    from lcsim_core.shape import load_obj

    d = Path(_DIR.name)
    p, m = d / "fuzz.obj", d / "fuzz.mtl"
    p.write_bytes(obj_text.encode("utf-8", "surrogatepass"))
    if mtl_text is not None:
        m.write_bytes(mtl_text.encode("utf-8", "surrogatepass"))
    else:
        m.unlink(missing_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            shape = load_obj(p, **kw)
        except InputError as exc:
            assert exc.source is not None and Path(exc.source).name in ("fuzz.obj", "fuzz.mtl") and str(exc)
            return None
    # what loads is a consistent mesh: one material per triangle, finite vertices, positive areas
    assert shape.faces.ndim == 2 and shape.faces.shape[1] == 3 and len(shape.material_index) == shape.n_faces
    assert np.all(np.isfinite(shape.vertices)) and np.all(shape.areas > 0)
    assert 0 <= shape.material_index.min() and shape.material_index.max() < len(shape.materials)
    return shape


NUM = st.one_of(st.floats(-10, 10, allow_nan=False).map(lambda x: f"{x:.4g}"),
                st.sampled_from(["nan", "inf", "-inf", "1e400", "x", "", "0"]))
CUBE_V = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]
CUBE_QUADS = [(1, 4, 3, 2), (5, 6, 7, 8), (1, 2, 6, 5), (2, 3, 7, 6), (3, 4, 8, 7), (4, 1, 5, 8)]


@st.composite
def obj_files(draw):
    lines = ["mtllib fuzz.mtl"]
    verts = [list(map(str, v)) for v in CUBE_V]
    few = st.sampled_from([0, 0, 0, 1, 2])                     # most files are good, some corrupt
    for _ in range(draw(few)):                                  # corrupt some coordinates
        i, j = draw(st.integers(0, 7)), draw(st.integers(0, 2))
        verts[i][j] = draw(NUM)
    lines += ["v " + " ".join(v) for v in verts]
    for _ in range(draw(few)):                                  # extra (unused or odd) vertices
        lines.append("v " + " ".join(draw(NUM) for _ in range(draw(st.integers(1, 4)))))
    mats = ["a", "b", "c"]
    faces = [list(q) for q in CUBE_QUADS]
    if draw(st.booleans()):                                     # split some quads into triangles
        k = draw(st.integers(0, 5))
        q = faces.pop(k)
        faces += [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
    for _ in range(draw(few)):                                  # corrupt some indices
        i = draw(st.integers(0, len(faces) - 1))
        j = draw(st.integers(0, len(faces[i]) - 1))
        faces[i][j] = draw(st.sampled_from([0, -1, -9, 9, 100, 3]))
    fmt = draw(st.sampled_from(["{}", "{}//{}", "{}/{}"]))
    use = draw(st.lists(st.sampled_from([None, None, None, "a", "b", "c", "missing"]),
                        min_size=len(faces), max_size=len(faces)))
    for f, u in zip(faces, use):
        if u is not None:
            lines.append(f"usemtl {u}")
        lines.append("f " + " ".join(fmt.format(x, x) for x in f))
    if draw(st.integers(0, 4)) == 0:
        lines.insert(draw(st.integers(0, len(lines))), draw(st.text(max_size=20)).replace("\n", " "))
    mtl = None
    if draw(st.integers(0, 4)) > 0:
        good = draw(st.lists(st.floats(0, 1), min_size=12, max_size=12))
        odd = draw(st.lists(st.tuples(st.integers(0, 11), NUM), max_size=2))
        vals = [f"{x:.3f}" for x in good]
        for i, v in odd:
            vals[i] = v
        mtl = "\n".join(f"newmtl {m}\nKd {vals[4 * k]} {vals[4 * k + 1]} {vals[4 * k + 2]}\nNs {vals[4 * k + 3]}"
                        for k, m in enumerate(mats))
    return "\n".join(lines) + "\n", mtl


@SETTINGS
@given(obj_files(), st.sampled_from(["thesis", "table", "plain"]))
def test_obj_mtl_mutations(files, mode):
    from lcsim_core import models

    obj, mtl = files
    kw = {"thesis": {"thesis_rgb": True}, "table": {"material_table": models.materials_table(),
                                                     "default": None},
          "plain": {}}[mode]
    _load(obj, mtl, **kw)


@SETTINGS
@given(st.text(max_size=300), st.one_of(st.none(), st.text(max_size=100)))
def test_obj_arbitrary_text(obj, mtl):
    _load(obj, mtl, thesis_rgb=True)


def test_quad_and_ngon_materials_cover_their_polygons():
    """A quad cube with two materials: each polygon's material covers its two triangles (areas add up)."""
    obj = ["mtllib fuzz.mtl"] + ["v " + " ".join(map(str, v)) for v in CUBE_V]
    for k, q in enumerate(CUBE_QUADS):
        obj += [f"usemtl {'a' if k < 2 else 'b'}", "f " + " ".join(map(str, q))]
    shape = _load("\n".join(obj) + "\n", "newmtl a\nKd 0.2 0.2 0.2\nnewmtl b\nKd 0.8 0.8 0.8\n", thesis_rgb=True)
    assert shape.n_faces == 12 and abs(shape.mesh.volume - 1.0) < 1e-12
    by_name = {m.name: i for i, m in enumerate(shape.materials)}
    area = lambda name: float(shape.areas[shape.material_index == by_name[name]].sum())
    assert abs(area("a") - 2.0) < 1e-12 and abs(area("b") - 4.0) < 1e-12
    # a pentagon fan: 3 triangles with the pentagon's area (0.5 * |sum of cross products|)
    pent = [(math.cos(2 * math.pi * k / 5), math.sin(2 * math.pi * k / 5), 0.0) for k in range(5)]
    obj = ["v " + " ".join(f"{c:.12f}" for c in v) for v in pent] + ["v 0 0 -1", "f 1 2 3 4 5"]
    obj += [f"f {k % 5 + 1} 6 {(k + 1) % 5 + 1}"[::1] for k in range(5)]
    shape = _load("\n".join(obj) + "\n", None)
    assert shape.n_faces == 8
    assert abs(float(shape.areas[:3].sum()) - 2.5 * math.sin(2 * math.pi / 5)) < 1e-9


# ------------------------------------------------------------------ TLE
def test_tle_bom_in_file_and_text(tmp_path):
    p = tmp_path / "bom.tle"
    p.write_bytes(b"\xef\xbb\xbf" + TLE_TEXT.encode())
    a, b = read_tle_file(p), parse_tles("\ufeff" + TLE_TEXT)
    ref = parse_tles(TLE_TEXT)
    assert [x.satnum for x in a] == [x.satnum for x in b] == [x.satnum for x in ref] and a[0].name == ref[0].name
    q = tmp_path / "late.tle"
    q.write_bytes(TLE_TEXT.encode() + b"\xef\xbb\xbf")          # a BOM anywhere else is still refused
    try:
        read_tle_file(q)
    except InputError as exc:
        assert exc.field == "encoding" and exc.line is not None
    else:
        raise AssertionError("a BOM after the start was accepted")


def test_tle_progress_is_reported_for_big_texts():
    sets = TLE_TEXT.strip().splitlines()[:3]
    text = "\n".join(sets * 10_001) + "\n"                # 30,003 lines (the same set repeated)
    events = []
    tles = parse_tles(text, "big.tle", progress=events.append)
    assert len(tles) == 10_001
    assert [e.done for e in events] == [30_000, 30_003] and all(e.total == 30_003 for e in events)
    assert events[0].stage == "read TLE" and events[0].item == "big.tle"
