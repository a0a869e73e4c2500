"""Albedo-area of GEO satellites (seed 001): geometry, 2FM, DM, SP/LFM, the Gaussian panel BRDF.

The signatures are simulated here with known truth (lcsim_core.albedo.geo_scene + convex engine).
Seed 001's Tables 1-2 come from observations that are not available (and Table 1's single-peak rows
disagree by 1.6-1.9x); they are not targets. The tests check the estimators against the truth."""
import numpy as np
import pytest

from lcsim_core import albedo as A
from lcsim_core import brdf as B
from lcsim_core.errors import InputError


def _sig(scene, sat, noise=0.02, seed=1):
    return A.simulate_signature(scene, sat, rng=np.random.default_rng(seed), rel_noise=noise)


@pytest.fixture(scope="module")
def scene():
    return A.geo_scene(3000, sun_dec_deg=-2.0, obs_lat_deg=35.0, obs_dlon_deg=5.0)


# ---------------------------------------------------------------- geometry

def test_body_frame_angles_and_phase_angle():
    sc = A.geo_scene(721, gamma_deg=(-90, 90), sun_dec_deg=0.0, obs_lat_deg=0.0, obs_dlon_deg=0.0)
    sig = A.Signature(sc.s_body, sc.o_body, np.ones(721), sc.range_m)
    # y_b = z_b x v_hat is orbital south: the orbit normal here is +Z, so y_b . Z = -1 for every time
    from lcsim_core.attitude import nadir_pointing, quat_to_dcm
    C = quat_to_dcm(nadir_pointing(sc.r_obj_m, sc.v_obj_mps)[0])
    np.testing.assert_allclose(C[:, 1, 2], -1.0, atol=1e-12)
    # Sun in the orbit plane, observer at the sub-satellite point: gamma = orbital longitude from
    # midnight, theta_s = |gamma| (Sun zenith on the nadir facet), observer at nadir, LPA ~ gamma
    g = np.linspace(-90, 90, 721)
    np.testing.assert_allclose(np.degrees(sig.gamma), g, atol=0.02)     # Sun parallax of the orbit radius: 0.016 deg
    np.testing.assert_allclose(np.degrees(sig.theta_s), np.abs(g), atol=0.02)
    np.testing.assert_allclose(np.degrees(sig.theta_o), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.degrees(sig.lpa), g, atol=0.02)
    assert sig.lpa[0] < 0 < sig.lpa[-1]                      # negative earlier in the night
    np.testing.assert_allclose(sc.range_m, 42_164e3 - 6378.137e3, rtol=1e-12)
    # R_abs: RI = 1 W/sr seen from 36,000 km
    np.testing.assert_allclose(sig.r_abs, -2.5 * np.log10(1.0 / 36e6 ** 2 / 2.518021002e-8))
    # |dPhi| in [0, pi] from independent azimuths
    rng = np.random.default_rng(3)
    s, o = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    sg = A.Signature(s, o, np.ones(50))
    d = np.degrees(np.arctan2(sg.s_body[:, 1], sg.s_body[:, 0]) - np.arctan2(sg.o_body[:, 1], sg.o_body[:, 0]))
    np.testing.assert_allclose(np.degrees(sg.dphi), np.abs((d + 180) % 360 - 180), atol=1e-9)


def test_hat_functions_are_eq4_weights():
    g = np.radians(np.linspace(-75, 75, 301))
    b = A.hat_functions(g)
    np.testing.assert_allclose(b.sum(axis=1), 1.0, atol=1e-12)          # partition of unity
    assert np.all((b > 0).sum(axis=1) <= 2)
    x = np.degrees(g) / 15.0                                             # eq 4: w_R = x - floor(x)
    k = np.floor(x).astype(int) + 5
    wR = x - np.floor(x)
    inside = k < 10
    np.testing.assert_allclose(b[inside, k[inside] + 1], wR[inside], atol=1e-12)
    np.testing.assert_allclose(b[inside, k[inside]], 1 - wR[inside], atol=1e-12)


# ---------------------------------------------------------------- two-facet model

@pytest.mark.filterwarnings("ignore::lcsim_core.shape.OpenMeshWarning")
def test_2fm_nadir_plate_exact(scene):
    """A single nadir Lambertian facet: Y = aA cos(theta_s) cos(theta_o) exactly, so 2FM = aA."""
    from lcsim_core.brdf import Material
    from lcsim_core.shape import Shape
    import trimesh
    plate = trimesh.Trimesh([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    plate.invert() if plate.face_normals[0, 2] < 0 else None     # normal +z = nadir
    shp = Shape(plate, [Material("p", "lambertian", {"C_d": 0.35})], repair=False)
    sig = _sig(scene, shp, noise=0.0)
    r = A.two_facet(sig, pa_min_deg=0.0)
    assert r.aA == pytest.approx(0.35 * 4.0, rel=1e-9)
    assert r.aA_err < 1e-9
    np.testing.assert_allclose(r.beta[np.isfinite(r.beta)], 1.4, rtol=1e-9)


@pytest.mark.parametrize("dims,albedo", [((2.0, 3.0, 2.5), 0.25), ((1.5, 1.5, 3.0), 0.4)])
def test_2fm_box_single_peak_within_10_percent(dims, albedo):
    """Box bus + Sun-tracking Gaussian panel (single peak at PA ~ 0), 2 % noise: 2FM body aA within
    10 % of the truth (same weighted-mean definition from the faces' areas and albedos). The side
    faces are seen (station 20 deg east, Sun 10 deg north), so the truth is not the nadir face's."""
    sc = A.geo_scene(3000, sun_dec_deg=10.0, obs_lat_deg=33.0, obs_dlon_deg=20.0)
    sat = A.geo_satellite(bus_dims_m=dims, bus_albedo=albedo, spo_deg=0.0)
    sig = _sig(sc, sat)
    r = A.two_facet(sig)
    bus = sat.parts[0].shape
    truth = A.two_facet_truth(bus.normals, bus.areas, albedo, sig, r.used)
    nadir_only = albedo * dims[0] * dims[1]
    assert abs(truth / nadir_only - 1) > 0.05                       # side faces matter
    assert abs(r.aA / truth - 1) < 0.10, (r.aA, truth)
    assert 0 < r.aA_err < 0.05 * r.aA


@pytest.mark.parametrize("spo", [-12.0, 10.0, 20.0])
def test_2fm_excludes_an_offset_panel_glint(scene, spo):
    """An offset panel puts its glint at LPA ~ 2 SPO, inside the 2FM's |LPA| >= 20 deg region; the
    glint found by the SP method is excluded, so the body aA stays within 10 % (without that
    exclusion the glint's bin absorbs it: 1.67 m^2 against 1.21 at SPO = 10 deg)."""
    sat = A.geo_satellite(spo_deg=spo)
    sig = _sig(scene, sat)
    r = A.two_facet(sig)
    bus = sat.parts[0].shape
    truth = A.two_facet_truth(bus.normals, bus.areas, 0.3, sig, r.used)
    assert abs(r.aA / truth - 1) < 0.10
    assert any("panel glint" in n for n in r.notes)
    assert A.two_facet(sig, glint=None, clip=None).aA > 1.1 * truth      # the exclusion is what works


# ---------------------------------------------------------------- Gaussian panel BRDF and SP method

def test_gaussian_panel_brdf_normalisation():
    """G_norm by quadrature equals the closed form 2 / (pi sigma^2 cos(theta_i) (1 - e^(-2/sigma^2)))
    where the lobe clears the horizon; the BRDF's directional albedo is C_d + C_s at every incidence."""
    for sg in (0.05, 0.2):
        th = np.radians([0.0, 20.0, 40.0])
        closed = 2.0 / (np.pi * sg ** 2 * np.cos(th) * -np.expm1(-2.0 / sg ** 2))
        np.testing.assert_allclose(B.gaussian_gnorm(th, sg), closed, rtol=1e-6)
    rep = B.check_brdf(B.GaussianPanel(C_s=0.7, C_d=0.2, sigma=0.1), n_theta=10)
    np.testing.assert_allclose(rep.albedo, 0.9, atol=2e-4)
    assert rep.positive and not rep.reciprocal


def test_gaussian_panel_glsl_matches_numpy():
    from lcsim_core import render
    if render.gl_unavailable_reason() is not None:
        pytest.skip("no OpenGL")
    rng = np.random.default_rng(5)
    b = B.GaussianPanel(C_s=0.8, C_d=0.1, sigma=0.15)
    N = np.tile([0.0, 0.0, 1.0], (3000, 1))
    th = rng.uniform(0, np.radians(60), 3000)        # cos(theta_i) >= 0.5 > 2.5 sigma: closed form exact
    ph = rng.uniform(0, 2 * np.pi, 3000)
    L = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    R = 2 * L[:, 2:3] * N - L
    O = R + rng.normal(scale=0.1, size=R.shape)
    O[:, 2] = np.abs(O[:, 2]) + 0.05
    O /= np.linalg.norm(O, axis=1, keepdims=True)
    got = render.evaluate_glsl_brdf([B.Material("m", b)], N, L, O)
    want = np.array([b.fr(N[i:i + 1], L[i:i + 1], O[i:i + 1])[0, 0] for i in range(len(N))]) * L[:, 2]
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-6 * want.max())
    # near grazing (cos theta_i down to 0.01) the GLSL lobe integral is the fitted approximation: 1.2 %
    b = B.GaussianPanel(C_s=0.8, sigma=0.1)
    th = np.arccos(np.linspace(0.01, 0.6, 400))
    L = np.column_stack([np.sin(th), np.zeros_like(th), np.cos(th)])
    N = np.tile([0.0, 0.0, 1.0], (400, 1))
    O = 2 * L[:, 2:3] * N - L + np.array([0.0, 0.05, 0.05])
    O /= np.linalg.norm(O, axis=1, keepdims=True)
    got = render.evaluate_glsl_brdf([B.Material("m", b)], N, L, O)
    want = b.fr(N[:1], L, O)[:, 0] * L[:, 2]
    np.testing.assert_allclose(got, want, rtol=0.015)


def test_lfm_slope_is_4_over_sigma2():
    """ERRATA: ln g against cos(theta*) has slope 4/sigma^2 near the glint (not 1/sigma^2)."""
    for sg in (0.05, 0.1, 0.2):
        ts = np.linspace(0, 1.5 * sg, 400)
        lnY = np.log(7.0) - 2 * np.sin(ts) ** 2 / sg ** 2
        r = A.linear_fit_method(np.cos(ts), lnY, tol=0.1)
        assert r.ok
        assert r.sigma == pytest.approx(sg, rel=0.02)
        assert r.P == pytest.approx(7.0, rel=0.02)


@pytest.mark.parametrize("spo", [-20.0, -11.5, -3.0, 0.0, 7.3, 14.0, 20.0])
def test_sp_method_offset_and_spaa(scene, spo):
    """SPaA within 10 % of a C_s A for a Gaussian-lobe panel; the offset within 1 deg (2 % noise)."""
    sat = A.geo_satellite(bus_dims_m=(2.0, 3.0, 2.5), bus_albedo=0.25, panel_area_m2=20.0,
                          panel_albedo=0.8, panel_sigma=0.1, spo_deg=spo)
    r = A.solar_panel(_sig(scene, sat))
    assert abs(r.spo_deg - spo) < 1.0
    assert abs(r.aA / 16.0 - 1) < 0.10, r.aA
    assert r.sigma == pytest.approx(0.1, rel=0.05)
    assert 0 < r.aA_err < 0.1 * r.aA


# ---------------------------------------------------------------- differential method

def _dm_catalog():
    entries = []
    for k, (dec, lat, dlon, dims, alb) in enumerate([(8, 30, 0, (2, 2, 2), 0.3), (-12, 40, 15, (2.5, 2, 2), 0.25),
                                                       (15, 20, -10, (1.8, 2.2, 2.0), 0.35)]):
        sc = A.geo_scene(1500, sun_dec_deg=dec, obs_lat_deg=lat, obs_dlon_deg=dlon)
        for typ, ant in (("single", ()), ("double_left", (-35.0,))):
            sat = A.geo_satellite(bus_dims_m=dims, bus_albedo=alb, antennas=ant)
            sig = _sig(sc, sat, seed=10 + k)
            bus = sat.parts[0].shape
            m = np.abs(sig.lpa) > np.radians(40)
            aA = A.two_facet_truth(bus.normals, bus.areas, alb, sig, m)
            entries.append((sig, typ, aA))
    return A.BaselineCatalog.from_signatures(entries)


def test_dm_reproduces_aA_ratio_and_type():
    cat = _dm_catalog()
    sc = A.geo_scene(1500, sun_dec_deg=3.0, obs_lat_deg=35.0, obs_dlon_deg=5.0)
    s1 = A.geo_satellite(bus_dims_m=(2.0, 2.0, 2.0), bus_albedo=0.2)
    s2 = A.geo_satellite(bus_dims_m=(3.0, 3.0, 3.0), bus_albedo=0.3)      # aA ratio (1.5^2 x 1.5) = 3.375
    r1 = A.differential(_sig(sc, s1, seed=21), cat)
    r2 = A.differential(_sig(sc, s2, seed=22), cat)
    assert r1.signature_type == r2.signature_type == "single"
    assert abs((r2.aA / r1.aA) / 3.375 - 1) < 0.10, r2.aA / r1.aA
    # the type rule (smallest dR scatter) recognises an east-antenna (double-left) object and a
    # single-peak one, observed at a geometry the catalogue covers (one of its nights)
    sc1 = A.geo_scene(1500, sun_dec_deg=8.0, obs_lat_deg=30.0, obs_dlon_deg=0.0)
    s3 = A.geo_satellite(bus_dims_m=(2.4, 2.4, 2.4), bus_albedo=0.2, antennas=(-35.0,), antenna_area_m2=5.76)
    r3 = A.differential(_sig(sc1, s3, seed=23), cat)
    assert r3.signature_type == "double_left", r3.type_scatter
    r4 = A.differential(_sig(sc1, A.geo_satellite(bus_dims_m=(2.4, 2.4, 2.4), bus_albedo=0.2), seed=24), cat)
    assert r4.signature_type == "single", r4.type_scatter
    assert r1.aA_err > 0


def test_dm_catalog_neighbours_match_bruteforce():
    cat = _dm_catalog()
    rng = np.random.default_rng(0)
    q = np.column_stack([rng.uniform(20, 80, 20), rng.uniform(0, 150, 20)])
    d, ix = cat.tree("single").query(q, k=25)
    P = cat.points["single"]
    for i in range(20):
        dd = np.sort(np.hypot(*(P - q[i]).T))[:25]
        np.testing.assert_allclose(d[i], dd, rtol=1e-12)


# ---------------------------------------------------------------- bad input

def test_bad_input_errors_and_flags(scene):
    sat = A.geo_satellite()
    sig = _sig(scene, sat)
    with pytest.raises(InputError, match="Lambertian observations"):
        A.two_facet(sig.subset(np.abs(sig.lpa) < np.radians(15)))       # no Lambertian region
    with pytest.raises(InputError, match="need >="):
        A.two_facet(sig.subset(np.arange(sig.n) < 5))                   # too few points
    with pytest.raises(InputError):
        A.solar_panel(sig.subset(np.arange(sig.n) < 3))
    ri = sig.ri.copy()
    ri[::10] = np.nan
    s2 = A.Signature(sig.s_body, sig.o_body, ri, sig.range_m)
    assert s2.n_dropped == len(ri[::10]) and s2.n == sig.n - s2.n_dropped    # flagged, not silent
    bad = sig.s_body.copy()
    bad[3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        A.Signature(bad, sig.o_body, sig.ri)
    # no glint in this signature (Sun 10 deg north: the mirror direction misses the station)
    sc = A.geo_scene(1500, sun_dec_deg=12.0, obs_lat_deg=33.0, obs_dlon_deg=20.0)
    with pytest.raises(InputError, match="glint"):
        A.solar_panel(_sig(sc, A.geo_satellite(panel_sigma=0.02)))


def test_dm_type_rule_all_four_types_on_a_catalogue_night():
    """The synthetic catalogue (four types x four nights): new objects (other size and albedo, other
    noise) observed on one of the catalogue's nights get their own type. (Across nights the rule is
    weaker: (theta_s, |dPhi|) do not carry the observer zenith an antenna's brightness depends on.)"""
    cat = A.synthetic_catalog()
    assert set(cat.points) == set(A.SIGNATURE_TYPES) and cat.size > 8000
    sc = A.geo_scene(1200, sun_dec_deg=-5.0, obs_lat_deg=45.0, obs_dlon_deg=20.0)
    for typ, ant in {"single": (), "double_left": (-35.0,), "double_right": (35.0,), "triple": (-35.0, 35.0)}.items():
        sat = A.geo_satellite(bus_dims_m=(2.2, 2.2, 2.64), bus_albedo=0.3, antennas=ant, antenna_area_m2=2.2 ** 2)
        r = A.differential(_sig(sc, sat, seed=9), cat)
        assert r.signature_type == typ, r.type_scatter


def test_catalog_roundtrip(tmp_path):
    cat = _dm_catalog()
    cat.write(tmp_path / "cat.ecsv")
    back = A.BaselineCatalog.read(tmp_path / "cat.ecsv")
    assert back.aA_mean == pytest.approx(cat.aA_mean)
    for k in cat.points:
        np.testing.assert_allclose(back.points[k], cat.points[k])
    with pytest.raises(InputError):
        A.BaselineCatalog.read(tmp_path / "missing.ecsv")


def test_gaussian_panel_as_truth_material_in_the_shadowed_engine():
    """A convex box of gaussian_panel rendered by the shadowed (GLSL) engine equals the convex facet
    sum (numpy) within the engine's stated error, for directions where the lobe clears the horizon."""
    from lcsim_core import render
    from lcsim_core.models import grid_box
    from lcsim_core.shape import Shape
    if render.gl_unavailable_reason() is not None:
        pytest.skip("no OpenGL")
    shp = Shape(grid_box((1.0, 1.0, 1.0)), [B.Material("gp", "gaussian_panel", {"C_s": 0.6, "C_d": 0.3, "sigma": 0.3})])
    rng = np.random.default_rng(1)
    L = rng.normal(size=(64, 3))
    L /= np.linalg.norm(L, axis=1, keepdims=True)
    O = L + 0.4 * rng.normal(size=L.shape)
    O /= np.linalg.norm(O, axis=1, keepdims=True)
    ref = render.convex_irradiance(shp, L, O)
    got = render.normalized_irradiance(shp, L, O, engine="shadowed", resolution=128)
    ok = ref > 0.05 * ref.max()
    err = np.abs(got.Ihat[ok] - ref[ok]).mean() / ref[ok].mean()
    # the GLSL closed-form lobe integral differs from the numpy table only near grazing incidence
    assert err < max(3 * got.expected_rel_error, 0.02), err
