"""Shape inversion from light curves (thesis 2.7-2.13), one step a module.

- :mod:`.input`: light curve -> body-frame vectors and normalized irradiance Î (2.109)
- :mod:`.egi`: Fibonacci candidates, reflection matrix G, NNLS (2.115), observability
- :mod:`.resample`: cone resampling (2.116-2.117), merging (2.118-2.119), closure (ERRATA 2.120)
- :mod:`.reconstruct`: Little's support problem (2.124) and the dual transform (2.121-2.123, derived)
- :mod:`.concavity`: concavities from the closure error (2.7.2)
- :mod:`.noisy`: per-face uncertainty and SDF-weighted merging of several inversions (2.7.3)
- :mod:`.metrics`: IoU, Hausdorff, re-simulated residual
- :mod:`.pipeline`: :func:`invert` and :func:`invert_light_curves` (the library front door)
"""
from lcsim_core.inversion.egi import EGI, fibonacci_sphere  # noqa: F401
from lcsim_core.inversion.input import InversionData, prepare  # noqa: F401
from lcsim_core.inversion.pipeline import (THESIS_BRDF, InversionConfig, InversionResult,  # noqa: F401
                                           LowObservabilityError, invert, invert_light_curves,
                                           load_light_curves)
