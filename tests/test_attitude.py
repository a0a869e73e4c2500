"""Attitude: conventions against scipy and first principles, the exact torque-free solution
against numerical integration, closed forms and conservation laws."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from lcsim_core import attitude as A
from lcsim_core.errors import InputError

J_GEN = Rotation.from_euler("xyz", [0.3, -0.7, 1.1]).as_matrix() @ np.diag([1.0, 2.0, 3.5]) \
    @ Rotation.from_euler("xyz", [0.3, -0.7, 1.1]).as_matrix().T
R_AX = Rotation.from_rotvec([0.4, 0.2, -0.3]).as_matrix()
Q0 = np.array([0.2, -0.4, 0.1, 0.8]) / np.linalg.norm([0.2, -0.4, 0.1, 0.8])


def rand_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


# --------------------------------------------------------------------------- conventions

def test_dcm_matches_scipy_passive_and_thesis_2_7(rng):
    q = rand_quats(rng, 50)
    C = A.quat_to_dcm(q)
    np.testing.assert_allclose(C, Rotation.from_quat(q).as_matrix().transpose(0, 2, 1), atol=1e-15)
    np.testing.assert_allclose(C @ C.transpose(0, 2, 1), np.broadcast_to(np.eye(3), C.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(C), 1.0, atol=1e-14)
    # thesis 2.7 is Xi(q)^T Psi(q) (2.8)
    for qq, CC in zip(q[:5], C[:5]):
        q1, q2, q3, q4 = qq
        Psi = np.array([[q4, q3, -q2], [-q3, q4, q1], [q2, -q1, q4], [-q1, -q2, -q3]])
        Xi = np.array([[q4, -q3, q2], [q3, q4, -q1], [-q2, q1, q4], [-q1, -q2, -q3]])
        np.testing.assert_allclose(Xi.T @ Psi, CC, atol=1e-15)


def test_half_angle_and_passive_sense():
    q = A.axis_angle_to_quat([0, 0, 1], np.pi / 2)
    np.testing.assert_allclose(q, [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # ERRATA 2.5
    # frame turned +90 deg about z: the inertial x axis is -y in body components
    np.testing.assert_allclose(A.quat_rotate(q, [1.0, 0, 0]), [0, -1, 0], atol=1e-15)
    np.testing.assert_allclose(A.quat_to_dcm(q) @ [1.0, 0, 0], [0, -1, 0], atol=1e-15)


def test_principal_rotation_round_trip_and_thesis_2_2(rng):
    q = rand_quats(rng, 40)
    axis, ang = A.quat_to_axis_angle(q)
    rv = Rotation.from_quat(q).as_rotvec()
    np.testing.assert_allclose(axis * ang[:, None], rv, atol=1e-13)
    C = A.quat_to_dcm(q)
    th = np.arccos(0.5 * (np.trace(C, axis1=1, axis2=2) - 1.0))                # 2.2
    lam = np.stack([C[:, 1, 2] - C[:, 2, 1], C[:, 2, 0] - C[:, 0, 2], C[:, 0, 1] - C[:, 1, 0]], 1)
    lam /= 2.0 * np.sin(th)[:, None]
    a2, t2 = A.dcm_to_axis_angle(C)
    np.testing.assert_allclose(t2, th, atol=1e-7)
    np.testing.assert_allclose(a2, lam, atol=1e-7)
    np.testing.assert_allclose(A.axis_angle_to_dcm(axis, ang), C, atol=1e-14)
    # passive principal-rotation DCM: cos I + (1 - cos) l l^T - sin [l x] (2.3 has the sign flipped)
    l, a = axis[0], ang[0]
    ref = np.cos(a) * np.eye(3) + (1 - np.cos(a)) * np.outer(l, l) - np.sin(a) * skew(l)
    np.testing.assert_allclose(C[0], ref, atol=1e-14)
    qq = A.dcm_to_quat(C)
    np.testing.assert_allclose(A.quat_angle_between(qq, q), 0.0, atol=1e-12)
    assert np.all(qq[:, 3] >= 0)


def test_quat_mul_composes_dcms(rng):
    p, q = rand_quats(rng, 20), rand_quats(rng, 20)
    np.testing.assert_allclose(A.quat_to_dcm(A.quat_mul(p, q)), A.quat_to_dcm(p) @ A.quat_to_dcm(q),
                               atol=1e-14)
    np.testing.assert_allclose(A.quat_mul(q, A.quat_conj(q)), np.tile([0, 0, 0, 1.0], (20, 1)),
                               atol=1e-15)


def test_bad_inputs():
    with pytest.raises(InputError):
        A.torque_free(Q0, [0.1, 0, 0], [[1, 2, 0], [0, 1, 0], [0, 0, 1]], [0.0])
    with pytest.raises(InputError):
        A.torque_free(Q0, [0.1, 0, 0], np.diag([1.0, -1, 2]), [0.0])
    with pytest.raises(InputError):
        A.torque_free(Q0, [0.1, 0, 0], np.diag([1.0, 1, 2]), [0.0, np.nan])
    with pytest.raises(InputError):
        A.dcm_to_quat(np.ones((3, 3)))
    with pytest.raises(InputError):
        A.integrate(Q0, [0.1, 0, 0], np.diag([1.0, 2, 3]), [1.0, -1.0])


# --------------------------------------------------------------------------- torque-free

CASES = {
    "short-axis mode": (J_GEN, [0.03, 0.06, 0.09]),
    "long-axis mode (principal)": (np.diag([1.0, 2.0, 3.5]), [0.3, 0.02, -0.03]),
    "long-axis mode, negative": (np.diag([1.0, 2.0, 3.5]), [-0.3, 0.02, 0.03]),
    "axisymmetric oblate": (np.diag([2.0, 2.0, 3.5]), [0.1, 0.05, 0.2]),
    "axisymmetric prolate, rotated": (R_AX @ np.diag([1.0, 3.0, 3.0]) @ R_AX.T, [0.1, 0.05, 0.2]),
    "near separatrix": (np.diag([1.0, 2.0, 3.5]), [0.05, 0.2, 0.0286]),
    "pure spin": (np.diag([1.0, 2.0, 3.5]), [0.0, 0.0, 0.2]),
}


@pytest.mark.parametrize("name", list(CASES))
def test_torque_free_matches_tight_integration(name):
    J, w0 = CASES[name]
    # near the separatrix the motion is ill-conditioned (errors grow like exp(p t)): 2000 s
    t = np.linspace(0.0, 2e3 if name == "near separatrix" else 1e4, 2001)
    qa, wa = A.torque_free(Q0, w0, J, t)
    qi, wi = A.integrate(Q0, w0, J, t, rtol=1e-13, atol=1e-15)
    assert np.max(A.quat_angle_between(qa, qi)) <= 1e-9
    assert np.max(np.abs(wa - wi)) <= 1e-10 * np.linalg.norm(w0)


def test_fast_tumble_integrator_converges_to_exact():
    """A fast tumble (17 s period, 600 turns in 10^4 s): the gap to the exact solution is
    the integrator's error: it shrinks about tenfold per decade of rtol."""
    w0 = [0.1, 0.2, 0.3]
    t = np.linspace(0.0, 1e4, 101)
    qa, _ = A.torque_free(Q0, w0, J_GEN, t)
    err = [np.max(A.quat_angle_between(qa, A.integrate(Q0, w0, J_GEN, t, rtol=r, atol=r / 100)[0]))
           for r in (1e-12, 1e-13)]
    assert err[1] < 2e-9 and err[0] > 5 * err[1]


def test_torque_free_consistent_with_kinematics_and_euler():
    """q and w from the exact solution obey dq/dt = 0.5 Xi(q) w and Euler's equations."""
    J, w0 = J_GEN, np.array([0.1, 0.2, 0.3])
    t = np.linspace(-500.0, 500.0, 201)
    dt = 1e-3
    qp, wp = A.torque_free(Q0, w0, J, t + dt)
    qm, wm = A.torque_free(Q0, w0, J, t - dt)
    q, w = A.torque_free(Q0, w0, J, t)
    np.testing.assert_allclose((qp - qm) / (2 * dt), A.quat_kinematics(q, w), atol=1e-7)
    np.testing.assert_allclose((wp - wm) / (2 * dt), A.euler_rates(w, J), atol=1e-7)


def test_axisymmetric_closed_form():
    """I1 = I2: w3 constant, (w1, w2) turns at (I3 - I1)/I1 w3 (independent closed form)."""
    It, I3 = 2.0, 3.5
    w0 = np.array([0.1, 0.05, 0.2])
    t = np.linspace(0, 3000, 301)
    _, w = A.torque_free(Q0, w0, np.diag([It, It, I3]), t)
    lam = (I3 - It) / It * w0[2]
    c, s = np.cos(lam * t), np.sin(lam * t)
    np.testing.assert_allclose(w[:, 0], c * w0[0] - s * w0[1], atol=1e-14)
    np.testing.assert_allclose(w[:, 1], s * w0[0] + c * w0[1], atol=1e-14)
    np.testing.assert_allclose(w[:, 2], w0[2], atol=1e-15)


@pytest.mark.parametrize("w0", [[0.0, 0.0, 0.2], [0.0, 0.2, 0.0], [0.2, 0.0, 0.0]])
def test_pure_principal_spin_is_uniform(w0):
    t = np.linspace(-100, 100, 51)
    q, w = A.torque_free(Q0, w0, np.diag([1.0, 2.0, 3.5]), t)
    qs, ws = A.spin(Q0, w0, np.linalg.norm(w0), t)
    assert np.max(A.quat_angle_between(q, qs)) < 1e-12
    np.testing.assert_allclose(w, ws, atol=1e-16)


def test_table_path_equals_exact_path():
    for name in ("short-axis mode", "long-axis mode (principal)", "near separatrix"):
        J, w0 = CASES[name]
        t = np.linspace(-2e4, 3e4, 5001)
        qe, we = A.torque_free(Q0, w0, J, t, method="exact")
        qt, wt = A.torque_free(Q0, w0, J, t, method="table")
        assert np.max(A.quat_angle_between(qe, qt)) < 3e-12
        assert np.max(np.abs(we - wt)) < 1e-11 * np.linalg.norm(w0)
        tf = np.linspace(0.0, 1000.0, 10001)                                # 0.1 s steps
        qf, _ = A.torque_free(Q0, w0, J, tf, method="table")
        assert np.max(np.linalg.norm(np.diff(qf, axis=0), axis=1)) < 0.05   # no sign jumps


def test_conservation_long_run():
    """Energy and inertial angular momentum: 1e-10 relative over 10^6 s (exact path) and
    over 10^4 s for the integrator at rtol 1e-13."""
    J, w0 = J_GEN, np.array([0.1, 0.2, 0.3])
    t = np.linspace(0, 1e6, 100_001)
    for q, w in (A.torque_free(Q0, w0, J, t),
                 A.integrate(Q0, w0, J, t[t <= 1e4], rtol=1e-13, atol=1e-15)):
        E = 0.5 * np.einsum("ij,jk,ik->i", w, J, w)
        h_i = np.einsum("nji,nj->ni", A.quat_to_dcm(q), w @ J.T)     # C^T (J w)
        assert np.max(np.abs(E / E[0] - 1)) < 1e-10
        assert np.max(np.linalg.norm(h_i - h_i[0], axis=1)) / np.linalg.norm(h_i[0]) < 1e-10


def test_integrate_with_constant_torque():
    """From rest, constant torque about a principal axis: angle = M t^2 / (2 J)."""
    J = np.diag([2.0, 3.0, 4.0])
    t = np.linspace(0, 10, 11)
    q, w = A.integrate([0, 0, 0, 1.0], [0, 0, 0], J, t, torque=lambda tt, qq, ww: [0, 0, 0.08],
                       rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(w[:, 2], 0.02 * t, atol=1e-12)
    _, ang = A.quat_to_axis_angle(q)
    np.testing.assert_allclose(ang, np.mod(0.01 * t ** 2, 2 * np.pi), atol=1e-10)


# --------------------------------------------------------------------------- profiles

def test_nadir_pointing_axes_and_rate():
    mu, a = 3.986004418e14, 7.0e6
    n = np.sqrt(mu / a ** 3)
    t = np.linspace(0, 600, 61)
    inc = 0.9
    r = a * np.stack([np.cos(n * t), np.cos(inc) * np.sin(n * t), np.sin(inc) * np.sin(n * t)], 1)
    v = a * n * np.stack([-np.sin(n * t), np.cos(inc) * np.cos(n * t), np.sin(inc) * np.cos(n * t)], 1)
    q, w = A.nadir_pointing(r, v)
    np.testing.assert_allclose(A.quat_rotate(q, -r / a), np.tile([0, 0, 1.0], (61, 1)), atol=1e-14)
    np.testing.assert_allclose(A.quat_rotate(q, v / (a * n)), np.tile([1.0, 0, 0], (61, 1)), atol=1e-14)
    np.testing.assert_allclose(w, np.tile([0, -n, 0], (61, 1)), rtol=1e-12)
    # the rate is the one the kinematics need: dq/dt = 0.5 Xi(q) w
    dq = np.gradient(q, t, axis=0)
    np.testing.assert_allclose(dq[1:-1], A.quat_kinematics(q, w)[1:-1], atol=1e-8)


def test_inertially_fixed_and_spin():
    t = np.linspace(0, 10, 5)
    q, w = A.inertially_fixed(Q0, t)
    assert np.all(q == Q0) and np.all(w == 0)
    q, w = A.spin(Q0, [0, 0, 2.0], 0.1, t)
    np.testing.assert_allclose(w, np.tile([0, 0, 0.1], (5, 1)))
    _, ang = A.quat_to_axis_angle(A.quat_mul(q, A.quat_conj(Q0)))
    np.testing.assert_allclose(ang, 0.1 * t, atol=1e-14)


def test_sun_tracking_matches_seed001_eq19(rng):
    s = rng.normal(size=(30, 3))
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    axis = np.array([0.0, 1.0, 0.0])
    n0 = np.array([1.0, 0.0, 0.0])
    for spo in (0.0, np.radians(4.0), -0.3):
        st = A.sun_tracking_rotation(s, axis, n0, spo)
        perp = np.cross(np.cross(axis, s), axis)
        perp /= np.linalg.norm(perp, axis=1, keepdims=True)
        side = np.cross(axis, s)
        side /= np.linalg.norm(side, axis=1, keepdims=True)
        ref = np.cos(spo) * perp + np.sin(spo) * side                     # seed 001 eq 19
        np.testing.assert_allclose(st.normal, ref, atol=1e-14)
        np.testing.assert_allclose(st.R @ n0, ref, atol=1e-14)
        np.testing.assert_allclose(st.R @ axis, np.tile(axis, (30, 1)), atol=1e-15)
    # no offset: the normal is the best a one-axis drive can do
    st = A.sun_tracking_rotation(s, axis, n0)
    np.testing.assert_allclose(np.sum(st.normal * s, 1), np.sqrt(1 - s[:, 1] ** 2), atol=1e-14)
    assert A.sun_tracking_rotation([[0, 1.0, 0]], axis, n0).sun_on_axis[0]


def test_on_the_separatrix():
    """H^2 = 2 E I2 to rounding (m = 1 - 1e-17: the period diverges).
    The exact solution agrees with tight integration to 1e-9 rad over 50 s and 1e-7 rad at 100 s
    (scipy's ellipj expansion near m = 1 once made this 1.3e-5 rad, and a 1-ulp change of w0 moved
    the solution by 4e-5 rad, far more than it moves the integrated motion, 3e-11 rad; the
    solution's own 1-ulp spread is now small too)."""
    I = np.array([1.0, 2.0, 3.5])
    w1 = 0.05
    w3 = np.sqrt(I[0] * (I[1] - I[0]) * w1 ** 2 / (I[2] * (I[2] - I[1])))
    w0 = np.array([w1, 0.2, w3])
    assert A._TorqueFreeSolution(Q0, w0, np.diag(I)).m1 < 1e-15
    t = np.linspace(0, 100, 201)
    qa, wa = A.torque_free(Q0, w0, np.diag(I), t)
    qi, wi = A.integrate(Q0, w0, np.diag(I), t, rtol=1e-13, atol=1e-15)
    err = A.quat_angle_between(qa, qi)
    assert np.max(err[t <= 50]) < 1e-9
    assert np.max(np.abs(wa - wi)) < 1e-9
    spread = 0.0
    for dw in (np.nextafter(w3, 1.0) - w3, np.nextafter(w3, 0.0) - w3):
        qa2, _ = A.torque_free(Q0, w0 + [0, 0, dw], np.diag(I), t)
        spread = max(spread, A.quat_angle_between(qa2, qa)[-1])
    assert err[-1] < 1e-7 and spread < 1e-7


_finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.tuples(_finite, _finite, _finite, _finite).filter(lambda v: np.linalg.norm(v) > 1e-3),
       st.sampled_from([0.0, 1e-9, 1e-4, np.pi - 1e-9, np.pi]))
def test_round_trips_any_rotation(v, near):
    """quat -> DCM -> quat and quat -> (axis, angle) -> quat are the same rotation, also
    next to 0 and pi where 2 acos(q4) (thesis 2.6) would lose digits."""
    q = np.asarray(v) / np.linalg.norm(v)
    if near:                                         # replace the angle, keep the axis
        axis = q[:3] if np.linalg.norm(q[:3]) > 0 else np.array([1.0, 0, 0])
        q = A.axis_angle_to_quat(axis, near)
    assert A.quat_angle_between(A.dcm_to_quat(A.quat_to_dcm(q)), q) < 1e-12
    axis, ang = A.quat_to_axis_angle(q)
    assert A.quat_angle_between(A.axis_angle_to_quat(axis, ang), q) < 1e-12
    assert 0.0 <= ang <= np.pi
