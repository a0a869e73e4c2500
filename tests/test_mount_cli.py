"""``lcsim mount`` and ``lcsim mount-sim`` end to end, the per-night log, and TLE predictions."""
from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from astropy.time import Time

from app.cli import main
from app.mount.clock import ScaledClock
from app.mount.logs import close_night_logs, night_date
from app.mount.simulator import MountSimulator
from app.mount.tracking import SatelliteTracker, prediction_from_tle
from lcsim_core.frames import topocentric
from lcsim_core.orbit import Catalog, propagate
from lcsim_core.paths import TLE_DIR
from test_mount_support import SITE, STATION, rig, wrap_diff

pytestmark = pytest.mark.timeout(60)


NIGHT = Time("2026-12-14T06:00:00").unix   # 23:00 local at POGS, Sun far below the horizon
DAY = Time("2026-12-14T19:00:00").unix     # local noon at POGS


@pytest.fixture(params=[NIGHT, DAY], ids=["night", "day"])
def live_sim(request, monkeypatch):
    """The simulator and the CLI's driver share one real-time clock started at a fixed sky time,
    so the Sun rules are exercised deterministically, not by the hour the suite happens to run."""
    clock = ScaledClock(request.param, scale=1.0)
    monkeypatch.setattr("app.mount.mount.SystemClock", lambda: clock)
    sim = MountSimulator(SITE, clock, slew_rate_deg_s=90.0)
    sim.start()
    yield sim
    sim.stop()
    close_night_logs()


def test_cli_status_goto_park_and_the_night_log(live_sim, tmp_path, capsys):
    base = ["--port", live_sim.port, "--log-dir", str(tmp_path), "--model", "auto", "--timeout-s", "1"]
    assert main(["mount", "status", *base]) == 0
    out = capsys.readouterr().out
    assert "model lcsim-sim" in out and "RA " in out
    from app.mount.safety import SafetyPolicy
    up = math.degrees(SafetyPolicy.from_station(STATION).sun_altaz(live_sim.clock.now())[1]) > -0.833
    assert up == (live_sim.clock.start_unix == DAY)
    mark = len(live_sim.rx)
    rc = main(["mount", "goto", *base, "--az", "0", "--el", "45"])
    err = capsys.readouterr().err
    if up:                                                  # daytime at POGS: refused, and nothing moved
        assert rc == 2 and "'sun_up'" in err and b":MS#" not in live_sim.rx[mark:]
        assert main(["mount", "goto", *base, "--az", "0", "--el", "45", "--override-sun"]) == 0
    else:
        assert rc == 0
    assert b":MS#" in live_sim.rx[mark:]
    assert main(["mount", "park", *base]) == 0 and live_sim.parked
    assert main(["mount", "goto", *base, "--ra", "nonsense", "--dec", "1"]) == 2
    logs = list(tmp_path.glob("mount-*.log"))
    assert len(logs) == 1
    text = logs[0].read_text()
    assert ":GR#  <- '" in text and ":hP#" in text and "Z INFO" in text


def test_cli_mount_sim_prints_its_device(capsys):
    assert main(["mount-sim", "--seconds", "0.2"]) == 0
    assert capsys.readouterr().out.strip().startswith("/dev/")


def test_night_date_is_the_evening_date():
    t = Time("2026-12-14T06:00:00").unix                    # 23:00 local at POGS, night of the 13th
    assert str(night_date(t, STATION.lon_deg)) == "2026-12-13"
    assert str(night_date(Time("2026-12-14T12:00:00").unix, STATION.lon_deg)) == "2026-12-13"
    assert str(night_date(Time("2026-12-14T20:00:00").unix, STATION.lon_deg)) == "2026-12-14"


def test_tle_prediction_matches_frames_and_tracks_a_real_geo(caplog):
    cat = Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle").select(["GOES 16"])
    t0 = Time("2024-06-17T06:00:00").unix                   # night at POGS
    pred = prediction_from_tle(cat, STATION.location, t0, t0 + 900.0, step_s=10.0)
    tq = t0 + np.array([3.3, 401.7, 777.7])
    tt = Time(tq, format="unix")
    topo = topocentric(propagate(cat, tt).r_gcrs_m[0], tt, STATION.location)
    ra, dec = pred.fn(tq)
    assert np.all(np.abs(wrap_diff(ra, topo.ra_rad)) * np.cos(dec) < math.radians(0.1 / 3600))
    assert np.all(np.abs(dec - topo.dec_rad) < math.radians(0.1 / 3600))
    with caplog.at_level(logging.WARNING), rig(start=t0, scale=300.0) as (sim, m, clock):
        tr = SatelliteTracker(m, pred, 0.5)
        rep = tr.run(t0 + 600.0)
        assert rep.mode == "geo" and rep.windows and rep.windows[-1].end >= t0 + 590.0
        _, sra, sdec = sim.position()
        ora, odec = pred.jnow(sim.position()[0], SITE)
        from app.mount.coords import separation
        assert math.degrees(float(separation(sra, sdec, ora[0], odec[0]))) < 0.25


def test_cli_track_a_tle_object(live_sim, tmp_path, capsys):
    tle = str(TLE_DIR / "celestrak-weather-2024-06-17.tle")
    base = ["--port", live_sim.port, "--log-dir", str(tmp_path), "--model", "auto", "--timeout-s", "1"]
    assert main(["mount", "track", *base, "--tle", tle, "--duration-s", "2"]) == 2       # several objects
    assert "choose one with --object" in capsys.readouterr().err
    rc = main(["mount", "track", *base, "--tle", tle, "--object", "GOES 16", "--duration-s", "4"])
    out, err = capsys.readouterr()
    if live_sim.clock.start_unix == NIGHT:
        assert rc == 0 and "geo:" in out and "window " in out
    else:                                  # Sun up and no override: the rule that refused is named
        assert rc == 2 and "'sun_up'" in err, err


@pytest.mark.parametrize("target, field", [
    (["--az", "10", "--el", "100"], "el"),           # would alias to az 190, el 80: the mount moved there
    (["--ra", "12:00:00", "--dec", "95"], "dec"),    # was an astropy traceback
    (["--ra", "nan", "--dec", "10"], "ra"),          # was a traceback in the slew-path check
    (["--ra", "12:61:00", "--dec", "10"], "ra"),     # minutes >= 60
    (["--ra", "24:00:00", "--dec", "10"], "ra"),
])
def test_cli_goto_out_of_range_target_is_one_line_and_nothing_is_sent(live_sim, tmp_path, capsys, target, field):
    base = ["--port", live_sim.port, "--log-dir", str(tmp_path), "--timeout-s", "1", "--override-sun"]
    mark = len(live_sim.rx)
    assert main(["mount", "goto", *base, *target]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"field '{field}'" in err, err
    assert bytes(live_sim.rx[mark:]) == b""          # the port was not even used


def test_cli_angle_parser():
    from app.commands.mount import _angle
    assert _angle("05:35:17", True) == pytest.approx(math.radians((5 + 35 / 60 + 17 / 3600) * 15))
    assert _angle("-05:23:28", False) == pytest.approx(-math.radians(5 + 23 / 60 + 28 / 3600))
    assert _angle("-0:30", False) == pytest.approx(-math.radians(0.5))
    assert _angle("5.5", True) == pytest.approx(math.radians(82.5))
    assert _angle("90", False) == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("argv, field", [
    (["status", "--model", "foo"], "model"),
    (["track", "--tle", str(TLE_DIR / "celestrak-weather-2024-06-17.tle"), "--object", "41866",
      "--duration-s", "nan"], "duration_s"),
    (["track", "--tle", str(TLE_DIR / "celestrak-weather-2024-06-17.tle"), "--object", "41866",
      "--fov-deg", "-1"], "fov_deg"),
])
def test_cli_bad_mount_options_are_one_line_before_the_port_opens(tmp_path, capsys, argv, field):
    # the port does not exist: the option error must come first (these were tracebacks)
    rc = main(["mount", *argv, "--port", str(tmp_path / "no-such-port"), "--log-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and f"field '{field}'" in err, err
