"""Magnitude stress (issue 16): stamp-mode light curves at zero, tiny, huge, negative and NaN irradiance
and huge background: a NaN magnitude (or counts) never appears without a flag saying why, zero or negative
background-subtracted counts are flagged, saturation is flagged, and the flagged values are the
documented ones (observe's FLAG_* bits)."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from lcsim_core import ccd, observe
from station_config import load_station

TEL = ccd.Telescope.from_station(load_station("pogs"))
ANY = observe.FLAG_SATURATED | observe.FLAG_LOW_SNR | observe.FLAG_NONPOSITIVE | observe.FLAG_NOT_OBSERVABLE


def _check(m):
    mag, cnt, fl = np.asarray(m.magnitude), np.asarray(m.counts_e), np.asarray(m.flags).astype(int)
    # a NaN (or inf) value always has a flag saying why
    bad = ~np.isfinite(mag) | ~np.isfinite(cnt)
    assert np.all(fl[bad] & (observe.FLAG_NONPOSITIVE | observe.FLAG_NOT_OBSERVABLE)), (mag[bad], fl[bad])
    # non-positive measured counts are flagged, and then have no magnitude
    measured = np.isfinite(cnt)
    nonpos = measured & (cnt <= 0)
    assert np.all(fl[nonpos] & observe.FLAG_NONPOSITIVE) and np.all(~np.isfinite(mag[nonpos]))
    # a finite magnitude comes with positive counts and is not marked not-observable
    fin = np.isfinite(mag)
    assert np.all(cnt[fin] > 0) and not np.any(fl[fin] & observe.FLAG_NOT_OBSERVABLE)
    assert np.all((fl & ~ANY) == 0)


def test_extremes_are_flagged_never_silent_nan():
    irr = np.array([0.0, 1e-30, 1e-20, 1e-16, 1e-12, 1e-6, 1.0, -1e-15, np.nan, np.inf])
    for bg in (0.0, 100.0, 1e7):
        m = observe.simulate_light_curve(irr, TEL, np.random.default_rng(1), background_e_per_pix_s=bg,
                                         airmass=1.2, snr_limit=3.0)
        _check(m)
        fl = np.asarray(m.flags).astype(int)
        assert fl[0] & observe.FLAG_NONPOSITIVE or fl[0] & observe.FLAG_LOW_SNR       # zero signal
        assert fl[6] & observe.FLAG_SATURATED                                          # 1 W/m^2: saturated
        assert fl[7] & observe.FLAG_NOT_OBSERVABLE and fl[8] & observe.FLAG_NOT_OBSERVABLE  # negative, NaN in


@settings(max_examples=150, derandomize=True, deadline=None, database=None)
@given(st.lists(st.one_of(st.floats(0, 1e-8), st.floats(-1e-12, 1e-12), st.just(0.0), st.just(np.nan)),
                min_size=1, max_size=20),
       st.floats(0, 1e6), st.floats(0, 5), st.integers(0, 2 ** 31))
def test_random_faint_signals(irr, bg, airmass, seed):
    m = observe.simulate_light_curve(np.array(irr), TEL, np.random.default_rng(seed), background_e_per_pix_s=bg,
                                     airmass=airmass, snr_limit=3.0)
    _check(m)
