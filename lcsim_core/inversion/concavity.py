"""Concavities from the EGI closure error (thesis 2.7.2, Alg. 2 as corrected).

1. Closure error e_EGI = −Σ a_i n_i of the *open* EGI (2.125, before any closure): the
   shadowed area the convex fit is missing points along it.
2. Subdivide the convex guess (3 linear subdivisions, 2.9; Loop optional) with trimesh.
3. Faces whose normal is within π/2 − ε of ê are free, the rest root (2.126); vertices of
   free faces are free if all their faces are free, else root-adjacent (2.127). By default
   the axis is then refined to the free faces' area-weighted mean normal and the faces
   re-classified (ê is a few degrees off on a GEO night, and the residual is that sensitive).
4. Each free vertex moves by d_i = p_i √(csc²(ψ/2) − 1) = p_i |cot(ψ/2)| along −ê (2.128),
   p_i its distance to the nearest root-adjacent vertex (as printed) or, by default, to the
   free region's boundary edges (no ripple between rim vertices): a valley whose walls meet
   at the internal angle ψ (tan(ψ/2) = p/d).
5. Line search (Alg. 2 corrected): ψ starts at 180° (no concavity) and DEcreases by Δψ; each
   candidate is re-rendered with the shadowed engine and scored by ||Î − Î(ψ)||; ψ_opt is
   the ANGLE of least error (the printed algorithm adds Δψ, does not pass ψ to the
   displacement, and returns the least error instead of its angle); then bisection steps
   of the grid's step around the best angle.

What it cannot do (tests/bench section E): a concavity whose closure error is at the EGI's
own closure noise (the collapsed icosahedron's 3° pit: |e|/Σa 2x the convex icosahedron's,
axis 148° off) is not found; 2.128 digs towards the whole boundary of the free region, so a
trough between walls (the collapsed house) becomes a hipped pit and is rejected.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from lcsim_core.errors import LcsimError
from lcsim_core.inversion import metrics
from lcsim_core.progress import Task

__all__ = ["closure_axis", "subdivide", "classify", "p_distance", "displace", "ConcavityResult", "add_concavity",
           "CHEAP_RENDER"]

#: The shadowed engine's cheapest setting used for scoring (tile 32 px, no MSAA): about 5 %
#: per-point error, but the same bias for every ψ, so the ranking of ψ holds (benchmark).
CHEAP_RENDER = {"resolution": 32, "samples": 0}


def closure_axis(egi) -> tuple[np.ndarray, float]:
    """(ê, |e|/Σa): the unit closure-error direction (2.125) and its size relative to the total area."""
    e = egi.closure_error
    norm = float(np.linalg.norm(e))
    if norm == 0:
        return np.array([0.0, 0.0, 1.0]), 0.0
    return e / norm, norm / max(egi.total_area, 1e-300)


def subdivide(mesh: trimesh.Trimesh, linear: int = 3, loop: int = 0) -> trimesh.Trimesh:
    """``linear`` midpoint subdivisions (each ×4 faces, shape kept) then ``loop`` Loop subdivisions."""
    v, f = mesh.vertices, mesh.faces
    for _ in range(int(linear)):
        v, f = trimesh.remesh.subdivide(v, f)
    out = trimesh.Trimesh(v, f, process=True)
    if loop:
        out = out.subdivide_loop(iterations=int(loop))
    return out


def classify(mesh: trimesh.Trimesh, axis, eps_rad: float = 0.5):
    """(free_face (F,), free_vertex (V,), root_adjacent (V,)) by 2.126-2.127."""
    axis = np.asarray(axis, dtype=np.float64)
    ang = np.arccos(np.clip(mesh.face_normals @ axis, -1.0, 1.0))
    free_face = ang < np.pi / 2 - eps_rad
    nv = len(mesh.vertices)
    n_free = np.bincount(mesh.faces[free_face].ravel(), minlength=nv)
    n_root = np.bincount(mesh.faces[~free_face].ravel(), minlength=nv)
    on_free = n_free > 0
    root_adjacent = on_free & (n_root > 0)
    free_vertex = on_free & (n_root == 0)
    return free_face, free_vertex, root_adjacent


def _boundary_distance(points, mesh, free_face, project_axis=None):
    """Distance from ``points`` to the boundary of the free region: the edges shared by a free and a
    root face (projected on the plane normal to ``project_axis`` when given)."""
    adj, ae = mesh.face_adjacency, mesh.face_adjacency_edges
    bnd = ae[free_face[adj[:, 0]] != free_face[adj[:, 1]]]
    v = mesh.vertices
    if project_axis is not None:
        ax = np.asarray(project_axis, dtype=np.float64)
        v = v - (v @ ax)[:, None] * ax[None, :]
        points = points - (points @ ax)[:, None] * ax[None, :]
    a, b = v[bnd[:, 0]], v[bnd[:, 1]]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    out = np.empty(len(points))
    for k in range(0, len(points), 2048):               # (chunk x edges) temporaries
        p = points[k:k + 2048]
        t = np.clip(((p[:, None, :] - a[None]) * ab[None]).sum(2) / L2[None], 0.0, 1.0)
        q = a[None] + t[..., None] * ab[None]
        out[k:k + 2048] = np.linalg.norm(p[:, None, :] - q, axis=2).min(axis=1)
    return out


def p_distance(mesh: trimesh.Trimesh, axis, free_vertex, root_adjacent, mode: str = "thesis",
               free_face=None) -> np.ndarray:
    """p_i of 2.128 for the free vertices: 3-D ("thesis") or across the axis ("rim") distance to the
    nearest root-adjacent vertex, or with ``free_face`` to the free region's boundary edges."""
    v = mesh.vertices
    ax = np.asarray(axis, dtype=np.float64)
    if mode == "rim":
        pv = v - (v @ ax)[:, None] * ax[None, :]
    elif mode == "thesis":
        pv, ax = v, None
    else:
        raise ValueError(f"mode {mode!r}: expected 'thesis' or 'rim'")
    if not np.any(free_vertex) or not np.any(root_adjacent):
        return np.zeros(int(np.sum(free_vertex)))
    if free_face is None:
        return cKDTree(pv[root_adjacent]).query(pv[free_vertex])[0]
    return _boundary_distance(v[free_vertex], mesh, np.asarray(free_face, bool), ax)


def displace(mesh: trimesh.Trimesh, axis, psi_rad: float, free_vertex, root_adjacent,
             mode: str = "thesis", free_face=None, p=None) -> trimesh.Trimesh:
    """Move free vertices by p_i |cot(ψ/2)| along −axis (2.128), at most to 90 % of the way to the
    object's far side along the axis (small ψ would otherwise push the valley out through the
    object, which the thesis notes for ψ -> 0: the floor is flattened there instead).

    p_i: the distance to the nearest root-adjacent VERTEX (2.128 as printed), or, with
    ``free_face`` given, to the nearest point of the free region's boundary EDGES (the limit
    of 2.128 as the subdivision is refined). On an irregular triangulation the vertex distance
    ripples between rim vertices (pit faces of the collapsed cube's convex guess tilted
    39-48 deg inter-quartile instead of 45), the edge distance does not. ``p``: the distances
    from :func:`p_distance` (they do not depend on ψ: a line search computes them once)."""
    if mode not in ("thesis", "rim"):
        raise ValueError(f"mode {mode!r}: expected 'thesis' or 'rim'")
    out = mesh.copy()
    if not free_vertex.any() or not root_adjacent.any() or psi_rad >= np.pi:
        return out
    v = out.vertices.copy()
    ax = np.asarray(axis, dtype=np.float64)
    cot = np.sqrt(max(1.0 / np.sin(psi_rad / 2.0) ** 2 - 1.0, 0.0))
    z = v @ ax
    if p is None:
        p = p_distance(mesh, ax, free_vertex, root_adjacent, mode, free_face)
    if mode == "thesis":                      # 2.128: from the current surface, p the 3-D distance
        d = p * cot
    else:                                     # "rim": the valley's walls meet at psi from the rim plane
        rim = float(np.median(z[root_adjacent]))
        d = (z[free_vertex] - rim) + p * cot
    height = z[free_vertex] - z.min()
    d = np.clip(d, -np.inf, 0.9 * height)
    v[free_vertex] -= d[:, None] * np.asarray(axis)[None, :]
    out.vertices = v
    return out


@dataclass
class ConcavityResult:
    axis: np.ndarray
    closure_rel: float                  # |e_EGI| / Σa
    psi_deg: np.ndarray                 # searched angles (180 first)
    residual: np.ndarray                # RMS / mean Î per angle
    best_psi_deg: float
    best_residual: float
    best_mesh: trimesh.Trimesh | None
    n_free_vertices: int
    n_faces: int
    timings: dict = field(default_factory=dict)
    egi_axis: np.ndarray | None = None         # ê of 2.125 (closure error) before the axis refinement

    def report(self) -> dict:
        return {"axis": self.axis.tolist(), "closure_rel": self.closure_rel,
                "psi_deg": self.psi_deg.tolist(), "residual_rms_rel": self.residual.tolist(),
                "best_psi_deg": self.best_psi_deg, "best_residual_rms_rel": self.best_residual,
                "free_vertices": self.n_free_vertices, "faces": self.n_faces, "timings_s": dict(self.timings),
                "egi_axis": None if self.egi_axis is None else self.egi_axis.tolist()}

    def summary(self) -> str:
        return (f"axis {np.round(self.axis, 3).tolist()}, |e|/ΣA {self.closure_rel:.3f}, best ψ "
                f"{self.best_psi_deg:.0f}° (residual {self.best_residual:.3%}; ψ=180°: {self.residual[0]:.3%}), "
                f"{self.n_free_vertices} free vertices of {self.n_faces} faces")


def _render(mesh, data, brdf, render_kw):
    # the plumbing (coplanar faces merged before rendering) lives in render_score
    from lcsim_core.inversion.render_score import render_candidate
    return render_candidate(mesh, data, brdf, render_kw)


def add_concavity(convex_mesh: trimesh.Trimesh, open_egi, data, brdf, *, psi_deg=None, eps_rad: float = 0.5,
                  linear: int = 3, loop: int = 0, render_kw: dict | None = None, task: Task | None = None,
                  render=None, refine: int = 2, min_gain: float = 0.05, mode: str = "rim",
                  boundary: str = "edge", axis_refine: str = "free_mean") -> ConcavityResult:
    """Alg. 2: search ψ from 180° down for the concavity along the closure error of ``open_egi``.

    ``psi_deg``: the angles (default 180, 170, ..., 30: 16 values; 2.128 measures ψ from the
    convex guess's own surface, so a guess that bulges over the concavity, e.g. the roof the
    convex hull puts on a collapsed cube, needs a small ψ to turn the bulge into the valley);
    ``refine``: that many bisection steps around the best angle; ``min_gain``: a concavity is
    kept only if it lowers the residual by this fraction of ψ = 180°'s (the cheap render's own
    error is a few per cent, so smaller gains are noise and the convex guess stays);
    ``boundary``: p_i of 2.128 measured to the free region's boundary "edge"s (default) or to the
    nearest root-adjacent "vertex" (as printed; see :func:`displace`);
    ``axis_refine``: "free_mean" (default) replaces ê by the area-weighted mean normal of the free
    faces ê selects (the valley is dug perpendicular to the region it replaces; on the Table 2.6
    night ê is 3.8° off for the collapsed cube, the free faces' mean 0.07°, and the search with
    ê's own tilt keeps ψ = 180 while the true axis finds ψ = 90: tests/bench section E), or
    "closure" (ê as 2.125);
    ``render(mesh) -> Î`` replaces the shadowed engine (tests)."""
    import time

    task = task or Task()
    t0 = time.perf_counter()
    psi = np.asarray(psi_deg if psi_deg is not None else np.arange(180.0, 29.0, -10.0), dtype=np.float64)
    if psi[0] != 180.0:
        psi = np.concatenate([[180.0], psi[psi < 180.0]])
    if mode == "rim":          # 180 = the convex guess itself; 179.999 = the free region flattened
        psi = np.concatenate([[180.0, 179.999], psi[psi < 179.999]])
    psi = np.sort(psi)[::-1]
    axis, rel = closure_axis(open_egi)
    sub = subdivide(convex_mesh, linear, loop)
    free_face, free_v, root_adj = classify(sub, axis, eps_rad)
    e_axis = axis
    if axis_refine not in ("free_mean", "closure"):
        raise ValueError(f"axis_refine {axis_refine!r}: expected 'free_mean' or 'closure'")
    if axis_refine == "free_mean" and free_face.any():
        mean_n = (sub.face_normals[free_face] * sub.area_faces[free_face, None]).sum(axis=0)
        if np.linalg.norm(mean_n) > 0:
            axis = mean_n / np.linalg.norm(mean_n)
            free_face, free_v, root_adj = classify(sub, axis, eps_rad)
    if boundary not in ("edge", "vertex"):
        raise ValueError(f"boundary {boundary!r}: expected 'edge' or 'vertex'")
    ff = free_face if boundary == "edge" else None
    p_free = p_distance(sub, axis, free_v, root_adj, mode, ff)
    timings = {"subdivide_classify": time.perf_counter() - t0}
    kw = dict(CHEAP_RENDER, **(render_kw or {}))
    rend = render or (lambda m: _render(m, data, brdf, kw))
    angles, res, meshes = [], [], []
    t1 = time.perf_counter()
    total = len(psi) + int(refine) * 2

    def score(ang):
        task.step("concavity", len(angles), total, f"psi {ang:.1f} deg")
        m = sub if ang >= 180.0 and mode == "rim" else displace(sub, axis, np.radians(ang), free_v, root_adj, mode, ff,
                                                                        p=p_free)
        angles.append(float(ang))
        meshes.append(m)
        try:
            res.append(metrics.residual_rms(rend(m), data.ihat))
        except LcsimError:                          # a candidate that is not a valid closed mesh
            res.append(np.inf)

    for ang in psi:
        score(ang)
    # the grid's step, not the 0.001 deg between 180 (convex guess) and 179.999 (flattened): with
    # that gap the refinement bisected 0.0005 deg around the best angle, i.e. did nothing
    gaps = np.abs(np.diff(psi))
    gaps = gaps[gaps > 0.01]
    step = float(gaps.min()) if len(gaps) else 0.0
    for _ in range(int(refine)):
        if step <= 0:
            break
        step /= 2.0
        b = angles[int(np.argmin(res))]
        for ang in (b - step, b + step):
            if 0.0 < ang < 180.0 and not np.any(np.isclose(angles, ang)):
                score(ang)
    timings["search"] = time.perf_counter() - t1
    order = np.argsort(angles)[::-1]
    angles, res = np.asarray(angles)[order], np.asarray(res)[order]
    meshes = [meshes[i] for i in order]
    best = int(np.argmin(res))
    if res[best] > (1.0 - min_gain) * res[0]:
        best = 0                                    # not a significant gain: keep the convex guess
    return ConcavityResult(axis, rel, angles, res, float(angles[best]), float(res[best]), meshes[best],
                           int(free_v.sum()), int(len(sub.faces)), timings, e_axis)
