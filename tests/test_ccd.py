"""CCD model: spectra integrals, PSFs against analytic enclosed energies, noise against statistics."""
import math

import numpy as np
import pytest
from scipy import integrate, special, stats
from scipy.optimize import minimize_scalar

from lcsim_core import ccd, spectra
from lcsim_core.constants import SOLAR_CONSTANT_W_M2, VEGA_ZERO_POINT_W_M2
from lcsim_core.paths import TABLE_DIR
from lcsim_core.station import Telescope


def pogs_like(**kw):
    """The POGS telescope of thesis Table 5.1 (station_config preset values), independent of the loader."""
    base = dict(aperture_m=0.3556, obstruction_m=0.172466, focal_length_m=0.3556 * 7.2, pixel_scale_arcsec=0.72545,
                pixels=(4096, 4096), gain_e_per_adu=1.0, dark_current_e_per_s=3.0, read_noise_e=3.0,
                seeing_fwhm_arcsec=1.5, integration_time_s=10.0, full_well_e=1e5, adc_bits=16)
    base.update(kw)
    return Telescope(**base)


def test_effective_area_and_pixel_solid_angle():
    t = pogs_like()
    assert t.area_eff_m2 == pytest.approx(math.pi / 4 * (0.3556 ** 2 - 0.172466 ** 2), rel=1e-12)
    # 1 sr = (648000/pi)^2 arcsec^2
    assert t.pixel_solid_angle_sr == pytest.approx(0.72545 ** 2 / (648000 / math.pi) ** 2, rel=1e-12)


def test_station_preset_builds_the_same_telescope():
    from station_config import load_station
    t = load_station("POGS").telescope
    assert type(t) is Telescope and Telescope.from_station(load_station("POGS")) == t   # one telescope type
    assert t.f_number == pytest.approx(7.2, rel=1e-12) and t.pixel_size_m == 9.009e-6
    assert t.area_eff_m2 == pytest.approx(pogs_like().area_eff_m2, rel=1e-9)
    assert t.read_noise_e == 3.0 and t.pixels == (4096, 4096)


def test_sint_matches_an_independent_integration_of_the_raw_tables():
    # integrate the raw CSVs with the trapezoid rule on their own grids (not the module's resampling)
    def raw(name):
        n_comments = sum(1 for line in open(TABLE_DIR / name) if line.startswith("#"))
        return np.loadtxt(TABLE_DIR / name, delimiter=",", skiprows=n_comments + 1, usecols=(0, 1), ndmin=2)
    sun = raw("solar_astm_g173_etr.csv")
    qe = raw("ccd_qe_kaf16803_approx.csv")
    ext = raw("atmospheric_extinction.csv")
    wl = np.linspace(285.0, 1195.0, 20001)
    # per W/m^2 of sunlight: the G173 ETR shape over its own full 280-4000 nm integral, 1347.9 W/m^2
    # (ASTM G173-03; the 1361 W/m^2 solar constant would make SINT 1 % low)
    f = (np.interp(wl, sun[:, 0], sun[:, 1]) / 1347.9 * np.interp(wl, qe[:, 0], qe[:, 1])
         * 10 ** (-0.4 * np.interp(wl, ext[:, 0], ext[:, 1])) * wl * 1e-9 / (6.62607015e-34 * 299792458.0))
    ref = pogs_like().area_eff_m2 * np.trapezoid(f, wl)
    assert pogs_like().sint(1.0) == pytest.approx(ref, rel=5e-3)


def test_solar_and_stellar_zero_points_agree():
    """A sunlike m = 0 object (I_0 = 2.518e-8 W/m^2 through SINT) and a V = 0 A0V star (BINT) give
    nearly the same counts: the two spectra were normalised independently (solar constant vs the
    Bessell V zero point), so agreement within 10 % checks both normalisations and the colours."""
    t = pogs_like()
    assert float(t.sint(0.0)) * VEGA_ZERO_POINT_W_M2 == pytest.approx(float(t.bint(0.0)), rel=0.10)


# Bessell (1990, PASP 102, 1181) Johnson-Cousins V passband (photon-counting response), nm -> relative
_BESSELL_V = np.array([[470, 0.0], [480, 0.030], [490, 0.163], [500, 0.458], [510, 0.780], [520, 0.967],
                       [530, 1.000], [540, 0.973], [550, 0.898], [560, 0.792], [570, 0.684], [580, 0.574],
                       [590, 0.461], [600, 0.359], [610, 0.270], [620, 0.197], [630, 0.135], [640, 0.081],
                       [650, 0.045], [660, 0.025], [670, 0.017], [680, 0.013], [690, 0.009], [700, 0.0]])


def test_zero_magnitude_star_and_sun_through_the_v_band():
    """Independent anchors for the two spectra, through the Bessell V passband (not the CCD's QE):
    a V = 0 star gives ~8.8e5 photons s^-1 cm^-2 in V (Bessell 1998 zero point: ~1000 photons
    s^-1 cm^-2 A^-1 at 550 nm over the ~880 A band), and the Sun is V = -26.76 (Willmer 2018, ApJS 236, 47)."""
    wl = spectra.WAVELENGTH_NM
    v = np.interp(wl, _BESSELL_V[:, 0], _BESSELL_V[:, 1], left=0.0, right=0.0)
    n_ph = np.sum(spectra.zero_mag_star() * v * spectra.photons_per_joule()) * spectra.DLAMBDA_NM
    assert n_ph * 1e-4 == pytest.approx(8.8e5, rel=0.05)
    sun = spectra.solar_irradiance() * (SOLAR_CONSTANT_W_M2 / spectra.SOLAR_SPECTRUM_TOTAL_W_M2)   # 1361 W/m^2 in all
    m_sun_v = -2.5 * math.log10(np.sum(sun * v * wl) / np.sum(spectra.zero_mag_star() * v * wl))
    assert m_sun_v == pytest.approx(-26.76, abs=0.03)
    # and the magnitude system's I_0 (bolometric, IAU 2015 B2) puts the Sun at -26.83: within 0.1 mag of V
    assert -2.5 * math.log10(SOLAR_CONSTANT_W_M2 / VEGA_ZERO_POINT_W_M2) == pytest.approx(m_sun_v, abs=0.1)


def test_extinction_reduces_counts_by_the_v_band_coefficient():
    t = pogs_like()
    ratio = float(t.sint(2.0) / t.sint(1.0))
    # k ~ 0.11 mag/airmass at 550 nm; broadband CCD weighting puts the effective k in 0.08-0.2
    k_eff = -2.5 * math.log10(ratio)
    assert 0.08 < k_eff < 0.2
    x = np.array([1.0, 1.37, 2.5, 7.9, 38.0])
    np.testing.assert_allclose(t.sint_fast(x), t.sint(x), rtol=2e-4)


def test_pickering_airmass_limits():
    z = np.radians([0.0, 60.0, 90.0])
    x = ccd.pickering_airmass(z)
    assert x[0] == pytest.approx(1.0, abs=1e-3)
    assert x[1] == pytest.approx(2.0, rel=0.01)       # sec 60 deg
    assert 35.0 < x[2] < 41.0                          # the finite horizon value (thesis Fig 2.16)


def test_fwhm_combination_and_sigma():
    t = pogs_like()
    diff = 1.028 * 550e-9 / 0.3556 * 648000 / math.pi
    assert t.fwhm_arcsec() == pytest.approx(math.hypot(1.5, diff), rel=1e-12)
    assert ccd.fwhm_arcsec(0.1, 0.3556, combine="max") == pytest.approx(diff)
    # the Gaussian stamp really has that FWHM: half maximum of the continuous profile at FWHM/2
    s = t.sigma_pix()
    half = t.fwhm_arcsec() / t.pixel_scale_arcsec / 2
    assert math.exp(-half ** 2 / (2 * s * s)) == pytest.approx(0.5, rel=1e-12)


@pytest.mark.parametrize("dx,dy,sigma,half", [(0.0, 0.0, 0.9, 4), (0.37, -0.21, 1.7, 6), (-0.5, 0.49, 0.4, 2)])
def test_gaussian_stamp_sums_to_the_enclosed_energy(dx, dy, sigma, half):
    st = ccd.gaussian_stamp(np.array([dx]), np.array([dy]), sigma, half)[0]
    a = half + 0.5
    ee = ((stats.norm.cdf((a - dx) / sigma) - stats.norm.cdf((-a - dx) / sigma))
          * (stats.norm.cdf((a - dy) / sigma) - stats.norm.cdf((-a - dy) / sigma)))
    assert st.sum() == pytest.approx(ee, abs=1e-12)
    # one pixel by brute-force 2-D quadrature of the continuous Gaussian
    g = lambda y, x: np.exp(-((x - dx) ** 2 + (y - dy) ** 2) / (2 * sigma ** 2)) / (2 * np.pi * sigma ** 2)
    val, _ = integrate.dblquad(g, 0.5, 1.5, -0.5, 0.5, epsabs=1e-13)
    assert st[half, half + 1] == pytest.approx(val, abs=1e-10)


def _airy_square_ee(a, s):
    """Energy of an unobstructed Airy PSF (lambda/D = s pixels) inside the centred square [-a, a]^2:
    (4/pi) int_0^{pi/4} EE(a / cos phi) dphi with the circular EE = 1 - J0^2 - J1^2 (Rayleigh)."""
    ee = lambda r: 1.0 - special.j0(math.pi * r / s) ** 2 - special.j1(math.pi * r / s) ** 2
    return 4.0 / math.pi * integrate.quad(lambda p: ee(a / math.cos(p)), 0.0, math.pi / 4, limit=400,
                                          epsabs=1e-14, epsrel=1e-13)[0]


@pytest.mark.parametrize("s,half", [(0.44, 6), (1.3, 5), (3.0, 8)])
def test_airy_stamp_sums_to_the_enclosed_energy(s, half):
    st = ccd.airy_stamp(np.array([0.0]), np.array([0.0]), s, half)[0]
    assert st.sum() == pytest.approx(_airy_square_ee(half + 0.5, s), abs=1e-6)
    # convergence of the per-pixel quadrature: doubling the nodes changes no pixel by > 1e-9
    st2 = ccd.airy_stamp(np.array([0.0]), np.array([0.0]), s, half, nodes=2 * ccd.airy_nodes_per_pixel(s))[0]
    assert np.max(np.abs(st2 - st)) < 1e-9


def test_airy_first_zero_and_normalisation():
    s = 2.0                                                      # lambda/D in pixels
    r = minimize_scalar(lambda r: ccd.airy_intensity(np.array([r]), s)[0], bounds=(1.0 * s, 1.5 * s),
                        method="bounded", options={"xatol": 1e-10}).x
    assert r / s == pytest.approx(1.21967, abs=1e-4)              # 1.22 lambda/D (thesis 2.62)
    assert ccd.airy_intensity(np.array([r]), s)[0] < 1e-12 * ccd.airy_intensity(np.array([0.0]), s)[0]
    # radial integral equals the analytic enclosed energy
    R = 7.3 * s
    val = integrate.quad(lambda q: 2 * math.pi * q * ccd.airy_intensity(np.array([q]), s)[0], 0, R, limit=400)[0]
    x = math.pi * R / s
    assert val == pytest.approx(1 - special.j0(x) ** 2 - special.j1(x) ** 2, abs=1e-9)
    # an obstructed aperture still integrates to ~1 and moves light out of the core
    eps = 0.485
    tot = integrate.quad(lambda q: 2 * math.pi * q * ccd.airy_intensity(np.array([q]), s, eps)[0], 0, 400 * s,
                         limit=4000)[0]
    assert 0.995 < tot <= 1.0
    core = lambda e: integrate.quad(lambda q: 2 * math.pi * q * ccd.airy_intensity(np.array([q]), s, e)[0],
                                    0, 1.0 * s)[0]
    assert core(eps) < core(0.0)


def test_snr_formula_uses_g2_over_12():
    v = ccd.snr(100.0, 10.0, 4, 2.0, 3.0, 2.0)
    assert v == pytest.approx(100 / math.sqrt(100 + 4 * (10 + 2 + 9 + 4 / 12)), rel=1e-12)


def test_quantisation_variance_is_g2_over_12(rng):
    """Read noise sigma = g: the rounding to ADU adds g^2/12 (not g^2/24) to the variance."""
    t = pogs_like(read_noise_e=10.0, gain_e_per_adu=10.0, dark_current_e_per_s=0.0, bias_adu=1000.0)
    adu, _ = ccd.sample_pixels(np.zeros(400_000), t, rng)
    var_e = np.var((adu - t.bias_adu) * t.gain_e_per_adu)
    assert var_e == pytest.approx(100 + 100 / 12, rel=0.015)      # /24 would be 104.2 (4 % away)


@pytest.mark.parametrize("lam", [0.3, 7.0, 61.5, 2.5e4])
def test_poisson_constant_is_poisson(lam, rng):
    k = ccd.poisson_constant(lam, (300_000,), rng)
    assert k.mean() == pytest.approx(lam, abs=5 * math.sqrt(lam / k.size))
    assert k.var() == pytest.approx(lam, rel=0.02)
    lo, hi = int(max(0, lam - 4 * math.sqrt(lam))), int(lam + 4 * math.sqrt(lam)) + 2
    edges = np.arange(lo, hi + 1)
    obs = np.histogram(k, bins=np.append(edges, hi + 1) - 0.5)[0][:-1]
    exp = stats.poisson.pmf(edges[:-1], lam) * k.size
    keep = exp > 20
    chi2 = np.sum((obs[keep] - exp[keep]) ** 2 / exp[keep])
    assert stats.chi2.sf(chi2, keep.sum() - 1) > 1e-4


def test_saturation_and_adc_limits(rng):
    t = pogs_like()
    adu, sat = ccd.sample_pixels(np.array([10.0, 5e4, 3e5]), t, rng)
    assert not sat[0] and not sat[1] and sat[2]
    assert adu[2] <= t.full_well_e / t.gain_e_per_adu + t.bias_adu + 6 * t.read_noise_e
    t8 = pogs_like(adc_bits=8)
    adu8, sat8 = ccd.sample_pixels(np.array([1000.0]), t8, rng)
    assert adu8[0] == 255 and sat8[0]


@pytest.mark.parametrize("field,value", [("aperture_m", 0.0), ("obstruction_m", 0.5), ("read_noise_e", -1.0),
                                         ("qe_curve", "nonexistent"), ("adc_bits", 40), ("pixels", (0, 10))])
def test_bad_telescope_fields_raise_input_error(field, value):
    from lcsim_core.errors import InputError
    with pytest.raises(InputError) as e:
        pogs_like(**{field: value})
    assert e.value.field == field
