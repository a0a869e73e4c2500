"""Bad input and crash safety through the command line (issue 16): every failure is one line naming the
file/line/field, a non-zero exit and no partial or stale output; a run's outputs are complete as a set or
marked incomplete."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from astropy.table import Table

from app import cli
from lcsim_core.io import output_lock
from station_config import preset_dir

ROOT = Path(__file__).resolve().parent.parent
TLE = ROOT / "data" / "tle" / "celestrak-weather-2024-06-17.tle"
SHORT = ["--date", "2024-06-17T04:00:00", "--hours", "1.5", "--step", "30"]
QUICK = ["--max-objects", "1", "--max-exposures", "3", "--seed", "1", "--quiet", "--no-plot"]
POGS = (preset_dir() / "pogs.toml").read_text()


def _run(capsys, argv):
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def _one_error_line(err: str, cmd: str = "night") -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"lcsim {cmd}: error:"), err
    assert "Traceback" not in err
    return lines[0]


def _station(tmp_path, old: str, new: str, name: str = "st.toml") -> Path:
    assert old in POGS
    p = tmp_path / name
    p.write_text(POGS.replace(old, new))
    return p


def _listing(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


# ------------------------------------------------------------------ numeric options
@pytest.mark.parametrize("args, what", [
    (["--step", "1e9"], "--step"), (["--step", "nan"], "--step"), (["--step", "5000"], "(0, 3600]"),
    (["--sun-alt", "100"], "[-90, 0]"), (["--sun-alt", "nan"], "--sun-alt"), (["--sun-alt", "-91"], "--sun-alt"),
    (["--max-age", "-1"], "--max-age"), (["--max-age", "nan"], "--max-age"),
    (["--snr-albedo-area", "inf"], "--snr-albedo-area"), (["--snr-albedo-area", "nan"], "--snr-albedo-area"),
    (["--hours", "inf"], "--hours"), (["--hours", "1e5"], "needs about"), (["--hours", "1e6"], "outside the bundled DE421"),
    (["--date", "2024-13-01"], "bad month"), (["--date", "tomorrow"], "ISO 8601"),
    (["--date", "1800-01-01"], "field '--date'"), (["--step", "1e-300"], "5.4e+303 time steps"),
    (["--date", "2053-12-01"], "outside the bundled DE421"),
])
def test_bad_numbers_one_line_no_output(tmp_path, capsys, args, what):
    out_dir = tmp_path / "out"
    rc, _, err = _run(capsys, ["night", *SHORT, *args, "--plan-only", "--out", str(out_dir)])
    line = _one_error_line(err)
    assert rc == 2 and what in line and not line.rstrip().endswith(":")
    assert not out_dir.exists()


def test_empty_out_is_refused_not_taken_as_the_working_directory(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, _, err = _run(capsys, ["night", *SHORT, "--plan-only", "--out", ""])
    assert rc == 2 and "must name a directory" in _one_error_line(err) and not list(tmp_path.iterdir())


def test_step_longer_than_the_interval_is_refused(tmp_path, capsys):
    rc, _, err = _run(capsys, ["night", "--date", "2024-06-17T04:00", "--hours", "0.1", "--step", "600",
                               "--plan-only", "--out", str(tmp_path / "o")])
    assert rc == 2 and "longer than the planned interval" in _one_error_line(err) and "--step" in err
    assert not (tmp_path / "o").exists()


def test_tiny_step_is_refused_with_the_memory_figure(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("LCSIM_MAX_MEMORY_GB", "1")
    rc, _, err = _run(capsys, ["night", *SHORT[:4], "--step", "0.01", "--plan-only", "--out", str(tmp_path / "o")])
    line = _one_error_line(err)
    assert rc == 2 and "GB of memory" in line and "--step" in line and "540001 time steps" in line
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ station file
def test_huge_sensor_refused_at_load_with_file_and_line(tmp_path, capsys):
    st = _station(tmp_path, "pixels = [4096, 4096]", "pixels = [1000000, 1000000]")
    rc, _, err = _run(capsys, ["night", *SHORT, "--station", str(st), "--frames", "1", "--out", str(tmp_path / "o")])
    line = _one_error_line(err)
    n = POGS.splitlines().index("pixels = [4096, 4096]") + 1
    assert rc == 2 and "st.toml" in line and f"line {n}," in line and "telescope.pixels" in line
    assert not (tmp_path / "o").exists()


def test_frame_memory_estimated_before_the_plan_is_written(tmp_path, capsys):
    st = _station(tmp_path, "pixels = [4096, 4096]", "pixels = [60000, 60000]")
    rc, _, err = _run(capsys, ["night", *SHORT, *QUICK, "--station", str(st), "--frames", "1",
                               "--out", str(tmp_path / "o")])
    line = _one_error_line(err)
    assert rc == 2 and "60000 x 60000" in line and "GB of memory" in line and "--frames" in line
    assert not (tmp_path / "o").exists()


def test_unknown_qe_curve_caught_at_station_load(tmp_path, capsys):
    st = _station(tmp_path, 'qe_curve = "krag"', 'qe_curve = "nonexistent"')
    rc, _, err = _run(capsys, ["night", *SHORT, "--station", str(st), "--out", str(tmp_path / "o")])
    line = _one_error_line(err)
    n = POGS.splitlines().index('qe_curve = "krag"') + 1
    assert rc == 2 and "st.toml" in line and f"line {n}," in line and "telescope.qe_curve" in line
    assert "nonexistent" in line and not (tmp_path / "o").exists()


def test_bom_in_station_and_tle_files_is_accepted(tmp_path, capsys):
    st = tmp_path / "bom.toml"
    st.write_bytes(b"\xef\xbb\xbf" + POGS.encode())
    tle = tmp_path / "bom.tle"
    tle.write_bytes(b"\xef\xbb\xbf" + TLE.read_bytes())
    ref_dir, bom_dir = tmp_path / "ref", tmp_path / "bom"
    rc, _, err = _run(capsys, ["night", *SHORT, "--plan-only", "--no-snr", "--quiet", "--no-plot",
                               "--out", str(ref_dir)])
    assert rc == 0, err
    rc, _, err = _run(capsys, ["night", *SHORT, "--plan-only", "--no-snr", "--quiet", "--no-plot",
                               "--station", str(st), "--tle", str(tle), "--out", str(bom_dir)])
    assert rc == 0, err
    a, b = Table.read(ref_dir / "objects.ecsv"), Table.read(bom_dir / "objects.ecsv")
    assert list(a["name"]) == list(b["name"]) and np.array_equal(a["n_windows"], b["n_windows"])


def test_list_stations_lists_every_good_file_and_each_bad_ones_error(tmp_path, capsys, monkeypatch):
    d = tmp_path / "stations"
    d.mkdir()
    (d / "aaa_broken.toml").write_text("[station]\nname = 1\n")
    (d / "zzz_good.toml").write_text(POGS.replace('name = "POGS"', 'name = "Elsewhere"'))
    monkeypatch.setenv("LCSIM_STATIONS", str(d))
    rc, out, err = _run(capsys, ["night", "--list-stations"])
    assert rc == 2
    lines = out.splitlines()
    assert any(x.startswith("pogs") and "POGS" in x for x in lines)
    assert any(x.startswith("zzz_good") and "Elsewhere" in x for x in lines)      # listed after the bad one
    bad = [x for x in lines if x.startswith("aaa_broken")]
    assert len(bad) == 1 and "BAD FILE" in bad[0] and "aaa_broken.toml" in bad[0] and "station.name" in bad[0]
    assert "1 station file(s) cannot be loaded" in err


def test_brdf_word_option_parses(tmp_path, capsys):
    rc, _, err = _run(capsys, ["night", *SHORT, "--plan-only", "--no-snr", "--quiet", "--no-plot",
                               "--brdf", "cook_torrance:C_d=0.3,C_s=0.5,roughness=0.3,fresnel=full,"
                               "refractive_index=1.5", "--out", str(tmp_path / "o")])
    assert rc == 0, err
    rc, _, err = _run(capsys, ["night", *SHORT, "--plan-only", "--brdf",
                               "cook_torrance:C_d=0.3,C_s=0.5,roughness=0.3,fresnel=fool",
                               "--out", str(tmp_path / "p")])
    assert rc == 2 and "fresnel" in _one_error_line(err) and not (tmp_path / "p").exists()


# ------------------------------------------------------------------ the output directory
def test_rerun_into_a_non_empty_out_is_refused_and_leaves_it_as_it_was(tmp_path, capsys):
    out_dir = tmp_path / "night"
    rc, _, err = _run(capsys, ["night", *SHORT, *QUICK, "--out", str(out_dir)])
    assert rc == 0, err
    before = {p: p.read_bytes() for p in out_dir.rglob("*") if p.is_file()}
    rc, _, err = _run(capsys, ["night", *SHORT, *QUICK, "--target", "GOES 18", "--out", str(out_dir)])
    line = _one_error_line(err)
    assert rc == 2 and "not empty" in line and "--overwrite" in line
    assert {p: p.read_bytes() for p in out_dir.rglob("*") if p.is_file()} == before


def test_overwrite_replaces_the_whole_previous_set(tmp_path, capsys):
    out_dir = tmp_path / "night"
    rc, _, err = _run(capsys, ["night", *SHORT, *QUICK, "--target", "GOES 16", "--out", str(out_dir)])
    assert rc == 0, err
    assert (out_dir / "lightcurves" / "41866_goes_16.ecsv").exists()
    (out_dir / "lightcurves" / ".41866_goes_16.ecsv.k3j9x0ab.ecsv").write_text("truncated by SIGKILL")
    rc, _, err = _run(capsys, ["night", *SHORT, *QUICK, "--target", "GOES 18", "--out", str(out_dir),
                               "--overwrite"])
    assert rc == 0, err
    lc = out_dir / "lightcurves"
    assert not (lc / "41866_goes_16.ecsv").exists()                 # nothing of the old run is left
    assert sorted(p.name for p in lc.iterdir()) == ["51850_goes_18.ecsv", "51850_goes_18.png", "simulation.ecsv"]
    assert len(Table.read(lc / "simulation.ecsv")) == 1 and not list(out_dir.rglob(".*"))
    assert not (out_dir / "INCOMPLETE.txt").exists()


def test_overwrite_refuses_a_directory_with_foreign_files(tmp_path, capsys):
    out_dir = tmp_path / "home"
    out_dir.mkdir()
    (out_dir / "thesis.tex").write_text("precious")
    rc, _, err = _run(capsys, ["night", *SHORT, "--plan-only", "--overwrite", "--out", str(out_dir)])
    line = _one_error_line(err)
    assert rc == 2 and "did not write" in line and "thesis.tex" in line
    assert _listing(out_dir) == ["thesis.tex"]


def test_a_second_run_into_a_locked_out_is_refused(tmp_path, capsys):
    out_dir = tmp_path / "night"
    with output_lock(out_dir):                       # as a first run holds it while it writes
        rc, _, err = _run(capsys, ["night", *SHORT, "--plan-only", "--out", str(out_dir)])
    line = _one_error_line(err)
    assert rc == 2 and "in use by another lcsim run" in line
    assert _listing(out_dir) == []


def test_stale_temporaries_of_a_killed_run_are_cleaned_by_the_next(tmp_path, capsys):
    out_dir = tmp_path / "night"
    (out_dir / "lightcurves").mkdir(parents=True)
    (out_dir / ".elevation.png.lpo5vrwj.png").write_bytes(b"")
    (out_dir / "lightcurves" / ".x_0.fits.fp2ecrro.fits").write_bytes(b"SIMPLE  =")
    rc, _, err = _run(capsys, ["night", *SHORT, "--plan-only", "--no-snr", "--quiet", "--no-plot", "--out",
                               str(out_dir)])
    assert rc == 0, err
    assert _listing(out_dir) == ["objects.ecsv", "windows.ecsv"]


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    rc, _, err = _run(capsys, ["night", *SHORT, "--plan-only", "--out", str(f)])
    assert rc == 2 and "not a directory" in _one_error_line(err) and f.read_text() == "x"


def test_disk_full_names_the_file_and_marks_the_set_incomplete(tmp_path, capsys, monkeypatch):
    import errno

    from lcsim_core import io, plan as P

    real = P.write_table

    def full_disk_on_objects(table, path, **kw):
        if Path(path).name != "objects.ecsv":
            return real(table, path, **kw)
        with io.atomic_path(path) as tmp:          # the failure comes from inside the atomic writer,
            tmp.write_text("half")                 # as a real ENOSPC would (no file name in it)
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(P, "write_table", full_disk_on_objects)
    out_dir = tmp_path / "night"
    rc, _, err = _run(capsys, ["night", *SHORT, "--plan-only", "--no-snr", "--quiet", "--out", str(out_dir)])
    line = _one_error_line(err)
    assert rc == 2 and "[Errno 28]" in line and str(out_dir / "objects.ecsv") in line
    names = _listing(out_dir)
    assert "INCOMPLETE.txt" in names and "objects.ecsv" not in names
    assert not [n for n in names if n.startswith(".")]                  # no temporary left
    marker = (out_dir / "INCOMPLETE.txt").read_text()
    assert "failed" in marker and "No space left" in marker


def test_failing_simulation_after_the_plan_marks_the_set_incomplete(tmp_path, capsys, monkeypatch):
    from lcsim_core import night

    def broken(*a, **kw):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(night, "simulate_night", broken)
    out_dir = tmp_path / "night"
    rc, _, err = _run(capsys, ["night", *SHORT, *QUICK, "--out", str(out_dir)])
    assert rc == 2 and "Input/output error" in err
    assert (out_dir / "INCOMPLETE.txt").exists() and "failed" in (out_dir / "INCOMPLETE.txt").read_text()


def test_ctrl_c_while_writing_frames_leaves_no_frame_of_the_unfinished_object(tmp_path, capsys, monkeypatch):
    from lcsim_core import synth

    st = _station(tmp_path, "pixels = [4096, 4096]", "pixels = [128, 128]")
    real = synth.write_fits
    written = []

    def interrupt_on_second(frame, path):
        if written:
            raise KeyboardInterrupt
        written.append(path)
        return real(frame, path)

    monkeypatch.setattr(synth, "write_fits", interrupt_on_second)
    out_dir = tmp_path / "night"
    rc, _, err = _run(capsys, ["night", *SHORT, *QUICK, "--station", str(st), "--frames", "3",
                               "--out", str(out_dir)])
    assert rc == 130 and written and not Path(written[0]).exists()      # the first frame was removed again
    lc = out_dir / "lightcurves"
    assert not list(lc.rglob("*.fits")) and not list(out_dir.rglob(".*"))
    assert [p.name for p in lc.glob("*.ecsv")] in ([], ["simulation.ecsv"])          # no object's light curve
    if (lc / "simulation.ecsv").exists():                                           # the summary: no object
        assert len(Table.read(lc / "simulation.ecsv")) == 0
    assert "kept 0 finished object(s)" in err and "nothing partial was written" in err
    assert "interrupted" in (out_dir / "INCOMPLETE.txt").read_text()
