"""The photometry against Source Extractor on a real frame (tests/data/sep, from SEP's test data; README there).

Source Extractor ran with BACK_SIZE 64, BACK_FILTERSIZE 3, BACKPHOTO_TYPE
GLOBAL, PHOT_APERTURES 10 (diameter), DETECT_THRESH 1.5 on the 3x3 "all
ground" kernel (L2 norm 0.375 of the normalised kernel, so 1.5 pixel sigma =
4 sigma of the filtered noise). Its catalogue positions are 1-based.
"""
import warnings
from pathlib import Path

import numpy as np
import pytest
from astropy.io import fits

from lcsim_core.photometry import aperture_photometry, detect_sources, estimate_background
from lcsim_core.photometry.calibrate import match_nearest

DATA = Path(__file__).parent / "data" / "sep"
COLS = ["NUMBER", "X_IMAGE", "Y_IMAGE", "XWIN_IMAGE", "YWIN_IMAGE", "X2_IMAGE", "Y2_IMAGE", "XY_IMAGE",
        "ERRX2_IMAGE", "ERRY2_IMAGE", "ERRXY_IMAGE", "A_IMAGE", "FLUX_APER", "FLUXERR_APER", "KRON_RADIUS",
        "FLUX_AUTO", "FLUXERR_AUTO", "FLUX_RADIUS_10", "FLUX_RADIUS", "FLUX_RADIUS_60", "FLAGS"]


@pytest.fixture(scope="module")
def real():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")              # ESO-LOG cards of the 1992 header
        img = fits.getdata(DATA / "image.fits").astype(np.float32)
        back = fits.getdata(DATA / "back.fits").astype(np.float64)
        rms = fits.getdata(DATA / "rms.fits").astype(np.float64)
    raw = np.loadtxt(DATA / "image.cat")
    # the header names the columns; check the ones used against it
    names = [ln.split()[2] for ln in (DATA / "image.cat").read_text().splitlines() if ln.startswith("#")]
    assert names[:14] == COLS[:14] and names[-1] == "FLAGS"
    cat = {k: raw[:, i] for i, k in enumerate(COLS)}
    return img, back, rms, cat


def _selected(cat):
    return (cat["FLAGS"] == 0) & (cat["FLUX_APER"] / cat["FLUXERR_APER"] >= 20)


def test_background_map_matches_source_extractor(real):
    img, back, rms, _ = real
    sig = np.median(rms)
    bkg = estimate_background(img, box=64, filter_size=3)
    assert abs(np.median(bkg.level - back)) < 0.02 * sig
    assert np.max(np.abs(bkg.level - back)) < 0.05 * sig          # everywhere, edges included
    assert abs(np.median(bkg.rms - rms)) < 0.01 * sig
    # the failure measured before: the clipped median sits ~0.05 sigma (3.4 ADU) above Source Extractor's mode
    med = estimate_background(img, box=64, filter_size=3, estimator="median")
    assert np.median(med.level - back) > 0.02 * sig


def test_aperture_fluxes_with_global_background_match_flux_aper(real):
    img, back, rms, cat = real
    sel = _selected(cat)
    assert sel.sum() == 17
    bkg = estimate_background(img, box=64)
    src = detect_sources(img, bkg, 1.0, nsigma=4.0, min_area=5)
    i, j = match_nearest(src.x, src.y, cat["X_IMAGE"] - 1, cat["Y_IMAGE"] - 1, 1.5)
    keep = sel[j]
    i, j = i[keep], j[keep]
    assert i.size == 17                                         # all 17 detected (two are a deblended pair)
    ph = aperture_photometry(img, src.x[i], src.y[i], 5.0, 8.0, 12.0, 1.0, background=bkg.level,
                             sigma_pix=bkg.rms[np.rint(src.y[i]).astype(int), np.rint(src.x[i]).astype(int)])
    rel = ph.flux / cat["FLUX_APER"][j] - 1
    assert abs(np.median(rel)) < 0.005
    assert np.median(np.abs(rel)) < 0.005
    # the local annulus (the only mode before) is 1 % low against the global map on this frame
    ann = aperture_photometry(img, src.x[i], src.y[i], 5.0, 8.0, 12.0, 1.0)
    assert np.median(ann.flux / cat["FLUX_APER"][j] - 1) < -0.005


def test_detected_windowed_centroids_match_xwin(real):
    img, _, _, cat = real
    bkg = estimate_background(img, box=64)
    src = detect_sources(img, bkg, 1.0, nsigma=4.0, min_area=5, windowed=True)
    i, j = match_nearest(src.x, src.y, cat["X_IMAGE"] - 1, cat["Y_IMAGE"] - 1, 1.5)
    keep = _selected(cat)[j]
    i, j = i[keep], j[keep]
    d = np.hypot(src.xwin[i] - (cat["XWIN_IMAGE"][j] - 1), src.ywin[i] - (cat["YWIN_IMAGE"][j] - 1))
    assert np.median(d) < 0.05
    # the half-light radius that sets the window agrees with FLUX_RADIUS to ~10 %
    assert abs(np.median(src.flux_radius[i] / cat["FLUX_RADIUS"][j]) - 1) < 0.12
