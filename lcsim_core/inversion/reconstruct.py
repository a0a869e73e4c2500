"""Convex reconstruction from a closed EGI: Little's support optimisation and the dual transform.

**Dual transform** (thesis 2.121-2.123, derived here because the printed forms disagree).
A convex polytope with outward unit face normals n_i and supports h_i > 0 (origin
inside) is P = {x : n_i·x <= h_i}. A vertex v lies on (at least) three face planes,
n_i·v = h_i, i.e. (n_i/h_i)·v = 1. So with the dual points d_i = n_i/h_i (2.122 read as
E_i/(|E_i| h_i)) the vertex solves the 3×3 system with the dual points as ROWS,

    [d_i; d_j; d_k] v = [1, 1, 1]ᵀ,

not 2.123's matrix of columns nor 2.121's "+1" (that is the plane A x + B y + C z = 1
written with the sign of the dual). The triples (i, j, k) are the facets of the convex
hull of the dual points (polar duality: a dual point inside that hull is a redundant
plane, a face of zero area). Qhull returns each dual facet as a plane
``a·d + b = 0`` through its three points; the same vertex is ``v = -a/b`` (rows·v = 1
holds because every facet point satisfies a·d = -b). The primal convex hull of the
vertices then gives the faces (triangulated).

**Support optimisation** (Little 1983; thesis 2.124): minimise Σ a_i h_i over h subject
to V(h) = 1, with a the target (EGI) areas. By Minkowski's first inequality the optimum
is the polytope whose face areas are proportional to a; ∂V/∂h_i = A_i(h), the face area
of the current polytope, which is the constraint's exact gradient. Solved with scipy's
trust-region ``trust-constr`` (thesis: trust-region methods), h₀ = 1, at most 100
iterations (see :func:`optimize_supports` for the two forms); then scaled so the total area equals Σ a (the albedo-area) and centred on
its centroid (the translation is not observable).
"""
from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.optimize import Bounds, NonlinearConstraint, minimize
from scipy.spatial import ConvexHull, QhullError

from lcsim_core.errors import LcsimError
from lcsim_core.inversion.egi import EGI

__all__ = ["ReconstructionError", "Polytope", "dual_vertices", "polytope", "polytope_measures", "SupportResult",
           "optimize_supports", "reconstruct"]


class ReconstructionError(LcsimError):
    """The EGI does not define a bounded convex polytope (too few or coplanar normals, not closed)."""


def _dual_hull(n: np.ndarray, h: np.ndarray):
    """Dual hull of {x : n_i·x <= h_i} (dual points n_i / h_i) and its primal vertices (one per dual
    facet); the checks of :func:`dual_vertices`."""
    if len(n) < 4:
        raise ReconstructionError(f"{len(n)} face normals cannot bound a polytope (need >= 4)")
    if np.any(~np.isfinite(h)) or np.any(h <= 0):
        raise ReconstructionError("supports must be finite and > 0 (origin inside the polytope)")
    d = n / h[:, None]
    try:
        hull = ConvexHull(d)
    except QhullError as exc:
        raise ReconstructionError(f"the face normals are (nearly) coplanar: {str(exc).splitlines()[0]}") from None
    a, b = hull.equations[:, :3], hull.equations[:, 3]
    # origin strictly inside the dual hull <=> the primal is bounded
    if np.any(b >= -1e-12 * np.abs(d).max()):
        raise ReconstructionError("the EGI normals lie in a closed hemisphere: the polytope is unbounded "
                                  "(EGI not closed?)")
    return hull, -a / b[:, None]


def dual_vertices(normals, h) -> tuple[np.ndarray, np.ndarray]:
    """Vertices of {x : n_i·x <= h_i} by the dual transform; also the dual facets (k, 3) they came from.

    Raises :class:`ReconstructionError` if the origin is not strictly inside (h <= 0)
    or the normals do not bound a polytope (dual hull does not contain the origin).
    """
    hull, v = _dual_hull(np.asarray(normals, dtype=np.float64), np.asarray(h, dtype=np.float64))
    return v, hull.simplices


def chebyshev_centre(normals, h) -> np.ndarray:
    """Centre of the largest ball inside {n_i·x <= h_i} (linear programme); error if it is empty."""
    from scipy.optimize import linprog
    n = np.asarray(normals, dtype=np.float64)
    A = np.column_stack([n, np.linalg.norm(n, axis=1)])
    res = linprog(c=[0, 0, 0, -1.0], A_ub=A, b_ub=np.asarray(h, dtype=np.float64),
                  bounds=[(None, None)] * 3 + [(0, None)], method="highs")
    if not res.success or res.x[3] <= 1e-12 * max(np.abs(h).max(), 1e-300):
        raise ReconstructionError("the supports give an empty polytope")
    return res.x[:3]


@dataclass
class Polytope:
    vertices: np.ndarray          # (k, 3) unique vertices
    faces: np.ndarray             # (t, 3) triangles (outward winding)
    face_plane: np.ndarray        # (t,) index of the plane each triangle lies in
    plane_areas: np.ndarray       # (m,) area of each face plane (0: redundant)
    volume: float
    edges: np.ndarray = None      # (e, 2) plane pairs sharing an edge
    edge_length: np.ndarray = None

    def volume_hessian(self, normals) -> np.ndarray:
        """∂²V/∂h_i∂h_j = ∂A_i/∂h_j: ℓ_ij / sin θ_ij for adjacent faces, -Σ_j ℓ_ij cot θ_ij on the diagonal.

        (Face i's polygon has in-plane edge supports s_ij = (h_j - h_i cos θ_ij)/sin θ_ij and area
        ½ Σ_j ℓ_ij s_ij, with ∂A_i/∂s_ij = ℓ_ij.)
        """
        n = np.asarray(normals)
        m = len(n)
        H = np.zeros((m, m))
        if self.edges is None or len(self.edges) == 0:
            return H
        i, j = self.edges[:, 0], self.edges[:, 1]
        c = np.clip(np.einsum("ij,ij->i", n[i], n[j]), -1.0, 1.0)
        sn = np.sqrt(np.maximum(1.0 - c * c, 1e-24))
        off = self.edge_length / sn
        np.add.at(H, (i, j), off)
        np.add.at(H, (j, i), off)
        diag = -self.edge_length * c / sn
        np.add.at(H, (i, i), diag)
        np.add.at(H, (j, j), diag)
        return H

    def mesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def _dual_centre(n, h, centre_hint=None) -> np.ndarray:
    """The point to dualise {n_i·x <= h_i} about: the origin when it is inside; else ``centre_hint``
    when it is well inside (every slack h_i - n_i·c at least 1 % of the largest); else the Chebyshev
    centre (a linear programme). The polytope, its areas and volume do not depend on the choice."""
    if not np.any(h <= 1e-9 * np.abs(h).max()):
        return np.zeros(3)
    if centre_hint is not None:
        hint = np.asarray(centre_hint, dtype=np.float64)
        slack = h - n @ hint
        if slack.min() > 1e-2 * slack.max() > 0:
            return hint
    return chebyshev_centre(n, h)


def polytope(normals, h, centre_hint=None) -> Polytope:
    """The polytope {n_i·x <= h_i}: vertices (dual transform), triangulated hull, areas per plane, volume.

    ``centre_hint``: a point to dualise about when the origin is not inside (e.g. the centre of a
    nearby polytope, as in an optimiser's consecutive steps); used only if it is well inside
    (every slack h_i − n_i·c at least 1 % of the largest), else the Chebyshev centre (a linear
    programme) is computed."""
    n = np.asarray(normals, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    c = _dual_centre(n, h, centre_hint)
    v, _ = dual_vertices(n, h - n @ c)
    v = v + c
    scale = np.abs(v).max()
    key = np.round(v / (scale * 1e-9)).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    v = v[np.sort(first)]
    try:
        hull = ConvexHull(v)
    except QhullError as exc:
        raise ReconstructionError(f"degenerate polytope: {str(exc).splitlines()[0]}") from None
    tri = hull.simplices.copy()
    # outward winding: Qhull's equations give the outward facet normals
    p0, p1, p2 = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
    cr = np.cross(p1 - p0, p2 - p0)
    flip = np.einsum("ij,ij->i", cr, hull.equations[:, :3]) < 0
    tri[flip] = tri[flip][:, ::-1]
    cr[flip] *= -1
    tri_area = 0.5 * np.linalg.norm(cr, axis=1)
    centroid = (p0 + p1 + p2) / 3.0
    plane = np.argmin(np.abs(centroid @ n.T - h[None, :]) + (1.0 - hull.equations[:, :3] @ n.T), axis=1)
    areas = np.bincount(plane, weights=tri_area, minlength=len(n))
    # true edges: triangle edges whose two triangles lie in different planes
    e = np.vstack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    owner = np.tile(np.arange(len(tri)), 3)
    e_sorted = np.sort(e, axis=1)
    order = np.lexsort((e_sorted[:, 1], e_sorted[:, 0]))
    es, ow = e_sorted[order], owner[order]
    pair = np.all(es[1:] == es[:-1], axis=1)
    k = np.flatnonzero(pair)
    pa, pb = plane[ow[k]], plane[ow[k + 1]]
    real = pa != pb
    edges = np.column_stack([pa[real], pb[real]])
    length = np.linalg.norm(v[es[k[real], 0]] - v[es[k[real], 1]], axis=1)
    used = np.unique(hull.vertices)
    remap = -np.ones(len(v), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return Polytope(v[used], remap[tri], plane, areas, float(hull.volume), edges, length)


def polytope_measures(normals, h, centre_hint=None) -> Polytope:
    """Face areas, volume and edges of {n_i·x <= h_i} from the dual hull alone (no primal hull):
    what the support optimiser needs at every step, about 4x cheaper than :func:`polytope`.

    Every dual facet s is a primal vertex v_s on its three planes; two dual facets that share a
    dual edge (i, j) give the primal edge v_s v_t on planes i and j. Face i's polygon is convex,
    so its area is Σ ½ |(v_s − c_i) × (v_t − c_i)| over its edges with c_i the mean of its vertices
    (inside it), and V = Σ A_i (h_i − n_i·c) / 3 about any interior point c. Where four or more
    planes meet, Qhull's triangulated dual facets give coincident primal vertices and zero-length
    edges, which add nothing. ``vertices`` holds one point per dual facet (duplicates kept) and
    ``faces``/``face_plane`` are None: use :func:`polytope` for a mesh."""
    n = np.asarray(normals, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    c = _dual_centre(n, h, centre_hint)
    hc = h - n @ c
    hull, v = _dual_hull(n, hc)                  # v about c
    S, nb = hull.simplices, hull.neighbors
    k = len(S)
    m = len(n)
    # edges: for dual facet s and its q-th vertex, the neighbour t opposite it shares the other two
    s_idx = np.repeat(np.arange(k), 3)
    t_idx = nb.reshape(-1)
    q = np.tile(np.arange(3), k)
    once = s_idx < t_idx
    s_idx, t_idx, q = s_idx[once], t_idx[once], q[once]
    pi = S[s_idx, (q + 1) % 3]
    pj = S[s_idx, (q + 2) % 3]
    # face centres: the mean of the vertices on each plane (every dual facet is on three planes)
    cnt = np.bincount(S.ravel(), minlength=m).astype(np.float64)
    cen = np.zeros((m, 3))
    for col in range(3):
        np.add.at(cen, S[:, col], v)
    cen /= np.maximum(cnt, 1.0)[:, None]
    vs, vt = v[s_idx], v[t_idx]
    tri_i = 0.5 * np.linalg.norm(np.cross(vs - cen[pi], vt - cen[pi]), axis=1)
    tri_j = 0.5 * np.linalg.norm(np.cross(vs - cen[pj], vt - cen[pj]), axis=1)
    areas = np.bincount(pi, weights=tri_i, minlength=m) + np.bincount(pj, weights=tri_j, minlength=m)
    volume = float(areas @ hc) / 3.0
    length = np.linalg.norm(vt - vs, axis=1)
    real = length > 0
    return Polytope(v + c, None, None, areas, volume, np.column_stack([pi[real], pj[real]]), length[real])


@dataclass
class SupportResult:
    h: np.ndarray
    iterations: int
    converged: bool
    status: str
    objective: float
    area_misfit: float            # max |A_i/ΣA - a_i/Σa| at the solution (0 = Minkowski solution)
    history: list = field(default_factory=list)


def _estimate_smallest_singular_value(U):
    """scipy's ``optimize._trustregion_exact.estimate_smallest_singular_value`` (Cline, Moler,
    Stewart & Wilkinson 1979; Golub & Van Loan 3.5.1) with the same arithmetic in the same order,
    so the same bits, at about half the cost: rows of U instead of strided columns of Uᵀ and
    ``np.add.reduce(abs(x))`` (what the 1-norm of ``scipy.linalg.norm`` computes) without its
    per-call checks; one finiteness check up front. The trust-exact subproblem calls it at nearly
    every step and its per-column Python loop was half of the support optimisation's time."""
    from scipy.linalg import norm, solve_triangular
    U = np.atleast_2d(U)
    m, n = U.shape
    if m != n:
        raise ValueError("A square triangular matrix should be provided.")
    if not np.isfinite(U).all():
        raise ValueError("array must not contain infs or NaNs")
    rows = np.array(U, dtype=np.float64, order="C")        # row k of U = column k of Uᵀ
    p = np.zeros(n)
    w = np.empty(n)
    red, absolute = np.add.reduce, np.abs
    for k in range(n):
        d, pk = rows[k, k], p[k]
        wp = (1 - pk) / d
        wm = (-1 - pk) / d
        tail, row = p[k + 1:], rows[k, k + 1:]
        pp = tail + row * wp
        pm = tail + row * wm
        if abs(wp) + red(absolute(pp)) >= abs(wm) + red(absolute(pm)):
            w[k] = wp
            p[k + 1:] = pp
        else:
            w[k] = wm
            p[k + 1:] = pm
    v = solve_triangular(U, w)
    v_norm = norm(v)
    return norm(w) / v_norm, v / v_norm


_PATCH_LOCK = threading.Lock()
_PATCH_USERS = [0, None]
_QUIET_LOCK = threading.Lock()
_QUIET_USERS = [0, None]


@contextlib.contextmanager
def _ignore_warnings():
    """``warnings.catch_warnings()`` + ``simplefilter("ignore")`` for callers on several threads at
    once (the closure variants of 'auto'): one catch_warnings for all, entered by the first and left
    by the last, so the filters are restored exactly (two interleaved catch_warnings leave an
    'ignore' filter behind for the whole process). While one is inside, warnings are ignored in
    every thread, as with catch_warnings itself."""
    import warnings
    with _QUIET_LOCK:
        if _QUIET_USERS[0] == 0:
            cw = warnings.catch_warnings()
            cw.__enter__()
            warnings.simplefilter("ignore")
            _QUIET_USERS[1] = cw
        _QUIET_USERS[0] += 1
    try:
        yield
    finally:
        with _QUIET_LOCK:
            _QUIET_USERS[0] -= 1
            if _QUIET_USERS[0] == 0:
                cw, _QUIET_USERS[1] = _QUIET_USERS[1], None
                cw.__exit__(None, None, None)


@contextlib.contextmanager
def _fast_trust_exact():
    """Within: scipy's trust-exact uses :func:`_estimate_smallest_singular_value` (identical
    results; nothing changes where scipy no longer has that module function). Nested and
    threaded uses share one installation, restored when the last one leaves."""
    try:
        from scipy.optimize import _trustregion_exact as tre
    except ImportError:                        # pragma: no cover - a scipy without the module
        yield
        return
    if not callable(getattr(tre, "estimate_smallest_singular_value", None)):
        yield                                  # pragma: no cover
        return
    with _PATCH_LOCK:
        if _PATCH_USERS[0] == 0:
            _PATCH_USERS[1] = tre.estimate_smallest_singular_value
            tre.estimate_smallest_singular_value = _estimate_smallest_singular_value
        _PATCH_USERS[0] += 1
    try:
        yield
    finally:
        with _PATCH_LOCK:
            _PATCH_USERS[0] -= 1
            if _PATCH_USERS[0] == 0:
                tre.estimate_smallest_singular_value = _PATCH_USERS[1]


def optimize_supports(egi: EGI, *, h0: float = 1.0, maxiter: int = 100, gtol: float = 1e-10,
                      method: str = "trust-exact") -> SupportResult:
    """Little's problem (2.124): min a·h s.t. V(h) = 1, by a trust-region method.

    ``method="trust-exact"`` (default): the equivalent convex form
    Ψ(h) = a·h − log V(h) (V^(1/3) is concave in h by Brunn-Minkowski, so Ψ is convex; its
    stationary point a = A(h)/V(h) is 2.124's KKT condition up to scale), minimised with
    scipy's exact-Hessian trust region (∇Ψ = a − A/V, ∇²Ψ = −∇²V/V + A Aᵀ/V²) plus a
    quadratic term on the translation part of h (Ψ does not depend on it; the term fixes
    Nᵀh = 0 so the origin stays near the middle). The result is rescaled to V = 1.
    ``method="trust-constr"``: 2.124 literally (linear objective, equality constraint
    V = 1 with exact Jacobian A and Hessian ∇²V), scipy trust-constr; slower and stops at
    100 iterations on smooth shapes.
    """
    n, a = egi.normals, egi.areas / egi.areas.sum()      # normalised target areas
    m = len(a)
    cache: dict = {}

    last_centre = [None]

    def poly(h):
        k = h.tobytes()
        if k not in cache:
            if len(cache) > 8:
                cache.clear()
            try:
                # consecutive trial points are close: the last polytope's vertex mean is usually
                # inside the next one, which spares the Chebyshev-centre linear programme
                cache[k] = polytope_measures(n, h, centre_hint=last_centre[0])
                last_centre[0] = cache[k].vertices.mean(axis=0)
            except ReconstructionError:
                cache[k] = None
        return cache[k]

    history = []
    h_start = np.full(m, float(h0))
    p0 = poly(h_start)
    if p0 is None or p0.volume <= 0:
        raise ReconstructionError("the EGI normals do not bound a polytope at h = h0")

    def cb(xk, *args):
        history.append(float(a @ xk))
        return False

    if method == "trust-exact":
        P = n @ np.linalg.pinv(n)                       # projector onto translations N t
        rho = 1.0

        def f(h):
            p = poly(h)
            if p is None or p.volume <= 0:
                return np.inf
            th = P @ h
            return float(a @ h - np.log(p.volume) + 0.5 * rho * th @ th)

        def g(h):
            p = poly(h)
            if p is None or p.volume <= 0:
                return np.zeros(m)
            return a - p.plane_areas / p.volume + rho * (P @ h)

        def H(h):
            p = poly(h)
            if p is None or p.volume <= 0:
                return np.eye(m)
            A = p.plane_areas
            return -p.volume_hessian(n) / p.volume + np.outer(A, A) / p.volume ** 2 + rho * P

        with _ignore_warnings(), _fast_trust_exact():
            res = minimize(f, h_start, jac=g, hess=H, method="trust-exact",
                           options={"maxiter": int(maxiter), "gtol": gtol}, callback=cb)
        h = np.asarray(res.x, dtype=np.float64)
        p = poly(h)
        if p is None:
            raise ReconstructionError(f"support optimisation failed: {res.message}")
        h = h / p.volume ** (1.0 / 3.0)                  # V = 1 as 2.124
        converged = bool(res.success)
    elif method == "trust-constr":
        h_start = h_start / p0.volume ** (1.0 / 3.0)

        def vol(h):
            p = poly(h)
            return p.volume if p is not None else 0.0

        def vol_jac(h):
            p = poly(h)
            return (p.plane_areas if p is not None else np.zeros(m))[None, :]

        def vol_hess(h, lam):
            p = poly(h)
            return (lam[0] * p.volume_hessian(n)) if p is not None else np.zeros((m, m))

        con = NonlinearConstraint(vol, 1.0, 1.0, jac=vol_jac, hess=vol_hess)
        with _ignore_warnings():
            res = minimize(lambda h: float(a @ h), h_start, jac=lambda h: a, hess=lambda h: np.zeros((m, m)),
                           method="trust-constr", constraints=[con],
                           bounds=Bounds(np.full(m, 1e-6), np.full(m, np.inf)),
                           options={"maxiter": int(maxiter), "gtol": gtol, "xtol": 1e-12, "verbose": 0},
                           callback=cb)
        h = np.asarray(res.x, dtype=np.float64)
        converged = bool(res.status in (1, 2))
    else:
        raise ValueError(f"unknown method {method!r}")
    p = poly(h)
    misfit = float("nan")
    if p is not None:
        misfit = float(np.abs(p.plane_areas / p.plane_areas.sum() - a).max())
    # trust-exact stops with "bad approximation" when it reaches float precision: that is converged
    converged = converged or (np.isfinite(misfit) and misfit < 1e-6)
    return SupportResult(h, int(res.nit), converged, str(res.message), float(a @ h), misfit, history)


def hull_mesh(vertices, rel_tol: float = 1e-6) -> trimesh.Trimesh:
    """Convex hull mesh of ``vertices`` after fusing vertices closer than rel_tol × extent
    (where four or more planes meet, the solver leaves near-coincident vertices that would
    make slivers)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, dtype=np.float64)
    r = rel_tol * float(np.ptp(v, axis=0).max())
    pairs = cKDTree(v).query_pairs(r, output_type="ndarray")
    if len(pairs):
        g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(v), len(v)))
        k, lab = connected_components(g, directed=False)
        v = np.vstack([v[lab == c].mean(axis=0) for c in range(k)])
    mesh = trimesh.convex.convex_hull(v)
    mesh.update_faces(mesh.nondegenerate_faces(height=r))
    mesh.remove_unreferenced_vertices()
    if not mesh.is_volume:
        mesh = trimesh.convex.convex_hull(mesh.vertices)
    return mesh


def reconstruct(egi: EGI, *, h0: float = 1.0, maxiter: int = 100, method: str = "trust-exact") -> tuple[trimesh.Trimesh, SupportResult]:
    """Closed EGI -> convex trimesh scaled to total area Σa (albedo-area) and centred on its centroid."""
    nz = egi.nonzero()
    if len(nz) < 4:
        raise ReconstructionError(f"the EGI has {len(nz)} non-zero entries: a polytope needs at least 4")
    sup = optimize_supports(nz, h0=h0, maxiter=maxiter, method=method)
    p = polytope(nz.normals, sup.h)
    mesh = hull_mesh(p.vertices)
    mesh.apply_scale(np.sqrt(nz.total_area / mesh.area))
    mesh.apply_translation(-mesh.center_mass)
    return mesh, sup
