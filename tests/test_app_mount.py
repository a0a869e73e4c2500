"""Mount panel against the bundled simulator (shared scaled clock): a goto, a refused goto with the
refusal shown and no target or motion command on the wire, and a short schedule run."""
from __future__ import annotations

import pytest

from test_app_support import make_window, wait_until
from test_mount_support import motion_bytes

pytestmark = pytest.mark.timeout(150)


def test_mount_panel_goto_refusal_and_schedule_run(qtbot, tmp_path):
    from lcsim_core import schedule as S
    win = make_window(qtbot, tmp_path, plan="inject")
    res = win.night_view.result
    sched = S.greedy_schedule(res.plan.windows, S.catalog_pointing(res.catalog, res.plan.station, res.plan.start,
                                                                      res.plan.stop), max_dwell_s=40,
                              min_dwell_s=20, settle_s=2.0)
    mv = win.mount_view
    mv.set_schedule(sched, res.catalog)
    assert len(mv.run_model.raw) == len(sched.observations) >= 2
    port = mv.start_simulator(start_unix=float(sched.observations[0].start.unix) - 20.0, scale=40.0,
                              slew_rate_deg_s=30.0)
    assert port and mv.sim is not None, win.errors.messages
    try:
        mv.connect_mount(port)
        wait_until(qtbot, lambda: mv.mount is not None and "model" in mv.status.text(), 15)
        assert "lcsim-sim" in mv.status.text()
        sim = mv.sim
        # a goto that the rules allow: the target and slew commands go out, the mount moves there
        mark = len(sim.rx)
        mv.goto_altaz(180.0, 50.0)
        wait_until(qtbot, lambda: b":MS#" in bytes(sim.rx[mark:]), 10)
        wait_until(qtbot, lambda: not sim.slewing, 20)
        # a refused goto (below the horizon limit): the reason is shown, nothing that moves is sent
        mark = len(sim.rx)
        n_ref = len(mv.refusals)
        mv.goto_altaz(180.0, 5.0)
        wait_until(qtbot, lambda: len(mv.refusals) > n_ref, 10)
        qtbot.wait(300)
        assert "horizon" in mv.refusal.text() and "REFUSED" in mv.refusal.text()
        assert motion_bytes(bytes(sim.rx[mark:])) == []
        assert "horizon" in mv.log_pane.toPlainText()
        assert any("horizon" in m for m in win.errors.messages)
        # the log pane shows the exchanges
        assert ":GR#" in mv.log_pane.toPlainText()
        # a short schedule run: two observations, tracked in turn on the scaled clock
        job = mv.run_schedule(limit=2)
        assert job is not None
        wait_until(qtbot, lambda: mv._run_job is None, 100)
        status = [r[3] for r in mv.run_model.raw[:2]]
        assert status == ["done", "done"], (status, mv.run_model.raw[:2], win.errors.messages[-3:])
        assert all(r[4] >= 1 and r[5] > 0 for r in mv.run_model.raw[:2])
        assert "finished" in mv.sched_label.text()
    finally:
        mv.shutdown()
