"""Geometry stress (issue 16): zero and 180 deg phase, grazing Sun and observer, objects on the shadow
boundary, LEO at 200 km and GEO through the float32 GPU pass, leap-second and day-boundary times; each
against an analytic value, a second engine or a conservation/continuity property."""
from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from astropy.time import Time

from lcsim_core import frames, render
from lcsim_core.brdf import GRAZING_COS, Material
from lcsim_core.constraints import R_SUN_M, WGS84_A_M, penumbra_fraction
from lcsim_core.shape import Shape
from lcsim_core.time import time_grid
from lcsim_core.units import AU_M
from station_config import load_station

GL = render.gl_unavailable_reason()
needs_gl = pytest.mark.skipif(GL is not None, reason=f"no GL: {GL}")


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.fixture(scope="module")
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    return Shape(mesh, [Material("white", "lambertian", {"C_d": 1.0})], name="sphere")


@pytest.fixture(scope="module")
def cube():
    return Shape(trimesh.creation.box(extents=(1.0, 1.0, 1.0)), [Material("white", "lambertian", {"C_d": 0.5})],
                 name="cube")


def _lambert_sphere(alpha, c_d=1.0, radius=1.0):
    """Normalized irradiance of a Lambertian sphere, m^2: 2 C_d R^2 / (3 pi) [(pi - a) cos a + sin a]."""
    return 2.0 * c_d * radius ** 2 / (3.0 * math.pi) * ((math.pi - alpha) * np.cos(alpha) + np.sin(alpha))


def test_phase_zero_and_180_against_the_lambert_sphere(sphere):
    alpha = np.array([0.0, 1e-8, 0.5, math.pi / 2, math.pi - 1e-6, math.pi])
    L = np.tile([0.0, 0.0, 1.0], (alpha.size, 1))
    O = np.column_stack([np.sin(alpha), np.zeros_like(alpha), np.cos(alpha)])
    ihat = render.convex_irradiance(sphere, L, O)
    ref = _lambert_sphere(alpha)
    assert np.all(np.isfinite(ihat)) and np.all(ihat >= 0)
    np.testing.assert_allclose(ihat[:4], ref[:4], rtol=2e-3)       # icosphere facets: 1e-3 level
    assert ihat[-1] == 0.0 and ihat[-2] < 1e-9                      # back-lit: nothing reflected


def test_grazing_sun_and_observer_on_a_cube_face_are_continuous(cube):
    # Sun sweeping through the plane of the +z face: Î must go smoothly to the side faces' share,
    # never jump, go negative or NaN
    eps = np.concatenate([-np.logspace(-2, -13, 12), [0.0], np.logspace(-13, -2, 12)])
    L = _unit(np.column_stack([np.ones_like(eps), np.zeros_like(eps), eps]))
    O = np.tile(_unit([1.0, 0.3, 0.5]), (eps.size, 1))
    ihat = render.convex_irradiance(cube, L, O)
    assert np.all(np.isfinite(ihat)) and np.all(ihat >= 0)
    assert np.max(np.abs(np.diff(ihat))) < 1e-2 * np.max(ihat)
    # analytic: Lambertian faces, C_d/pi * area * cos_i * cos_o summed over faces lit and seen
    n = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    cl, co = L @ n.T, O @ n.T                       # cosines below GRAZING_COS count as 0 (documented)
    cl, co = np.where(cl >= GRAZING_COS, cl, 0.0), np.where(co >= GRAZING_COS, co, 0.0)
    ref = 0.5 / math.pi * np.sum(cl * co, axis=1)
    np.testing.assert_allclose(ihat, ref, rtol=1e-12, atol=1e-15)


def test_shadow_boundary_is_continuous_and_the_skip_exact():
    # an object crossing the Earth's shadow at GEO distance: f_Sun goes 1 -> 0 monotonically through
    # the penumbra, exactly 1 / 0 outside / inside, and the skipped evaluation equals the full one
    r_sun = np.array([AU_M, 0.0, 0.0])
    d = 4.2164e7
    # the shadow axis is -x; sweep y across the umbra edge at x = -d
    half_umbra = WGS84_A_M - d * (R_SUN_M - WGS84_A_M) / AU_M
    half_pen = WGS84_A_M + d * (R_SUN_M + WGS84_A_M) / AU_M
    y = np.linspace(half_umbra - 2e5, half_pen + 2e5, 4001)
    r = np.column_stack([np.full_like(y, -d), y, np.zeros_like(y)])
    f = penumbra_fraction(r, r_sun, earth_radius_m=WGS84_A_M)
    g = penumbra_fraction(r, r_sun, earth_radius_m=WGS84_A_M, skip=False)
    assert np.array_equal(f, g)
    assert np.all((f >= 0) & (f <= 1)) and np.all(np.diff(f) >= -1e-12)
    assert f[0] == 0.0 and f[-1] == 1.0
    inside = (y > half_umbra + 2e3) & (y < half_pen - 2e3)
    assert np.all((f[inside] > 0) & (f[inside] < 1))
    assert np.max(np.abs(np.diff(f))) < 5e-3                        # no jump anywhere
    # exactly on the geometric shadow cylinder's edge the Sun is half covered to ~1 %
    k = np.argmin(np.abs(y - WGS84_A_M))
    assert 0.4 < f[k] < 0.6


def _directions(r_obj, r_sun, r_obs):
    return _unit(r_sun - r_obj), _unit(r_obs - r_obj)


@needs_gl
@pytest.mark.parametrize("orbit", ["leo200", "geo"])
def test_float32_gpu_pass_matches_the_facet_sum_for_leo_and_geo(cube, orbit):
    """Only unit directions reach the GPU (float32): the shadowed engine on a convex cube equals the
    float64 facet sum to its expected error, for geometry from a 200 km LEO pass and a GEO object."""
    st = load_station("pogs")
    t = time_grid("2024-06-17T05:00", "2024-06-17T05:10", 20.0)
    r_obs = frames.station_gcrs(st.location, t)
    up = _unit(r_obs)
    if orbit == "leo200":
        east = _unit(np.cross([0, 0, 1.0], up))
        s = np.linspace(-1, 1, len(t))[:, None]
        r_obj = up * (np.linalg.norm(r_obs, axis=1, keepdims=True) + 2.0e5) + east * s * 8e5
    else:
        r_obj = up * 4.2164e7
    r_sun = np.tile([0.3 * AU_M, -0.9 * AU_M, 0.3 * AU_M], (len(t), 1))
    L, O = _directions(r_obj, r_sun, r_obs)
    conv = render.convex_irradiance(cube, L, O)
    res = render.normalized_irradiance(cube, L, O, engine="shadowed", shadows=True)
    assert np.all(np.isfinite(res.Ihat)) and np.all(res.Ihat >= 0)
    lit = conv > 1e-3 * conv.max()
    np.testing.assert_allclose(res.Ihat[lit], conv[lit], rtol=max(3 * res.expected_rel_error, 5e-3))


@needs_gl
def test_gpu_pass_at_zero_and_180_phase_and_grazing(cube):
    L = _unit([[1.0, 0.2, 0.3]] * 3 + [[1.0, 0.0, 1e-7]])
    O = np.array([L[0], -L[1], _unit([0.2, 1.0, -0.1]), [0.0, 0.0, 1.0]])
    conv = render.convex_irradiance(cube, L, O)
    res = render.normalized_irradiance(cube, L, O, engine="shadowed", shadows=True)
    assert np.all(np.isfinite(res.Ihat)) and np.all(res.Ihat >= 0)
    assert res.Ihat[1] == pytest.approx(0.0, abs=1e-6)              # 180 deg phase: dark
    np.testing.assert_allclose(res.Ihat[[0, 2]], conv[[0, 2]], rtol=max(3 * res.expected_rel_error, 5e-3))


def test_leap_second_and_day_boundary_times_are_continuous():
    st = load_station("pogs")
    t = time_grid("2016-12-31T23:59:50", "2017-01-01T00:00:10", 1.0)
    assert len(t) == 22 and t[10].isot == "2016-12-31T23:59:60.000"      # the leap second is a sample
    r = frames.station_gcrs(st.location, t)
    step = np.linalg.norm(np.diff(r, axis=0), axis=1)
    assert np.ptp(step) < 1e-3 * step.mean()                          # no 1-s jump (465 m) at the leap second
    # a day boundary without a leap second: the same
    t2 = time_grid("2024-06-17T23:59:58", "2024-06-18T00:00:02", 0.5)
    r2 = frames.station_gcrs(st.location, t2)
    s2 = np.linalg.norm(np.diff(r2, axis=0), axis=1)
    assert np.ptp(s2) < 1e-3 * s2.mean()
    # and the times themselves are exact SI steps across both
    assert np.allclose(np.diff((t - t[0]).to_value("s")), 1.0, atol=1e-9)
    assert (Time("2017-01-01T00:00:00") - Time("2016-12-31T23:59:59")).to_value("s") == pytest.approx(2.0)
