"""Attitude stress (issue 16): torque-free motion over 1e6 s keeps |q| = 1, the energy, |H| and the inertial
angular momentum vector; near-axisymmetric and near-separatrix inertia, zero and huge spin rates; an
independent DOP853 integration agrees where it can be trusted."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lcsim_core.attitude import axis_angle_to_quat, integrate, quat_to_dcm, torque_free

T_LONG = np.linspace(0.0, 1.0e6, 4001)
Q0 = axis_angle_to_quat(np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]), 0.7)


def _invariants(q, w, J):
    """|q|, 2E = w.Jw, |H| and the inertial H = C^T J w (C inertial->body) at every time."""
    Jm = np.diag(J) if np.ndim(J) == 1 else np.asarray(J)
    hb = w @ Jm.T
    two_e = np.einsum("ij,ij->i", w, hb)
    C = quat_to_dcm(q)
    h_in = np.einsum("nji,nj->ni", C, hb)
    return np.linalg.norm(q, axis=1), two_e, np.linalg.norm(hb, axis=1), h_in


def _check_conserved(q, w, J, rtol_e=1e-10, rtol_h=1e-9):
    nq, two_e, hmag, h_in = _invariants(q, w, J)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(w))
    assert np.max(np.abs(nq - 1.0)) < 1e-12
    if two_e[0] > 0:
        assert np.max(np.abs(two_e / two_e[0] - 1.0)) < rtol_e
        assert np.max(np.abs(hmag / hmag[0] - 1.0)) < rtol_e
        assert np.max(np.linalg.norm(h_in - h_in[0], axis=1)) / hmag[0] < rtol_h


@pytest.mark.parametrize("J, w0", [
    ((1.0, 2.0, 3.0), (0.05, 0.02, 0.01)),                  # generic, short-axis mode
    ((1.0, 2.0, 3.0), (0.01, 0.03, 0.05)),
    ((2.0, 2.0 * (1 + 1e-9), 3.0), (0.03, 0.02, 0.01)),     # near-axisymmetric (I1 ~ I2)
    ((2.0, 3.0, 3.0 * (1 + 1e-9)), (0.03, 0.02, 0.01)),     # near-axisymmetric (I2 ~ I3)
    ((1.0, 1.0, 1.0), (0.01, 0.02, 0.03)),                  # spherical
    ((1.0, 2.0, 3.0), (1e3, 0.0, 2e2)),                     # huge spin (~10^4 rev/min)
    ((1.0, 2.0, 3.0), (1e-12, 1e-12, 0.0)),                 # nearly at rest
])
def test_torque_free_conserves_over_1e6_s(J, w0):
    q, w = torque_free(Q0, np.array(w0), np.array(J), T_LONG)
    # the attitude's phase |w| t is only known to float64 rounding (1e9 rad at 1e3 rad/s over 1e6 s:
    # 2e-7 rad), so the inertial H is allowed that much wander, and no more than 1e-9 otherwise
    phase = np.linalg.norm(w0) * T_LONG[-1]
    _check_conserved(q, w, J, rtol_h=max(1e-9, 10 * np.finfo(float).eps * phase))


@pytest.mark.parametrize("side", [+1, -1])
@pytest.mark.parametrize("eps", [1e-4, 1e-8])
def test_near_separatrix_conserves(side, eps):
    # H^2 = 2 E I2 (1 + side*eps): just on one or the other side of the separatrix
    J = np.array([1.0, 2.0, 3.0])
    # w = (a, b, c): pick a, c then b so that H^2 - 2 E I2 = sum I_i (I_i - I2) w_i^2 = side*eps*2E*I2
    a, c = 0.02, 0.02
    lhs = J[0] * (J[0] - J[1]) * a ** 2 + J[2] * (J[2] - J[1]) * c ** 2
    # scale c to put lhs at the target: solve numerically for c on a fine ratio
    from scipy.optimize import brentq

    def f(cc):
        w = np.array([a, 0.01, cc])
        two_e = np.sum(J * w ** 2)
        return J[0] * (J[0] - J[1]) * a ** 2 + J[2] * (J[2] - J[1]) * cc ** 2 - side * eps * two_e * J[1]

    c = brentq(f, 1e-6, 1.0, xtol=1e-16)
    assert lhs is not None
    w0 = np.array([a, 0.01, c])
    t = np.linspace(0.0, 2.0e4, 2001)
    q, w = torque_free(Q0, w0, J, t)
    _check_conserved(q, w, J, rtol_e=1e-9, rtol_h=1e-6)


def test_zero_spin_is_constant():
    q, w = torque_free(Q0, np.zeros(3), np.array([1.0, 2.0, 3.0]), T_LONG)
    assert np.all(w == 0.0) and np.allclose(q, Q0, atol=1e-15, rtol=0)


def test_agrees_with_an_independent_integration():
    J, w0 = np.array([1.0, 2.0, 3.0]), np.array([0.05, 0.02, 0.01])
    t = np.linspace(0.0, 2000.0, 401)
    q, w = torque_free(Q0, w0, J, t)
    qi, wi = integrate(Q0, w0, J, t, rtol=1e-12, atol=1e-14)
    dots = np.abs(np.einsum("ij,ij->i", q, qi))
    assert np.max(np.abs(w - wi)) < 1e-9 and np.min(dots) > 1 - 1e-12


@settings(max_examples=40, derandomize=True, deadline=None, database=None)
@given(st.tuples(*[st.floats(0.1, 10.0)] * 3), st.tuples(*[st.floats(-1.0, 1.0)] * 3),
       st.sampled_from([1e-6, 1e-2, 1.0, 50.0]))
def test_random_inertia_and_rates_conserve(J, w_dir, scale):
    w0 = np.array(w_dir) * scale
    q, w = torque_free(Q0, w0, np.array(J), np.linspace(0.0, 1.0e5, 501))
    _check_conserved(q, w, np.array(J), rtol_e=1e-9, rtol_h=1e-7)
