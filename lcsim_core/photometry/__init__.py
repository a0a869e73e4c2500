"""Photometry of satellite frames: FITS in, calibrated light curve out (OpenCV for the image work).

Steps, each usable alone: :func:`read_frame` (FITS + keywords), :func:`estimate_background`
(mesh background/RMS maps), :func:`detect_sources` (matched filter, components, moments,
point/streak class), :func:`predict_track` / :func:`identify_object` (TLE -> pixels -> the
object), :func:`aperture_photometry` (exact circles and stadia, annuli, errors, flags),
:func:`fit_zero_point` (Gaia DR3 zero point), :func:`process_frame` / :func:`process_night`
(the light curve, written after every frame).
"""
from .aperture import circular_weights, pill_weights
from .background import Background, estimate_background
from .calibrate import (I0_VEGA_W_M2, ZeroPoint, fit_zero_point, irradiance_from_flux, irradiance_from_sint,
                        magnitude_from_flux, match_nearest, stars_in_frame)
from .detect import Sources, detect_sources, windowed_centroid
from .fitsframe import Frame, frame_from_array, read_frame
from .identify import Match, Prediction, identify_object, predict_track
from .measure import Flags, Photometry, aperture_photometry, enclosed_fraction_circle, enclosed_fraction_pill
from .pipeline import COLUMNS, LightCurveWriter, PhotometryConfig, process_frame, process_night

__all__ = ["circular_weights", "pill_weights", "Background", "estimate_background",
           "I0_VEGA_W_M2", "ZeroPoint", "fit_zero_point", "irradiance_from_flux", "irradiance_from_sint",
           "magnitude_from_flux", "match_nearest", "stars_in_frame", "Sources", "detect_sources",
           "windowed_centroid", "Frame", "frame_from_array", "read_frame", "Match", "Prediction",
           "identify_object", "predict_track", "Flags", "Photometry", "aperture_photometry",
           "enclosed_fraction_circle", "enclosed_fraction_pill", "COLUMNS", "LightCurveWriter",
           "PhotometryConfig", "process_frame", "process_night"]
