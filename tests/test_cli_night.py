"""``lcsim night`` end to end: plan and simulation outputs, one-line errors, no partial files, Ctrl-C, help,
python -m app."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from astropy.table import Table

from app import cli

SHORT = ["--date", "2024-06-17T04:00:00", "--hours", "1.5", "--step", "30"]
#: a quick simulation: two objects, three exposures per window
QUICK = ["--max-objects", "2", "--max-exposures", "3", "--seed", "1"]


def _run(capsys, argv):
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def test_plan_only_geometric_writes_table_and_png(tmp_path, capsys):
    out_dir = tmp_path / "night"
    rc, out, err = _run(capsys, ["night", *SHORT, "--plan-only", "--no-snr", "--out", str(out_dir)])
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
                   "the SNR limit is", "--no-snr", "Element age", "--plan-only", "--target", "--model", "--brdf",
                   "--attitude", "--frames", "--seed", "--max-objects", "--max-exposures", "tumble[:WX,WY,WZ"):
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
    rc, out, err = _run(capsys, ["night", "--date", "2029-01-01T04:00", "--hours", "1", "--step", "60", "--quiet",
                                 "--no-snr", *QUICK, "--out", str(tmp_path / "o")])
    assert rc == 0
    lines = [x for x in err.splitlines() if x.strip()]
    assert lines and all(x.startswith("lcsim") for x in lines) and "ERFA" not in err
    assert any("days old" in x for x in lines) and any("SNR not evaluated" in x for x in lines)
    # the simulation still runs on the old elements and says so
    assert "days old" in out and "simulated geometry is the old elements' prediction" in out
    assert len(Table.read(tmp_path / "o" / "lightcurves" / "simulation.ecsv")) >= 1


def test_default_run_plans_with_snr_and_simulates(tmp_path, capsys):
    out_dir = tmp_path / "night"
    rc, out, err = _run(capsys, ["night", *SHORT, *QUICK, "--out", str(out_dir)])
    assert rc == 0, err
    o = Table.read(out_dir / "objects.ecsv")
    w = Table.read(out_dir / "windows.ecsv")
    assert o.meta["snr"] == "evaluated" and set(w["snr"]) == {"passed"} and "SNR: evaluated" in out
    lc = out_dir / "lightcurves"
    summary = Table.read(lc / "simulation.ecsv")
    assert len(summary) == 2 and "first 2 of" in out and "cap max_objects" in out     # the cap is said
    for row in summary:
        tab = Table.read(lc / row["lightcurve"])
        assert len(tab) == 3 * row["n_windows"] and {"counts", "magnitude", "snr", "flags"} <= set(tab.colnames)
        assert (lc / row["lightcurve"].replace(".ecsv", ".png")).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in lc.rglob(".*")]                                          # no temporaries
    assert "seed 1" in out and "wrote 2 light curve(s)" in out


def test_seed_reproduces_the_light_curves(tmp_path, capsys):
    args = ["night", *SHORT, *QUICK, "--target", "GOES 16", "--no-plot", "--quiet"]
    tabs = []
    for k in range(2):
        rc, _, err = _run(capsys, [*args, "--out", str(tmp_path / str(k))])
        assert rc == 0, err
        tabs.append(Table.read(tmp_path / str(k) / "lightcurves" / "41866_goes_16.ecsv"))
    np.testing.assert_array_equal(np.asarray(tabs[0]["counts"]), np.asarray(tabs[1]["counts"]))


@pytest.mark.parametrize("args, what", [
    (["--model", "/nonexistent/sat.obj"], "model file not found"),
    (["--model", "teapot"], "unknown model 'teapot'"),
    (["--attitude", "wobble"], "cannot read attitude 'wobble'"),
    (["--brdf", "shiny"], "unknown BRDF 'shiny'"),
    (["--target", "SPUTNIK 1"], "unknown target(s) SPUTNIK 1"),
    (["--frames", "-1"], "--frames must be >= 0"),
    (["--seed", "-1"], "--seed must be a non-negative integer"),
])
def test_bad_simulation_option_one_line_no_output(tmp_path, capsys, args, what):
    out_dir = tmp_path / "out"
    rc, out, err = _run(capsys, ["night", *SHORT, *args, "--out", str(out_dir)])
    assert rc == 2
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("lcsim night: error:") and what in lines[0]
    assert not out_dir.exists()


def test_ctrl_c_keeps_finished_objects_and_exits_130(tmp_path, capsys, monkeypatch):
    from lcsim_core import night

    real = night.simulate_exposures
    calls = []

    def interrupted_on_second_object(obj, *a, **kw):
        calls.append(obj.satnum)
        if len(set(calls)) > 1:
            raise KeyboardInterrupt
        return real(obj, *a, **kw)

    monkeypatch.setattr(night, "simulate_exposures", interrupted_on_second_object)
    out_dir = tmp_path / "night"
    rc, out, err = _run(capsys, ["night", *SHORT, *QUICK, "--out", str(out_dir)])
    assert rc == 130
    assert "interrupted; kept 1 finished object(s)" in err and "nothing partial" in err
    lc = out_dir / "lightcurves"
    files = sorted(p.name for p in lc.iterdir())
    stem = f"{calls[0]}_"
    assert len(files) == 3 and files[-1] == "simulation.ecsv" and all(f.startswith(stem) for f in files[:2])
    assert len(Table.read(lc / files[0])) == 3 and len(Table.read(lc / "simulation.ecsv")) == 1
    # the set is marked incomplete (issue 16): the marker says it was interrupted
    assert sorted(p.name for p in out_dir.iterdir()) == ["INCOMPLETE.txt", "elevation.png", "lightcurves",
                                                         "objects.ecsv", "windows.ecsv"]
    assert "interrupted" in (out_dir / "INCOMPLETE.txt").read_text() and "INCOMPLETE.txt" in err


def test_snr_constraint_is_active_by_default(tmp_path, capsys):
    rc, out, err = _run(capsys, ["night", *SHORT, "--plan-only", "--snr-albedo-area", "1e-6", "--quiet",
                                 "--out", str(tmp_path / "o")])
    assert rc == 0, err
    o = Table.read(tmp_path / "o" / "objects.ecsv")
    assert o.meta["snr"] == "evaluated" and o["n_windows"].sum() == 0        # magnitude ~27.7: never SNR > 3
    assert any(r.startswith("below the SNR limit (3)") for r in o["reason"])
    rc, _, err = _run(capsys, ["night", *SHORT, "--plan-only", "--quiet", "--out", str(tmp_path / "p")])
    assert rc == 0 and Table.read(tmp_path / "p" / "objects.ecsv")["n_windows"].sum() > 0
