"""``lcsim albedo``: albedo-area (aA) of a nadir-stabilised GEO satellite from its light curve (seed 001).

Methods: ``2fm`` (two-facet model, body aA), ``dm`` (differential method against a baseline catalogue,
body aA), ``sp`` (solar-panel method, panel aA with the panel offset). Prints aA with its standard error
and writes a plot of the fit on the signature.
"""
from __future__ import annotations

import argparse
from pathlib import Path

HELP_EPILOG = """\
input:
  a light curve in the lcsim schema (lcsim_core.lightcurve: .ecsv/.csv/.fits) with irradiance, range and
  either sun_gcrs/obs_gcrs/vel_gcrs (+ the station: --station or the file's 'station' meta) or
  sun_body/obs_body in the nadir frame (z to nadir, y to orbital south).

methods:
  2fm  11 hat functions over the orbit angle gamma (-75..75 deg), NNLS, eq 4 as a c-weighted mean;
       points with |LPA| >= --pa-min (default 20 deg) only, to keep the panel glint out
  dm   N = 25 nearest catalogue neighbours in (theta_s, |dPhi|), |PA| > 40 deg, aA = aA_mean 10^(-0.4 dR);
       --catalog FILE.ecsv (BaselineCatalog.write) or 'synthetic' (simulated box-wing objects; default)
  sp   SPO search in [-30, 30] deg (root of the quadratic B), LFM (m = 4/sigma^2), SPaA = P / (E G_norm)

examples:
  lcsim albedo goes18_lc.ecsv --method 2fm
  lcsim albedo lc.ecsv --method sp --station pogs --out results/albedo
"""


def register(subparsers) -> None:
    p = subparsers.add_parser("albedo", help="albedo-area of a GEO satellite (2FM, DM, solar panel)",
                              description="Albedo-area of a nadir-stabilised GEO satellite from a light curve.",
                              epilog=HELP_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("lightcurve", metavar="LIGHTCURVE", help="light-curve file in the lcsim schema")
    p.add_argument("--method", choices=("2fm", "dm", "sp"), default="2fm", help="estimator (default 2fm)")
    p.add_argument("--station", default=None, metavar="NAME|FILE", help="station (default: the file's meta)")
    p.add_argument("--catalog", default="synthetic", metavar="FILE|synthetic", help="DM baseline catalogue")
    p.add_argument("--type", dest="sig_type", default=None,
                   choices=("single", "double_left", "double_right", "triple"),
                   help="DM signature type (default: the type rule, smallest dR scatter)")
    p.add_argument("--pa-min", type=float, default=20.0, metavar="DEG", help="2FM |LPA| cut (default 20)")
    p.add_argument("--solar-irradiance", type=float, default=None, metavar="W_M2",
                   help="E the irradiance is relative to (default 1361 W/m^2, the simulations' solar constant)")
    p.add_argument("--out", default=None, metavar="DIR", help="directory for the fit plot (default: beside the input)")
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np
    from lcsim_core import albedo as A
    from lcsim_core.io import save_figure
    from lcsim_core.lightcurve import read_lightcurve
    from lcsim_core.constants import SOLAR_CONSTANT_W_M2

    lc = read_lightcurve(args.lightcurve)
    notes: list = []
    sig = A.Signature.from_lightcurve(lc, station=args.station, notes=notes)
    if sig.n_dropped:
        notes.append(f"{sig.n_dropped} point(s) without a finite brightness/range dropped")
    E = SOLAR_CONSTANT_W_M2 if args.solar_irradiance is None else float(args.solar_irradiance)
    if args.method == "2fm":
        res = A.two_facet(sig, E_W_m2=E, pa_min_deg=args.pa_min)
        line = f"body aA (2FM) = {res.aA:.4g} +- {res.aA_err:.2g} m^2 from {int(res.used.sum())} points"
    elif args.method == "dm":
        cat = A.synthetic_catalog() if args.catalog == "synthetic" else A.BaselineCatalog.read(args.catalog)
        if args.catalog == "synthetic":
            notes.append("catalogue: simulated objects (lcsim_core.albedo.synthetic_catalog), not GOLDS observations")
        res = A.differential(sig, cat, args.sig_type)
        line = (f"body aA (DM, {res.signature_type}) = {res.aA:.4g} +- {res.aA_err:.2g} m^2, "
                f"dR = {res.delta_r:+.3f} +- {res.delta_r_err:.3f} mag from {int(res.used.sum())} points")
    else:
        res = A.solar_panel(sig, E_W_m2=E)
        line = (f"solar-panel aA (SP) = {res.aA:.4g} +- {res.aA_err:.2g} m^2, offset SPO = {res.spo_deg:+.2f} deg, "
                f"sigma = {res.sigma:.4f}, G_norm = {res.G_norm:.4g} /sr")
    print(line)
    for n in notes + list(res.notes):
        print(f"  note: {n}")
    out = Path(args.out) if args.out else Path(args.lightcurve).parent
    png = out / f"{Path(args.lightcurve).stem}_albedo_{args.method}.png"
    import matplotlib.pyplot as plt
    fig = A.plot_fit(sig, res)
    save_figure(fig, png, dpi=110)
    plt.close(fig)
    print(f"  plot: {png}")
    return 0 if np.isfinite(res.aA) else 1
