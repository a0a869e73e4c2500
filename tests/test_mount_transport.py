"""Transport framing over loop:// and the wire formats (no mount needed)."""
from __future__ import annotations

import math
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.mount.coords import format_dec, format_ra, parse_dec, parse_ra
from app.mount.errors import Disconnected, MountTimeout, ProtocolError
from app.mount.transport import Reply, Transport

pytestmark = pytest.mark.timeout(30)


@pytest.fixture
def loop():
    t = Transport("loop://", timeout_s=0.3)
    t.open()
    yield t
    t.close()


def test_loop_framing_string_char_goto(loop):
    # loop:// echoes what we write: the reply is our own command, cut at the first '#'
    assert loop.exchange(":GR#") == ":GR"
    assert loop.exchange(":Sr12:00:00#", Reply.CHAR) == ":"
    assert loop.exchange("0", Reply.GOTO) == "0"
    assert loop.exchange(":Q#", Reply.NONE) == ""


def test_stale_input_is_flushed_before_each_command(loop):
    loop._ser.write(b"99:99:99#stale#")      # bytes left over from an earlier, abandoned reply
    time.sleep(0.05)
    assert loop.exchange(":GD#") == ":GD"


def test_read_never_outlasts_the_timeout(loop):
    t0 = time.monotonic()
    with pytest.raises(MountTimeout, match="no complete reply"):
        loop.exchange("abc", Reply.STRING)     # echo has no '#': never complete
    assert 0.25 < time.monotonic() - t0 < 1.0                # bounded by the timeout (+ scheduling slack)


def test_one_lock_per_exchange_under_threads(loop):
    bad = []

    def worker(k):
        for i in range(30):
            cmd = f":X{k:02d}{i:03d}#"
            r = loop.exchange(cmd)
            if r != cmd[:-1]:
                bad.append((cmd, r))

    th = [threading.Thread(target=worker, args=(k,)) for k in range(6)]
    [x.start() for x in th]
    [x.join(20) for x in th]
    assert not bad


def test_closed_port_and_bad_device_are_clear_errors(tmp_path):
    t = Transport("loop://", timeout_s=0.2)
    with pytest.raises(Disconnected, match="not open"):
        t.exchange(":GR#")
    with pytest.raises(Disconnected, match="cannot open mount port"):
        Transport(str(tmp_path / "no-such-tty")).open()


@pytest.mark.parametrize("make_error", [
    lambda: __import__("termios").error(5, "Input/output error"),   # pty gone during tcdrain
    lambda: OSError(5, "Input/output error"),
])
def test_link_lost_mid_exchange_is_disconnected(loop, monkeypatch, make_error):
    """A port that vanishes while a command is written raises Disconnected, whatever
    exception type the OS layer uses (termios.error is not an OSError)."""
    def broken_flush():
        raise make_error()
    monkeypatch.setattr(loop._ser, "flush", broken_flush)
    with pytest.raises(Disconnected, match="lost during"):
        loop.exchange(":D#")


def test_lenient_parsing_any_separator():
    assert parse_ra("12:34:56")[1] is True
    assert parse_ra("12 34 56") == parse_ra("12h34m56")
    assert parse_ra("12:34.5") == (pytest.approx((12 + 34.5 / 60) * math.pi / 12), False)
    assert parse_dec("-12\xdf34'56")[0] == pytest.approx(-math.radians(12 + 34 / 60 + 56 / 3600))
    assert parse_dec("+05*07") == (pytest.approx(math.radians(5 + 7 / 60)), False)
    for bad in ["", "\xa5Z?\x03", "25:00:00", "12:61:00", "1234", "+91*00:00"]:
        with pytest.raises(ProtocolError):
            parse_ra(bad) if ":" in bad and "+" not in bad else parse_dec(bad)


@settings(max_examples=300, deadline=None)
@given(st.floats(0, 2 * math.pi - 1e-9), st.floats(-math.pi / 2, math.pi / 2))
def test_wire_round_trip_within_resolution(ra, dec):
    for high, r_res, d_res in ((True, 1.0, 1.0), (False, 6.0, 60.0)):   # RA seconds, Dec arcsec
        ra2, h = parse_ra(format_ra(ra, high))
        dec2, h2 = parse_dec(format_dec(dec, high))
        assert h == high and h2 == high
        dra = ((ra2 - ra + math.pi) % (2 * math.pi) - math.pi) * 43200 / math.pi
        assert abs(dra) <= r_res / 2 + 1e-6
        assert abs(dec2 - dec) * 206264.806 <= d_res / 2 + 1e-6
