"""The bundled shape models, made from primitives by this module.

``python -m lcsim_core.models`` (re)writes ``data/models/*.obj`` and their
``.mtl`` files; :func:`load_model` reads one back as a :class:`Shape` with
the materials of :data:`MATERIAL_SPECS`, and :func:`box_wing` builds the box-wing
satellite as an :class:`Assembly` whose panels can track the Sun.

Models (metres, body frame, origin at the centre of mass of a uniform solid):

- ``cube``: the thesis cube (Appendix 5.4), edges 2 m, vertices at ±1.
- ``icosahedron``: circumradius 1 m.
- ``cylinder``: radius 1 m, height 2 m along z, 32 sides.
- ``gem``: an asymmetric convex solid, the hull of 24 fixed points.
- ``collapsed_cube``: the cube with its +z face pushed in as a square pyramid
  (internal angle 90°), thesis 2.7.2 / Fig 2.50 style.
- ``collapsed_icosahedron``: the icosahedron with its vertex (0, 0.526, 0.851) (index 5 of
  ``trimesh.creation.icosahedron``) moved inward along its radius to 40 % of its length: the
  five faces around it become a pentagonal pit (concavity axis along that vertex).
- ``collapsed_house``: a house (2×2×2 m box and a gable roof) whose ridge is
  pushed below the eaves, so the roof becomes a V valley (internal angle 90°).
- ``box_wing_bus``, ``box_wing_panel_py``, ``box_wing_panel_my`` (and
  ``box_wing``, all three at the reference pose in one file): the box-wing of
  seed 002 Table 3, bus 0.5 × 0.5 × 0.8 m (x, y, z), two wings 0.5 × 1.0 ×
  0.05 m beside the ±y faces with a 0.1 m yoke gap, turning about y_b through
  the centres of those faces. At the reference pose the wings' +z faces are the
  cell side.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from lcsim_core.brdf import MATERIAL_PRESETS
from lcsim_core.errors import InputError
from lcsim_core.paths import MODEL_DIR
from lcsim_core.shape import Assembly, Part, Shape, _orient_faces, load_obj

__all__ = ["MATERIAL_SPECS", "materials_table", "build_meshes", "write_models", "load_model", "box_wing", "grid_box",
           "BOX_DIMS_M", "WING_DIMS_M", "flat_cone", "SEED002_OPTICS", "SEED002_TWISTS_DEG"]

#: MTL material name -> (BRDF name, parameters): the thesis Case 1 cube (Table 2.4) and the
#: Table 2.1 Phong presets of :data:`lcsim_core.brdf.MATERIAL_PRESETS` (one copy of the numbers).
MATERIAL_SPECS = {
    "case1": ("phong", {"C_d": 0.7, "C_s": 0.3, "n": 5.0}),          # thesis Table 2.4
    **{k: (m.brdf.name, dict(m.params)) for k, m in MATERIAL_PRESETS.items()},
}

BOX_DIMS_M = (0.5, 0.5, 0.8)      # seed 002 Table 3 (a, b, c)_box
WING_DIMS_M = (0.5, 1.0, 0.05)    # seed 002 Table 3 (a, b, c)_wing
SEED002_WING_ANGLE_DEG = 10.0     # seed 002 Table 3, rotation about y_b
#: Gap between the bus and each wing (a yoke; seed 002 does not say how the wings attach).
#: Without it the wing's end cap would be coplanar with the bus face: z-fighting in the
#: renders and an ill-defined contact patch.
YOKE_GAP_M = 0.1
#: seed 002 surface parameters (c_abs, c_diff, c_spec): Table 2 (cone), Table 3 (box, wing)
SEED002_OPTICS = {"cone": (0.0, 0.16, 0.84), "box": (0.4, 0.2, 0.4), "wing": (0.1, 0.6, 0.3)}
#: seed 002 wing rotations about y_b (+y wing, -y wing), deg: Table 3 same-sense, §IV.C opposite-sense
SEED002_TWISTS_DEG = {"same": (10.0, 10.0), "opposite": (30.0, -30.0)}


def materials_table() -> dict:
    """MTL name -> ``lcsim_core.brdf.Material`` for every bundled material."""
    from lcsim_core.brdf import Material
    return {k: Material(k, b, dict(p)) for k, (b, p) in MATERIAL_SPECS.items()}


def grid_box(extents, grid: int = 1, center=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    """A closed box whose every face is a ``grid`` × ``grid`` array of squares (2 triangles each)."""
    ext = np.asarray(extents, dtype=np.float64)
    g = int(grid)
    if g < 1:
        raise InputError("grid must be >= 1", field="grid")
    u = np.linspace(-0.5, 0.5, g + 1)
    U, V = np.meshgrid(u, u, indexing="ij")
    verts, faces = [], []
    off = 0
    for axis in range(3):
        for sign in (-1.0, 1.0):
            a1, a2 = (axis + 1) % 3, (axis + 2) % 3
            p = np.zeros((g + 1, g + 1, 3))
            p[..., axis] = 0.5 * sign
            p[..., a1] = U
            p[..., a2] = V
            idx = np.arange((g + 1) ** 2).reshape(g + 1, g + 1) + off
            q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
            tri = np.vstack([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
            if sign < 0:
                tri = tri[:, ::-1]
            verts.append(p.reshape(-1, 3))
            faces.append(tri)
            off += (g + 1) ** 2
    m = trimesh.Trimesh(np.vstack(verts) * ext + np.asarray(center), np.vstack(faces), process=True)
    return m


def _collapsed_cube(psi_deg: float = 90.0) -> trimesh.Trimesh:
    """Cube ±1 with the +z face replaced by an inward square pyramid of internal angle ``psi``."""
    # apex depth d from the face centre: the opposite pyramid faces meet at psi
    d = 1.0 / np.tan(np.radians(psi_deg) / 2.0)
    box = trimesh.creation.box(extents=(2, 2, 2))
    keep = box.face_normals[:, 2] < 0.5
    v = box.vertices
    top = [i for i in range(len(v)) if v[i, 2] > 0.5]
    corners = sorted(top, key=lambda i: np.arctan2(v[i, 1], v[i, 0]))
    apex = len(v)
    faces = [f for f in box.faces[keep]]
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        faces.append([a, b, apex])
    m = trimesh.Trimesh(np.vstack([v, [0.0, 0.0, 1.0 - d]]), np.array(faces), process=True)
    return trimesh.Trimesh(m.vertices, _orient_faces(m), process=False)


def _collapsed_house(psi_deg: float = 90.0) -> trimesh.Trimesh:
    """2 m box with a gable roof (ridge along x) pushed down into a V valley of internal angle ``psi``."""
    d = 1.0 / np.tan(np.radians(psi_deg) / 2.0)      # ridge depth below the eaves (half-width 1)
    ridge_z = 1.0 - d
    v = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],     # floor 0..3
                  [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1],         # eaves 4..7
                  [-1, 0, ridge_z], [1, 0, ridge_z]], dtype=np.float64)   # valley 8, 9
    faces = [[0, 2, 1], [0, 3, 2],                 # floor
             [0, 1, 5], [0, 5, 4],                 # -y wall
             [3, 7, 6], [3, 6, 2],                 # +y wall
             [9, 5, 1], [9, 1, 2], [9, 2, 6],      # +x gable wall: fan from the notch vertex
             [8, 0, 4], [8, 3, 0], [8, 7, 3],      # -x gable wall
             [4, 5, 9], [4, 9, 8],                 # roof, -y half
             [7, 8, 9], [7, 9, 6]]                 # roof, +y half
    m = trimesh.Trimesh(v, np.array(faces), process=True)
    return trimesh.Trimesh(m.vertices, _orient_faces(m), process=False)


COLLAPSED_ICOSAHEDRON_VERTEX = 5      # the vertex moved inward
COLLAPSED_ICOSAHEDRON_FRACTION = 0.4  # ... to this fraction of its radius


def _collapsed_icosahedron(vertex: int = COLLAPSED_ICOSAHEDRON_VERTEX,
                           fraction: float = COLLAPSED_ICOSAHEDRON_FRACTION) -> trimesh.Trimesh:
    """Icosahedron (circumradius 1) with one vertex pulled in along its radius to ``fraction`` of it."""
    ico = trimesh.creation.icosahedron()
    v = ico.vertices.copy()
    v[vertex] *= fraction
    m = trimesh.Trimesh(v, ico.faces, process=False)
    return trimesh.Trimesh(m.vertices, _orient_faces(m), process=False)


def _gem() -> trimesh.Trimesh:
    """Convex hull of 24 fixed points on a stretched, sheared ellipsoid: asymmetric about every axis."""
    rng = np.random.default_rng(20240601)
    p = rng.normal(size=(24, 3))
    p /= np.linalg.norm(p, axis=1)[:, None]
    p = p * [1.2, 0.8, 0.6] + 0.25 * p[:, [1]] * [0.0, 0.0, 1.0]
    return trimesh.convex.convex_hull(p)


def _box_wing_parts(grid: int = 1, yoke_gap_m: float = YOKE_GAP_M) -> dict[str, trimesh.Trimesh]:
    bx, by, bz = BOX_DIMS_M
    wx, wy, wz = WING_DIMS_M
    return {
        "box_wing_bus": grid_box(BOX_DIMS_M, grid),
        "box_wing_panel_py": grid_box(WING_DIMS_M, grid, center=(0.0, by / 2 + yoke_gap_m + wy / 2, 0.0)),
        "box_wing_panel_my": grid_box(WING_DIMS_M, grid, center=(0.0, -by / 2 - yoke_gap_m - wy / 2, 0.0)),
    }


def flat_cone(height_m: float = 0.2, radius_m: float = 2.0, n_radial: int = 20, n_circ: int = 60) -> trimesh.Trimesh:
    """The seed 002 flat cone (Table 2, Fig 4): the open sheet z = h (1 - r/a), apex on +z, split
    into ``n_radial`` x ``n_circ`` facets (the centre ring as triangles, the others as quads of two
    triangles each); normals toward +z (the side facing the apex)."""
    if n_radial < 1 or n_circ < 3 or height_m < 0 or radius_m <= 0:
        raise InputError("flat cone needs n_radial >= 1, n_circ >= 3, h >= 0, a > 0", field="flat_cone")
    phi = 2.0 * np.pi * np.arange(n_circ) / n_circ
    rk = radius_m * np.arange(1, n_radial + 1) / n_radial
    ring = np.stack([np.outer(rk, np.cos(phi)), np.outer(rk, np.sin(phi)),
                     np.outer(height_m * (1.0 - rk / radius_m), np.ones(n_circ))], axis=-1).reshape(-1, 3)
    verts = np.vstack([[0.0, 0.0, height_m], ring])
    idx = 1 + np.arange(n_radial * n_circ).reshape(n_radial, n_circ)
    nxt = np.roll(idx, -1, axis=1)
    faces = [np.column_stack([np.zeros(n_circ, dtype=int), idx[0], nxt[0]])]
    for k in range(n_radial - 1):
        a, b, c, d = idx[k], nxt[k], nxt[k + 1], idx[k + 1]
        faces += [np.column_stack([a, d, c]), np.column_stack([a, c, b])]
    m = trimesh.Trimesh(verts, np.vstack(faces), process=False)
    if np.mean(m.face_normals[:, 2]) < 0:
        m.invert()
    return m


def build_meshes() -> dict[str, tuple[trimesh.Trimesh, str]]:
    """name -> (mesh, MTL material name) for every single-material bundled model."""
    out = {
        "cube": (trimesh.creation.box(extents=(2, 2, 2)), "case1"),
        "icosahedron": (trimesh.creation.icosahedron(), "white_paint"),
        "cylinder": (trimesh.creation.cylinder(radius=1.0, height=2.0, sections=32), "white_paint"),
        "gem": (_gem(), "white_paint"),
        "collapsed_cube": (_collapsed_cube(), "white_paint"),
        "collapsed_house": (_collapsed_house(), "white_paint"),
        "collapsed_icosahedron": (_collapsed_icosahedron(), "white_paint"),
    }
    parts = _box_wing_parts()
    out["box_wing_bus"] = (parts["box_wing_bus"], "bus")
    out["box_wing_panel_py"] = (parts["box_wing_panel_py"], "solar_panel")
    out["box_wing_panel_my"] = (parts["box_wing_panel_my"], "solar_panel")
    return out


def _obj_text(groups: list[tuple[str, trimesh.Trimesh, str]], mtl_name: str, header: str) -> str:
    lines = [f"# {header}", "# written by lcsim_core.models (python -m lcsim_core.models)", f"mtllib {mtl_name}"]
    off = 0
    for gname, mesh, mat in groups:
        lines.append(f"o {gname}")
        lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.vertices]
        lines.append(f"usemtl {mat}")
        lines += [f"f {a + 1 + off} {b + 1 + off} {c + 1 + off}" for a, b, c in mesh.faces]
        off += len(mesh.vertices)
    return "\n".join(lines) + "\n"


def _mtl_text(names) -> str:
    lines = ["# Kd red channel = C_d (thesis convention: C_s = 1 - R under thesis_rgb); Ns = Phong n",
             "# The explicit values are lcsim_core.models.MATERIAL_SPECS."]
    for n in names:
        b, p = MATERIAL_SPECS[n]
        cd = p["C_d"]
        lines += [f"newmtl {n}", f"Kd {cd:.6g} {cd:.6g} {cd:.6g}", f"Ns {p.get('n', 1.0):.6g}", ""]
    return "\n".join(lines)


def write_models(directory: Path | str = MODEL_DIR) -> list[Path]:
    """Write every bundled model as OBJ + MTL into ``directory``; return the OBJ paths."""
    from lcsim_core.io import atomic_path

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    meshes = build_meshes()
    groups = {name: [(name, mesh, mat)] for name, (mesh, mat) in meshes.items()}
    groups["box_wing"] = [(n, meshes[n][0], meshes[n][1]) for n in
                          ("box_wing_bus", "box_wing_panel_py", "box_wing_panel_my")]
    for name, grp in groups.items():
        mats = sorted({g[2] for g in grp})
        mtl = f"{name}.mtl"
        with atomic_path(directory / mtl) as tmp:
            tmp.write_text(_mtl_text(mats))
        with atomic_path(directory / f"{name}.obj") as tmp:
            tmp.write_text(_obj_text(grp, mtl, f"lcsim model {name}"))
        written.append(directory / f"{name}.obj")
    return written


def load_model(name: str, directory: Path | str = MODEL_DIR):
    """A bundled model as a :class:`~lcsim_core.shape.Shape` with the materials of :data:`MATERIAL_SPECS`."""
    path = Path(directory) / f"{name}.obj"
    if not path.is_file():
        known = sorted(p.stem for p in Path(directory).glob("*.obj"))
        raise InputError(f"no bundled model {name!r}; known: {', '.join(known)}", source=str(directory))
    return load_obj(path, material_table=materials_table())


def box_wing(grid: int = 1, tracking: str = "sun", offset_deg: float = 0.0,
             wing_angle_deg: float = SEED002_WING_ANGLE_DEG, wing_angles_deg=None,
             yoke_gap_m: float = YOKE_GAP_M, materials: str = "thesis"):
    """The seed 002 box-wing as an :class:`~lcsim_core.shape.Assembly` (bus, +y wing, -y wing).

    ``grid`` splits every box face into grid × grid squares (36 grid² triangles
    in all; seed 002 used 10 × 10). ``tracking="sun"``: the wings turn about
    y_b so that their +z faces see the Sun, plus ``offset_deg``;
    ``tracking="fixed"``: the wings stay at ``wing_angle_deg`` (seed 002: 10°), or at
    ``wing_angles_deg = (+y wing, -y wing)`` about y_b: (10, 10) same-sense (Table 3; C = 0),
    (30, -30) opposite-sense (§IV.C, a propeller: C != 0), see :data:`SEED002_TWISTS_DEG`.
    ``yoke_gap_m``: bus-wing gap (default 0.1 m, the bundled files; seed 002 has none: 0).
    ``materials="thesis"``: Table 2.1 Phong bus / solar_panel (the bundled files);
    ``"seed002"``: Lambert + mirror (brdf lambert_mirror, C_d = c_diff, C_s = c_spec) of Table 3.
    """
    if materials == "thesis":
        mats = materials_table()
        m_bus, m_wing = mats["bus"], mats["solar_panel"]
    elif materials == "seed002":
        from lcsim_core.brdf import Material
        (_, bd, bs), (_, wd, ws) = SEED002_OPTICS["box"], SEED002_OPTICS["wing"]
        m_bus = Material("box_seed002", "lambert_mirror", {"C_d": bd, "C_s": bs})
        m_wing = Material("wing_seed002", "lambert_mirror", {"C_d": wd, "C_s": ws})
    else:
        raise InputError(f"unknown materials {materials!r}; expected 'thesis' or 'seed002'", field="materials")
    parts = _box_wing_parts(grid, yoke_gap_m)
    by = BOX_DIMS_M[1]
    angles = (wing_angle_deg, wing_angle_deg) if wing_angles_deg is None else tuple(wing_angles_deg)
    bus = Part("bus", Shape(parts["box_wing_bus"], [m_bus], name="box_wing_bus"))
    wings = []
    for (key, sign), ang in zip((("box_wing_panel_py", 1.0), ("box_wing_panel_my", -1.0)), angles):
        shape = Shape(parts[key], [m_wing], name=key)
        if tracking == "sun":
            wings.append(Part(key, shape, axis=(0.0, 1.0, 0.0), pivot=(0.0, sign * by / 2, 0.0),
                              tracking="sun", normal=(0.0, 0.0, 1.0), angle_rad=np.radians(offset_deg)))
        elif tracking == "fixed":
            wings.append(Part(key, shape, axis=(0.0, 1.0, 0.0), pivot=(0.0, sign * by / 2, 0.0),
                              angle_rad=np.radians(ang)))
        else:
            raise InputError(f"unknown tracking {tracking!r}; expected 'sun' or 'fixed'", field="tracking")
    return Assembly([bus] + wings, name=f"box_wing_g{grid}")


if __name__ == "__main__":
    for p in write_models():
        print(p)
