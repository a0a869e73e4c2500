"""examples/case1_cube.py (thesis Case 1) end to end on a short span."""
import importlib.util
from pathlib import Path

import numpy as np
from astropy.table import Table

ROOT = Path(__file__).resolve().parent.parent


def _load():
    spec = importlib.util.spec_from_file_location("case1_cube", ROOT / "examples" / "case1_cube.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _phong_cube(L, O, cd=0.7, cs=0.3, n=5.0):
    """Î of the 2 m Phong cube by hand: six faces of area 4 with normals ±x, ±y, ±z."""
    out = np.zeros(len(L))
    for N in np.vstack([np.eye(3), -np.eye(3)]):
        nl, no = L @ N, O @ N
        ro = np.maximum(2 * nl * no - np.einsum("ij,ij->i", L, O), 0.0)
        ok = (nl > 0) & (no > 0)
        out[ok] += 4 * (cd / np.pi * nl[ok] + cs * (n + 2) / (2 * np.pi) * ro[ok] ** n) * no[ok]
    return out


def test_case1_short_span(tmp_path):
    mod = _load()
    assert mod.main(["--out", str(tmp_path), "--duration", "20", "--step", "0.5"]) == 0
    for name in ("case1_attitude.png", "case1_lightcurve.png", "case1_lightcurve.ecsv"):
        assert (tmp_path / name).stat().st_size > 1000, name
    tab = Table.read(tmp_path / "case1_lightcurve.ecsv")
    assert len(tab) == 41
    L, O = np.asarray(tab["sun_body"]), np.asarray(tab["obs_body"])
    np.testing.assert_allclose(np.linalg.norm(L, axis=1), 1.0, atol=1e-12)
    # the light curve is the Phong cube's facet sum for these body-frame vectors
    np.testing.assert_allclose(tab["Ihat_m2"], _phong_cube(L, O), rtol=1e-12, atol=1e-15)
    # torque-free: |J w| and w.J w conserved (Table 2.4: J = diag(1, 2, 3))
    w = np.asarray(tab["w_rad_s"])
    J = np.array([1.0, 2.0, 3.0])
    H = np.linalg.norm(w * J, axis=1)
    T = np.sum(J * w * w, axis=1)
    np.testing.assert_allclose(H, H[0], rtol=1e-10)
    np.testing.assert_allclose(T, T[0], rtol=1e-10)
    np.testing.assert_allclose(w[0], [0.04082483, 0.08164966, 0.04082483])
    # body-frame vectors = DCM(q) . inertial: turned back with scipy's (active) matrix of q, the
    # tumbling body-frame Sun direction is the fixed inertial one, which astropy's get_sun gives
    # (to the 42,000 km parallax of GEO, 3e-4 rad, and aberration, 1e-4 rad)
    from astropy.coordinates import get_sun
    from scipy.spatial.transform import Rotation
    sun_inertial = np.einsum("nij,nj->ni", Rotation.from_quat(np.asarray(tab["q"])).as_matrix(), L)
    sun_ref = get_sun(tab["t_utc"]).cartesian.xyz.value.T
    sun_ref /= np.linalg.norm(sun_ref, axis=1)[:, None]
    assert np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", sun_inertial, sun_ref), -1, 1))).max() < 0.03
    # magnitude = -2.5 log10(I_s Î / r² / I0), by hand, where Î > 0
    ok = tab["Ihat_m2"] > 0
    # Sun distance from astropy (geocentric; the object is 42,000 km off that: < 1e-3 mag)
    sun_au = get_sun(tab["t_utc"][ok]).distance.au
    m_hand = -2.5 * np.log10(1361.0 * tab["Ihat_m2"][ok] / tab["range_m"][ok] ** 2 / 2.518021002e-8 / sun_au ** 2)
    np.testing.assert_allclose(tab["mag"][ok], m_hand, atol=2e-3)


def test_case1_rejects_bad_step(capsys):
    mod = _load()
    assert mod.main(["--out", "/nonexistent", "--step", "0"]) == 2
    assert "must be > 0" in capsys.readouterr().err
