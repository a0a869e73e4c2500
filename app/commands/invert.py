"""``lcsim invert``: light curves with body-frame Sun/observer vectors -> a shape (OBJ).

Runs the convex inversion of thesis 2.7.1 (EGI by NNLS over Fibonacci candidates,
cone resampling, merging, closure, Little's support problem, dual transform) and, with
``--concavity``, the concavity search of 2.7.2; prints the fit residual, the
observability, the time per stage and, with ``--truth``, IoU and Hausdorff distance.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

HELP_EPILOG = """\
input columns (the project light-curve schema):
  sun_body, obs_body (n x 3 body-frame unit vectors), or sun_gcrs, obs_gcrs with a quaternion
  column (GCRS->body, scalar last) or --attitude; Ihat [m2], or irradiance [W/m2] with range [m]
  (and f_sun); optional flags (bit 8 = not observable: dropped), snr (points under --snr-limit
  dropped unless --keep-low-snr), irradiance_err.

examples:
  lcsim invert night/36411_GOES_15.ecsv --out goes15.obj
  lcsim invert n1.ecsv n2.ecsv --brdf phong:C_d=0.5,C_s=0.5,n=10 --truth cube --out cube.obj
  lcsim invert lc.ecsv --attitude tumble:2.339,4.678,2.339:1,2,3 --report report.json --out s.obj
"""


def register(subparsers) -> None:
    p = subparsers.add_parser("invert", help="light curves -> convex (or concave) shape estimate",
                              description="Invert light curves for the object's shape (thesis 2.7).",
                              epilog=HELP_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("lightcurves", nargs="+", metavar="LIGHTCURVE", help="light-curve tables (.ecsv, .fits, .csv)")
    p.add_argument("--out", required=True, metavar="FILE", help="shape file (.obj, .stl or .ply)")
    p.add_argument("--brdf", default="phong:C_d=0.5,C_s=0.5,n=10", metavar="NAME:K=V,...",
                   help="assumed uniform BRDF (default: the thesis Phong)")
    p.add_argument("--attitude", default=None, metavar="SPEC",
                   help="fixed[:q] | spin[:deg_s[:axis]] | tumble:WX,WY,WZ:J1,J2,J3 when the curves lack body vectors")
    p.add_argument("--truth", default=None, metavar="MODEL|FILE", help="truth mesh to score against (IoU, Hausdorff)")
    p.add_argument("--candidates", type=int, default=2000, help="initial candidate normals (default 2000)")
    p.add_argument("--merge-angle-deg", default="auto",
                   help="merge angle in degrees, or 'auto' (largest of 22.5, 18, 11.25, 7.5, 5.6 meeting --residual-target)")
    p.add_argument("--residual-target", type=float, default=0.01, help="RMS / mean for 'auto' (default 0.01)")
    p.add_argument("--closure", choices=("auto", "mean", "nnls", "none"), default="auto",
                   help="mean correction (ERRATA 2.120), closure rows inside the NNLS, or auto (default: "
                        "both, the lower re-simulated residual wins)")
    p.add_argument("--no-resample", action="store_true", help="skip the cone resampling step")
    p.add_argument("--concavity", action="store_true", help="search for a concavity along the closure error (2.7.2)")
    p.add_argument("--snr-limit", type=float, default=None, help="drop points under this SNR (default: file meta)")
    p.add_argument("--keep-low-snr", action="store_true", help="keep low-SNR points, weighted by 1/sigma")
    p.add_argument("--report", default=None, metavar="FILE.json", help="write the full report as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)


def _plain(x):
    """JSON-safe copy: numpy scalars to Python, non-finite floats to strings ("inf", "nan")."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if hasattr(x, "item") and not hasattr(x, "__len__"):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return x


def run(args) -> int:
    from lcsim_core.errors import InputError
    from lcsim_core.inversion.pipeline import invert_light_curves

    settings = {"n_candidates": args.candidates, "closure": args.closure, "resample": not args.no_resample,
                "residual_target": args.residual_target, "concavity": args.concavity}
    if args.candidates < 10:
        raise InputError("need at least 10 candidates", field="--candidates")
    if args.merge_angle_deg != "auto":
        try:
            deg = float(args.merge_angle_deg)
        except ValueError:
            raise InputError(f"{args.merge_angle_deg!r} is not a number or 'auto'", field="--merge-angle-deg") from None
        if not 0 < deg < 90:
            raise InputError("must be in (0, 90) degrees", field="--merge-angle-deg")
        settings["merge_angle_rad"] = math.radians(deg)

    def progress(ev):
        if not args.no_progress:
            print(f"lcsim invert: {ev.stage} {ev.done}/{ev.total} {ev.message}", file=sys.stderr)

    result = invert_light_curves(args.lightcurves, args.brdf, out=args.out, truth=args.truth,
                                 attitude=args.attitude, snr_limit=args.snr_limit,
                                 keep_low_snr=args.keep_low_snr, progress=progress, **settings)
    print(result.summary())
    print(f"wrote {args.out}")
    if args.report:
        from lcsim_core.io import atomic_path
        with atomic_path(args.report) as tmp:
            tmp.write_text(json.dumps(_plain(result.report()), indent=2, allow_nan=False))
        print(f"wrote {args.report}")
    return 0
