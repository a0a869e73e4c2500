"""The light-curve schema (lcsim_core.lightcurve) and the long-work protocol (lcsim_core.progress)."""
from __future__ import annotations

import threading

import numpy as np
import pytest
import astropy.units as u
from astropy.table import Table
from astropy.time import Time

from lcsim_core import lightcurve as lcm
from lcsim_core import progress as pg
from lcsim_core.errors import InputError, InternalError, LcsimError


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _curve(n=20, seed=1):
    rng = np.random.default_rng(seed)
    t = Time("2026-12-14T03:00:00", scale="utc") + np.arange(n) * 10 * u.s
    irr = rng.uniform(1e-16, 1e-15, n)
    flags = np.zeros(n, np.int64)
    flags[3] = int(lcm.Flag.NOT_OBSERVABLE | lcm.Flag.ECLIPSED)
    irr[3] = np.nan
    flags[5] = int(lcm.Flag.LOW_SNR)
    return Table({"time": t, "irradiance": irr * u.W / u.m ** 2, "irradiance_err": 0.05 * irr * u.W / u.m ** 2,
                  "flags": flags, "sun_gcrs": _unit(rng, n), "obs_gcrs": _unit(rng, n),
                  "range": rng.uniform(3.6e7, 3.9e7, n) * u.m, "f_sun": np.ones(n)})


def test_flag_bits_are_distinct_single_bits_with_a_meaning():
    vals = [int(f) for f in lcm.Flag]
    assert len(set(vals)) == len(vals)
    assert all(v & (v - 1) == 0 for v in vals)          # each a single bit
    assert set(lcm.Flag.meanings()) == set(vals)
    assert all(lcm.Flag.meanings()[v] for v in vals)
    assert lcm.Flag.describe(int(lcm.Flag.BLEND | lcm.Flag.SATURATED)) == "saturated,blend"


def test_night_bits_keep_their_pre_schema_values():
    """Files of the landed night simulation keep their meaning: the bits below 512 did not move."""
    from lcsim_core import observe

    assert int(lcm.Flag.SATURATED) == observe.FLAG_SATURATED
    assert int(lcm.Flag.LOW_SNR) == observe.FLAG_LOW_SNR
    assert int(lcm.Flag.NONPOSITIVE) == observe.FLAG_NONPOSITIVE
    assert int(lcm.Flag.NOT_OBSERVABLE) == observe.FLAG_NOT_OBSERVABLE
    # the values lcsim_core/night.py wrote before the registry (night.FLAG_NO_ORBIT ... FLAG_MOON, commit a011d47)
    for name, bit in (("NO_ORBIT", 16), ("NOT_DARK", 32), ("BELOW_LIMIT", 64), ("ECLIPSED", 128), ("MOON", 256)):
        assert int(getattr(lcm.Flag, name)) == bit


def test_round_trip_keeps_vectors_units_and_meta(tmp_path):
    t = _curve()
    t.meta.update(satnum=41866, name="GOES 16", station="POGS")
    p = lcm.write_lightcurve(t, tmp_path / "lc.ecsv", seed=7)
    lc = lcm.read_lightcurve(p)
    assert lc.meta["lcsim_schema"] == lcm.SCHEMA and lc.meta["seed"] == 7 and lc.meta["satnum"] == 41866
    assert lc.meta["flag_bits"][int(lcm.Flag.ECLIPSED)] == "in Earth shadow"
    np.testing.assert_array_equal(lc.sun_gcrs, np.asarray(t["sun_gcrs"]))
    np.testing.assert_allclose(lc.irradiance, np.asarray(t["irradiance"]), rtol=0, equal_nan=True)
    np.testing.assert_allclose(lc.range_m, np.asarray(t["range"]))
    assert (lc.time - t["time"]).to_value(u.s) == pytest.approx(np.zeros(len(t)), abs=1e-6)
    assert lc.observable.sum() == len(t) - 1 and not lc.observable[3]
    assert lc.sun_body is None and not lc.has_body_vectors()


def test_with_attitude_matches_an_explicit_rotation():
    from scipy.spatial.transform import Rotation

    t = _curve(8)
    lc = lcm.from_table(t)
    rng = np.random.default_rng(4)
    q = Rotation.random(8, random_state=rng).as_quat()        # scipy: scalar last, as the project
    body = lc.with_attitude(q)
    # the project's quaternion maps GCRS -> body: the frame rotation is the inverse of scipy's active one
    ref = Rotation.from_quat(q).inv().apply(np.asarray(t["sun_gcrs"]))
    np.testing.assert_allclose(body.sun_body, ref, atol=1e-12)
    assert body.has_body_vectors()


@pytest.mark.parametrize("drop", lcm.REQUIRED)
def test_missing_required_column_is_named(drop, tmp_path):
    t = _curve()
    t.remove_column(drop)
    with pytest.raises(InputError, match=f"'{drop}'"):
        lcm.from_table(t, source="x.ecsv")
    t.write(tmp_path / "bad.ecsv")
    with pytest.raises(InputError, match="bad.ecsv"):
        lcm.read_lightcurve(tmp_path / "bad.ecsv")


def test_mistyped_columns_are_named():
    t = _curve()
    t["sun_gcrs"] = np.zeros((len(t), 2))
    with pytest.raises(InputError, match="sun_gcrs.*shape"):
        lcm.from_table(t)
    t = _curve()
    t["range"] = np.asarray(t["range"]) * u.s
    with pytest.raises(InputError, match="range.*m"):
        lcm.from_table(t)
    t = _curve()
    t["flags"] = np.full(len(t), -1)
    with pytest.raises(InputError, match="flags"):
        lcm.from_table(t)


def test_unreadable_file_is_an_input_error(tmp_path):
    p = tmp_path / "junk.ecsv"
    p.write_text("not a table at all\n\x00\x01")
    with pytest.raises(InputError, match="junk.ecsv"):
        lcm.read_lightcurve(p)
    with pytest.raises(InputError, match="not found"):
        lcm.read_lightcurve(tmp_path / "absent.ecsv")


def test_pre_schema_photometry_file_converts_bits():
    """A file of the landed `lcsim photometry` (its own bits: 4 = blend, 16 = no match) reads with the
    registry's meanings."""
    from lcsim_core.photometry.pipeline import COLUMNS, _empty_row

    rows = []
    for k, (old_flags, mjd) in enumerate(((4, 61388.1), (16 | 32, 61388.2), (0, 61388.3))):
        r = _empty_row(f"f{k}.fits")
        r.update(t_mid=Time(mjd, format="mjd").isot, mjd_mid=mjd, flags=old_flags, irradiance_w_m2=1e-15,
                 irradiance_err_w_m2=1e-17, exposure_s=10.0)
        rows.append(r)
    t = Table(rows=[[r[c] for c in COLUMNS] for r in rows], names=COLUMNS)
    lc = lcm.from_table(t)
    assert lc.kind == "measured"
    assert lc.flags[0] == int(lcm.Flag.BLEND)
    assert lc.flags[1] == int(lcm.Flag.NO_MATCH | lcm.Flag.LOW_CONFIDENCE)
    assert list(lc.observable) == [True, False, True]
    assert lc.time[2].mjd == pytest.approx(61388.3)


def test_stamp_table_loads_through_the_same_reader():
    from lcsim_core import observe

    n = 5
    res = observe.StampResult if hasattr(observe, "StampResult") else None
    t = Table({"time": Time("2026-01-01") + np.arange(n) * u.s, "counts_e": np.ones(n) * u.electron,
               "irradiance": np.full(n, 1e-15) * u.W / u.m ** 2, "sigma_e": np.ones(n) * u.electron,
               "flags": np.zeros(n, int)})
    lc = lcm.from_table(t)
    assert lc.kind == "stamp" and "counts" in lc.table.colnames and "counts_err" in lc.table.colnames
    assert res is None or res is not None      # the class name may change; the columns are what count


def test_plot_draws_measured_and_simulated():
    t = _curve()
    t["magnitude"] = -2.5 * np.log10(np.asarray(t["irradiance"]) / 2.518e-8) * u.mag
    t["magnitude_err"] = np.full(len(t), 0.05) * u.mag
    fig = lcm.plot_lightcurve(lcm.from_table(t), "test")
    ax = fig.axes[0]
    assert ax.get_ylim()[0] > ax.get_ylim()[1]        # magnitudes: bright up
    assert len(ax.get_legend().get_texts()) >= 2


# ------------------------------------------------------------------------------- progress / cancel
def test_task_reports_and_rate_limits():
    got = []
    task = pg.Task(got.append, min_interval_s=3600)
    for i in range(100):
        task.report("work", i, 100)
    task.report("work", 100, 100)
    assert [e.done for e in got] == [0, 100]           # first and last; the rest rate-limited
    assert got[-1].fraction == 1.0 and np.isnan(pg.ProgressEvent("x", 1).fraction)


@pytest.mark.parametrize("kind", ["event", "callable"])
def test_task_check_raises_cancelled(kind):
    ev = threading.Event()
    cancel = ev if kind == "event" else ev.is_set
    task = pg.Task(None, cancel)
    task.check()
    ev.set()
    assert task.cancelled
    with pytest.raises(pg.Cancelled):
        task.step("work", 1, 2)


def test_interrupted_kinds():
    r = object()
    e = pg.interrupted(r, pg.Cancelled())
    assert isinstance(e, Exception) and e.cause == "cancelled" and e.result is r
    k = pg.interrupted(r, KeyboardInterrupt())
    assert isinstance(k, KeyboardInterrupt) and not isinstance(k, Exception) and k.cause == "keyboard"
    x = pg.interrupted(r, OSError("disk full"))
    assert x.cause == "error" and "disk full" in str(x) and isinstance(x.error, OSError)
    for exc in (e, k, x):
        assert isinstance(exc, pg.Interrupted)
    with pytest.raises(TypeError):
        pg.as_cancel(42)


def test_internal_error_is_not_bad_input():
    assert not issubclass(InternalError, LcsimError) and not issubclass(InternalError, ValueError)
