"""Attitude: quaternions, DCMs, kinematics, Euler's equations and the torque-free solution.

Conventions (thesis 2.1.2, fixed per docs/ERRATA.md):

* Quaternions are scalar LAST, ``q = [lambda sin(theta/2), cos(theta/2)]`` (ERRATA 2.5).
* The DCM ``C = quat_to_dcm(q)`` maps inertial to body components, ``v_b = C v_i``
  (thesis 2.7; passive).  For a principal rotation (axis lambda, angle theta),
  ``C = cos(theta) I + (1 - cos theta) lambda lambda^T - sin(theta) [lambda x]``; this
  is what 2.2 and 2.7 imply (thesis 2.3 prints +sin(theta)[lambda x], the transpose).
* In scipy terms ``C = Rotation.from_quat(q).as_matrix().T``: scipy's matrices are
  active, so a body frame rotated by R from inertial has C = R^T.
* ``quat_mul(p, q)`` is the product with ``C(quat_mul(p, q)) = C(p) @ C(q)`` (Shuster /
  Markley "otimes"; equal to the Hamilton product q p).  So ``quat_mul(q_cb, q_bi)``
  is q_ci: apply q_bi first.
* Angular velocity ``w`` is of the body relative to inertial, in body components,
  rad/s; ``dq/dt = 0.5 Xi(q) w`` (thesis 2.9) and ``dC/dt = -[w x] C``.
* Euler's equations (ERRATA 2.10): ``J dw/dt = (J w) x w + M`` for any symmetric J.

Torque-free motion, :func:`torque_free`, is solved exactly (no integration): in the
principal frame the rates are Jacobi elliptic functions (scipy.special.ellipj), and the
attitude follows from the fixed angular momentum direction with 3-1-3 Euler angles
(Landau & Lifshitz, Mechanics section 37): the nutation and spin angles come from the
rates, the precession angle from the incomplete elliptic integral of the third kind,
written with Carlson's symmetric integrals (scipy.special.elliprf, elliprj).  The
attitude is a constant rotation x a part periodic in the elliptic time tau (period 4K,
up to sign) x a rotation about the angular momentum at a constant rate.  ``method=
"exact"`` evaluates the periodic part with the special functions at every time;
``"table"`` (the default "auto" for >= 50,000 times) evaluates it exactly on a grid over
one period and interpolates (cubic), refining the grid until the error measured at all
cell midpoints is <= 1e-13, falling back to "exact" where that fails (near the
separatrix); that is the fast path (several million quaternions per second).
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation
from scipy.special import ellipj, ellipkm1, elliprf, elliprj

from .errors import InputError

__all__ = [
    "quat_normalize", "quat_to_dcm", "dcm_to_quat", "quat_mul", "quat_conj", "quat_rotate",
    "axis_angle_to_quat", "quat_to_axis_angle", "dcm_to_axis_angle", "axis_angle_to_dcm",
    "quat_angle_between", "quat_kinematics", "euler_rates", "integrate", "torque_free",
    "inertially_fixed", "spin", "nadir_pointing", "SunTracking", "sun_tracking_rotation",
    "principal_axes",
]


# --------------------------------------------------------------------------- validation

def _vecs(x, k: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape[-1:] != (k,):
        raise InputError(f"expected (..., {k}) array, got shape {a.shape}", field=name)
    if not np.all(np.isfinite(a)):
        raise InputError("contains NaN or infinite values", field=name)
    return a


def _quat(q, name="q") -> np.ndarray:
    q = _vecs(q, 4, name)
    nrm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(nrm == 0.0):
        raise InputError("zero quaternion", field=name)
    return q / nrm


def _times(t_s) -> np.ndarray:
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise InputError("times must be a finite 1-D array of seconds", field="t_s")
    return t


def _inertia(J) -> np.ndarray:
    J = np.asarray(J, dtype=np.float64)
    if J.shape == (3,):
        J = np.diag(J)
    if J.shape != (3, 3) or not np.all(np.isfinite(J)):
        raise InputError(f"inertia tensor must be (3,3) or (3,), got {J.shape}", field="J")
    if not np.allclose(J, J.T, rtol=1e-12, atol=1e-14 * np.max(np.abs(J))):
        raise InputError("inertia tensor must be symmetric", field="J")
    if np.any(np.linalg.eigvalsh(J) <= 0.0):
        raise InputError("inertia tensor must be positive definite", field="J")
    return 0.5 * (J + J.T)


# --------------------------------------------------------------------------- quaternion algebra

def quat_normalize(q) -> np.ndarray:
    """Unit quaternion(s) (..., 4)."""
    return _quat(q)


def quat_conj(q) -> np.ndarray:
    """Conjugate = inverse rotation for unit quaternions (..., 4)."""
    q = np.array(q, dtype=np.float64)
    q[..., :3] *= -1.0
    return q


def quat_mul(p, q) -> np.ndarray:
    """Composition with ``quat_to_dcm(quat_mul(p, q)) == quat_to_dcm(p) @ quat_to_dcm(q)``.

    ``p (x) q = [p4 q_v + q4 p_v - p_v x q_v,  p4 q4 - p_v . q_v]`` (Markley), broadcasting
    over leading dimensions.
    """
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    p1, p2, p3, p4 = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    q1, q2, q3, q4 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        p4 * q1 + q4 * p1 - (p2 * q3 - p3 * q2),
        p4 * q2 + q4 * p2 - (p3 * q1 - p1 * q3),
        p4 * q3 + q4 * p3 - (p1 * q2 - p2 * q1),
        p4 * q4 - (p1 * q1 + p2 * q2 + p3 * q3),
    ], axis=-1)


def _left_matrix(p) -> np.ndarray:
    """4x4 matrix M with quat_mul(p, q) = M @ q."""
    p1, p2, p3, p4 = p
    return np.array([[p4, p3, -p2, p1], [-p3, p4, p1, p2], [p2, -p1, p4, p3], [-p1, -p2, -p3, p4]])


def _right_matrix(q) -> np.ndarray:
    """4x4 matrix M with quat_mul(p, q) = M @ p."""
    q1, q2, q3, q4 = q
    return np.array([[q4, -q3, q2, q1], [q3, q4, -q1, q2], [-q2, q1, q4, q3], [-q1, -q2, -q3, q4]])


def quat_to_dcm(q) -> np.ndarray:
    """DCM(s) (..., 3, 3) mapping inertial to body components (thesis 2.7)."""
    q = _quat(q)
    q1, q2, q3, q4 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    C = np.empty(q.shape[:-1] + (3, 3))
    C[..., 0, 0] = q1 * q1 - q2 * q2 - q3 * q3 + q4 * q4
    C[..., 1, 1] = -q1 * q1 + q2 * q2 - q3 * q3 + q4 * q4
    C[..., 2, 2] = -q1 * q1 - q2 * q2 + q3 * q3 + q4 * q4
    C[..., 0, 1] = 2.0 * (q1 * q2 + q3 * q4)
    C[..., 1, 0] = 2.0 * (q1 * q2 - q3 * q4)
    C[..., 0, 2] = 2.0 * (q1 * q3 - q2 * q4)
    C[..., 2, 0] = 2.0 * (q1 * q3 + q2 * q4)
    C[..., 1, 2] = 2.0 * (q2 * q3 + q1 * q4)
    C[..., 2, 1] = 2.0 * (q2 * q3 - q1 * q4)
    return C


def dcm_to_quat(C) -> np.ndarray:
    """Quaternion(s) (..., 4) of DCM(s) (..., 3, 3), scalar last and q4 >= 0.

    Uses scipy's robust (Shepperd-type) conversion; the input must be orthogonal with
    det +1 to 1e-6 (InputError otherwise).
    """
    C = np.asarray(C, dtype=np.float64)
    if C.shape[-2:] != (3, 3):
        raise InputError(f"DCM must be (..., 3, 3), got {C.shape}", field="C")
    err = np.max(np.abs(np.swapaxes(C, -1, -2) @ C - np.eye(3)), initial=0.0)
    if not np.isfinite(err) or err > 1e-6 or np.any(np.linalg.det(C) < 0.0):
        raise InputError(f"DCM is not a proper rotation (|C^T C - I| = {err:.2g})", field="C")
    flat = C.reshape(-1, 3, 3)
    q = Rotation.from_matrix(np.swapaxes(flat, -1, -2)).as_quat()
    q *= np.where(q[:, 3:] < 0.0, -1.0, 1.0)
    return q.reshape(C.shape[:-2] + (4,))


def quat_rotate(q, v) -> np.ndarray:
    """Body components ``C(q) v`` of inertial vectors v; q (n,4) or (4,), v (n,3) or (3,)."""
    q = _quat(q)
    v = _vecs(v, 3, "v")
    qv, q4 = q[..., :3], q[..., 3:]
    t = 2.0 * np.cross(qv, v)
    return v - q4 * t + np.cross(qv, t)


def axis_angle_to_quat(axis, angle_rad) -> np.ndarray:
    """Principal rotation (unit axis (...,3), angle rad) -> quaternion [axis sin(a/2), cos(a/2)]."""
    axis = _vecs(axis, 3, "axis")
    nrm = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(nrm == 0.0):
        raise InputError("zero rotation axis", field="axis")
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)[..., None]
    vec = axis / nrm * np.sin(half)
    return np.concatenate([vec, np.broadcast_to(np.cos(half), vec.shape[:-1] + (1,))], axis=-1)


def quat_to_axis_angle(q) -> tuple[np.ndarray, np.ndarray]:
    """Quaternion -> (unit axis (...,3), angle in [0, pi]) with theta = 2 atan2(|q_v|, |q4|).

    The quaternion's sign is chosen so that q4 >= 0 (the shorter rotation).  Atan2 is used
    instead of 2 acos(q4) (ERRATA 2.6) because it is accurate near 0 and pi.  For a zero
    rotation the axis is [1, 0, 0].
    """
    q = _quat(q)
    q = q * np.where(q[..., 3:] < 0.0, -1.0, 1.0)
    s = np.linalg.norm(q[..., :3], axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 3])
    axis = np.where(s[..., None] > 0.0, q[..., :3] / np.where(s > 0, s, 1.0)[..., None],
                    np.array([1.0, 0.0, 0.0]))
    return axis, angle


def axis_angle_to_dcm(axis, angle_rad) -> np.ndarray:
    """DCM of a principal rotation: cos a I + (1 - cos a) l l^T - sin a [l x] (passive)."""
    return quat_to_dcm(axis_angle_to_quat(axis, angle_rad))


def dcm_to_axis_angle(C) -> tuple[np.ndarray, np.ndarray]:
    """DCM -> principal rotation (axis, angle in [0, pi]) (thesis 2.2, robust form)."""
    return quat_to_axis_angle(dcm_to_quat(C))


def quat_angle_between(q1, q2) -> np.ndarray:
    """Rotation angle (rad, in [0, pi]) between attitudes: 2 atan2(|dq_v|, |dq4|)."""
    d = quat_mul(_quat(q1), quat_conj(_quat(q2)))
    return 2.0 * np.arctan2(np.linalg.norm(d[..., :3], axis=-1), np.abs(d[..., 3]))


# --------------------------------------------------------------------------- dynamics

def quat_kinematics(q, w) -> np.ndarray:
    """dq/dt = 0.5 Xi(q) w (thesis 2.9) for body rates w (rad/s); broadcasts over (...)."""
    q = np.asarray(q, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    qv, q4 = q[..., :3], q[..., 3:]
    dv = 0.5 * (q4 * w + np.cross(qv, w))
    d4 = -0.5 * np.sum(qv * w, axis=-1, keepdims=True)
    return np.concatenate([dv, d4], axis=-1)


def euler_rates(w, J, M=None, J_inv=None) -> np.ndarray:
    """dw/dt from Euler's equations J dw/dt = (J w) x w + M (rad/s^2), any symmetric J."""
    w = np.asarray(w, dtype=np.float64)
    J = np.asarray(J, dtype=np.float64)
    rhs = np.cross(w @ J.T, w)
    if M is not None:
        rhs = rhs + M
    return rhs @ (np.linalg.inv(J) if J_inv is None else J_inv).T


def integrate(q0, w0_rad_s, J, t_s, torque: Callable | None = None, rtol: float = 1e-10,
              atol: float = 1e-12, method: str = "DOP853") -> tuple[np.ndarray, np.ndarray]:
    """Integrate quaternion kinematics + Euler's equations with scipy solve_ivp.

    ``q0`` (4,) and ``w0_rad_s`` (3,) at t = 0; ``J`` (3,3) kg m^2 in body axes;
    ``t_s`` (n,) output times in seconds, sorted, >= 0 or <= 0 (one direction);
    ``torque(t, q, w) -> M (3,)`` body-frame torque in N m (default none).
    Returns q (n,4) (renormalised) and w (n,3) rad/s.  Tolerances are the caller's.
    """
    q0 = _quat(q0, "q0")
    w0 = _vecs(w0_rad_s, 3, "w0_rad_s")
    J = _inertia(J)
    t = _times(t_s)
    if t.size > 1 and not (np.all(np.diff(t) >= 0) or np.all(np.diff(t) <= 0)):
        raise InputError("times must be monotonic for integration", field="t_s")
    if np.any(t * t[-1] < 0):
        raise InputError("times must all be >= 0 (or all <= 0): the state is given at t = 0",
                         field="t_s")
    (j11, j12, j13), (_, j22, j23), (_, _, j33) = J.tolist()
    (k11, k12, k13), (_, k22, k23), (_, _, k33) = np.linalg.inv(J).tolist()

    def rhs(tt, y):
        # scalar arithmetic: solve_ivp calls this ~10^5 times, small-array numpy is slower
        q1, q2, q3, q4, w1, w2, w3 = y.tolist()
        h1 = j11 * w1 + j12 * w2 + j13 * w3
        h2 = j12 * w1 + j22 * w2 + j23 * w3
        h3 = j13 * w1 + j23 * w2 + j33 * w3
        c1, c2, c3 = h2 * w3 - h3 * w2, h3 * w1 - h1 * w3, h1 * w2 - h2 * w1     # (J w) x w
        if torque is not None:
            m1, m2, m3 = np.asarray(torque(tt, y[:4], y[4:]), dtype=np.float64).tolist()
            c1, c2, c3 = c1 + m1, c2 + m2, c3 + m3
        return np.array([
            0.5 * (q4 * w1 + q2 * w3 - q3 * w2),
            0.5 * (q4 * w2 + q3 * w1 - q1 * w3),
            0.5 * (q4 * w3 + q1 * w2 - q2 * w1),
            -0.5 * (q1 * w1 + q2 * w2 + q3 * w3),
            k11 * c1 + k12 * c2 + k13 * c3,
            k12 * c1 + k22 * c2 + k23 * c3,
            k13 * c1 + k23 * c2 + k33 * c3,
        ])

    t_end = t[-1] if abs(t[-1]) >= abs(t[0]) else t[0]
    if t_end == 0.0:
        return np.broadcast_to(q0, (t.size, 4)).copy(), np.broadcast_to(w0, (t.size, 3)).copy()
    sol = solve_ivp(rhs, (0.0, t_end), np.concatenate([q0, w0]), method=method, t_eval=t,
                    rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"attitude integration failed: {sol.message}")
    y = sol.y.T
    return y[:, :4] / np.linalg.norm(y[:, :4], axis=1, keepdims=True), y[:, 4:].copy()


# --------------------------------------------------------------------------- torque-free, exact

def principal_axes(J) -> tuple[np.ndarray, np.ndarray]:
    """(moments ascending (3,), V (3,3)) with J = V diag(I) V^T, det V = +1 (columns: axes)."""
    I, V = np.linalg.eigh(_inertia(J))
    if np.linalg.det(V) < 0.0:
        V[:, 2] *= -1.0
    return I, V


def _carlson_pi(ph, nn, m1, pi_complete):
    """Pi(-nn; ph | m) = int_0^ph dx / ((1 + nn sin^2 x) sqrt(1 - m sin^2 x)), any real ph;
    m1 = 1 - m (complementary parameter, given for precision near m = 1)."""
    j = np.round(ph / np.pi)
    r = ph - j * np.pi
    s = np.sin(r)
    c2 = np.cos(r) ** 2
    d2 = c2 + m1 * s * s
    one = np.ones_like(s)
    val = s * elliprf(c2, d2, one)
    if nn != 0.0:
        val -= (nn / 3.0) * s ** 3 * elliprj(c2, d2, one, 1.0 + nn * s * s)
    if pi_complete != 0.0:
        val += 2.0 * j * pi_complete
    return val


class _TorqueFreeSolution:
    """Constants of one torque-free motion; ``evaluate(t)`` gives q and w at times t."""

    def __init__(self, q0, w0, J):
        self.q0 = _quat(q0, "q0")
        w0 = _vecs(w0, 3, "w0_rad_s")
        if w0.shape != (3,) or self.q0.shape != (4,):
            raise InputError("q0 must be (4,) and w0 (3,)", field="q0")
        I, V = principal_axes(J)
        self.w0 = w0
        scale = I[2]
        # moments equal to rounding (eigh of a rotated axisymmetric tensor) are made equal
        if I[2] - I[1] <= 1e-13 * scale:
            I[1] = I[2] = 0.5 * (I[1] + I[2])
        if I[1] - I[0] <= 1e-13 * scale:
            I[0] = I[1] = 0.5 * (I[0] + I[1])
        wp = V.T @ w0
        hp = I * wp
        h2 = float(np.sum(hp ** 2))
        self.kind = "general"
        if h2 == 0.0:
            self.kind = "rest"
            return
        if np.linalg.norm(np.cross(hp, wp)) <= 1e-15 * np.sqrt(h2) * np.linalg.norm(wp):
            self.kind = "steady"      # spin about a principal axis (or spherical J): w constant
            return
        # energy-momentum differences without cancellation
        e3 = I[0] * (I[2] - I[0]) * wp[0] ** 2 + I[1] * (I[2] - I[1]) * wp[1] ** 2   # 2E I3 - H^2
        e1 = I[1] * (I[1] - I[0]) * wp[1] ** 2 + I[2] * (I[2] - I[0]) * wp[2] ** 2   # H^2 - 2E I1
        d2 = I[2] * (I[2] - I[1]) * wp[2] ** 2 - I[0] * (I[1] - I[0]) * wp[0] ** 2  # H^2 - 2E I2
        I1, I2, I3 = I
        H = np.sqrt(h2)
        self.H = H
        if I3 == I2:
            case1 = False
        elif I2 == I1:
            case1 = True
        else:
            case1 = d2 >= 0.0
        # reference axis c, with (a, b, c) right-handed; flip axes b and c so that w_c > 0
        if case1:
            a, b, c = 0, 1, 2
        else:
            a, b, c = 1, 2, 0
        Vp = V.copy()
        if wp[c] < 0.0 or (wp[c] == 0.0 and wp[b] < 0.0):
            Vp[:, b] *= -1.0
            Vp[:, c] *= -1.0
            wp = wp.copy()
            wp[b] *= -1.0
            wp[c] *= -1.0
        self.V = Vp
        self.I = I
        self.case1 = case1
        if case1:
            A = np.sqrt(np.array([e3 / (I1 * (I3 - I1)), e3 / (I2 * (I3 - I2)), e1 / (I3 * (I3 - I1))]))
            p = np.sqrt((I3 - I2) * e1 / (I1 * I2 * I3))
            m = (I2 - I1) * e3 / ((I3 - I2) * e1)
            m1 = (I3 - I1) * d2 / ((I3 - I2) * e1)           # 1 - m without cancellation
            nn = I3 * (I2 - I1) / (I1 * (I3 - I2))
            sgn = 1.0
            ra, rb = np.sqrt(I1 / (I3 - I1)), np.sqrt(I2 / (I3 - I2))
            am0 = np.arctan2(wp[1] / A[1], wp[0] / A[0])
        else:
            A = np.sqrt(np.array([e3 / (I1 * (I3 - I1)), e1 / (I2 * (I2 - I1)), e1 / (I3 * (I3 - I1))]))
            p = np.sqrt((I2 - I1) * e3 / (I1 * I2 * I3))
            m = (I3 - I2) * e1 / ((I2 - I1) * e3)
            m1 = -(I3 - I1) * d2 / ((I2 - I1) * e3)
            nn = I1 * (I3 - I2) / (I3 * (I2 - I1))
            sgn = -1.0
            ra, rb = np.sqrt(I2 / (I2 - I1)), np.sqrt(I3 / (I3 - I1))
            am0 = np.arctan2(wp[1] / A[1], wp[2] / A[2])
        # near the separatrix (m -> 1) keep the accurate 1 - m, and use it wherever 1 - m sin^2
        # appears (1 - m sin^2 = cos^2 + m1 sin^2): 1 - m computed as a difference would lose
        # all digits when am -> pi/2
        if m < 0.5:
            m = max(m, 0.0)
            m1 = 1.0 - m
        else:
            m1 = min(max(m1, 0.0), 1.0)
            m = 1.0 - m1
        self.A, self.p, self.m, self.nn, self.ra, self.rb = A, p, m, nn, ra, rb
        self.m1 = m1
        self.abc = (a, b, c)
        # tau0 = F(am0 | m): inverse of am, with the quasi-periodicity of F
        self.K = ellipkm1(m1) if m1 > 0.0 else np.inf
        self.tau0 = float(_incomplete_f(am0, m1, self.K))
        self.pi_c = 0.0 if m1 == 0.0 else float(elliprf(0.0, m1, 1.0)
                                                 - nn / 3.0 * elliprj(0.0, m1, 1.0, 1.0 + nn))
        self.rate_lin = H / I[c]                    # rad/s
        self.coef = sgn * H * (I3 - I1) / (I1 * I3 * p)
        # phi(t) = rate_lin t + coef [Pi(am tau) - Pi(am tau0)] = Phi(t) + coef g(tau), with
        # g = Pi(am tau) - slope tau periodic (period 2K) and Phi linear in t
        self.slope = 0.0 if m1 == 0.0 else self.pi_c / self.K
        pi0 = float(_carlson_pi(np.array([am0]), nn, m1, self.pi_c)[0])
        self.omega_lin = self.rate_lin + self.coef * self.slope * p
        self.phase0 = self.coef * (self.slope * self.tau0 - pi0)
        # constant parts: q(t) = M @ (Qper(tau) (x) q3(Phi(t))), M = L(Vq) R(q'(0)* (x) Vq* (x) q0)
        self.M = np.eye(4)
        q_start = self._compose(*self._periodic(np.array([self.tau0])), np.array([0.0]))[0][0]
        Vq = dcm_to_quat(Vp[:, [a, b, c]])           # C_{b<-p'}, p' = axes (a, b, c)
        right = quat_mul(quat_mul(quat_conj(q_start), quat_conj(Vq)), self.q0)
        self.M = _left_matrix(Vq) @ _right_matrix(right)
        self.table = None

    def _jacobi(self, tau):
        """sn, cn, dn, am at tau, and am, tau reduced to one half period [-K, K].

        The argument is reduced first (sn, cn change sign every 2K, am gains pi, dn repeats):
        Jacobi functions at a large argument (tau ~ 1e9 after 1e6 s of a fast spin) lose the
        invariants. Near the separatrix (1 - m < 1e-9) scipy's ellipj switches to an expansion
        in 1 - m that is wrong away from u = 0 (it returned |w| 1e8 times too large for a spin
        close to the intermediate axis); there the AGM of :func:`_ellipj_agm` is used with the
        accurate 1 - m."""
        if not np.isfinite(self.K):                  # on the separatrix: hyperbolic functions, no period
            sn, cn, dn, am = ellipj(tau, self.m)
            return sn, cn, dn, am, am, tau
        j = np.round(tau / (2.0 * self.K))
        r = tau - 2.0 * self.K * j
        if self.m1 < 1e-9:
            sn, cn, dn, am_r = _ellipj_agm(r, self.m1)
        else:
            sn, cn, dn, am_r = ellipj(r, self.m)
        sgn = 1.0 - 2.0 * np.mod(j, 2.0)
        return sn * sgn, cn * sgn, dn, am_r + np.pi * j, am_r, r

    def _periodic(self, tau):
        """Exact periodic part at tau: Qper (n,4) = quaternion of R3(psi) R1(theta) R3(coef g)
        in axes (a, b, c), anti-periodic with period 4K, and principal rates w (n,3)."""
        sn, cn, dn, am, am_r, tau_r = self._jacobi(tau)
        A, I = self.A, self.I
        if self.case1:
            w = np.stack([A[0] * cn, A[1] * sn, A[2] * dn], axis=-1)
        else:
            w = np.stack([A[0] * dn, A[1] * sn, A[2] * cn], axis=-1)
        a, b, c = self.abc
        ha, hb, hc = I[a] * w[:, a], I[b] * w[:, b], I[c] * w[:, c]
        # theta: cos = h_c/H, sin = |h_ab|/H; half angles without cancellation
        ct2 = np.sqrt(0.5 * (1.0 + hc / self.H))
        st2 = np.hypot(ha, hb) / self.H / (2.0 * ct2)
        # psi = atan2(h_a, h_b) from the amplitude-free ratio (defined also for a pure spin),
        # made continuous in tau through am: atan2(y sin x, z cos x) = x + atan2((y-z) sin x cos x,
        # z cos^2 x + y sin^2 x), whose second term stays in (-pi/2, pi/2)
        sa, ca = np.sin(am), np.cos(am)
        if self.case1:    # psi = atan2(ra cos am, rb sin am) = pi/2 - atan2(rb sin am, ra cos am)
            psi = 0.5 * np.pi - am - np.arctan2((self.rb - self.ra) * sa * ca,
                                                self.ra * ca * ca + self.rb * sa * sa)
        else:             # psi = atan2(ra sin am, rb cos am)
            psi = am + np.arctan2((self.ra - self.rb) * sa * ca, self.rb * ca * ca + self.ra * sa * sa)
        gphi = self.coef * (_carlson_pi(am_r, self.nn, self.m1, self.pi_c) - self.slope * tau_r)   # period 2K
        hp, hm = 0.5 * (gphi + psi), 0.5 * (gphi - psi)
        q = np.empty(tau.shape + (4,))
        q[..., 0] = st2 * np.cos(hm)
        q[..., 1] = st2 * np.sin(hm)
        q[..., 2] = ct2 * np.sin(hp)
        q[..., 3] = ct2 * np.cos(hp)
        return q, w

    def _compose(self, qper, w, t):
        """q_{b<-i} and body rates from the periodic part and the linear phase at times t."""
        half = 0.5 * (self.omega_lin * t + self.phase0)
        s, c = np.sin(half), np.cos(half)
        p1, p2, p3, p4 = qper[:, 0], qper[:, 1], qper[:, 2], qper[:, 3]
        r = np.stack([c * p1 - s * p2, c * p2 + s * p1, c * p3 + s * p4, c * p4 - s * p3], axis=-1)
        return r @ self.M.T, w @ self.V.T

    # -- tabulated fast path ------------------------------------------------------------
    _TABLE_TOL = 1e-13
    # Qper (x) q3(Phi) = cos(Phi/2) Qper + sin(Phi/2) _S2 @ Qper
    _S2 = np.array([[0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0],
                    [0.0, 0.0, -1.0, 0.0]])

    def _table_rows(self, tau):
        """Rows [M Qper, M S2 Qper, V w_p] (n, 11): what the fast path interpolates."""
        qp, wp = self._periodic(tau)
        return np.concatenate([qp @ self.M.T, qp @ (self.M @ self._S2).T, wp @ self.V.T], axis=1)

    def _build_table(self) -> bool:
        """Tabulate the periodic part on [0, 4K) for cubic interpolation (self-verified).

        The grid is refined until the interpolation error, measured against the exact
        values at all cell midpoints, is <= 1e-13 (quaternion components; rates relative
        to their amplitude); gives up (exact path) beyond 2^18 cells.
        """
        if not np.isfinite(self.K):
            return False
        P = 4.0 * self.K
        n = 1024
        while n <= 1 << 18:
            h = P / n
            rows = self._table_rows(h * np.arange(-1, n + 3))
            tab4 = np.stack([rows[:-3], rows[1:-2], rows[2:-1], rows[3:]], axis=1)
            mid = h * (np.arange(n) + 0.5)
            exact = self._table_rows(mid)
            approx = self._interp(tab4, h, n, P, mid)
            wscale = max(float(np.max(np.abs(rows[:, 8:]))), 1e-300)
            err = max(float(np.max(np.abs(approx[:, :8] - exact[:, :8]))),
                      float(np.max(np.abs(approx[:, 8:] - exact[:, 8:]))) / wscale)
            if err <= self._TABLE_TOL:
                self.table = (tab4, h, n, P)
                self.table_error = err
                return True
            n *= 4
        return False

    @staticmethod
    def _interp(tab4, h, n, P, tau):
        """Cubic Lagrange interpolation of the (anti-periodic) table at tau (any real)."""
        k = np.floor(tau / P)
        u = (tau - k * P) / h
        i = np.minimum(u.astype(np.int64), n - 1)
        f = u - i
        fm1, fm2, fp1 = f - 1.0, f - 2.0, f + 1.0
        W = np.empty((tau.size, 4))
        W[:, 0] = -f * fm1 * fm2 / 6.0
        W[:, 1] = 0.5 * fp1 * fm1 * fm2
        W[:, 2] = -0.5 * fp1 * f * fm2
        W[:, 3] = fp1 * f * fm1 / 6.0
        out = np.einsum("nk,nkj->nj", W, tab4[i])
        sign = 1.0 - 2.0 * np.mod(k, 2.0)     # the quaternion part changes sign every 4K
        out[:, :8] *= sign[:, None]
        return out

    def evaluate(self, t, method: str = "auto"):
        t = _times(t)
        n = t.size
        if self.kind == "rest":
            return np.broadcast_to(self.q0, (n, 4)).copy(), np.zeros((n, 3))
        if self.kind == "steady":
            wn = np.linalg.norm(self.w0)
            dq = axis_angle_to_quat(self.w0 / wn, wn * t)
            return quat_mul(dq, self.q0), np.broadcast_to(self.w0, (n, 3)).copy()
        use_table = method == "table" or (method == "auto" and n >= 50_000)
        if use_table and self.table is None and not self._build_table():
            use_table = False
        q = np.empty((n, 4))
        w = np.empty((n, 3))
        step = 16_384
        for s in range(0, n, step):
            ts = t[s:s + step]
            tau = self.p * ts + self.tau0
            if use_table:
                v = self._interp(*self.table, tau)
                half = 0.5 * (self.omega_lin * ts + self.phase0)
                qs = v[:, :4] * np.cos(half)[:, None]
                qs += v[:, 4:8] * np.sin(half)[:, None]
                qs /= np.sqrt(np.einsum("ij,ij->i", qs, qs))[:, None]
                q[s:s + step] = qs
                w[s:s + step] = v[:, 8:]
            else:      # (_periodic reduces tau to one half period: see _jacobi)
                qs, w[s:s + step] = self._compose(*self._periodic(tau), ts)
                qs /= np.sqrt(np.einsum("ij,ij->i", qs, qs))[:, None]
                q[s:s + step] = qs
        return q, w


def _ellipj_agm(u, m1):
    """Jacobi sn, cn, dn, am(u | m) with the complementary parameter ``m1 = 1 - m`` given exactly
    (Abramowitz & Stegun 16.4: descending AGM from b0 = sqrt(m1)); for |u| up to about K."""
    u = np.asarray(u, dtype=np.float64)
    a, b, c = 1.0, np.sqrt(m1), np.sqrt(1.0 - m1)
    cs, as_ = [c], [a]
    n = 0
    while abs(c) > 1e-16 * a and n < 40:
        a, b, c = 0.5 * (a + b), np.sqrt(a * b), 0.5 * (a - b)
        cs.append(c)
        as_.append(a)
        n += 1
    phi = (2.0 ** n) * as_[-1] * u
    for k in range(n, 0, -1):
        phi = 0.5 * (phi + np.arcsin(np.clip(cs[k] / as_[k] * np.sin(phi), -1.0, 1.0)))
    sn, cn = np.sin(phi), np.cos(phi)
    dn = np.sqrt(cn * cn + m1 * sn * sn)            # 1 - m sn^2 without cancellation
    return sn, cn, dn, phi


def _incomplete_f(phi, m1, K):
    """Incomplete elliptic integral of the first kind F(phi | m) for any real phi (Carlson)."""
    j = np.round(phi / np.pi)
    r = phi - j * np.pi
    s = np.sin(r)
    c2 = np.cos(r) ** 2
    val = s * elliprf(c2, c2 + m1 * s * s, 1.0)
    return val + (2.0 * j * K if j != 0 else 0.0)


def torque_free(q0, w0_rad_s, J, t_s, method: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """Exact torque-free attitude for any inertia tensor (no numerical integration).

    ``q0`` (4,) inertial->body quaternion and ``w0_rad_s`` (3,) body rates at t = 0,
    ``J`` (3,3) or principal moments (3,), kg m^2, ``t_s`` (n,) seconds (any sign, any
    order).  Returns q (n,4) and w (n,3) rad/s (body frame); q is continuous in time (no
    sign jumps).  ``method``: "exact", "table" (tabulated periodic part, interpolation
    error <= 1e-13 verified, see the module notes) or "auto" (table from 50,000 times).

    J is diagonalised (principal moments I1 <= I2 <= I3).  With 2E = w.Jw and H = |Jw|:
    H^2 > 2 E I2 is rotation about the axis of largest inertia (short-axis mode),
    H^2 < 2 E I2 about the smallest (long-axis mode); both use Landau-Lifshitz's
    elliptic solution with parameter m and rate p, the 3-1-3 Euler angles of the
    principal frame relative to a frame with z along the (inertially fixed) angular
    momentum, and the precession angle
    ``phi = H t / I_c + s H (I3 - I1) / (I1 I3 p) [Pi(-n'; am tau | m) - Pi(-n'; am tau0 | m)]``
    with n' = I3 (I2 - I1)/(I1 (I3 - I2)) (s = +1, c = 3) or I1 (I3 - I2)/(I3 (I2 - I1))
    (s = -1, c = 1).  Handled limits: axisymmetric (m = 0: sines), pure spin about any
    principal axis, spherical J (constant w), rest, and the separatrix (m = 1, hyperbolic
    functions; precision degrades as 1 - m -> 0 because the motion itself becomes
    ill-conditioned: a perturbation of w grows like exp(p t) there).
    """
    if method not in ("auto", "exact", "table"):
        raise InputError(f"method must be 'auto', 'exact' or 'table', got {method!r}", field="method")
    return _TorqueFreeSolution(q0, w0_rad_s, J).evaluate(t_s, method)


# --------------------------------------------------------------------------- profiles

def inertially_fixed(q, t_s) -> tuple[np.ndarray, np.ndarray]:
    """Constant attitude q (4,) at times t_s: q (n,4), w = 0 (n,3)."""
    q = _quat(q)
    n = _times(t_s).size
    return np.broadcast_to(q, (n, 4)).copy(), np.zeros((n, 3))


def spin(q0, axis_body, rate_rad_s: float, t_s) -> tuple[np.ndarray, np.ndarray]:
    """Uniform spin about a body axis (fixed in body and inertial) at ``rate_rad_s``.

    ``C(t) = C_axis(rate t) C(q0)``: the body turns by +rate*t about ``axis_body``
    (right hand), so w = rate * axis (body frame).  Valid torque-free only for a principal
    axis; as a profile it is exact kinematics for any axis.
    """
    q0 = _quat(q0, "q0")
    ax = _vecs(axis_body, 3, "axis_body")
    nrm = np.linalg.norm(ax)
    if nrm == 0.0:
        raise InputError("zero spin axis", field="axis_body")
    t = _times(t_s)
    ax = ax / nrm
    dq = axis_angle_to_quat(np.broadcast_to(ax, (t.size, 3)), float(rate_rad_s) * t)
    return quat_mul(dq, q0), np.broadcast_to(float(rate_rad_s) * ax, (t.size, 3)).copy()


def nadir_pointing(r_m, v_mps) -> tuple[np.ndarray, np.ndarray]:
    """Local-vertical local-horizontal attitude from inertial position r and velocity v (n,3).

    Body axes: +z_b nadir (-r/|r|), +y_b negative orbit normal (-(r x v)/|r x v|),
    +x_b = y_b x z_b (along-track, the velocity direction for a circular orbit).
    Returns q (n,4) inertial->body and w (n,3): the two-body rate (r x v)/|r|^2,
    i.e. w_b = (0, -|r x v|/|r|^2, 0) (exact for Keplerian motion; perturbations that
    turn the orbit plane are neglected).
    """
    r = _vecs(r_m, 3, "r_m").reshape(-1, 3)
    v = _vecs(v_mps, 3, "v_mps").reshape(-1, 3)
    if r.shape != v.shape:
        raise InputError(f"r {r.shape} and v {v.shape} differ", field="v_mps")
    h = np.cross(r, v)
    rn = np.linalg.norm(r, axis=1)
    hn = np.linalg.norm(h, axis=1)
    if np.any(hn == 0.0) or np.any(rn == 0.0):
        raise InputError("r and v are parallel (or zero): orbit normal undefined", field="v_mps")
    z = -r / rn[:, None]
    y = -h / hn[:, None]
    x = np.cross(y, z)
    C = np.stack([x, y, z], axis=1)          # rows: body axes in inertial components
    w = np.zeros_like(r)
    w[:, 1] = -hn / rn ** 2
    return dcm_to_quat(C), w


class SunTracking(NamedTuple):
    """Result of :func:`sun_tracking_rotation`.

    ``angle_rad`` (n,): rotation of the part about its axis from its reference pose;
    ``R`` (n,3,3): active rotation matrices, ``x_bus = R @ x_part`` for vectors (normals,
    or vertex offsets from a point on the axis) given in the part's reference pose;
    ``normal`` (n,3): the panel normal in body axes; ``sun_on_axis`` (n,) bool: the Sun
    direction was (nearly) along the axis, the angle is undefined and set to the offset.
    """

    angle_rad: np.ndarray
    R: np.ndarray
    normal: np.ndarray
    sun_on_axis: np.ndarray


def sun_tracking_rotation(sun_body, axis_body, normal0_body, offset_rad: float = 0.0) -> SunTracking:
    """Rotation of a part (solar panel) about one body axis so that its normal faces the Sun.

    ``sun_body`` (n,3) Sun directions in body axes, ``axis_body`` (3,) the drive axis,
    ``normal0_body`` (3,) the panel normal in the reference pose (made perpendicular to
    the axis).  The tracking angle maximises normal . sun:
    beta = atan2(s . (a x n0), s . n0) + offset, so that the normal is
    ``cos(SPO) s_perp + sin(SPO) (a x s_perp)`` with s_perp the unit projection of the Sun
    direction on the plane normal to a: seed 001 eq 19 with its orbit normal = a and
    solar-panel offset SPO = ``offset_rad`` (positive: right-handed about a).
    """
    s = _vecs(sun_body, 3, "sun_body").reshape(-1, 3)
    a = _vecs(axis_body, 3, "axis_body")
    n0 = _vecs(normal0_body, 3, "normal0_body")
    if np.linalg.norm(a) == 0.0:
        raise InputError("zero drive axis", field="axis_body")
    a = a / np.linalg.norm(a)
    n0 = n0 - (n0 @ a) * a
    if np.linalg.norm(n0) < 1e-12:
        raise InputError("panel normal is parallel to its drive axis", field="normal0_body")
    n0 = n0 / np.linalg.norm(n0)
    t0 = np.cross(a, n0)
    x, y = s @ n0, s @ t0
    on_axis = np.hypot(x, y) <= 1e-12 * np.linalg.norm(s, axis=1)
    beta = np.where(on_axis, 0.0, np.arctan2(y, x)) + float(offset_rad)
    R = Rotation.from_rotvec(beta[:, None] * a).as_matrix()
    normal = np.cos(beta)[:, None] * n0 + np.sin(beta)[:, None] * t0
    return SunTracking(beta, R, normal, on_axis)
