"""Issue 10's hardening items: validation of every [mount] field and option, unpark, an exclusive port,
the element-age warning, interruption and lost-link safety, the simulator's own Sun rule."""
from __future__ import annotations

import math

import numpy as np
import pytest

from app.cli import main
from app.mount.capabilities import CAPABILITIES
from app.mount.clock import ScaledClock, VirtualClock
from app.mount.errors import PortBusy, SafetyError
from app.mount.safety import SafetyPolicy
from app.mount.simulator import MountSimulator
from app.mount.transport import LocalTransport, Transport
from lcsim_core.errors import InputError
from lcsim_core.paths import TLE_DIR
from station_config.loader import MOUNT_MODELS, parse_station, preset_dir
from app.mount.mount import Mount
from test_mount_support import NIGHT, NOON, SITE, STATION, altaz_target, motion_bytes, rig, sun_jnow

pytestmark = pytest.mark.timeout(60)
POGS_TOML = (preset_dir() / "pogs.toml").read_text()


def test_loader_model_list_is_the_drivers():
    assert set(MOUNT_MODELS) == set(CAPABILITIES) | {"auto"}


@pytest.mark.parametrize("old, new, field", [
    ('model = "generic-lx200"', 'model = "bogus-mount"', "mount.model"),
    ("timeout_s = 5.0", "timeout_s = nan", "mount.timeout_s"),
    ("timeout_s = 5.0", "timeout_s = 0", "mount.timeout_s"),
    ("slew_rate_deg_s = 4.0", "slew_rate_deg_s = -5", "mount.slew_rate_deg_s"),
    ("slew_rate_deg_s = 4.0", "slew_rate_deg_s = 0", "mount.slew_rate_deg_s"),
    ("sun_exclusion_deg = 30.0", "sun_exclusion_deg = 0", "mount.sun_exclusion_deg"),
    ("sun_exclusion_deg = 30.0", "sun_exclusion_deg = 5", "mount.sun_exclusion_deg"),
    ("baudrate = 9600", "baudrate = 0", "mount.baudrate"),
    ("baudrate = 9600", "baudrate = 9600.5", "mount.baudrate"),
    ('parity = "N"', 'parity = "X"', "mount.parity"),
    ("bytesize = 8", "bytesize = 9", "mount.bytesize"),
    ("stopbits = 1", "stopbits = 3", "mount.stopbits"),
    ('port = "/dev/ttyUSB0"', 'port = ""', "mount.port"),
    ("settle_s = 2.0", "settle_s = -1", "mount.settle_s"),
    ("park_el_deg = 32.9", "park_el_deg = 95", "mount.park_el_deg"),
    ("park_el_deg = 32.9\n", "", "mount.park_el_deg"),
    ("park_az_deg = 0.0", "park_az_deg = 360", "mount.park_az_deg"),
    ("settle_s = 2.0", "settle_s = 2.0\nsun_exclusion_off = 1", "mount.sun_exclusion_off"),
])
def test_every_mount_field_is_validated_at_load_time_in_one_line(old, new, field):
    assert old in POGS_TOML
    with pytest.raises(InputError) as e:
        parse_station(POGS_TOML.replace(old, new), "st.toml")
    text = str(e.value)
    assert f"field '{field}'" in text and "st.toml" in text and len(text.splitlines()) == 1, text


def test_sun_cone_off_needs_the_loud_opt_out():
    text = POGS_TOML.replace("sun_exclusion_deg = 30.0", "sun_exclusion_deg = 0\nsun_exclusion_off = true")
    with pytest.warns(UserWarning, match="THE DRIVER WILL POINT CLOSE TO THE SUN"):
        st = parse_station(text, "solar.toml")
    assert st.mount.sun_exclusion_off and st.mount.sun_exclusion_deg == 0
    p = SafetyPolicy.from_station(st)
    assert p.sun_exclusion == 0.0
    with pytest.raises(ValueError, match="opt-out"):
        SafetyPolicy(SITE, sun_exclusion_deg=0.0)              # the driver refuses it without the opt-out


def test_settle_s_default_and_preset():
    st = parse_station(POGS_TOML.replace("settle_s = 2.0\n", ""), "x.toml")
    assert st.mount.settle_s == 2.0
    assert parse_station(POGS_TOML.replace("settle_s = 2.0", "settle_s = 0.7"), "x.toml").mount.settle_s == 0.7


@pytest.mark.parametrize("argv, field", [
    (["mount", "status", "--timeout-s", "nan"], "timeout_s"),
    (["mount", "status", "--timeout-s", "-1"], "timeout_s"),
    (["mount", "status", "--baudrate", "0"], "baudrate"),
    (["mount", "status", "--baudrate", "fast"], "baudrate"),
    (["mount", "status", "--model", "bogus"], "model"),
    (["mount", "status", "--port", " "], "port"),
    (["mount-sim", "--model", "bogus"], "model"),
    (["mount-sim", "--slew-rate-deg-s", "-5"], "slew_rate_deg_s"),
    (["mount-sim", "--slew-rate-deg-s", "0"], "slew_rate_deg_s"),
    (["mount-sim", "--seconds", "nan"], "seconds"),
])
def test_every_option_is_one_line_before_anything_opens(tmp_path, capsys, argv, field):
    if argv[0] == "mount":
        argv = argv + (["--port", str(tmp_path / "nope")] if "--port" not in argv else []) + ["--log-dir", str(tmp_path)]
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and f"field '{field}'" in err, err


def test_station_with_a_bogus_model_is_one_line_at_status(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(POGS_TOML.replace('model = "generic-lx200"', 'model = "bogus-mount"'))
    rc = main(["mount", "status", "--station", str(f), "--port", str(tmp_path / "nope"), "--log-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "mount.model" in err and "bad.toml" in err, err


@pytest.fixture
def live_sim(monkeypatch):
    clock = ScaledClock(NIGHT, scale=1.0)
    monkeypatch.setattr("app.mount.mount.SystemClock", lambda: clock)
    sim = MountSimulator(SITE, clock, slew_rate_deg_s=90.0)
    sim.start()
    yield sim
    sim.stop()
    from app.mount.logs import close_night_logs
    close_night_logs()


def test_cli_park_then_unpark_then_goto(live_sim, tmp_path, capsys):
    base = ["--port", live_sim.port, "--log-dir", str(tmp_path), "--model", "auto", "--timeout-s", "1"]
    assert main(["mount", "park", *base]) == 0 and live_sim.parked
    assert main(["mount", "goto", *base, "--az", "200", "--el", "40"]) == 2
    err = capsys.readouterr().err                               # a new session cannot know; the controller says
    assert "the mount is parked" in err and "lcsim mount unpark" in err, err
    assert main(["mount", "unpark", *base]) == 0 and not live_sim.parked
    assert main(["mount", "goto", *base, "--az", "200", "--el", "40"]) == 0


def test_second_client_on_the_port_is_refused_clearly(live_sim, tmp_path, capsys):
    a = Transport(live_sim.port, timeout_s=0.5)
    a.open()
    try:
        with pytest.raises(PortBusy, match="is busy: another program"):
            Transport(live_sim.port, timeout_s=0.5).open()
        rc = main(["mount", "status", "--port", live_sim.port, "--log-dir", str(tmp_path), "--timeout-s", "1"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and "is busy" in err[-1]
        assert a.exchange(":GVP#") == "lcsim-sim"                   # the first client is undisturbed
    finally:
        a.close()


def test_track_warns_about_old_elements(live_sim, tmp_path, capsys):
    tle = str(TLE_DIR / "celestrak-weather-2024-06-17.tle")     # 910 days before NIGHT
    base = ["--port", live_sim.port, "--log-dir", str(tmp_path), "--model", "auto", "--timeout-s", "1"]
    main(["mount", "track", *base, "--tle", tle, "--object", "GOES 16", "--duration-s", "2"])
    err = capsys.readouterr().err
    import re
    assert re.search(r"warning: the elements of GOES 16 are 9[01]\d days old", err), err


def test_override_lifts_only_daylight_never_the_cone_for_any_motion():
    """With the Sun up and the override: a goto, rates, a tracking mode and unpark near the Sun are
    refused by the cone; the same far from the Sun are allowed."""
    with rig(start=NOON, scale=20.0) as (sim, m, clock):
        t = clock.now()
        sra, sdec = sun_jnow(t)
        mark = len(sim.rx)
        with pytest.raises(SafetyError, match="'sun_exclusion'"):
            m.goto(sra + math.radians(20.0), sdec, frame="jnow", override_sun=True)
        ra, dec = sra + math.radians(40.0) / math.cos(sdec), sdec       # 40 deg east of the Sun
        m.goto(ra, dec, frame="jnow", override_sun=True)
        mark = len(sim.rx)
        with pytest.raises(SafetyError, match="'sun_exclusion'"):   # rates that walk into the cone
            m.set_rates(-math.radians(0.5), 0.0, override_sun=True)
        assert motion_bytes(bytes(sim.rx[mark:])) == []
        m.set_rates(math.radians(0.05), 0.0, override_sun=True)        # away from it: allowed
        assert m.rates[0] == pytest.approx(sim.rate_ra, abs=1e-12) and sim.rate_ra > 0
        m.set_tracking("sidereal", override_sun=True)
        assert m.rates == (0.0, 0.0) == (sim.rate_ra, sim.rate_dec)    # reported == commanded == controller


def test_lost_link_with_rates_on_says_plainly_the_mount_may_still_move():
    with rig(start=NIGHT, scale=20.0, timeout_s=0.25) as (sim, m, clock):
        ra, dec = altaz_target(150.0, 50.0, clock.now())
        m.goto(ra, dec, frame="jnow")
        m.set_rates(math.radians(0.01), 0.0)
        sim.disconnect()
        msg = m.emergency_stop("test: link lost")
        assert "could not" in msg.lower() and "THE MOUNT MAY STILL BE MOVING" in msg
        assert sim.rate_ra != 0.0                                     # truth: it is still moving


def test_exception_in_a_track_stops_the_mount_and_zeroes_offsets():
    from app.mount.tracking import Prediction, SatelliteTracker
    with rig(start=NIGHT, scale=20.0) as (sim, m, clock):
        t0 = clock.now()
        ra0, dec0 = altaz_target(150.0, 50.0, t0)
        calls = {"n": 0}

        def fn(t):
            calls["n"] += 1
            if calls["n"] > 40:
                raise RuntimeError("prediction failed")
            t = np.asarray(t, float)
            return ra0 + math.radians(0.05) * (t - t0), np.full(t.shape, dec0)
        with pytest.raises(RuntimeError, match="prediction failed"):
            SatelliteTracker(m, Prediction(fn, "jnow"), 1.0, update_s=0.5).run(t0 + 120.0, mode="rates")
        assert (sim.rate_ra, sim.rate_dec) == (0.0, 0.0) and not sim.slewing
        assert m.rates == (0.0, 0.0)
        assert ":Q#" in sim.sent_commands()[-8:]


def test_simulator_sun_rule_is_an_option_and_off_by_default():
    clock = VirtualClock(NOON)
    for limit, refused in ((None, False), (30.0, True)):
        sim = MountSimulator(SITE, clock, sun_limit_deg=limit)
        tr = LocalTransport(sim)
        tr.open()
        from app.mount.protocol import LX200
        lx = LX200(tr)
        lx.set_precision(True)
        sra, sdec = sun_jnow(clock.now())
        lx.set_target(sra + math.radians(10.0), sdec + math.radians(5.0))
        if refused:
            with pytest.raises(Exception, match="Too close to the Sun"):
                lx.slew()
            assert sim.sun_refusals == 1 and not sim.slewing
        else:
            lx.slew()
            assert sim.slewing
        tr.close()


def test_leaving_a_with_block_on_an_error_stops_the_slew():
    clock = VirtualClock(NIGHT)
    sim = MountSimulator(SITE, clock)
    with pytest.raises(RuntimeError, match="controller crashed"):
        with Mount(LocalTransport(sim), SafetyPolicy.from_station(STATION), clock=clock, poll_s=0.01) as m:
            m.connect()
            ra, dec = altaz_target(200.0, 30.0, clock.now())
            m.goto(ra, dec, frame="jnow", wait=False)
            clock.sleep(1.0)
            assert sim.position() and sim.slewing
            raise RuntimeError("controller crashed")
    assert not sim.slewing and ":Q#" in sim.sent_commands()[-3:]
