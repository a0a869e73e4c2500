"""Albedo-area (aA) of nadir-stabilised GEO satellites: seed 001 (Payne et al.).

Three estimators on one *signature* (brightness against the longitudinal phase angle):

- :func:`two_facet` (2FM, seed eqs 1-4 with ERRATA): the bus as a nadir Lambertian facet whose
  albedo-area varies with the orbit angle through 11 hat functions; NNLS; eq 4 as a weighted mean.
- :func:`differential` (DM, seed §4 with ERRATA aA = aA_mean 10^(-0.4 dR)): magnitude differences
  against a :class:`BaselineCatalog` of signatures of known objects, N = 25 nearest neighbours in
  (theta_s, |dPhi|), |PA| > 40 deg.
- :func:`solar_panel` (SP, seed eqs 10-28 + LFM with ERRATA m = 4/sigma^2): the off-reflection angle
  theta* for a panel offset SPO (eqs 17-19), the linear fitting method, the SPO search, SPaA.

Geometry (seed §2; :func:`nadir_frame_vectors`, :class:`Signature`)
------------------------------------------------------------------
Body frame: z_b to nadir, y_b = z_b x v_hat (orbital south), x_b = y_b x z_b (along track), as
:func:`lcsim_core.attitude.nadir_pointing`. Every method works on the body-frame unit vectors
object->Sun ``s`` and object->observer ``o``. Body angles: theta_s = acos(s_z), Phi_s =
atan2(s_y, s_x) (and theta_o, Phi_o for o), |dPhi| = |Phi_s - Phi_o| wrapped to [0, 180] deg.

*Orbit angle* gamma (the seed never defines it): the angle of the Sun's projection on the orbit plane
(the x_b-z_b plane) from nadir, ``gamma = atan2(s_x, s_z)``. For a circular orbit this is the
satellite's orbital longitude measured from local midnight (the anti-solar point), positive after it,
advancing 15 deg/h for GEO; at gamma = 0 the Sun is straight below the object (theta_s = 0 when the
Sun lies in the orbit plane).

*Longitudinal phase angle* (the signature axis): ``LPA = gamma_s - gamma_o`` with gamma_o =
atan2(o_x, o_z) the same in-plane angle of the observer, wrapped to (-180, 180]: 0 when the object is
opposite the Sun in its diurnal motion, negative earlier in the night (seed §4).

Radiant intensity RI = I r^2 (W/sr, I the irradiance at the observer, r the range); with the
project's normalized irradiance (lcsim_core.units) RI = E Î, E = the solar irradiance the
simulation used (1361 W/m^2 at 1 au, units.SOLAR_CONSTANT_W_M2). R_abs: the apparent magnitude
(units.apparent_magnitude, the project's V-band zero point, not Johnson R) range-corrected to
36,000 km: R_abs = m + 5 log10(36,000 km / r).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lcsim_core.errors import InputError
from lcsim_core.constants import SOLAR_CONSTANT_W_M2, VEGA_ZERO_POINT_W_M2

__all__ = [
    "R_ABS_RANGE_M", "Signature", "nadir_frame_vectors", "body_angles", "orbit_angle", "longitudinal_phase_angle",
    "hat_functions", "two_facet", "TwoFacetResult", "two_facet_truth", "lambertian_projected_aA",
    "SIGNATURE_TYPES", "BaselineCatalog", "synthetic_catalog", "differential", "DifferentialResult", "choose_signature_type",
    "off_reflection_angle", "linear_fit_method", "LFMResult", "solar_panel", "SolarPanelResult",
    "geo_scene", "GeoScene", "geo_satellite", "simulate_signature", "plot_fit",
]

R_ABS_RANGE_M = 36_000e3           # seed 001: magnitudes range-corrected to 36,000 km
_D = np.pi / 180.0


def _unit_rows(x, name):
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"expected (n,3) vectors, got shape {a.shape}", field=name)
    if not np.all(np.isfinite(a)):
        raise InputError(f"{int(np.sum(~np.isfinite(a).all(axis=1)))} row(s) are NaN or infinite", field=name)
    n = np.linalg.norm(a, axis=1)
    if np.any(n == 0):
        raise InputError("zero-length direction", field=name)
    return a / n[:, None]


# --------------------------------------------------------------------------- geometry

def nadir_frame_vectors(r_obj_m, v_obj_mps, r_sun_m, r_obs_m):
    """Body-frame (nadir-stabilised, :func:`attitude.nadir_pointing`) unit vectors object->Sun and
    object->observer, and the range (m), from geocentric inertial positions (n,3) and velocity."""
    from lcsim_core.attitude import nadir_pointing, quat_to_dcm
    r = np.asarray(r_obj_m, dtype=np.float64)
    q, _ = nadir_pointing(r, v_obj_mps)
    C = quat_to_dcm(q)
    s = _unit_rows(np.asarray(r_sun_m, dtype=np.float64) - r, "r_sun_m")
    d = np.asarray(r_obs_m, dtype=np.float64) - r
    rng = np.linalg.norm(d, axis=1)
    o = _unit_rows(d, "r_obs_m")
    return np.einsum("nij,nj->ni", C, s), np.einsum("nij,nj->ni", C, o), rng


def body_angles(v_body):
    """(zenith, azimuth) rad of body-frame unit vectors: theta = acos(v_z), Phi = atan2(v_y, v_x)."""
    v = np.asarray(v_body, dtype=np.float64)
    return np.arccos(np.clip(v[:, 2], -1.0, 1.0)), np.arctan2(v[:, 1], v[:, 0])


def orbit_angle(v_body):
    """In-plane angle atan2(v_x, v_z), rad: gamma for the Sun vector (module docstring)."""
    v = np.asarray(v_body, dtype=np.float64)
    return np.arctan2(v[:, 0], v[:, 2])


def longitudinal_phase_angle(s_body, o_body):
    """LPA = gamma_s - gamma_o wrapped to (-pi, pi], rad (module docstring)."""
    d = orbit_angle(s_body) - orbit_angle(o_body)
    return np.angle(np.exp(1j * d))


@dataclass
class Signature:
    """One signature: body-frame geometry and brightness, n points (SI units, rad).

    Build with ``Signature(s_body, o_body, ri, range_m=None, ri_err=None)``; NaN brightness
    entries are dropped (counted in ``n_dropped``: a flagged, not silent, removal); NaN geometry
    is an InputError. Derived arrays: theta_s, phi_s, theta_o, phi_o, dphi (|dPhi| in [0, pi]),
    gamma, lpa, r_abs (needs range_m).
    """

    s_body: np.ndarray
    o_body: np.ndarray
    ri: np.ndarray
    range_m: np.ndarray | None = None
    ri_err: np.ndarray | None = None
    n_dropped: int = 0

    def __post_init__(self):
        s = _unit_rows(self.s_body, "sun_body")
        o = _unit_rows(self.o_body, "obs_body")
        if s.shape != o.shape:
            raise InputError(f"sun_body {s.shape} and obs_body {o.shape} differ", field="obs_body")
        ri = np.asarray(self.ri, dtype=np.float64).ravel()
        if ri.shape != (len(s),):
            raise InputError(f"{ri.size} brightness values for {len(s)} geometry rows", field="irradiance")
        keep = np.isfinite(ri)
        err = None if self.ri_err is None else np.asarray(self.ri_err, dtype=np.float64).ravel()
        if err is not None:
            keep &= np.isfinite(err) & (err > 0)
        rng = None if self.range_m is None else np.asarray(self.range_m, dtype=np.float64).ravel()
        if rng is not None:
            keep &= np.isfinite(rng) & (rng > 0)
        self.n_dropped = int(self.n_dropped + np.sum(~keep))
        self.s_body, self.o_body, self.ri = s[keep], o[keep], ri[keep]
        self.ri_err = None if err is None else err[keep]
        self.range_m = None if rng is None else rng[keep]
        self.theta_s, self.phi_s = body_angles(self.s_body)
        self.theta_o, self.phi_o = body_angles(self.o_body)
        self.dphi = np.abs(np.angle(np.exp(1j * (self.phi_s - self.phi_o))))
        self.gamma = orbit_angle(self.s_body)
        self.lpa = longitudinal_phase_angle(self.s_body, self.o_body)

    @property
    def n(self) -> int:
        return len(self.ri)

    @property
    def r_abs(self) -> np.ndarray:
        """Magnitude of RI seen from 36,000 km (project zero point), NaN where RI <= 0."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.ri > 0, -2.5 * np.log10(self.ri / R_ABS_RANGE_M ** 2 / VEGA_ZERO_POINT_W_M2),
                            np.nan)

    def subset(self, mask) -> "Signature":
        m = np.asarray(mask, dtype=bool)
        return Signature(self.s_body[m], self.o_body[m], self.ri[m],
                         None if self.range_m is None else self.range_m[m],
                         None if self.ri_err is None else self.ri_err[m])

    @classmethod
    def from_irradiance(cls, s_body, o_body, irradiance_W_m2, range_m, irradiance_err=None):
        """From measured irradiance (W/m^2) and range: RI = I r^2."""
        r = np.asarray(range_m, dtype=np.float64)
        ri = np.asarray(irradiance_W_m2, dtype=np.float64) * r ** 2
        err = None if irradiance_err is None else np.asarray(irradiance_err, dtype=np.float64) * r ** 2
        return cls(s_body, o_body, ri, r, err)

    @classmethod
    def from_lightcurve(cls, lc, station=None, notes: list | None = None) -> "Signature":
        """From a :class:`lcsim_core.lightcurve.LightCurve` (observable rows only).

        Preferred: the GCRS columns (sun_gcrs, obs_gcrs, vel_gcrs, range) with the station (``station``
        or the curve's ``station`` meta, a preset name or file): r_obj = r_station - range obs_gcrs and
        the nadir frame of :func:`attitude.nadir_pointing` from r_obj and the velocity direction. Else the
        curve's own ``sun_body``/``obs_body``, taken to be that nadir frame (a note says so when the meta
        attitude is not 'nadir'). ``notes`` (a list) collects such remarks.
        """
        notes = [] if notes is None else notes
        m = lc.observable
        rng = lc.range_m
        if rng is None:
            lc.require("range")
        err = lc.irradiance_err
        err = None if err is None else err[m]
        st = station if station is not None else lc.meta.get("station")
        have_gcrs = all(v is not None for v in (lc.sun_gcrs, lc.obs_gcrs, lc.vel_gcrs))
        if have_gcrs and st:
            from station_config import load_station
            from lcsim_core.attitude import nadir_pointing, quat_to_dcm
            from lcsim_core.frames import station_gcrs
            stn = load_station(st) if isinstance(st, str) else st
            r_obs = station_gcrs(stn.location, lc.time[m])
            obs = lc.obs_gcrs[m]
            r_obj = r_obs - rng[m][:, None] * obs
            C = quat_to_dcm(nadir_pointing(r_obj, lc.vel_gcrs[m])[0])
            s_b = np.einsum("nij,nj->ni", C, lc.sun_gcrs[m])
            o_b = np.einsum("nij,nj->ni", C, obs)
            notes.append(f"nadir frame from the GCRS columns and station {getattr(stn, 'name', st)}")
        elif lc.has_body_vectors():
            s_b, o_b = lc.sun_body[m], lc.obs_body[m]
            att = str(lc.meta.get("attitude", ""))
            if not att.startswith("nadir"):
                notes.append(f"body vectors taken as the nadir frame (the curve's attitude is {att or 'unknown'!r})")
        else:
            raise InputError("albedo-area needs the nadir-frame geometry: the light curve has neither "
                             "sun_gcrs/obs_gcrs/vel_gcrs with a station nor sun_body/obs_body",
                             source=lc.source, field="sun_body")
        return cls.from_irradiance(s_b, o_b, lc.irradiance[m], rng[m], err)


# --------------------------------------------------------------------------- two-facet model

GAMMA_CENTRES_DEG = np.arange(-75.0, 75.1, 15.0)     # 11 hat functions, 15 deg apart (ERRATA eq 4)


def hat_functions(gamma_rad, centres_deg=GAMMA_CENTRES_DEG) -> np.ndarray:
    """Participation factors b_k(gamma) (n, k): piecewise-linear hats of half-width one spacing.

    Inside [centres[0], centres[-1]] they sum to 1; eq 4's w_L, w_R are the two non-zero
    hats at gamma (w_R = gamma/15 - floor(gamma/15), w_L = 1 - w_R on the grid of 15 deg).
    """
    c = np.asarray(centres_deg, dtype=np.float64)
    h = c[1] - c[0]
    g = np.degrees(np.asarray(gamma_rad, dtype=np.float64))
    return np.maximum(0.0, 1.0 - np.abs(g[:, None] - c[None, :]) / h)


def lambertian_projected_aA(normals, areas, albedos, s_body, o_body) -> np.ndarray:
    """Y = sum_j a_j A_j (n_j.s)+ (n_j.o)+ (m^2): the projected albedo-area of Lambertian faces
    (pi RI / E of those faces). ``albedos`` per face (m,) or one number."""
    N = np.asarray(normals, dtype=np.float64)
    w = np.asarray(areas, dtype=np.float64) * np.broadcast_to(np.asarray(albedos, dtype=np.float64), (len(N),))
    return (np.maximum(s_body @ N.T, 0.0) * np.maximum(o_body @ N.T, 0.0)) @ w


@dataclass
class TwoFacetResult:
    aA: float                 # body aA (m^2), eq 4 as a weighted mean
    aA_err: float             # standard error (m^2)
    beta: np.ndarray          # (11,) per-bin aA_k (NaN: bin without data)
    beta_err: np.ndarray
    centres_deg: np.ndarray
    used: np.ndarray          # bool mask over the signature's points
    Y: np.ndarray             # observed projected albedo-area of the used points
    Y_fit: np.ndarray
    weights: np.ndarray       # c_i = cos(theta_s) cos(theta_o) of the used points
    notes: list = field(default_factory=list)
    method: str = "2fm"


def _two_facet_mask(sig: Signature, pa_min_deg, gamma_max_deg):
    c = np.cos(sig.theta_s) * np.cos(sig.theta_o)
    return (np.abs(sig.gamma) <= gamma_max_deg * _D + 1e-12) & (np.abs(sig.lpa) >= pa_min_deg * _D) & (c > 0), c


#: lobes wider than this (rad) are not taken as a specular glint (a Lambertian peak fits sigma > 1)
GLINT_SIGMA_MAX = 0.5


def two_facet(sig: Signature, *, E_W_m2: float = SOLAR_CONSTANT_W_M2, pa_min_deg: float = 20.0,
              gamma_max_deg: float = 75.0, min_points: int = 12, clip: float | None = 5.0,
              clip_floor: float = 0.05, glint: str | None = "auto", glint_sigmas: float = 4.0) -> TwoFacetResult:
    """Two-facet model body aA (seed 001 eqs 1-4, ERRATA).

    Y_i = pi RI_i / E (the observed projected albedo-area: a nadir Lambertian facet of
    albedo-area aA gives RI = E aA cos(theta_s) cos(theta_o) / pi). Design matrix
    X_ik = c_i b_k(gamma_i), c_i = cos(theta_s,i) cos(theta_o,i); beta = NNLS(X, Y) (weighted by
    1/sigma_Y when errors are given). "Lambertian observations": |gamma| <= 75 deg, both cosines
    positive, and |LPA| >= ``pa_min_deg`` (default 20 deg) to keep the panels' glint out.
    Body aA (eq 4 written in full): aA = sum_i c_i aA(gamma_i) / sum_i c_i with
    aA(gamma_i) = sum_k b_k(gamma_i) beta_k = w_L aA_L + w_R aA_R, i.e. the c-weighted mean of the
    interpolated bin values (= sum of fitted Y / sum of c). Standard errors: the residual
    variance (or the given errors, scaled by max(1, chi2_red)) propagated through the
    unconstrained least squares on the NNLS active set.

    Glint rejection: a panel glint that reaches past ``pa_min_deg`` (an offset panel puts it at
    LPA ~ 2 SPO) is not Lambertian bus light. ``glint="auto"``: when :func:`solar_panel` finds a glint,
    the points within ``glint_sigmas`` (4) lobe widths of it (|theta*| < 4 sigma, where g < e^-30) are
    excluded (only for a lobe narrower than :data:`GLINT_SIGMA_MAX`); then points brighter than the fit by more than max(``clip`` x the robust (MAD) scatter
    of the relative residuals, ``clip_floor``) are dropped and the fit repeated until none is (only
    positive outliers: extra light). Counts are in ``notes``; ``glint=None`` / ``clip=None`` turn
    them off.
    """
    used, c = _two_facet_mask(sig, pa_min_deg, gamma_max_deg)
    notes = []
    if glint == "auto":
        # the panel's specular region, found by the solar-panel method, is not Lambertian bus light
        try:
            sp = solar_panel(sig, E_W_m2=E_W_m2)
        except InputError:
            sp = None
        if sp is not None and sp.sigma <= GLINT_SIGMA_MAX:
            near = np.abs(sp.theta_star) < glint_sigmas * sp.sigma
            if (used & near).any():
                notes.append(f"{int((used & near).sum())} point(s) within {glint_sigmas:g} sigma of the panel glint "
                             f"(SP: SPO {sp.spo_deg:+.1f} deg, sigma {sp.sigma:.3f}) excluded")
            used = used & ~near
    n_clip = 0
    for _ in range(20):
        res = _two_facet_fit(sig, used, c, E_W_m2, min_points, pa_min_deg, gamma_max_deg)
        if clip is None:
            break
        rel = (res.Y - res.Y_fit) / np.maximum(res.Y_fit, 1e-300)
        scale = 1.4826 * np.median(np.abs(rel - np.median(rel)))
        bad = rel > max(clip * scale, clip_floor)
        if not bad.any():
            break
        idx = np.flatnonzero(used)
        used = used.copy()
        used[idx[bad]] = False
        n_clip += int(bad.sum())
    if n_clip:
        notes.append(f"{n_clip} point(s) brighter than the Lambertian fit dropped")
    res.notes[:0] = notes
    return res


def _two_facet_fit(sig, used, c, E_W_m2, min_points, pa_min_deg, gamma_max_deg):
    from scipy.optimize import nnls
    n = int(used.sum())
    if n < min_points:
        raise InputError(f"two-facet model: {n} Lambertian observations (|gamma| <= {gamma_max_deg} deg, "
                         f"|LPA| >= {pa_min_deg} deg, Sun and observer above the nadir facet); need >= {min_points}",
                         field="signature")
    Y = np.pi * sig.ri[used] / E_W_m2
    ci = c[used]
    B = hat_functions(sig.gamma[used])
    X = ci[:, None] * B
    w = np.ones(n) if sig.ri_err is None else 1.0 / (np.pi * sig.ri_err[used] / E_W_m2)
    has = np.flatnonzero(B.sum(axis=0) > 1e-9)
    notes = []
    if len(has) < B.shape[1]:
        notes.append(f"{B.shape[1] - len(has)} orbit-angle bin(s) without data")
    beta = np.full(B.shape[1], np.nan)
    beta_err = np.full(B.shape[1], np.nan)
    bh, _ = nnls(X[:, has] * w[:, None], Y * w)
    beta[has] = bh
    fit = X[:, has] @ bh
    act = has[bh > 0]
    if len(act) == 0:
        raise InputError("two-facet model: the fit found no positive albedo-area (no Lambertian signal)",
                         field="signature")
    dof = max(1, n - len(act))
    chi2 = float(np.sum((w * (Y - fit)) ** 2)) / dof
    Xa = X[:, act] * w[:, None]
    cov_a = np.linalg.pinv(Xa.T @ Xa) * (chi2 if sig.ri_err is None else max(1.0, chi2))
    beta_err[act] = np.sqrt(np.diag(cov_a))
    beta_err[np.setdiff1d(has, act)] = 0.0
    u = (ci @ B[:, act]) / ci.sum()
    aA = float(np.sum(fit) / ci.sum())
    aA_err = float(np.sqrt(u @ cov_a @ u))
    m = np.zeros(sig.n, dtype=bool)
    m[used] = True
    return TwoFacetResult(aA, aA_err, beta, beta_err, GAMMA_CENTRES_DEG.copy(), m, Y, fit, ci, notes)


def two_facet_truth(normals, areas, albedos, sig: Signature, used) -> float:
    """Truth body aA in the 2FM's sense: sum_i Y_true,i / sum_i c_i over the 2FM's used points,
    Y_true the projected albedo-area of the bus's Lambertian faces (areas x albedos); for a
    single nadir facet it is exactly its a A."""
    m = np.asarray(used, dtype=bool)
    Y = lambertian_projected_aA(normals, areas, albedos, sig.s_body[m], sig.o_body[m])
    c = np.cos(sig.theta_s[m]) * np.cos(sig.theta_o[m])
    return float(Y.sum() / c.sum())


# --------------------------------------------------------------------------- differential method

SIGNATURE_TYPES = ("single", "double_left", "double_right", "triple")


@dataclass
class BaselineCatalog:
    """Per signature type: points (theta_s, |dPhi|) in degrees with R_abs, and aA_mean (m^2).

    Each object's R_abs is stored normalised to its type's aA_mean,
    R_abs + 2.5 log10(aA_obj / aA_mean) (the brightness it would have at aA_mean), so that the
    catalogue mean at any geometry is that of an aA_mean object; aA_mean is the arithmetic mean of
    the objects' aA. Only |PA| > ``pa_min_deg`` points are stored (the DM's region).
    """

    points: dict                 # type -> (k,2) degrees
    r_abs: dict                  # type -> (k,)
    aA_mean: dict                # type -> m^2
    pa_min_deg: float = 40.0
    _trees: dict = field(default_factory=dict, repr=False)

    @classmethod
    def from_signatures(cls, entries, pa_min_deg: float = 40.0) -> "BaselineCatalog":
        """``entries``: iterable of (Signature, type, aA_m2)."""
        by = {}
        for sig, typ, aA in entries:
            if typ not in SIGNATURE_TYPES:
                raise InputError(f"unknown signature type {typ!r}; expected one of {SIGNATURE_TYPES}",
                                 field="type")
            by.setdefault(typ, []).append((sig, float(aA)))
        pts, rab, mean = {}, {}, {}
        for typ, lst in by.items():
            am = float(np.mean([a for _, a in lst]))
            P, R = [], []
            for sig, a in lst:
                m = (np.abs(sig.lpa) > pa_min_deg * _D) & np.isfinite(sig.r_abs)
                P.append(np.column_stack([np.degrees(sig.theta_s[m]), np.degrees(sig.dphi[m])]))
                R.append(sig.r_abs[m] + 2.5 * np.log10(a / am))
            pts[typ], rab[typ], mean[typ] = np.vstack(P), np.concatenate(R), am
        return cls(pts, rab, mean, pa_min_deg)

    def tree(self, typ):
        from scipy.spatial import cKDTree
        if typ not in self.points:
            raise InputError(f"the catalogue has no {typ!r} signatures; it has {sorted(self.points)}",
                             field="signature_type")
        t = self._trees.get(typ)
        if t is None:
            t = self._trees[typ] = cKDTree(self.points[typ])
        return t

    @property
    def size(self) -> int:
        return int(sum(len(v) for v in self.r_abs.values()))

    def write(self, path):
        """ECSV (atomic): columns type, theta_s_deg, dphi_deg, r_abs; meta aA_mean, pa_min_deg."""
        from astropy.table import Table
        from lcsim_core.io import write_table
        types = list(self.points)
        t = Table({"type": np.concatenate([[k] * len(self.r_abs[k]) for k in types]),
                   "theta_s_deg": np.concatenate([self.points[k][:, 0] for k in types]),
                   "dphi_deg": np.concatenate([self.points[k][:, 1] for k in types]),
                   "r_abs": np.concatenate([self.r_abs[k] for k in types])})
        t.meta.update({"aA_mean": {k: float(v) for k, v in self.aA_mean.items()}, "pa_min_deg": self.pa_min_deg,
                       "lcsim": "albedo BaselineCatalog"})
        return write_table(t, path)

    @classmethod
    def read(cls, path) -> "BaselineCatalog":
        from astropy.table import Table
        try:
            t = Table.read(path)
        except Exception as exc:            # unreadable or not a table
            raise InputError(f"cannot read the baseline catalogue: {exc}", source=str(path)) from None
        for c in ("type", "theta_s_deg", "dphi_deg", "r_abs"):
            if c not in t.colnames:
                raise InputError(f"baseline catalogue lacks column {c!r}", source=str(path), field=c)
        am = t.meta.get("aA_mean")
        if not isinstance(am, dict):
            raise InputError("baseline catalogue lacks the aA_mean meta (type -> m^2)", source=str(path),
                             field="aA_mean")
        typ = np.asarray(t["type"]).astype(str)
        pts, rab = {}, {}
        for k in np.unique(typ):
            m = typ == k
            if k not in am:
                raise InputError(f"no aA_mean for type {k!r}", source=str(path), field="aA_mean")
            pts[k] = np.column_stack([np.asarray(t["theta_s_deg"])[m], np.asarray(t["dphi_deg"])[m]]).astype(float)
            rab[k] = np.asarray(t["r_abs"], dtype=float)[m]
        return cls(pts, rab, {k: float(am[k]) for k in pts}, float(t.meta.get("pa_min_deg", 40.0)))


@dataclass
class DifferentialResult:
    aA: float
    aA_err: float
    delta_r: float               # mean R_abs(new) - R_abs(catalogue neighbours)
    delta_r_err: float
    signature_type: str
    type_scatter: dict           # type -> std of dR_i (the type rule's score)
    used: np.ndarray
    delta_r_i: np.ndarray
    catalog_mean_i: np.ndarray
    notes: list = field(default_factory=list)
    method: str = "dm"


def _dm_offsets(sig, catalog, typ, k, max_dist_deg, m):
    q = np.column_stack([np.degrees(sig.theta_s[m]), np.degrees(sig.dphi[m])])
    d, ix = catalog.tree(typ).query(q, k=k)
    ok = d[:, -1] <= max_dist_deg
    mean_cat = catalog.r_abs[typ][ix].mean(axis=1)
    return sig.r_abs[m] - mean_cat, mean_cat, ok


_SYNTH_CATALOG = {}


def synthetic_catalog(n_points: int = 1200) -> BaselineCatalog:
    """A baseline catalogue of simulated objects (:func:`geo_satellite`, 2 % noise): each of the four
    types (single; double_left: an antenna tilted -35 deg, the east/leading side; double_right: +35;
    triple: both) observed on four nights (Sun -15..15 deg from the orbit plane, stations at 20-45 deg
    latitude, -20..20 deg from the sub-satellite longitude); per object aA = its bus truth in the 2FM
    sense over the |PA| > 40 deg points. Built once per process."""
    if n_points in _SYNTH_CATALOG:
        return _SYNTH_CATALOG[n_points]
    rng = np.random.default_rng(2026)
    nights = [(-15.0, 35.0, 0.0), (-5.0, 45.0, 20.0), (6.0, 20.0, -20.0), (15.0, 30.0, 10.0)]
    kinds = {"single": (), "double_left": (-35.0,), "double_right": (35.0,), "triple": (-35.0, 35.0)}
    entries = []
    for k, (dec, lat, dlon) in enumerate(nights):
        sc = geo_scene(n_points, sun_dec_deg=dec, obs_lat_deg=lat, obs_dlon_deg=dlon)
        for typ, ant in kinds.items():
            size = 1.5 + rng.uniform(0.0, 1.5)
            alb = rng.uniform(0.2, 0.4)
            sat = geo_satellite(bus_dims_m=(size, size, 1.2 * size), bus_albedo=alb, antennas=ant,
                                antenna_area_m2=size ** 2)
            sig = simulate_signature(sc, sat, rng=rng, rel_noise=0.02)
            bus = sat.parts[0].shape
            m = np.abs(sig.lpa) > 40 * _D
            entries.append((sig, typ, two_facet_truth(bus.normals, bus.areas, alb, sig, m)))
    cat = _SYNTH_CATALOG[n_points] = BaselineCatalog.from_signatures(entries)
    return cat


def choose_signature_type(sig: Signature, catalog: BaselineCatalog, n_neighbors: int = 25,
                          max_dist_deg: float = 5.0) -> tuple[str, dict]:
    """The type rule: the catalogue type whose offsets dR_i have the smallest standard deviation.

    An object differs from its type's mean object by a constant factor in aA, so with the right
    catalogue the offsets dR_i are the same at every geometry; with the wrong shape they follow
    the shape difference (an antenna shoulder on one side). Returns (type, {type: std})."""
    m = (np.abs(sig.lpa) > catalog.pa_min_deg * _D) & np.isfinite(sig.r_abs)
    score = {}
    for typ in catalog.points:
        dr, _, ok = _dm_offsets(sig, catalog, typ, n_neighbors, max_dist_deg, m)
        score[typ] = float(np.std(dr[ok])) if ok.sum() >= 3 else np.inf
    best = min(score, key=score.get)
    return best, score


def differential(sig: Signature, catalog: BaselineCatalog, signature_type: str | None = None, *,
                 n_neighbors: int = 25, max_dist_deg: float = 5.0, min_points: int = 5) -> DifferentialResult:
    """Differential-method body aA (seed 001 §4, ERRATA): aA = aA_mean,type 10^(-0.4 dR).

    Points with |PA| > the catalogue's ``pa_min_deg`` (40 deg); for each, the mean R_abs of its
    ``n_neighbors`` nearest catalogue points in (theta_s, |dPhi|) (degrees, scipy cKDTree);
    points whose 25th neighbour is farther than ``max_dist_deg`` are outside the catalogue and
    dropped (noted). dR = mean of R_abs,new - catalogue mean; its standard error is the standard
    deviation over sqrt(n). ``signature_type=None`` applies :func:`choose_signature_type`.
    """
    m = (np.abs(sig.lpa) > catalog.pa_min_deg * _D) & np.isfinite(sig.r_abs)
    if m.sum() < min_points:
        raise InputError(f"differential method: {int(m.sum())} points with |PA| > {catalog.pa_min_deg} deg "
                         f"and positive brightness; need >= {min_points}", field="signature")
    notes = []
    if signature_type is None:
        signature_type, score = choose_signature_type(sig, catalog, n_neighbors, max_dist_deg)
        notes.append(f"type chosen by the smallest dR scatter: {signature_type}")
    else:
        score = {}
    dr, mean_cat, ok = _dm_offsets(sig, catalog, signature_type, n_neighbors, max_dist_deg, m)
    if ok.sum() < min_points:
        raise InputError(f"differential method: only {int(ok.sum())} points lie within {max_dist_deg} deg of "
                         f"the {signature_type!r} catalogue", field="signature")
    if (~ok).any():
        notes.append(f"{int((~ok).sum())} point(s) outside the catalogue's coverage dropped")
    d = dr[ok]
    dR = float(d.mean())
    dR_err = float(d.std(ddof=1) / np.sqrt(len(d)))
    aA = catalog.aA_mean[signature_type] * 10.0 ** (-0.4 * dR)
    used = np.zeros(sig.n, dtype=bool)
    used[np.flatnonzero(m)[ok]] = True
    return DifferentialResult(float(aA), float(aA * 0.4 * np.log(10.0) * dR_err), dR, dR_err, signature_type,
                              score, used, d, mean_cat[ok], notes)


# --------------------------------------------------------------------------- solar-panel method

ORBIT_NORMAL_BODY = np.array([0.0, -1.0, 0.0])     # orbital north = -y_b in the nadir frame


def panel_normal(s_body, spo_rad, orbit_normal=ORBIT_NORMAL_BODY):
    """seed 001 eq 19, normalised: N = cos(SPO) s_p + sin(SPO) (Orb x s_p), s_p the unit projection
    of the Sun direction on the orbit plane (the printed N has length |s_p| before normalising)."""
    orb = np.asarray(orbit_normal, dtype=np.float64)
    sp = s_body - (s_body @ orb)[:, None] * orb
    sp /= np.linalg.norm(sp, axis=1, keepdims=True)
    return np.cos(spo_rad) * sp + np.sin(spo_rad) * np.cross(orb, sp)


def off_reflection_angle(s_body, o_body, spo_rad, orbit_normal=ORBIT_NORMAL_BODY):
    """(theta* signed (n,), cos theta_i, cos theta_r): eqs 17-19. P_spec = 2 (s.N) N - s (eq 18),
    theta* = acos(P_spec . o) (eq 17), signed by (P_spec x o) . Orb (which side of the glint)."""
    N = panel_normal(s_body, spo_rad, orbit_normal)
    ci = np.einsum("ij,ij->i", s_body, N)
    cr = np.einsum("ij,ij->i", o_body, N)
    P = 2.0 * ci[:, None] * N - s_body
    ts = np.arccos(np.clip(np.einsum("ij,ij->i", P, o_body), -1.0, 1.0))
    sgn = np.sign(np.cross(P, o_body) @ np.asarray(orbit_normal, dtype=np.float64))
    return np.where(sgn < 0, -ts, ts), ci, cr


@dataclass
class LFMResult:
    ok: bool
    region: np.ndarray        # bool mask over the inputs: the specular region found
    m: float                  # slope of ln Y against cos theta*
    b: float
    P: float                  # exp(m + b): the fitted peak
    sigma: float              # sqrt(4 / m) (ERRATA)
    iterations: int
    cos_edge: float           # smallest cos theta* kept


def linear_fit_method(cos_ts, lnY, tol: float = 0.1, drop_fraction: float = 0.25, min_points: int = 6) -> LFMResult:
    """Seed 001 §6.5 (LFM) with ERRATA slope m = 4/sigma^2.

    ln g = -2 sin^2 theta*/sigma^2 = -2 (1 - c)(1 + c)/sigma^2 ~ -(4/sigma^2)(1 - c) near c = cos theta* = 1,
    so ln Y is a line in c of slope m = 4/sigma^2 and ln P = m + b. Iteration: the line through the
    points of largest and smallest theta*; if any point lies farther than ``tol`` (in ln Y) from it,
    drop the ``drop_fraction`` of the remaining points with the LARGEST theta* (lowest cos: the seed's
    text says "lowest off-reflection angle" but its Fig 9, sweeping in cos theta* from left to
    right, and the physics, a specular region centred on theta* = 0, need the largest) and repeat.
    The final m, b are the ordinary least-squares line over the accepted region (less noise-
    sensitive than the two extreme points, which only decide acceptance).
    """
    c = np.asarray(cos_ts, dtype=np.float64)
    y = np.asarray(lnY, dtype=np.float64)
    ok = np.isfinite(y) & np.isfinite(c)
    idx = np.flatnonzero(ok)[np.argsort(-c[ok])]        # descending cos (ascending theta*)
    keep = len(idx)
    it = 0
    while keep >= min_points:
        it += 1
        sel = idx[:keep]
        c0, c1 = c[sel[0]], c[sel[-1]]
        if c0 - c1 <= 1e-12:
            break
        slope = (y[sel[0]] - y[sel[-1]]) / (c0 - c1)
        line = y[sel[-1]] + slope * (c[sel] - c1)
        if np.max(np.abs(y[sel] - line)) <= tol:
            A = np.column_stack([c[sel], np.ones(len(sel))])
            (mm, bb), *_ = np.linalg.lstsq(A, y[sel], rcond=None)
            region = np.zeros(len(c), dtype=bool)
            region[sel] = True
            good = mm > 0
            return LFMResult(bool(good), region, float(mm), float(bb), float(np.exp(mm + bb)) if good else np.nan,
                             float(np.sqrt(4.0 / mm)) if good else np.nan, it, float(c1))
        keep = int(np.floor(keep * (1.0 - drop_fraction)))
    return LFMResult(False, np.zeros(len(c), dtype=bool), np.nan, np.nan, np.nan, np.nan, it, np.nan)


@dataclass
class SolarPanelResult:
    aA: float                 # SPaA (m^2)
    aA_err: float
    spo_deg: float
    sigma: float
    P: float
    G_norm: float
    theta_i_deg: float
    spo_grid_deg: np.ndarray
    B_grid: np.ndarray        # quadratic B coefficient per SPO guess
    lfm: LFMResult
    theta_star: np.ndarray    # signed, rad, at the found SPO
    lnY: np.ndarray
    notes: list = field(default_factory=list)
    method: str = "sp"


def _sp_lny(sig, spo):
    ts, ci, cr = off_reflection_angle(sig.s_body, sig.o_body, spo)
    with np.errstate(divide="ignore", invalid="ignore"):
        lnY = np.where((ci > 0) & (cr > 0) & (sig.ri > 0), np.log(sig.ri / (ci * cr)), np.nan)
    return ts, ci, lnY


def _quad_B(ts, lnY, region, with_rms=False):
    x, y = ts[region], lnY[region]
    if len(x) < 6:
        return (np.nan, np.inf) if with_rms else np.nan
    sc = max(np.max(np.abs(x)), 1e-9)
    A = np.column_stack([(x / sc) ** 2, x / sc, np.ones(len(x))])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    if with_rms:
        return coef[1] / sc, float(np.sqrt(np.mean((A @ coef - y) ** 2)))
    return coef[1] / sc


def _b_root(sig, region, lo, hi, step):
    """Roots of B(SPO) (deg) over a fixed point set on [lo, hi]: (root, rms of the quadratic) list."""
    from scipy.optimize import brentq

    def fB(spo_deg):
        ts, _, lnY = _sp_lny(sig, spo_deg * _D)
        return _quad_B(ts, lnY, region & np.isfinite(lnY))
    grid = np.arange(lo, hi + 0.5 * step, step)
    Bs = np.array([fB(g) for g in grid])
    out = []
    for k in range(len(grid) - 1):
        if np.isfinite(Bs[k]) and np.isfinite(Bs[k + 1]) and Bs[k] * Bs[k + 1] <= 0:
            r = grid[k] if Bs[k] == 0 else brentq(fB, grid[k], grid[k + 1], xtol=1e-4)
            ts, _, lnY = _sp_lny(sig, r * _D)
            out.append((r, _quad_B(ts, lnY, region & np.isfinite(lnY), with_rms=True)[1]))
    return out, grid, Bs


def solar_panel(sig: Signature, *, E_W_m2: float = SOLAR_CONSTANT_W_M2, spo_range_deg=(-30.0, 30.0),
                spo_step_deg: float = 1.0, tol: float | None = None, min_points: int = 6,
                bright_range: float = 3.0) -> SolarPanelResult:
    """Solar-panel albedo-area (seed 001 §6.6): SPO search, theta*, LFM, SPaA = P / (E G_norm).

    Brightness model: a Sun-tracking panel (eq 19) with the BRDF f = a G_norm g(theta*) (eq 23,
    :class:`lcsim_core.brdf.GaussianPanel`) gives RI = E A f cos(theta_i) cos(theta_r) (radiance
    times projected area; eq 25 drops the two cosines), so the fitted quantity is
    Y = RI / (cos theta_i cos theta_r) = E aA G_norm g = P g and SPaA = P / (E G_norm(theta_i, sigma)),
    with theta_i the median incidence over the specular region. E = the solar irradiance that
    RI is relative to (1361 W/m^2 for the project's simulations).

    SPO search (step 1 of §6.6): over guesses in ``spo_range_deg`` (``spo_step_deg`` apart) a quadratic
    A theta*^2 + B theta* + C in the SIGNED theta* (sign: which side of the glint) is fitted to ln Y,
    and the root of B(SPO) (the two halves of the glint overlay) is refined with brentq. The seed fits
    over each guess's LFM region; but the LFM accepts a region only within a fraction of a degree of
    the true offset (ln g changes by 4 theta*/sigma^2 per radian of shift), so B would be undefined
    almost everywhere. Here the region for the search is fixed: the glint's brightest points, ln RI
    within ``bright_range`` (3, a factor 20) of the maximum; of several roots the one with the
    smallest quadratic residual is kept. Then the LFM at that offset gives the specular region, the
    root is refined once over it, and the final LFM gives m, b: sigma^2 = 4/m (ERRATA), P = e^(m+b).
    ``tol`` (ln Y): the LFM's maximum distance, default max(0.1, 5 x the median relative error of RI
    when errors are given: the two extreme points that define the line are noisy too).
    """
    from lcsim_core.brdf import gaussian_gnorm
    if sig.n < min_points:
        raise InputError(f"solar-panel method: {sig.n} points; need >= {min_points}", field="signature")
    if tol is None:
        tol = 0.1 if sig.ri_err is None else max(0.1, 5.0 * float(np.median(sig.ri_err / np.abs(sig.ri))))
    with np.errstate(divide="ignore", invalid="ignore"):
        lnri = np.where(sig.ri > 0, np.log(sig.ri), np.nan)
    if not np.isfinite(lnri).any():
        raise InputError("solar-panel method: no positive brightness", field="signature")
    bright = np.isfinite(lnri) & (lnri >= np.nanmax(lnri) - bright_range)
    if bright.sum() < min_points:
        raise InputError(f"solar-panel method: only {int(bright.sum())} points within a factor "
                         f"{np.exp(bright_range):.0f} of the peak: no resolved glint", field="signature")
    roots, grid, Bs = _b_root(sig, bright, spo_range_deg[0], spo_range_deg[1], spo_step_deg)
    if not roots:
        raise InputError("solar-panel method: the quadratic B never changes sign for SPO in "
                         f"{tuple(spo_range_deg)} deg: no symmetric glint in this signature", field="signature")
    notes = []
    if len(roots) > 1:
        notes.append(f"{len(roots)} roots of B(SPO); kept the best-fitting quadratic")
    spo = min(roots, key=lambda r: r[1])[0]
    lf = None
    for k in range(3):
        ts, ci, lnY = _sp_lny(sig, spo * _D)
        lf = linear_fit_method(np.cos(ts), lnY, tol * 2 ** k, min_points=min_points)
        if lf.ok:
            if k:
                notes.append(f"LFM tolerance widened to {tol * 2 ** k:.3g}")
            break
    if not lf.ok:
        raise InputError("solar-panel method: no usable glint: the LFM found no linear specular region at the found offset "
                         f"{spo:.2f} deg", field="signature")
    ref, _, _ = _b_root(sig, lf.region, spo - 1.0, spo + 1.0, 0.25)
    if ref:
        spo2 = min(ref, key=lambda r: abs(r[0] - spo))[0]
        ts, ci, lnY = _sp_lny(sig, spo2 * _D)
        lf2 = linear_fit_method(np.cos(ts), lnY, tol, min_points=min_points)
        if lf2.ok:
            spo, lf = spo2, lf2
        else:
            ts, ci, lnY = _sp_lny(sig, spo * _D)
    th_i = float(np.median(np.arccos(np.clip(ci[lf.region], -1, 1))))
    if lf.sigma > GLINT_SIGMA_MAX:
        notes.append(f"lobe width sigma = {lf.sigma:.2f} rad > {GLINT_SIGMA_MAX}: probably not a specular glint")
    G = float(gaussian_gnorm(th_i, lf.sigma)[0])
    aA = lf.P / (E_W_m2 * G)
    # uncertainty of ln P = m + b from the line's residual scatter
    sel = lf.region
    A = np.column_stack([np.cos(ts[sel]), np.ones(sel.sum())])
    r = lnY[sel] - A @ np.array([lf.m, lf.b])
    s2 = float(r @ r) / max(1, sel.sum() - 2)
    cov = s2 * np.linalg.pinv(A.T @ A)
    v = np.array([1.0, 1.0])
    dlnP = float(np.sqrt(v @ cov @ v))
    return SolarPanelResult(float(aA), float(aA * dlnP), float(spo), lf.sigma, lf.P, G, np.degrees(th_i), grid, Bs,
                            lf, ts, lnY, notes)


# --------------------------------------------------------------------------- synthetic GEO scenes

@dataclass
class GeoScene:
    """Geometry of one night of a GEO object (nadir frame): s_body, o_body, range_m, gamma."""

    s_body: np.ndarray
    o_body: np.ndarray
    range_m: np.ndarray
    r_obj_m: np.ndarray
    v_obj_mps: np.ndarray


def geo_scene(n: int = 3000, gamma_deg=(-80.0, 80.0), sun_dec_deg: float = -5.0, obs_lat_deg: float = 33.0,
              obs_dlon_deg: float = 0.0, radius_m: float = 42_164e3) -> GeoScene:
    """A circular equatorial GEO object over one night, seen by a station co-rotating with it.

    Inertial frame: orbit in the X-Y plane, the Sun fixed at (cos d, 0, sin d) x 1 au (d =
    ``sun_dec_deg``, relative to the orbit plane); the object at orbital longitude u = pi + gamma
    (gamma from local midnight); the station at latitude ``obs_lat_deg`` and ``obs_dlon_deg`` east
    of the sub-satellite point, on a sphere of 6378.137 km. Body frame from
    :func:`lcsim_core.attitude.nadir_pointing`. No eclipse test (choose d away from 0 for gamma ~ 0).
    """
    from lcsim_core.constants import AU_M
    g = np.linspace(gamma_deg[0], gamma_deg[1], int(n)) * _D
    u = np.pi + g
    r = radius_m * np.column_stack([np.cos(u), np.sin(u), np.zeros_like(u)])
    vmag = np.sqrt(3.986004418e14 / radius_m)
    v = vmag * np.column_stack([-np.sin(u), np.cos(u), np.zeros_like(u)])
    d = sun_dec_deg * _D
    r_sun = AU_M * np.array([np.cos(d), 0.0, np.sin(d)])[None, :] * np.ones((len(u), 1))
    lat, lon = obs_lat_deg * _D, u + obs_dlon_deg * _D
    r_obs = 6378.137e3 * np.column_stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon),
                                          np.full_like(u, np.sin(lat))])
    s, o, rng = nadir_frame_vectors(r, v, r_sun, r_obs)
    return GeoScene(s, o, rng, r, v)


def geo_satellite(bus_dims_m=(2.0, 2.0, 2.0), bus_albedo: float = 0.3, panel_area_m2: float = 20.0,
                  panel_albedo: float = 0.8, panel_sigma: float = 0.1, spo_deg: float = 0.0,
                  antennas=(), antenna_albedo: float = 0.5, antenna_area_m2: float = 4.0):
    """A test satellite as an :class:`~lcsim_core.shape.Assembly`: a Lambertian box bus, one
    Sun-tracking panel (a thin plate of ``panel_area_m2``, :class:`~lcsim_core.brdf.GaussianPanel`,
    turning about the orbit normal with offset SPO in the sign of eq 19) and optional Lambertian
    flat com antennas, one per tilt angle (deg) in ``antennas``: normal tilted from nadir toward
    +x_b (positive tilt: a shoulder at positive LPA). Parts do not shadow each other in
    :func:`simulate_signature` (convex engine per part)."""
    from lcsim_core.brdf import Material
    from lcsim_core.models import grid_box
    from lcsim_core.shape import Assembly, Part, Shape
    bus = Part("bus", Shape(grid_box(bus_dims_m), [Material("bus", "lambertian", {"C_d": bus_albedo})], name="bus"))
    side = float(np.sqrt(panel_area_m2))
    plate = grid_box((side, side, 0.01))
    pm = Material("panel", "gaussian_panel", {"C_s": panel_albedo, "sigma": panel_sigma})
    # only the +z (cell) face reflects: the rest black
    black = Material("black", "lambertian", {"C_d": 0.0})
    idx = (plate.face_normals[:, 2] < 0.99).astype(int)
    parts = [bus, Part("panel", Shape(plate, [pm, black], material_index=idx, name="panel"),
                       axis=tuple(ORBIT_NORMAL_BODY), tracking="sun", normal=(0.0, 0.0, 1.0),
                       angle_rad=float(np.radians(spo_deg)))]
    for k, tilt in enumerate(antennas):
        sa = float(np.sqrt(antenna_area_m2))
        t = np.radians(tilt)
        dish = grid_box((sa, sa, 0.01))
        ix = (dish.face_normals[:, 2] < 0.99).astype(int)
        am = Material("antenna", "lambertian", {"C_d": antenna_albedo})
        parts.append(Part(f"antenna{k}", Shape(dish, [am, black], material_index=ix, name=f"antenna{k}"),
                          axis=(0.0, 1.0, 0.0), angle_rad=float(t)))
    return Assembly(parts, name="geo_satellite")


def simulate_signature(scene: GeoScene, satellite, rng=None, rel_noise: float = 0.0,
                       E_W_m2: float = SOLAR_CONSTANT_W_M2) -> Signature:
    """RI = E Î (W/sr) of ``satellite`` (Shape or Assembly) over ``scene`` by the convex engine
    (lcsim_core.render.convex_irradiance, parts unshadowed), with Gaussian relative noise."""
    from lcsim_core.render import convex_irradiance
    ri = E_W_m2 * convex_irradiance(satellite, scene.s_body, scene.o_body)
    err = None
    if rel_noise > 0:
        rng = np.random.default_rng(0) if rng is None else rng
        err = rel_noise * ri + 1e-12 * ri.max()
        ri = ri + err * rng.normal(size=ri.shape)
    return Signature(scene.s_body, scene.o_body, ri, scene.range_m, err)


# --------------------------------------------------------------------------- plots

def plot_fit(sig: Signature, result):
    """The signature (R_abs against LPA, or ln Y against theta* for SP) with the fit; a Figure."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 4.5))
    if result.method == "sp":
        ts = np.degrees(result.theta_star)
        ax.plot(ts, result.lnY, ".", ms=2, color="0.6", label="ln(RI / cos th_i cos th_r)")
        r = result.lfm.region
        ax.plot(ts[r], result.lnY[r], ".", ms=3, color="C0", label="LFM specular region")
        x = np.linspace(ts[r].min(), ts[r].max(), 200)
        ax.plot(x, result.lfm.m * np.cos(np.radians(x)) + result.lfm.b, "C3-",
                label=f"fit: sigma={result.sigma:.3f}, SPO={result.spo_deg:.2f} deg")
        ax.set_xlabel("signed off-reflection angle theta* (deg)")
        ax.set_ylabel("ln Y")
        ax.set_title(f"solar panel: SPaA = {result.aA:.3g} +- {result.aA_err:.2g} m^2")
    else:
        pa = np.degrees(sig.lpa)
        ax.plot(pa, sig.r_abs, ".", ms=2, color="0.6", label="signature R_abs")
        u = result.used
        ax.plot(pa[u], sig.r_abs[u], ".", ms=3, color="C0", label="points used")
        if result.method == "2fm":
            fit_ri = result.Y_fit * SOLAR_CONSTANT_W_M2 / np.pi
            with np.errstate(divide="ignore"):
                ax.plot(pa[u], -2.5 * np.log10(fit_ri / R_ABS_RANGE_M ** 2 / VEGA_ZERO_POINT_W_M2), "C3.", ms=2,
                        label="2FM fit")
        else:
            ax.plot(pa[u], result.catalog_mean_i + result.delta_r, "C3.", ms=2,
                    label=f"catalogue mean + dR ({result.signature_type})")
        ax.invert_yaxis()
        ax.set_xlabel("longitudinal phase angle (deg)")
        ax.set_ylabel("R_abs (mag at 36,000 km)")
        ax.set_title(f"{result.method.upper()}: aA = {result.aA:.3g} +- {result.aA_err:.2g} m^2")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
