"""Front doors: ``lcsim albedo`` / ``lcsim srp``, the light-curve path, the seed 002 models."""
import numpy as np
import pytest
from astropy.table import Table
from astropy.time import Time, TimeDelta

from app.cli import main
from lcsim_core import albedo as A
from lcsim_core import models, srp
from lcsim_core.lightcurve import read_lightcurve, write_lightcurve


def _write_lc(path, spo=6.0, n=1500):
    sc = A.geo_scene(n, sun_dec_deg=-2, obs_lat_deg=35, obs_dlon_deg=5)
    sig = A.simulate_signature(sc, A.geo_satellite(spo_deg=spo), rel_noise=0.02, rng=np.random.default_rng(4))
    I = sig.ri / sig.range_m ** 2
    I[7] = np.nan                                       # one missing point: dropped and said so
    t = Time("2026-03-01T00:00:00") + TimeDelta(np.arange(n) * 20.0, format="sec")
    tab = Table({"time": t, "irradiance": I, "irradiance_err": 0.02 * np.abs(I), "flags": np.zeros(n, int),
                 "range": sig.range_m, "sun_body": sig.s_body, "obs_body": sig.o_body})
    tab["irradiance"].unit = tab["irradiance_err"].unit = "W/m2"
    tab["range"].unit = "m"
    tab.meta["attitude"] = "nadir"
    write_lightcurve(tab, path)
    return sig


@pytest.mark.parametrize("method,expect", [("2fm", "body aA (2FM) = 1.2"), ("sp", "solar-panel aA (SP) = 1")])
def test_cli_albedo(tmp_path, capsys, method, expect):
    lc = tmp_path / "lc.ecsv"
    _write_lc(lc)
    assert main(["albedo", str(lc), "--method", method, "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert expect in out and "+-" in out, out
    assert (tmp_path / "o" / f"lc_albedo_{method}.png").stat().st_size > 1000
    if method == "sp":
        assert "SPO = +6.0" in out


def test_cli_albedo_bad_input(tmp_path, capsys):
    lc = tmp_path / "lc.ecsv"
    t = Time("2026-03-01") + TimeDelta(np.arange(4) * 20.0, format="sec")
    tab = Table({"time": t, "irradiance": np.ones(4) * 1e-14, "flags": np.zeros(4, int), "range": np.full(4, 3.6e7),
                 "sun_body": np.tile([0.3, 0.0, 0.95], (4, 1)), "obs_body": np.tile([0, 0, 1.0], (4, 1))})
    tab["irradiance"].unit = "W/m2"
    tab["range"].unit = "m"
    write_lightcurve(tab, lc)
    assert main(["albedo", str(lc), "--method", "2fm"]) == 2
    assert "need >=" in capsys.readouterr().err
    tab2 = Table({"time": t, "irradiance": np.ones(4), "flags": np.zeros(4, int)})
    tab2["irradiance"].unit = "W/m2"
    write_lightcurve(tab2, tmp_path / "bare.ecsv")
    assert main(["albedo", str(tmp_path / "bare.ecsv")]) == 2
    assert "range" in capsys.readouterr().err


def test_signature_from_gcrs_columns_matches_nadir_frame():
    """A GEO over POGS with real geometry: the Signature from the GCRS columns + station equals the
    nadir-frame vectors computed from the positions directly."""
    from station_config import load_station
    from lcsim_core.ephemeris import sun_gcrs
    from lcsim_core.frames import itrs_to_gcrs_matrix, station_gcrs, apply_matrix
    st = load_station("pogs")
    t = Time("2026-02-20T03:00:00") + TimeDelta(np.arange(50) * 600.0, format="sec")
    lon = np.radians(st.lon_deg)
    r_itrs = 42_164e3 * np.array([np.cos(lon), np.sin(lon), 0.0])
    M = itrs_to_gcrs_matrix(t)
    r = apply_matrix(M, r_itrs)
    v = np.cross([0, 0, 7.2921159e-5], r)
    r_obs = station_gcrs(st.location, t)
    r_sun = sun_gcrs(t)
    s_b, o_b, rng = A.nadir_frame_vectors(r, v, r_sun, r_obs)
    unit = lambda x: x / np.linalg.norm(x, axis=1, keepdims=True)  # noqa: E731
    tab = Table({"time": t, "irradiance": np.full(50, 1e-14), "flags": np.zeros(50, int), "range": rng,
                 "sun_gcrs": unit(r_sun - r), "obs_gcrs": unit(r_obs - r), "vel_gcrs": unit(v)})
    tab["irradiance"].unit = "W/m2"
    tab["range"].unit = "m"
    tab.meta["station"] = "pogs"
    from lcsim_core.lightcurve import from_table
    sig = A.Signature.from_lightcurve(from_table(tab))
    np.testing.assert_allclose(sig.s_body, s_b, atol=1e-9)
    np.testing.assert_allclose(sig.o_body, o_b, atol=1e-9)


def test_cli_srp(tmp_path, capsys):
    assert main(["srp", "cone"]) == 0
    out = capsys.readouterr().out
    assert "A - C = 0" in out
    assert main(["srp", "box_wing", "--twist", "30,-30", "--grid", "3", "--duration", "800",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "xi =" in out and "low-pass correlation" in out
    tab = Table.read(tmp_path / "srp_box_wing_30_-30.ecsv")
    assert len(tab) == 801 and tab.meta["C"] != 0
    assert main(["srp", "box_wing", "--twist", "30"]) == 2


def test_models_seed002_options_and_default_unchanged():
    """Default box_wing unchanged (thesis materials, 0.1 m yoke gap, same-sense); the seed 002 options."""
    a = models.box_wing(grid=1, tracking="fixed")
    b = models.box_wing(grid=1, tracking="fixed", wing_angles_deg=(10.0, 10.0), yoke_gap_m=models.YOKE_GAP_M)
    np.testing.assert_array_equal(a.merged.vertices, b.merged.vertices)
    assert a.parts[0].shape.materials[0].name == "bus"
    s = models.box_wing(grid=1, tracking="fixed", wing_angles_deg=(30.0, -30.0), yoke_gap_m=0.0, materials="seed002")
    assert s.parts[0].shape.materials[0].brdf.name == "lambert_mirror"
    assert [p.angle_rad for p in s.parts[1:]] == pytest.approx(np.radians([30.0, -30.0]))
    wing = s.parts[1].shape.vertices
    assert wing[:, 1].min() == pytest.approx(models.BOX_DIMS_M[1] / 2)       # no yoke gap
    cone = models.flat_cone()
    assert len(cone.faces) == 60 + 19 * 60 * 2
    assert np.all(cone.face_normals[:, 2] > 0)
    # projected area = pi a^2 (to the polygon's cos(pi/60) factor), lateral area = pi a sqrt(a^2 + h^2)
    poly = 0.5 * 60 * 4.0 * np.sin(2 * np.pi / 60)
    assert np.sum(cone.area_faces * cone.face_normals[:, 2]) == pytest.approx(poly, rel=1e-12)
    assert cone.area.sum() == pytest.approx(np.pi * 2 * np.hypot(2, 0.2), rel=3e-3)
    surf = srp.cone_surface()
    assert surf.c_spec[0] == 0.84 and surf.n_faces == len(cone.faces)
