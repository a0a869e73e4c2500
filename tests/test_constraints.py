"""Observer constraints: penumbra against brute-force integration, skip safety, elevation, Moon, darkness."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from lcsim_core import constraints as C
from station_config import load_station

AU = 1.495978707e11
R_E = 6378137.0


def brute_force_fraction(r_obj: np.ndarray, r_sun: np.ndarray, earth_radius: float, m: int = 1128,
                         polar_radius: float | None = None) -> float:
    """Visible fraction of the solar disk by direct sampling: ~1e6 equal-solid-angle directions.

    Directions fill the Sun's tangent cone on a regular m x m grid of the Lambert azimuthal
    equal-area projection about the Sun's centre (equal areas there are equal solid angles);
    each ray from the object is tested against the Earth sphere by the ray-sphere
    intersection (no angular radii involved). Midpoint grids on smooth boundaries converge
    like N^-3/4: the error at m = 1128 is ~1e-5 (checked against m = 2256 while writing).
    With ``polar_radius`` the Earth is the oblate spheroid (earth_radius, earth_radius,
    polar_radius) about the z axis: the ray test runs in coordinates with z stretched by
    earth_radius / polar_radius, where the spheroid is a sphere.
    """
    s = r_sun - r_obj
    rs = np.linalg.norm(s)
    s_hat = s / rs
    half = math.asin(6.957e8 / rs)
    rho_max = 2.0 * math.sin(half / 2.0)
    e1 = np.cross(s_hat, [0.0, 0.0, 1.0]) if abs(s_hat[2]) < 0.9 else np.cross(s_hat, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(s_hat, e1)
    # turn the grid by an irrational angle so that no shadow edge runs along a grid row
    # (an aligned straight edge would make a staircase error ~1/m)
    e1, e2 = math.cos(0.6180339887) * e1 + math.sin(0.6180339887) * e2, -math.sin(0.6180339887) * e1 + math.cos(0.6180339887) * e2
    g = (np.arange(m) + 0.5) / m * 2.0 * rho_max - rho_max
    X, Y = np.meshgrid(g, g, indexing="ij")
    rho = np.hypot(X, Y).ravel()
    inside = rho <= rho_max
    rho, X, Y = rho[inside], X.ravel()[inside], Y.ravel()[inside]
    c = 2.0 * np.arcsin(rho / 2.0)
    k = np.sin(c) / rho
    if polar_radius is not None:
        stretch = np.array([1.0, 1.0, earth_radius / polar_radius])
        d = np.cos(c)[:, None] * s_hat + k[:, None] * (X[:, None] * e1 + Y[:, None] * e2)
        d, o = d * stretch, r_obj * stretch
        dd, do = np.einsum("ij,ij->i", d, d), d @ o
        blocked = (do < 0.0) & (do ** 2 - dd * (o @ o - earth_radius ** 2) >= 0.0)
        return 1.0 - blocked.mean()
    # ray directions d = cos c s_hat + k (X e1 + Y e2); only d . r_obj is needed
    d_dot_r = np.cos(c) * (s_hat @ r_obj) + k * (X * (e1 @ r_obj) + Y * (e2 @ r_obj))
    disc = d_dot_r ** 2 - (r_obj @ r_obj - earth_radius ** 2)
    blocked = (d_dot_r < 0.0) & (disc >= 0.0)
    return 1.0 - blocked.mean()


def planar_thesis_fraction(r_obj, r_sun, earth_radius):
    """Thesis eqs 2.96-2.98 (planar circle overlap on angular radii), for comparison."""
    s = r_sun - r_obj
    es = math.asin(6.957e8 / np.linalg.norm(s))
    ee = math.asin(earth_radius / np.linalg.norm(r_obj))
    eps = math.acos(-(s @ r_obj) / (np.linalg.norm(s) * np.linalg.norm(r_obj)))
    if eps >= es + ee:
        return 1.0
    if eps <= ee - es:
        return 0.0
    e1 = (eps ** 2 - ee ** 2 + es ** 2) / (2 * eps)
    e2 = (eps ** 2 + ee ** 2 - es ** 2) / (2 * eps)
    a1 = math.pi * es ** 2 - es ** 2 * math.acos(e1 / es) + e1 * math.sqrt(es ** 2 - e1 ** 2)
    a2 = ee ** 2 * math.acos(e2 / ee) - e2 * math.sqrt(ee ** 2 - e2 ** 2)
    return (a1 - a2) / (math.pi * es ** 2)


def _orbit_scan(radius_m: float, sun_dec_deg: float, n_pen: int, deep: bool = True):
    """Object positions on a circular orbit in the x-y plane crossing the shadow, Sun along +x tilted
    by sun_dec; returns (r_obj (n,3), r_sun (3,)): points spread through entry and exit
    penumbra, plus (deep) two umbra and two sunlit points."""
    dec = math.radians(sun_dec_deg)
    r_sun = AU * np.array([math.cos(dec), 0.0, math.sin(dec)])
    # geometric shadow edges from the anti-Sun direction (approximate, to place the scan points)
    ee = math.asin(R_E / radius_m)
    es = 6.957e8 / AU
    # orbit angle from the anti-Sun meridian where the angle to the shadow axis is eps
    def phi_for(eps):
        return math.acos(min(1.0, math.cos(eps) / math.cos(dec)))
    lo, hi = phi_for(max(ee - es - 1e-3, 0.0)), phi_for(ee + es + 1e-3)
    extra = [0.0, 0.5 * lo, hi + 0.3, math.pi / 2] if deep else []   # umbra, umbra, Sun, Sun
    pen = np.linspace(lo, hi, n_pen)
    phis = np.concatenate([pen, -pen, extra])
    ang = math.pi + phis
    r = radius_m * np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=-1)
    return r, r_sun


@pytest.mark.parametrize("name, radius_m, dec", [
    ("GEO", 42164.0e3, -8.0),     # grazing passage (shadow season edge)
    ("GEO", 42164.0e3, 0.0),      # equinox, central passage
    ("LEO", R_E + 500e3, 0.0),
    ("LEO", R_E + 500e3, 60.0),   # high beta angle: the limb far from the orbit plane
])
def test_penumbra_matches_brute_force(name, radius_m, dec):
    r, r_sun = _orbit_scan(radius_m, dec, n_pen=14)
    f = C.penumbra_fraction(r, r_sun, earth_radius_m=R_E)
    ref = np.array([brute_force_fraction(ri, r_sun, R_E) for ri in r])
    assert np.any((ref > 0.05) & (ref < 0.95)), "scan must cross the penumbra"
    np.testing.assert_allclose(f, ref, atol=1e-4, rtol=0)


@pytest.mark.parametrize("radius_m, dec", [
    (42164.0e3, -8.0),         # GEO at the shadow-season edge: the limb that matters is at ~ -30 deg
    (R_E + 500e3, 60.0),       # LEO at a high beta angle: the limb is near the pole
])
def test_default_limb_radius_matches_the_wgs84_ellipsoid(radius_m, dec):
    """The default Earth (a sphere with the WGS-84 radius at the limb point facing the Sun)
    against brute-force rays on the oblate WGS-84 spheroid itself; the equatorial radius there
    errs by several per cent, so the scan really tests the radius choice."""
    r, r_sun = _orbit_scan(radius_m, dec, n_pen=8, deep=False)
    ref = np.array([brute_force_fraction(ri, r_sun, C.WGS84_A_M, polar_radius=C.WGS84_B_M) for ri in r])
    assert np.any((ref > 0.05) & (ref < 0.95))
    np.testing.assert_allclose(C.penumbra_fraction(r, r_sun), ref, atol=1e-4, rtol=0)
    assert np.abs(C.penumbra_fraction(r, r_sun, earth_radius_m=C.WGS84_A_M) - ref).max() > 0.01


def test_penumbra_exact_limits_and_annulus():
    r_sun = np.array([AU, 0.0, 0.0])
    deep = np.array([[-42164e3, 0, 0], [-(R_E + 400e3), 0, 0], [-1e6 * 300, 0, 0]])  # on the axis
    day = np.array([[42164e3, 0, 0], [0, R_E + 400e3, 0], [0, 0, 42164e3]])
    f_deep = C.penumbra_fraction(deep, r_sun)
    assert np.all(f_deep[:2] == 0.0)
    assert np.all(C.penumbra_fraction(day, r_sun) == 1.0)
    # beyond the umbra tip (~1.38e9 m) on the axis the Earth covers the centre of a wider Sun
    far = np.array([-3e9, 0.0, 0.0])
    a, b = math.asin(6.957e8 / (AU + 3e9)), math.asin(R_E / 3e9)
    expected = 1 - (1 - math.cos(b)) / (1 - math.cos(a))
    assert C.penumbra_fraction(far, r_sun, earth_radius_m=R_E) == pytest.approx(expected, abs=1e-12)
    # inside the Earth: dark; a failed propagation (NaN) stays unknown
    assert C.penumbra_fraction(np.array([1e6, 0, 0]), r_sun) == 0.0
    assert np.isnan(C.penumbra_fraction(np.array([np.nan, 0, 0]), r_sun))


def test_spherical_agrees_with_thesis_planar_where_planar_is_good():
    """At GEO (Earth disk 8.7 deg) the thesis's planar formula, checked here as printed, is accurate
    to ~5e-5; the spherical one must agree with it there."""
    r, r_sun = _orbit_scan(42164.0e3, -8.0, n_pen=12, deep=False)
    f = C.penumbra_fraction(r, r_sun, earth_radius_m=R_E)
    planar = np.array([planar_thesis_fraction(ri, r_sun, R_E) for ri in r])
    np.testing.assert_allclose(f, planar, atol=2e-4)


def test_skip_far_from_shadow_is_exact(rng):
    """The cheap full-Sun test never skips a point whose overlap geometry differs from 1."""
    n = 200_000
    radius = rng.uniform(R_E + 150e3, 5e8, n)
    # concentrate directions near the shadow boundary cone of each radius, plus uniform ones
    ee = np.arcsin(R_E / radius)
    theta = np.where(rng.random(n) < 0.8, ee + rng.normal(0, 0.01, n), rng.uniform(0, np.pi, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    r = radius[:, None] * np.stack([-np.cos(theta), np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi)], -1)
    r_sun = np.array([AU, 0.0, 0.0])
    f_skip = C.penumbra_fraction(r, r_sun)
    f_full = C.penumbra_fraction(r, r_sun, skip=False)
    assert np.mean((f_full > 0) & (f_full < 1)) > 0.05
    np.testing.assert_array_equal(f_skip[f_skip == 1.0] == f_full[f_skip == 1.0], True)
    np.testing.assert_allclose(f_skip, f_full, atol=1e-15, rtol=0)


def test_limb_radius_between_polar_and_equatorial():
    r_sun = np.array([AU, 0.0, 0.0])
    # equatorial shadow crossing: limb point on the equator -> equatorial radius
    r_eq = np.array([-42164e3 * math.cos(0.15), 42164e3 * math.sin(0.15), 0.0])
    assert C.earth_limb_radius_m(r_eq, r_sun) == pytest.approx(C.WGS84_A_M, abs=1e-6)
    # object above the shadow axis toward the pole: limb point at high latitude -> near polar
    r_pol = np.array([-42164e3 * math.cos(0.15), 0.0, 42164e3 * math.sin(0.15)])
    rp = C.earth_limb_radius_m(r_pol, r_sun)
    assert C.WGS84_B_M <= rp < C.WGS84_B_M + 200.0


def test_cap_overlap_limits():
    a, b = 0.01, 0.5
    assert C.cap_overlap_sr(a, b, a + b + 1e-9) == 0.0
    assert C.cap_overlap_sr(a, b, b - a - 1e-9) == pytest.approx(2 * math.pi * (1 - math.cos(a)), rel=1e-12)
    # continuity at both contacts
    assert C.cap_overlap_sr(a, b, a + b - 1e-12) < 1e-14
    assert C.cap_overlap_sr(a, b, b - a + 1e-12) == pytest.approx(2 * math.pi * (1 - math.cos(a)), rel=1e-6)
    # equal hemispheres a quarter turn apart overlap in a lune of 1/4 sphere -> pi sr
    assert C.cap_overlap_sr(math.pi / 2, math.pi / 2, math.pi / 2) == pytest.approx(math.pi, rel=1e-12)


def _frame_at(t):
    return C.station_frame(t, load_station("pogs"))


def test_elevation_and_moon_separation_against_astropy():
    """Elevation/azimuth of a fixed GCRS point and of the Moon against astropy AltAz (no refraction)."""
    import astropy.units as u
    from astropy.coordinates import AltAz, CartesianRepresentation, GCRS, SkyCoord
    from lcsim_core.time import time_grid
    st = load_station("pogs")
    t = time_grid("2024-06-17T03:00:00", "2024-06-17T09:00:00", 1800)
    frame = C.station_frame(t, st)
    r = np.array([2.0e7, -3.5e7, 1.2e7])
    el, rng = C.elevation_rad(np.broadcast_to(r, (1, len(t), 3)), frame)
    az = C.azimuth_rad(np.broadcast_to(r, (1, len(t), 3)), frame)
    sc = SkyCoord(CartesianRepresentation(*(r[:, None] * np.ones(len(t))) * u.m), frame=GCRS(obstime=t))
    aa = sc.transform_to(AltAz(obstime=t, location=st.location, pressure=0 * u.hPa))
    # astropy AltAz from GCRS includes aberration (<= 21 arcsec) and the GCRS->topocentric
    # light-time convention; allow 30 arcsec
    np.testing.assert_allclose(np.degrees(el[0]), aa.alt.deg, atol=30 / 3600)
    d_az = (np.degrees(az[0]) - aa.az.deg + 180) % 360 - 180
    np.testing.assert_allclose(d_az * np.cos(el[0]), 0, atol=30 / 3600)
    # Moon separation: the Moon itself is at 0; a point beside it at the constructed angle
    moon_dir = frame.r_moon_m - frame.r_obs_m
    assert np.allclose(C.moon_separation_rad(frame.r_moon_m, frame.r_moon_m, frame.r_obs_m), 0, atol=1e-12)
    perp = np.cross(moon_dir, [0, 0, 1.0])
    perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
    u_ = moon_dir / np.linalg.norm(moon_dir, axis=-1, keepdims=True)
    target = frame.r_obs_m + 3.6e7 * (math.cos(0.3) * u_ + math.sin(0.3) * perp)
    np.testing.assert_allclose(C.moon_separation_rad(target, frame.r_moon_m, frame.r_obs_m), 0.3, atol=1e-12)


def test_station_dark_against_astropy_sun_altitude():
    import astropy.units as u
    from astropy.coordinates import AltAz, get_body
    from lcsim_core.time import time_grid
    st = load_station("pogs")
    t = time_grid("2024-06-17T00:00:00", "2024-06-17T12:00:00", 600)
    alt = np.degrees(C.sun_altitude_rad(t, st))
    ref = get_body("sun", t, st.location).transform_to(AltAz(obstime=t, location=st.location, pressure=0 * u.hPa))
    # apparent (astropy, with aberration and light time) vs geometric: < 30 arcsec
    np.testing.assert_allclose(alt, ref.alt.deg, atol=30 / 3600)
    dark = C.station_dark(t, st, -12.0)
    np.testing.assert_array_equal(dark, alt <= -12.0)
    assert dark.any() and not dark.all()


def test_evaluate_skip_equals_full_and_snr_hook():
    from lcsim_core.time import time_grid
    st = load_station("pogs")
    t = time_grid("2024-06-17T04:00:00", "2024-06-17T11:00:00", 120)
    frame = _frame_at(t)
    n = len(t)
    rng = np.random.default_rng(3)
    # random GCRS points at LEO..GEO radii, plus a failed-propagation row
    dirs = rng.normal(size=(60, 1, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    r = dirs * rng.uniform(7e6, 4.3e7, (60, 1, 1)) * np.ones((1, n, 1))
    err = np.zeros((60, n), int)
    err[0] = 6
    states = SimpleNamespace(r_gcrs_m=r, error=err)
    fast = C.evaluate(states, t, st, frame=frame)
    full = C.evaluate(states, t, st, frame=frame, full=True)
    np.testing.assert_array_equal(fast.observable, full.observable)
    assert fast.observable.any()
    assert not fast.valid[0].any() and not fast.observable[0].any()
    assert fast.snr_evaluated is False and fast.snr_ok is None
    # elevation mask from the station limit
    np.testing.assert_array_equal(full.above, full.valid & (full.geometry.el_rad > math.radians(15)))

    # a horizon mask raises the limit where it is higher than the fixed 15 deg
    from station_config import preset_dir
    from station_config.loader import parse_station
    masked = parse_station((preset_dir() / "pogs.toml").read_text().replace(
        "sun_altitude_max_deg = -12.0", "sun_altitude_max_deg = -12.0\nhorizon_mask = [[0, 40], [180, 5]]"))
    wm = C.evaluate(states, t, masked, frame=frame, full=True)
    az = wm.geometry.az_rad
    limit = np.maximum(math.radians(15), masked.constraints.horizon_mask(az))
    np.testing.assert_array_equal(wm.above, wm.valid & (wm.geometry.el_rad > limit))
    assert (wm.above != full.above).any()

    seen = {}

    def snr_fn(objects, times, geometry):
        seen["geometry"] = geometry
        return np.where(geometry.range_m < 2e7, 10.0, 1.0)

    with_snr = C.evaluate(states, t, st, frame=frame, snr_fn=snr_fn, objects=list(range(60)))
    assert with_snr.snr_evaluated and seen["geometry"].frame is frame
    np.testing.assert_array_equal(with_snr.observable, fast.observable & (fast.geometry.range_m < 2e7))
