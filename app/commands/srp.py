"""``lcsim srp``: generalised sail parameters A, B, C and the spin-averaged light curve (seed 002)."""
from __future__ import annotations

import argparse
from pathlib import Path

HELP_EPILOG = """\
models:
  cone        seed 002 flat cone (h 0.2 m, a 2 m, 20 x 60 facets, (c_abs, c_diff, c_spec) = (0, 0.16, 0.84))
  box_wing    seed 002 Table 3 box-wing, Lambert + mirror; --twist A,B wing angles about y_b in deg
              (default 10,10 same-sense; 30,-30 opposite-sense); --yoke-gap M (default 0, as the seed)

output:
  A, B, C (N m) from the spin-averaged facet torques (and the printed eqs 38-40 for comparison), xi;
  with --duration S: the Table 1 start (orbit + SRP attitude, 1 s cadence), the facet light curve and the
  spin-averaged curve of eq 52, their low-pass correlation, an ECSV table and a plot in --out.

examples:
  lcsim srp cone
  lcsim srp box_wing --twist 30,-30 --duration 3000 --out results/srp
"""


def register(subparsers) -> None:
    p = subparsers.add_parser("srp", help="SRP sail parameters A, B, C and the spin-averaged light curve",
                              description="Generalised sail parameters and spin-averaged light curve (seed 002).",
                              epilog=HELP_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", choices=("cone", "box_wing"), metavar="MODEL", help="cone | box_wing")
    p.add_argument("--twist", default="10,10", metavar="A,B", help="box-wing wing angles, deg (default 10,10)")
    p.add_argument("--yoke-gap", type=float, default=0.0, metavar="M", help="box-wing bus-wing gap (default 0)")
    p.add_argument("--grid", type=int, default=10, metavar="N", help="box-wing facets per face edge (default 10)")
    p.add_argument("--duration", type=float, default=0.0, metavar="S", help="simulate this long (default: no)")
    p.add_argument("--out", default="results/srp", metavar="DIR", help="output directory (default results/srp)")
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np
    from lcsim_core import srp
    from lcsim_core.errors import InputError

    if args.model == "cone":
        surf, J, label = srp.cone_surface(), srp.J_CONE, "cone"
    else:
        try:
            tw = tuple(float(x) for x in args.twist.split(","))
        except ValueError:
            tw = ()
        if len(tw) != 2 or not all(np.isfinite(tw)):
            raise InputError(f"--twist must be two numbers A,B in degrees, got {args.twist!r}", field="twist")
        if args.grid < 1:
            raise InputError("--grid must be >= 1", field="grid")
        surf = srp.box_wing_surface(tw, grid=args.grid, yoke_gap_m=args.yoke_gap)
        J, label = srp.J_BOX_WING, f"box_wing_{tw[0]:g}_{tw[1]:g}"
    p = srp.sail_parameters(surf)
    pa, pb, pc = srp.sail_parameters_printed(surf)
    print(f"{label}: {surf.n_faces} facets")
    print(f"  A = {p.A:.4e}  B = {p.B:.4e}  C = {p.C:.4e} N m   (spin-averaged facet torques, Sun {p.eta_deg:g} deg"
          " off the spin axis)")
    print(f"  printed eqs 38-40 over the mesh: A = {pa:.4e}  B = {pb:.4e}  C = {pc:.4e} (comparison only)")
    ac = abs(p.A - p.C) > 1e-12 * max(abs(p.B), 1e-30) and abs(p.A - p.C) > 1e-15
    if ac:
        xi = srp.xi_correction(p, surf)
        print(f"  xi = {xi:.4e}  (eq 51); only A - C = {p.A - p.C:.4e} is observable (eq 52-54)")
    else:
        xi = None
        print("  A - C = 0: eq 52 is 0/0; the spin-averaged curve is eq 46, (s_z v_z / pi) sum c_diff A_proj")
    if args.duration <= 0:
        return 0
    from astropy.table import Table
    from lcsim_core.io import save_figure, write_table
    run = srp.simulate_table1(surf, J, float(args.duration))
    t, lc, F, ft, fa, corr, period = run.t, run.facet, run.spin_averaged, run.facet_lowpass, run.spin_lowpass, \
        run.correlation, run.window
    al, de, ps = run.angles
    glint = run.glint
    out = Path(args.out)
    tab = Table({"t": t, "Ihat_facets": lc, "Ihat_spin_averaged": F, "alpha_deg": np.degrees(al),
                 "delta_deg": np.degrees(de), "psi_deg": np.degrees(ps), "glint": glint})
    tab.meta.update({"model": label, "A": p.A, "B": p.B, "C": p.C, "xi": xi, "lowpass_correlation": corr,
                     "observer": "Earth centre", "sun": "inertial +X"})
    write_table(tab, out / f"srp_{label}.ecsv")
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, lc, lw=0.5, color="0.6", label="facet light curve (eq 23)")
    ax.plot(t, ft, color="C0", label=f"low-pass ({period} s), glints removed")
    ax.plot(t, F, color="C3", lw=0.8, label="spin-averaged (eq 52)")
    ax.plot(t, fa, color="C3", ls="--", label="spin-averaged, low-pass")
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("normalized irradiance (m^2)")
    ax.set_title(f"{label}: low-pass correlation {corr:.3f}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / f"srp_{label}.png", dpi=110)
    plt.close(fig)
    print(f"  {len(t)} s simulated: low-pass correlation {corr:.3f}; {out / f'srp_{label}.ecsv'}")
    return 0
