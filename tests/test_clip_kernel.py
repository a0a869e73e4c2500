"""The clip engine's compiled narrow phase (lcsim_core.clipkernel, numba) against independent
computations: shapely/GEOS unions of random convex polygons (with the shared, repeated and nested
pieces a mesh produces), and the engine's own numpy/GEOS narrow phase (LCSIM_CLIP_KERNEL=0, a
separate implementation of the same exact geometry) on held-out concave shapes, two-sided open
surfaces and assemblies with moving parts. The analytic plate cases of tests/test_clip.py run
through the kernel too (it is the default for single concave shapes)."""
import warnings

import numpy as np
import pytest
import shapely
import trimesh

from lcsim_core import brdf, clip, clipkernel, models, render
from lcsim_core.shape import Assembly, OpenMeshWarning, Part, Shape

import render_cases as rc


def _run(obj, L, O, monkeypatch, kernel, rot=None):
    monkeypatch.setenv("LCSIM_CLIP_KERNEL", "1" if kernel else "0")
    return clip.clip_render(obj, L, O, rot)


def _scaled_diff(a, b):
    return np.abs(a - b) / np.maximum(b, 0.1 * np.median(b))


# ------------------------------------------------------------------ unions of convex polygons


def _ccw(P):
    P = np.asarray(P, dtype=float)
    a = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
    return P if a > 0 else P[::-1]


def _random_pieces(rng, k):
    """k convex polygons in the unit square: random triangles and quads, plus the cases a mesh
    makes: a polygon repeated exactly, one split in two along a shared edge, one nested inside
    another, collinear edges, a vertex repeated (clipping leaves those)."""
    out = []
    while len(out) < k:
        kind = rng.integers(6)
        c = rng.uniform(0.1, 0.9, 2)
        r = rng.uniform(0.02, 0.4)
        if kind <= 1:
            ang = np.sort(rng.uniform(0, 2 * np.pi, 3 + kind))
            out.append(_ccw(c + r * np.c_[np.cos(ang), np.sin(ang)]))
        elif kind == 2 and out:
            out.append(out[rng.integers(len(out))].copy())                    # repeated exactly
        elif kind == 3:                                                      # a square split in two
            sq = c + r * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) / 2
            out.append(_ccw(sq[[0, 1, 2]]))
            out.append(_ccw(sq[[0, 2, 3]]))
        elif kind == 4 and out:                                              # nested: shrunk copy
            P = out[rng.integers(len(out))]
            m = P.mean(axis=0)
            out.append(m + 0.5 * (P - m))
        else:                                                                # a vertex repeated
            ang = np.sort(rng.uniform(0, 2 * np.pi, 4))
            P = _ccw(c + r * np.c_[np.cos(ang), np.sin(ang)])
            out.append(np.insert(P, 1, P[1], axis=0))
    return out[:k]


def _pack(pieces):
    k = len(pieces)
    px = np.zeros((k, clipkernel.NV))
    py = np.zeros((k, clipkernel.NV))
    pn = np.array([len(p) for p in pieces], dtype=np.int64)
    for i, p in enumerate(pieces):
        px[i, :len(p)] = p[:, 0]
        py[i, :len(p)] = p[:, 1]
    parea = np.array([abs(shapely.Polygon(p).area) for p in pieces])
    return px, py, pn, parea


@pytest.mark.parametrize("seed", range(12))
def test_slab_union_equals_geos(seed):
    """The vertical-slab union area of 2-30 convex polygons equals GEOS's union area to 1e-12."""
    rng = np.random.default_rng(seed)
    for _ in range(20):
        pieces = _random_pieces(rng, int(rng.integers(2, 31)))
        px, py, pn, _ = _pack(pieces)
        want = shapely.union_all([shapely.Polygon(p) for p in pieces]).area
        got = clipkernel._union_slabs(px, py, pn, len(pieces))
        assert got == pytest.approx(want, rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("seed", range(8))
def test_family_union_equals_geos(seed):
    """The union of two families (Sun pieces, observer pieces): inclusion-exclusion over
    Sun-observer pairs when each family is disjoint (the tiling a mesh's faces project to),
    otherwise the slabs; both equal GEOS."""
    rng = np.random.default_rng(100 + seed)
    used_pairs = used_slabs = 0
    for trial in range(30):
        fams = []
        pieces = []
        for fam in (0, 1):
            if trial % 2 == 0:      # a disjoint family: a random triangulated grid patch
                n = int(rng.integers(1, 4))
                x0, y0 = rng.uniform(0, 0.5, 2)
                h = rng.uniform(0.05, 0.2)
                for i in range(n):
                    for j in range(n):
                        sq = np.array([[x0 + i * h, y0 + j * h], [x0 + (i + 1) * h, y0 + j * h],
                                       [x0 + (i + 1) * h, y0 + (j + 1) * h], [x0 + i * h, y0 + (j + 1) * h]])
                        pieces += [_ccw(sq[[0, 1, 2]]), _ccw(sq[[0, 2, 3]])]
                        fams += [fam, fam]
            else:
                new = _random_pieces(rng, int(rng.integers(1, 8)))
                pieces += new
                fams += [fam] * len(new)
        px, py, pn, parea = _pack(pieces)
        w = [np.empty(32) for _ in range(4)]
        got, slab = clipkernel._union_area(px, py, pn, np.array(fams, dtype=np.int64), parea, len(pieces), 1.0, *w)
        want = shapely.union_all([shapely.Polygon(p) for p in pieces]).area
        assert got == pytest.approx(want, rel=1e-12, abs=1e-14)
        used_slabs += bool(slab)
        used_pairs += not slab
    assert used_pairs > 5 and used_slabs > 5          # both paths were tried



def _uncovered(pieces, tri, fc=64):
    """Subtract the pieces in turn from the triangle with the kernel's fragments; returns
    (area left uncovered, fragment count after each piece)."""
    fx = np.empty((fc, clipkernel.FV))
    fy = np.empty((fc, clipkernel.FV))
    fn = np.empty(fc, dtype=np.int64)
    fb = np.empty((fc, 4))
    fx[0, :3], fy[0, :3], fn[0] = tri[:, 0], tri[:, 1], 3
    clipkernel._frag_box(fx, fy, fn, 0, fb)
    nf, counts = 1, []
    w = [np.empty(clipkernel.SCR) for _ in range(4)]
    scr = np.empty((3, clipkernel.SCR))
    for p in pieces:
        q = np.ascontiguousarray(p)
        nf = clipkernel._subtract(fx, fy, fn, fb, nf, q[:, 0].copy(), q[:, 1].copy(), len(q), 1e-9, 1e-12, 1e-15,
                                  *w, scr)
        counts.append(nf)
        if nf <= 0:
            break
    left = sum(abs(clipkernel._area(fx[i], fy[i], fn[i])) for i in range(max(nf, 0)))
    return left, counts


@pytest.mark.parametrize("seed", range(6))
def test_fragments_equal_geos(seed):
    """The uncovered part of a face kept as disjoint convex fragments (each piece subtracted by
    successive convex differences) leaves exactly the area GEOS leaves: triangle minus the union
    of random pieces with the repeated, split, nested and collinear cases a mesh makes."""
    rng = np.random.default_rng(300 + seed)
    tri = _ccw(np.array([[0.05, 0.1], [0.95, 0.2], [0.4, 0.9]]))
    T = shapely.Polygon(tri)
    for _ in range(15):
        pieces = _random_pieces(rng, int(rng.integers(1, 16)))
        left, counts = _uncovered(pieces, tri)
        assert min(counts) > 0                                  # 64 fragments were enough here
        want = T.difference(shapely.union_all([shapely.Polygon(p) for p in pieces])).area
        assert left == pytest.approx(want, rel=1e-12, abs=1e-14)


def test_fragments_full_cover_and_nesting():
    """Early outs: a face covered by two pieces of which neither covers it alone ends with no
    fragment (covered fraction exactly 1); a piece nested in one already subtracted, or a repeat
    of it, changes nothing; a piece beside the face changes nothing."""
    tri = _ccw(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    big = np.array([[-0.5, -0.5], [1.5, -0.5], [1.5, 1.5], [-0.5, 1.5]])
    halves = [_ccw(big[[0, 1, 2]]), _ccw(big[[0, 2, 3]])]
    assert all(shapely.Polygon(h).intersection(shapely.Polygon(tri)).area < 0.5 - 1e-3 for h in halves)
    left, counts = _uncovered(halves, tri)
    assert counts[-1] == 0 and left == 0.0
    part = _ccw(np.array([[0.1, 0.1], [0.6, 0.1], [0.1, 0.6]]))
    nested = 0.5 * (part - part.mean(axis=0)) + part.mean(axis=0)
    beside = np.array([[2.0, 2.0], [3.0, 2.0], [2.0, 3.0]])
    a1, c1 = _uncovered([part], tri)
    a2, c2 = _uncovered([part, nested, part.copy(), beside], tri)
    assert a2 == pytest.approx(a1, rel=1e-14) and c2[1:] == [c1[0]] * 3
    assert a1 == pytest.approx(0.5 - shapely.Polygon(part).area, rel=1e-13)


def test_fragment_overflow_falls_back_to_union(monkeypatch):
    """With the fragment cap forced to 2 every face with many pieces overflows and is united from
    its stored pieces (family sums or slabs), including the faces whose occluders the fragments had
    already skipped as covered: the result equals the default and the numpy/GEOS path."""
    obj = rc.build_cases(include=["plate_stack"])["plate_stack"]
    L, O = rc.random_geometries(np.random.default_rng(17), 24)
    k = _run(obj, L, O, monkeypatch, True)
    monkeypatch.setattr(clip, "_FRAG_CAP", 2)
    f = _run(obj, L, O, monkeypatch, True)
    g = _run(obj, L, O, monkeypatch, False)
    assert f.stats["fragment_overflows"] > 0 and f.stats["unions_slab"] > 0 and f.stats["skipped_covered"] > 0
    assert np.max(_scaled_diff(f.Ihat, g.Ihat)) < 1e-10
    assert np.max(_scaled_diff(k.Ihat, g.Ihat)) < 1e-10


# ------------------------------------------------------------------ the engine: kernel vs numpy/GEOS


@pytest.mark.parametrize("name,n", [("cross", 60), ("wall_on_plate", 40), ("open_sheet", 30), ("plate_stack", 30)])
def test_kernel_equals_numpy_geos_path(name, n, monkeypatch):
    """Held-out concave shapes (corners everywhere; a wall over a large face; a two-sided open
    sheet; stacked plates whose shadow layers overlap, so the slab union runs), random geometries
    with grazing and high phase: the two implementations agree to round-off."""
    obj = rc.build_cases(include=[name])[name]
    L, O = rc.random_geometries(np.random.default_rng(7), n)
    k = _run(obj, L, O, monkeypatch, True)
    g = _run(obj, L, O, monkeypatch, False)
    assert np.max(_scaled_diff(k.Ihat, g.Ihat)) < 1e-10
    # the shadows matter: the shadowless sum is far off on some geometries
    base = render.exact_facet_sum(obj, L, O, np.broadcast_to(np.eye(3), (1, n, 3, 3)))
    assert np.max(_scaled_diff(base, g.Ihat)) > 0.01
    if name == "plate_stack":               # overlapping layers: united by the fragments
        assert k.stats["unions_fragments"] > 0 and k.stats["skipped_covered"] > 0


def test_kernel_moving_parts_equal_numpy_geos_path(monkeypatch, rng):
    """Assemblies posed per step: the Sun-tracking box-wing (convex parts) and a concave bus (an
    open box) with a panel swinging over its opening (parts that shadow themselves and each
    other): kernel equals the numpy/GEOS path."""
    L, O = rc.random_geometries(rng, 60)
    bw = models.box_wing(tracking="sun")
    L2 = L.copy()
    L2[:20] = L2[:20] * [1.0, 4.0, 1.0]
    L2 /= np.linalg.norm(L2, axis=1, keepdims=True)
    k = _run(bw, L2, O, monkeypatch, True)
    g = _run(bw, L2, O, monkeypatch, False)
    assert np.max(_scaled_diff(k.Ihat, g.Ihat)) < 1e-10
    assert np.max(_scaled_diff(render.convex_irradiance(bw, L2, O), g.Ihat)) > 0.01
    mat = brdf.Material("p", "phong_modified", {"C_d": 0.5, "C_s": 0.3, "n": 8.0})
    outer = trimesh.creation.box((1.0, 1.0, 1.0))
    inner = trimesh.creation.box((0.8, 0.8, 1.0), trimesh.transformations.translation_matrix((0, 0, 0.2)))
    cup = Shape(trimesh.boolean.difference([outer, inner], engine="manifold"), [mat], name="cup")
    lid = Shape(trimesh.creation.box((0.9, 0.9, 0.02), trimesh.transformations.translation_matrix((0.45, 0, 0.7))),
                [mat], name="lid")
    asm = Assembly([Part("cup", cup), Part("lid", lid, axis=(0, 1, 0), pivot=(0.0, 0.0, 0.7))])
    ang = np.linspace(0.0, 2.5, len(L))
    c, s = np.cos(ang), np.sin(ang)
    R = np.zeros((len(L), 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
    rot = np.stack([np.broadcast_to(np.eye(3), R.shape), R])
    k = _run(asm, L, O, monkeypatch, True, rot)
    g = _run(asm, L, O, monkeypatch, False, rot)
    assert np.max(_scaled_diff(k.Ihat, g.Ihat)) < 1e-10
    assert k.stats["faces_covered"] > 0


def test_threads_do_not_change_the_result(monkeypatch):
    obj = rc.build_cases(include=["open_box"])["open_box"]
    L, O = rc.random_geometries(np.random.default_rng(3), 80)
    monkeypatch.setenv("LCSIM_CLIP_THREADS", "1")
    a = _run(obj, L, O, monkeypatch, True).Ihat
    monkeypatch.setenv("LCSIM_CLIP_THREADS", "2")
    b = _run(obj, L, O, monkeypatch, True).Ihat
    np.testing.assert_array_equal(a, b)


def test_auto_takes_the_kernel_for_concave_shapes(monkeypatch):
    """engine="auto": a concave shape takes the exact clip engine and says why; with the kernel
    switched off it falls back to the raster engine; a resolution asks for the raster engine."""
    s = models.load_model("collapsed_cube")
    L, O = rc.random_geometries(np.random.default_rng(5), 8)
    res = render.normalized_irradiance(s, L, O)
    assert res.engine == "clip" and "concave" in res.reason
    assert 0.0 <= res.expected_rel_error < 1e-9
    monkeypatch.setenv("LCSIM_CLIP_KERNEL", "0")
    assert not render._auto_clip(s)
    monkeypatch.delenv("LCSIM_CLIP_KERNEL")
    if render.gl_unavailable_reason() is None:
        assert render.normalized_irradiance(s, L, O, resolution=64).engine == "shadowed"


def _random_solid(seed):
    """3-7 random boxes (rotated on odd seeds) united, minus a sphere on every third seed."""
    rng = np.random.default_rng(seed)
    boxes = [trimesh.creation.box(rng.uniform(0.1, 1.5, 3), trimesh.transformations.compose_matrix(
        angles=rng.uniform(0, np.pi, 3) * (seed % 2), translate=rng.uniform(-0.6, 0.6, 3)))
        for _ in range(int(rng.integers(3, 8)))]
    mesh = trimesh.boolean.union(boxes, engine="manifold")
    if seed % 3 == 0:
        mesh = trimesh.boolean.difference([mesh, trimesh.creation.icosphere(2, rng.uniform(0.3, 0.7))],
                                          engine="manifold")
    return rng, mesh


# 103, 109, 149: a clip line through a repeated vertex (an edge of 2e-18 with a round-off direction)
# cut away part of a face, in the kernel (109: -0.48 %) and in the numpy path (103, 149: up to 0.55 %),
# each against the Embree ray cast; both now skip such edges and the kernel merges such vertices
@pytest.mark.parametrize("seed", [1, 2, 3, 103, 109, 149])
def test_kernel_on_random_box_unions(seed, monkeypatch):
    """Shapes nobody designed on: unions of random overlapping (rotated) boxes, some with a
    spherical cavity (manifold3d booleans: concave corners, walls, overhangs, slivers), random
    geometries with grazing and high phase: the kernel equals the numpy/GEOS path."""
    rng, mesh = _random_solid(seed)
    mat = brdf.Material("p", "phong_modified", {"C_d": 0.5, "C_s": 0.3, "n": 8.0})
    obj = Shape(mesh, [mat], name=f"solid{seed}")
    L, O = rc.random_geometries(rng, 40)
    k = _run(obj, L, O, monkeypatch, True)
    g = _run(obj, L, O, monkeypatch, False)
    assert np.max(_scaled_diff(k.Ihat, g.Ihat)) < 1e-10
    assert k.stats["faces_covered"] > 0


# ------------------------------------------------------------------ occluders as quadrilaterals


def _corrugated_sheet(n=9, seed=0):
    """An open heightfield (two-sided, self-shadowing) of n x n cells, two triangles each, with
    random heights: its triangle pairs are bent, so their projections are convex from some views
    and not from others."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(-1, 1, n + 1), np.linspace(-1, 1, n + 1), indexing="ij")
    z = 0.35 * rng.uniform(-1, 1, x.shape) + 0.4 * np.sin(3 * x)
    v = np.c_[x.ravel(), y.ravel(), z.ravel()]
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    mat = brdf.Material("p", "phong_modified", {"C_d": 0.5, "C_s": 0.3, "n": 8.0})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OpenMeshWarning)         # open on purpose: two-sided
        return Shape(trimesh.Trimesh(v, f, process=False), [mat], name="corrugated")


def test_quad_pairs_are_edge_sharing_triangles():
    """clip.quad_pairs: corners 0, 1, 2 are the first face and 0, 2, 3 the second, each in its own
    winding (a cyclic rotation of its vertex list), the two share the edge 0-2; every face is in at
    most one pair, and on a mesh of quads most faces are paired."""
    for obj in (rc.build_cases(include=["cross"])["cross"], _corrugated_sheet()):
        F = obj.faces
        qf, qv = clip.quad_pairs(F, obj.normals, np.zeros(len(F), dtype=np.int64))
        assert len(qf) > 0.4 * len(F)
        assert len(np.unique(qf[:, [0, 3]])) == 2 * len(qf)
        assert np.all(qf[:, 0] == qf[:, 1]) and np.all(qf[:, 0] == qf[:, 2]) and np.all(qf[:, 0] != qf[:, 3])
        corner = F[qf, qv]                                              # (P,4) vertex ids
        for tri_face, cols in ((qf[:, 0], [0, 1, 2]), (qf[:, 3], [0, 2, 3])):
            want = F[tri_face]
            got = corner[:, cols]
            ok = np.zeros(len(qf), dtype=bool)
            for r in range(3):
                ok |= np.all(np.roll(got, r, axis=1) == want, axis=1)
            assert ok.all()
    sheet = _corrugated_sheet()
    qf, _ = clip.quad_pairs(sheet.faces, sheet.normals, np.zeros(sheet.n_faces, dtype=np.int64))
    assert 2 * len(qf) >= 0.8 * sheet.n_faces                      # a greedy matching: most faces


@pytest.mark.parametrize("name,n", [("cross", 40), ("corrugated", 40)])
def test_quad_occluders_equal_triangles_and_numpy_geos(name, n, monkeypatch):
    """Pairs of triangles subtracted as one convex quadrilateral give the covered fractions of their
    two triangles subtracted apart (to round-off) and the numpy/GEOS path's Î; the run exercises all
    three cases of a pair (counters): one quadrilateral, its projection not convex (two triangles),
    and a pair not wholly in front of the receiver's plane (two triangles, each clipped)."""
    obj = rc.build_cases(include=["cross"])["cross"] if name == "cross" else _corrugated_sheet()
    L, O = rc.random_geometries(np.random.default_rng(11), n)
    monkeypatch.setattr(clip, "_PATCHES", False)       # (the cross's flat faces would go to the patches)
    q = _run(obj, L, O, monkeypatch, True)
    assert q.stats["quads"] > 0 and q.stats["quads_nonconvex"] > 0 and q.stats["quad_fallbacks"] > 0
    monkeypatch.setattr(clip, "_QUADS", False)
    t = _run(obj, L, O, monkeypatch, True)
    assert t.stats["quads"] == 0
    monkeypatch.setattr(clip, "_QUADS", True)
    g = _run(obj, L, O, monkeypatch, False)
    assert np.max(_scaled_diff(q.Ihat, t.Ihat)) < 1e-11
    assert np.max(_scaled_diff(q.Ihat, g.Ihat)) < 1e-10
    base = render.exact_facet_sum(obj, L, O, np.broadcast_to(np.eye(3), (1, n, 3, 3)))
    assert np.max(_scaled_diff(base, g.Ihat)) > 0.01                 # the shadows matter here
    # per face too: the kernel's covered fractions with and without the pairs
    st = clip._static(obj)
    tri, normals, recv_ok, face_part, pivots = st.kernel_arrays()
    outs = []
    for qq in (st.kernel_quads(), (np.zeros((0, 4), np.int64),) * 2):
        out = np.empty((n, st.m))
        cnt = np.zeros((n, 14), dtype=np.int64)
        clipkernel.covered_fractions(tri, normals, L, O, recv_ok, face_part, st.part_convex, st.two_sided, True,
                                     1e-12 * st.radius, np.zeros((0, n, 3, 3)), pivots, out, cnt, 0, n,
                                     clipkernel.FC, 1, *qq, np.full(st.m, -1, np.int64), np.zeros(0),
                                     *clip.Patches.empty().kernel_args(), np.zeros((0, 2, 6)),
                                     np.zeros((0, 2), np.int64))
        outs.append(out)
    assert np.abs(outs[0] - outs[1]).max() < 1e-11
    assert np.count_nonzero(outs[0]) > 0


def test_convex4():
    """The per-view convexity test of a pair's projection: strictly convex either way round; a
    dart (reflex corner), a bow-tie and a straight corner are not."""
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert clipkernel._convex4(sq[:, 0].copy(), sq[:, 1].copy())
    assert clipkernel._convex4(sq[::-1, 0].copy(), sq[::-1, 1].copy())
    for bad in ([[0, 0], [1, 0], [0.3, 0.3], [0, 1]], [[0, 0], [1, 1], [1, 0], [0, 1]],
                [[0, 0], [0.5, 0], [1, 0], [0, 1]]):
        b = np.array(bad, dtype=float)
        assert not clipkernel._convex4(b[:, 0].copy(), b[:, 1].copy())


# ------------------------------------------------------------------ coplanar planes and convex patches


def _fractions(obj, L, O, planes=True, patches=True, quads=True, fronts=False):
    """The kernel's covered fractions (n, m) and summed counters, with or without the coplanar
    skip (clip.plane_groups) and the patch occluders (clip.convex_patches)."""
    st = clip._static(obj)
    n = len(L)
    tri, normals, recv_ok, face_part, pivots = st.kernel_arrays()
    qq = st.kernel_quads(patches and planes) if quads else (np.zeros((0, 4), np.int64),) * 2
    pl = st.kernel_planes() if planes else (np.full(st.m, -1, np.int64), np.zeros(0))
    pa = st.kernel_patches() if (patches and planes) else clip.Patches.empty()
    out = np.empty((n, st.m))
    cnt = np.zeros((n, 14), dtype=np.int64)
    clipkernel.covered_fractions(tri, normals, np.ascontiguousarray(L), np.ascontiguousarray(O), recv_ok, face_part,
                                 st.part_convex, st.two_sided, True, 1e-12 * st.radius, np.zeros((0, n, 3, 3)),
                                 pivots, out, cnt, 0, n, clipkernel.FC, 1, *qq, *pl, *pa.kernel_args(),
                                 *(st.kernel_fronts() if fronts else (np.zeros((0, 2, 6)), np.zeros((0, 2), np.int64))))
    return out, cnt.sum(axis=0)


def test_plane_groups_bound_every_offset():
    """clip.plane_groups: every face of a plane sees every vertex of that plane within the stated
    bound (brute force over all pairs, the kernel's formula n_f . (x - o_f)), the bound is far below
    the kernel's depth tolerance on meshes of flat faces, and a smooth torus has only its planar
    quads (two faces) as planes."""
    for name in ("cross", "wall_on_plate"):
        obj = rc.build_cases(include=[name])[name]
        st = clip._static(obj)
        fplane, pbound = st.kernel_planes()
        assert (fplane >= 0).mean() > 0.9 and len(pbound) >= 10
        assert np.all(pbound < 1e-3 * 1e-12 * st.radius)
        for q in range(len(pbound)):
            idx = np.flatnonzero(fplane == q)
            s = np.einsum("fi,gvi->fgv", st.normals[idx], st.tri[idx]) - \
                np.einsum("fi,fi->f", st.normals[idx], st.tri[idx, 0])[:, None, None]
            assert np.abs(s).max() <= pbound[q] + 1e-15 * st.radius
            # one plane: (nearly) one normal
            assert np.abs(st.normals[idx] - st.normals[idx[0]]).max() < 1e-12
    torus = rc.build_cases(include=["torus"])["torus"]
    fplane, _ = clip._static(torus).kernel_planes()
    assert np.bincount(fplane[fplane >= 0]).max() == 2


@pytest.mark.parametrize("name", ["wall_on_plate", "open_sheet", "cross"])
def test_plane_skip_changes_nothing(name):
    """A receiver skipping the occluders of its own plane gives bit-identical covered fractions
    (each of them would be rejected by the per-triangle depth test) and visits fewer candidates."""
    obj = rc.build_cases(include=[name])[name]
    L, O = rc.random_geometries(np.random.default_rng(5), 40)
    a, ca = _fractions(obj, L, O, planes=True, patches=False)
    b, cb = _fractions(obj, L, O, planes=False, patches=False)
    np.testing.assert_array_equal(a, b)
    assert np.count_nonzero(a) > 0
    assert ca[4] < 0.7 * cb[4]


def test_convex_patches_are_convex_unions_of_their_members():
    """clip.convex_patches: each patch's corners form a convex polygon (counter-clockwise about its
    members' normal, at most 8 corners) whose area equals the sum of its members' areas, members
    of one plane and one patch only, and the pairs left for the quadrilaterals avoid them."""
    for name in ("open_box", "cup"):
        obj = rc.build_cases(include=[name])[name]
        st = clip._static(obj)
        P = st.kernel_patches()
        fplane, _ = st.kernel_planes()
        assert P.n > 10 and len(np.unique(P.mem)) == len(P.mem)
        for r in range(P.n):
            mem = P.mem[P.mstart[r]:P.mstart[r + 1]]
            assert len(mem) >= 3 and len(np.unique(fplane[mem])) == 1
            C = st.tri[P.cface[P.cstart[r]:P.cstart[r + 1]], P.cvert[P.cstart[r]:P.cstart[r + 1]]]
            assert 3 <= len(C) <= 8
            n = st.normals[mem[0]]
            e1 = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(n, e1)
            xy = np.c_[(C - C[0]) @ e1, (C - C[0]) @ e2]
            d1 = np.roll(xy, -1, axis=0) - xy
            turn = d1[:, 0] * np.roll(d1, -1, axis=0)[:, 1] - d1[:, 1] * np.roll(d1, -1, axis=0)[:, 0]
            assert np.all(turn > 0)                                         # strictly convex, ccw
            poly = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
            assert abs(poly - st.areas[mem].sum()) < 1e-12 * poly
            # every member vertex inside the polygon (within round-off)
            V = st.tri[mem].reshape(-1, 3)
            vxy = np.c_[(V - C[0]) @ e1, (V - C[0]) @ e2]
            side = d1[None, :, 0] * (vxy[:, None, 1] - xy[None, :, 1]) - d1[None, :, 1] * (vxy[:, None, 0] - xy[None, :, 0])
            assert side.min() > -1e-12
        qf, _ = st.kernel_quads(True)
        assert not np.isin(qf[:, [0, 3]], P.mem).any()


@pytest.mark.parametrize("name", ["open_box", "cup", "wall_on_plate", "open_sheet"])
def test_patch_occluders_equal_their_triangles(name):
    """A patch subtracted as one convex polygon (clipped to the receiver's front where it straddles
    the receiver's plane) gives the covered fractions of its member triangles taken apart (to
    round-off), on closed and two-sided shapes; the run takes the polygons often."""
    obj = rc.build_cases(include=[name])[name]
    L, O = rc.random_geometries(np.random.default_rng(9), 40)
    a, ca = _fractions(obj, L, O, planes=True, patches=True)
    b, _ = _fractions(obj, L, O, planes=True, patches=False)
    c, _ = _fractions(obj, L, O, planes=False, patches=False, quads=False)
    assert ca[12] > 100
    assert np.count_nonzero(b) > 0
    assert np.abs(a - b).max() < 1e-11
    assert np.abs(a - c).max() < 1e-11


@pytest.mark.parametrize("name", ["gear", "wall_on_plate", "open_sheet"])
def test_plane_front_cull_changes_nothing(name):
    """Receivers whose plane's front box (clip.plane_fronts) misses them along a direction skip it:
    bit-identical covered fractions (closed and two-sided shapes) while some directions are skipped,
    so fewer candidates are visited; and every face that covers a receiver of a plane with a box
    lies in that box (brute force over the covered receivers' planes)."""
    obj = rc.build_cases(include=[name])[name]
    n = 12 if name == "gear" else 40
    L, O = rc.random_geometries(np.random.default_rng(13), n)
    a, ca = _fractions(obj, L, O, fronts=True)
    b, cb = _fractions(obj, L, O, fronts=False)
    np.testing.assert_array_equal(a, b)
    assert np.count_nonzero(a) > 0 and ca[4] < cb[4]
    st = clip._static(obj)
    box, ok = st.kernel_fronts()
    fplane, _ = st.kernel_planes()
    assert (ok > 0).any()
    eps = 1e-12 * st.radius
    for q in np.flatnonzero(ok[:, 0] > 0)[:8]:
        f0 = np.flatnonzero(fplane == q)[0]
        s = (st.tri - st.tri[f0, 0]) @ st.normals[f0]
        front = (s.max(axis=1) > eps) & (fplane != q)
        if ok[q, 0] == 2:
            assert not front.any()
            continue
        V = st.tri[front].reshape(-1, 3)
        assert np.all(V >= box[q, 0, [0, 2, 4]]) and np.all(V <= box[q, 0, [1, 3, 5]])
