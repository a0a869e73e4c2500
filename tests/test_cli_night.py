"""``lcsim night`` end to end: outputs, one-line errors, no partial files, help, python -m app."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from astropy.table import Table

from app import cli

SHORT = ["--date", "2024-06-17T04:00:00", "--hours", "1.5", "--step", "30"]


def _run(capsys, argv):
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def test_full_night_run_writes_table_and_png(tmp_path, capsys):
    out_dir = tmp_path / "night"
    rc, out, err = _run(capsys, ["night", *SHORT, "--out", str(out_dir)])
    assert rc == 0, err
    files = sorted(p.name for p in out_dir.iterdir())
    assert files == ["elevation.png", "objects.ecsv", "windows.ecsv"]     # no temporaries left
    assert (out_dir / "elevation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    w = Table.read(out_dir / "windows.ecsv")
    o = Table.read(out_dir / "objects.ecsv")
    assert len(o) == 23 and len(w) > 0
    assert {"start", "end", "duration_s", "peak_elevation_deg", "min_moon_sep_deg", "sunlit_fraction",
            "element_age_days", "snr"} <= set(w.colnames)
    assert w["peak_elevation_deg"].unit == "deg" and np.all(w["peak_elevation_deg"] > 15)
    assert o.meta["snr"] == "not evaluated" and o.meta["station"] == "POGS"
    # every object either has a window or a reason
    assert all((n > 0) == (r == "observable") for n, r in zip(o["n_windows"], o["reason"]))
    assert "NOT EVALUATED" in out and "GOES 16" in out and "wrote" in out


@pytest.mark.parametrize("args, what", [
    (["--tle", "/nonexistent/file.tle"], "TLE file not found"),
    (["--station", "atlantis"], "unknown station 'atlantis'"),
    (["--date", "yesterday-ish"], "cannot read 'yesterday-ish' as a time"),
    (["--step", "-5"], "step"),
])
def test_bad_input_one_line_nonzero_no_output(tmp_path, capsys, args, what):
    out_dir = tmp_path / "out"
    rc, out, err = _run(capsys, ["night", *SHORT, *args, "--out", str(out_dir)])
    assert rc == 2
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("lcsim night: error:") and what in lines[0]
    assert not out_dir.exists()


def test_bad_tle_content_names_file_and_line(tmp_path, capsys):
    good = (Path(__file__).resolve().parent.parent / "data" / "tle" / "celestrak-weather-2024-06-17.tle").read_text()
    bad = tmp_path / "bad.tle"
    bad.write_text(good.replace("1 25338U 98030A   24169.93801846", "1 25338U 98030A   24169.93801847", 1))
    out_dir = tmp_path / "out"
    rc, _, err = _run(capsys, ["night", *SHORT, "--tle", str(bad), "--out", str(out_dir)])
    assert rc == 2 and "bad.tle" in err and "line 2" in err and len(err.strip().splitlines()) == 1
    assert not out_dir.exists()


def test_existing_outputs_untouched_on_failure(tmp_path, capsys):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "windows.ecsv").write_text("previous result\n")
    rc, _, _ = _run(capsys, ["night", *SHORT, "--station", "nowhere", "--out", str(out_dir)])
    assert rc == 2 and (out_dir / "windows.ecsv").read_text() == "previous result\n"
    assert sorted(p.name for p in out_dir.iterdir()) == ["windows.ecsv"]


def test_help_explains_with_examples(capsys):
    with pytest.raises(SystemExit) as ei:
        cli.main(["night", "--help"])
    assert ei.value.code == 0
    text = capsys.readouterr().out
    for needle in ("--station", "--tle", "--date", "--step", "--out", "examples:", "lcsim night --date 2024-06-17",
                   "SNR limit is not evaluated", "Element age"):
        assert needle in text


def test_missing_subcommand_module_is_tolerated(monkeypatch, capsys):
    monkeypatch.setattr(cli, "_command_modules", lambda: ["night", "not_written_yet"])
    parser = cli.build_parser()
    err = capsys.readouterr().err
    assert "not_written_yet" in err and "unavailable" in err
    assert parser.parse_args(["night"]).func is not None


def test_python_dash_m_app(tmp_path):
    r = subprocess.run([sys.executable, "-m", "app", "--list-stations"], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parent.parent, timeout=120)
    assert r.returncode == 0 and r.stdout.startswith("pogs") and "POGS" in r.stdout


def test_far_future_date_runs_and_every_warning_is_one_line(tmp_path, capsys):
    rc, out, err = _run(capsys, ["night", "--date", "2029-01-01", "--hours", "1", "--step", "60", "--quiet",
                                 "--out", str(tmp_path / "o")])
    assert rc == 0
    lines = [x for x in err.splitlines() if x.strip()]
    assert lines and all(x.startswith("lcsim") for x in lines) and "ERFA" not in err
    assert any("days old" in x for x in lines) and any("SNR not evaluated" in x for x in lines)
