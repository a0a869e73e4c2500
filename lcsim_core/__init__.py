"""lcsim_core: light curve simulation and analysis for optical satellite ground stations.

Importing the package configures astropy for offline use: IERS auto-download is
switched off and the Earth-orientation tables bundled in ``astropy-iers-data``
are used. Dates past the end of that table still work; a one-line warning says
how much accuracy is lost (see :mod:`lcsim_core.time`).
"""
from __future__ import annotations

from astropy.utils import iers as _iers

_iers.conf.auto_download = False
_iers.conf.auto_max_age = None
_iers.conf.iers_degraded_accuracy = "warn"

__version__ = "0.1.0"
