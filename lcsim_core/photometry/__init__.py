"""Photometry of satellite frames: FITS in, calibrated light curve out (OpenCV for the image work).

Steps, each usable alone: :func:`read_frame` (FITS + keywords, other celestial systems converted
to ICRS), :func:`estimate_background` (Source Extractor's mesh mode estimator, bicubic-spline
maps), :func:`detect_sources` (matched filter, components, multi-threshold deblending, moments,
point/streak class, windowed centroids), :func:`predict_track` / :func:`identify_object` (TLE ->
pixels -> the object, with its confidence and ambiguity), :func:`aperture_photometry` (exact
circles and stadia, annuli or a global background, errors, flags), :func:`fit_zero_point` (Gaia
DR3 zero point) and :func:`colour_correction` (solar vs A0V), :func:`process_frame` /
:func:`process_night` (the light curve in the lcsim_core.lightcurve schema, written after every
frame; progress= / cancel= as lcsim_core.progress). Flags are lcsim_core.lightcurve.Flag bits.
"""
from .aperture import circular_weights, pill_weights
from .background import Background, estimate_background
from .calibrate import (I0_VEGA_W_M2, ZeroPoint, colour_correction, fit_zero_point, irradiance_from_flux, irradiance_from_sint,
                        magnitude_from_flux, match_nearest, stars_in_frame)
from .detect import Sources, detect_sources, flux_radius, sextractor_windowed_centroid, windowed_centroid
from .fitsframe import Frame, frame_from_array, read_frame
from .identify import Match, Prediction, identify_object, predict_track
from .measure import Flags, Photometry, aperture_photometry, enclosed_fraction_circle, enclosed_fraction_pill
from .pipeline import COLUMNS, MEASURED_COLUMNS, LightCurveWriter, PhotometryConfig, process_frame, process_night

__all__ = ["circular_weights", "pill_weights", "Background", "estimate_background",
           "I0_VEGA_W_M2", "ZeroPoint", "colour_correction", "fit_zero_point", "irradiance_from_flux", "irradiance_from_sint",
           "magnitude_from_flux", "match_nearest", "stars_in_frame", "Sources", "detect_sources",
           "windowed_centroid", "flux_radius", "sextractor_windowed_centroid", "Frame", "frame_from_array", "read_frame", "Match", "Prediction",
           "identify_object", "predict_track", "Flags", "Photometry", "aperture_photometry",
           "enclosed_fraction_circle", "enclosed_fraction_pill", "COLUMNS", "MEASURED_COLUMNS", "LightCurveWriter",
           "PhotometryConfig", "process_frame", "process_night"]
