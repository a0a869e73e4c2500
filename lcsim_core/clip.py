"""The ``clip`` light curve engine: exact shadows and occlusion by polygon clipping.

With a constant BRDF per face and a distant Sun and observer (orthographic views), the
normalized irradiance is Î_j = Σ_i a_i G_ij f_ij, G_ij the exact float64 facet term of the
convex engine (thesis 2.35) and f_ij the fraction of face i that is both lit (a ray from the
point towards L escapes) and visible (a ray towards O escapes). Unlike the raster methods
of :mod:`lcsim_core.render`, f_ij is computed exactly:

- a point p of face f (plane n_f·x = d_f, facing L and O) is in shadow iff p + tL hits an
  occluding triangle g for some t > 0. Clip g to the open half-space in front of f's plane
  (n_f·x > d_f; a triangle clipped by a plane is a convex polygon of at most 4 vertices) and
  project it along L onto the plane (x - ((n_f·x - d_f) / (n_f·L)) L): that is g's shadow on
  f, a convex polygon in a 2-D basis of f's plane. The same along O gives what g hides.
- the lit-and-visible part of f is f minus the union of all those polygons; its area is
  found with shapely 2 (GEOS): vectorised polygon construction, intersection with the face,
  union per face and area. Everything else (posing, broad phase, clipping, projection) is
  vectorised numpy over (step, face, occluder) triples.
- occluders: for a closed mesh a ray leaving a surface point that hits the mesh enters and
  then leaves the solid, so only the faces turned towards L (N·L > 0, where the ray leaves)
  need be tried for the Sun, and those turned towards O for the observer. An open surface
  is two-sided (each face reflects from the side facing the observer, as in the shadowed
  engine and :func:`lcsim_core.render.exact_facet_sum`) and every face occludes.
- broad phase: a triple survives only if g has a vertex strictly in front of f's plane
  and the orthographic projections of f and g perpendicular to the ray overlap with
  positive area (a separating-axis test on the two projected triangles, exact up to a
  1e-12 R tolerance: touching edges do not count). Candidate pairs come from a static
  pair list for small meshes and from a KD-tree (scipy cKDTree) on the projected face
  centres for large ones. A face with no candidate is fully lit and visible and costs
  nothing beyond the exact facet sum.
- assemblies whose parts are all convex (the night's box-wing): a part cannot shadow
  itself, so only other parts' faces are tried, and a per-step part-level test (bounding
  spheres: projected overlap along L or O, occluder not wholly behind) leaves the steps
  where no part can reach another as the plain facet sum, without any clipping.

Î is formed as the exact unshadowed sum (:func:`lcsim_core.render.convex_irradiance`, or
:func:`lcsim_core.render.exact_facet_sum` for two-sided open surfaces) minus the deficit
Σ a_i G_ij (1 - f_ij) of the faces with a candidate, so on a convex shape the result *is*
the convex engine's.

Error: round-off only. The clipping, projection and areas are float64 (relative errors of a
few 1e-16 of the coordinates); the projected coordinates grow as 1/(n_f·L) on grazing faces
while G_ij shrinks as n_f·L, so the error of a_i G_ij f_ij stays near 1e-15 of a_i G_ij.
Unions are exact inclusion-exclusion in numpy when a face's Sun pieces are pairwise disjoint
and so are its observer pieces (the common case); otherwise GEOS unites them with snap
rounding on a grid of 1e-12 of the face size (its plain float overlay returned a wrong union
of near-degenerate slivers without an error), and that grid times the pieces' perimeter over
the face area is added to the bound. The engine reports, per step, Σ over the partly covered
faces of a_i G_ij (:data:`CLIP_ROUNDOFF` = 1e-12 + that snapping bound). Checked against
hand-computed plate shadows (3e-16, within the bound) and the Embree ray cast in
tests/test_clip.py and tests/bench/bench_clip.py (there the differences fall as the
reference's sample level rises, as they must if the engine is exact).

Speed: the narrow phase runs compiled (:mod:`lcsim_core.clipkernel`, numba; per-step grid
broad phase, each face's uncovered part kept as disjoint convex fragments from which the
occluders' projections are subtracted, stopping when nothing is left; pairs of edge-sharing
triangles (:func:`quad_pairs`) occlude as one convex quadrilateral where that is exact, and
convex unions of coplanar triangles (:func:`convex_patches`) as one convex polygon; a receiver
skips the occluders of its own plane (:func:`plane_groups`);
exact, no GEOS) for
single shapes and assemblies with concave parts,
~20-40x faster than the numpy/GEOS path kept below (``LCSIM_CLIP_KERNEL=0``; it is the
kernel's independent cross-check in tests/test_clip_kernel.py, and the default for assemblies
of convex parts, where the part-level test leaves few pairs and numba's one-off compilation
would cost the night more than it saves). Figures: tests/bench/results/render_clip.md and
render_clip_speed.md.

Why hand-written: no library computes polygonal shadow and occlusion fractions for light
curves (ray casters such as Embree sample them, which is what the reference does); the
polygon algebra itself is left to shapely/GEOS and the neighbour search to scipy.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from lcsim_core.errors import InputError
from lcsim_core.shape import Assembly, Shape

__all__ = ["clip_irradiance", "clip_render", "ClipOutput", "CLIP_ROUNDOFF"]

#: relative round-off bound of the clip engine on a partly covered face's term a_i G_ij
#: (float64 clipping and areas; the unions add their snapping bound, see :func:`clip_render`)
CLIP_ROUNDOFF = 1e-12
#: below this many faces the broad phase tries every static pair (vectorised over steps);
#: above, a KD-tree of projected face centres per step
_DENSE_MAX_PAIRS = 40_000
#: about this many (step, pair) elements per vectorised block
_BLOCK = 400_000
#: about this many (step, face) covered fractions per call of the compiled kernel
_KERNEL_BLOCK = 2_000_000
_DEBUG = None   # a list: _block appends its locals (tests and debugging)
#: fragments kept per face by the compiled kernel (None: clipkernel.FC; tests lower it to force
#: the kernel's other union, that of the stored pieces)
_FRAG_CAP = None
#: whether the compiled kernel pairs edge-sharing triangles into quadrilateral occluders (tests
#: and the A/B bench switch it off to compare)
_QUADS = True
#: whether a receiver skips the occluders in its own plane (:func:`plane_groups`; tests and the A/B
#: bench switch it off to compare)
_PLANES = True
#: whether the compiled kernel takes convex coplanar patches (:func:`convex_patches`) as one polygon
#: occluder (needs _PLANES; tests and the A/B bench switch it off to compare)
_PATCHES = True
#: whether the compiled kernel culls receiver directions by the planes' front boxes (:func:`plane_fronts`;
#: needs _PATCHES; tests switch it off to compare)
_FRONTS = True
#: grid of the snap-rounded unions, relative to the receiver face's size
_GRID = 1e-12
#: faces with more pieces than this skip the numpy pairwise union (GEOS is O(n log n))
_PAIRS_MAX_PIECES = 64


@dataclass
class ClipOutput:
    """What :func:`clip_render` returns: Î (n,) m², the per-step round-off bound (n,) m²,
    and counts and timings of the work done."""

    Ihat: np.ndarray
    error_estimate: np.ndarray
    stats: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- static data


class _Static:
    """Per-object data reused across calls (faces, radii, parts, pair lists)."""

    def __init__(self, obj):
        if isinstance(obj, Assembly):
            self.shape = obj.merged
            self.face_part = obj.face_part
            self.pivots = obj.pivots
            self.n_parts = obj.n_parts
            parts_convex = [p.shape.is_convex for p in obj.parts]
        elif isinstance(obj, Shape):
            self.shape = obj
            self.face_part = np.zeros(obj.n_faces, dtype=np.int64)
            self.pivots = np.zeros((1, 3))
            self.n_parts = 1
            # known convex: nothing can shadow anything (the test is not run here)
            parts_convex = [bool(obj.__dict__.get("is_convex", False))]
        else:
            raise InputError(f"expected a Shape or Assembly, got {type(obj).__name__}", field="shape")
        s = self.shape
        self.obj = obj
        self.m = s.n_faces
        self.two_sided = not s.is_closed
        #: convex parts cannot shadow themselves (closed meshes only: an open part is two-sided)
        self.part_convex = np.array(parts_convex, dtype=bool) & (not self.two_sided)
        self.tri = np.ascontiguousarray(s.vertices[s.faces], dtype=np.float64)      # (m,3,3)
        self.normals = np.asarray(s.normals, dtype=np.float64)
        self.areas = np.asarray(s.areas, dtype=np.float64)
        cen = self.tri.mean(axis=1)
        self.centroid = cen
        self.plane_d = np.einsum("mi,mi->m", self.normals, self.tri[:, 0])
        self.face_radius = np.linalg.norm(self.tri - cen[:, None, :], axis=2).max(axis=1)
        self.radius = float(np.max(np.linalg.norm(self.tri.reshape(-1, 3), axis=1), initial=0.0)) + \
            float(np.linalg.norm(self.pivots, axis=1).max())
        self.radius = max(self.radius, 1e-300)
        # part bounding spheres about the part's vertex bounding-box centre (reference pose)
        self.part_centre = np.zeros((self.n_parts, 3))
        self.part_radius = np.zeros(self.n_parts)
        for p in range(self.n_parts):
            v = self.tri[self.face_part == p].reshape(-1, 3)
            if len(v):
                c = 0.5 * (v.min(axis=0) + v.max(axis=0))
                self.part_centre[p] = c
                self.part_radius[p] = np.linalg.norm(v - c, axis=1).max()
        # faces that may shadow others: a face f of a convex part is never shadowed by its own part
        self.pairs = None
        fp = self.face_part
        if self.m * self.m <= 4 * _DENSE_MAX_PAIRS:
            f, g = np.nonzero(np.ones((self.m, self.m), dtype=bool))
            keep = f != g
            same = fp[f] == fp[g]
            keep &= ~(same & self.part_convex[fp[f]])
            if keep.sum() <= _DENSE_MAX_PAIRS:
                self.pairs = (f[keep].astype(np.int64), g[keep].astype(np.int64))
        #: True when no face can be shadowed or hidden at all (known-convex single shape)
        self.trivial = self.n_parts == 1 and bool(self.part_convex[0])
        #: faces lying in a plane of the convex hull: the whole (rigid, closed) object is behind them,
        #: so nothing can shadow or hide them (single shapes only: other parts move)
        self.hull_face = _hull_faces(self.shape) if (self.n_parts == 1 and not self.two_sided) else None
        self._kernel = None     # the compiled kernel's arrays (made on first use)
        self._quads = None
        self._planes = None
        self._patches = None
        self._fronts = None

    def kernel_quads(self, patches=False):
        """(qf, qv) (P,4) int64: the pairs of :func:`quad_pairs` as the kernel takes them, made once;
        ``patches``: among the faces left out of :meth:`kernel_patches` (what the kernel takes
        with them)."""
        if self._quads is None:
            self._quads = {}
        if patches not in self._quads:
            ex = None
            if patches:
                P = self.kernel_patches()
                ex = np.zeros(self.m, dtype=bool)
                ex[P.mem] = True
            self._quads[patches] = quad_pairs(self.shape.faces, self.normals, self.face_part, exclude=ex)
        return self._quads[patches]

    def kernel_fronts(self):
        """(box, ok) of :func:`plane_fronts` (rigid single shapes; made once)."""
        if self._fronts is None:
            fplane, pbound = self.kernel_planes()
            self._fronts = plane_fronts(self.tri, self.normals, fplane, pbound, self.radius,
                                        self.kernel_patches(), self.two_sided)
        return self._fronts

    def kernel_patches(self):
        """The convex coplanar patches of :func:`convex_patches` (:class:`Patches`), made once."""
        if self._patches is None:
            fplane, pbound = self.kernel_planes()
            self._patches = convex_patches(self.shape.faces, self.tri, self.normals, fplane, pbound,
                                           self.radius)
        return self._patches

    def kernel_planes(self):
        """(fplane (m,) int64, pbound (P,)): the planes of :func:`plane_groups` as the kernel takes
        them, made once."""
        if self._planes is None:
            self._planes = plane_groups(self.shape.faces, self.tri, self.normals, self.face_part,
                                        self.radius)
        return self._planes

    def kernel_arrays(self):
        """(triangles, normals, receiver mask, face parts, pivots) as the compiled kernel types them:
        writable C-contiguous float64/int64 copies, made once."""
        if self._kernel is None:
            recv_ok = np.ones(self.m, dtype=bool) if self.hull_face is None else ~self.hull_face
            self._kernel = (np.array(self.tri, dtype=np.float64, order="C"),
                            np.array(self.normals, dtype=np.float64, order="C"), recv_ok,
                            np.ascontiguousarray(self.face_part, dtype=np.int64),
                            np.ascontiguousarray(self.pivots, dtype=np.float64))
        return self._kernel


def quad_pairs(faces, normals, face_part, exclude=None):
    """Pairs of triangles sharing an edge, for the compiled kernel's quadrilateral occluders:
    (qf, qv) (P,4) int64, corner c of pair p being vertex qv[p, c] of face qf[p, c]; face
    qf[p, 0] is corners 0, 1, 2 and face qf[p, 3] corners 0, 2, 3 (the shared edge is 0-2), both
    in their own winding. Only faces of one part whose shared edge runs opposite ways in the two
    (consistently wound) are paired, each face at most once: a greedy matching, flattest pairs
    (largest normal dot product) first. The kernel decides per step and direction whether a pair
    occludes as one convex quadrilateral (see :func:`lcsim_core.clipkernel._units`). ``exclude``
    (m,) bool: faces not to pair (those of :func:`convex_patches`)."""
    F = np.asarray(faces, dtype=np.int64)
    m = len(F)
    if m < 2:
        z = np.zeros((0, 4), dtype=np.int64)
        return z, z.copy()
    nv = int(F.max()) + 1
    a = F.reshape(-1)                                   # directed edge (face f, slot i): F[f,i] -> F[f,i+1]
    b = np.roll(F, -1, axis=1).reshape(-1)
    key = a * nv + b
    rkey = b * nv + a
    order = np.argsort(key, kind="stable")
    ks = key[order]
    pos = np.searchsorted(ks, rkey)
    pos = np.minimum(pos, len(ks) - 1)
    hit = ks[pos] == rkey
    # manifold edges only: exactly one directed edge each way
    cnt_f = np.searchsorted(ks, key, side="right") - np.searchsorted(ks, key, side="left")
    cnt_r = np.searchsorted(ks, rkey, side="right") - np.searchsorted(ks, rkey, side="left")
    e = np.flatnonzero(hit & (cnt_f == 1) & (cnt_r == 1))
    other = order[pos[e]]
    f, i = e // 3, e % 3
    g, j = other // 3, other % 3
    keep = (f < g) & (np.asarray(face_part)[f] == np.asarray(face_part)[g])
    if exclude is not None:
        keep &= ~exclude[f] & ~exclude[g]
    f, i, g, j = f[keep], i[keep], g[keep], j[keep]
    nrm = np.asarray(normals, dtype=np.float64)
    flat = np.einsum("ki,ki->k", nrm[f], nrm[g])
    srt = np.argsort(-flat, kind="stable")
    used = np.zeros(m, dtype=bool)
    pick = []
    for r in srt.tolist():
        ff, gg = f[r], g[r]
        if used[ff] or used[gg]:
            continue
        used[ff] = used[gg] = True
        pick.append(r)
    pick = np.array(pick, dtype=np.int64)
    f, i, g, j = f[pick], i[pick], g[pick], j[pick]
    # f's edge i runs F[f,i] -> F[f,i+1]; g's edge j runs back. Corners: F[f,i+1], F[f,i+2], F[f,i], and
    # g's third vertex (slot j+2): f = (c0, c1, c2) and g = (c0, c2, c3) in their own windings
    qf = np.stack([f, f, f, g], axis=1)
    qv = np.stack([(i + 1) % 3, (i + 2) % 3, i, (j + 2) % 3], axis=1)
    return np.ascontiguousarray(qf), np.ascontiguousarray(qv)


#: faces sharing an edge are linked into one plane when their normals differ by at most this and
#: the other's vertices lie within _PLANE_LINK_D (times the radius) of one's plane
_PLANE_LINK_N = 5e-14
_PLANE_LINK_D = 2e-14


def plane_groups(faces, tri, normals, face_part, radius):
    """Coplanar patches, for the compiled kernel's skip of occluders in a receiver's own plane:
    (fplane (m,) int64, pbound (P,) float64). Faces of one part sharing an edge whose normals
    differ by at most 5e-14 and whose vertices lie within 2e-14 R of each other's plane are
    linked (scipy connected components); a patch of two or more faces is plane q = fplane[f]
    (-1: a face in no patch). pbound[q] bounds, in exact arithmetic, |n_f . (x - o)| for every
    face f of the patch (its stored unit normal n_f), vertex x of the patch and vertex o of f:
    with (n, d) the plane of its largest face, r = max |n . x - d| over the patch's vertices and
    p = max |n_f - (n_f . n) n| over its faces, |n_f . (x - o)| <= |n_f . n| |r_x - r_o| +
    |p_f| |x - o| <= 2 r + 2 R p (|x - o| <= 2 R, R the radius about the origin that bounds
    every posed vertex, :class:`_Static`). Chains of nearly coplanar faces that drift off one
    plane get a large bound, and the kernel uses a plane only where the bound is under a
    quarter of its depth tolerance (see :func:`lcsim_core.clipkernel._unit_planes`)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    F = np.asarray(faces, dtype=np.int64)
    m = len(F)
    if m < 2:
        return np.full(m, -1, dtype=np.int64), np.zeros(0)
    nv = int(F.max()) + 1
    a = F.reshape(-1)
    b = np.roll(F, -1, axis=1).reshape(-1)
    key = np.minimum(a, b) * nv + np.maximum(a, b)          # undirected edges
    order = np.argsort(key, kind="stable")
    ks = key[order]
    same = np.flatnonzero(ks[1:] == ks[:-1])                 # consecutive faces on one edge
    f, g = order[same] // 3, order[same + 1] // 3
    N = np.asarray(normals, dtype=np.float64)
    tri = np.asarray(tri, dtype=np.float64)
    fp = np.asarray(face_part)
    dn = np.linalg.norm(N[f] - N[g], axis=1)
    off = np.einsum("kvi,ki->kv", tri[g] - tri[f][:, :1], N[f])
    ok = (f != g) & (fp[f] == fp[g]) & (dn <= _PLANE_LINK_N) & \
        (np.abs(off).max(axis=1) <= _PLANE_LINK_D * radius)
    f, g = f[ok], g[ok]
    _, lab = connected_components(coo_matrix((np.ones(len(f)), (f, g)), shape=(m, m)), directed=False)
    cnt = np.bincount(lab, minlength=m)
    keep = cnt[lab] >= 2
    uniq, fplane = np.unique(lab[keep], return_inverse=True)
    out = np.full(m, -1, dtype=np.int64)
    out[keep] = fplane
    P = len(uniq)
    if P == 0:
        return out, np.zeros(0)
    # per plane: the reference face (largest area), its unit normal and offset
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    idx = np.flatnonzero(keep)
    srt = np.lexsort((-area[idx], out[idx]))
    first = idx[srt[np.searchsorted(out[idx][srt], np.arange(P))]]
    n_ref = N[first]
    d_ref = np.einsum("pvi,pi->p", tri[first], n_ref) / 3.0
    q = out[idx]
    r = np.abs(np.einsum("kvi,ki->kv", tri[idx], n_ref[q]) - d_ref[q][:, None]).max(axis=1)
    perp = N[idx] - np.einsum("ki,ki->k", N[idx], n_ref[q])[:, None] * n_ref[q]
    p = np.linalg.norm(perp, axis=1)
    rmax = np.zeros(P)
    pmax = np.zeros(P)
    np.maximum.at(rmax, q, r)
    np.maximum.at(pmax, q, p)
    return out, 2.0 * rmax + 2.0 * float(radius) * pmax


#: a boundary vertex of a patch whose turn is within this (sine of the angle) of straight is no corner
_PATCH_STRAIGHT = 1e-15
#: corners and member faces of a patch at most
_PATCH_CORNERS = 8
_PATCH_MEMBERS = 256


@dataclass
class Patches:
    """Convex coplanar patches (:func:`convex_patches`) as the compiled kernel takes them: patch r has
    member faces ``mem[mstart[r]:mstart[r + 1]]`` and corners (face ``cface[c]``, vertex slot
    ``cvert[c]``) for c in ``cstart[r]:cstart[r + 1]`` (counter-clockwise about the members' normal),
    ``diam[r]`` the largest distance between two corners and ``wmin[r]`` the smallest altitude of a
    member triangle."""

    mstart: np.ndarray
    mem: np.ndarray
    cstart: np.ndarray
    cface: np.ndarray
    cvert: np.ndarray
    diam: np.ndarray
    wmin: np.ndarray

    @classmethod
    def empty(cls):
        z = np.zeros(0, dtype=np.int64)
        return cls(np.zeros(1, np.int64), z, np.zeros(1, np.int64), z.copy(), z.copy(), np.zeros(0), np.zeros(0))

    @property
    def n(self) -> int:
        return len(self.mstart) - 1

    def kernel_args(self):
        return (self.mstart, self.mem, self.cstart, self.cface, self.cvert, self.diam, self.wmin)


def convex_patches(faces, tri, normals, fplane, pbound, radius) -> Patches:
    """Groups of three or more faces of one coplanar patch (:func:`plane_groups`, bound under a
    quarter of the kernel's depth tolerance 1e-12 R) whose union is a convex polygon of at most
    8 corners, grown greedily from the largest faces across shared edges (a face joins if the
    polygon stays convex: every boundary vertex turns left, or within 1e-15 (sine) of straight,
    then it is no corner), then neighbouring polygons merged while their union stays convex (at
    most 256 members; on the gear this halves the patches: single triangles stop growing where
    only a whole neighbouring sliver keeps the union convex). The compiled kernel subtracts such a group's projection as one convex
    polygon where that equals the union of its faces' (see :func:`lcsim_core.clipkernel._step`).
    Hand-written: the convex decomposition libraries at hand (shapely, trimesh) do not split a
    triangulated planar region into convex unions of its own triangles."""
    F = np.asarray(faces, dtype=np.int64)
    tri = np.asarray(tri, dtype=np.float64)
    N = np.asarray(normals, dtype=np.float64)
    m = len(F)
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    ok_plane = np.flatnonzero(pbound < 0.25e-12 * float(radius))
    good = (fplane >= 0) & np.isin(fplane, ok_plane) & (area2 > 0.0)
    if not good.any():
        return Patches.empty()
    idx = np.flatnonzero(good)
    order = idx[np.lexsort((-area2[idx], fplane[idx]))]
    # directed edge -> face, within the good faces
    a = F[order].reshape(-1)
    b = np.roll(F[order], -1, axis=1).reshape(-1)
    edge_face = dict(zip(zip(a.tolist(), b.tolist()), np.repeat(order, 3).tolist()))
    assigned = np.zeros(m, dtype=bool)
    Fl = F.tolist()
    mstart, mem, cstart, cface, cvert, diam, wmin = [0], [], [0], [], [], [], []
    ref = {}
    for q in np.unique(fplane[order]).tolist():
        sel = order[fplane[order] == q]
        n = N[sel[0]]
        e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        xy = {}
        for f in sel.tolist():
            for k in range(3):
                v = Fl[f][k]
                if v not in xy:
                    xy[v] = (float(tri[f, k] @ e1), float(tri[f, k] @ e2))
                    ref[v] = (f, k)

        def turn(p, c, r):
            ax, ay = xy[c][0] - xy[p][0], xy[c][1] - xy[p][1]
            bx, by = xy[r][0] - xy[c][0], xy[r][1] - xy[c][1]
            cr = ax * by - ay * bx
            tol = _PATCH_STRAIGHT * math.sqrt((ax * ax + ay * ay) * (bx * bx + by * by))
            return 1 if cr > tol else (0 if cr >= -tol else -1)

        polys = []
        for seed in sel.tolist():
            if assigned[seed]:
                continue
            poly = list(Fl[seed])
            if turn(poly[0], poly[1], poly[2]) <= 0:       # counter-clockwise about n
                continue
            members = [seed]
            assigned[seed] = True
            tr = [turn(poly[(j - 1) % 3], poly[j], poly[(j + 1) % 3]) for j in range(3)]
            pset = set(poly)
            ncorner = 3
            i = 0
            fails = 0                  # edges tried in a row without a face joining: all of them ends it
            while fails < len(poly) and len(members) < _PATCH_MEMBERS:
                L = len(poly)
                i %= L
                va, vb = poly[i], poly[(i + 1) % L]
                g = edge_face.get((vb, va))
                ok = g is not None and not assigned[g]
                if ok:
                    fg = Fl[g]
                    c = fg[0] + fg[1] + fg[2] - va - vb
                    ok = c not in pset and c in xy
                if ok:
                    # the turns change at va, c (new) and vb only
                    ia, ib = i, (i + 1) % L
                    ta = turn(poly[(i - 1) % L], va, c)
                    tc = turn(va, c, vb)
                    tb = turn(c, vb, poly[(i + 2) % L])
                    nc = ncorner - (tr[ia] > 0) - (tr[ib] > 0) + (ta > 0) + (tc > 0) + (tb > 0)
                    ok = min(ta, tc, tb) >= 0 and nc <= _PATCH_CORNERS
                if not ok:
                    i += 1
                    fails += 1
                    continue
                tr[ia] = ta
                tr[ib] = tb
                poly.insert(i + 1, c)
                pset.add(c)
                tr.insert(i + 1, tc)
                ncorner = nc
                members.append(g)
                assigned[g] = True
                fails = 0
            polys.append([poly, members])
        # then neighbouring polygons of the plane merged where their union is still convex (growing
        # by single triangles stops where only a whole neighbour keeps it convex: fans of slivers)
        _merge_convex(polys, turn)
        for poly, members in polys:
            if poly is None:
                continue
            if len(members) < 3:
                for g in members:
                    assigned[g] = False
                continue
            n2 = len(poly)
            corners = [poly[j] for j in range(n2) if turn(poly[(j - 1) % n2], poly[j], poly[(j + 1) % n2]) > 0]
            mem.extend(members)
            mstart.append(len(mem))
            for v in corners:
                cface.append(ref[v][0])
                cvert.append(ref[v][1])
            cstart.append(len(cface))
            P = np.array([tri[ref[v][0], ref[v][1]] for v in corners])
            diam.append(float(np.max(np.linalg.norm(P[:, None] - P[None], axis=2))))
            mt = tri[members]
            el = np.linalg.norm(mt - np.roll(mt, -1, axis=1), axis=2).max(axis=1)
            wmin.append(float(np.min(area2[members] / el)))
        # faces of this plane left alone stay free for the pairs
    if len(mstart) == 1:
        return Patches.empty()
    i64 = lambda x: np.ascontiguousarray(x, dtype=np.int64)  # noqa: E731
    return Patches(i64(mstart), i64(mem), i64(cstart), i64(cface), i64(cvert), np.array(diam), np.array(wmin))


#: the planes with the most faces (at least 16 and 0.5 % of the faces) that get a front box
#: (:func:`plane_fronts`: O(faces) each)
_FRONT_PLANES = 16


def plane_fronts(tri, normals, fplane, pbound, radius, patches, two_sided):
    """What can lie in front of a plane, for the compiled kernel's cull of receivers: (box (P,2,6),
    ok (P,2) int64). For the _FRONT_PLANES planes of :func:`plane_groups` with the most faces (at least
    16 and 0.5 % of the mesh: the cull pays where a large flat region sees little in front of it) and
    each side s (0: along the plane's normal; 1: against it, two-sided meshes only), the faces of
    other planes with a vertex more than eps / 2 (eps = 1e-12 R) in front of the plane (n, d) of its
    largest face, with the whole of every convex patch (:func:`convex_patches`) one of them is in:
    ok = 1 and box = their 3-D bounding box (x0, x1, y0, y1, z0, z1, padded by 1e-9 R), or ok = 2
    where there are none; ok = 0: not computed. Every unit the kernel can take a piece from for a
    receiver f of the plane lies in that box: a triangle passes its test only with a vertex past
    eps in front of f's own plane, which is within pbound < eps / 4 of (n, d), so past eps / 2 of
    it; a pair as one quadrilateral only if both its triangles pass; a patch as one polygon only
    with a corner past eps (its member then passes). So where the box seen along D misses f's own
    box seen along D, nothing can shadow or hide f along D: the kernel skips that direction,
    without changing any result."""
    tri = np.asarray(tri, dtype=np.float64)
    N = np.asarray(normals, dtype=np.float64)
    P = len(pbound)
    box = np.zeros((P, 2, 6))
    ok = np.zeros((P, 2), dtype=np.int64)
    if P == 0:
        return box, ok
    eps = 1e-12 * float(radius)
    cnt = np.bincount(fplane[fplane >= 0], minlength=P)
    good = np.flatnonzero((pbound < 0.25 * eps) & (cnt >= max(16, len(tri) // 200)))
    good = good[np.argsort(-cnt[good], kind="stable")][:_FRONT_PLANES]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    fpatch = np.full(len(tri), -1, dtype=np.int64)
    for r in range(patches.n):
        fpatch[patches.mem[patches.mstart[r]:patches.mstart[r + 1]]] = r
    pad = 1e-9 * float(radius)
    for q in good.tolist():
        idx = np.flatnonzero(fplane == q)
        f0 = idx[np.argmax(area[idx])]
        n = N[f0]
        d = float(tri[f0] @ n @ np.ones(3)) / 3.0
        sv = tri @ n - d                                            # (m,3)
        for side, sgn in ((0, 1.0), (1, -1.0)):
            if side == 1 and not two_sided:
                continue
            front = ((sgn * sv).max(axis=1) > 0.5 * eps) & (fplane != q)
            pr = np.unique(fpatch[front])
            pr = pr[pr >= 0]
            if len(pr):
                front |= np.isin(fpatch, pr)
            front &= fplane != q
            if not front.any():
                ok[q, side] = 2
                continue
            V = tri[front].reshape(-1, 3)
            lo, hi = V.min(axis=0) - pad, V.max(axis=0) + pad
            box[q, side] = (lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])
            ok[q, side] = 1
    return box, ok


def _merge_convex(polys, turn):
    """Merge, in place, pairs of the counter-clockwise polygons ``polys`` ([vertex ids, members],
    one plane; merged-away entries get None) that share one contiguous chain of boundary edges
    while the union is convex (``turn`` >= 0 at every vertex) with at most _PATCH_CORNERS corners
    and _PATCH_MEMBERS members."""
    owner = {}
    for pid, (poly, _) in enumerate(polys):
        for i in range(len(poly)):
            owner[(poly[i], poly[(i + 1) % len(poly)])] = pid
    changed = True
    while changed:
        changed = False
        for pid in range(len(polys)):
            P, pm = polys[pid]
            if P is None:
                continue
            k = len(P)
            nbrs = {}
            for t in range(k):
                q = owner.get((P[(t + 1) % k], P[t]))
                if q is not None and q != pid:
                    nbrs.setdefault(q, []).append(t)
            for q, ts in nbrs.items():
                Q, qm = polys[q]
                if Q is None or len(pm) + len(qm) > _PATCH_MEMBERS:
                    continue
                shared = set(ts)
                starts = [t for t in ts if (t - 1) % k not in shared]
                if len(starts) != 1 or len(ts) >= k:
                    continue                    # two separate chains (a hole) or all shared
                i0 = starts[0]
                ln = len(ts)
                e = P[(i0 + ln) % k]
                s0 = P[i0]
                kq = len(Q)
                try:
                    js = Q.index(s0)
                except ValueError:
                    continue
                p_non = [P[(i0 + ln + t) % k] for t in range(k - ln + 1)]      # e ... s0
                q_non = [Q[(js + t) % kq] for t in range(kq - ln + 1)]       # s0 ... e
                if q_non[-1] != e:
                    continue
                new = p_non + q_non[1:-1]
                if len(set(new)) != len(new) or len(new) < 3:
                    continue
                n2 = len(new)
                tr = [turn(new[(j - 1) % n2], new[j], new[(j + 1) % n2]) for j in range(n2)]
                if min(tr) < 0 or sum(t > 0 for t in tr) > _PATCH_CORNERS:
                    continue
                for poly in (P, Q):
                    for t in range(len(poly)):
                        owner.pop((poly[t], poly[(t + 1) % len(poly)]), None)
                for t in range(n2):
                    owner[(new[t], new[(t + 1) % n2])] = pid
                polys[pid] = [new, pm + qm]
                polys[q] = [None, []]
                changed = True
                break


def _hull_faces(shape) -> np.ndarray:
    """(m,) bool: face lies in the plane of a convex-hull facet (its three vertices within 1e-9 of the
    mesh size of one of the 8 hull planes whose normals are nearest its own), the per-face form of
    :attr:`lcsim_core.shape.Shape.is_convex` (O(m log m))."""
    from scipy.spatial import cKDTree
    m = shape.n_faces
    try:
        eq = shape.hull.equations
    except Exception:     # flat or degenerate point set
        return np.zeros(m, dtype=bool)
    scale = float(np.ptp(shape.vertices, axis=0).max())
    tol = 1e-9 * max(scale, 1e-300)
    tree = cKDTree(eq[:, :3])
    k = min(8, len(eq))
    tri = shape.vertices[shape.faces]
    out = np.zeros(m, dtype=bool)
    for s0 in range(0, m, 1 << 16):
        e = min(m, s0 + (1 << 16))
        _, cand = tree.query(shape.normals[s0:e], k=k)
        cand = cand.reshape(e - s0, k)
        d = np.einsum("ckx,cvx->ckv", eq[cand, :3], tri[s0:e]) + eq[cand, 3][..., None]
        out[s0:e] = (np.abs(d).max(axis=2) <= tol).any(axis=1)
    return out


_CACHE: dict = {}


def _static(obj) -> _Static:
    hit = _CACHE.get(id(obj))
    if hit is None or hit.obj is not obj or hit.trivial != _Static_trivial(obj):
        if len(_CACHE) >= 8:
            _CACHE.pop(next(iter(_CACHE)))
        hit = _CACHE[id(obj)] = _Static(obj)
    return hit


def _Static_trivial(obj) -> bool:
    return isinstance(obj, Shape) and bool(obj.__dict__.get("is_convex", False)) and obj.is_closed


# --------------------------------------------------------------------------- geometry helpers


def _basis(D: np.ndarray):
    """Orthonormal (e1, e2) perpendicular to the unit rows of D (k,3)."""
    a = np.where((np.abs(D[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    e1 = np.cross(a, D)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    return e1, np.cross(D, e1)


def _sat_overlap(A: np.ndarray, B: np.ndarray, tol: float) -> np.ndarray:
    """(k,) True where the 2-D triangles A, B (k,3,2) overlap with positive area (separating
    axis theorem: no edge normal of either triangle separates them by more than -tol)."""
    ok = np.ones(len(A), dtype=bool)
    Ax, Ay, Bx, By = A[..., 0], A[..., 1], B[..., 0], B[..., 1]
    for Tx, Ty in ((Ax, Ay), (Bx, By)):
        for e in range(3):
            dx = Tx[:, (e + 1) % 3] - Tx[:, e]
            dy = Ty[:, (e + 1) % 3] - Ty[:, e]
            nn = np.sqrt(dx * dx + dy * dy)
            nn[nn == 0.0] = 1.0
            ax, ay = (-dy / nn)[:, None], (dx / nn)[:, None]
            pa = Ax * ax + Ay * ay
            pb = Bx * ax + By * ay
            ok &= (np.minimum(pa.max(axis=1), pb.max(axis=1)) - np.maximum(pa.min(axis=1), pb.min(axis=1))) > tol
    return ok


def _clip_project(V, s, D, nD, o, u, w):
    """Clip triangles V (k,3,3) to s > 0 (s (k,3) signed distances from the receiver plane),
    project along D (k,3) onto the plane (nD = n_f·D > 0) and express in the receiver's 2-D
    basis (origin o, axes u, w). Returns (coords (k,6,2), valid (k,6)) in ring order."""
    k = len(V)
    pts = np.zeros((k, 6, 3))
    sv = np.zeros((k, 6))
    valid = np.zeros((k, 6), dtype=bool)
    inside = s > 0.0
    for e in range(3):
        a, b = V[:, e], V[:, (e + 1) % 3]
        sa, sb = s[:, e], s[:, (e + 1) % 3]
        pts[:, 2 * e] = a
        sv[:, 2 * e] = sa
        valid[:, 2 * e] = inside[:, e]
        cross = inside[:, e] != inside[:, (e + 1) % 3]
        den = np.where(cross, sa - sb, 1.0)
        lam = np.where(cross, sa / den, 0.0)
        pts[:, 2 * e + 1] = a + lam[:, None] * (b - a)          # on the plane: s = 0 exactly
        valid[:, 2 * e + 1] = cross
    t = sv / nD[:, None]
    proj = pts - t[..., None] * D[:, None, :] - o[:, None, :]
    xy = np.stack([np.einsum("kvi,ki->kv", proj, u), np.einsum("kvi,ki->kv", proj, w)], axis=-1)
    return xy, valid


def _pair_g(st: _Static, j, i, L, O, rot) -> np.ndarray:
    """a_i G_ij (float64) for pairs (step j, face i): :func:`lcsim_core.render.pair_facet_terms`."""
    from lcsim_core.render import pair_facet_terms
    return pair_facet_terms(st.shape, st.face_part, st.two_sided, j, i, L, O, rot)


# --------------------------------------------------------------------------- engine


def _inputs(obj, sun_body, obs_body, part_rotations):
    from lcsim_core.render import _dirs
    L = _dirs(sun_body, "sun_body")
    O = _dirs(obs_body, "obs_body")
    if L.shape != O.shape:
        raise InputError(f"sun_body {L.shape} and obs_body {O.shape} differ", field="obs_body")
    if isinstance(obj, Shape):
        if part_rotations is not None:
            raise InputError("part_rotations given for a single Shape", field="part_rotations")
        rot = None
    elif isinstance(obj, Assembly):
        rot = obj.rotations(L) if part_rotations is None else np.asarray(part_rotations, dtype=np.float64)
        if rot.shape != (obj.n_parts, len(L), 3, 3):
            raise InputError(f"part_rotations shape {rot.shape}, expected {(obj.n_parts, len(L), 3, 3)}",
                             field="part_rotations")
        if not np.all(np.isfinite(rot)):
            raise InputError("part_rotations must be finite", field="part_rotations")
    else:
        raise InputError(f"expected a Shape or Assembly, got {type(obj).__name__}", field="shape")
    return L, O, rot


def clip_irradiance(obj, sun_body, obs_body, part_rotations=None) -> np.ndarray:
    """Î (n,) m² with exact shadows and occlusion (see the module docstring).

    ``obj`` a :class:`~lcsim_core.shape.Shape` or :class:`~lcsim_core.shape.Assembly`;
    ``sun_body``, ``obs_body`` (n,3) body-frame unit vectors object->Sun and object->observer;
    ``part_rotations`` (P,n,3,3) overrides the rotations an Assembly computes from its parts'
    motion (as in :func:`lcsim_core.render.normalized_irradiance`).
    """
    return clip_render(obj, sun_body, obs_body, part_rotations).Ihat


def clip_render(obj, sun_body, obs_body, part_rotations=None, shadows: bool = True) -> ClipOutput:
    """:func:`clip_irradiance` with its round-off bound per step, counts and timings.

    ``shadows=False`` leaves out the Sun's shadows (only what hides faces from the observer
    is clipped), as the shadowed engine's ``shadows=False``.

    Error bound per step (``error_estimate``, m²): Σ over the faces with a candidate
    occluder of a_i G_ij (:data:`CLIP_ROUNDOFF` + s_ij), s_ij the bound of the
    snap-rounded union (grid size times the perimeter of the face's pieces over its area).
    """
    from lcsim_core.render import convex_irradiance, exact_facet_sum
    t0 = time.perf_counter()
    L, O, rot = _inputs(obj, sun_body, obs_body, part_rotations)
    st = _static(obj)
    n = len(L)
    rot_all = rot
    if rot is not None and np.all(rot == np.eye(3)):
        rot = None                       # every part at its reference pose: static geometry
    timings = {"base": 0.0, "broad": 0.0, "clip": 0.0, "polygons": 0.0}
    stats = {"steps": n, "steps_clipped": 0, "triples": 0, "faces_covered": 0, "unions_numpy": 0,
             "unions_geos": 0}
    if st.two_sided:
        rr = np.broadcast_to(np.eye(3), (1, n, 3, 3)) if rot_all is None else rot_all
        base = exact_facet_sum(obj, L, O, rr)
    else:
        base = convex_irradiance(obj, L, O, rot_all)
    timings["base"] = time.perf_counter() - t0
    err = np.zeros(n)
    if st.trivial or n == 0 or st.m == 0:
        timings["total"] = time.perf_counter() - t0
        return ClipOutput(base, err, stats, timings)
    deficit = np.zeros(n)
    steps = np.arange(n)
    if st.n_parts > 1 and st.part_convex.all():
        t1 = time.perf_counter()
        steps = np.flatnonzero(_part_phase(st, L, O, rot, shadows).any(axis=(1, 2)))
        timings["broad"] += time.perf_counter() - t1
    kernel = _use_kernel(st)
    if kernel:
        per = max(1, _KERNEL_BLOCK // max(1, st.m))

        def run(jj):
            return _kernel_block(st, L, O, rot, jj, bool(shadows))
    else:
        per = max(1, _BLOCK // max(1, len(st.pairs[0]) if st.pairs is not None else st.m * 8))

        def run(jj):
            return _block(st, L, O, rot, jj, timings, bool(shadows))
    t1 = time.perf_counter()
    for s0 in range(0, len(steps), per):
        jj = steps[s0:s0 + per]
        d, e, cnt = run(jj)
        deficit[jj] += d
        err[jj] += e
        for key, v in cnt.items():
            stats[key] = stats.get(key, 0) + v
    if kernel:
        timings["kernel"] = time.perf_counter() - t1
    out = base - deficit
    # the deficit cannot exceed the sum; clamp round-off below zero
    out = np.maximum(out, 0.0)
    timings["total"] = time.perf_counter() - t0
    return ClipOutput(out, err, stats, timings)


def kernel_available() -> bool:
    """Whether the compiled narrow phase can run: numba importable and ``LCSIM_CLIP_KERNEL`` not "0"."""
    import os
    if os.environ.get("LCSIM_CLIP_KERNEL", "auto") == "0":
        return False
    try:
        import numba  # noqa: F401
    except ImportError:          # a runtime dependency; without it the numpy/GEOS path runs
        return False
    return True


def _use_kernel(st: _Static) -> bool:
    """The compiled narrow phase (:mod:`lcsim_core.clipkernel`) for everything but assemblies of
    convex parts, whose few part-to-part pairs the numpy/GEOS path below handles fast enough
    without paying numba's one-off compilation (~20-50 s on the first call on a machine: the
    default night stays free of it). ``LCSIM_CLIP_KERNEL``: "1" always, "0" never (the numpy/GEOS
    path, kept as the kernel's independent cross-check in tests/test_clip_kernel.py)."""
    import os
    if os.environ.get("LCSIM_CLIP_KERNEL", "auto") == "1":
        return True
    return kernel_available() and not (st.n_parts > 1 and st.part_convex.all())


def _kernel_threads(steps: int, faces: int) -> int:
    """Threads for a kernel call: one per core (``LCSIM_CLIP_THREADS`` overrides), one for small jobs."""
    import os
    env = os.environ.get("LCSIM_CLIP_THREADS")
    n = int(env) if env else (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count())
    return max(1, min(n, steps)) if steps * faces >= 20_000 else 1


def _kernel_block(st: _Static, L, O, rot, jj, shadows=True):
    """Deficit (c,), round-off bound (c,) and counts for the steps jj, by the compiled kernel."""
    from lcsim_core import clipkernel
    c = len(jj)
    out = np.empty((c, st.m))
    counters = np.zeros((c, 14), dtype=np.int64)
    tri, normals, recv_ok, face_part, pivots = st.kernel_arrays()
    rr = np.zeros((0, c, 3, 3)) if rot is None else np.ascontiguousarray(rot[:, jj], dtype=np.float64)
    Lc, Oc = np.ascontiguousarray(L[jj]), np.ascontiguousarray(O[jj])
    args = (tri, normals, Lc, Oc, recv_ok, face_part, st.part_convex, st.two_sided, bool(shadows),
            1e-12 * st.radius, rr, pivots, out, counters)
    workers = _kernel_threads(c, st.m)
    cap = clipkernel.FC if _FRAG_CAP is None else int(_FRAG_CAP)
    qf, qv = st.kernel_quads(_PATCHES and _PLANES) if _QUADS else (np.zeros((0, 4), np.int64),) * 2
    fplane, pbound = st.kernel_planes() if _PLANES else (np.full(st.m, -1, np.int64), np.zeros(0))
    pa = (st.kernel_patches() if (_PATCHES and _PLANES) else Patches.empty()).kernel_args()
    pa = pa + (st.kernel_fronts() if (_FRONTS and _PATCHES and _PLANES and rot is None and st.n_parts == 1)
               else (np.zeros((0, 2, 6)), np.zeros((0, 2), np.int64)))
    if workers <= 1:
        clipkernel.covered_fractions(*args, 0, c, cap, 1, qf, qv, fplane, pbound, *pa)
    else:                       # the kernel releases the GIL: interleaved steps in threads
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(workers) as ex:
            list(ex.map(lambda w: clipkernel.covered_fractions(*args, w, c, cap, workers, qf, qv, fplane, pbound,
                                                               *pa), range(workers)))
    k, f = np.nonzero(out)
    tot = counters.sum(axis=0)
    cnt = {"triples": int(tot[0]), "faces_covered": len(k), "steps_clipped": len(np.unique(k)),
           "unions_slab": int(tot[2]), "slab_pieces": int(tot[3]), "candidates_visited": int(tot[4]),
           "candidates_clipped": int(tot[5]), "fragment_overflows": int(tot[6]),
           "skipped_covered": int(tot[7]), "unions_fragments": int(tot[8]), "quads": int(tot[9]),
           "quad_fallbacks": int(tot[10]), "quads_nonconvex": int(tot[11]), "patches": int(tot[12]),
           "patch_fallbacks": int(tot[13])}
    if len(k) == 0:
        return np.zeros(c), np.zeros(c), cnt
    aG = _pair_g(st, jj[k], f, L, O, rot)
    deficit = np.bincount(k, aG * out[k, f], minlength=c)
    err = np.bincount(k, CLIP_ROUNDOFF * aG, minlength=c)
    return deficit, err, cnt


def _part_phase(st: _Static, L, O, rot, shadows=True) -> np.ndarray:
    """(n, P, P) bool: part b may shadow or hide part a at step j (bounding spheres)."""
    n, P = len(L), st.n_parts
    c = st.part_centre[None, :, :] - st.pivots[None, :, :]
    if rot is None:
        cen = np.broadcast_to(st.part_centre, (n, P, 3))
    else:
        cen = st.pivots[None] + np.einsum("pnab,npb->npa", rot, np.broadcast_to(c, (n, P, 3)))
    rad = st.part_radius
    out = np.zeros((n, P, P), dtype=bool)
    for D in ((L, O) if shadows else (O,)):
        d = cen[:, None, :, :] - cen[:, :, None, :]              # (n, a, b, 3): b - a
        along = np.einsum("nabi,ni->nab", d, D)
        perp = np.linalg.norm(d - along[..., None] * D[:, None, None, :], axis=-1)
        rs = rad[:, None] + rad[None, :]
        out |= (perp < rs) & (along > -rs)
    out &= ~np.eye(P, dtype=bool)[None]
    return out


def _pose(st: _Static, rot, jj):
    """Posed triangles (c,m,3,3) and normals (c,m,3) for steps jj (broadcast views when static)."""
    c = len(jj)
    if rot is None:
        return np.broadcast_to(st.tri, (c,) + st.tri.shape), np.broadcast_to(st.normals, (c,) + st.normals.shape)
    R = np.moveaxis(rot[:, jj], 0, 1)[:, st.face_part]           # (c,m,3,3)
    piv = st.pivots[st.face_part]                                  # (m,3)
    tri = piv[None, :, None, :] + np.einsum("cmab,mvb->cmva", R, st.tri - piv[:, None, :])
    nrm = np.einsum("cmab,mb->cma", R, st.normals)
    return tri, nrm


def _candidates(st: _Static, jj, C2, recv, occ, part_ok):
    """(step-in-block, f, g) candidate triples from the projected face centres C2 (c,m,2)."""
    c = len(jj)
    if st.pairs is not None:
        pf, pg = st.pairs
        ok = recv[:, pf] & occ[:, pg]
        if part_ok is not None:
            ok &= part_ok[:, st.face_part[pf], st.face_part[pg]]
        k, p = np.nonzero(ok)
        return k, pf[p], pg[p]
    from scipy.spatial import cKDTree
    ks, fs, gs = [], [], []
    rmax = float(st.face_radius.max())
    for k in range(c):
        fr = np.flatnonzero(recv[k])
        go = np.flatnonzero(occ[k])
        if len(fr) == 0 or len(go) == 0:
            continue
        xy = C2[k]
        tr = cKDTree(xy[fr])
        to = cKDTree(xy[go])
        sd = tr.sparse_distance_matrix(to, 2.0 * rmax, output_type="ndarray")
        if len(sd) == 0:
            continue
        f, g = fr[sd["i"]], go[sd["j"]]
        keep = (f != g) & (sd["v"] < st.face_radius[f] + st.face_radius[g])
        if part_ok is not None:
            keep &= part_ok[k, st.face_part[f], st.face_part[g]]
        else:
            same = st.face_part[f] == st.face_part[g]
            keep &= ~(same & st.part_convex[st.face_part[f]])
        ks.append(np.full(keep.sum(), k))
        fs.append(f[keep])
        gs.append(g[keep])
    if not ks:
        z = np.zeros(0, dtype=np.int64)
        return z, z, z
    return np.concatenate(ks), np.concatenate(fs), np.concatenate(gs)


def _block(st: _Static, L, O, rot, jj, timings, shadows=True):
    """Deficit (c,), error bound (c,) and counts for the steps jj."""
    import shapely
    t1 = time.perf_counter()
    c = len(jj)
    tri, nrm = _pose(st, rot, jj)
    Lj, Oj = L[jj], O[jj]
    nl = np.einsum("cmi,ci->cm", nrm, Lj)
    no = np.einsum("cmi,ci->cm", nrm, Oj)
    flip = np.where(no < 0.0, -1.0, 1.0) if st.two_sided else None
    if st.two_sided:
        recv = (nl * flip > 0.0) & (no != 0.0)
        occ_l = occ_o = np.ones_like(recv)
    else:
        recv = (nl > 0.0) & (no > 0.0)
        occ_l, occ_o = nl > 0.0, no > 0.0
        if st.hull_face is not None:
            recv &= ~st.hull_face[None, :]
    part_ok = None
    if st.n_parts > 1 and st.part_convex.all():
        part_ok = _part_phase(st, Lj, Oj, None if rot is None else rot[:, jj], shadows)
    eps = 1e-12 * st.radius
    cen3 = None
    K, F, Gf, DIR = [], [], [], []
    for d_id, (D, occ) in enumerate(((L, occ_l), (O, occ_o))):
        if d_id == 0 and not shadows:
            continue
        # every face projected perpendicular to the ray, per step: (c,m,3,2), centres (c,m,2)
        e1, e2 = _basis(D[jj])
        if rot is not None and cen3 is None:
            cen3 = tri.mean(axis=2)
        P2 = np.stack([np.einsum("cmvi,ci->cmv", tri, e1), np.einsum("cmvi,ci->cmv", tri, e2)], axis=-1)
        C2 = P2.mean(axis=2)
        lo2, hi2 = P2.min(axis=2), P2.max(axis=2)
        k, f, g = _candidates(st, jj, C2, recv, occ, part_ok)
        if len(k) == 0:
            continue
        # bounding circles of the projections (radius about the centroid, unchanged by rotation)
        dc = C2[k, f] - C2[k, g]
        rs = st.face_radius[f] + st.face_radius[g]
        keep = np.einsum("ki,ki->k", dc, dc) < rs * rs
        k, f, g = k[keep], f[keep], g[keep]
        # cheap depth tests on the bounding spheres first: g not wholly behind f along the
        # ray, and g's sphere reaching in front of f's plane
        cg = cen3[k, g] if rot is not None else st.centroid[g]
        cf = cen3[k, f] if rot is not None else st.centroid[f]
        rs = st.face_radius[f] + st.face_radius[g]
        keep = np.einsum("ki,ki->k", cg - cf, D[jj][k]) > -rs
        nf0 = (nrm[k, f] if rot is not None else st.normals[f])
        if flip is not None:
            nf0 = nf0 * flip[k, f][:, None]
        keep &= np.einsum("ki,ki->k", cg - cf, nf0) > -st.face_radius[g]
        k, f, g = k[keep], f[keep], g[keep]
        # depth: g must reach in front of f's plane
        if rot is None:              # static geometry: plane offsets once per face
            n_f = st.normals[f] if flip is None else st.normals[f] * flip[k, f][:, None]
            d_f = st.plane_d[f] if flip is None else st.plane_d[f] * flip[k, f]
            Vg = st.tri[g]
        else:
            n_f = nrm[k, f] if flip is None else nrm[k, f] * flip[k, f][:, None]
            d_f = np.einsum("ki,ki->k", tri[k, f, 0], n_f)
            Vg = tri[k, g]
        s = np.einsum("kvi,ki->kv", Vg, n_f) - d_f[:, None]
        keep = s.max(axis=1) > eps
        k, f, g = k[keep], f[keep], g[keep]
        if len(k) == 0:
            continue
        # overlap of the projections perpendicular to the ray: boxes, then separating axes
        keep = np.all(np.minimum(hi2[k, f], hi2[k, g]) - np.maximum(lo2[k, f], lo2[k, g]) > eps, axis=1)
        k, f, g = k[keep], f[keep], g[keep]
        A, B = P2[k, f], P2[k, g]
        keep = _sat_overlap(A, B, eps)
        K.append(k[keep])
        F.append(f[keep])
        Gf.append(g[keep])
        DIR.append(np.full(keep.sum(), d_id))
    timings["broad"] += time.perf_counter() - t1
    deficit, err = np.zeros(c), np.zeros(c)
    if not K or sum(len(x) for x in K) == 0:
        return deficit, err, {}
    t2 = time.perf_counter()
    k, f, g, dr = (np.concatenate(x) for x in (K, F, Gf, DIR))
    n_f = nrm[k, f] if flip is None else nrm[k, f] * flip[k, f][:, None]
    Vf = tri[k, f]
    o = Vf[:, 0]
    u = Vf[:, 1] - o
    u /= np.linalg.norm(u, axis=1)[:, None]
    w = np.cross(n_f, u)
    Vg = tri[k, g]
    s = np.einsum("kvi,ki->kv", Vg - o[:, None, :], n_f)
    D = np.where((dr == 0)[:, None], Lj[k], Oj[k])
    nD = np.einsum("ki,ki->k", n_f, D)
    xy, valid = _clip_project(Vg, s, D, nD, o, u, w)
    # compact the valid vertices to the front of each ring (their order is the ring's)
    cnt = valid.sum(axis=1)
    order = np.argsort(~valid, axis=1, kind="stable")
    xs = np.take_along_axis(xy, order[..., None], axis=1)[:, :4]
    # the receiver triangle in the same 2-D basis (counter-clockwise unless the normal was flipped)
    rf = Vf - o[:, None, :]
    rxy = np.stack([np.einsum("kvi,ki->kv", rf, u), np.einsum("kvi,ki->kv", rf, w)], axis=-1)
    # clip each (convex) shadow polygon to the (convex) receiver triangle in numpy
    pc, pn = _clip_convex(xs, cnt, rxy)
    piece = np.abs(_shoelace(pc, pn))
    tri_area = np.abs(_shoelace(rxy, np.full(len(rxy), 3)))
    keep = (pn >= 3) & (piece > 1e-15 * tri_area)
    d_tri = rxy
    k, f, pc, pn, piece, tri_area, d_tri, dr = (x[keep] for x in (k, f, pc, pn, piece, tri_area, d_tri, dr))
    timings["clip"] += time.perf_counter() - t2
    if len(k) == 0:
        return deficit, err, {}
    t3 = time.perf_counter()
    # groups: one per (step, receiver face); sorted so each group is contiguous
    key = k.astype(np.int64) * st.m + f
    srt = np.argsort(key, kind="stable")
    k, f, pc, pn, piece, tri_area, key, d_tri, dr = (x[srt] for x in (k, f, pc, pn, piece, tri_area, key, d_tri,
                                                                     dr))
    gkey, first, grp, counts = np.unique(key, return_index=True, return_inverse=True, return_counts=True)
    area = np.zeros(len(gkey))
    snap_err = np.zeros(len(gkey))
    stats_ie = [0, 0]
    np.maximum.at(area, grp, piece)
    full = area >= (1.0 - 1e-12) * tri_area[first]                 # one piece covers the whole face
    multi = np.flatnonzero((counts > 1) & ~full)
    if len(multi):
        # inclusion-exclusion in numpy where it is exact: if the Sun pieces of a face are
        # pairwise disjoint and so are its observer pieces, |union| = sum of the pieces minus
        # the sum of the Sun-observer pairwise intersections (convex: clipped in numpy)
        # (pairs grow as the square of the pieces: large groups go to GEOS directly)
        small = multi[counts[multi] <= _PAIRS_MAX_PIECES]
        ok_g, area_g = _union_by_pairs(grp, small, pc, pn, piece, dr, tri_area[first], len(gkey))
        area[small[ok_g]] = area_g[ok_g]
        stats_ie[0] += int(ok_g.sum())
        multi = np.setdiff1d(multi, small[ok_g])
    if len(multi):
        stats_ie[1] += len(multi)
        msel = np.isin(grp, multi)
        sel = np.arange(pc.shape[1])[None, :] < pn[msel][:, None]
        ring = np.repeat(np.arange(msel.sum()), pn[msel])
        polys = shapely.polygons(shapely.linearrings(pc[msel][sel], indices=ring))
        bad = ~shapely.is_valid(polys)              # slivers with repeated or collinear vertices
        if bad.any():
            polys[bad] = shapely.make_valid(polys[bad])
        remap = np.full(len(gkey), -1)
        remap[multi] = np.arange(len(multi))
        coll = shapely.geometrycollections(polys, indices=remap[grp[msel]])
        # snap-rounded union (GEOS OverlayNG on a grid of 1e-12 of the face size): the plain
        # float overlay can return a wrong union of near-degenerate slivers without an error
        h = np.abs(d_tri[first[multi]]).max(axis=(1, 2))
        grid = _GRID * h
        area[multi] = shapely.area(_union_each(coll, grid))
        # snapping moves every vertex by at most grid / sqrt(2): area change <= grid x perimeter
        perim = np.zeros(len(gkey))
        np.add.at(perim, grp[msel], _perimeter(pc[msel], pn[msel]))
        snap_err[multi] = grid[:] * perim[multi] / np.maximum(tri_area[first[multi]], 1e-300)
    if _DEBUG is not None:
        _DEBUG.append(dict(locals()))
    frac_cov = np.clip(area / np.maximum(tri_area[first], 1e-300), 0.0, 1.0)
    frac_cov[full] = 1.0
    gk, gf = gkey // st.m, gkey % st.m
    aG = _pair_g(st, jj[gk], gf, L, O, rot)
    np.add.at(deficit, gk, aG * frac_cov)
    np.add.at(err, gk, (CLIP_ROUNDOFF + snap_err) * aG)
    timings["polygons"] += time.perf_counter() - t3
    return deficit, err, {"triples": len(k), "faces_covered": len(gkey), "steps_clipped": len(np.unique(gk)),
                          "unions_numpy": stats_ie[0], "unions_geos": stats_ie[1]}


def _pairs_within(grp, sel_groups, n_groups):
    """(i, j) index pairs i < j of the pieces (sorted by group) in the same group, for the
    groups ``sel_groups``."""
    want = np.zeros(n_groups, dtype=bool)
    want[sel_groups] = True
    idx = np.flatnonzero(want[grp])
    g = grp[idx]
    start = np.searchsorted(g, g, side="left")
    end = np.searchsorted(g, g, side="right")
    del start
    npart = end - (np.arange(len(idx)) + 1)                        # partners after i in its group
    i = np.repeat(np.arange(len(idx)), npart)
    off = np.arange(len(i)) - np.repeat(np.cumsum(npart) - npart, npart)
    j = i + 1 + off
    return idx[i], idx[j]


def _union_by_pairs(grp, groups, pc, pn, piece, dr, face_area, n_groups):
    """Union area of the pieces of each group in ``groups`` by inclusion-exclusion over pairs,
    exact when the pieces of each family (Sun, observer) are pairwise disjoint.
    Returns (ok (len(groups),) bool, area (len(groups),))."""
    i, j = _pairs_within(grp, groups, n_groups)
    ov = np.zeros(len(i))
    # bounding boxes first: most pairs of a face's pieces do not even touch
    live = np.arange(pc.shape[1])[None, :] < pn[:, None]
    lo = np.where(live[..., None], pc, np.inf).min(axis=1)
    hi = np.where(live[..., None], pc, -np.inf).max(axis=1)
    tol_len = 1e-12 * np.sqrt(face_area[grp[i]])
    near = np.all(np.minimum(hi[i], hi[j]) - np.maximum(lo[i], lo[j]) > tol_len[:, None], axis=1)
    if near.any():
        ii, jj = i[near], j[near]
        w = int(max(pn[ii].max(), pn[jj].max()))
        P, cnt = _clip_convex(pc[ii, :w], pn[ii], pc[jj, :w], pn[jj])
        ov[near] = np.abs(_shoelace(P, cnt))
    same = dr[i] == dr[j]
    tol = 1e-12 * face_area[grp[i]]
    bad = np.zeros(n_groups, dtype=bool)
    bad[grp[i[same & (ov > tol)]]] = True
    tot = np.zeros(n_groups)
    np.add.at(tot, grp, piece)
    cross = np.zeros(n_groups)
    np.add.at(cross, grp[i[~same]], ov[~same])
    return ~bad[groups], (tot - cross)[groups]


def _shoelace(P, cnt):
    """Signed area of the rings P (k,S,2) with cnt (k,) leading valid vertices."""
    S = P.shape[1]
    idx = np.arange(S)[None, :]
    succ = np.where(idx >= cnt[:, None] - 1, 0, idx + 1)
    succ = np.where(idx < cnt[:, None], succ, idx)                 # padding pairs with itself: 0
    Q = np.take_along_axis(P, succ[..., None], axis=1)
    return 0.5 * np.sum(P[..., 0] * Q[..., 1] - Q[..., 0] * P[..., 1], axis=1)


def _clip_convex(P, cnt, T, tcnt=None):
    """Clip convex rings P (k,S,2) (cnt valid leading vertices) to the convex rings T (k,S2,2)
    (tcnt leading vertices; all 3 when omitted: triangles) (Sutherland-Hodgman, vectorised):
    returns (rings (k,S',2), counts (k,))."""
    if tcnt is None:
        tcnt = np.full(len(T), T.shape[1])
    tarea = _shoelace(T, tcnt)
    orient = np.sign(tarea)
    for e in range(T.shape[1]):
        act = e < tcnt
        nxt = np.where(e + 1 >= tcnt, 0, e + 1)
        a, b = T[:, e], T[np.arange(len(T)), nxt]
        d = b - a
        # an edge shorter than 1e-9 of the clipper's size (a repeated vertex) has a round-off direction:
        # not a clip line (as in lcsim_core.clipkernel._clip_convex)
        act = act & (np.einsum("ki,ki->k", d, d) > 1e-18 * np.abs(tarea))
        nrm = orient[:, None] * np.stack([-d[:, 1], d[:, 0]], axis=1)   # inward normal
        nrm[~act] = 0.0                                                 # no edge: all inside
        S = P.shape[1]
        idx = np.arange(S)[None, :]
        live = idx < cnt[:, None]
        dist = np.einsum("ksi,ki->ks", P - a[:, None, :], nrm)
        inside = (dist >= 0.0) & live
        succ = np.where(idx >= cnt[:, None] - 1, 0, idx + 1)
        succ = np.where(live, succ, idx)
        Pn = np.take_along_axis(P, succ[..., None], axis=1)
        dn = np.take_along_axis(dist, succ, axis=1)
        inn = np.take_along_axis(inside, succ, axis=1)
        cross = live & (inside != inn)
        den = np.where(cross, dist - dn, 1.0)
        lam = np.where(cross, dist / den, 0.0)
        X = P + lam[..., None] * (Pn - P)
        out = np.empty((len(P), 2 * S, 2))
        out[:, 0::2] = P
        out[:, 1::2] = X
        ok = np.empty((len(P), 2 * S), dtype=bool)
        ok[:, 0::2] = inside
        ok[:, 1::2] = cross
        cnt = ok.sum(axis=1)
        order = np.argsort(~ok, axis=1, kind="stable")
        width = max(int(cnt.max(initial=0)), 1)
        P = np.take_along_axis(out, order[:, :width, None], axis=1)
    return P, cnt


def _union_each(collections, grid):
    """Element-wise snap-rounded union of an array of geometry collections (GEOS unary union
    with a grid size per element; shapely's ufunc behind :func:`shapely.union_all`)."""
    import shapely
    lib = getattr(shapely, "lib", None)
    if lib is not None and hasattr(lib, "unary_union_prec"):
        return lib.unary_union_prec(collections, grid)
    return np.array([shapely.union_all(shapely.get_parts(c), grid_size=float(g))
                     for c, g in zip(collections, grid)], dtype=object)


def _perimeter(P, cnt):
    """Perimeter of the rings P (k,S,2) with cnt (k,) leading valid vertices."""
    S = P.shape[1]
    idx = np.arange(S)[None, :]
    succ = np.where(idx >= cnt[:, None] - 1, 0, idx + 1)
    succ = np.where(idx < cnt[:, None], succ, idx)
    Q = np.take_along_axis(P, succ[..., None], axis=1)
    return np.linalg.norm(Q - P, axis=-1).sum(axis=1)
