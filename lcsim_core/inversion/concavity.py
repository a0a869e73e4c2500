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

Axis stage (when the closure error does not determine the axis). The closure error of the open
EGI is trusted only when it stands out of its own noise: two fits of the same data on different
candidate sets (the initial 2,000 Fibonacci normals and the cones around their non-zero entries)
give two closure errors, and |e_initial − e_open| is an estimate of the part of e that the candidate
set, not the data, decides (conservative: the coarser initial fit dominates it). When |e| is below
``axis_noise_factor`` (3) times that, a small set of candidate axes is scored by the re-render
residual: the default axis (ê's free-face refinement, or ê), and the directions where the convex
guess concentrates most area (each flat face ranked by the area within 30° of its normal): a pit
is replaced in the hull by a big flat face (the collapsed icosahedron's pentagon) or by a low cap
of a few faces (steeper walls), each refined like the default to the mean normal of the free
faces it selects (the EGI splits a cap into several flat faces; 2° of tilt spoil a 3° pit).
Each candidate gets a coarse depth search (pit depth / p of 2.128 = 1/32 ... 1, i.e.
ψ 176.4 ... 90) on a once-subdivided guess, every second observation (every third loses the few
points that carry the pit's residual) and the cheap render; the lowest residual wins if it beats
the convex guess by ``min_gain``, and the full line search then runs on that axis (no further
refinement). :class:`ConcavityResult` lists every candidate, its residuals and why one won.

What it cannot do (tests/bench section E): 2.128 digs towards the whole boundary of the free
region, so a trough between walls (the collapsed house) becomes a hipped pit and is rejected; a
box-wing's thin wings cannot be dug out of the rounded convex guess. The axis stage finds the
right axis candidate for every collapsed icosahedron tried, but the search cannot use it where no
dug guess fits better: a rotation state that hardly shows the pit (no depth gains 1 %), or a
deeper 30 % collapse whose guess is a low pyramid cap that fits the light curve better than the
truth itself (1.33 % against 1.47 %).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from lcsim_core.errors import LcsimError
from lcsim_core.inversion import metrics
from lcsim_core.progress import Task

__all__ = ["closure_axis", "closure_noise", "axis_candidates", "AxisCandidate", "subdivide", "classify", "p_distance",
           "displace", "ConcavityResult", "add_concavity", "CHEAP_RENDER", "AXIS_DEPTHS"]

#: The shadowed engine's cheapest setting used for scoring (tile 32 px, no MSAA): about 5 %
#: per-point error, but the same bias for every ψ, so the ranking of ψ holds (benchmark).
CHEAP_RENDER = {"resolution": 32, "samples": 0}

#: The axis stage's coarse search: pit depth over p (the distance to the free region's rim, 2.128):
#: d/p = cot(ψ/2), so ψ = 2 atan(p/d): 176.4, 172.9, 165.8, 151.9, 126.9, 90.0 deg. Geometric in
#: depth because the residual's minimum is as sharp for a 3 deg pit (ψ ~ 172) as for a 90 deg one.
AXIS_DEPTHS = (1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)


def closure_axis(egi) -> tuple[np.ndarray, float]:
    """(ê, |e|/Σa): the unit closure-error direction (2.125) and its size relative to the total area."""
    e = egi.closure_error
    norm = float(np.linalg.norm(e))
    if norm == 0:
        return np.array([0.0, 0.0, 1.0]), 0.0
    return e / norm, norm / max(egi.total_area, 1e-300)


def closure_noise(open_egi, initial_egi) -> float | None:
    """|e_initial − e_open| / Σa_open: how much the closure error moves between two fits of the same data
    on different candidate sets (None without the initial fit). The closure error's direction is
    a measurement only where |e| stands well above this."""
    if initial_egi is None:
        return None
    d = np.asarray(initial_egi.closure_error) - np.asarray(open_egi.closure_error)
    return float(np.linalg.norm(d)) / max(open_egi.total_area, 1e-300)


def _free_mean(mesh, axis, eps_rad):
    """The area-weighted mean normal of the faces ``axis`` classifies as free (2.126), or None."""
    n = mesh.face_normals
    free = np.arccos(np.clip(n @ axis, -1.0, 1.0)) < np.pi / 2 - eps_rad
    if not free.any():
        return None
    m = (n[free] * mesh.area_faces[free, None]).sum(axis=0)
    nm = np.linalg.norm(m)
    return m / nm if nm > 0 else None


def _flat_faces(mesh):
    """(normals (k, 3), areas (k,)) of the mesh's flat faces: coplanar groups (trimesh facets) and the
    single triangles outside them, largest first."""
    areas = mesh.area_faces
    used = np.zeros(len(mesh.faces), bool)
    nrm, ar = [], []
    for fi, n in zip(mesh.facets, mesh.facets_normal):
        nrm.append(n)
        ar.append(areas[fi].sum())
        used[fi] = True
    for i in np.flatnonzero(~used):
        nrm.append(mesh.face_normals[i])
        ar.append(areas[i])
    nrm, ar = np.asarray(nrm, float).reshape(-1, 3), np.asarray(ar, float)
    o = np.argsort(-ar, kind="stable")
    return nrm[o], ar[o]


def axis_candidates(convex_mesh: trimesh.Trimesh, default_axis, eps_rad: float = 0.5, n_faces: int = 4,
                    min_sep_deg: float = 3.0, default_source: str = "closure e, free-face mean",
                    cluster_deg: float = 30.0) -> list[tuple[str, np.ndarray]]:
    """(source, unit axis) candidates for the concavity axis: the default axis (the closure error ê of
    2.125 or its free-face refinement), then the ``n_faces`` directions where the convex guess
    concentrates most area: each flat face ranked by the area of the flat faces within
    ``cluster_deg`` of its normal (a pit is replaced in the hull by one big flat face, or by a low
    cap of a few faces when its walls are steeper: the collapsed icosahedron at 40 % / 30 %), its
    axis the mean normal of the free faces it selects (2.126; the EGI splits a cap into several
    faces, and 2° of tilt spoil a 3° pit). A candidate within ``min_sep_deg`` of an earlier one
    is dropped."""
    keep: list[tuple[str, np.ndarray]] = [(default_source, np.asarray(default_axis, float))]
    nrm, ar = _flat_faces(convex_mesh)
    total = float(ar.sum()) or 1.0
    near = (nrm @ nrm.T) > np.cos(np.radians(cluster_deg))
    cl = near.astype(float) @ ar
    cos_sep = np.cos(np.radians(min_sep_deg))
    for k in np.argsort(-cl, kind="stable"):
        if len(keep) > int(n_faces):
            break
        n = nrm[k] / np.linalg.norm(nrm[k])
        fm = _free_mean(convex_mesh, n, eps_rad)
        n = n if fm is None else fm
        if all(n @ b < cos_sep for _, b in keep):
            keep.append((f"area cluster {len(keep)} ({cl[k] / total:.1%} of the area within {cluster_deg:g} deg, "
                         f"{int(near[k].sum())} faces)", n))
    return keep


@dataclass
class AxisCandidate:
    """One candidate of the axis stage: its coarse depth search (ψ, residual on the stage's data)."""
    source: str
    axis: np.ndarray
    psi_deg: np.ndarray
    residual: np.ndarray
    n_free_vertices: int

    @property
    def best(self) -> tuple[float, float]:
        if len(self.residual) == 0:
            return 180.0, float("inf")
        i = int(np.argmin(self.residual))
        return float(self.psi_deg[i]), float(self.residual[i])

    def report(self) -> dict:
        psi, res = self.best
        return {"source": self.source, "axis": np.asarray(self.axis).tolist(), "psi_deg": self.psi_deg.tolist(),
                "residual_rms_rel": self.residual.tolist(), "best_psi_deg": psi, "best_residual_rms_rel": res,
                "free_vertices": self.n_free_vertices}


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
    axis_source: str = "closure e, free-face mean"
    closure_noise: float | None = None          # |e_initial − e_open| / Σa (None: not known)
    axis_candidates: list = field(default_factory=list)   # AxisCandidate per axis the stage scored
    axis_residual_180: float | None = None     # the convex guess on the axis stage's data
    axis_reason: str = ""

    def report(self) -> dict:
        return {"axis": self.axis.tolist(), "closure_rel": self.closure_rel,
                "psi_deg": self.psi_deg.tolist(), "residual_rms_rel": self.residual.tolist(),
                "best_psi_deg": self.best_psi_deg, "best_residual_rms_rel": self.best_residual,
                "free_vertices": self.n_free_vertices, "faces": self.n_faces, "timings_s": dict(self.timings),
                "egi_axis": None if self.egi_axis is None else self.egi_axis.tolist(),
                "axis_source": self.axis_source, "closure_noise_rel": self.closure_noise,
                "axis_candidates": [c.report() for c in self.axis_candidates],
                "axis_residual_180": self.axis_residual_180, "axis_reason": self.axis_reason}

    def summary(self) -> str:
        noise = "unknown" if self.closure_noise is None else f"{self.closure_noise:.4f}"
        out = (f"axis {np.round(self.axis, 3).tolist()} ({self.axis_source}), |e|/ΣA {self.closure_rel:.4f} "
               f"(closure noise {noise}), best ψ {self.best_psi_deg:.1f}° (residual {self.best_residual:.3%}; "
               f"ψ=180°: {self.residual[0]:.3%}), {self.n_free_vertices} free vertices of {self.n_faces} faces")
        if self.axis_reason:
            out += f"; axis: {self.axis_reason}"
        if self.axis_candidates:
            tried = []
            for c in self.axis_candidates:
                psi, res = c.best
                mark = " chosen" if c.source == self.axis_source else ""
                tried.append(f"{c.source.split(' (')[0]} [{', '.join(f'{x:.3f}' for x in c.axis)}] {res:.2%} "
                             f"at ψ {psi:.1f}{mark}")
            out += f"; tried (coarse residual, convex guess {self.axis_residual_180:.2%}): " + "; ".join(tried)
        return out


def _render(mesh, data, brdf, render_kw):
    # the plumbing (coplanar faces merged before rendering) lives in render_score
    from lcsim_core.inversion.render_score import render_candidate
    return render_candidate(mesh, data, brdf, render_kw)


def _score_axes(convex_mesh, cands, data, brdf, render, *, eps_rad, linear, stride, render_kw, depths, task):
    """The axis stage: each candidate's coarse depth search. Returns (AxisCandidate list, residual of the
    convex guess on the same data)."""
    sub = subdivide(convex_mesh, linear)
    if render is None:
        dc = data.subset(np.arange(0, len(data), max(int(stride), 1))) if stride > 1 else data
        kw = dict(CHEAP_RENDER, **(render_kw or {}))
        rend = lambda m: _render(m, dc, brdf, kw)                          # noqa: E731
    else:
        dc, rend = data, render

    def res_of(m):
        try:
            return metrics.residual_rms(rend(m), dc.ihat)
        except LcsimError:
            return np.inf

    psi = np.degrees(2.0 * np.arctan(1.0 / np.asarray(depths, float)))
    total = 1 + len(cands) * len(psi)
    task.step("concavity axis", 0, total, "convex guess")
    r180 = res_of(convex_mesh)
    out = []
    for k, (src, ax) in enumerate(cands):
        ff, fv, ra = classify(sub, ax, eps_rad)
        res = []
        if fv.any() and ra.any():
            p = p_distance(sub, ax, fv, ra, "rim", ff)
            for j, ang in enumerate(psi):
                task.step("concavity axis", 1 + k * len(psi) + j, total, f"{src}: psi {ang:.1f} deg")
                res.append(res_of(displace(sub, ax, np.radians(ang), fv, ra, "rim", ff, p=p)))
        out.append(AxisCandidate(src, ax, psi[:len(res)], np.asarray(res, float), int(fv.sum())))
    return out, r180


def add_concavity(convex_mesh: trimesh.Trimesh, open_egi, data, brdf, *, psi_deg=None, eps_rad: float = 0.5,
                  linear: int = 3, loop: int = 0, render_kw: dict | None = None, task: Task | None = None,
                  render=None, refine: int = 2, min_gain: float = 0.05, mode: str = "rim",
                  boundary: str = "edge", axis_refine: str = "free_mean", initial_egi=None,
                  axis_select: str = "auto", axis_noise_factor: float = 3.0, axis_faces: int = 4,
                  axis_linear: int = 1, axis_stride: int = 2, axis_render_kw: dict | None = None,
                  axis_depths=AXIS_DEPTHS) -> ConcavityResult:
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
    ``axis_select``: "auto" (default) runs the axis stage (module docstring) when |e| <
    ``axis_noise_factor`` × :func:`closure_noise` of ``open_egi`` and ``initial_egi`` (the
    fit on the initial candidates; without it the noise is unknown and the stage runs),
    "candidates" always, "closure" never; ``axis_faces``: how many area clusters of the guess
    (:func:`axis_candidates`) are candidates besides the default axis; ``axis_linear``, ``axis_stride``, ``axis_render_kw``, ``axis_depths``:
    the stage's subdivisions, observation stride, render setting and depths (d/p);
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
    if axis_refine not in ("free_mean", "closure"):
        raise ValueError(f"axis_refine {axis_refine!r}: expected 'free_mean' or 'closure'")
    if axis_select not in ("auto", "candidates", "closure"):
        raise ValueError(f"axis_select {axis_select!r}: expected 'auto', 'candidates' or 'closure'")
    if boundary not in ("edge", "vertex"):
        raise ValueError(f"boundary {boundary!r}: expected 'edge' or 'vertex'")
    axis, rel = closure_axis(open_egi)
    e_axis = axis
    noise = closure_noise(open_egi, initial_egi)
    source = "closure e"
    sub = subdivide(convex_mesh, linear, loop)
    if axis_refine == "free_mean":
        fm = _free_mean(sub, axis, eps_rad)
        if fm is not None:
            axis, source = fm, "closure e, free-face mean"
    cands, r180_axis, reason = [], None, ""
    if axis_select == "candidates" or (axis_select == "auto" and (noise is None or rel < axis_noise_factor * noise)):
        why = ("the closure noise is unknown" if noise is None and axis_select == "auto" else
               "asked" if axis_select == "candidates" else
               f"|e|/Σa {rel:.4f} < {axis_noise_factor:g} × closure noise {noise:.4f}")
        ta = time.perf_counter()
        cands, r180_axis = _score_axes(convex_mesh, axis_candidates(convex_mesh, axis, eps_rad, axis_faces,
                                                                     default_source=source),
                                       data, brdf, render, eps_rad=eps_rad, linear=axis_linear, stride=axis_stride,
                                       render_kw=axis_render_kw, depths=axis_depths, task=task)
        t0 += time.perf_counter() - ta                   # the stage's time apart from subdivide_classify
        axis_time = time.perf_counter() - ta
        ranked = sorted(cands, key=lambda c: c.best[1])
        if ranked and ranked[0].best[1] <= (1.0 - min_gain) * r180_axis:
            win = ranked[0]
            axis, source = win.axis, win.source
            nxt = (f"; next {ranked[1].source} {ranked[1].best[1]:.3%} at ψ {ranked[1].best[0]:.1f}"
                   if len(ranked) > 1 else "")
            reason = (f"axis stage ({why}): {win.source} scored {win.best[1]:.3%} at ψ {win.best[0]:.1f} against "
                      f"{r180_axis:.3%} for the convex guess, the lowest of {len(cands)} candidates{nxt}")
        else:
            best_txt = (f"best {ranked[0].source} {ranked[0].best[1]:.3%}" if ranked else "no candidate")
            reason = (f"axis stage ({why}): no candidate beat the convex guess ({r180_axis:.3%}) by "
                      f"{min_gain:.0%} ({best_txt}): the default axis ({source}) is kept")
    else:
        axis_time = 0.0
        reason = (f"|e|/Σa {rel:.4f} >= {axis_noise_factor:g} × closure noise {noise:.4f}: the closure axis"
                  if axis_select == "auto" else "axis_select='closure': the closure axis")
    free_face, free_v, root_adj = classify(sub, axis, eps_rad)
    ff = free_face if boundary == "edge" else None
    p_free = p_distance(sub, axis, free_v, root_adj, mode, ff)
    timings = {"subdivide_classify": time.perf_counter() - t0, "axis_stage": axis_time}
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
                           int(free_v.sum()), int(len(sub.faces)), timings, e_axis, source, noise, cands,
                           r180_axis, reason)
