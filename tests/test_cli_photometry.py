"""``lcsim photometry`` bad input (issue 16): the output never overwrites an input, a bad --out is refused
before anything is measured, a missing frame is an error, and a run where every frame is bad exits non-zero."""
from __future__ import annotations

from pathlib import Path

import pytest

from app import cli

ROOT = Path(__file__).resolve().parent.parent
TLE = ROOT / "data" / "tle" / "celestrak-weather-2024-06-17.tle"
OBJ = ["--object", "GOES 18", "--no-progress"]


def _run(capsys, argv):
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("lcsim photometry: error:") and "Traceback" not in err, err
    return lines[0]


@pytest.fixture
def junk(tmp_path):
    p = tmp_path / "frame.fits"
    p.write_bytes(b"not a FITS file, but the user's precious data")
    return p


def test_out_equal_to_a_frame_is_refused_and_the_frame_untouched(tmp_path, capsys, junk):
    before = junk.read_bytes()
    rc, _, err = _run(capsys, ["photometry", str(junk), "--tle", str(TLE), *OBJ, "--out", str(junk)])
    assert rc == 2 and "is also an input (a frame)" in _one_line(err) and "--out" in err
    assert junk.read_bytes() == before


def test_out_through_another_path_or_link_to_an_input_is_refused(tmp_path, capsys, junk):
    link = tmp_path / "sub"
    link.mkdir()
    alias = link / ".." / "frame.fits"
    rc, _, err = _run(capsys, ["photometry", str(junk), "--tle", str(TLE), *OBJ, "--out", str(alias)])
    assert rc == 2 and "is also an input" in _one_line(err)
    sym = tmp_path / "lc.fits"
    sym.symlink_to(junk)
    rc, _, err = _run(capsys, ["photometry", str(junk), "--tle", str(TLE), *OBJ, "--out", str(sym)])
    assert rc == 2 and "is also an input" in _one_line(err)
    tle_copy = tmp_path / "t.csv"
    tle_copy.write_bytes(TLE.read_bytes())
    rc, _, err = _run(capsys, ["photometry", str(junk), "--tle", str(tle_copy), *OBJ, "--out", str(tle_copy)])
    assert rc == 2 and "the --tle file" in _one_line(err) and tle_copy.read_bytes() == TLE.read_bytes()


@pytest.mark.parametrize("name, what", [("outdir", "is a directory"), ("lc.xyz", "unknown table format '.xyz'"),
                                        ("lc", "no extension")])
def test_bad_out_refused_before_measuring(tmp_path, capsys, junk, monkeypatch, name, what):
    import lcsim_core.photometry as ph

    def never(*a, **k):
        raise AssertionError("measured before --out was checked")

    monkeypatch.setattr(ph, "process_night", never)
    out = tmp_path / name
    if name == "outdir":
        out.mkdir()
    rc, _, err = _run(capsys, ["photometry", str(junk), "--tle", str(TLE), *OBJ, "--out", str(out)])
    assert rc == 2 and what in _one_line(err)


def test_missing_frame_path_is_an_error(tmp_path, capsys, junk):
    out = tmp_path / "lc.ecsv"
    rc, _, err = _run(capsys, ["photometry", str(junk), str(tmp_path / "gone.fits"), "--tle", str(TLE), *OBJ,
                               "--out", str(out)])
    assert rc == 2 and "gone.fits" in _one_line(err) and "not found" in err and not out.exists()


def test_every_frame_bad_exits_nonzero_without_a_light_curve(tmp_path, capsys, junk):
    other = tmp_path / "zero.fits"
    other.write_bytes(b"")
    out = tmp_path / "lc.ecsv"
    rc, _, err = _run(capsys, ["photometry", str(junk), str(other), "--tle", str(TLE), *OBJ, "--out", str(out)])
    assert rc == 1 and "every frame is bad (2 of 2)" in _one_line(err) and "frame.fits" in err
    assert not out.exists() and not list(tmp_path.glob(".*"))


def test_stale_temporary_of_the_output_is_cleaned(tmp_path, capsys, junk, monkeypatch):
    import lcsim_core.photometry as ph
    from astropy.table import Table

    def one_row(paths, out, **kw):
        t = Table({"frame": ["a"], "flags": [0]})
        t.write(out, overwrite=True)
        return t

    monkeypatch.setattr(ph, "process_night", one_row)
    stale = tmp_path / ".lc.ecsv.a1b2c3d4.ecsv"
    stale.write_text("truncated by a SIGKILL")
    keep = tmp_path / ".hidden_notes.txt"
    keep.write_text("not ours")
    rc, _, err = _run(capsys, ["photometry", str(junk), "--tle", str(TLE), *OBJ, "--out", str(tmp_path / "lc.ecsv")])
    assert rc == 0, err
    assert not stale.exists() and keep.exists()
