"""lcsim_core.plotworker: figures drawn in a second process are the ones drawn in-process; failures
and a dead child are handled (the night's guarantees: every figure on disk after wait(), a failed
figure's object cleaned up)."""
from __future__ import annotations

import numpy as np
import pytest
from astropy import units as u
from astropy.table import Table
from astropy.time import Time

from lcsim_core import plotworker
from lcsim_core.plotworker import PlotWorker, lightcurve_png


def _table(n=300):
    rng = np.random.default_rng(0)
    mag = 13 + 0.3 * np.sin(np.arange(n) / 40) + rng.normal(0, 0.01, n)
    return Table({"time": Time("2026-12-14T01:00:00") + np.arange(n) * 10 * u.s, "window": np.zeros(n, int),
                  "magnitude": mag * u.mag, "magnitude_err": np.full(n, 0.01) * u.mag,
                  "magnitude_true": (mag - 0.001) * u.mag, "flags": np.zeros(n, np.int32)})


def _failing(path):
    raise ValueError("no figure today")


def test_child_draws_the_same_png_as_the_caller(tmp_path):
    tab = _table()
    lightcurve_png(tab, "t", tmp_path / "here.png")
    with PlotWorker(background=True) as pw:
        pw.submit(lightcurve_png, tab, "t", tmp_path / "there.png")
    assert pw.background                                     # it really ran in the child
    assert (tmp_path / "there.png").read_bytes() == (tmp_path / "here.png").read_bytes()
    assert not list(tmp_path.glob(".*"))                     # atomic: no temporaries left


def test_failed_figure_runs_on_error_and_raises(tmp_path):
    cleaned = []
    pw = PlotWorker(background=True)
    pw.submit(lightcurve_png, _table(), "ok", tmp_path / "ok.png")
    pw.submit(_failing, tmp_path / "bad.png", on_error=lambda: cleaned.append(1))
    with pytest.raises(ValueError, match="no figure today"):
        pw.wait()
    assert cleaned == [1] and (tmp_path / "ok.png").exists() and not (tmp_path / "bad.png").exists()


def test_dead_child_figures_still_land_on_disk(tmp_path):
    """The child killed: the figure is drawn in-process or by a fresh child, never lost."""
    pw = PlotWorker(background=True).start()
    child = plotworker._shared_pool()
    child.proc.kill()
    child.proc.wait()
    pw.submit(lightcurve_png, _table(), "t", tmp_path / "a.png")
    pw.wait()
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with PlotWorker(background=True) as pw2:                 # a later batch gets a fresh child
        pw2.submit(lightcurve_png, _table(), "t", tmp_path / "b.png")
    assert (tmp_path / "b.png").exists() and plotworker._shared_pool().proc.poll() is None


def test_night_files_written_by_the_child_equal_the_in_process_ones(tmp_path, monkeypatch):
    """simulate_night with the worker forced on (LCSIM_PLOT_WORKER=1: the light curve's ECSV and PNG
    written by the child) against the worker off: the same files, byte for byte."""
    from lcsim_core import night
    from lcsim_core.orbit import Catalog
    from lcsim_core.paths import TLE_DIR
    from station_config import load_station

    cat = Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle")
    st = load_station("pogs")
    for mode in ("1", "0"):
        monkeypatch.setenv("LCSIM_PLOT_WORKER", mode)
        night.simulate_night(cat, st, targets=["goes 16"], start="2024-06-17T05:00:00", stop="2024-06-17T05:10:00",
                             model="cube", rng=np.random.default_rng(5), seed=5, out_dir=tmp_path / mode)
    names = sorted(p.name for p in (tmp_path / "1").iterdir())
    assert names == ["41866_goes_16.ecsv", "41866_goes_16.png", "simulation.ecsv"]
    for n in ("41866_goes_16.ecsv", "41866_goes_16.png"):
        assert (tmp_path / "1" / n).read_bytes() == (tmp_path / "0" / n).read_bytes()
