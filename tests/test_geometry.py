"""Issue 9 contracts: one scene geometry per chunk, the written light curve's geometry columns, the long-work
protocol in the night simulation and planning, thread safety of the sky model, bugs reported as bugs."""
from __future__ import annotations

import threading
import time

import astropy.units as u
import numpy as np
import pytest
from astropy.table import Table
from astropy.time import Time
from scipy.spatial.transform import Rotation

from lcsim_core import ccd, constraints, ephemeris, exposures, night, orbit, scene, sky
from lcsim_core.lightcurve import Flag, read_lightcurve
from lcsim_core.progress import Interrupted
from tests.test_night_sim import catalog, station  # noqa: F401 (the POGS station and weather TLE fixtures)


def _count(monkeypatch, module, name, log):
    real = getattr(module, name)

    def wrapped(*a, **kw):
        log.append(a[0] if a else None)
        return real(*a, **kw)

    monkeypatch.setattr(module, name, wrapped)


def test_one_sun_one_moon_one_airmass_per_chunk(station, catalog, monkeypatch):
    """A chunk of exposures evaluates the Sun and the Moon once each and the line of sight's airmass once
    (the sky model, the extinction and the airmass column share it)."""
    goes = catalog.select([41866]).objects[0]
    t_mid = Time("2024-06-17T04:00:05") + np.arange(40) * 10.0 * u.s
    sc = scene.default_scene(goes.name, goes.tles[-1], model="cube", attitude="fixed")
    sun, moon, airmass = [], [], []
    _count(monkeypatch, ephemeris, "sun_gcrs", sun)
    _count(monkeypatch, ephemeris, "moon_gcrs", moon)
    _count(monkeypatch, ccd, "pickering_airmass", airmass)
    tab, lc, geom = exposures.simulate_exposures(goes, sc, t_mid, station, station.telescope,
                                                 np.random.default_rng(3), t_ref=t_mid[0])
    assert len(sun) == 1 and len(moon) == 1
    z_los = 0.5 * np.pi - geom.pointing_el_rad
    los_calls = [a for a in airmass if np.shape(a) == z_los.shape and np.allclose(a, z_los, rtol=0, atol=1e-15)]
    assert len(los_calls) == 1
    assert np.isfinite(np.asarray(tab["counts"], float)).sum() == 40       # GEO at night: all measured
    # the airmass column is the one evaluated airmass, and equals Pickering's formula written out here
    h = np.degrees(geom.el_rad)
    np.testing.assert_allclose(np.asarray(tab["airmass"]), 1 / np.sin(np.radians(h + 244 / (165 + 47 * h ** 1.1))),
                               rtol=1e-12)


def test_written_curve_has_consistent_geometry_columns(station, catalog, tmp_path):
    res = night.simulate_night(catalog, station, targets=["goes 16"], start="2024-06-17T04:00:00",
                               stop="2024-06-17T04:05:00", model="cube", attitude="spin:1:0,0,1",
                               rng=np.random.default_rng(5), seed=5, out_dir=tmp_path)
    lc = read_lightcurve(tmp_path / "41866_goes_16.ecsv")
    assert lc.kind == "simulated" and lc.meta["seed"] == 5 and lc.meta["station"] == "POGS"
    assert lc.meta["satnum"] == 41866 and lc.meta["element_epoch"].startswith("2024-06-1")
    assert lc.meta["model"] == "cube" and lc.meta["engine"] == "convex" and "spin" in lc.meta["attitude"]
    assert lc.meta["flag_bits"][int(Flag.ECLIPSED)] == Flag.meanings()[int(Flag.ECLIPSED)]
    ok = lc.observable
    assert ok.sum() == len(lc) == len(res.objects[0].table)
    for v in (lc.sun_gcrs, lc.obs_gcrs, lc.vel_gcrs, lc.sun_body[ok], lc.obs_body[ok]):
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, rtol=1e-12)
    # the body vectors are the GCRS ones rotated by the written quaternion (scipy's rotation: independent)
    C = Rotation.from_quat(lc.quaternion[ok]).as_matrix().transpose(0, 2, 1)      # GCRS -> body components
    np.testing.assert_allclose(np.einsum("nij,nj->ni", C, lc.sun_gcrs[ok]), lc.sun_body[ok], atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", C, lc.obs_gcrs[ok]), lc.obs_body[ok], atol=1e-12)
    cos_phase = np.cos(np.radians(np.asarray(lc.table["phase_angle"], float)))
    np.testing.assert_allclose(np.einsum("ni,ni->n", lc.sun_body, lc.obs_body)[ok], cos_phase[ok], atol=1e-12)
    # object -> observer along the range: the station lies range metres away in that direction
    r = orbit.propagate(orbit.Catalog(list(catalog.select([41866]).objects[0].tles)), lc.time).r_gcrs_m[0]
    fr = constraints.station_frame(lc.time, station)
    np.testing.assert_allclose(r + lc.obs_gcrs * lc.range_m[:, None], fr.r_obs_m, atol=1e-3)
    # irradiance error: the counts error through the same calibration as the irradiance
    np.testing.assert_allclose(lc.irradiance_err / lc.irradiance,
                               np.asarray(lc.table["counts_err"]) / np.asarray(lc.table["counts"]), rtol=1e-9)
    assert np.all(np.asarray(lc.table["exposure_s"]) == station.telescope.integration_time_s)


def test_cancel_stops_promptly_keeps_finished_and_marks_incomplete(station, catalog, tmp_path):
    stop = threading.Event()
    stamps = {}

    def progress(ev):
        if ev.data["window"] == 1 and ev.done == 0 and not stop.is_set():
            stop.set()
            stamps["set"] = time.perf_counter()

    with pytest.raises(Interrupted) as ei:
        night.simulate_night(catalog, station, targets=["goes 16", "goes 17"], start="2024-06-17T04:00:00",
                             stop="2024-06-17T04:02:00", model="cube", rng=np.random.default_rng(1),
                             progress=progress, cancel=stop, out_dir=tmp_path)
    delay = time.perf_counter() - stamps["set"]
    assert ei.value.cause == "cancelled" and not isinstance(ei.value, KeyboardInterrupt)
    assert delay < 5.0                                              # loose: the benchmark measures it
    kept = ei.value.result
    assert [o.satnum for o in kept.objects] == [41866]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["41866_goes_16.ecsv", "41866_goes_16.png",
                                                           "simulation.ecsv"]
    summary = Table.read(tmp_path / "simulation.ecsv")
    assert len(summary) == 1 and summary.meta["complete"] is False and "cancelled" in summary.meta["status"]


def test_an_interrupted_object_leaves_no_orphan_frames(station, catalog, tmp_path, monkeypatch):
    """Ctrl-C while the second frame of an object is written: the first frame is removed with it."""
    real, calls = exposures.write_frames, []

    def second_frame_interrupts(*a, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **kw)

    monkeypatch.setattr(night, "write_frames", second_frame_interrupts)
    with pytest.raises(Interrupted) as ei:
        night.simulate_night(catalog, station, targets=["goes 16"], start="2024-06-17T04:00:00",
                             stop="2024-06-17T04:01:00", model="cube", frames=3, rng=np.random.default_rng(2),
                             out_dir=tmp_path)
    assert ei.value.cause == "keyboard" and isinstance(ei.value, KeyboardInterrupt)
    left = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
    assert left == ["simulation.ecsv"]
    assert Table.read(tmp_path / "simulation.ecsv").meta["complete"] is False


def test_coming_night_evaluates_the_sun_twice_and_never_the_moon(station, monkeypatch):
    from lcsim_core.plan import coming_night

    sun, moon = [], []
    _count(monkeypatch, ephemeris, "sun_gcrs", sun)
    _count(monkeypatch, ephemeris, "moon_gcrs", moon)
    start, end = coming_night(station, "2024-06-17T00:00:00")
    assert len(sun) == 2 and len(moon) == 0
    # the edges are where the Sun crosses the limit, to the second (independent: a direct evaluation)
    lim = np.radians(station.constraints.sun_altitude_max_deg)
    alt = constraints.sun_altitude_rad(Time([start - 1 * u.s, start, end, end + 1 * u.s]), station)
    assert alt[0] > lim >= alt[1] and alt[2] <= lim < alt[3]


def test_sky_model_is_safe_from_several_threads(station):
    """One SkyModel, eight threads with different lines of sight at once: each gets its serial answer."""
    t = Time("2024-06-17T06:00:00") + np.arange(50) * u.min
    fr = constraints.station_frame(t, station)
    model = sky.SkyModel.for_station(station)
    rng = np.random.default_rng(0)
    geos = [sky.geometry_from_azel(rng.uniform(0, 2 * np.pi, 50), rng.uniform(0.3, 1.5, 50), fr.gcrs_to_enu,
                                   fr.r_sun_m - fr.r_obs_m, fr.r_moon_m - fr.r_obs_m, fr.r_moon_m, fr.r_sun_m)
            for _ in range(8)]
    serial = [model.rates(g).total for g in geos]
    out = [None] * 8
    barrier = threading.Barrier(8)

    def work(i):
        barrier.wait()
        for _ in range(20):
            out[i] = model.rates(geos[i]).total

    threads = [threading.Thread(target=work, args=(i,)) for i in range(8)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for a, b in zip(out, serial):
        np.testing.assert_array_equal(a, b)
    assert len({float(s[0]) for s in serial}) == 8                  # the lines of sight really differ


def test_cli_reports_an_internal_error_as_a_bug(monkeypatch, capsys, tmp_path):
    from app import cli
    from lcsim_core import plan
    from lcsim_core.errors import InternalError

    def broken(*a, **kw):
        raise InternalError("geometry shapes disagree")

    monkeypatch.setattr(plan, "plan_night", broken)
    argv = ["night", "--date", "2024-06-17T04:00:00", "--hours", "1", "--plan-only", "--out", str(tmp_path / "o")]
    assert cli.main(argv) == cli.EXIT_BUG
    err = capsys.readouterr().err
    assert "internal error (a bug" in err and "geometry shapes disagree" in err and "--debug" in err
    assert "Traceback" not in err
    assert cli.main(argv + ["--debug"]) == cli.EXIT_BUG
    assert "Traceback" in capsys.readouterr().err


@pytest.mark.slow
def _sim_and_measure(catalog, station, tmp_path, target, satnum, brdf=None):
    """One frame of ``target`` simulated at 2024-06-17T04:00 (rate tracking, seed 4) and measured by
    lcsim_core.photometry.process_night: (simulated lc, measured lc, sim row index, frame path)."""
    from lcsim_core.photometry import process_night

    res = night.simulate_night(catalog, station, targets=[target], start="2024-06-17T04:00:00",
                               stop="2024-06-17T04:03:00", model="cube", brdf=brdf, frames=1,
                               rng=np.random.default_rng(4), seed=4, out_dir=tmp_path / "sim")
    (frame,) = res.objects[0].paths["frames"]
    process_night([frame], tmp_path / "measured.ecsv", tle=catalog, satnum=satnum, station=station)
    sim = read_lightcurve(res.objects[0].paths["lightcurve"])
    meas = read_lightcurve(tmp_path / "measured.ecsv")
    k = int(np.argmin(np.abs((sim.time - meas.time[0]).to_value("s"))))
    assert abs((sim.time[k] - meas.time[0]).to_value("s")) < 1e-3             # the same mid-exposure time
    return sim, meas, k, frame


#: systematic allowance of a simulated-frame round trip (relative): the aperture correction's model of the
#: pixel-integrated Gaussian (sigma_eff^2 = sigma^2 + 1/12; at r = 1.75 FWHM both enclose > 99.9 %), the
#: background mesh and the TLE-predicted airmass (vs the simulation's) each well below 0.5 %; 1 % in all
ROUND_TRIP_SYSTEMATIC = 0.01


def test_simulated_and_measured_curves_of_one_object_share_the_reader(station, catalog, tmp_path):
    """GOES 16 simulated with one FITS frame; the frame measured by the photometry pipeline; both files load
    through lightcurve.read_lightcurve with the one Flag registry.

    With the default scene GOES 16 is bright (686 000 e- in 10 s; noiseless peak pixel 92 600 e-) and the
    16-bit ADC clips at 65535 ADU = 65435 e- above the bias (below the 100 000 e- well), so the frame keeps
    only 84 % of the object's electrons: that was the "16 % low" measurement. Both curves must flag the
    exposure SATURATED, and the measured irradiance must be the clipped fraction of the truth, computed
    independently here from the noiseless pixel-integrated PSF clipped at the ADC (measured 0.8396 +- 0.0011
    vs 0.8415 expected at seed 4): the pipeline measures what is in the frame."""
    sim, meas, k, frame = _sim_and_measure(catalog, station, tmp_path, "goes 16", 41866)
    assert sim.kind == "simulated" and meas.kind == "measured" and len(meas) == 1
    assert sim.meta["flag_bits"] == Flag.meanings()
    for lc in (sim, meas):                                  # one registry: every bit set has a meaning
        assert all(int(f) in Flag.meanings() for v in lc.flags for f in Flag if v & int(f))
    assert meas.observable[0], Flag.describe(int(meas.flags[0]))
    assert int(meas.flags[0]) & int(Flag.SATURATED) and int(sim.flags[k]) & int(Flag.SATURATED)
    truth = float(np.asarray(sim.table["irradiance_true"])[k])
    from astropy.io import fits
    hdr = fits.getheader(frame)
    tel = ccd.Telescope.from_station(station)
    cap = min(tel.full_well_e, (2 ** tel.adc_bits - 1 - hdr["PEDESTAL"]) * hdr["GAIN"])   # e- above the bias
    ox, oy = hdr["OBJX"], hdr["OBJY"]
    psf = ccd.gaussian_stamp(np.array([ox - round(ox)]), np.array([oy - round(oy)]), tel.sigma_pix(), 20)[0]
    base = hdr["SKYLEVEL"] + hdr["DARKCUR"] * hdr["EXPTIME"]
    kept = float(np.sum(np.minimum(psf * hdr["OBJCNT"] + base, cap) - base) / hdr["OBJCNT"])
    assert 0.6 < kept < 0.95                                # the case does clip (a change of scene would show)
    ratio, rel_err = meas.irradiance[0] / truth, meas.irradiance_err[0] / meas.irradiance[0]
    assert abs(ratio / kept - 1) < 3 * rel_err + ROUND_TRIP_SYSTEMATIC, (ratio, kept, rel_err)


@pytest.mark.parametrize("target, satnum, brdf, calibration, airmass", [
    ("goes 16", 41866, "lambertian:C_d=0.05", "sint", 1.561),    # 2 frame stars: the SINT fallback
    ("arktika-m 2", 58584, None, "gaia", 2.662),                 # 13 unsaturated Gaia stars, 176 px saturated
])
def test_simulated_frame_round_trips_through_the_photometry(station, catalog, tmp_path, target, satnum, brdf,
                                                            calibration, airmass):
    """An unsaturated simulated frame measured by the project's pipeline gives the simulation's noiseless
    irradiance within 3 sigma of its stated error plus ROUND_TRIP_SYSTEMATIC (1 %), at two airmasses and
    through both calibration paths: GOES 16 as a dim Lambertian cube (30 400 e-, X = 1.56, SINT fallback:
    measured 1.0055 +- 0.0064 of the truth at seed 4) and ARKTIKA-M 2 with the default scene (14 100 e-,
    X = 2.66, Gaia zero point with the solar colour term 0.935: measured 0.9980 +- 0.0101; without the
    colour term it would be 1.067, 6.6 sigma off)."""
    sim, meas, k, _ = _sim_and_measure(catalog, station, tmp_path, target, satnum, brdf)
    row = meas.table
    assert str(row["calibration"][0]) == calibration
    assert int(meas.flags[0]) & int(Flag.SATURATED) == 0 and int(sim.flags[k]) & int(Flag.SATURATED) == 0
    assert abs(float(row["airmass"][0]) - airmass) < 2e-3 and abs(float(sim.table["airmass"][k]) - airmass) < 2e-3
    truth = float(np.asarray(sim.table["irradiance_true"])[k])
    ratio, rel_err = meas.irradiance[0] / truth, meas.irradiance_err[0] / meas.irradiance[0]
    assert 0 < rel_err < 0.02                               # a bound that can fail: the stated error is small
    assert abs(ratio - 1) < 3 * rel_err + ROUND_TRIP_SYSTEMATIC, (ratio, rel_err)


@pytest.mark.gl
def test_shadowed_engine_from_several_threads_matches_the_main_thread():
    """Each worker thread renders with its own GL context (an EGL context is current in one thread only):
    three threads at once give the main thread's answer to the bit."""
    from lcsim_core import render
    from lcsim_core.models import box_wing

    reason = render.gl_unavailable_reason()
    if reason:
        pytest.skip(reason)
    m = box_wing()
    rng = np.random.default_rng(0)
    L = rng.normal(size=(64, 3))
    O = rng.normal(size=(64, 3))
    L, O = L / np.linalg.norm(L, axis=1)[:, None], O / np.linalg.norm(O, axis=1)[:, None]
    ref = render.normalized_irradiance(m, L, O, engine="shadowed").Ihat
    out = {}

    def work(i):
        try:
            out[i] = render.normalized_irradiance(m, L, O, engine="shadowed").Ihat
        except Exception as exc:   # noqa: BLE001 - reported by the assertion below
            out[i] = exc

    threads = [threading.Thread(target=work, args=(i,)) for i in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for i in range(3):
        assert isinstance(out[i], np.ndarray), out[i]
        np.testing.assert_array_equal(out[i], ref)
