"""Bidirectional reflectance distribution functions, vectorized over times x faces.

Every model is a small class with validated parameters and one method

    ``fr(N (m,3), L (n,3), O (n,3)) -> (n, m)``  in 1/sr,

where ``N`` are the unit face normals (body frame), ``L`` the unit vectors from
the surface to the Sun and ``O`` the unit vectors from the surface to the
observer, one per time.  The cosine factors and the ``N.L > 0``, ``N.O > 0``
masks are *not* applied inside ``fr`` (the light curve engines apply them);
``fr`` is still finite everywhere (denominators are clamped at ``_TINY``), so
``fr * max(N.L, 0) * max(N.O, 0)`` never produces NaN.  ``BRDF.g`` returns that
product directly (fused and faster: the 1/(N.L) of the printed formulas is
cancelled analytically, not numerically) and :func:`reflectance_matrix` builds
the time x face matrix ``G_ij = fr_ij (N_j.L_i)+ (N_j.O_i)+`` of the convex
engine, ``I_hat = G a``.

All isotropic models depend only on ``N.L``, ``N.O`` and ``L.O``:
``R.O = 2 (N.L)(N.O) - L.O`` with ``R = 2 (N.L) N - L`` the mirror direction,
``|L+O| = sqrt(2 + 2 L.O)``, ``N.H = (N.L + N.O)/|L+O|``, ``H.L = H.O = |L+O|/2``.
This is how the (n,m) arrays are formed from two matrix products, without
per-face or per-time Python loops.  Times are processed in blocks of about
``_BLOCK`` elements so that 10^7 time-face pairs need a few MB of temporaries.

Models (thesis eqs 2.19-2.29, seed 002 eqs 6 and 15, fixed per docs/ERRATA.md):

========================  ==========  ===========================================
name                      reciprocal  energy conservation (albedo <= 1)
========================  ==========  ===========================================
lambertian                yes         yes for C_d <= 1 (albedo = C_d exactly)
phong (2.20 as printed)   NO          NO near grazing for small n (1/(N.L))
phong_modified            yes         yes for C_d + C_s <= 1 (Lafortune 1994)
blinn_phong (2.21)        yes         NO near grazing (1/(N.L) after integration)
glossy (2.22 fixed)       NO          NO near grazing (1/(N.L))
cook_torrance (2.23-26)   yes         not guaranteed: C_d + F can exceed 1
oren_nayar (2.27-28)      yes         NO: C_d = 1, sigma ~ 0.3 gives 1.005 at grazing
ashikhmin_shirley (2.29)  yes         yes over the tested grid (C_d, C_s <= 0.7)
lambert_mirror (002 eq 6) NO (in lobe) yes for C_d + C_s <= 1
gaussian_panel (001 21-23) NO         yes for C_d + C_s <= 1 (G_norm by quadrature)
========================  ==========  ===========================================

"NO" in this table is what :func:`check_brdf` measures for the formulas *as
printed*; the tests assert these findings rather than hide them.  Consequence for
the thesis presets (Table 2.1, printed Phong): the solar-panel material (n = 0.26)
has a directional albedo of 0.40 at normal incidence but 6.4 at 89 deg, because the
specular part of G, C_s (n+2)/(2 pi) max(R.O,0)^n (N.O)+, does not fall as the Sun
grazes the face; ``phong_modified`` with the same parameters does not have this.

References: Phong (1975); Lafortune & Willems (1994) for the (n+2)/(2 pi)
normalisation; Cook & Torrance (1982) and Walter et al. (2007) for Beckmann D,
the V-cavity G and the full Fresnel term; Oren & Nayar (1994) qualitative model;
Ashikhmin & Shirley (2000).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import roots_legendre

from .constants import SUN_ANGULAR_RADIUS_RAD
from .errors import InputError

__all__ = [
    "BRDF", "Lambertian", "Phong", "PhongModified", "BlinnPhong", "Glossy", "CookTorrance",
    "OrenNayar", "AshikhminShirley", "LambertMirror", "GaussianPanel", "gaussian_gnorm", "REGISTRY", "get_brdf", "Material",
    "MATERIAL_PRESETS", "get_material", "reflectance_matrix", "reflected_sum",
    "fresnel_dielectric", "fresnel_schlick", "beckmann_d", "BRDFCheck", "check_brdf",
]

_TINY = 1e-12            # clamp for cosine denominators (keeps fr finite at grazing)
#: Faces whose Sun or observer cosine is below this count as unlit / unseen in ``g`` (the
#: engines' G). Printed Phong-type models (2.20, 2.22) keep a finite reflected lobe as N.L -> 0+,
#: so a face exactly at grazing (a Sun-tracking panel's edge, by construction) would shine or not
#: by the sign of a rounding error, flickering the light curve. 1e-9 is far above float64
#: rounding of unit-vector dot products (~1e-16) and moves that discontinuity of the printed
#: models by 2e-4 arcsec; for models whose G vanishes at grazing the change is below 1e-9 of a
#: face's peak G. The float32 shaders (shaders/brdf.glsl) use 1e-5, above their own rounding.
GRAZING_COS = 1e-9
_BLOCK = 1 << 17         # time x face elements processed per block (~1 MB per temporary)
INV_PI = 1.0 / np.pi


# --------------------------------------------------------------------------- helpers

def _as_dirs(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"expected an (k,3) array of unit vectors, got shape {np.shape(x)}",
                         field=name)
    return a


def _unit_dirs(x, name: str) -> np.ndarray:
    """_as_dirs, and every row finite with unit length (within 1e-6)."""
    a = _as_dirs(x, name)
    nrm = np.sqrt(np.einsum("ij,ij->i", a, a))
    bad = ~np.isfinite(nrm) | (np.abs(nrm - 1.0) > 1e-6)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"{int(bad.sum())} rows are not finite unit vectors (first: row {k}, {a[k].tolist()})",
                         field=name)
    return a


def _ipow(x: np.ndarray, n: float) -> np.ndarray:
    """x**n for x >= 0; may overwrite x, use the returned array.  Small integer n uses
    left-to-right binary exponentiation (n = 5: three multiplications), much faster than
    np.power; other n use np.power in place."""
    if n == 1.0:
        return x
    if n == 0.0:
        x[...] = 1.0
        return x
    k = int(n)
    if k == n and 1 < k <= 1024:
        bits = bin(k)[3:]
        r = x * x
        if bits[0] == "1":
            r *= x
        for bit in bits[1:]:
            r *= r
            if bit == "1":
                r *= x
        return r
    return np.power(x, n, out=x)


def fresnel_schlick(c: np.ndarray, f0: float) -> np.ndarray:
    """Schlick's Fresnel approximation F = F0 + (1 - F0)(1 - c)^5 (thesis 2.24), c = H.L."""
    return f0 + (1.0 - f0) * (1.0 - c) ** 5


def fresnel_dielectric(c: np.ndarray, n_index: float) -> np.ndarray:
    """Unpolarised Fresnel reflectance of a dielectric, Cook & Torrance (1982) form.

    ``F = (g-c)^2 / (2 (g+c)^2) * (1 + [c(g+c) - 1]^2 / [c(g-c) + 1]^2)`` with
    ``g^2 = n^2 + c^2 - 1`` and ``c = H.L`` the cosine of the angle of incidence on
    the microfacet (seed 002 eq 15 as corrected in ERRATA).  Total internal
    reflection (g^2 < 0, only for n < 1) returns 1.  At c = 1: ((n-1)/(n+1))^2.
    """
    c = np.asarray(c, dtype=np.float64)
    g2 = n_index * n_index + c * c - 1.0
    tir = g2 < 0.0
    g = np.sqrt(np.maximum(g2, 0.0))
    gm, gp = g - c, g + c
    gp = np.maximum(gp, _TINY)
    f = 0.5 * (gm / gp) ** 2 * (1.0 + ((c * gp - 1.0) / (c * gm + 1.0)) ** 2)
    return np.where(tir, 1.0, f)


def beckmann_d(nh: np.ndarray, alpha: float) -> np.ndarray:
    """Beckmann microfacet distribution, 1/sr (thesis 2.23 with the ERRATA sign).

    ``D = exp(((N.H)^2 - 1) / (alpha^2 (N.H)^2)) / (pi alpha^2 (N.H)^4)`` = exp(-tan^2/alpha^2)
    / (pi alpha^2 cos^4); normalised so that the integral of D (N.H) over the
    hemisphere of H is 1.  Zero for N.H <= 0.
    """
    nh = np.asarray(nh, dtype=np.float64)
    c2 = np.maximum(nh * nh, _TINY)
    a2 = alpha * alpha
    d = np.exp((c2 - 1.0) / (a2 * c2)) / (np.pi * a2 * c2 * c2)
    return np.where(nh > 0.0, d, 0.0)


# --------------------------------------------------------------------------- base class

class BRDF:
    """Base class: subclasses set ``name``, ``_param_spec`` and implement ``_fr``.

    ``_param_spec`` maps parameter name -> (default or None for required, lower, upper,
    description).  Values are validated on construction (InputError names the field).
    Class attributes ``reciprocal`` and ``energy_conserving`` state what the model is
    *as implemented* (see the module table); :func:`check_brdf` verifies them.
    """

    name = "brdf"
    reciprocal = True
    energy_conserving = True
    isotropic = True
    _param_spec: dict[str, tuple[Any, float, float, str]] = {}

    def __init__(self, **params):
        unknown = set(params) - set(self._param_spec)
        if unknown:
            raise InputError(f"unknown parameter(s) {sorted(unknown)} for BRDF '{self.name}'; "
                             f"expected {sorted(self._param_spec)}", field=sorted(unknown)[0])
        vals = {}
        for key, (default, lo, hi, desc) in self._param_spec.items():
            v = params.get(key, default)
            if v is None:
                raise InputError(f"BRDF '{self.name}' needs parameter '{key}' ({desc})", field=key)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise InputError(f"BRDF '{self.name}': '{key}' must be a number, got {v!r}",
                                 field=key) from None
            if not np.isfinite(v) or v < lo or v > hi:
                raise InputError(f"BRDF '{self.name}': '{key}'={v} outside [{lo}, {hi}] ({desc})",
                                 field=key)
            vals[key] = v
        self.params = vals
        self._validate()

    def _validate(self) -> None:
        """Cross-parameter checks (subclasses)."""

    def __getattr__(self, key):
        params = self.__dict__.get("params")
        if params is not None and key in params:
            return params[key]
        raise AttributeError(key)

    def __repr__(self) -> str:
        p = ", ".join(f"{k}={v:g}" for k, v in self.params.items())
        return f"{type(self).__name__}({p})"

    def __eq__(self, other) -> bool:
        return type(self) is type(other) and self.params == other.params

    def __hash__(self) -> int:
        return hash((type(self), tuple(sorted(self.params.items()))))

    # -- public API -----------------------------------------------------------------
    def fr(self, N, L, O, U=None) -> np.ndarray:
        """BRDF values, 1/sr, shape (n, m) for normals N (m,3), Sun L (n,3), observer O (n,3).

        ``U`` (m,3): optional unit tangents for anisotropic models (default: a tangent
        built from N, see :func:`default_tangents`).  Cosine masks are not applied.
        """
        return self._blocked(N, L, O, U, self._fr)

    def g(self, N, L, O, U=None) -> np.ndarray:
        """``fr * max(N.L,0) * max(N.O,0)``, shape (n, m), 1/sr (the convex engine's G)."""
        return self._blocked(N, L, O, U, self._g)

    # -- internals ------------------------------------------------------------------
    def _g(self, nl, no, lo, ctx):
        out = self._fr(nl, no, lo, ctx)
        out *= np.maximum(nl, 0.0)
        out *= np.maximum(no, 0.0)
        return out

    def _fr(self, nl, no, lo, ctx):  # pragma: no cover - abstract
        raise NotImplementedError

    def _blocked(self, N, L, O, U, fn) -> np.ndarray:
        N = _as_dirs(N, "N")
        L = _as_dirs(L, "L")
        O = _as_dirs(O, "O")
        if L.shape != O.shape:
            raise InputError(f"L {L.shape} and O {O.shape} must have the same shape", field="O")
        n, m = L.shape[0], N.shape[0]
        out = np.empty((n, m))
        if n == 0 or m == 0:
            return out
        NT = np.ascontiguousarray(N.T)
        UT = None
        if not self.isotropic:
            Uf = default_tangents(N) if U is None else _as_dirs(U, "U")
            if Uf.shape != N.shape:
                raise InputError(f"U {Uf.shape} must match N {N.shape}", field="U")
            UT = np.ascontiguousarray(Uf.T)
            VT = np.ascontiguousarray(np.cross(N, Uf).T)
        lo_all = np.einsum("ij,ij->i", L, O)
        step = max(1, _BLOCK // m)
        for s in range(0, n, step):
            e = min(n, s + step)
            nl = L[s:e] @ NT
            no = O[s:e] @ NT
            if fn == self._g:
                np.copyto(nl, 0.0, where=(nl > 0.0) & (nl < GRAZING_COS))
                np.copyto(no, 0.0, where=(no > 0.0) & (no < GRAZING_COS))
            ctx = None
            if UT is not None:
                ctx = (L[s:e] @ UT, O[s:e] @ UT, L[s:e] @ VT, O[s:e] @ VT)
            out[s:e] = fn(nl, no, lo_all[s:e, None], ctx)
        return out


def default_tangents(N) -> np.ndarray:
    """Unit tangents U perpendicular to N (m,3): U = normalise(e x N) with e the axis least
    aligned with N (deterministic).  V = N x U completes the right-handed basis."""
    N = _as_dirs(N, "N")
    e = np.zeros_like(N)
    e[np.arange(len(N)), np.argmin(np.abs(N), axis=1)] = 1.0
    u = np.cross(e, N)
    return u / np.linalg.norm(u, axis=1, keepdims=True)


# --------------------------------------------------------------------------- models

class Lambertian(BRDF):
    """Ideal diffuse reflector, fr = C_d / pi (thesis 2.19).  Albedo = C_d at every incidence."""

    name = "lambertian"
    _param_spec = {"C_d": (None, 0.0, 1.0, "diffuse reflectance, albedo")}

    def _fr(self, nl, no, lo, ctx):
        return np.full(nl.shape, self.C_d * INV_PI)

    def _g(self, nl, no, lo, ctx):
        np.maximum(nl, 0.0, out=nl)
        np.maximum(no, 0.0, out=no)
        nl *= no
        nl *= self.C_d * INV_PI
        return nl


class Phong(BRDF):
    """Phong as printed in the thesis (2.20):

    ``fr = C_d/pi + C_s (n+2)/(2 pi) max(R.O, 0)^n / (N.L)``, R = 2 (N.L) N - L.

    The (n+2)/(2 pi) factor normalises the lobe so that at normal incidence
    the integral of (n+2)/(2 pi) (R.O)^n cos(theta_o) over the hemisphere is 1, i.e.
    the specular albedo is C_s.  The 1/(N.L) makes ``fr * N.L`` (the reflected
    radiance per unit irradiance) a lobe that does not fall with incidence; it breaks
    reciprocity, and for small n (a broad lobe) the directional albedo grows like
    1/(N.L) near grazing incidence, exceeding 1 - a property of the printed model that
    :func:`check_brdf` reports.  The thesis light curves use this form, so it is kept;
    ``phong_modified`` is the reciprocal, energy-conserving alternative.
    """

    name = "phong"
    reciprocal = False
    energy_conserving = False
    _param_spec = {
        "C_d": (None, 0.0, 1.0, "diffuse coefficient"),
        "C_s": (None, 0.0, 1.0, "specular coefficient"),
        "n": (None, 0.0, 1e6, "specular exponent"),
    }

    def _spec(self, nl, no, lo, scale=True):
        ro = nl * no
        ro *= 2.0
        ro -= lo
        np.maximum(ro, 0.0, out=ro)
        ro = _ipow(ro, self.n)
        if scale:
            ro *= self.C_s * (self.n + 2.0) / (2.0 * np.pi)
        return ro            # specular fr * N.L (unscaled: max(R.O, 0)^n)

    def _fr(self, nl, no, lo, ctx):
        s = self._spec(nl, no, lo)
        s /= np.maximum(nl, _TINY)
        s += self.C_d * INV_PI
        return s

    def _g(self, nl, no, lo, ctx):
        # G = k (N.O)+ [max(R.O,0)^n 1(N.L > 0) + (C_d / (pi k)) (N.L)+], k = C_s (n+2)/(2 pi)
        k = self.C_s * (self.n + 2.0) / (2.0 * np.pi)
        s = self._spec(nl, no, lo, scale=False)
        np.multiply(s, nl > 0.0, out=s)
        np.maximum(nl, 0.0, out=nl)
        if k > 0.0:
            nl *= self.C_d * INV_PI / k
            s += nl
            np.maximum(no, 0.0, out=no)
            no *= k
        else:
            s = nl
            s *= self.C_d * INV_PI
            np.maximum(no, 0.0, out=no)
        s *= no
        return s


class PhongModified(BRDF):
    """Reciprocal modified Phong (Lafortune & Willems 1994): the thesis form without 1/(N.L).

    ``fr = C_d/pi + C_s (n+2)/(2 pi) max(R.O, 0)^n``; the specular albedo is C_s at normal
    incidence and falls below C_s elsewhere, so C_d + C_s <= 1 conserves energy.
    """

    name = "phong_modified"
    _param_spec = Phong._param_spec

    def _validate(self):
        if self.C_d + self.C_s > 1.0 + 1e-12:
            raise InputError(f"phong_modified: C_d + C_s = {self.C_d + self.C_s} > 1", field="C_s")

    def _fr(self, nl, no, lo, ctx):
        s = Phong._spec(self, nl, no, lo)
        s += self.C_d * INV_PI
        return s


class _HalfVectorBRDF(BRDF):
    """Models of the form ``fr = C_d/pi + S / (4 (N.L)(N.O))``: subclasses give
    ``_spec4(nl, no, lo) -> S`` (the specular fr times 4 (N.L)(N.O)); the fused G follows."""

    def _fr(self, nl, no, lo, ctx):
        s = self._spec4(nl, no, lo)
        s /= 4.0 * np.maximum(nl, _TINY) * np.maximum(no, _TINY)
        s += self.C_d * INV_PI
        return s

    def _g(self, nl, no, lo, ctx):
        s = self._spec4(nl, no, lo)
        s *= 0.25
        np.multiply(s, (nl > 0.0) & (no > 0.0), out=s)
        np.maximum(nl, 0.0, out=nl)
        np.maximum(no, 0.0, out=no)
        nl *= no
        nl *= self.C_d * INV_PI
        s += nl
        return s


class BlinnPhong(_HalfVectorBRDF):
    """Blinn-Phong as printed (thesis 2.21):

    ``fr = C_d/pi + C_s (n+2)/(2 pi) (N.H)^n / (4 (N.L)(N.O))``, H = (L+O)/|L+O|.

    Reciprocal.  The specular albedo tends to C_s at normal incidence for large n, but
    grows like 1/(N.L) near grazing: not energy conserving as printed (reported by
    :func:`check_brdf`).
    """

    name = "blinn_phong"
    energy_conserving = False
    _param_spec = Phong._param_spec

    def _spec4(self, nl, no, lo):      # specular fr * 4 (N.L)(N.O)
        hl = np.sqrt(np.maximum(2.0 + 2.0 * lo, _TINY))
        nh = nl + no
        nh /= hl
        np.maximum(nh, 0.0, out=nh)
        nh = _ipow(nh, self.n)
        nh *= self.C_s * (self.n + 2.0) / (2.0 * np.pi)
        return nh



class Glossy(BRDF):
    """Glossy (Gaussian lobe) model, thesis 2.22 fixed per ERRATA.

    ``fr = C_d/pi + C_s / (2 pi sigma^2 (N.L)) exp(-psi^2 / (2 sigma^2))`` with psi the
    angle between the mirror direction R and O (psi = arccos(R.O)).  The printed
    exponent -(R.O)^2/(2 sigma^2) peaks 90 deg away from the mirror direction; using the
    angle makes the 1/(2 pi sigma^2) normalisation right for small sigma (the integral
    of the Gaussian over solid angle is 2 pi sigma^2).  Like the printed Phong it has a
    1/(N.L): not reciprocal, not energy conserving near grazing.
    """

    name = "glossy"
    reciprocal = False
    energy_conserving = False
    _param_spec = {
        "C_d": (None, 0.0, 1.0, "diffuse coefficient"),
        "C_s": (None, 0.0, 1.0, "specular coefficient"),
        "sigma": (None, 1e-6, np.pi, "lobe width, rad"),
    }

    def _spec(self, nl, no, lo):      # specular fr * N.L
        ro = nl * no
        ro *= 2.0
        ro -= lo
        np.clip(ro, -1.0, 1.0, out=ro)
        psi = np.arccos(ro, out=ro)
        psi *= psi
        psi *= -0.5 / self.sigma ** 2
        np.exp(psi, out=psi)
        psi *= self.C_s / (2.0 * np.pi * self.sigma ** 2)
        return psi

    def _fr(self, nl, no, lo, ctx):
        s = self._spec(nl, no, lo)
        s /= np.maximum(nl, _TINY)
        s += self.C_d * INV_PI
        return s

    def _g(self, nl, no, lo, ctx):
        s = self._spec(nl, no, lo)
        np.multiply(s, nl > 0.0, out=s)
        s += np.maximum(nl, 0.0) * (self.C_d * INV_PI)
        s *= np.maximum(no, 0.0)
        return s


class CookTorrance(_HalfVectorBRDF):
    """Cook-Torrance microfacet model, thesis 2.23-2.26 with the ERRATA Beckmann sign.

    ``fr = C_d/pi + D G F / (4 (N.L)(N.O))``, D = Beckmann(N.H; roughness alpha),
    G = min(1, 2(N.H)(N.O)/(O.H), 2(N.H)(N.L)/(O.H)) (V-cavity), F the Fresnel term at
    c = H.L:

    * ``fresnel="schlick"`` (default, thesis 2.24): F = C_s + (1-C_s)(1-c)^5, C_s = F0.
    * ``fresnel="full"``: the exact unpolarised dielectric Fresnel term (seed 002 eq 15
      as corrected in ERRATA) with refractive index ``refractive_index``; if that is 0
      (default) it is derived from F0 = C_s by n = (1 + sqrt F0)/(1 - sqrt F0) (eq 18).

    Reciprocal.  The specular albedo is <= F <= 1 (microfacet masking), but the thesis
    adds C_d/pi without a (1-F) factor, so C_d + C_s near 1 exceeds 1 near grazing.
    """

    name = "cook_torrance"
    energy_conserving = False
    _param_spec = {
        "C_d": (None, 0.0, 1.0, "diffuse coefficient"),
        "C_s": (None, 0.0, 0.999, "normal-incidence Fresnel reflectance F0"),
        "roughness": (None, 1e-4, 1.0, "Beckmann RMS slope alpha"),
        "refractive_index": (0.0, 0.0, 100.0, "n for fresnel='full' (0: from C_s)"),
    }

    def __init__(self, fresnel: str = "schlick", **params):
        if fresnel not in ("schlick", "full"):
            raise InputError(f"cook_torrance: fresnel must be 'schlick' or 'full', got {fresnel!r}",
                             field="fresnel")
        self.fresnel = fresnel
        super().__init__(**params)
        n_idx = self.params["refractive_index"]
        if fresnel == "full" and n_idx == 0.0:
            sf = np.sqrt(self.params["C_s"])
            n_idx = (1.0 + sf) / (1.0 - sf)
        if fresnel == "full" and n_idx < 1.0:
            raise InputError(f"cook_torrance: refractive_index {n_idx} < 1", field="refractive_index")
        self.n_index = n_idx

    def __repr__(self):
        return super().__repr__()[:-1] + f", fresnel={self.fresnel!r})"

    def __eq__(self, other):
        return super().__eq__(other) and self.fresnel == other.fresnel

    def __hash__(self):
        return hash((super().__hash__(), self.fresnel))

    def _spec4(self, nl, no, lo):     # specular fr * 4 (N.L)(N.O)
        norm = np.sqrt(np.maximum(2.0 + 2.0 * lo, _TINY))
        hl = np.broadcast_to(0.5 * norm, nl.shape)
        nh = (nl + no) / norm
        d = beckmann_d(nh, self.roughness)
        g = np.minimum(1.0, 2.0 * nh * np.minimum(nl, no) / hl)
        np.maximum(g, 0.0, out=g)
        if self.fresnel == "schlick":
            f = fresnel_schlick(hl, self.C_s)
        else:
            f = fresnel_dielectric(hl, self.n_index)
        d *= g
        d *= f
        return d


class OrenNayar(BRDF):
    """Oren-Nayar qualitative rough-diffuse model (thesis 2.27-2.28; Oren & Nayar 1994).

    ``fr = C_d/pi (A + B max(cos(phi_i - phi_o), 0) sin(beta) tan(gamma))`` with
    A = 1 - 0.5 s^2/(s^2 + 0.33), B = 0.45 s^2/(s^2 + 0.09), s = roughness (rad),
    beta = max(theta_i, theta_o), gamma = min.  Using cos(phi_i - phi_o) sin theta_i
    sin theta_o = L.O - (N.L)(N.O), the angular factor is exactly
    ``max(L.O - (N.L)(N.O), 0) / max(N.L, N.O)`` (no trigonometric functions and no 0/0 at
    normal incidence).  Reciprocal; roughness 0 is Lambertian.  The qualitative model is not
    exactly energy conserving: for C_d = 1 and roughness ~ 0.3 the directional albedo
    reaches 1.0054 at 89.9 deg incidence (checked with scipy dblquad); the excess scales
    with C_d, so C_d <= 0.99 keeps it below 1.
    """

    name = "oren_nayar"
    energy_conserving = False
    _param_spec = {
        "C_d": (None, 0.0, 1.0, "diffuse albedo"),
        "roughness": (None, 0.0, np.pi / 2, "facet slope standard deviation sigma, rad"),
    }

    def _fr(self, nl, no, lo, ctx):
        s2 = self.roughness ** 2
        a = 1.0 - 0.5 * s2 / (s2 + 0.33)
        b = 0.45 * s2 / (s2 + 0.09)
        t = -(nl * no)
        t += lo
        np.maximum(t, 0.0, out=t)
        t /= np.maximum(np.maximum(nl, no), _TINY)
        t *= b
        t += a
        t *= self.C_d * INV_PI
        return t


class AshikhminShirley(BRDF):
    """Ashikhmin-Shirley anisotropic Phong (thesis 2.29 = Ashikhmin & Shirley 2000, eqs 4-5).

    ``rho_d = 28 C_d/(23 pi) (1-C_s) (1-(1-N.L/2)^5) (1-(1-N.O/2)^5)``,
    ``rho_s = sqrt((n_u+1)(n_v+1))/(8 pi) (N.H)^e / ((H.L) max(N.L, N.O)) F(H.L)``,
    e = (n_u (H.U)^2 + n_v (H.V)^2)/(1 - (N.H)^2), F Schlick with F0 = C_s.  U, V are
    the face tangents (``fr(..., U=...)``, default :func:`default_tangents`).  Seed 002
    eq 21 is garbled (1/s); the original paper's Schlick form is used.  Reciprocal.
    """

    name = "ashikhmin_shirley"
    _param_spec = {
        "C_d": (None, 0.0, 1.0, "diffuse reflectance R_d"),
        "C_s": (None, 0.0, 1.0, "specular reflectance at normal incidence R_s"),
        "n_u": (None, 0.0, 1e6, "exponent along U"),
        "n_v": (-1.0, -1.0, 1e6, "exponent along V (default: n_u, isotropic)"),
    }

    def _validate(self):
        if self.params["n_v"] < 0.0:
            self.params["n_v"] = self.params["n_u"]
        self.isotropic = self.params["n_u"] == self.params["n_v"]

    def _fr(self, nl, no, lo, ctx):
        nu, nv = self.n_u, self.n_v
        norm = np.sqrt(np.maximum(2.0 + 2.0 * lo, _TINY))
        hl = 0.5 * norm
        nh = (nl + no) / norm
        np.maximum(nh, 0.0, out=nh)
        if ctx is None:
            spec = _ipow(nh.copy(), nu)
        else:
            lu, ou, lv, ov = ctx
            hu2 = ((lu + ou) / norm) ** 2
            hv2 = ((lv + ov) / norm) ** 2
            e = (nu * hu2 + nv * hv2) / np.maximum(hu2 + hv2, _TINY)
            e[hu2 + hv2 <= _TINY] = 0.5 * (nu + nv)
            spec = np.power(nh, e)
        spec *= np.sqrt((nu + 1.0) * (nv + 1.0)) / (8.0 * np.pi)
        spec *= fresnel_schlick(hl, self.C_s)
        spec /= hl * np.maximum(np.maximum(nl, no), _TINY)
        a = 1.0 - (1.0 - 0.5 * np.maximum(nl, 0.0)) ** 5
        a *= 1.0 - (1.0 - 0.5 * np.maximum(no, 0.0)) ** 5
        a *= 28.0 * self.C_d / (23.0 * np.pi) * (1.0 - self.C_s)
        spec += a
        return spec


class LambertMirror(BRDF):
    """Lambertian diffuse + perfect mirror (seed 002 eq 6), with a finite-width mirror lobe.

    Seed 002: ``fr = d rho/pi + s 2 F0 delta(sin^2 th_i - sin^2 th_r) delta(phi_i - phi_r +- pi)``.
    Since d(sin^2 th) dphi = 2 cos th d omega, the mirror term is
    ``s F0 delta_omega(O - R) / (N.O)`` (solid-angle delta at the mirror direction R), so
    its albedo is s F0 (eq 8).  Parameters here: ``C_d = d rho`` and ``C_s = s F0``.

    Finite width: the delta is replaced by a von Mises-Fisher kernel on the sphere,
    ``K(psi) = kappa exp(kappa (cos psi - 1)) / (2 pi (1 - exp(-2 kappa)))`` (exactly
    normalised over the sphere), psi the angle between R and O, with
    kappa = 4 / width^2 so that the mean psi^2 equals that of a uniform disk of angular
    radius ``width_rad``.  The default width is the Sun's angular radius: a flat mirror
    lit by the Sun reflects the solar disk, so this is the physical glint width (limb
    darkening ignored).  ``fr = C_d/pi + C_s K(psi) / (N.O)``, in the engines' G
    ``C_s K(psi) (N.L)``: the glint's power is C_s x the power the facet intercepts, and
    the albedo is exactly C_s (less the lobe mass cut off by the horizon).  This breaks
    reciprocity inside the lobe by a factor (N.L)/(N.O) = 1 + O(width tan theta_i)
    (measured by :func:`check_brdf`: ~0.4 of the peak value at 89 deg incidence); the
    reciprocal variant 1/sqrt((N.L)(N.O)) keeps the albedo only to second order in the
    width.  The GLSL engine (shaders/brdf.glsl) implements this same form.
    Light curves must sample glints finer than ``width_rad`` or they will step over them.
    """

    name = "lambert_mirror"
    reciprocal = False
    _param_spec = {
        "C_d": (None, 0.0, 1.0, "diffuse reflectance d*rho"),
        "C_s": (None, 0.0, 1.0, "mirror reflectance s*F0"),
        "width_rad": (SUN_ANGULAR_RADIUS_RAD, 1e-5, 1.0, "glint angular radius, rad"),
    }

    def _validate(self):
        if self.C_d + self.C_s > 1.0 + 1e-12:
            raise InputError(f"lambert_mirror: C_d + C_s = {self.C_d + self.C_s} > 1", field="C_s")

    def _lobe(self, nl, no, lo):      # C_s K(psi)
        kappa = 4.0 / self.width_rad ** 2
        ro = nl * no
        ro *= 2.0
        ro -= lo
        ro -= 1.0
        ro *= kappa
        np.exp(ro, out=ro)
        ro *= self.C_s * kappa / (2.0 * np.pi * -np.expm1(-2.0 * kappa))
        return ro

    def _fr(self, nl, no, lo, ctx):
        s = self._lobe(nl, no, lo)
        s /= np.maximum(no, _TINY)
        s += self.C_d * INV_PI
        return s

    def _g(self, nl, no, lo, ctx):
        s = self._lobe(nl, no, lo)
        np.multiply(s, no > 0.0, out=s)
        a = np.maximum(nl, 0.0)
        s *= a
        a *= np.maximum(no, 0.0)
        a *= self.C_d * INV_PI
        s += a
        return s


def _gaussian_lobe_integral(mu, sigma: float, n_gl: int = 8, n_phi: int = 256) -> np.ndarray:
    """``H(mu) = integral over the upper hemisphere of g(theta*) cos(theta_r) d omega_r`` (sr).

    ``g = exp(-2 sin^2(theta*)/sigma^2)`` for theta* < 90 deg (seed 001 eq 21; the forward lobe
    about the mirror direction R only), ``mu = cos(theta_i)``. Polar quadrature centred on R:
    psi = theta* on graded intervals of width ~sigma/2 (Gauss-Legendre), phi uniform (trapezoid,
    exact for the periodic integrand), the horizon applied as ``max(cos theta_r, 0)`` with
    ``cos theta_r = cos psi mu + sin psi cos phi sin theta_i``. seed 001 eq 22: G_norm = 1 / H.
    Without the horizon H would be ``mu pi sigma^2 (1 - exp(-2/sigma^2)) / 2`` exactly
    (substitute u = sin^2 psi); the tests compare the two.
    """
    mu = np.clip(np.atleast_1d(np.asarray(mu, dtype=np.float64)), 0.0, 1.0)
    # g < 1e-20 beyond sin(psi) = 4.8 sigma: the quadrature stops there, and where the whole
    # lobe out to psi_max clears the horizon (theta_i + psi_max < 90 deg) H is the closed form
    psi_max = float(np.arcsin(min(1.0, 4.8 * sigma)))
    out = mu * (0.5 * np.pi * sigma ** 2 * -np.expm1(-2.0 / sigma ** 2))
    near = np.nonzero(mu < np.sin(psi_max) + 1e-12)[0]
    if near.size == 0:
        return out
    edges = np.linspace(0.0, psi_max, max(2, int(np.ceil(psi_max / (0.25 * sigma))) + 1))
    x, w = roots_legendre(n_gl)
    a, b = edges[:-1, None], edges[1:, None]
    psi = (0.5 * (b - a) * x + 0.5 * (b + a)).ravel()
    wpsi = (0.5 * (b - a) * w).ravel() * np.sin(psi)
    gpsi = np.exp(-2.0 * np.sin(psi) ** 2 / sigma ** 2) * wpsi
    cphi = np.cos(2.0 * np.pi * (np.arange(n_phi) + 0.5) / n_phi)
    cp, sp = np.cos(psi)[:, None], (np.sin(psi)[:, None] * cphi[None, :])
    for k in near:
        cr = cp * mu[k] + sp * np.sqrt(1.0 - mu[k] * mu[k])
        out[k] = np.sum(gpsi * np.maximum(cr, 0.0).mean(axis=1)) * 2.0 * np.pi
    return out


def gaussian_gnorm(theta_i, sigma: float) -> np.ndarray:
    """seed 001 eq 22: ``G_norm(theta_i, sigma) = 1 / H``, H the hemisphere integral of
    g(theta*) cos(theta_r) (see :func:`_gaussian_lobe_integral`), 1/sr."""
    return 1.0 / _gaussian_lobe_integral(np.cos(np.asarray(theta_i, dtype=np.float64)), float(sigma))


_H_TABLES: dict = {}


class GaussianPanel(BRDF):
    """Gaussian solar-panel lobe of seed 001 eqs 21-23, plus an optional Lambertian part.

    ``fr = C_d/pi + C_s G_norm(theta_i, sigma) g(theta*)`` with ``g = exp(-2 sin^2 theta*/sigma^2)``,
    theta* the off-reflection angle (between the observer and the mirror direction R, eq 10/17),
    and ``G_norm = 1/H(cos theta_i)`` the hemisphere integral of eq 22, so that the directional
    albedo is exactly ``C_d + C_s`` at every incidence (eq 23: f = a G_norm g, a = C_s).
    g is taken as zero for theta* > 90 deg: the printed sin^2 form has a second lobe at the
    anti-mirror direction -R, which lies below the horizon except at grazing incidence.
    H is tabulated once per sigma on 513 values of cos(theta_i) (linear interpolation, relative
    error < 1e-5 where H > 1e-3 H(1)). Not reciprocal (G_norm depends on the incidence only).
    The GLSL version (shaders/brdf.glsl ``gaussian_panel_fr_nl``) uses the closed form of H
    without the horizon, ``cos(theta_i) pi sigma^2 (1 - exp(-2/sigma^2)) / 2`` (equal to the table to
    1e-5 wherever the lobe clears the horizon, cos theta_i > 2.5 sigma), plus the horizon's excess
    near grazing approximated as ``H(0) (1 - cos(theta_i)/(1.5 sigma))^4`` (within 1.2 % of the table
    at every incidence for sigma <= 0.2; the tests check both bands).
    """

    name = "gaussian_panel"
    reciprocal = False
    _param_spec = {
        "C_s": (None, 0.0, 1.0, "specular albedo a of the panel lobe"),
        "sigma": (None, 1e-3, 1.5, "lobe width parameter sigma (rad) of eq 21"),
        "C_d": (0.0, 0.0, 1.0, "Lambertian albedo"),
    }

    def _validate(self):
        if self.C_d + self.C_s > 1.0 + 1e-12:
            raise InputError(f"gaussian_panel: C_d + C_s = {self.C_d + self.C_s} > 1", field="C_s")

    def _h(self, mu):
        tab = _H_TABLES.get(self.sigma)
        if tab is None:
            # nodes dense near grazing where H bends: mu = sin^2-spaced
            x = np.sin(0.5 * np.pi * np.linspace(0.0, 1.0, 513)) ** 2
            tab = _H_TABLES[self.sigma] = (x, _gaussian_lobe_integral(x, self.sigma))
        return np.interp(mu, tab[0], tab[1])

    def _lobe(self, nl, no, lo):      # C_s g(theta*) / H(N.L)
        ro = 2.0 * nl * no - lo
        s2 = 1.0 - ro * ro
        np.maximum(s2, 0.0, out=s2)
        out = np.exp(-2.0 / self.sigma ** 2 * s2)
        out[ro <= 0.0] = 0.0
        out *= self.C_s / self._h(np.clip(nl, 0.0, 1.0))
        return out

    def _fr(self, nl, no, lo, ctx):
        s = self._lobe(nl, no, lo)
        s += self.C_d * INV_PI
        return s

    def _g(self, nl, no, lo, ctx):
        s = self._fr(nl, no, lo, ctx)
        s *= np.maximum(nl, 0.0)
        s *= np.maximum(no, 0.0)
        return s


REGISTRY: dict[str, type[BRDF]] = {c.name: c for c in (
    Lambertian, Phong, PhongModified, BlinnPhong, Glossy, CookTorrance, OrenNayar,
    AshikhminShirley, LambertMirror, GaussianPanel)}


def get_brdf(name: str, **params) -> BRDF:
    """Build a registered BRDF by name (case-insensitive, '-' or ' ' allowed for '_')."""
    key = str(name).strip().lower().replace("-", "_").replace(" ", "_")
    cls = REGISTRY.get(key)
    if cls is None:
        raise InputError(f"unknown BRDF '{name}'; known: {', '.join(sorted(REGISTRY))}",
                         field="brdf")
    return cls(**params)


# --------------------------------------------------------------------------- materials

@dataclass(frozen=True)
class Material:
    """A named surface material: ``Material(name, brdf, params=None)``.

    ``brdf`` is a BRDF instance, or a registry name built with ``params``.
    """

    name: str
    brdf: BRDF | str
    params: dict = field(default=None, compare=False)

    def __post_init__(self):
        if isinstance(self.brdf, str):
            object.__setattr__(self, "brdf", get_brdf(self.brdf, **(self.params or {})))
        elif not isinstance(self.brdf, BRDF):
            raise InputError(f"material '{self.name}': brdf must be a BRDF or a name, "
                             f"got {type(self.brdf).__name__}", field="brdf")
        elif self.params and get_brdf(self.brdf.name, **self.params) != self.brdf:
            raise InputError(f"material '{self.name}': params {self.params} disagree with "
                             f"{self.brdf!r}", field="params")
        object.__setattr__(self, "params", dict(self.brdf.params))


#: Thesis Table 2.1 (Phong C_d, C_s, n).  Solar panel and bus from the thesis' ref [57];
#: MLI and white paint estimated qualitatively by the thesis author.
MATERIAL_PRESETS: dict[str, Material] = {
    "solar_panel": Material("solar_panel", Phong(C_d=0.15, C_s=0.25, n=0.26)),
    "bus": Material("bus", Phong(C_d=0.34, C_s=0.40, n=8.9)),
    "mli": Material("mli", Phong(C_d=0.10, C_s=0.90, n=20.0)),
    "white_paint": Material("white_paint", Phong(C_d=0.90, C_s=0.10, n=1.0)),
}


def get_material(name: str) -> Material:
    """A Table 2.1 preset by name (solar_panel, bus, mli, white_paint)."""
    key = str(name).strip().lower().replace("-", "_").replace(" ", "_")
    if key not in MATERIAL_PRESETS:
        raise InputError(f"unknown material '{name}'; presets: {', '.join(MATERIAL_PRESETS)}",
                         field="material")
    return MATERIAL_PRESETS[key]


# --------------------------------------------------------------------------- engines' helpers

def _groups(brdf_per_face, m: int):
    if isinstance(brdf_per_face, (BRDF, Material)):       # one model for all: no per-face hashing
        b = brdf_per_face.brdf if isinstance(brdf_per_face, Material) else brdf_per_face
        if not isinstance(b, BRDF):
            raise InputError(f"face 0: expected a BRDF or Material, got {type(b).__name__}",
                             field="brdf_per_face")
        return [(b, np.arange(m))] if m else []
    if len(brdf_per_face) != m:
        raise InputError(f"{len(brdf_per_face)} BRDFs for {m} faces", field="brdf_per_face")
    groups: dict[BRDF, list[int]] = {}
    for j, b in enumerate(brdf_per_face):
        b = b.brdf if isinstance(b, Material) else b
        if not isinstance(b, BRDF):
            raise InputError(f"face {j}: expected a BRDF or Material, got {type(b).__name__}",
                             field="brdf_per_face")
        groups.setdefault(b, []).append(j)
    return [(b, np.asarray(ix)) for b, ix in groups.items()]


def reflectance_matrix(N, L, O, brdf_per_face, U=None) -> np.ndarray:
    """``G_ij = fr_ij (N_j.L_i)+ (N_j.O_i)+``, shape (n times, m faces), 1/sr.

    ``brdf_per_face``: one BRDF or Material for all faces, or a sequence of m of them;
    faces are grouped by equal BRDF so each model is evaluated once, vectorized.
    The convex engine's normalized irradiance is ``I_hat = G @ areas`` (m^2/sr per unit
    solar irradiance and observer range, thesis 2.33-2.36).
    """
    N = _as_dirs(N, "N")
    L = _as_dirs(L, "L")
    groups = _groups(brdf_per_face, N.shape[0])
    if len(groups) == 1:                  # one BRDF for every face: no gather, no n x m copy
        return groups[0][0].g(N, L, O, U)
    G = np.empty((L.shape[0], N.shape[0]))
    for b, ix in groups:
        G[:, ix] = b.g(N[ix], L, O, None if U is None else np.asarray(U)[ix])
    return G


def reflected_sum(N, L, O, brdf_per_face, a, U=None) -> np.ndarray:
    """``G @ a`` without storing G: (n,) for weights ``a`` (m,) (face areas, m^2).

    Evaluated in time blocks, so memory stays a few MB for any n x m. N, L and O must be
    finite unit vectors (|v| within 1e-6 of 1; zero, NaN or unnormalised rows would give
    silent garbage) and ``a`` finite: InputError otherwise.
    """
    N = _unit_dirs(N, "N")
    L = _unit_dirs(L, "L")
    O = _unit_dirs(O, "O")
    if L.shape != O.shape:
        raise InputError(f"L {L.shape} and O {O.shape} must have the same shape", field="O")
    a = np.asarray(a, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise InputError("weights (face areas) must be finite", field="a")
    if a.shape != (N.shape[0],):
        raise InputError(f"weights shape {a.shape}, expected ({N.shape[0]},)", field="a")
    groups = _groups(brdf_per_face, N.shape[0])
    out = np.zeros(L.shape[0])
    step = max(1, _BLOCK // max(1, N.shape[0]))      # one cache-sized block per g call
    for s in range(0, L.shape[0], step):
        e = min(L.shape[0], s + step)
        for b, ix in groups:
            out[s:e] += b.g(N[ix], L[s:e], O[s:e], None if U is None else np.asarray(U)[ix]) @ a[ix]
    return out


# --------------------------------------------------------------------------- checker

@dataclass
class BRDFCheck:
    """Result of :func:`check_brdf`.

    ``theta_i`` (rad) incidence angles and ``albedo`` the directional albedo
    (integral of fr cos(theta_o) d omega_o) at each, with ``albedo_err`` an error
    estimate (difference between the quadrature and one at half resolution);
    ``min_fr`` the smallest value seen (positivity), ``finite`` whether all values were
    finite, ``reciprocity_err`` the largest |fr(L,O) - fr(O,L)| / max(fr) over random
    pairs; booleans ``positive``, ``reciprocal``, ``energy_conserving`` with tolerance
    ``tol``.
    """

    brdf: BRDF
    theta_i: np.ndarray
    albedo: np.ndarray
    albedo_err: np.ndarray
    min_fr: float
    finite: bool
    reciprocity_err: float
    tol: float
    positive: bool = False
    reciprocal: bool = False
    energy_conserving: bool = False

    @property
    def max_albedo(self) -> float:
        return float(np.max(self.albedo))

    def __str__(self):
        return (f"{self.brdf!r}: positive={self.positive} (min {self.min_fr:.3g}), "
                f"reciprocal={self.reciprocal} (err {self.reciprocity_err:.2g}), "
                f"energy_conserving={self.energy_conserving} (max albedo {self.max_albedo:.6f} "
                f"+- {np.max(self.albedo_err):.1g} at "
                f"{np.degrees(self.theta_i[np.argmax(self.albedo)]):.1f} deg)")


def _hemisphere_albedo(brdf: BRDF, Lvec: np.ndarray, U, n_gl: int, n_phi: int, w0: float):
    """Albedo for one incidence by polar quadrature centred on the mirror direction R.

    psi in [0, pi] on geometrically graded intervals [0, w0], [w0, 2 w0], ... (n_gl
    Gauss-Legendre nodes each) so lobes down to ~w0 wide are resolved; phi uniform
    (periodic trapezoid).  Directions below the horizon contribute 0 (cos clamp).
    """
    N = np.array([0.0, 0.0, 1.0])
    R = 2.0 * Lvec[2] * N - Lvec
    e1 = np.cross(R, [0.0, 1.0, 0.0] if abs(R[1]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(R, e1)
    edges = [0.0]
    while edges[-1] < np.pi:
        edges.append(min(np.pi, max(w0, 2.0 * edges[-1])))
    # the horizon crosses the psi circles for psi in [pi/2 - theta_i, pi/2 + theta_i]:
    # put edges there so each interval's integrand is smooth in psi
    th = np.arccos(np.clip(Lvec[2], -1.0, 1.0))
    edges = np.unique(np.clip(np.r_[edges, 0.5 * np.pi - th, 0.5 * np.pi + th], 0.0, np.pi))
    x, w = roots_legendre(n_gl)
    a, b = edges[:-1, None], edges[1:, None]
    psi = (0.5 * (b - a) * x + 0.5 * (b + a)).ravel()
    wpsi = (0.5 * (b - a) * w).ravel() * np.sin(psi)
    phi = 2.0 * np.pi * np.arange(n_phi) / n_phi
    sp, cp = np.sin(psi)[:, None], np.cos(psi)[:, None]
    O = (cp[..., None] * R + sp[..., None] * (np.cos(phi)[None, :, None] * e1
                                              + np.sin(phi)[None, :, None] * e2)).reshape(-1, 3)
    Ls = np.broadcast_to(Lvec, O.shape)
    f = brdf.fr(N, Ls, O, U)[:, 0]
    cos_o = np.maximum(O[:, 2], 0.0)
    val = (f * cos_o).reshape(len(psi), n_phi)
    return float(np.sum(wpsi[:, None] * val) * 2.0 * np.pi / n_phi), f


def check_brdf(brdf: BRDF, n_dirs: int = 2000, n_theta: int = 19, n_gl: int = 12,
               n_phi: int = 256, width_min: float = 1e-4, tol: float = 1e-3,
               rng: np.random.Generator | None = None, theta_i=None) -> BRDFCheck:
    """Numerically verify positivity, reciprocity and energy conservation of a BRDF.

    * Energy: the directional albedo ``int fr(L,O) cos(theta_o) d omega_o`` at ``n_theta``
      incidence angles from 0 to 89 deg, or at ``theta_i`` (rad) if given (and 4
      incidence azimuths for anisotropic
      models), by deterministic product quadrature around the mirror direction (see
      ``_hemisphere_albedo``; lobes narrower than ``width_min`` rad are not resolved).
      The error estimate is |Q(n_gl, n_phi) - Q(n_gl/2, n_phi/2)|: conservative for
      the finer rule because the coarse rule converges more slowly on these
      smooth-but-kinked integrands (the tests compare it with scipy dblquad).  Energy
      conserving means albedo - err <= 1 + tol at every angle.
    * Reciprocity and positivity: ``n_dirs`` seeded random pairs (L, O) on the upper
      hemisphere (half uniform, half with O near the mirror direction of L) plus all
      quadrature nodes; reciprocal means
      max |fr(L,O) - fr(O,L)| <= tol * max fr.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    N = np.array([[0.0, 0.0, 1.0]])
    U = np.array([[1.0, 0.0, 0.0]])
    thetas = (np.radians(np.linspace(0.0, 89.0, n_theta)) if theta_i is None
              else np.atleast_1d(np.asarray(theta_i, dtype=np.float64)))
    n_theta = thetas.size
    phis_i = [0.0] if brdf.isotropic else list(np.radians([0.0, 30.0, 60.0, 90.0]))
    alb = np.zeros(n_theta)
    err = np.zeros(n_theta)
    min_fr, finite = np.inf, True
    for k, th in enumerate(thetas):
        for ph in phis_i:
            Lv = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
            q1, f = _hemisphere_albedo(brdf, Lv, U, n_gl, n_phi, width_min)
            q0, _ = _hemisphere_albedo(brdf, Lv, U, max(2, n_gl // 2), max(8, n_phi // 2), width_min)
            if q1 > alb[k]:
                alb[k] = q1
                err[k] = abs(q1 - q0)
            min_fr = min(min_fr, float(np.min(f)))
            finite &= bool(np.all(np.isfinite(f)))

    def hemi(k):
        z = rng.uniform(0.0, 1.0, k)
        p = rng.uniform(0.0, 2.0 * np.pi, k)
        s = np.sqrt(1.0 - z * z)
        return np.column_stack([s * np.cos(p), s * np.sin(p), z])

    # half the pairs uniform, half with O scattered about the mirror direction at widths
    # log-uniform in [width_min, 1] rad (so that narrow specular lobes are probed too)
    La, Oa = hemi(n_dirs), hemi(n_dirs)
    k = n_dirs // 2
    Rm = 2.0 * La[:k, 2:3] * N - La[:k]
    eps = np.exp(rng.uniform(np.log(width_min), 0.0, (k, 1)))
    Ok = Rm + eps * rng.normal(size=(k, 3))
    Ok[:, 2] = np.abs(Ok[:, 2])
    Oa[:k] = Ok / np.linalg.norm(Ok, axis=1, keepdims=True)
    f_lo = brdf.fr(N, La, Oa, U)[:, 0]
    f_ol = brdf.fr(N, Oa, La, U)[:, 0]
    scale = max(float(np.max(np.abs(f_lo))), 1e-300)
    rec = float(np.max(np.abs(f_lo - f_ol))) / scale
    min_fr = min(min_fr, float(np.min(f_lo)), float(np.min(f_ol)))
    finite &= bool(np.all(np.isfinite(f_lo)) and np.all(np.isfinite(f_ol)))
    rep = BRDFCheck(brdf, thetas, alb, err, min_fr, finite, rec, tol)
    rep.positive = finite and min_fr >= 0.0
    rep.reciprocal = rec <= tol
    rep.energy_conserving = bool(np.all(alb - err <= 1.0 + tol))
    return rep
