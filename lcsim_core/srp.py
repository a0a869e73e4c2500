"""Solar radiation pressure (SRP), the generalised sail parameters A, B, C and the spin-averaged
light curve: seed 002 (Yoshimura et al. 2020), checked against physics (docs/ERRATA.md).

Force on one facet (eq 30, Lambertian diffuse + perfect mirror, the Sun lit side only):

    f = -P A (s.n) [ (c_abs + c_diff) s + (2/3 c_diff + kappa c_abs + 2 c_spec (s.n)) n ],
    P = S0 / (c r_AU^2),

s the unit vector facet -> Sun, n the outward unit normal, c_abs + c_diff + c_spec = 1. This is
McInnes (1999) eq 2.23 (absorbed and diffusely reflected photons deliver their incoming
momentum, the mirror reverses the normal component, Lambertian re-emission gives 2/3 along n,
kappa c_abs the thermal re-emission); it is what the seed's eqs 27-29 integrate to (the tests
integrate eq 26 numerically with the brdf module's lambert_mirror and compare). Facets are
single-sided and unshadowed (exact for convex bodies). Torque: sum of r x f, r the facet centroid
relative to the centre of mass (the body origin).

Dynamics (eqs 31-33): two-body + SRP orbit (:func:`propagate_orbit`, DOP853), the spin-axis angles
(alpha, delta, psi) as 3-2-3 Euler angles (theta1, theta2, theta3) = (alpha, pi/2 - delta, psi + pi/2)
(:func:`spin_angles_to_quat`, :func:`quat_to_spin_angles`, :func:`spin_angle_rates` = eq 32), and
Euler's equations with the SRP torque through :func:`lcsim_core.attitude.integrate`
(:func:`propagate_attitude`).

Generalised sail (eqs 34-43): the surface r = (r cos phi, r sin phi, z(r, phi)) with the normal
of eq 35 as corrected in ERRATA, n ~ (-z_r cos phi + z_phi/r sin phi, -z_r sin phi - z_phi/r cos phi, 1).
A, B, C are defined by the spin-averaged torque T = [[A, -B, 0], [B, A, 0], [0, 0, C]] s (eq 37),
about the spin axis z_b. :func:`sail_parameters` computes them from a mesh by averaging the facet
torques over one turn of the spin (the reference the issue asks for: the printed eqs 38-40
contradict the seed's own Table 2, see :func:`sail_parameters_printed`, which evaluates them over
the mesh for comparison): A = Tx/sx, B = Ty/sx and C = Tz/sz for the Sun at ``eta`` (default 1 deg)
from the spin axis, i.e. the linear model about s = z_b that eq 37 is.

Spin-averaged light curve (eqs 44-52): F_obs = (2A - 2C) c r_AU^2 / (S0 xi) s_z v_z / pi (eq 52),
the correction xi chosen (eq 51) so that it equals the diffuse spin average of eq 46,
(s_z v_z / pi) sum c_diff A_proj over facets with A_proj their area projected on the x_b-y_b plane.
A and C enter only as A - C (eqs 53-54): :func:`spin_averaged_flux` takes them separately so the
tests can show that.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lcsim_core.errors import InputError
from lcsim_core.constants import AU_M, SOLAR_CONSTANT_W_M2

__all__ = ["C_LIGHT", "MU_EARTH", "SrpSurface", "facet_forces", "srp_force_torque", "flat_plate_force",
           "propagate_orbit", "spin_angles_to_quat", "quat_to_spin_angles", "spin_angle_rates",
           "propagate_attitude", "sail_surface", "sail_normal", "sail_parameters", "sail_parameters_printed",
           "spin_averaged_torque", "spin_averaged_flux", "xi_correction", "facet_light_curve",
           "SailParameters", "TABLE1_STATE", "low_pass_correlation", "surface_from_assembly",
           "box_wing_surface", "cone_surface", "J_CONE", "J_BOX_WING", "pressure", "diffuse_projected_area",
           "simulate_table1", "SpinAveragedRun", "magnitude_eq22"]

C_LIGHT = 299_792_458.0
MU_EARTH = 3.986004418e14
#: seed 002 Table 1: position (km), velocity (km/s), (alpha, delta, psi) deg, omega deg/s
TABLE1_STATE = {"r_km": (19199.346, 37540.319, 24.873), "v_kms": (-2.737, 1.401, -0.002),
                "angles_deg": (-40.0, 0.0, 0.0), "omega_deg_s": (0.0, 0.2, -1.0)}


def pressure(r_au: float = 1.0) -> float:
    """P = S0 / (c r_AU^2), N/m^2 (S0 = units.SOLAR_CONSTANT_W_M2)."""
    return SOLAR_CONSTANT_W_M2 / (C_LIGHT * r_au ** 2)


@dataclass
class SrpSurface:
    """Facets of a body: centroids (m,3) m, unit normals (m,3), areas (m,), optical fractions
    c_abs, c_diff, c_spec (m,) summing to 1, thermal kappa (m,). Body frame, origin = centre of mass."""

    centroids: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    c_abs: np.ndarray
    c_diff: np.ndarray
    c_spec: np.ndarray
    kappa: np.ndarray

    def __post_init__(self):
        m = len(self.areas)
        for k in ("centroids", "normals"):
            a = np.asarray(getattr(self, k), dtype=np.float64)
            if a.shape != (m, 3) or not np.isfinite(a).all():
                raise InputError(f"{k} must be finite ({m},3)", field=k)
            setattr(self, k, a)
        self.normals = self.normals / np.linalg.norm(self.normals, axis=1, keepdims=True)
        for k in ("areas", "c_abs", "c_diff", "c_spec", "kappa"):
            setattr(self, k, np.broadcast_to(np.asarray(getattr(self, k), dtype=np.float64), (m,)).copy())
        tot = self.c_abs + self.c_diff + self.c_spec
        if np.any(np.abs(tot - 1.0) > 1e-9) or np.any(self.c_abs < 0) or np.any(self.c_diff < 0) \
                or np.any(self.c_spec < 0):
            raise InputError("optical fractions must be >= 0 with c_abs + c_diff + c_spec = 1", field="c_abs")

    @classmethod
    def from_mesh(cls, mesh, c_abs, c_diff, c_spec, kappa=0.0):
        """From a trimesh (or lcsim Shape's mesh) and per-face (or scalar) fractions."""
        return cls(np.asarray(mesh.triangles_center), np.asarray(mesh.face_normals), np.asarray(mesh.area_faces),
                   c_abs, c_diff, c_spec, kappa)

    @classmethod
    def concat(cls, parts):
        return cls(*[np.concatenate([getattr(p, k) for p in parts]) for k in
                     ("centroids", "normals", "areas", "c_abs", "c_diff", "c_spec", "kappa")])

    @property
    def n_faces(self) -> int:
        return len(self.areas)


def facet_forces(surf: SrpSurface, s, r_au: float = 1.0) -> np.ndarray:
    """Eq 30 per facet: (n, m, 3) N for Sun directions s (n,3) (or (3,) -> (m,3)), body frame."""
    s = np.asarray(s, dtype=np.float64)
    one = s.ndim == 1
    S = np.atleast_2d(s)
    S = S / np.linalg.norm(S, axis=1, keepdims=True)
    cos = np.maximum(S @ surf.normals.T, 0.0)                         # (n, m)
    PA = pressure(r_au) * surf.areas
    ks = (surf.c_abs + surf.c_diff) * PA                              # along s
    kn = (2.0 / 3.0 * surf.c_diff + surf.kappa * surf.c_abs) * PA
    f = -(cos * ks)[..., None] * S[:, None, :] \
        - (cos * (kn + 2.0 * surf.c_spec * PA * cos))[..., None] * surf.normals[None, :, :]
    return f[0] if one else f


def srp_force_torque(surf: SrpSurface, s, r_au: float = 1.0):
    """(force (n,3) N, torque (n,3) N m) summed over facets, for Sun directions s (n,3) body frame.
    Vectorised as two matrix products (no (n,m,3) temporary)."""
    S = np.atleast_2d(np.asarray(s, dtype=np.float64))
    S = S / np.linalg.norm(S, axis=1, keepdims=True)
    cos = np.maximum(S @ surf.normals.T, 0.0)
    PA = pressure(r_au) * surf.areas
    a = cos * ((surf.c_abs + surf.c_diff) * PA)                       # coefficient of -s
    b = cos * (2.0 / 3.0 * surf.c_diff + surf.kappa * surf.c_abs) * PA + 2.0 * cos * cos * (surf.c_spec * PA)
    F = -(a.sum(axis=1))[:, None] * S - b @ surf.normals
    # torque: sum_j r_j x (-a_j s - b_j n_j) = -(a @ r) x s - b @ (r x n)
    rn = np.cross(surf.centroids, surf.normals)
    T = -np.cross(a @ surf.centroids, S) - b @ rn
    return F, T


def flat_plate_force(area, normal, s, c_abs, c_diff, c_spec, kappa=0.0, r_au=1.0):
    """Closed form for one flat single-sided plate (McInnes 1999 eq 2.23), N."""
    n = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    s = np.asarray(s, dtype=np.float64) / np.linalg.norm(s)
    c = max(float(n @ s), 0.0)
    P = pressure(r_au)
    return -P * area * c * ((1.0 - c_spec) * s + (2.0 * c_spec * c + 2.0 / 3.0 * c_diff + kappa * c_abs) * n)


# --------------------------------------------------------------------------- orbit

def propagate_orbit(r0_m, v0_mps, t_s, accel=None, rtol=1e-11, atol=1e-6):
    """Two-body (+ optional perturbing acceleration, eq 31) orbit by scipy DOP853.

    ``accel(t, r, v) -> (3,)`` m/s^2 (e.g. the SRP force / mass); returns r (n,3), v (n,3)."""
    from scipy.integrate import solve_ivp
    t = np.asarray(t_s, dtype=np.float64)

    def rhs(tt, y):
        r = y[:3]
        a = -MU_EARTH * r / np.linalg.norm(r) ** 3
        if accel is not None:
            a = a + accel(tt, r, y[3:])
        return np.concatenate([y[3:], a])
    sol = solve_ivp(rhs, (0.0, float(t[-1])), np.concatenate([r0_m, v0_mps]).astype(float), method="DOP853",
                    t_eval=t, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"orbit integration failed: {sol.message}")
    return sol.y[:3].T, sol.y[3:].T


# --------------------------------------------------------------------------- attitude

def spin_angles_to_quat(alpha, delta, psi):
    """Inertial->body quaternion (scalar last) of the 3-2-3 sequence (alpha, pi/2 - delta, psi + pi/2):
    C = R3(psi + pi/2) R2(pi/2 - delta) R3(alpha) (passive rotations). The body z axis is then the
    unit vector at right ascension alpha, declination delta (the spin axis)."""
    from scipy.spatial.transform import Rotation
    ang = np.column_stack([np.atleast_1d(alpha), 0.5 * np.pi - np.atleast_1d(delta), np.atleast_1d(psi) + 0.5 * np.pi])
    # passive C = R3(t3) R2(t2) R3(t1) is the transpose of the active intrinsic ZYZ rotation
    C = Rotation.from_euler("ZYZ", ang).as_matrix().transpose(0, 2, 1)
    from lcsim_core.attitude import dcm_to_quat
    return dcm_to_quat(C)


def quat_to_spin_angles(q):
    """(alpha, delta, psi) (n,) rad from inertial->body quaternions (inverse of spin_angles_to_quat)."""
    from scipy.spatial.transform import Rotation
    from lcsim_core.attitude import quat_to_dcm
    C = quat_to_dcm(np.atleast_2d(q))
    e = Rotation.from_matrix(C.transpose(0, 2, 1)).as_euler("ZYZ")
    return e[:, 0], 0.5 * np.pi - e[:, 1], np.angle(np.exp(1j * (e[:, 2] - 0.5 * np.pi)))


def spin_angle_rates(alpha, delta, psi, w):
    """Eq 32: d(alpha, delta, psi)/dt from body rates w (n,3)."""
    w = np.atleast_2d(w)
    sp, cp, cd, td = np.sin(psi), np.cos(psi), np.cos(delta), np.tan(delta)
    return np.column_stack([(sp * w[:, 0] + cp * w[:, 1]) / cd, -cp * w[:, 0] + sp * w[:, 1],
                            -td * sp * w[:, 0] - td * cp * w[:, 1] + w[:, 2]])


def propagate_attitude(surf: SrpSurface | None, J, t_s, q0, w0_rad_s, sun_inertial=(1.0, 0.0, 0.0),
                       r_au: float = 1.0, rtol=1e-10, atol=1e-12):
    """Eq 33 with the SRP torque of ``surf`` (None: torque-free) through attitude.integrate.
    ``sun_inertial`` (3,) fixed, or callable t -> (3,). Returns q (n,4), w (n,3)."""
    from lcsim_core.attitude import integrate, quat_to_dcm
    if surf is None:
        return integrate(q0, w0_rad_s, J, t_s, None, rtol=rtol, atol=atol)
    sun = sun_inertial if callable(sun_inertial) else (lambda t, s=np.asarray(sun_inertial, float): s)

    def torque(t, q, w):
        sb = quat_to_dcm(q[None])[0] @ sun(t)
        return srp_force_torque(surf, sb[None], r_au)[1][0]
    return integrate(q0, w0_rad_s, J, t_s, torque, rtol=rtol, atol=atol)


# --------------------------------------------------------------------------- generalised sail

def sail_surface(r, phi, z):
    """Eq 34: points (..., 3) of the surface z(r, phi)."""
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.broadcast_to(z, np.shape(r))], axis=-1)


def sail_normal(r, phi, dz_dr, dz_dphi):
    """Eq 35 as corrected (ERRATA): unit normal from the partial derivatives, third component 1."""
    n = np.stack([-dz_dr * np.cos(phi) + dz_dphi / r * np.sin(phi),
                  -dz_dr * np.sin(phi) - dz_dphi / r * np.cos(phi), np.ones(np.broadcast(r, phi).shape)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def spin_averaged_torque(surf: SrpSurface, s, n_spin: int = 360, r_au: float = 1.0):
    """Mean over one turn about z_b of the SRP torque, for the Sun at s (3,) in the non-spinning frame.

    The body turned by psi about z_b sees the Sun at R_z(-psi) s; its torque is rotated back by
    R_z(psi) and averaged over ``n_spin`` equally spaced psi (midpoint rule, spectrally accurate for
    this periodic integrand). Returns (3,) N m."""
    psi = 2.0 * np.pi * (np.arange(n_spin) + 0.5) / n_spin
    c, sn = np.cos(psi), np.sin(psi)
    s = np.asarray(s, dtype=np.float64)
    Sb = np.column_stack([c * s[0] + sn * s[1], -sn * s[0] + c * s[1], np.full(n_spin, s[2])])
    _, T = srp_force_torque(surf, Sb, r_au)
    Tx = c * T[:, 0] - sn * T[:, 1]
    Ty = sn * T[:, 0] + c * T[:, 1]
    return np.array([Tx.mean(), Ty.mean(), T[:, 2].mean()])


@dataclass
class SailParameters:
    A: float
    B: float
    C: float
    eta_deg: float


def sail_parameters(surf: SrpSurface, eta_deg: float = 1.0, n_spin: int = 360, r_au: float = 1.0) -> SailParameters:
    """A, B, C (N m) of eq 37 from the numeric spin average of the facet torques (module docstring)."""
    e = np.radians(eta_deg)
    s = np.array([np.sin(e), 0.0, np.cos(e)])
    T = spin_averaged_torque(surf, s, n_spin, r_au)
    return SailParameters(T[0] / s[0], T[1] / s[0], T[2] / s[2], eta_deg)


def sail_parameters_printed(surf: SrpSurface, r_au: float = 1.0):
    """Eqs 38-43 as printed, evaluated over the mesh (for comparison only; see module docstring).

    Each facet's partial derivatives follow from its normal, z_x = -n_x/n_z, z_y = -n_y/n_z,
    z_r = z_x cos phi + z_y sin phi, z_phi = r (-z_x sin phi + z_y cos phi), and r dphi dr = its
    area projected on the x-y plane. Facets with |n_z| < 1e-9 (walls) have no z(r, phi) form and
    are skipped. Returns (A, B, C)."""
    P = pressure(r_au)
    n = surf.normals
    keep = np.abs(n[:, 2]) > 1e-9
    x, y, z = surf.centroids[keep].T
    nn = n[keep]
    r = np.hypot(x, y)
    phi = np.arctan2(y, x)
    zx, zy = -nn[:, 0] / nn[:, 2], -nn[:, 1] / nn[:, 2]
    zr = zx * np.cos(phi) + zy * np.sin(phi)
    zphi = r * (-zx * np.sin(phi) + zy * np.cos(phi))
    Ap = surf.areas[keep] * np.abs(nn[:, 2])
    pn1 = P * 2.0 * surf.c_spec[keep]
    pn2 = P * (2.0 / 3.0 * surf.c_diff[keep] + surf.kappa[keep] * surf.c_abs[keep])
    ps = P * (surf.c_abs[keep] + surf.c_diff[keep])
    A = 0.5 * np.sum((2 * pn1 + pn2 + ps) * zphi * Ap)
    B = 0.5 * np.sum((2 * pn1 + pn2 + ps) * r * zr * Ap) + np.sum(ps * z * Ap)
    C = np.sum((pn1 + pn2) * zphi * Ap)
    return float(A), float(B), float(C)


def diffuse_projected_area(surf: SrpSurface) -> float:
    """sum c_diff A |n_z| over facets facing +z (eq 46's integral of c_diff r dr dphi), m^2."""
    return float(np.sum(surf.c_diff * surf.areas * np.maximum(surf.normals[:, 2], 0.0)))


def xi_correction(params: SailParameters, surf: SrpSurface, r_au: float = 1.0) -> float:
    """Eq 51: xi = (2A - 2C) c r_AU^2 / (S0 sum c_diff A_proj), so that eq 52 equals eq 46."""
    K = diffuse_projected_area(surf)
    if K <= 0:
        raise InputError("no diffuse area facing +z: xi undefined", field="c_diff")
    return (2.0 * params.A - 2.0 * params.C) * C_LIGHT * r_au ** 2 / (SOLAR_CONSTANT_W_M2 * K)


def spin_averaged_flux(A, C, xi, s_z, v_z, r_au: float = 1.0):
    """Eq 52: F_obs = (2A - 2C) c r_AU^2 / (S0 xi) s_z v_z / pi (m^2/sr per unit irradiance, the
    project's normalized irradiance). Zero where s_z or v_z < 0 (the +z face neither lit nor seen)."""
    sz = np.maximum(np.asarray(s_z, dtype=np.float64), 0.0)
    vz = np.maximum(np.asarray(v_z, dtype=np.float64), 0.0)
    return (2.0 * A - 2.0 * C) * C_LIGHT * r_au ** 2 / (SOLAR_CONSTANT_W_M2 * xi) * sz * vz / np.pi


def facet_light_curve(surf: SrpSurface, s_body, v_body, glint_width_rad: float | None = None):
    """Eq 23 summed over facets (no shadows): Î (n,) m^2 with the lambert_mirror BRDF
    (C_d = c_diff, C_s = c_spec; the glint lobe of brdf.LambertMirror, default the solar disk)."""
    from lcsim_core.brdf import LambertMirror, reflected_sum
    keys = {}
    mats = []
    for cd, cs in zip(surf.c_diff, surf.c_spec):
        k = (float(cd), float(cs))
        if k not in keys:
            kw = {} if glint_width_rad is None else {"width_rad": glint_width_rad}
            keys[k] = LambertMirror(C_d=k[0], C_s=k[1], **kw)
        mats.append(keys[k])
    return reflected_sum(surf.normals, s_body, v_body, mats, surf.areas)


def low_pass_correlation(true_curve, approx_curve, window: int, glint_factor: float = 3.0):
    """Pearson correlation of the two curves after a moving average of ``window`` samples (one spin
    period), with glints removed first: points of ``true_curve`` above ``glint_factor`` x its running
    median (same window) replaced by that median. Returns (r, filtered true, filtered approx, glint mask)."""
    from scipy.ndimage import median_filter, uniform_filter1d
    t = np.asarray(true_curve, dtype=np.float64)
    a = np.asarray(approx_curve, dtype=np.float64)
    med = median_filter(t, size=window, mode="nearest")
    glint = t > glint_factor * np.maximum(med, 1e-300)
    tc = np.where(glint, med, t)
    ft = uniform_filter1d(tc, window, mode="nearest")
    fa = uniform_filter1d(a, window, mode="nearest")
    return float(np.corrcoef(ft, fa)[0, 1]), ft, fa, glint


# --------------------------------------------------------------------------- seed 002 models

def surface_from_assembly(asm, optics_per_part) -> SrpSurface:
    """SrpSurface of a fixed-pose :class:`~lcsim_core.shape.Assembly` (parts at their constant
    rotations about their pivots); ``optics_per_part``: one (c_abs, c_diff, c_spec) per part."""
    rot = asm.rotations(np.array([[0.0, 0.0, 1.0]]))[:, 0]     # (P,3,3); fixed parts ignore the Sun
    out = []
    for p, part, opt in zip(range(len(asm.parts)), asm.parts, optics_per_part):
        m = part.shape.mesh
        piv = np.asarray(part.pivot, dtype=np.float64)
        R = rot[p]
        c = (np.asarray(m.triangles_center) - piv) @ R.T + piv
        n = np.asarray(m.face_normals) @ R.T
        out.append(SrpSurface(c, n, np.asarray(m.area_faces), *opt, 0.0))
    return SrpSurface.concat(out)


def box_wing_surface(twist_deg=(10.0, 10.0), grid: int = 10, yoke_gap_m: float = 0.0) -> SrpSurface:
    """seed 002 Table 3 box-wing (10 x 10 facets per face, no yoke gap by default) for SRP."""
    from lcsim_core.models import SEED002_OPTICS, box_wing
    asm = box_wing(grid=grid, tracking="fixed", wing_angles_deg=twist_deg, yoke_gap_m=yoke_gap_m)
    return surface_from_assembly(asm, [SEED002_OPTICS["box"], SEED002_OPTICS["wing"], SEED002_OPTICS["wing"]])


def cone_surface(**kw) -> SrpSurface:
    """seed 002 Table 2 flat cone (h 0.2 m, a 2 m, 20 x 60 facets, (0, 0.16, 0.84))."""
    from lcsim_core.models import SEED002_OPTICS, flat_cone
    return SrpSurface.from_mesh(flat_cone(**kw), *SEED002_OPTICS["cone"])


#: seed 002 moments of inertia (kg m^2): Table 2 cone, Table 3 box-wing
J_CONE = (100.0, 100.0, 150.0)
J_BOX_WING = (80.0, 80.0, 150.0)


@dataclass
class SpinAveragedRun:
    """One simulated run (:func:`simulate_table1`): times (s), the facet light curve (eq 23) and the
    spin-averaged curve (eq 52, or eq 46 where A - C = 0), both in m^2 (normalized irradiance), their
    low-passed versions, the glint mask, the correlation, the parameters and the attitude angles."""

    t: np.ndarray
    facet: np.ndarray
    spin_averaged: np.ndarray
    facet_lowpass: np.ndarray
    spin_lowpass: np.ndarray
    glint: np.ndarray
    correlation: float
    params: SailParameters
    xi: float | None
    angles: tuple
    window: int


def simulate_table1(surf: SrpSurface, J, duration_s: float, *, sun_inertial=(1.0, 0.0, 0.0),
                    glint_factor: float = 3.0, rtol: float = 1e-9, atol: float = 1e-11) -> SpinAveragedRun:
    """seed 002 §IV: the Table 1 start (orbit: two-body; attitude: Euler's equations with the SRP torque),
    1 s cadence for ``duration_s``; observer at the Earth's centre, Sun fixed along ``sun_inertial``.
    The low-pass filter is a moving average over one spin period 2 pi / |w_z| (360 s), glints (above
    ``glint_factor`` x the running median) replaced by the median first (:func:`low_pass_correlation`)."""
    from lcsim_core.attitude import quat_to_dcm
    st = TABLE1_STATE
    t = np.arange(0.0, float(duration_s) + 0.5, 1.0)
    r, _ = propagate_orbit(np.array(st["r_km"]) * 1e3, np.array(st["v_kms"]) * 1e3, t)
    q0 = spin_angles_to_quat(*np.radians(st["angles_deg"]))[0]
    w0 = np.radians(st["omega_deg_s"])
    sun = np.asarray(sun_inertial, dtype=np.float64) / np.linalg.norm(sun_inertial)
    q, _ = propagate_attitude(surf, np.diag(np.asarray(J, dtype=float)) if np.ndim(J) == 1 else J, t, q0, w0,
                              sun, rtol=rtol, atol=atol)
    C = quat_to_dcm(q)
    sb = np.einsum("nij,j->ni", C, sun)
    ob = np.einsum("nij,nj->ni", C, -r / np.linalg.norm(r, axis=1)[:, None])
    lc = facet_light_curve(surf, sb, ob)
    p = sail_parameters(surf)
    if abs(p.A - p.C) > 1e-15:
        xi = xi_correction(p, surf)
        F = spin_averaged_flux(p.A, p.C, xi, sb[:, 2], ob[:, 2])
    else:                       # eq 52 is 0/0: use the eq 46 form it stands for
        xi = None
        F = np.maximum(sb[:, 2], 0) * np.maximum(ob[:, 2], 0) / np.pi * diffuse_projected_area(surf)
    win = int(round(2.0 * np.pi / abs(w0[2])))
    corr, ft, fa, glint = low_pass_correlation(lc, F, win, glint_factor)
    return SpinAveragedRun(t, lc, F, ft, fa, glint, corr, p, xi, quat_to_spin_angles(q), win)


def magnitude_eq22(F_obs_m2, r_obs_m, m_sun: float = -26.7):
    """seed 002 eq 22 with ERRATA: m_app = m_sun - 2.5 log10(F_obs / r^2), F_obs (m^2, the facet sum of
    eq 23 = the project's normalized irradiance) and r (m) in the same length unit; m_sun = -26.7 (V).
    Equals units.magnitude_from_normalized up to the constant m_sun + 2.5 log10(I_s / I_0) (0.13 mag:
    the project's zero point relates the total solar irradiance to the Vega irradiance)."""
    F = np.asarray(F_obs_m2, dtype=np.float64)
    r = np.asarray(r_obs_m, dtype=np.float64)
    if np.any(F < 0) or np.any(r <= 0):
        raise InputError("F_obs must be >= 0 and r > 0", field="F_obs_m2")
    with np.errstate(divide="ignore"):
        return m_sun - 2.5 * np.log10(F / r ** 2)
