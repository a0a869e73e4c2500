"""BRDFs: vectorized values against a per-pair reference written from the printed formulas
(explicit R, H, angles), numerical energy/reciprocity/positivity checks over parameter grids,
normalisations against quadrature, and the Fresnel term against Snell + Fresnel's equations."""
import tracemalloc

import numpy as np
import pytest
from scipy.integrate import dblquad

from lcsim_core import brdf as B
from lcsim_core.constants import SUN_ANGULAR_RADIUS_RAD
from lcsim_core.errors import InputError


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def hemi(rng, n, N=(0, 0, 1.0)):
    v = unit(rng.normal(size=(n, 3)))
    return np.where((v @ np.asarray(N))[:, None] < 0, -v, v)


# ---------------------------------------------------------------- per-pair reference formulas

def ref_fr(b, n, l, o, u=None):
    """Straight from the thesis / seed formulas, one (N, L, O) triple, scalar math."""
    p = b.params
    nl, no = n @ l, n @ o
    r = 2 * nl * n - l
    h = unit(l + o)
    nh, hl = n @ h, h @ l
    diff = p.get("C_d", 0) / np.pi
    if b.name == "lambertian":
        return diff
    if b.name == "phong":
        return diff + p["C_s"] * (p["n"] + 2) / (2 * np.pi) * max(o @ r, 0) ** p["n"] / nl
    if b.name == "phong_modified":
        return diff + p["C_s"] * (p["n"] + 2) / (2 * np.pi) * max(o @ r, 0) ** p["n"]
    if b.name == "blinn_phong":
        return diff + p["C_s"] * (p["n"] + 2) / (2 * np.pi) * max(nh, 0) ** p["n"] / (4 * nl * no)
    if b.name == "glossy":
        psi = np.arccos(np.clip(r @ o, -1, 1))
        return diff + p["C_s"] / (2 * np.pi * p["sigma"] ** 2 * nl) * np.exp(-psi ** 2 / (2 * p["sigma"] ** 2))
    if b.name == "cook_torrance":
        a = p["roughness"]
        tan2 = (1 - nh ** 2) / nh ** 2
        D = np.exp(-tan2 / a ** 2) / (np.pi * a ** 2 * nh ** 4)
        G = min(1, 2 * nh * no / (o @ h), 2 * nh * nl / (o @ h))
        if b.fresnel == "schlick":
            F = p["C_s"] + (1 - p["C_s"]) * (1 - hl) ** 5
        else:
            F = fresnel_snell(np.arccos(hl), b.n_index)
        return diff + D * G * F / (4 * nl * no)
    if b.name == "oren_nayar":
        s2 = p["roughness"] ** 2
        A_ = 1 - 0.5 * s2 / (s2 + 0.33)
        B_ = 0.45 * s2 / (s2 + 0.09)
        pl, po = l - nl * n, o - no * n
        C = (pl @ po) / (np.linalg.norm(pl) * np.linalg.norm(po))
        ti, to = np.arccos(nl), np.arccos(no)
        al, be = max(ti, to), min(ti, to)
        return p["C_d"] / np.pi * (A_ + B_ * max(C, 0) * np.sin(al) * np.tan(be))
    if b.name == "ashikhmin_shirley":
        v = np.cross(n, u)
        F = p["C_s"] + (1 - p["C_s"]) * (1 - hl) ** 5
        rd = 28 * p["C_d"] / (23 * np.pi) * (1 - p["C_s"]) * (1 - (1 - nl / 2) ** 5) * (1 - (1 - no / 2) ** 5)
        e = (p["n_u"] * (h @ u) ** 2 + p["n_v"] * (h @ v) ** 2) / (1 - nh ** 2)
        rs = np.sqrt((p["n_u"] + 1) * (p["n_v"] + 1)) / (8 * np.pi) * nh ** e / (hl * max(nl, no)) * F
        return rd + rs
    if b.name == "lambert_mirror":
        kap = 4 / p["width_rad"] ** 2
        K = kap * np.exp(kap * (r @ o - 1)) / (2 * np.pi * (1 - np.exp(-2 * kap)))
        return diff + p["C_s"] * K / no
    raise AssertionError(b.name)


def fresnel_snell(theta_i, n2):
    """Unpolarised reflectance from Snell's law and Fresnel's equations (rs, rp)."""
    ci = np.cos(theta_i)
    st = np.sin(theta_i) / n2
    ct = np.sqrt(1 - st ** 2)
    rs = (ci - n2 * ct) / (ci + n2 * ct)
    rp = (n2 * ci - ct) / (n2 * ci + ct)
    return 0.5 * (rs ** 2 + rp ** 2)


MODELS = [
    B.get_brdf("lambertian", C_d=0.6),
    B.get_brdf("phong", C_d=0.7, C_s=0.3, n=5),
    B.get_brdf("phong", C_d=0.15, C_s=0.25, n=0.26),
    B.get_brdf("phong_modified", C_d=0.5, C_s=0.4, n=12.5),
    B.get_brdf("blinn_phong", C_d=0.5, C_s=0.5, n=30),
    B.get_brdf("glossy", C_d=0.4, C_s=0.5, sigma=0.2),
    B.get_brdf("cook_torrance", C_d=0.3, C_s=0.4, roughness=0.3),
    B.CookTorrance(fresnel="full", C_d=0.2, C_s=0.04, roughness=0.5),
    B.CookTorrance(fresnel="full", C_d=0.0, C_s=0.04, roughness=0.5, refractive_index=2.4),
    B.get_brdf("oren_nayar", C_d=0.8, roughness=0.4),
    B.get_brdf("ashikhmin_shirley", C_d=0.5, C_s=0.3, n_u=40),
    B.get_brdf("ashikhmin_shirley", C_d=0.5, C_s=0.3, n_u=10, n_v=300),
    B.get_brdf("lambert_mirror", C_d=0.3, C_s=0.6, width_rad=0.05),
]


@pytest.mark.parametrize("b", MODELS, ids=repr)
def test_vectorized_fr_matches_per_pair_formula(b, rng):
    N = unit(rng.normal(size=(7, 3)))
    U = B.default_tangents(N)
    L = unit(rng.normal(size=(40, 3)))
    O = unit(L + rng.normal(scale=0.4, size=(40, 3)))    # many pairs near the specular lobes
    F = b.fr(N, L, O, U)
    assert F.shape == (40, 7)
    checked = 0
    for i in range(40):
        for j in range(7):
            if N[j] @ L[i] > 0.05 and N[j] @ O[i] > 0.05:
                np.testing.assert_allclose(F[i, j], ref_fr(b, N[j], L[i], O[i], U[j]), rtol=1e-9,
                                           atol=1e-12)
                checked += 1
    assert checked > 30
    G = b.g(N, L, O, U)
    np.testing.assert_allclose(G, F * np.maximum(L @ N.T, 0) * np.maximum(O @ N.T, 0), rtol=1e-10,
                               atol=1e-13)
    assert np.all(np.isfinite(b.fr(N, -L, O, U)))          # finite below the horizon too


def test_registry_and_validation():
    assert set(B.REGISTRY) == {"lambertian", "phong", "phong_modified", "blinn_phong", "glossy",
                               "cook_torrance", "oren_nayar", "ashikhmin_shirley", "lambert_mirror",
                               "gaussian_panel"}
    assert isinstance(B.get_brdf("Blinn-Phong", C_d=0.1, C_s=0.2, n=3), B.BlinnPhong)
    with pytest.raises(InputError, match="unknown BRDF"):
        B.get_brdf("velvet")
    with pytest.raises(InputError) as e:
        B.get_brdf("phong", C_d=1.5, C_s=0.1, n=2)
    assert e.value.field == "C_d"
    with pytest.raises(InputError):
        B.get_brdf("phong", C_d=0.5, C_s=0.1)                 # n missing
    with pytest.raises(InputError):
        B.get_brdf("lambertian", C_d=0.5, shininess=3)
    with pytest.raises(InputError):
        B.get_brdf("phong_modified", C_d=0.7, C_s=0.5, n=3)   # C_d + C_s > 1
    with pytest.raises(InputError):
        B.Lambertian(C_d=0.5).fr(np.zeros((3, 2)), [[0, 0, 1.0]], [[0, 0, 1.0]])


def test_materials_table_2_1():
    want = {"solar_panel": (0.15, 0.25, 0.26), "bus": (0.34, 0.40, 8.9), "mli": (0.1, 0.9, 20),
            "white_paint": (0.9, 0.1, 1)}
    for name, (cd, cs, n) in want.items():
        m = B.get_material(name)
        assert m.brdf.name == "phong" and m.params == {"C_d": cd, "C_s": cs, "n": n}
    m = B.Material("panel", "lambert_mirror", {"C_d": 0.1, "C_s": 0.8})
    assert isinstance(m.brdf, B.LambertMirror) and m.params["C_s"] == 0.8
    with pytest.raises(InputError):
        B.Material("x", B.Lambertian(C_d=0.2), {"C_d": 0.3})


# ---------------------------------------------------------------- checker over parameter grids

GRID = [
    ("lambertian", {"C_d": [0.0, 0.3, 1.0]}),
    ("phong", {"C_d": [0.15, 0.7], "C_s": [0.25, 0.3], "n": [0.26, 5, 200]}),
    ("phong_modified", {"C_d": [0.0, 0.5], "C_s": [0.5], "n": [0.5, 10, 1000]}),
    ("blinn_phong", {"C_d": [0.5], "C_s": [0.5], "n": [1, 50, 2000]}),
    ("glossy", {"C_d": [0.5], "C_s": [0.5], "sigma": [0.02, 0.3]}),
    ("cook_torrance", {"C_d": [0.0, 0.6], "C_s": [0.05, 0.4], "roughness": [0.05, 0.5, 1.0]}),
    ("oren_nayar", {"C_d": [1.0], "roughness": [0.0, 0.3, 1.0]}),
    ("ashikhmin_shirley", {"C_d": [0.0, 0.7], "C_s": [0.05, 0.3], "n_u": [1, 100, 10000]}),
    ("lambert_mirror", {"C_d": [0.3], "C_s": [0.7], "width_rad": [SUN_ANGULAR_RADIUS_RAD, 0.1]}),
    ("gaussian_panel", {"C_d": [0.0, 0.2], "C_s": [0.8], "sigma": [0.02, 0.3, 1.0]}),
]


def grid_models():
    import itertools
    for name, axes in GRID:
        keys = list(axes)
        for vals in itertools.product(*(axes[k] for k in keys)):
            yield B.get_brdf(name, **dict(zip(keys, vals)))


ALL = list(grid_models())


def test_checker_flags_match_documentation():
    """Positive everywhere; reciprocity and energy conservation exactly as documented:
    models declared conserving conserve over the whole grid, the others (as printed) are
    found to violate it somewhere; declared-reciprocal models pass, the others fail."""
    found_violation = {}
    for b in ALL:
        rep = B.check_brdf(b, n_dirs=600, n_theta=10, n_phi=128)
        assert rep.positive, str(rep)
        assert rep.reciprocal == type(b).reciprocal, str(rep)
        if type(b).energy_conserving or b.name in ("cook_torrance",) and b.C_d + b.C_s <= 0.5:
            assert rep.energy_conserving, str(rep)
        found_violation[b.name] = found_violation.get(b.name, False) or not rep.energy_conserving
    for name, cls in B.REGISTRY.items():
        assert found_violation[name] == (not cls.energy_conserving), name


def test_albedo_analytic_values():
    """Checker quadrature against closed forms: Lambert = C_d at every incidence (1e-3),
    phong / phong_modified at normal incidence = C_d + C_s (the (n+2)/(2 pi) normalisation),
    Lambert + mirror = C_d + C_s away from grazing, Oren-Nayar(0) = Lambert."""
    for cd in (0.2, 0.9):
        rep = B.check_brdf(B.Lambertian(C_d=cd))
        np.testing.assert_allclose(rep.albedo, cd, atol=1e-3 * cd)
        assert np.all(np.abs(rep.albedo - cd) <= rep.albedo_err + 1e-6)    # stated error holds
        rep = B.check_brdf(B.OrenNayar(C_d=cd, roughness=0.0))
        np.testing.assert_allclose(rep.albedo, cd, atol=1e-3 * cd)
    for n in (0.26, 5.0, 300.0):
        for name in ("phong", "phong_modified"):
            rep = B.check_brdf(B.get_brdf(name, C_d=0.3, C_s=0.6, n=n), n_theta=2)
            np.testing.assert_allclose(rep.albedo[0], 0.9, atol=1e-4)
    rep = B.check_brdf(B.LambertMirror(C_d=0.3, C_s=0.6))
    np.testing.assert_allclose(rep.albedo[rep.theta_i < np.radians(85)], 0.9, atol=1e-4)


@pytest.mark.parametrize("b,theta_deg", [(B.OrenNayar(C_d=1.0, roughness=0.3), 89.0),
                                         (B.CookTorrance(C_d=0.3, C_s=0.4, roughness=0.5), 60.0),
                                         (B.BlinnPhong(C_d=0.2, C_s=0.5, n=40), 30.0)], ids=repr)
def test_checker_albedo_within_stated_error(b, theta_deg):
    """Checker (quadrature centred on the mirror direction) vs an independent tensor
    Gauss-Legendre rule in (theta_o, phi_o) about the normal (converged to < 1e-6: the
    models' max/min kinks slow it down)."""
    th = np.radians(theta_deg)
    Lv = np.array([[np.sin(th), 0, np.cos(th)]])
    N = np.array([[0, 0, 1.0]])

    def gl(n):
        x, w = np.polynomial.legendre.leggauss(n)
        t, wt = np.pi / 4 * (x + 1), np.pi / 4 * w
        p, wp = np.pi / 2 * (x + 1), np.pi / 2 * w          # phi in [0, pi], symmetric
        T, P = np.meshgrid(t, p, indexing="ij")
        o = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
        f = b.fr(N, np.broadcast_to(Lv, o.shape), o)[:, 0].reshape(T.shape)
        return 2.0 * np.sum(wt[:, None] * wp[None, :] * f * np.cos(T) * np.sin(T))

    ref, ref2 = gl(300), gl(600)
    assert abs(ref - ref2) < 1e-6
    rep = B.check_brdf(b, theta_i=[th])
    assert abs(rep.albedo[0] - ref2) <= rep.albedo_err[0] + abs(ref - ref2), (rep.albedo[0], ref2)


def test_beckmann_normalisation():
    """int D(N.H) (N.H) d omega_H = 1 over the hemisphere (scipy dblquad)."""
    for a in (0.05, 0.3, 1.0):
        val, _ = dblquad(lambda th, ph: B.beckmann_d(np.cos(th), a) * np.cos(th) * np.sin(th),
                         0, 2 * np.pi, 0, np.pi / 2, epsabs=1e-11)
        assert abs(val - 1) < 1e-6, a


def test_fresnel_full_against_snell():
    th = np.linspace(0, np.radians(89.9), 200)
    for n2 in (1.33, 1.5, 2.4, 4.0):
        np.testing.assert_allclose(B.fresnel_dielectric(np.cos(th), n2), fresnel_snell(th, n2),
                                   rtol=1e-12)
        assert abs(B.fresnel_dielectric(1.0, n2) - ((n2 - 1) / (n2 + 1)) ** 2) < 1e-15
    # eq 18: n from F0 reproduces F0 at normal incidence
    ct = B.CookTorrance(fresnel="full", C_d=0, C_s=0.04, roughness=0.2)
    assert abs(B.fresnel_dielectric(1.0, ct.n_index) - 0.04) < 1e-14
    np.testing.assert_allclose(B.fresnel_schlick(np.cos(th), 0.04), fresnel_snell(th, 1.5), atol=0.04)


def test_lambert_mirror_glint_is_seed002_delta():
    """The finite-width lobe integrates to the delta's weight: int fr cos(theta_o) d omega_o
    over the lobe equals C_s (eq 8) and the lobe peaks at the mirror direction."""
    b = B.LambertMirror(C_d=0.0, C_s=0.8, width_rad=0.01)
    N = np.array([[0.0, 0.0, 1.0]])
    th = 0.6
    L = np.array([[np.sin(th), 0, np.cos(th)]])
    R = np.array([[-np.sin(th), 0, np.cos(th)]])
    assert b.fr(N, L, R)[0, 0] > b.fr(N, L, unit(R + [0, 0.005, 0]))[0, 0]
    val, _ = dblquad(lambda psi, ph: (b.fr(N, L, unit(
        np.cos(psi) * R[0] + np.sin(psi) * (np.cos(ph) * np.array([np.cos(th), 0, np.sin(th)])
                                            + np.sin(ph) * np.array([0, 1.0, 0]))))[0, 0]
        * (np.cos(psi) * np.cos(th) + np.sin(psi) * np.cos(ph) * np.sin(th))) * np.sin(psi),
        0, 2 * np.pi, 0, 0.1, epsabs=1e-9)
    assert abs(val - 0.8) < 1e-6


# ---------------------------------------------------------------- engine helpers

def test_reflectance_matrix_groups_materials(rng):
    N = unit(rng.normal(size=(12, 3)))
    L, O = unit(rng.normal(size=(30, 3))), unit(rng.normal(size=(30, 3)))
    mats = [B.get_material("solar_panel"), B.get_material("bus"), B.Lambertian(C_d=0.4)] * 4
    G = B.reflectance_matrix(N, L, O, mats)
    for j, m in enumerate(mats):
        b = m.brdf if isinstance(m, B.Material) else m
        np.testing.assert_allclose(G[:, j], b.g(N[j:j + 1], L, O)[:, 0], rtol=1e-13)
    a = rng.uniform(0.1, 1, 12)
    np.testing.assert_allclose(B.reflected_sum(N, L, O, mats, a), G @ a, rtol=1e-12)
    with pytest.raises(InputError):
        B.reflectance_matrix(N, L, O, mats[:5])


def test_memory_for_1e7_pairs(rng):
    """reflected_sum over 10^4 times x 10^3 faces stays far below the 80 MB of G."""
    N = unit(rng.normal(size=(1000, 3)))
    L, O = unit(rng.normal(size=(10_000, 3))), unit(rng.normal(size=(10_000, 3)))
    b = B.Phong(C_d=0.7, C_s=0.3, n=5)
    tracemalloc.start()
    out = B.reflected_sum(N, L, O, b, np.ones(1000))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 40e6, peak
    np.testing.assert_allclose(out[:50], b.g(N, L[:50], O[:50]).sum(axis=1), rtol=1e-12)


@pytest.mark.parametrize("b", MODELS, ids=repr)
def test_grazing_faces_are_unlit_whatever_the_rounding(b):
    """A face at grazing Sun incidence contributes nothing to G, whichever side of zero the
    rounding puts N.L. Printed Phong keeps a finite lobe as N.L -> 0+, so before the
    GRAZING_COS rule a Sun-tracking panel's edge flickered on and off between exposures."""
    N = np.array([[0.0, 0.0, 1.0]])
    O = np.array([[-0.8, 0.0, 0.6]])                    # high phase: the lobe points at O
    for eps in (1e-17, -1e-17, 1e-12, 0.0):
        L = np.array([[1.0, 0.0, eps]])
        assert b.g(N, L / np.linalg.norm(L), O)[0, 0] == 0.0
    lit = np.array([[0.6, 0.0, 0.8]])
    assert b.g(N, lit, O)[0, 0] > 0.0


@pytest.mark.parametrize("b", MODELS, ids=repr)
def test_g_is_finite_and_warning_free_over_random_geometry(b):
    """G over 2e5 random face/Sun/observer triples (all signs of N.L, N.O, incl. L = -O
    neighbourhoods) is finite, non-negative and overflows or divides by zero nowhere."""
    rng = np.random.default_rng(11)
    unit = lambda x: x / np.linalg.norm(x, axis=1, keepdims=True)   # noqa: E731
    N = unit(rng.normal(size=(400, 3)))
    L = unit(rng.normal(size=(500, 3)))
    O = unit(rng.normal(size=(500, 3)))
    O[:50] = unit(-L[:50] + 1e-7 * rng.normal(size=(50, 3)))        # near-antiparallel Sun/observer
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):   # underflow is harmless
        g = b.g(N, L, O)
    assert np.all(np.isfinite(g)) and np.all(g >= 0)
