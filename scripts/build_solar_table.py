"""Generate data/tables/solar_astm_g173_etr.csv from the ASTM G173-03 extraterrestrial spectrum.

Run once (needs pvlib, which ships ASTMG173.csv; pvlib is NOT a runtime dependency):

    .venv/bin/pip install pvlib && .venv/bin/python scripts/build_solar_table.py

The 0.5-1 nm native grid is averaged into 5 nm bins (bin centres 282.5 ... 1197.5 nm)
by integrating the piecewise-linear spectrum over each bin, so the band energy is kept.
"""
from __future__ import annotations

import os

import numpy as np

from lcsim_core.io import atomic_path
from lcsim_core.paths import TABLE_DIR


def main() -> None:
    import pvlib  # generator-only dependency

    src = os.path.join(os.path.dirname(pvlib.__file__), "data", "ASTMG173.csv")
    data = np.loadtxt(src, delimiter=",", skiprows=2, usecols=(0, 1))
    wl, etr = data[:, 0], data[:, 1]                       # nm, W m^-2 nm^-1
    edges = np.arange(280.0, 1200.0 + 1e-9, 5.0)
    fine = np.linspace(edges[0], edges[-1], 200001)
    cum = np.concatenate([[0.0], np.cumsum(np.diff(fine) * 0.5 * (np.interp(fine[1:], wl, etr)
                                                               + np.interp(fine[:-1], wl, etr)))])
    band = np.diff(np.interp(edges, fine, cum))             # W m^-2 per 5 nm bin
    centres = 0.5 * (edges[1:] + edges[:-1])
    total = np.trapezoid(etr, wl)
    with atomic_path(TABLE_DIR / "solar_astm_g173_etr.csv") as tmp:
        with open(tmp, "w") as f:
            f.write("# ASTM G173-03 extraterrestrial solar spectral irradiance (SMARTS v2.9.2),\n")
            f.write("# taken from pvlib-python's bundled pvlib/data/ASTMG173.csv (pvlib %s) and averaged\n"
                    % pvlib.__version__)
            f.write("# into 5 nm bins by scripts/build_solar_table.py (energy-preserving).\n")
            f.write("# Integral of the full 280-4000 nm source spectrum: %.2f W/m^2; this file's 280-1200 nm: %.2f W/m^2.\n"
                    % (total, band.sum()))
            f.write("wavelength_nm,irradiance_W_m2_nm\n")
            for c, b in zip(centres, band / 5.0):
                f.write(f"{c:.1f},{b:.6g}\n")


if __name__ == "__main__":
    main()
