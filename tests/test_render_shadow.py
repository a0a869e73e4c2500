"""Shadowed engine (moderngl shadow mapping) against the numpy BRDFs, the convex engine and
an independent trimesh ray-cast reference. Runs on Mesa llvmpipe when there is no GPU."""
import numpy as np
import pytest

from lcsim_core import models, render
from lcsim_core.brdf import REGISTRY, Material, get_brdf
import render_cases as rc

pytestmark = pytest.mark.gl
_REASON = render.gl_unavailable_reason()
if _REASON is not None:
    pytest.skip(f"no EGL/OpenGL 3.3 context at all, so the shadowed engine cannot run: {_REASON}",
                allow_module_level=True)


def _dirs(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def _mean_err(got, ref):
    """mean |error| / mean Î: the error relative to the light curve's level."""
    return np.abs(got - ref).mean() / ref.mean()


BRDF_GRID = [
    ("lambertian", {"C_d": 0.8}),
    ("phong", {"C_d": 0.7, "C_s": 0.3, "n": 5.0}),
    ("phong", {"C_d": 0.15, "C_s": 0.25, "n": 0.26}),
    ("phong", {"C_d": 0.1, "C_s": 0.9, "n": 20.0}),
    ("phong_modified", {"C_d": 0.4, "C_s": 0.5, "n": 12.0}),
    ("blinn_phong", {"C_d": 0.5, "C_s": 0.4, "n": 30.0}),
    ("glossy", {"C_d": 0.3, "C_s": 0.6, "sigma": 0.3}),
    ("cook_torrance", {"C_d": 0.3, "C_s": 0.5, "roughness": 0.3}),
    ("cook_torrance", {"C_d": 0.2, "C_s": 0.04, "roughness": 0.6, "fresnel": "full"}),
    ("oren_nayar", {"C_d": 0.7, "roughness": 0.5}),
    ("ashikhmin_shirley", {"C_d": 0.5, "C_s": 0.3, "n_u": 10.0}),
    ("ashikhmin_shirley", {"C_d": 0.5, "C_s": 0.3, "n_u": 10.0, "n_v": 100.0}),
    ("lambert_mirror", {"C_d": 0.5, "C_s": 0.4, "width_rad": 0.05}),
]


def test_every_registry_model_has_glsl():
    assert set(REGISTRY) <= set(render._GLSL_MODEL), set(REGISTRY) - set(render._GLSL_MODEL)


@pytest.mark.parametrize("name,params", BRDF_GRID, ids=[f"{n}-{i}" for i, (n, _) in enumerate(BRDF_GRID)])
def test_glsl_brdf_matches_numpy(name, params, rng):
    """The GLSL fr (N.L) of the shading pass == numpy fr (N.L) (float32 tolerance)."""
    brdf = get_brdf(name, **params)
    k = 4000
    N, L, O = _dirs(rng, k), _dirs(rng, k), _dirs(rng, k)
    # keep directions where both cosines exceed 0.05 (float32 1/(N.O) terms blow up at grazing)
    keep = (np.einsum("ij,ij->i", N, L) > 0.05) & (np.einsum("ij,ij->i", N, O) > 0.05)
    # add exact glint directions (O = R) so specular peaks are compared too
    Ng, Lg = N[:200], L[:200]
    Rg = 2 * np.einsum("ij,ij->i", Ng, Lg)[:, None] * Ng - Lg
    okg = (np.einsum("ij,ij->i", Ng, Lg) > 0.05) & (np.einsum("ij,ij->i", Ng, Rg) > 0.05)
    N = np.vstack([N[keep], Ng[okg]])
    L = np.vstack([L[keep], Lg[okg]])
    O = np.vstack([O[keep], Rg[okg]])
    U = render.default_tangents(N)
    got = render.evaluate_glsl_brdf([Material("m", brdf)], N, L, O, U)
    nl = np.einsum("ij,ij->i", N, L)
    expect = np.array([brdf.fr(N[i:i + 1], L[i:i + 1], O[i:i + 1], U[i:i + 1])[0, 0] for i in range(len(N))]) * nl
    # llvmpipe's float32 acos costs the glossy lobe ~5e-4 relative; everything else is ~1e-6
    rtol = 1e-3 if name == "glossy" else 2e-4
    np.testing.assert_allclose(got, expect, rtol=rtol, atol=1e-6 * expect.max())


def test_glsl_default_width_glint_resolved(rng):
    """lambert_mirror at the solar-disk width: the float32 glint is still right at its peak."""
    brdf = get_brdf("lambert_mirror", C_d=0.2, C_s=0.7)
    N = np.array([[0.0, 0.0, 1.0]] * 3)
    L = np.array([[0.6, 0.0, 0.8]] * 3)
    ang = np.array([0.0, 1e-3, 3e-3])                   # rad off the mirror direction
    O = np.column_stack([-0.6 * np.cos(ang) + 0.8 * np.sin(ang), np.zeros(3), 0.8 * np.cos(ang) + 0.6 * np.sin(ang)])
    got = render.evaluate_glsl_brdf([Material("m", brdf)], N, L, O)
    expect = brdf.fr(N[:1], L, O)[:, 0] * 0.8
    np.testing.assert_allclose(got, expect, rtol=2e-3)


@pytest.mark.parametrize("name", ["cube", "gem", "cylinder"])
def test_shadowed_equals_convex_on_convex_meshes(name, rng):
    """At the default resolution the render agrees with the exact facet sum within 0.2%."""
    s = models.load_model(name)
    L, O = _dirs(rng, 300), _dirs(rng, 300)
    exact = render.convex_irradiance(s, L, O)
    res = render.normalized_irradiance(s, L, O, engine="shadowed")
    assert res.engine == "shadowed" and res.resolution == render.DEFAULT_RESOLUTION
    assert not res.shadow_pass                          # convex: the Sun pass is skipped
    err = _mean_err(res.Ihat, exact)
    assert err < 2e-3, err
    assert abs(res.Ihat.sum() / exact.sum() - 1) < 1e-3


def test_skipping_the_shadow_pass_is_safe(rng):
    """Convex mesh: the full path (Sun pass + shadow test) gives what the skip gives.
    The difference is the shadow-acne error of the bias choice (about 1e-4 of the peak)."""
    s = models.load_model("gem")
    L, O = _dirs(rng, 400), _dirs(rng, 400)
    skip = render.ShadowRenderer(s, 128)
    full = render.ShadowRenderer(s, 128, shadows=True)
    assert not skip.shadows and full.shadows
    a, b = skip.render(L, O), full.render(L, O)
    assert np.abs(a - b).max() <= 3e-4 * a.max()
    assert np.abs(a - b).mean() <= 1e-4 * a.mean()


def _high_phase(rng, n, min_deg=60.0):
    """Sun/observer pairs with phase angle above min_deg (where shadows matter most)."""
    out_l, out_o = [], []
    while sum(len(x) for x in out_l) < n:
        L, O = _dirs(rng, 4 * n), _dirs(rng, 4 * n)
        ok = np.degrees(np.arccos(np.einsum("ij,ij->i", L, O))) > min_deg
        out_l.append(L[ok])
        out_o.append(O[ok])
    return np.vstack(out_l)[:n], np.vstack(out_o)[:n]


@pytest.mark.parametrize("obj,level", [
    pytest.param(lambda: models.load_model("collapsed_cube"), 5, id="collapsed_cube"),
    pytest.param(lambda: models.load_model("collapsed_house"), 5, id="collapsed_house"),
    pytest.param(lambda: models.box_wing(grid=5, offset_deg=5.0), 3, id="box_wing_900"),
    # 0 deg offset: the panel edges sit exactly at grazing Sun incidence (brdf.GRAZING_COS)
    pytest.param(lambda: models.box_wing(grid=5, offset_deg=0.0), 3, id="box_wing_900_no_offset"),
])
def test_shadowed_concave_against_ray_cast(obj, level, rng):
    """≥ 100 random high-phase geometries: mean error ≤ 0.5% of Î against ray casting with
    4**level points per face (1024 on the big faces of the collapsed solids, 64 on the box-wing's
    small ones; the reference's own error is < 0.05%, see bench_render)."""
    o = obj()
    L, O = _high_phase(rng, 120)
    ref = render.reference_irradiance(o, L, O, level=level)
    # the raster engine (engine="auto" takes the exact clip engine for the box-wing: tests/test_clip.py)
    res = render.normalized_irradiance(o, L, O, engine="shadowed")
    assert res.engine == "shadowed" and res.shadow_pass
    # the shadows matter here: ignoring them is far off
    assert _mean_err(render.convex_irradiance(o, L, O), ref) > 0.03
    err = _mean_err(res.Ihat, ref)
    assert err < 5e-3, err
    assert abs(res.Ihat.sum() / ref.sum() - 1) < 5e-3
    assert res.method == "pixel"
    # the per-call figure is the call's worst-step statement from the scene (two-resolution estimate),
    # not the fitted mean over other shapes: at least the call's mean error
    assert res.expected_rel_error == res.call_error_max and res.expected_rel_error > err
    plain = render.normalized_irradiance(o, L[:4], O[:4], engine="shadowed", estimate=None)
    assert plain.expected_rel_error == pytest.approx(render.expected_error(render.DEFAULT_RESOLUTION))


def test_results_do_not_depend_on_batching(rng):
    """A step renders the same alone, inside a batch, or in the second atlas of a call."""
    bw = models.box_wing(grid=2, offset_deg=3.0)
    r = render.ShadowRenderer(bw, 256, samples=0)          # 16 x 16 tiles per atlas
    L, O = _dirs(rng, 300), _dirs(rng, 300)
    all_at_once = r.render(L, O)
    for j in (0, 137, 256, 299):
        alone = r.render(L[j:j + 1], O[j:j + 1])
        assert alone[0] == pytest.approx(all_at_once[j], rel=1e-5, abs=1e-9)   # float32 mip sums


def test_explicit_part_rotations(rng):
    """part_rotations override the assembly's own motion: giving its own rotations is a no-op,
    giving identity rotations equals the wings at 0° (fixed)."""
    L, O = _dirs(rng, 64), _dirs(rng, 64)
    bw = models.box_wing(grid=2)
    own = render.normalized_irradiance(bw, L, O).Ihat
    given = render.normalized_irradiance(bw, L, O, part_rotations=bw.rotations(L)).Ihat
    np.testing.assert_allclose(given, own, rtol=1e-6, atol=1e-9)
    ident = np.broadcast_to(np.eye(3), (3, 64, 3, 3))
    fixed0 = models.box_wing(grid=2, tracking="fixed", wing_angle_deg=0.0)
    a = render.normalized_irradiance(bw, L, O, part_rotations=ident).Ihat
    b = render.normalized_irradiance(fixed0, L, O).Ihat
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)


def test_mipmap_and_readback_reductions_agree(rng):
    s = models.load_model("collapsed_cube")
    L, O = _dirs(rng, 200), _dirs(rng, 200)
    a = render.ShadowRenderer(s, 64, reduce="mipmap").render(L, O)
    b = render.ShadowRenderer(s, 64, reduce="readback").render(L, O)
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7 * b.max())


def test_resolution_validation():
    from lcsim_core.errors import InputError
    with pytest.raises(InputError, match="power of two"):
        render.ShadowRenderer(models.load_model("cube"), 100)


def test_open_plate_is_two_sided(rng):
    """An open surface (a 1 m² plate) renders both sides: the side facing the Sun and observer
    reflects like a facet with that normal; one side lit and the other seen gives nothing."""
    import trimesh
    import warnings
    from lcsim_core.shape import OpenMeshWarning, Shape
    plate = trimesh.Trimesh([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]],
                            [[0, 1, 2], [0, 2, 3]], process=False)
    mat = Material("w", "lambertian", {"C_d": 0.6})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OpenMeshWarning)
        up = Shape(plate, [mat])
        down = Shape(trimesh.Trimesh(plate.vertices, plate.faces[:, ::-1], process=False), [mat])
    L, O = _dirs(rng, 200), _dirs(rng, 200)
    # exact: whichever side faces both the Sun and the observer reflects; facet sums per side
    exact = render.convex_irradiance(up, L, O) + render.convex_irradiance(down, L, O)
    res = render.normalized_irradiance(up, L, O, engine="shadowed")
    assert res.engine == "shadowed" and res.shadow_pass     # open: not convex, shadows on
    assert _mean_err(res.Ihat, exact) < 5e-3
    np.testing.assert_allclose(res.Ihat[exact == 0], 0.0, atol=1e-6)
    # engine="auto" takes the exact clip engine for an open (non-convex) surface
    auto = render.normalized_irradiance(up, L, O)
    assert auto.engine == "clip" and "concave" in auto.reason
    np.testing.assert_allclose(auto.Ihat, exact, rtol=1e-12, atol=1e-15)


def test_pixel_method_has_no_acne_on_open_meshes():
    """Open (two-sided) meshes hold the lit face itself in the Sun's depth map; a depth bias alone
    left acne that did not shrink with the resolution (open_sheet: -1 % mean at 1024 px). With
    the lookup offset along the normal (as the facet method's), the pixel method on an open V fold
    (never used to set a constant) agrees with the exact clip engine, and much better than the
    old settings (no offset, slope bias 1.5: 0.18 % against 0.65 % mean, measured)."""
    import trimesh
    import warnings
    from lcsim_core.shape import OpenMeshWarning, Shape
    v = np.array([[-1, -0.7, 0.4], [0, -0.7, -0.2], [1, -0.7, 0.4], [-1, 0.7, 0.4], [0, 0.7, -0.2],
                  [1, 0.7, 0.4]], float)
    vv, ff = trimesh.remesh.subdivide_to_size(v, np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]]), 0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OpenMeshWarning)
        fold = Shape(trimesh.Trimesh(vv, ff, process=False), [Material("w", "lambertian", {"C_d": 0.6})])
    rng = np.random.default_rng(4)
    L, O = _dirs(rng, 120), _dirs(rng, 120)
    ref = render.normalized_irradiance(fold, L, O, engine="clip").Ihat
    floor = np.maximum(ref, 0.1 * np.median(ref))

    def err(**kw):
        return np.abs(render.ShadowRenderer(fold, 256, method="pixel", **kw).render(L, O) - ref) / floor

    new, old = err(), err(normal_offset=0.0, bias_slope=1.5)
    assert new.mean() < 3.5e-3 and new.mean() < old.mean() / 2, (new.mean(), old.mean())


def test_renderers_of_different_objects_do_not_share_state(rng):
    """The GL programs are shared by every renderer: a renderer used after another one was
    made (or used) for a different object still renders its own object (materials, pivots,
    orthographic half-width), also through the entry point's renderer cache."""
    L, O = _dirs(rng, 40), _dirs(rng, 40)
    cc = models.load_model("collapsed_cube")
    r1 = render.ShadowRenderer(cc, 64)
    first = r1.render(L, O)
    r2 = render.ShadowRenderer(models.box_wing(grid=2), 64)
    r2.render(L, O)
    np.testing.assert_allclose(r1.render(L, O), first, rtol=1e-6, atol=1e-9)
    ref = render.reference_irradiance(cc, L, O, level=4)
    assert _mean_err(first, ref) < 1e-2
    a = render.normalized_irradiance(cc, L, O).Ihat
    render.normalized_irradiance(models.load_model("collapsed_house"), L, O)
    np.testing.assert_allclose(render.normalized_irradiance(cc, L, O).Ihat, a, rtol=1e-6, atol=1e-9)


def test_batches_fit_the_rotation_texture(rng):
    """At r = 16 an atlas holds 65536 tiles, more rows than a GL texture may have (16384 on
    llvmpipe): the part rotations must still reach the shaders, so a long call renders what
    the same steps give in calls of at most max_steps."""
    bw = models.box_wing(grid=1, offset_deg=3.0)
    r = render.ShadowRenderer(bw, 16, samples=0)
    k = r.max_steps
    L, O = _dirs(rng, k + 64), _dirs(rng, k + 64)
    whole = r.render(L, O)
    parts = np.concatenate([r.render(L[:k], O[:k]), r.render(L[k:], O[k:])])
    np.testing.assert_allclose(whole, parts, rtol=1e-6, atol=1e-9)
    ref = render.reference_irradiance(bw, L[-64:], O[-64:], level=2)
    # r = 16 without MSAA is coarse (~13% here), but not garbage (was 8x off before batches were capped)
    assert _mean_err(whole[-64:], ref) < 0.3
    r.release()


def test_no_gl_errors_across_atlases_and_renderers(rng):
    """New atlas sizes, a second renderer and the BRDF evaluator leave no GL error behind
    (a released framebuffer left bound made moderngl's next framebuffer raise one)."""
    ctx = render._context()
    ctx.error                                              # clear what earlier tests left
    bw = models.box_wing(grid=1)
    r = render.ShadowRenderer(bw, 64, samples=0)
    for n in (10, 300, 2000):                              # three atlas sizes
        r.render(_dirs(rng, n), _dirs(rng, n))
    render.ShadowRenderer(models.load_model("collapsed_cube"), 32).render(_dirs(rng, 5), _dirs(rng, 5))
    r.render(_dirs(rng, 5), _dirs(rng, 5))
    N = _dirs(rng, 8)
    render.evaluate_glsl_brdf([Material("m", get_brdf("lambertian", C_d=0.5))], N, N, N)
    assert ctx.error == "GL_NO_ERROR"
    r.release()


def test_pixel_front_test_stops_leaks_at_the_foot_of_steps():
    """front_test=True (the facet method's two-map shadow test in the pixel method): on a stepped
    shape grazed by the Sun (render_cases' ziggurat) light no longer leaks onto the foot of each
    riser; against the exact clip engine the mean error falls by more than 2x at 128 px (measured
    2.55 -> 0.66 % on 120 geometries). It is off by default: on the box-wing at high phase it doubles
    the error (test_shadowed_concave_against_ray_cast fails with it: 0.84 % against 0.5 %)."""
    obj = rc.build_fresh_cases(["ziggurat"])["ziggurat"]
    L, O = rc.random_geometries(np.random.default_rng(31), 60)
    ref = render.normalized_irradiance(obj, L, O, engine="clip").Ihat
    floor = np.maximum(ref, 0.1 * np.median(ref))

    def err(**kw):
        rend = render.ShadowRenderer(obj, 128, method="pixel", **kw)
        try:
            return np.abs(rend.render(L, O) - ref) / floor, rend
        finally:
            rend.release()

    (old, r_old), (new, r_new) = err(), err(front_test=True)
    assert not r_old.front_test and r_new.front_test
    assert new.mean() < old.mean() / 2, (new.mean(), old.mean())
