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
from scipy.linalg import lapack
from scipy.optimize import nnls

from lcsim_core.brdf import reflectance_matrix

__all__ = ["EGI", "fibonacci_sphere", "design_matrix", "fit_egi", "nnls_gram", "Observability", "observability",
           "one_blas_thread"]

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

    def nonzero_index(self, rel_tol: float = 1e-9) -> np.ndarray:
        """Indices of the entries with area above ``rel_tol`` × the largest area (and > 0)."""
        if len(self.areas) == 0:
            return np.zeros(0, dtype=np.intp)
        keep = self.areas > rel_tol * max(self.areas.max(), 0.0)
        keep &= self.areas > 0
        return np.flatnonzero(keep)

    def nonzero(self, rel_tol: float = 1e-9) -> "EGI":
        """The entries with area above ``rel_tol`` × the largest area."""
        keep = self.nonzero_index(rel_tol)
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


#: the normal-equations solver holds an m × m Gram matrix: above this many candidates scipy's NNLS
#: (which works on G itself) is used instead (5,000 candidates: 200 MB)
GRAM_MAX_CANDIDATES = 6000

_potrf, _trtrs, _geqrf = lapack.dpotrf, lapack.dtrtrs, lapack.dgeqrf


_BLAS_CONTROLLER: list = []


def one_blas_thread():
    """A context with one BLAS/LAPACK thread (threadpoolctl), for loops of small LAPACK calls: a
    threaded OpenBLAS Cholesky of a 130 × 130 block took 8.6 ms on the shared 2-core machine against
    0.14 ms on one thread (its threads spin-wait for a busy core). Large products stay threaded.
    One ThreadpoolController is kept: ``threadpool_limits()`` alone scans the loaded libraries
    on every call (5 ms each, 19 calls per inversion)."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:                      # optional at run time: only slower without it
        import contextlib
        return contextlib.nullcontext()
    if not _BLAS_CONTROLLER:
        _BLAS_CONTROLLER.append(ThreadpoolController())
    return _BLAS_CONTROLLER[0].limit(limits=1, user_api="blas")


def nnls_gram(AtA, Atb, *, x0=None, maxiter: int | None = None, tol: float | None = None, U=None):
    """min ||A x − b|| subject to x >= 0 from the normal equations AᵀA and Aᵀb: (x, iterations);
    see :func:`_nnls_gram` (run with one BLAS thread: hundreds of small Cholesky solves)."""
    with one_blas_thread():
        return _nnls_gram(AtA, Atb, x0=x0, maxiter=maxiter, tol=tol, U=U)


def _nnls_gram(AtA, Atb, *, x0=None, maxiter: int | None = None, tol: float | None = None, U=None):
    """min ||A x − b|| subject to x >= 0 from the normal equations AᵀA and Aᵀb: (x, iterations).

    Lawson & Hanson's active-set algorithm in Bro & de Jong's form (J. Chemometrics 11, 393,
    1997): the index of the largest gradient w = Aᵀb − AᵀA x enters the passive set P, x_P
    solves the normal equations on P, and an interpolation step drops any index that would turn
    negative. ``x0``: warm start (its positive entries are the first passive set; infeasible
    ones are dropped until the passive solution is positive). ``tol``: stop when no gradient
    outside P exceeds it (default 10 ε m max|Aᵀb|, scale free).

    The passive block's Cholesky factor R (RᵀR = AᵀA on P) is updated, not recomputed, at every
    step (the updating of Lawson & Hanson's ch. 24 and Björck's Numerical Methods for Least
    Squares Problems, 5.2): an index that enters adds a column (one triangular solve, O(p²));
    indices that leave are deleted by re-triangularising the kept columns behind the first of
    them (a QR of that trailing block); where the block turns numerically singular the solve
    falls back to least squares and the factor is rebuilt from scratch afterwards. The passive
    solution squares cond(A_P); callers refine the final P by least squares on A
    (:func:`fit_egi` does). The rows of AᵀA on P are kept in a contiguous block (a leaving
    index's row is overwritten by the last one), so the gradient is one p × m matrix-vector
    product. ``U`` (m, k): the normal matrix is AtA + U Uᵀ (closure rows appended to A: a
    rank-k term applied to the rows as they are copied, never forming a second m × m matrix).
    """
    AtA = np.ascontiguousarray(AtA, dtype=np.float64)
    Atb = np.asarray(Atb, dtype=np.float64).reshape(-1)
    m = len(Atb)
    if tol is None:
        tol = 10.0 * np.finfo(float).eps * m * max(float(np.abs(Atb).max()) if m else 0.0, 1e-300)
    maxiter = int(maxiter) if maxiter else 3 * m
    cap = max(1, min(m, 128))
    # slot k < p holds one index of P: its row of the normal matrix, the index, its x;
    # ps[i] is the slot at position i of the factor order, and R[:p, :p] the upper factor
    # (zero below the diagonal: the deletion's QR reads whole columns)
    rows = np.empty((cap, m))
    col = np.empty(cap, dtype=np.intp)
    xs = np.zeros(cap)
    ps = np.empty(cap, dtype=np.intp)
    R = np.zeros((cap, cap), order="F")        # Fortran order: R[:, :p] goes to LAPACK uncopied
    upper = np.triu(np.ones((cap, cap)))
    st = {"p": 0, "valid": True}              # valid: R factors the passive block

    def gather():
        sl = ps[:st["p"]]
        return rows[np.ix_(sl, col[sl])]

    def rebuild():
        p = st["p"]
        c, info = _potrf(gather(), lower=False, clean=True, overwrite_a=True) if p else (None, 0)
        st["valid"] = info == 0
        if p and info == 0:
            R[:p, :p] = c

    def add(j, factor=True):
        """j joins P, last in the factor order."""
        nonlocal rows, col, xs, ps, R, cap, upper
        p = st["p"]
        if p == cap:
            cap = min(m, 2 * cap)
            rows = np.concatenate([rows, np.empty((cap - p, m))])
            col, xs, ps = (np.concatenate([a, np.zeros(cap - p, dtype=a.dtype)]) for a in (col, xs, ps))
            R2 = np.zeros((cap, cap), order="F")
            R2[:p, :p] = R
            R = R2
            upper = np.triu(np.ones((cap, cap)))
        rows[p] = AtA[j] if U is None else AtA[j] + U @ U[j]
        col[p] = j
        xs[p] = 0.0
        ps[p] = p
        st["p"] = p + 1
        if not (factor and st["valid"]):
            return
        d = rows[p, j]
        if p:
            r, info = _trtrs(R[:, :p], rows[p, col[ps[:p]]], lower=0, trans=1)   # Rᵀ r = AᵀA[P, j]
            dd = d - float(r @ r)
        else:
            info, dd = 0, d
        if info == 0 and dd > 0.0:
            if p:
                R[:p, p] = r
            R[p, :p] = 0.0
            R[p, p] = np.sqrt(dd)
        else:
            st["valid"] = False               # singular: least squares now, a fresh factor later

    def remove(pos):
        """Drop the factor-order positions where ``pos`` (bool, p) is set."""
        p = st["p"]
        keep = ~pos
        q = int(keep.sum())
        if st["valid"]:
            k0 = int(np.argmax(pos))
            after = np.flatnonzero(keep[k0:]) + k0   # kept positions behind the first dropped one
            t = len(after)
            if t:
                qr, _, _, info = _geqrf(R[k0:p, after])
                R[:k0, k0:k0 + t] = R[:k0, after]
                T = qr[:t]
                T *= upper[:t, :t]             # geqrf leaves its reflectors below the diagonal
                R[k0:k0 + t, k0:k0 + t] = T
                if info != 0 or not np.all(np.diagonal(T) != 0.0):
                    st["valid"] = False
        kept = ps[:p][keep]
        dead = ps[:p][pos]
        # refill the slots below q left by the dropped indices with the kept slots above q
        holes = np.sort(dead[dead < q])
        movers = np.sort(kept[kept >= q])
        if len(holes):
            rows[holes] = rows[movers]
            col[holes] = col[movers]
            xs[holes] = xs[movers]
            where = np.arange(p)
            where[movers] = holes
            kept = where[kept]
        ps[:q] = kept
        xs[q:p] = 0.0
        st["p"] = q

    def solve():
        """x on P (factor order)."""
        p = st["p"]
        if p == 0:
            return np.zeros(0)
        rhs = Atb[col[ps[:p]]]
        if not st["valid"]:
            rebuild()
        if st["valid"]:
            # RᵀR x = rhs by two triangular solves on R's leading p columns (leading dimension cap)
            y, info = _trtrs(R[:, :p], rhs, lower=0, trans=1)
            if info == 0:
                x, info = _trtrs(R[:, :p], y, lower=0, trans=0, overwrite_b=1)
                if info == 0:
                    return x
        return np.linalg.lstsq(gather(), rhs, rcond=None)[0]

    if x0 is not None:
        for j in np.flatnonzero(np.asarray(x0, dtype=np.float64).reshape(-1) > 0):
            add(j, factor=False)
        rebuild()
        while True:                            # a feasible start: drop indices until x_P > 0
            s = solve()
            if np.all(s > 0):
                xs[ps[:st["p"]]] = s
                break
            remove(s <= 0)
    it = 0
    while it < maxiter:
        p = st["p"]
        w = Atb - xs[:p] @ rows[:p] if p else Atb.copy()
        w[col[:p]] = -np.inf
        j = int(np.argmax(w))
        if not w[j] > tol:
            break
        it += 1
        add(j)
        while True:                            # inner loop: keep the passive solution feasible
            s = solve()
            sl = ps[:st["p"]]
            bad = s <= 0
            if not bad.any():
                xs[sl] = s
                break
            x = xs[sl]
            alpha = float(np.min(x[bad] / (x[bad] - s[bad])))
            x = x + alpha * (s - x)
            # the index (or indices) that reached zero leave P (rounding: relative to the largest)
            drop = x <= 1e-14 * max(float(np.abs(x).max()), 1e-300)
            x[drop] = 0.0
            xs[sl] = x
            remove(drop)
    x = np.zeros(m)
    p = st["p"]
    x[col[:p]] = xs[:p]
    return x, it


def normal_equations(G, normals=None, closure_weight=None, gram=None):
    """(AᵀA, max|G|) for A = G, or G with the closure rows ``w Nᵀ`` appended (a rank-3 update of
    GᵀG, so one Gram serves both closure forms); ``gram``: GᵀG if already formed."""
    GtG = G.T @ G if gram is None else gram
    gmax = float(np.abs(G).max()) if G.size else 0.0
    if not closure_weight:
        return GtG, gmax
    w = float(closure_weight) * max(gmax, 1e-300)
    N = np.asarray(normals, dtype=np.float64)
    return GtG + (w * w) * (N @ N.T), gmax


def fit_egi(G, ihat, normals, *, closure_weight: float | None = None, weights=None, solver: str = "auto",
            gram=None, x0=None) -> EGI:
    """Areas by NNLS (2.115): min ||Î - G a|| subject to a >= 0.

    ``closure_weight``: append three rows ``w N^T a = 0`` (a closure constraint inside
    the NNLS, heavily weighted for w >> ||G||), the alternative to ERRATA 2.120's
    correction after the fit. ``weights`` (n,): row weights already applied to G;
    applied here to Î. ``solver``: "scipy" (Lawson-Hanson on A), "gram" (:func:`nnls_gram`
    on the normal equations, then x_P refitted by least squares on A for accuracy) or
    "auto" (gram up to :data:`GRAM_MAX_CANDIDATES`); ``gram``: GᵀG already formed (shared by
    callers that fit the same G twice); ``x0``: a warm start for the gram solver.
    """
    y = np.asarray(ihat, dtype=np.float64)
    if weights is not None:
        y = y * weights
    G = np.asarray(G, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    m = G.shape[1]
    if solver == "auto":
        solver = "gram" if m <= GRAM_MAX_CANDIDATES else "scipy"
    if solver not in ("gram", "scipy"):
        raise ValueError(f"solver {solver!r}: expected 'auto', 'gram' or 'scipy'")
    # max|G| without an n x m temporary (the same number as np.abs(G).max())
    gmax = max(float(G.max()), -float(G.min())) if G.size else 0.0
    w = float(closure_weight) * max(gmax, 1e-300) if closure_weight else None
    yA = y if w is None else np.concatenate([y, np.zeros(3)])

    def columns(ix):
        """A's columns ix: G's, with the closure rows w Nᵀ below when they are used."""
        return G[:, ix] if w is None else np.vstack([G[:, ix], w * normals[ix].T])

    if solver == "scipy":
        A = G if w is None else np.vstack([G, w * normals.T])
        a, rnorm = nnls(A, yA, maxiter=max(50 * A.shape[1], 1000))
        return EGI(normals, a, {"rnorm": float(rnorm), "closure_weight": closure_weight, "solver": "scipy"})
    GtG = G.T @ G if gram is None else gram
    # closure rows w Nᵀ: AᵀA = GᵀG + (wN)(wN)ᵀ, passed as the low-rank term; their right-hand side is 0
    U = None if w is None else w * normals
    Atb = G.T @ y
    with one_blas_thread():
        a, it = nnls_gram(GtG, Atb, x0=x0, U=U)
        idx = np.flatnonzero(a > 0)
        Ap = columns(idx)
        if len(idx):
            # refine x_P by least squares on A itself (the normal equations square its condition)
            xp = np.linalg.lstsq(Ap, yA, rcond=None)[0]
            if np.all(xp > 0) and (np.linalg.norm(Ap @ xp - yA) <= np.linalg.norm(Ap @ a[idx] - yA)):
                a[idx] = xp
    rnorm = float(np.linalg.norm(Ap @ a[idx] - yA))         # a is 0 off idx
    return EGI(normals, a, {"rnorm": rnorm, "closure_weight": closure_weight, "solver": "gram",
                            "nnls_iterations": int(it)})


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


def observability(G, normals, *, col_tol: float = 1e-12, compute_rank: bool = True, gram=None) -> Observability:
    """Rank and condition of GᵀG and the never lit-and-seen candidates (all-zero columns).

    ``gram``: GᵀG (tall G) or GGᵀ (wide G), the smaller Gram matrix, if already formed."""
    G = np.asarray(G, dtype=np.float64)
    n, m = G.shape
    colmax = np.abs(G).max(axis=0) if n else np.zeros(m)
    scale = colmax.max() if m and colmax.size else 0.0
    dead = np.flatnonzero(colmax <= col_tol * max(scale, 1e-300)) if scale > 0 else np.arange(m)
    if compute_rank and n and m:
        # eigenvalues of the smaller Gram matrix (GGᵀ or GᵀG) = squared singular values of G:
        # a BLAS product and a symmetric eigensolve, several times cheaper than an SVD of G
        from scipy.linalg import eigvalsh
        if gram is None or np.shape(gram) != ((n, n) if m > n else (m, m)):
            gram = G @ G.T if m > n else G.T @ G
        with one_blas_thread():         # a threaded eigh is up to 30x slower on a busy machine
            lam = np.clip(eigvalsh(gram), 0.0, None)
        tol = lam.max() * max(n, m) * np.finfo(float).eps * 10 if lam.size else 0.0
        rank = int((lam > tol).sum())
        cond = float(lam.max() / lam.min()) if m <= n and rank == m and lam.min() > 0 else float("inf")
    else:
        rank, cond = (0, float("inf")) if not (n and m) else (-1, float("nan"))
    return Observability(n, m, rank, cond, dead, np.asarray(normals)[dead])
