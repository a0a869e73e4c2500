"""The clip engine (lcsim_core.clip): exact shadows and occlusion by polygon clipping.

Checked against hand-computed overlaps of squares, against the convex facet sum on convex
objects, and against the adaptive Embree ray cast of tests/render_cases.py (with its sample
levels raised so that its stated uncertainty is ~1e-4 of Î) on the night's box-wing and on
concave shapes the engine was not developed on. No GL needed."""
import numpy as np
import pytest
import trimesh

from lcsim_core import brdf, clip, models, render
from lcsim_core.errors import InputError
from lcsim_core.shape import Assembly, Part, Shape

import render_cases as rc

LAMBERT = brdf.Material("lambert", "lambertian", {"C_d": 0.6})


def _box(ext, at):
    return trimesh.creation.box(ext, trimesh.transformations.translation_matrix(at))


def _plates():
    """A 1 x 1 x 0.1 m plate (z from 1.0 to 1.1) above a 4 x 4 m plate whose top is z = 0."""
    m = trimesh.util.concatenate([_box((4.0, 4.0, 0.1), (0.0, 0.0, -0.05)), _box((1.0, 1.0, 0.1), (0.0, 0.0, 1.05))])
    return Shape(m, [LAMBERT], name="plates")


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _covered_length(t):
    """Length (along x) of the floor strip that is shadowed or hidden (both 1 m wide in y): the
    hidden square [-0.5, 0.5] and the shadow [-0.5 - 1.1 t, 0.5 - t], cut at the floor's edge -2."""
    a0, a1 = max(-2.0, -0.5 - 1.1 * t), 0.5 - t
    if a1 <= -2.0:
        return 1.0
    if a1 >= -0.5:                                    # the intervals overlap
        return 0.5 - a0
    return 1.0 + (a1 - a0)


@pytest.mark.parametrize("theta_deg", [20.0, 35.0, 42.0, 60.0])
def test_plate_over_plate_sun_shadow_by_hand(theta_deg):
    """Sun at theta from the zenith in the x-z plane, observer at the zenith. The observer does
    not see the floor under the small plate ([-0.5, 0.5]^2); the plate's shadow (the projection
    of the whole 0.1 m thick box along L) is x in [-0.5 - 1.1 t, 0.5 - 1.0 t], t = tan(theta),
    cut at the floor's edge (x = -2; at 60 deg the shadow falls partly off the floor and no longer
    meets the hidden square). The floor's lit-and-visible area is 16 minus the union's length; the
    small plate's top (area 1) is fully lit and seen; no side face is seen (N.O = 0). Lambert:
    Î = (C_d / pi) cos(theta) (16 - covered + 1). The reported round-off bound covers the error."""
    th = np.radians(theta_deg)
    L = np.array([[np.sin(th), 0.0, np.cos(th)]])
    O = np.array([[0.0, 0.0, 1.0]])
    want = 0.6 / np.pi * np.cos(th) * (16.0 - _covered_length(np.tan(th)) + 1.0)
    out = clip.clip_render(_plates(), L, O)
    np.testing.assert_allclose(out.Ihat, want, rtol=1e-12)
    assert out.stats["faces_covered"] >= 1
    assert abs(out.Ihat[0] - want) <= out.error_estimate[0] < 1e-9 * want
    # without shadows only the hidden square is missing
    np.testing.assert_allclose(clip.clip_render(_plates(), L, O, shadows=False).Ihat,
                               0.6 / np.pi * np.cos(th) * 16.0, rtol=1e-12)


@pytest.mark.parametrize("phi_deg", [15.0, 30.0, 65.0])
def test_plate_over_plate_observer_occlusion_by_hand(phi_deg):
    """Sun at the zenith (the shadow is the square under the plate), observer at phi in the
    y-z plane: the plate hides y in [-0.5 - 1.1 t, 0.5 - 1.0 t] of the floor; same union as
    above, Î = (C_d / pi) cos(phi) (16 - covered + 1)."""
    ph = np.radians(phi_deg)
    L = np.array([[0.0, 0.0, 1.0]])
    O = np.array([[0.0, np.sin(ph), np.cos(ph)]])
    want = 0.6 / np.pi * np.cos(ph) * (16.0 - _covered_length(np.tan(ph)) + 1.0)
    np.testing.assert_allclose(clip.clip_irradiance(_plates(), L, O), want, rtol=1e-12)
    # the engine entry point gives the same, labelled
    res = render.normalized_irradiance(_plates(), L, O, engine="clip")
    assert res.engine == "clip" and res.method == "clip" and res.resolution is None
    np.testing.assert_allclose(res.Ihat, want, rtol=1e-12)
    assert 0.0 < res.expected_rel_error < 1e-9


def test_convex_objects_equal_the_facet_sum(rng):
    """Convex shapes (convexity not known beforehand, so the clipping path runs) and an assembly
    of convex parts far apart: the clip engine is the convex facet sum to rounding."""
    L, O = rc.random_geometries(rng, 300)
    mat = brdf.Material("p", "phong_modified", {"C_d": 0.5, "C_s": 0.3, "n": 8.0})
    for mesh in (trimesh.creation.icosphere(2, 1.0), trimesh.creation.box((1.0, 2.0, 0.5)),
                 trimesh.creation.cylinder(0.5, 1.5, sections=24)):
        s = Shape(mesh, [mat])
        assert "is_convex" not in s.__dict__
        got = clip.clip_irradiance(s, L, O)
        np.testing.assert_allclose(got, render.convex_irradiance(s, L, O), rtol=1e-12, atol=1e-15)
    far = Assembly([Part("a", Shape(trimesh.creation.icosphere(2, 0.5), [mat])),
                    Part("b", Shape(_box((0.6, 0.6, 0.6), (5.0, 0.0, 0.0)), [mat]), axis=(0, 0, 1),
                         pivot=(5.0, 0.0, 0.0), angle_rad=0.3)])
    # along +-x the parts do line up: keep those geometries out of the comparison
    ok = (np.abs(L[:, 0]) < 0.9) & (np.abs(O[:, 0]) < 0.9)
    np.testing.assert_allclose(clip.clip_irradiance(far, L[ok], O[ok]),
                               render.convex_irradiance(far, L[ok], O[ok]), rtol=1e-12, atol=1e-15)


def _check_against_rays(obj, L, O, levels, rot=None):
    got = clip.clip_irradiance(obj, L, O, rot)
    ref, unc = rc.ray_reference(obj, L, O, rot, levels=levels)
    scale = np.maximum(ref, 0.1 * np.median(ref))
    # the reference is good to well below 0.1 % (typically 1e-5, at worst 0.1-0.2 %)
    assert np.median(unc / scale) < 1e-4 and np.max(unc / scale) < 2e-3
    err = np.abs(got - ref)
    assert np.all(err <= unc + 1e-9 * scale), (err / scale, unc / scale)
    return got, ref


def test_box_wing_against_ray_cast(rng):
    """The night's model (bus and two Sun-tracking wings): wings and bus shadow and hide each
    other; the clip engine agrees with the ray cast within its stated uncertainty, and the
    shadows are large enough there (up to ~50 % of Î) for the test to tell."""
    bw = models.box_wing(tracking="sun")
    L, O = rc.random_geometries(rng, 16)
    L[:4] = _unit(L[:4] * [1.0, 4.0, 1.0])             # Sun near the wing axis: wing-bus shadows
    got, ref = _check_against_rays(bw, L, O, (6, 7, 8))
    assert np.max((render.convex_irradiance(bw, L, O) - ref) / np.maximum(ref, 0.1 * np.median(ref))) > 0.05
    res = render.normalized_irradiance(bw, L, O)       # the night's default engine choice
    assert res.engine == "clip" and "convex parts" in res.reason
    np.testing.assert_array_equal(res.Ihat, got)


@pytest.mark.parametrize("name,n", [("wall_on_plate", 5), ("open_sheet", 5), ("cross", 4)])
def test_concave_shapes_against_ray_cast(name, n):
    """Held-out concave shapes: a wall shadowing a large face, an open two-sided sheet over a
    box, three crossed boxes (concave corners everywhere)."""
    obj = rc.build_cases(include=[name])[name]
    L, O = rc.random_geometries(np.random.default_rng(11), n)
    got, ref = _check_against_rays(obj, L, O, (5, 6, 7))
    shadowless = render.exact_facet_sum(obj, L, O, np.broadcast_to(np.eye(3), (1, n, 3, 3)))
    assert np.max(shadowless - ref) > 0.02 * np.max(ref)            # shadows matter here


def test_bad_input():
    s = _plates()
    good = np.array([[0.0, 0.0, 1.0]])
    for bad in ([[0.0, 0.0, 2.0]], [[np.nan, 0.0, 1.0]], [[0.0, 0.0, 0.0]], [[0.0, 1.0]]):
        with pytest.raises(InputError):
            clip.clip_irradiance(s, bad, good)
        with pytest.raises(InputError):
            clip.clip_irradiance(s, good, bad)
    with pytest.raises(InputError):
        clip.clip_irradiance(s, np.repeat(good, 2, axis=0), good)
    with pytest.raises(InputError):
        clip.clip_irradiance(s, good, good, part_rotations=np.eye(3)[None, None])
    with pytest.raises(InputError):
        clip.clip_irradiance("not a shape", good, good)
    bw = models.box_wing()
    with pytest.raises(InputError):
        clip.clip_irradiance(bw, good, good, part_rotations=np.full((3, 1, 3, 3), np.nan))
    with pytest.raises(InputError):
        render.normalized_irradiance(s, good, good, engine="clip", method="facet")
    with pytest.raises(InputError):
        render.normalized_irradiance(s, good, good, engine="clipped")
