"""Rendering plumbing of the concavity search (2.7.2, Alg. 2): the shadowed engine's Î of a candidate mesh.

The line search re-renders the subdivided convex guess once per ψ (8 ψ × 1,080 steps on a
~5k-face mesh). On llvmpipe the cost is the triangles: at the cheap 32 px tile a subdivided
face covers a fraction of a pixel, so the vertex and set-up work per (step, triangle) dominates,
not the fragments (tests/bench/bench_inversion.py, section E). The subdivision's faces stay
coplanar wherever the displacement leaves them (every root face, 64 per face of the convex
guess after three linear subdivisions), so before rendering each group of coplanar neighbours
whose outline is one convex loop is re-triangulated as a fan from its centroid over the
outline's vertices: the same surface (every outline vertex kept, so no T-junction with the
displaced neighbours and the mesh stays closed), a few times fewer triangles. Building the
renderer per candidate costs a few per cent of its render (measured in the bench), so the
plumbing stays one renderer per candidate rather than a shared one with rewritten buffers
(the merged candidates differ in topology).
"""
from __future__ import annotations

import numpy as np
import trimesh

__all__ = ["merge_coplanar", "render_candidate"]


def _loop(edges) -> list[int] | None:
    """The vertices of undirected ``edges`` (k, 2) in order around their single simple loop, else None."""
    nb: dict[int, list[int]] = {}
    for u, v in edges:
        nb.setdefault(int(u), []).append(int(v))
        nb.setdefault(int(v), []).append(int(u))
    if any(len(x) != 2 for x in nb.values()):
        return None                                   # a hole or a pinch: not one simple loop
    start = int(edges[0][0])
    loop, prev, cur = [start], -1, start
    while True:
        a, b = nb[cur]
        nxt = a if a != prev else b
        if nxt == start:
            break
        loop.append(nxt)
        prev, cur = cur, nxt
        if len(loop) > len(nb):
            return None
    return loop if len(loop) == len(nb) else None


def merge_coplanar(mesh: trimesh.Trimesh, rel_tol: float = 1e-9) -> trimesh.Trimesh:
    """The same surface with each convex group of coplanar adjacent faces as one centroid fan.

    A group (trimesh ``facets``) is replaced only if every vertex of its faces lies within
    ``rel_tol`` × the mesh's extent of its plane and its outline is one convex loop (collinear
    outline points allowed); the fan keeps every outline vertex, so edges shared with the rest
    of the mesh are unchanged and a closed mesh stays closed. Returns a new mesh (or ``mesh``
    itself when nothing merges)."""
    facets = mesh.facets
    if len(facets) == 0:
        return mesh
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces)
    size = float(np.ptp(V, axis=0).max()) or 1.0
    keep = np.ones(len(F), dtype=bool)
    new_v, new_f = [], []
    for fi, edges, n in zip(facets, mesh.facets_boundary, mesh.facets_normal):
        if len(fi) < 3 or len(edges) >= len(fi):
            continue                                  # nothing to gain
        loop = _loop(edges)
        if loop is None:
            continue
        P = V[loop]
        c = P.mean(axis=0)
        used = np.unique(F[fi])
        if np.abs((V[used] - c) @ n).max() > rel_tol * size:
            continue                                  # not flat to rounding: keep the faces
        if np.cross(P - c, np.roll(P, -1, axis=0) - c).sum(axis=0) @ n < 0:
            loop, P = loop[::-1], P[::-1]             # the outline runs counter-clockwise about n
        e = np.roll(P, -1, axis=0) - P
        turn = np.cross(e, np.roll(e, -1, axis=0)) @ n
        if np.any(turn < -rel_tol * float((np.linalg.norm(e, axis=1) ** 2).max())):
            continue                                  # not convex: the centroid fan could fold
        ci = len(V) + len(new_v)
        new_v.append(c)
        L = np.asarray(loop)
        new_f.append(np.column_stack([np.full(len(L), ci), L, np.roll(L, -1)]))
        keep[fi] = False
    if not new_f:
        return mesh
    out = trimesh.Trimesh(np.vstack([V, np.asarray(new_v)]), np.vstack([F[keep]] + new_f), process=False)
    out.remove_unreferenced_vertices()
    return out


def render_candidate(mesh: trimesh.Trimesh, data, brdf, render_kw: dict) -> np.ndarray:
    """Î of ``mesh`` on the inversion data's geometry with the shadowed engine (``render_kw``:
    ``resolution``, ``samples``, ``merge`` = merge coplanar faces first, default True)."""
    from lcsim_core.brdf import Material
    from lcsim_core.render import ShadowRenderer
    from lcsim_core.shape import Shape
    mat = brdf if isinstance(brdf, Material) else Material("inversion", brdf)
    shape = Shape(merge_coplanar(mesh) if render_kw.get("merge", True) else mesh, [mat], name="concavity_candidate", repair=False)
    r = ShadowRenderer(shape, resolution=render_kw.get("resolution", 32), shadows=True,
                       samples=render_kw.get("samples", 0))
    try:
        return r.render(data.sun_body, data.obs_body)
    finally:
        r.release()
