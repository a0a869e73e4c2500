"""Injected faults: timeouts, garbage, NAK bursts, a disconnect mid-slew."""
from __future__ import annotations

import math
import time

import pytest

from app.mount.errors import MountFault, SafetyError
from app.mount.mount import MountState
from test_mount_support import altaz_target, rig, wrap_diff

pytestmark = pytest.mark.timeout(60)
TIMEOUT = 0.25


def _close(p, sim):
    _, ra, dec = sim.position()
    return abs(wrap_diff(p.ra, ra)) < math.radians(20 / 3600) and abs(p.dec - dec) < math.radians(2 / 3600)


def test_single_timeout_and_garbage_are_recovered():
    with rig(timeout_s=TIMEOUT) as (sim, m, clock):
        sim.inject("timeout", 1)
        t0 = time.monotonic()
        p = m.where_am_i()
        assert time.monotonic() - t0 < TIMEOUT + 1.0
        assert _close(p, sim) and m.state != MountState.FAULT
        sim.inject("garble", 2)                              # garbage must be rejected, not misread
        p = m.where_am_i()
        assert _close(p, sim) and m.state != MountState.FAULT
        assert [f for _, _, f in sim.commands].count("garble") == 2


def test_nak_burst_is_retried_then_reported():
    with rig(timeout_s=TIMEOUT) as (sim, m, clock):
        sim.inject("nak", 4)                                 # below the transport's 5 retries
        assert _close(m.where_am_i(), sim)
        sim.inject("nak", 100)
        t0 = time.monotonic()
        with pytest.raises(MountFault, match="busy"):
            m.where_am_i()
        assert time.monotonic() - t0 < 5.0
        assert m.state == MountState.FAULT


def test_goto_with_garbled_replies_still_lands():
    with rig(timeout_s=TIMEOUT) as (sim, m, clock):
        ra, dec = altaz_target(150.0, 50.0, clock.now())
        sim.inject("garble", 1)
        m.goto(ra, dec, frame="jnow")
        _, sra, sdec = sim.position()
        assert abs(sdec - dec) < math.radians(5 / 3600)


def test_timeouts_mid_slew_fault_and_stop_the_mount():
    with rig(timeout_s=TIMEOUT, scale=5.0) as (sim, m, clock):
        ra, dec = altaz_target(250.0, 30.0, clock.now())
        m.goto(ra, dec, frame="jnow", wait=False)
        sim.inject("timeout", 3)
        t0 = time.monotonic()
        with pytest.raises(MountFault) as e:
            m.wait_for_slew()
        assert time.monotonic() - t0 < 3 * TIMEOUT + 1.0
        assert "stop (:Q#) sent; the mount reports it is not slewing" in str(e.value)
        assert not sim.slewing                               # truth: the mount really stopped
        assert m.state == MountState.FAULT


def test_disconnect_mid_slew_tells_the_caller_the_mount_may_be_moving():
    with rig(timeout_s=TIMEOUT, scale=2.0) as (sim, m, clock):
        ra, dec = altaz_target(250.0, 30.0, clock.now())
        m.goto(ra, dec, frame="jnow", wait=False)
        time.sleep(0.1)
        sim.disconnect()
        t0 = time.monotonic()
        with pytest.raises(MountFault, match="MAY STILL BE MOVING") as e:
            m.wait_for_slew()
        assert "serial link lost" in str(e.value)
        assert time.monotonic() - t0 < TIMEOUT + 1.0
        assert sim.slewing                                   # truth: it is indeed still moving
        assert m.state == MountState.FAULT
        with pytest.raises(SafetyError, match="'fault'"):
            m.goto(ra, dec, frame="jnow")


def test_concurrent_callers_share_the_port_safely():
    import threading
    with rig(timeout_s=1.0) as (sim, m, clock):
        got, errors = [], []

        def poll():
            try:
                for _ in range(40):
                    got.append(m.where_am_i())
            except Exception as e:                          # noqa: BLE001 - any failure fails the test
                errors.append(e)

        th = threading.Thread(target=poll)
        th.start()
        ra, dec = altaz_target(220.0, 50.0, clock.now())
        m.goto(ra, dec, frame="jnow")
        th.join(20)
        assert not errors and len(got) == 40 and m._errors == 0
        assert not any(f for _, _, f in sim.commands)      # no fault was injected, none was needed
        _, sra, sdec = sim.position()
        assert abs(sdec - dec) < math.radians(5 / 3600)
