"""SRP force/torque, dynamics, generalised sail parameters and the spin-averaged light curve (seed 002).

Seed 002's Tables 2-3 contradict their own equations (A and C carry dz/dphi, zero for the
axisymmetric cone, yet Table 2 prints A = B = 1.854e-6), so they are not targets. Instead the
physics checks (a)-(e) of the issue: (a) A, B, C from a numeric spin average of the facet torques,
(b) flat plate A = B = C = 0, (c) A = C = 0 for axisymmetric bodies, (d) C = 0 same-sense,
C != 0 opposite-sense with its sign flipping under mirroring, (e) the box-wing low-pass correlation."""
import numpy as np
import pytest
import trimesh

from lcsim_core import brdf as B
from lcsim_core import srp
from lcsim_core.models import flat_cone, grid_box


def _plate(normal=(0, 0, 1.0), area=2.0, c=(0.1, 0.3, 0.6), offset=(0, 0, 0)):
    return srp.SrpSurface(np.array([offset], float), np.array([normal], float), [area], *c, 0.0)


@pytest.mark.parametrize("c_abs,c_diff,c_spec", [(0.0, 0.16, 0.84), (0.4, 0.2, 0.4), (1.0, 0.0, 0.0)])
def test_flat_plate_force_matches_brdf_momentum_integral(c_abs, c_diff, c_spec):
    """eq 30 = eq 26 integrated numerically: f = -P A cos(th_i) (s + int f_r cos(th_r) v d omega), with the
    brdf module's lambert_mirror (narrow lobe), at incidence 0..85 deg; and = the closed form."""
    x, w = np.polynomial.legendre.leggauss(64)
    # quadrature around the mirror direction for the lobe, plus the Lambert part analytically: 2/3 C_d n
    for th_deg in (0, 15, 30, 45, 60, 75, 85):
        th = np.radians(th_deg)
        s = np.array([np.sin(th), 0.0, np.cos(th)])
        n = np.array([0.0, 0.0, 1.0])
        f = srp.facet_forces(_plate(c=(c_abs, c_diff, c_spec), area=2.0), s)[0]
        closed = srp.flat_plate_force(2.0, n, s, c_abs, c_diff, c_spec)
        np.testing.assert_allclose(f, closed, atol=1e-20)
        # numeric: lobe of lambert_mirror (width 1e-3) about R
        bm = B.LambertMirror(C_d=c_diff, C_s=c_spec, width_rad=1e-3)
        R = 2 * s[2] * n - s
        e1 = np.cross(R, [0, 1.0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(R, e1)
        psi = (x + 1) / 2 * 8e-3
        wpsi = w / 2 * 8e-3 * np.sin(psi)
        phi = 2 * np.pi * np.arange(64) / 64
        O = (np.cos(psi)[:, None, None] * R + np.sin(psi)[:, None, None]
             * (np.cos(phi)[None, :, None] * e1 + np.sin(phi)[None, :, None] * e2)).reshape(-1, 3)
        spec = bm.fr(n, np.broadcast_to(s, O.shape), O)[:, 0] - c_diff / np.pi
        W = (wpsi[:, None] * np.full(64, 2 * np.pi / 64)[None, :]).ravel() * O[:, 2]
        refl = (spec * W) @ O + 2.0 / 3.0 * c_diff * n
        numeric = -srp.pressure() * 2.0 * s[2] * (s + refl)
        np.testing.assert_allclose(numeric, f, rtol=2e-3, atol=1e-3 * np.linalg.norm(f) + 1e-20)
    assert np.all(srp.facet_forces(_plate(), [0, 0, -1.0]) == 0)            # back side unlit


def test_torque_zero_for_symmetric_body_and_r_cross_f():
    cube = srp.SrpSurface.from_mesh(grid_box((1.0, 1.0, 1.0), grid=3), 0.2, 0.5, 0.3)
    rng = np.random.default_rng(2)
    S = rng.normal(size=(200, 3))
    F, T = srp.srp_force_torque(cube, S)
    assert np.all(np.linalg.norm(F, axis=1) > 1e-6)
    assert np.max(np.abs(T)) < 1e-12 * np.max(np.linalg.norm(F, axis=1))
    # an offset plate: T = r x F, and the vectorised sum equals the per-facet sum
    plate = _plate(normal=(0.3, 0.1, 1.0), offset=(1.0, -2.0, 0.5))
    F, T = srp.srp_force_torque(plate, S)
    np.testing.assert_allclose(T, np.cross([1.0, -2.0, 0.5], F), atol=1e-20)
    surf = srp.box_wing_surface((30, -30), grid=2)
    F, T = srp.srp_force_torque(surf, S[:5])
    ff = srp.facet_forces(surf, S[:5])
    np.testing.assert_allclose(F, ff.sum(axis=1), rtol=1e-12, atol=1e-22)
    np.testing.assert_allclose(T, np.cross(surf.centroids[None], ff).sum(axis=1), rtol=1e-10, atol=1e-22)


def test_table1_orbit_two_body():
    st = srp.TABLE1_STATE
    r0, v0 = np.array(st["r_km"]) * 1e3, np.array(st["v_kms"]) * 1e3
    assert np.linalg.norm(r0) == pytest.approx(42_165e3, rel=1e-4)
    assert np.linalg.norm(v0) == pytest.approx(np.sqrt(srp.MU_EARTH / np.linalg.norm(r0)), rel=2e-3)   # circular
    t = np.linspace(0, 86164.0, 200)
    r, v = srp.propagate_orbit(r0, v0, t)
    E = 0.5 * np.sum(v * v, axis=1) - srp.MU_EARTH / np.linalg.norm(r, axis=1)
    h = np.cross(r, v)
    assert np.ptp(E) < 1e-9 * abs(E[0])
    assert np.max(np.linalg.norm(h - h[0], axis=1)) < 1e-9 * np.linalg.norm(h[0])
    # SRP acceleration on a 1000 kg box-wing changes the orbit (and only slightly)
    surf = srp.box_wing_surface((10, 10), grid=1)
    acc = lambda tt, rr, vv: srp.srp_force_torque(surf, [[1.0, 0, 0]])[0][0] / 1000.0  # noqa: E731
    r2, _ = srp.propagate_orbit(r0, v0, t[:20], accel=acc)
    d = np.linalg.norm(r2 - r[:20], axis=1)
    assert 0 < d[-1] < 100.0


def test_spin_angles_323_and_eq32_rates():
    a, d, p = np.radians([-40.0, 25.0, 10.0])
    q = srp.spin_angles_to_quat(a, d, p)
    from lcsim_core.attitude import quat_to_dcm
    C = quat_to_dcm(q)[0]
    np.testing.assert_allclose(C[2], [np.cos(d) * np.cos(a), np.cos(d) * np.sin(a), np.sin(d)], atol=1e-12)
    np.testing.assert_allclose(np.array(srp.quat_to_spin_angles(q)).ravel(), [a, d, p], atol=1e-12)
    # eq 32 against finite differences of the angles of the integrated attitude (Table 1 start)
    st = srp.TABLE1_STATE
    q0 = srp.spin_angles_to_quat(*np.radians(st["angles_deg"]))[0]
    w0 = np.radians(st["omega_deg_s"])
    t = np.arange(0.0, 60.0, 0.05)
    qs, ws = srp.propagate_attitude(None, np.diag(srp.J_BOX_WING), t, q0, w0)
    al, de, ps = srp.quat_to_spin_angles(qs)
    ang = np.column_stack([np.unwrap(al), de, np.unwrap(ps)])
    fd = np.gradient(ang, t, axis=0, edge_order=2)
    rates = srp.spin_angle_rates(al, de, ps, ws)
    np.testing.assert_allclose(fd[2:-2], rates[2:-2], rtol=1e-6, atol=1e-9)


def test_attitude_energy_conserved_without_srp_and_work_with_srp():
    J = np.diag(srp.J_BOX_WING)
    st = srp.TABLE1_STATE
    q0 = srp.spin_angles_to_quat(*np.radians(st["angles_deg"]))[0]
    w0 = np.radians(st["omega_deg_s"])
    t = np.arange(0.0, 1500.0, 1.0)
    _, w = srp.propagate_attitude(None, J, t, q0, w0)
    E = 0.5 * np.einsum("ni,ij,nj->n", w, J, w)
    assert np.ptp(E) < 1e-9 * E[0]
    # with SRP: dE/dt = w . T, so E(t) - E(0) = int w . T dt (trapezoid on the 1 s grid)
    surf = srp.box_wing_surface((30, -30), grid=2)
    q, w = srp.propagate_attitude(surf, J, t, q0, w0, sun_inertial=(1.0, 0.0, 0.0))
    from lcsim_core.attitude import quat_to_dcm
    sb = np.einsum("nij,j->ni", quat_to_dcm(q), [1.0, 0.0, 0.0])
    T = srp.srp_force_torque(surf, sb)[1]
    E = 0.5 * np.einsum("ni,ij,nj->n", w, J, w)
    work = np.concatenate([[0], np.cumsum(0.5 * (np.sum(w[1:] * T[1:], 1) + np.sum(w[:-1] * T[:-1], 1)))])
    assert np.max(np.abs(E - E[0])) > 1e-7 * E[0]          # the torque does work
    np.testing.assert_allclose(E - E[0], work, atol=2e-3 * np.max(np.abs(E - E[0])))


def test_sail_normal_eq35_matches_cross_product():
    r, phi = 1.3, 0.7
    z = lambda r, p: 0.1 * r ** 2 * np.sin(2 * p) + 0.05 * r  # noqa: E731
    h = 1e-6
    zr = (z(r + h, phi) - z(r - h, phi)) / (2 * h)
    zp = (z(r, phi + h) - z(r, phi - h)) / (2 * h)
    dr = (srp.sail_surface(r + h, phi, z(r + h, phi)) - srp.sail_surface(r - h, phi, z(r - h, phi))) / (2 * h)
    dp = (srp.sail_surface(r, phi + h, z(r, phi + h)) - srp.sail_surface(r, phi - h, z(r, phi - h))) / (2 * h * r)
    n = np.cross(dr, dp)
    np.testing.assert_allclose(srp.sail_normal(r, phi, zr, zp), n / np.linalg.norm(n), atol=1e-8)


def test_sail_parameters_physics_checks():
    # (a) the linear model of eq 37 predicts the spin-averaged torque at another small tilt and azimuth
    opp = srp.box_wing_surface((30, -30))
    p = srp.sail_parameters(opp)
    e, az = np.radians(3.0), np.radians(40.0)
    s = np.array([np.sin(e) * np.cos(az), np.sin(e) * np.sin(az), np.cos(e)])
    T = srp.spin_averaged_torque(opp, s)
    M = np.array([[p.A, -p.B, 0], [p.B, p.A, 0], [0, 0, p.C]])
    np.testing.assert_allclose(T, M @ s, atol=0.03 * np.linalg.norm(M @ s))
    scale = 1e-6
    # (b) flat plate: A = B = C = 0
    disk = trimesh.creation.cylinder(radius=1.0, height=1e-3, sections=48)
    flat = srp.SrpSurface.from_mesh(disk, 0.1, 0.3, 0.6)
    pf = srp.sail_parameters(flat)
    assert max(abs(pf.A), abs(pf.B), abs(pf.C)) < 1e-12 * scale
    # (c) axisymmetric cone: A = C = 0, B != 0 (the printed eq 39 gives the same |B| to 2 %)
    cone = srp.cone_surface()
    pc = srp.sail_parameters(cone)
    assert abs(pc.A) < 1e-12 * abs(pc.B) * 1e3 and abs(pc.C) < 1e-12 * abs(pc.B) * 1e3
    assert abs(pc.B) > 1e-6
    assert abs(abs(srp.sail_parameters_printed(cone)[1]) / abs(pc.B) - 1) < 0.02
    # (d) same-sense wings: C = 0; opposite-sense: C != 0, sign flips when mirrored
    same = srp.sail_parameters(srp.box_wing_surface((10, 10)))
    mir = srp.sail_parameters(srp.box_wing_surface((-30, 30)))
    assert abs(same.C) < 1e-12 * scale and abs(p.C) > 0.1 * scale
    assert mir.C == pytest.approx(-p.C, rel=1e-9)


def test_spin_averaged_flux_only_A_minus_C_observable():
    sz, vz = np.linspace(0, 1, 11), np.linspace(1, 0.2, 11)
    f0 = srp.spin_averaged_flux(2e-6, 5e-7, 0.3, sz, vz)
    np.testing.assert_allclose(srp.spin_averaged_flux(2e-6 + 7e-7, 5e-7 + 7e-7, 0.3, sz, vz), f0, rtol=1e-12)
    h = 1e-9
    dA = (srp.spin_averaged_flux(2e-6 + h, 5e-7, 0.3, sz, vz) - f0) / h
    dC = (srp.spin_averaged_flux(2e-6, 5e-7 + h, 0.3, sz, vz) - f0) / h
    np.testing.assert_allclose(dA, -dC, rtol=1e-5, atol=1e-12)
    # xi makes eq 52 equal the diffuse spin average of eq 46
    surf = srp.box_wing_surface((30, -30))
    p = srp.sail_parameters(surf)
    xi = srp.xi_correction(p, surf)
    np.testing.assert_allclose(srp.spin_averaged_flux(p.A, p.C, xi, sz, vz),
                               sz * vz / np.pi * srp.diffuse_projected_area(surf), rtol=1e-12)


@pytest.mark.parametrize("twist", [(10.0, 10.0), (30.0, -30.0)])
def test_box_wing_low_pass_correlation(twist):
    """(e) Table 1 start, 1 s cadence, 2400 s: the facet light curve (eq 23, lambert_mirror, no
    shadows; observer at the Earth's centre, Sun along inertial X) low-passed by a moving average of
    one spin period (360 s), glints (points above 3 x the running median) replaced by the median,
    correlates with the spin-averaged curve at >= 0.9. For (10, 10) A - C = 0, so eq 52 is 0/0 and the
    eq 46 form (s_z v_z / pi) sum c_diff A_proj it stands for is used."""
    surf = srp.box_wing_surface(twist, grid=4)
    run = srp.simulate_table1(surf, srp.J_BOX_WING, 2400.0, rtol=1e-8, atol=1e-10)
    assert run.window == 360 and len(run.t) == 2401
    assert (run.xi is None) == (twist == (10.0, 10.0))
    corr = run.correlation
    assert corr >= 0.9, corr


def test_cook_torrance_and_ashikhmin_shirley_specular_direction():
    """seed 002 Figs 2-3 / eq 55-58: the direction of int f_spec cos(th_r) v d omega is within 15 deg of
    the mirror direction for Cook-Torrance m <= 0.3 and isotropic Ashikhmin-Shirley n >= 30 at every
    incidence up to 75 deg (measured: CT m = 0.3 reaches 14.1 deg at 75 deg; AS n = 30 9.8 deg), and
    leaves it at large m / small n (CT m = 1: 28 deg at 30 deg; AS n = 3: 17 deg at 30 deg), as the
    figures say."""
    x, w = np.polynomial.legendre.leggauss(64)
    tr, wt = (x + 1) * np.pi / 4, w * np.pi / 4
    ph = np.linspace(0, 2 * np.pi, 192, endpoint=False)
    T, P = np.meshgrid(tr, ph, indexing="ij")
    O = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    W = np.repeat(wt, len(ph)) * (2 * np.pi / len(ph)) * np.sin(T.ravel()) * np.cos(T.ravel())

    def offset(b, th_deg):
        th = np.radians(th_deg)
        L = np.array([np.sin(th), 0, np.cos(th)])
        f = b.fr(np.array([[0, 0, 1.0]]), np.broadcast_to(L, O.shape), O)[:, 0]
        v = (f * W) @ O
        R = np.array([-np.sin(th), 0, np.cos(th)])
        return np.degrees(np.arccos(np.clip(v @ R / np.linalg.norm(v), -1, 1)))
    for th in (10, 30, 45, 60, 75):
        for m in (0.05, 0.1, 0.3):
            assert offset(B.CookTorrance(C_d=0, C_s=0.5, roughness=m), th) < 15.0
        for n in (30, 100, 1000):
            assert offset(B.AshikhminShirley(C_d=0, C_s=0.5, n_u=n), th) < 15.0
    assert offset(B.CookTorrance(C_d=0, C_s=0.5, roughness=1.0), 30) > 15.0
    assert offset(B.AshikhminShirley(C_d=0, C_s=0.5, n_u=3), 30) > 15.0


def test_magnitude_eq22_matches_project_magnitudes_up_to_the_zero_point():
    from lcsim_core.units import SOLAR_CONSTANT_W_M2, VEGA_ZERO_POINT_W_M2, magnitude_from_normalized
    F = np.array([1e-3, 0.1, 2.0])
    r = np.array([3.6e7, 4.0e7, 1e6])
    off = -26.7 + 2.5 * np.log10(SOLAR_CONSTANT_W_M2 / VEGA_ZERO_POINT_W_M2)
    np.testing.assert_allclose(srp.magnitude_eq22(F, r) - magnitude_from_normalized(F, r), off, atol=1e-12)
    assert abs(off) < 0.2
    # same length unit for F and r: km and km^2 give the same magnitude as m and m^2
    np.testing.assert_allclose(srp.magnitude_eq22(F * 1e-6, r * 1e-3), srp.magnitude_eq22(F, r), atol=1e-12)
