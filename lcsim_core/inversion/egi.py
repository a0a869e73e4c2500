"""EGI estimation (thesis 2.7.1.1-2.7.1.3): candidate normals, reflection matrix, NNLS, observability.

The discrete Extended Gaussian Image is m unit normals n_i with areas a_i >= 0
(2.111). For a convex object with one BRDF the normalized light curve is
``Î = G a`` (2.114) with ``G_ij = fr (N_j·L_i)+ (N_j·O_i)+`` (2.113; the printed
subscripts are swapped: the face index goes with N, the time index with L and O),
which is :func:`lcsim_core.brdf.reflectance_matrix`. The areas come from the
non-negative least squares problem 2.115 (scipy's Lawson-Hanson NNLS).

Candidate normals: the spherical Fibonacci point set (Keinert et al. 2015):
z_i = 1 - (2i + 1)/m, φ_i = π (3 - √5) i (the golden angle): m nearly uniform
points (equal-area bands in z, by Archimedes) with no pole clustering.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import nnls

from lcsim_core.brdf import reflectance_matrix

__all__ = ["EGI", "fibonacci_sphere", "design_matrix", "fit_egi", "Observability", "observability"]

GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


def fibonacci_sphere(m: int) -> np.ndarray:
    """m nearly uniform unit vectors (spherical Fibonacci lattice), (m, 3)."""
    m = int(m)
    if m < 1:
        raise ValueError("need at least one candidate normal")
    i = np.arange(m, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / m
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = GOLDEN_ANGLE * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


@dataclass
class EGI:
    """A discrete EGI: unit ``normals`` (m, 3) and ``areas`` (m,) >= 0 (albedo-area, m²)."""

    normals: np.ndarray
    areas: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.normals = np.asarray(self.normals, dtype=np.float64).reshape(-1, 3)
        self.areas = np.asarray(self.areas, dtype=np.float64).reshape(-1)

    @property
    def vectors(self) -> np.ndarray:
        """E_i = a_i n_i (2.111), (m, 3)."""
        return self.normals * self.areas[:, None]

    @property
    def closure_sum(self) -> np.ndarray:
        """Σ a_i n_i (2.112): zero for a closed object."""
        return self.vectors.sum(axis=0)

    @property
    def closure_error(self) -> np.ndarray:
        """e_EGI = -Σ a_i n_i (2.125): points towards missing (shadowed) area."""
        return -self.closure_sum

    @property
    def total_area(self) -> float:
        return float(self.areas.sum())

    def __len__(self) -> int:
        return len(self.areas)

    def nonzero(self, rel_tol: float = 1e-9) -> "EGI":
        """The entries with area above ``rel_tol`` × the largest area."""
        if len(self.areas) == 0:
            return EGI(np.zeros((0, 3)), np.zeros(0), dict(self.meta))
        keep = self.areas > rel_tol * max(self.areas.max(), 0.0)
        keep &= self.areas > 0
        return EGI(self.normals[keep], self.areas[keep], dict(self.meta))

    @classmethod
    def from_vectors(cls, E, meta=None) -> "EGI":
        E = np.asarray(E, dtype=np.float64).reshape(-1, 3)
        a = np.linalg.norm(E, axis=1)
        keep = a > 0
        return cls(E[keep] / a[keep, None], a[keep], dict(meta or {}))

    @classmethod
    def from_mesh(cls, mesh) -> "EGI":
        """The EGI of a mesh: face normals and areas (the truth for tests)."""
        return cls(np.asarray(mesh.face_normals), np.asarray(mesh.area_faces))


def design_matrix(normals, data, brdf) -> np.ndarray:
    """G (n, m) for candidate ``normals`` and an :class:`~lcsim_core.inversion.input.InversionData`,
    rows scaled by the data weights (1 when unweighted)."""
    G = reflectance_matrix(normals, data.sun_body, data.obs_body, brdf)
    if data.weights is not None:
        G *= data.weights[:, None]
    return G


def fit_egi(G, ihat, normals, *, closure_weight: float | None = None, weights=None) -> EGI:
    """Areas by NNLS (2.115): min ||Î - G a|| subject to a >= 0.

    ``closure_weight``: append three rows ``w N^T a = 0`` (a closure constraint inside
    the NNLS, heavily weighted for w >> ||G||), the alternative to ERRATA 2.120's
    correction after the fit. ``weights`` (n,): row weights already applied to G;
    applied here to Î.
    """
    y = np.asarray(ihat, dtype=np.float64)
    if weights is not None:
        y = y * weights
    A = G
    if closure_weight:
        w = float(closure_weight) * max(np.abs(G).max(), 1e-300)
        A = np.vstack([G, w * np.asarray(normals).T])
        y = np.concatenate([y, np.zeros(3)])
    a, rnorm = nnls(A, y, maxiter=max(50 * A.shape[1], 1000))
    return EGI(normals, a, {"rnorm": float(rnorm), "closure_weight": closure_weight})


@dataclass
class Observability:
    """How well the light curve constrains the EGI (2.7.1.3).

    ``rank`` and ``condition`` of GᵀG (from the eigenvalues of the smaller Gram matrix;
    cond is infinite when rank-deficient, always so for more candidates than observations), ``unobservable`` the candidate
    normals that are never lit and seen at the same time (an all-zero column of G:
    their area cannot be recovered), ``unobservable_fraction`` their share of the
    sphere (candidates are uniform).
    """

    n_obs: int
    n_normals: int
    rank: int
    condition: float
    unobservable: np.ndarray
    unobservable_normals: np.ndarray

    @property
    def unobservable_fraction(self) -> float:
        return len(self.unobservable) / max(self.n_normals, 1)

    @property
    def full_rank(self) -> bool:
        return self.rank >= self.n_normals

    def as_dict(self) -> dict:
        return {"n_obs": self.n_obs, "n_normals": self.n_normals, "rank_GtG": self.rank,
                "cond_GtG": self.condition, "n_never_lit_and_seen": int(len(self.unobservable)),
                "fraction_never_lit_and_seen": self.unobservable_fraction}


def observability(G, normals, *, col_tol: float = 1e-12, compute_rank: bool = True) -> Observability:
    """Rank and condition of GᵀG and the never lit-and-seen candidates (all-zero columns)."""
    G = np.asarray(G, dtype=np.float64)
    n, m = G.shape
    colmax = np.abs(G).max(axis=0) if n else np.zeros(m)
    scale = colmax.max() if m and colmax.size else 0.0
    dead = np.flatnonzero(colmax <= col_tol * max(scale, 1e-300)) if scale > 0 else np.arange(m)
    if compute_rank and n and m:
        # eigenvalues of the smaller Gram matrix (GGᵀ or GᵀG) = squared singular values of G:
        # a BLAS product and a symmetric eigensolve, several times cheaper than an SVD of G
        from scipy.linalg import eigvalsh
        gram = G @ G.T if m > n else G.T @ G
        lam = np.clip(eigvalsh(gram), 0.0, None)
        tol = lam.max() * max(n, m) * np.finfo(float).eps * 10 if lam.size else 0.0
        rank = int((lam > tol).sum())
        cond = float(lam.max() / lam.min()) if m <= n and rank == m and lam.min() > 0 else float("inf")
    else:
        rank, cond = (0, float("inf")) if not (n and m) else (-1, float("nan"))
    return Observability(n, m, rank, cond, dead, np.asarray(normals)[dead])
