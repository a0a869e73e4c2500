"""Convex engine (thesis 2.35): analytic Lambert sphere, exact cube values, parts, engine choice."""
import numpy as np
import pytest
import trimesh

from lcsim_core import models
from lcsim_core.brdf import Material
from lcsim_core.errors import InputError
from lcsim_core.render import convex_irradiance, normalized_irradiance
from lcsim_core.shape import Shape

LAMBERT = Material("white", "lambertian", {"C_d": 1.0})


def _phase_pairs(rng, alpha):
    L = rng.normal(size=(len(alpha), 3))
    L /= np.linalg.norm(L, axis=1)[:, None]
    t = np.cross(L, rng.normal(size=L.shape))
    t /= np.linalg.norm(t, axis=1)[:, None]
    return L, np.cos(alpha)[:, None] * L + np.sin(alpha)[:, None] * t


def lambert_sphere(alpha, radius=1.0, cd=1.0):
    """Î of a Lambertian sphere at phase angle alpha: 2 C_d R² / (3π) [(π - α) cos α + sin α]."""
    return 2 * cd * radius ** 2 / (3 * np.pi) * ((np.pi - alpha) * np.cos(alpha) + np.sin(alpha))


def test_lambert_sphere_phase_function(rng):
    """Icosphere facet sums converge to the analytic sphere as h² (error / 4 per subdivision);
    at 6 subdivisions (81,920 faces) the discretisation error is below 0.1% at every phase
    angle up to 170° (where Î is 0.2% of its opposition value)."""
    alpha = np.radians(np.linspace(0.0, 170.0, 69))
    L, O = _phase_pairs(rng, alpha)
    exact = lambert_sphere(alpha)
    err = {}
    for k in (4, 5, 6):
        s = Shape(trimesh.creation.icosphere(subdivisions=k), [LAMBERT])
        err[k] = np.abs(convex_irradiance(s, L, O) / exact - 1.0).max()
    assert err[6] < 1e-3, err
    assert 3.0 < err[4] / err[5] < 16.0 and 3.0 < err[5] / err[6] < 16.0, err   # converging, not luck


def test_lambert_sphere_albedo_scaling(rng):
    alpha = np.radians([0.0, 45.0, 120.0])
    L, O = _phase_pairs(rng, alpha)
    half = Shape(trimesh.creation.icosphere(subdivisions=5), [Material("g", "lambertian", {"C_d": 0.5})])
    full = Shape(trimesh.creation.icosphere(subdivisions=5), [LAMBERT])
    np.testing.assert_allclose(convex_irradiance(half, L, O), 0.5 * convex_irradiance(full, L, O), rtol=1e-14)


def _phong_face(area, nl, no, ro, cd=0.7, cs=0.3, n=5.0):
    """One face's a f_r (N.L)(N.O) for thesis Phong 2.20, by hand."""
    if nl <= 0 or no <= 0:
        return 0.0
    return area * (cd / np.pi + cs * (n + 2) / (2 * np.pi) * max(ro, 0.0) ** n / nl) * nl * no


def test_cube_known_geometries():
    cube = models.load_model("cube")                    # 2 m cube, Phong 0.7 / 0.3 / 5 (Table 2.4)
    s2 = 1 / np.sqrt(2)
    cases = [  # L, O, expected Î
        ((1, 0, 0), (1, 0, 0), _phong_face(4, 1, 1, 1)),                        # opposition, face-on
        ((1, 0, 0), (0, 1, 0), 0.0),                                          # 90° phase: nothing both lit and seen
        ((1, 0, 0), (-1, 0, 0), 0.0),                                         # back-lit
        ((s2, s2, 0), (s2, s2, 0), 2 * _phong_face(4, s2, s2, 0.0)),          # two faces, R.O = 0
        ((s2, s2, 0), (1, 0, 0), _phong_face(4, s2, 1, s2)),                 # glint-ish on +x
        ((0, 0, 1), (0, s2, s2), _phong_face(4, 1, s2, s2) + _phong_face(4, 0, s2, 0)),
    ]
    L = np.array([c[0] for c in cases], dtype=float)
    O = np.array([c[1] for c in cases], dtype=float)
    got = convex_irradiance(cube, L, O)
    np.testing.assert_allclose(got, [c[2] for c in cases], rtol=1e-13, atol=1e-15)
    assert got[0] == pytest.approx(7.0 / np.pi, rel=1e-13)          # 4 (0.7 + 0.3 * 3.5)/π


def test_assembly_equals_posed_mesh(rng):
    """Rotating L, O into each part's frame == posing the parts and summing the facets."""
    bw = models.box_wing(grid=2, offset_deg=12.0)
    L = rng.normal(size=(25, 3))
    L /= np.linalg.norm(L, axis=1)[:, None]
    O = rng.normal(size=(25, 3))
    O /= np.linalg.norm(O, axis=1)[:, None]
    got = convex_irradiance(bw, L, O)
    rot = bw.rotations(L)
    merged = bw.merged
    part = bw.face_part
    for j in range(len(L)):
        verts = []
        for p, pt in enumerate(bw.parts):
            v = pt.shape.vertices - pt.pivot
            verts.append(v @ rot[p, j].T + pt.pivot)
        faces = np.vstack([pt.shape.faces + sum(len(q.shape.vertices) for q in bw.parts[:p])
                           for p, pt in enumerate(bw.parts)])
        tri = np.vstack(verts)[faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        a = 0.5 * np.linalg.norm(n, axis=1)
        n /= 2 * a[:, None]
        mats = merged.face_materials()
        expect = 0.0
        for i in range(len(faces)):
            expect += a[i] * mats[i].brdf.g(n[i:i + 1], L[j:j + 1], O[j:j + 1])[0, 0]
        assert got[j] == pytest.approx(expect, rel=1e-12, abs=1e-15), (j, part[:3])


def test_entry_point_picks_convex_for_convex_meshes(rng):
    L = rng.normal(size=(10, 3))
    L /= np.linalg.norm(L, axis=1)[:, None]
    res = normalized_irradiance(models.load_model("gem"), L, L[::-1].copy())
    assert res.engine == "convex" and res.resolution is None and res.expected_rel_error == 0.0
    approx = normalized_irradiance(models.load_model("collapsed_cube"), L, L, engine="convex")
    assert approx.engine == "convex" and np.isnan(approx.expected_rel_error)   # no shadows: not exact


def test_bad_directions():
    cube = models.load_model("cube")
    with pytest.raises(InputError, match="unit"):
        convex_irradiance(cube, [[2.0, 0, 0]], [[1.0, 0, 0]])
    with pytest.raises(InputError, match="differ"):
        convex_irradiance(cube, [[1.0, 0, 0]], [[1.0, 0, 0], [0, 1.0, 0]])
    with pytest.raises(InputError, match="engine"):
        normalized_irradiance(cube, [[1.0, 0, 0]], [[1.0, 0, 0]], engine="fast")
