"""Shapes: mesh properties against analytic values, bad meshes, OBJ/MTL loading, parts."""
import warnings

import numpy as np
import pytest
import trimesh

from lcsim_core import models
from lcsim_core.brdf import Material
from lcsim_core.errors import InputError
from lcsim_core.shape import (Assembly, DegenerateFacesWarning, FlippedNormalsWarning, MeshWarning,
                              MissingMaterialWarning, OpenMeshWarning, Part, Shape, load_obj)

# Thesis Appendix 5.4, verbatim apart from the comment lines
THESIS_CUBE = """mtllib cube.mtl
o Cube_Cube.003
v 1.000000 1.000000 -1.000000
v 1.000000 1.000000 1.000000
v 1.000000 -1.000000 -1.000000
v 1.000000 -1.000000 1.000000
v -1.000000 1.000000 -1.000000
v -1.000000 1.000000 1.000000
v -1.000000 -1.000000 -1.000000
v -1.000000 -1.000000 1.000000
vt 0.625000 0.000000
vt 0.375000 0.250000
vt 0.375000 0.000000
vt 0.625000 0.250000
vt 0.375000 0.500000
vt 0.625000 0.500000
vt 0.375000 0.750000
vt 0.625000 0.750000
vt 0.375000 1.000000
vt 0.125000 0.750000
vt 0.125000 0.500000
vt 0.875000 0.500000
vt 0.625000 1.000000
vt 0.875000 0.750000
vn 1.0000 0.0000 0.0000
vn 0.0000 -1.0000 0.0000
vn -1.0000 0.0000 0.0000
vn 0.0000 1.0000 0.0000
vn 0.0000 0.0000 -1.0000
vn 0.0000 0.0000 1.0000
usemtl None
s off
f 2/1/1 3/2/1 1/3/1
f 4/4/2 7/5/2 3/2/2
f 8/6/3 5/7/3 7/5/3
f 6/8/4 1/9/4 5/7/4
f 7/5/5 1/10/5 3/11/5
f 4/12/6 6/8/6 8/6/6
f 2/1/1 4/4/1 3/2/1
f 4/4/2 8/6/2 7/5/2
f 8/6/3 6/8/3 5/7/3
f 6/8/4 2/13/4 1/9/4
f 7/5/5 5/7/5 1/10/5
f 4/12/6 2/14/6 6/8/6
"""


def lam(cd=1.0, name="m"):
    return Material(name, "lambertian", {"C_d": cd})


def _box():
    return trimesh.creation.box(extents=(2, 2, 2))


def test_thesis_appendix_cube(tmp_path):
    (tmp_path / "cube.obj").write_text(THESIS_CUBE)
    (tmp_path / "cube.mtl").write_text("newmtl None\nKd 0.7 0.5 0.5\nNs 5\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeshWarning)
        s = load_obj(tmp_path / "cube.obj", thesis_rgb=True)
    assert s.n_faces == 12 and s.is_closed and s.is_convex
    assert s.volume == pytest.approx(8.0)                      # 2.14 for a 2 m cube
    np.testing.assert_allclose(s.supports, 1.0)                # every face plane 1 m from the centre
    np.testing.assert_allclose(s.areas, 2.0)
    np.testing.assert_allclose(s.egi.sum(axis=0), 0.0, atol=1e-12)   # closed: Σ a n = 0
    # outward normals: n . centroid > 0 for every face
    assert np.all(np.einsum("ij,ij->i", s.normals, s.mesh.triangles_center) > 0)
    (m,) = s.materials                                           # thesis convention: C_d = R, C_s = 1 - R
    assert m.brdf.name == "phong"
    assert (m.params["C_d"], m.params["C_s"], m.params["n"]) == pytest.approx((0.7, 0.3, 5.0))


def test_icosahedron_against_closed_forms():
    s = models.load_model("icosahedron")
    a = 1.0 / np.sin(2 * np.pi / 5)                             # edge of the unit-circumradius icosahedron
    assert s.n_faces == 20 and s.is_convex
    assert s.volume == pytest.approx(5 / 12 * (3 + np.sqrt(5)) * a ** 3, rel=1e-8)        # OBJ stores 9 digits
    assert s.areas.sum() == pytest.approx(5 * np.sqrt(3) * a ** 2, rel=1e-8)
    # inradius = support of every face
    np.testing.assert_allclose(s.supports, np.sqrt(3) / 12 * (3 + np.sqrt(5)) * a, rtol=1e-8)


def test_concave_models():
    cc = models.load_model("collapsed_cube")       # 2 m cube minus a square pyramid of height 1
    assert not cc.is_convex and cc.is_closed
    assert cc.volume == pytest.approx(8 - 4 / 3)
    house = models.load_model("collapsed_house")   # 2 m cube minus a triangular prism, section 2 x 1 / 2
    assert not house.is_convex and house.is_closed
    assert house.volume == pytest.approx(8 - 2)
    for s in (cc, house):
        np.testing.assert_allclose(s.egi.sum(axis=0), 0.0, atol=1e-12)


@pytest.mark.parametrize("name", ["cube", "icosahedron", "cylinder", "gem", "collapsed_cube",
                                  "collapsed_house", "box_wing_bus", "box_wing_panel_py", "box_wing_panel_my",
                                  "box_wing"])
def test_bundled_models_load_cleanly(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = models.load_model(name)
    assert s.is_closed or name == "box_wing"       # box_wing.obj holds three closed parts in one file
    assert s.volume > 0 if s.is_closed else True


def test_gem_is_asymmetric_and_convex():
    g = models.load_model("gem")
    assert g.is_convex
    # no mirror symmetry about any coordinate plane: the EGI is not symmetric under a flip
    for ax in range(3):
        flipped = g.egi.copy()
        flipped[:, ax] *= -1
        d = np.abs(np.sort(flipped, axis=0) - np.sort(g.egi, axis=0)).max()
        assert d > 1e-3


def test_box_wing_dimensions_seed002_table3():
    bw = models.box_wing(grid=2, tracking="fixed", wing_angle_deg=0.0)
    bus, wing_p, wing_m = (p.shape for p in bw.parts)
    np.testing.assert_allclose(np.ptp(bus.vertices, axis=0), [0.5, 0.5, 0.8])
    np.testing.assert_allclose(np.ptp(wing_p.vertices, axis=0), [0.5, 1.0, 0.05])
    np.testing.assert_allclose(np.ptp(wing_m.vertices, axis=0), [0.5, 1.0, 0.05])
    assert bw.merged.n_faces == 36 * 4
    assert bus.materials[0].name == "bus" and wing_p.materials[0].name == "solar_panel"


def test_nan_vertices_raise():
    m = _box()
    v = m.vertices.copy()
    v[3, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        Shape(trimesh.Trimesh(v, m.faces, process=False), [lam()])


def test_zero_area_faces_removed_with_warning():
    m = _box()
    faces = np.vstack([m.faces, [[0, 0, 1]], [[2, 2, 2]]])
    with pytest.warns(DegenerateFacesWarning, match="2 zero-area"):
        s = Shape(trimesh.Trimesh(m.vertices, faces, process=False), [lam()])
    assert s.n_faces == 12 and s.areas.sum() == pytest.approx(24.0) and s.is_convex


def test_flipped_faces_fixed_with_warning():
    m = _box()
    faces = m.faces.copy()
    faces[[1, 4, 7]] = faces[[1, 4, 7], ::-1]
    with pytest.warns(FlippedNormalsWarning, match="3 faces"):
        s = Shape(trimesh.Trimesh(m.vertices, faces, process=False), [lam()])
    np.testing.assert_allclose(s.supports, 1.0)
    assert s.volume == pytest.approx(8.0)


def test_inside_out_mesh_fixed_with_warning():
    m = _box()
    with pytest.warns(FlippedNormalsWarning):
        s = Shape(trimesh.Trimesh(m.vertices, m.faces[:, ::-1], process=False), [lam()])
    assert s.volume == pytest.approx(8.0) and np.all(s.supports > 0)


def test_no_repair_raises_instead():
    m = _box()
    with pytest.raises(InputError, match="winding"):
        Shape(trimesh.Trimesh(m.vertices, m.faces[:, ::-1], process=False), [lam()], repair=False)


def test_open_mesh_flagged():
    m = _box()
    with pytest.warns(OpenMeshWarning, match="3 boundary edges"):
        s = Shape(trimesh.Trimesh(m.vertices, m.faces[:-1], process=False), [lam()])
    assert not s.is_closed and not s.is_convex and np.isnan(s.volume)


def test_missing_mtl(tmp_path):
    (tmp_path / "a.obj").write_text(THESIS_CUBE)        # references cube.mtl, which is absent
    with pytest.warns(MissingMaterialWarning, match="cube.mtl"):
        s = load_obj(tmp_path / "a.obj")
    assert s.materials[0].name == "default_lambertian_cd1"
    with pytest.raises(InputError, match="cube.mtl"):
        load_obj(tmp_path / "a.obj", thesis_rgb=True)
    with pytest.raises(InputError, match="not found"):
        load_obj(tmp_path / "nope.obj")


def test_material_table_per_face(tmp_path):
    obj = ("mtllib t.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
           "usemtl A\nf 1 3 2\nf 1 2 4\nusemtl B\nf 1 4 3\nf 2 3 4\n")
    (tmp_path / "t.obj").write_text(obj)
    (tmp_path / "t.mtl").write_text("newmtl A\nKd 0.2 0 0\nnewmtl B\nKd 0.9 0 0\n")
    table = {"A": lam(0.25, "A"), "B": Material("B", "phong", {"C_d": 0.5, "C_s": 0.5, "n": 3})}
    s = load_obj(tmp_path / "t.obj", material_table=table)
    names = [m.name for m in s.face_materials()]
    # faces keep their file order per material: the two A faces have normals -z and -y
    for nrm, name in zip(s.normals, names):
        if name == "A":
            assert nrm[2] < -0.99 or nrm[1] < -0.99
        else:
            assert nrm[2] > -0.99 and nrm[1] > -0.99
    assert sorted(names) == ["A", "A", "B", "B"]
    with pytest.raises(InputError, match="'B' is not in the material table"):
        load_obj(tmp_path / "t.obj", material_table={"A": table["A"]})
    s2 = load_obj(tmp_path / "t.obj", material_table={"A": table["A"]}, default=lam(0.1, "dflt"))
    assert sorted(m.name for m in s2.face_materials()) == ["A", "A", "dflt", "dflt"]


def test_sun_tracking_panel_faces_sun_with_offset(rng):
    wing = models.box_wing(grid=1, offset_deg=0.0).parts[1]
    L = rng.normal(size=(200, 3))
    L /= np.linalg.norm(L, axis=1)[:, None]
    R = wing.rotations(L)
    n = np.einsum("nij,j->ni", R, [0.0, 0.0, 1.0])
    Lp = L - L[:, [1]] * [0.0, 1.0, 0.0]
    Lp /= np.linalg.norm(Lp, axis=1)[:, None]
    np.testing.assert_allclose(n, Lp, atol=1e-12)             # normal = Sun projected off the axis
    off = models.box_wing(grid=1, offset_deg=7.0).parts[1]
    n7 = np.einsum("nij,j->ni", off.rotations(L), [0.0, 0.0, 1.0])
    np.testing.assert_allclose(np.degrees(np.arccos(np.einsum("ij,ij->i", n7, Lp))), 7.0, atol=1e-6)
    # the rotation is about the axis: axis fixed, orthonormal
    np.testing.assert_allclose(np.einsum("nij,j->ni", R, [0, 1, 0]), np.tile([0, 1, 0], (200, 1)), atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)


def test_assembly_bounding_radius_covers_all_poses(rng):
    bw = models.box_wing(grid=1)
    L = rng.normal(size=(300, 3))
    L /= np.linalg.norm(L, axis=1)[:, None]
    rot = bw.rotations(L)
    r = 0.0
    for p, part in enumerate(bw.parts):
        v = part.shape.vertices - part.pivot
        r = max(r, np.linalg.norm(np.einsum("nij,vj->nvi", rot[p], v) + part.pivot, axis=2).max())
    assert r <= bw.bounding_radius + 1e-12


def test_part_validation():
    s = Shape(_box(), [lam()])
    with pytest.raises(InputError, match="tracking"):
        Part("p", s, tracking="moon")
    with pytest.raises(InputError, match="perpendicular"):
        Part("p", s, axis=(0, 1, 0), tracking="sun", normal=(0, 1, 0))
    with pytest.raises(InputError, match="at least one part"):
        Assembly([])


def test_non_manifold_edge_flagged():
    """A fin triangle on a cube edge: that edge has three faces; flagged, never silently used."""
    m = _box()
    a, b = m.edges_unique[0]
    fin = np.vstack([m.vertices, (m.vertices[a] + m.vertices[b]) / 2 + [3.0, 3.0, 3.0]])
    faces = np.vstack([m.faces, [[a, b, len(m.vertices)]]])
    with pytest.warns(OpenMeshWarning, match="1 edges shared by more than two faces"):
        s = Shape(trimesh.Trimesh(fin, faces, process=False), [lam()])
    assert not s.is_closed and not s.is_convex


def test_bundled_model_files_are_what_the_code_builds(tmp_path):
    """data/models is the output of ``python -m lcsim_core.models``: a change of a primitive or
    a material in models.py without regenerating the files is caught here."""
    for obj in models.write_models(tmp_path):
        for path in (obj, obj.with_suffix(".mtl")):
            assert path.read_text() == (models.MODEL_DIR / path.name).read_text(), path.name


def test_convexity_against_the_hull_on_large_meshes():
    """The hull-based convexity test: an 81,920-face sphere is convex, a torus and a sphere
    with one vertex pushed in by 1 % of the radius (twice the sagitta of its ring: a dimple)
    are not, while a 1e-4 push leaves it convex (the vertex stays above its ring's plane), and
    a box triangulated into many coplanar faces is convex. (Before: V x m products; 300 s and
    9.8 GB at 2e5 faces.)"""
    import tracemalloc
    mesh = trimesh.creation.icosphere(6)
    tracemalloc.start()
    sphere = Shape(mesh)
    assert sphere.n_faces == 81920 and sphere.is_convex
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    # the work is O(m log m), not V x m: the quadratic test needed ~40k x 82k products (GBs) here; a
    # memory bound instead of a time bound (timings belong in tests/bench)
    assert peak < 400e6, f"{peak / 1e6:.0f} MB"
    assert not Shape(trimesh.creation.torus(1.0, 0.3)).is_convex
    m = trimesh.creation.icosphere(3)
    for push, convex in ((1e-2, False), (1e-4, True)):
        v = np.array(m.vertices)
        v[0] *= 1.0 - push
        assert Shape(trimesh.Trimesh(v, m.faces, process=False)).is_convex == convex
    assert Shape(models.grid_box((1.0, 2.0, 3.0), grid=6)).is_convex
    assert sphere.hull is sphere.hull                            # computed once per Shape
