"""Triangle meshes with per-face materials, and objects made of rigid parts.

A :class:`Shape` wraps a :class:`trimesh.Trimesh` in the object's body frame
(metres) and caches what the light curve engines and the inversion need
(thesis 2.1.5.2): outward unit normals n_i (2.11), areas a_i (2.12), supports
h_i = n_i . x_i (2.13), volume (2.14), the Extended Gaussian Image a_i n_i
(2.15) and convexity. Each face carries a material (``lcsim_core.brdf.Material``)
through ``material_index`` into ``materials``.

Meshes are checked when a Shape is made. Problems are never passed on
silently: NaN/inf vertices and empty meshes raise :class:`InputError`;
zero-area faces are dropped, inconsistent or inward winding is fixed with
trimesh, open or non-manifold surfaces are kept but flagged; each of these
emits a named :class:`MeshWarning` subclass saying what was changed.

An :class:`Assembly` is an object made of rigid :class:`Part` s (a bus and
its solar panels, say). Each part has its own rotation relative to the bus
per time step: fixed, or turning about an axis to face the Sun with an
optional offset angle (the solar-panel offset of the albedo-area paper,
seed 001 eq 19). The engines in :mod:`lcsim_core.render` take an Assembly and
the per-time part rotations.
"""
from __future__ import annotations

import math

import warnings
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import trimesh

from lcsim_core.errors import InputError

__all__ = [
    "MeshWarning", "DegenerateFacesWarning", "FlippedNormalsWarning", "OpenMeshWarning",
    "MissingMaterialWarning", "Shape", "Part", "Assembly", "load_obj", "axis_angle_matrix",
    "default_material",
]


class MeshWarning(UserWarning):
    """Base class: a mesh was repaired or has a property the engines must know about."""


class DegenerateFacesWarning(MeshWarning):
    """Zero-area faces were removed (they carry no area, normal or light)."""


class FlippedNormalsWarning(MeshWarning):
    """Face winding was inconsistent or inward and was fixed so that normals point outward."""


class OpenMeshWarning(MeshWarning):
    """The surface is open or non-manifold: volume and convexity are undefined, shadows need rendering."""


class MissingMaterialWarning(MeshWarning):
    """The OBJ's material library could not be read; faces got the default material."""


def default_material():
    """Lambertian with C_d = 1: the albedo-area convention (Î is then an albedo-area)."""
    from lcsim_core.brdf import Material
    return Material("default_lambertian_cd1", "lambertian", {"C_d": 1.0})


# --------------------------------------------------------------------------- Shape


class Shape:
    """A triangle mesh in the body frame with per-face materials.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Vertices in metres, body frame. The mesh is checked and repaired as the
        module docstring says; pass ``repair=False`` to only check (then a
        repair that would be needed raises InputError instead).
    materials : sequence of Material, optional
        Distinct materials; default one :func:`default_material`.
    material_index : (m,) int, optional
        Index into ``materials`` per face; default all zeros.
    name, source : str
        For messages (source is the file the mesh came from).
    """

    def __init__(self, mesh: trimesh.Trimesh, materials: Sequence | None = None,
                 material_index: np.ndarray | None = None, *, name: str = "shape",
                 source: str | None = None, repair: bool = True):
        self.name = name
        self.source = source or name
        if materials is None:
            materials = [default_material()]
        self.materials = tuple(materials)
        m = len(mesh.faces)
        if material_index is None:
            material_index = np.zeros(m, dtype=np.int64)
        material_index = np.asarray(material_index, dtype=np.int64)
        if material_index.shape != (m,):
            raise InputError(f"material_index has shape {material_index.shape}, expected ({m},)",
                             source=self.source, field="material_index")
        if m and (material_index.min() < 0 or material_index.max() >= len(self.materials)):
            raise InputError("material_index points outside the materials list",
                             source=self.source, field="material_index")
        self.mesh, self.material_index = _check_and_repair(mesh, material_index, self.source, repair)

    # -- raw geometry
    @property
    def vertices(self) -> np.ndarray:
        """(V,3) float64 vertex positions, m."""
        return self.mesh.vertices

    @property
    def faces(self) -> np.ndarray:
        """(m,3) int vertex indices, counter-clockwise seen from outside."""
        return self.mesh.faces

    @property
    def n_faces(self) -> int:
        return len(self.mesh.faces)

    @cached_property
    def normals(self) -> np.ndarray:
        """(m,3) outward unit face normals (2.11)."""
        return np.asarray(self.mesh.face_normals, dtype=np.float64)

    @cached_property
    def areas(self) -> np.ndarray:
        """(m,) face areas, m² (2.12)."""
        return np.asarray(self.mesh.area_faces, dtype=np.float64)

    @cached_property
    def supports(self) -> np.ndarray:
        """(m,) supports h_i = n_i . v_i1, m (2.13): signed distance of each face plane from the origin."""
        return np.einsum("ij,ij->i", self.normals, self.mesh.vertices[self.mesh.faces[:, 0]])

    @cached_property
    def is_closed(self) -> bool:
        """True when the surface is watertight with consistent winding."""
        return bool(self.mesh.is_watertight and self.mesh.is_winding_consistent)

    @cached_property
    def volume(self) -> float:
        """Enclosed volume, m³ (2.14: (1/3) Σ h_i a_i); NaN for an open surface."""
        if not self.is_closed:
            return float("nan")
        return float(np.dot(self.supports, self.areas) / 3.0)

    @cached_property
    def egi(self) -> np.ndarray:
        """(m,3) Extended Gaussian Image rows a_i n_i (2.15); they sum to 0 for a closed mesh."""
        return self.normals * self.areas[:, None]

    @cached_property
    def hull(self):
        """scipy ConvexHull of the vertices (Qhull, O(V log V)); computed once per Shape."""
        from scipy.spatial import ConvexHull
        return ConvexHull(self.vertices)

    @cached_property
    def is_convex(self) -> bool:
        """True when closed and every face plane has the whole mesh behind it.

        Tested against the convex hull (computed once, :attr:`hull`): every face must lie
        in the plane of a hull facet, i.e. all three of its vertices within 1e-9 of the
        mesh size of the plane of one of the 8 hull facets whose normals are nearest to
        its own (KD-tree). A hull facet plane has every vertex behind it, so this is the
        direct test "n_i . x <= h_i + tol for all x" without the V x m products:
        O(m log m) time and O(m) memory, so 10^6-face meshes are checked in seconds.
        Coplanar triangulations count as convex. A convex mesh cannot shadow itself.
        """
        if not self.is_closed:
            return False
        from scipy.spatial import cKDTree
        scale = float(np.ptp(self.vertices, axis=0).max())
        tol = 1e-9 * max(scale, 1e-300)
        try:
            eq = self.hull.equations                                  # (h,4): n . x + off <= 0 inside
        except Exception:  # flat or degenerate point set (Qhull error): a closed mesh cannot be flat
            return False
        tree = cKDTree(eq[:, :3])
        k = min(8, len(eq))
        tri = self.vertices[self.faces]                               # (m,3,3)
        ok = np.zeros(self.n_faces, dtype=bool)
        for s in range(0, self.n_faces, 1 << 16):                    # chunks keep temporaries small
            e = min(self.n_faces, s + (1 << 16))
            _, cand = tree.query(self.normals[s:e], k=k)
            cand = cand.reshape(e - s, k)
            n_c, off_c = eq[cand, :3], eq[cand, 3]                    # (c,k,3), (c,k)
            d = np.einsum("ckx,cvx->ckv", n_c, tri[s:e]) + off_c[..., None]
            ok[s:e] = (np.abs(d).max(axis=2) <= tol).any(axis=1)
            if not ok[s:e].all():
                return False
        return True

    @cached_property
    def bounding_radius(self) -> float:
        """Largest vertex distance from the body origin, m (sets the render frustum)."""
        return float(np.linalg.norm(self.vertices, axis=1).max())

    def face_materials(self) -> list:
        """The Material of every face (length m)."""
        return [self.materials[k] for k in self.material_index]

    def with_materials(self, materials: Sequence, material_index: np.ndarray | None = None) -> "Shape":
        """A copy with other materials (same mesh)."""
        return Shape(self.mesh.copy(), materials, self.material_index if material_index is None
                     else material_index, name=self.name, source=self.source)

    def __repr__(self) -> str:
        return (f"Shape({self.name!r}, faces={self.n_faces}, closed={self.is_closed}, "
                f"convex={self.is_convex}, materials={[m.name for m in self.materials]})")


def _check_and_repair(mesh: trimesh.Trimesh, material_index: np.ndarray, source: str, repair: bool):
    """Validate a mesh; return (repaired mesh copy, material_index) or raise InputError."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(f) == 0:
        raise InputError("mesh has no triangles", source=source)
    if not np.all(np.isfinite(v)):
        bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
        raise InputError(f"{len(bad)} vertices are NaN or infinite (first: vertex {bad[0] + 1})",
                         source=source, field="v")
    if f.min() < 0 or f.max() >= len(v):
        raise InputError("a face references a vertex that does not exist", source=source, field="f")
    m = trimesh.Trimesh(vertices=v, faces=f, process=False)
    m.merge_vertices()
    # zero-area faces: area below 1e-12 of the mesh's squared size
    scale = float(np.ptp(v, axis=0).max()) or 1.0
    good = m.area_faces > 1e-12 * scale * scale
    if not good.all():
        if not repair:
            raise InputError(f"{int((~good).sum())} faces have zero area", source=source, field="f")
        warnings.warn(f"{source}: removed {int((~good).sum())} zero-area faces", DegenerateFacesWarning,
                      stacklevel=3)
        m.update_faces(good)
        m.remove_unreferenced_vertices()
        material_index = material_index[good]
        if len(m.faces) == 0:
            raise InputError("every face has zero area", source=source, field="f")
    # winding: consistent and outward (trimesh.repair.fix_normals keeps face order)
    closed = bool(m.is_watertight)
    before = m.faces.copy()
    if not m.is_winding_consistent or (closed and m.volume < 0):
        if not repair:
            raise InputError("face winding is inconsistent or inward", source=source, field="f")
        m = trimesh.Trimesh(m.vertices, _orient_faces(m), process=False)
        flipped = int(np.any(before != m.faces, axis=1).sum())
        warnings.warn(f"{source}: flipped the winding of {flipped} faces so that normals point outward",
                      FlippedNormalsWarning, stacklevel=3)
    if not (m.is_watertight and m.is_winding_consistent):
        edges = m.edges_sorted
        _, counts = np.unique(edges, axis=0, return_counts=True)
        warnings.warn(f"{source}: surface is open or non-manifold ({int((counts == 1).sum())} boundary "
                      f"edges, {int((counts > 2).sum())} edges shared by more than two faces); volume "
                      f"and convexity are undefined and light curves need the shadowed engine",
                      OpenMeshWarning, stacklevel=3)
    return m, material_index


def _orient_faces(m: trimesh.Trimesh) -> np.ndarray:
    """Faces re-wound consistently (breadth-first over edge neighbours) and outward.

    Each connected component is oriented like its first face, then flipped as a
    whole if its signed volume is negative (for an open component, "outward" is
    not defined and it keeps its first face's winding).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    faces = m.faces.copy()
    adj = m.face_adjacency                                   # (k,2) face pairs sharing an edge
    edge = m.face_adjacency_edges                             # (k,2) the shared vertices (u, v)

    def runs_forward(f, u, v):                                # does face f contain u -> v?
        tri = faces[f]
        nxt = np.roll(tri, -1, axis=1)
        return np.any((tri == u[:, None]) & (nxt == v[:, None]), axis=1)

    consistent = runs_forward(adj[:, 0], edge[:, 0], edge[:, 1]) != runs_forward(adj[:, 1], edge[:, 0],
                                                                                  edge[:, 1])
    n = len(faces)
    w = np.where(consistent, 1, 2)                            # 2 marks "neighbour must be flipped"
    graph = coo_matrix((np.r_[w, w], (np.r_[adj[:, 0], adj[:, 1]], np.r_[adj[:, 1], adj[:, 0]])),
                       shape=(n, n)).tocsr()
    ncomp, label = connected_components(graph, directed=False)
    flip = np.zeros(n, dtype=bool)
    for c in range(ncomp):
        root = int(np.flatnonzero(label == c)[0])
        order, pred = breadth_first_order(graph, root, directed=False, return_predecessors=True)
        for f in order[1:]:
            p = pred[f]
            flip[f] = flip[p] ^ (graph[p, f] == 2)
    faces[flip] = faces[flip][:, ::-1]
    tri = m.vertices[faces]
    signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
    for c in range(ncomp):
        sel = label == c
        if signed[sel].sum() < 0:
            faces[sel] = faces[sel][:, ::-1]
    return faces


# --------------------------------------------------------------------------- OBJ loading


def load_obj(path: str | Path, material_table: Mapping | None = None, thesis_rgb: bool = False,
             default=None, name: str | None = None) -> Shape:
    """Load a Wavefront OBJ (+MTL) into a :class:`Shape` with per-face materials.

    Parameters
    ----------
    path : OBJ file. Its ``mtllib`` is read from beside it.
    material_table : mapping MTL material name -> ``Material``, the normal way to
        give faces their BRDFs. A name in the OBJ that is missing from the table
        raises InputError unless ``default`` is given.
    thesis_rgb : the thesis convention (2.6.3): a Phong BRDF with C_d = R and
        C_s = 1 - R from the red channel R of the MTL diffuse colour ``Kd``,
        exponent n from ``Ns`` (1 if absent). Used for names not in the table.
    default : Material for faces with no material or an unknown one; when
        None, :func:`default_material`. Faces get it silently only when no
        table and no ``thesis_rgb`` were asked for.

    A missing or unreadable MTL file emits :class:`MissingMaterialWarning` and
    all faces get ``default``; with ``thesis_rgb`` or a table this is an error
    (the caller asked for material data that is not there).
    """
    from lcsim_core.brdf import Material

    path = Path(path)
    if not path.is_file():
        raise InputError("OBJ file not found", source=str(path))
    text = path.read_text(errors="replace")
    mtllibs = [ln.split(None, 1)[1].strip() for ln in text.splitlines()
               if ln.startswith("mtllib") and len(ln.split(None, 1)) == 2]
    missing = [lib for lib in mtllibs if not (path.parent / lib).is_file()]
    with open(path) as fh:
        try:
            loaded = trimesh.exchange.obj.load_obj(
                fh, resolver=trimesh.resolvers.FilePathResolver(str(path)),
                group_material=True, maintain_order=True)
        except Exception as exc:  # trimesh raises assorted types on garbage
            raise InputError(f"cannot parse OBJ: {exc}", source=str(path)) from exc
    geoms = loaded.get("geometry", {}) if isinstance(loaded, dict) else {}
    if not geoms:
        raise InputError("OBJ has no faces", source=str(path))
    if missing:
        if material_table is not None or thesis_rgb:
            raise InputError(f"material library {missing[0]!r} not found beside the OBJ",
                             source=str(path), field="mtllib")
        warnings.warn(f"{path}: material library {missing[0]!r} not found; all faces get the default "
                      f"material", MissingMaterialWarning, stacklevel=2)
    user_default = default is not None
    default = default_material() if default is None else default

    materials: list = []
    index_of: dict[str, int] = {}
    verts, faces, mat_idx = [], [], []
    offset = 0
    for gname, g in geoms.items():
        visual = g.get("visual")
        mat = getattr(visual, "material", None) if visual is not None else None
        mname = getattr(mat, "name", None) if mat is not None else None
        if mname is not None and material_table is not None and mname in material_table:
            key, material = mname, material_table[mname]
        elif mname is not None and thesis_rgb:
            kw = getattr(mat, "kwargs", {}) or {}
            kd = kw.get("kd")
            r = float(kd[0]) if kd is not None else float(np.asarray(mat.diffuse)[0]) / 255.0
            ns = float(kw.get("ns", 1.0))
            if not 0.0 <= r <= 1.0:
                raise InputError(f"material {mname!r}: red channel {r} outside [0, 1]", source=str(path),
                                 field="Kd")
            mtl_src = str(path.parent / mtllibs[0]) if mtllibs else str(path)
            if not math.isfinite(ns):
                raise InputError(f"material {mname!r}: Ns {ns} is not a finite number", source=mtl_src, field="Ns")
            try:
                material = Material(mname, "phong", {"C_d": r, "C_s": 1.0 - r, "n": ns})
            except InputError as exc:      # an out-of-range Ns: name the MTL file and the material
                raise InputError(f"material {mname!r}: {exc.bare_message}", source=mtl_src,
                                 field="Ns" if exc.field == "n" else exc.field) from None
            key = f"thesis_rgb:{mname}"
        elif mname is not None and material_table is not None and not user_default:
            raise InputError(f"material {mname!r} is not in the material table (pass default= to "
                             f"allow it)", source=str(path), field="usemtl")
        else:
            key, material = "__default__", default
        if key not in index_of:
            index_of[key] = len(materials)
            materials.append(material)
        v = np.asarray(g["vertices"], dtype=np.float64)
        f = _triangulate_polygons(g["faces"], str(path))
        verts.append(v)
        faces.append(f + offset)
        mat_idx.append(np.full(len(f), index_of[key]))    # one entry per triangle, after triangulation
        offset += len(v)
    mesh = trimesh.Trimesh(np.vstack(verts), np.vstack(faces), process=False)
    return Shape(mesh, materials, np.concatenate(mat_idx), name=name or path.stem, source=str(path))


def _triangulate_polygons(faces, source: str) -> np.ndarray:
    """Triangles (m, 3) from the faces trimesh's OBJ reader returns: triangles as they are, quads
    and n-gons (an (m, k) array, or rows of different lengths) as fans (v0, vi, vi+1), the split
    trimesh itself uses for mixed n-gons, so each polygon's material covers all of its triangles."""
    try:
        f = np.asarray(faces, dtype=np.int64)
        rows = None if f.ndim == 2 else [np.asarray(r, dtype=np.int64).ravel() for r in faces]
    except (ValueError, TypeError):
        rows = [np.asarray(r, dtype=np.int64).ravel() for r in faces]
    if rows is None:
        if f.shape[1] == 3:
            return f
        rows = list(f)
    tris = []
    for r in rows:
        if r.size < 3:
            raise InputError(f"a face has {r.size} vertices; faces need at least 3", source=source, field="f")
        tris.extend((r[0], r[i], r[i + 1]) for i in range(1, r.size - 1))
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


# --------------------------------------------------------------------------- parts


def axis_angle_matrix(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Rotation matrices (n,3,3) turning vectors by ``angle_rad`` (n,) about the unit ``axis`` (3,) (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    th = np.atleast_1d(np.asarray(angle_rad, dtype=np.float64))
    c, s = np.cos(th), np.sin(th)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return (np.eye(3)[None] + s[:, None, None] * K[None]
            + (1.0 - c)[:, None, None] * (K @ K)[None])


@dataclass(frozen=True)
class Part:
    """A rigid part of an :class:`Assembly`, with its own rotation relative to the bus.

    ``shape`` is the part in the body frame at its reference pose. The part
    turns about ``axis`` (unit, body frame) through ``pivot`` (m):

    - ``tracking="fixed"``: by the constant ``angle_rad`` (0 for the bus);
    - ``tracking="sun"``: so that ``normal`` (the face normal that should see
      the Sun, perpendicular to ``axis``) points at the Sun's projection onto
      the plane perpendicular to the axis, then further by ``angle_rad`` (the
      solar-panel offset angle, seed 001 eq 19). When the Sun lies along the
      axis the tracking angle is undefined and 0 is used.
    """

    name: str
    shape: Shape
    axis: tuple = (0.0, 0.0, 1.0)
    pivot: tuple = (0.0, 0.0, 0.0)
    tracking: str = "fixed"
    normal: tuple | None = None
    angle_rad: float = 0.0

    def __post_init__(self):
        if self.tracking not in ("fixed", "sun"):
            raise InputError(f"unknown tracking {self.tracking!r}; expected 'fixed' or 'sun'",
                             source=self.name, field="tracking")
        a = np.asarray(self.axis, dtype=np.float64)
        if a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) == 0:
            raise InputError("axis must be a non-zero 3-vector", source=self.name, field="axis")
        if self.tracking == "sun":
            if self.normal is None:
                raise InputError("a sun-tracking part needs the normal that faces the Sun",
                                 source=self.name, field="normal")
            n = np.asarray(self.normal, dtype=np.float64)
            if abs(np.dot(n, a)) > 1e-9 * np.linalg.norm(n) * np.linalg.norm(a):
                raise InputError("the tracking normal must be perpendicular to the axis",
                                 source=self.name, field="normal")

    def angles(self, sun_body: np.ndarray) -> np.ndarray:
        """(n,) rotation angle about the axis per time, rad."""
        L = np.atleast_2d(np.asarray(sun_body, dtype=np.float64))
        if self.tracking == "fixed":
            return np.full(len(L), float(self.angle_rad))
        from lcsim_core.attitude import sun_tracking_rotation
        return sun_tracking_rotation(L, self.axis, self.normal, self.angle_rad).angle_rad

    def rotations(self, sun_body: np.ndarray) -> np.ndarray:
        """(n,3,3) rotation of the part relative to the bus per time (about ``pivot``)."""
        return axis_angle_matrix(np.asarray(self.axis), self.angles(sun_body))


@dataclass
class Assembly:
    """An object made of rigid parts (bus first). See :class:`Part`."""

    parts: list
    name: str = "assembly"
    _merged: Shape | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        if not self.parts:
            raise InputError("an assembly needs at least one part", source=self.name)

    @property
    def n_parts(self) -> int:
        return len(self.parts)

    @property
    def is_convex(self) -> bool:
        """Only a one-part assembly of a convex part is convex (parts can shadow each other)."""
        return self.n_parts == 1 and self.parts[0].shape.is_convex and self.parts[0].tracking == "fixed" \
            and self.parts[0].angle_rad == 0.0

    def rotations(self, sun_body: np.ndarray) -> np.ndarray:
        """(P, n, 3, 3) rotation of every part per time."""
        return np.stack([p.rotations(sun_body) for p in self.parts])

    @property
    def pivots(self) -> np.ndarray:
        """(P,3) pivot point of every part, m."""
        return np.array([p.pivot for p in self.parts], dtype=np.float64)

    @property
    def merged(self) -> Shape:
        """All parts at their reference pose as one Shape (materials merged, face order by part)."""
        if self._merged is None:
            mats, idx, verts, faces, off = [], [], [], [], 0
            for p in self.parts:
                base = len(mats)
                mats.extend(p.shape.materials)
                idx.append(p.shape.material_index + base)
                verts.append(p.shape.vertices)
                faces.append(p.shape.faces + off)
                off += len(p.shape.vertices)
            self._merged = _merged_shape(verts, faces, mats, idx, self.name)
        return self._merged

    @property
    def face_part(self) -> np.ndarray:
        """(m,) part number of every face of :attr:`merged`."""
        return np.concatenate([np.full(p.shape.n_faces, k) for k, p in enumerate(self.parts)])

    @property
    def bounding_radius(self) -> float:
        """Radius about the body origin that contains every part at every rotation, m."""
        r = 0.0
        for p in self.parts:
            piv = np.asarray(p.pivot, dtype=np.float64)
            r = max(r, np.linalg.norm(piv) + np.linalg.norm(p.shape.vertices - piv, axis=1).max())
        return float(r)


def _merged_shape(verts, faces, mats, idx, name) -> Shape:
    """Build a Shape from parts without re-checking them (each part was checked already)."""
    s = Shape.__new__(Shape)
    s.name = s.source = name
    s.materials = tuple(mats)
    s.mesh = trimesh.Trimesh(np.vstack(verts), np.vstack(faces), process=False)
    s.material_index = np.concatenate(idx)
    return s
