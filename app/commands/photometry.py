"""``lcsim photometry``: a night's FITS frames -> a calibrated light curve of one object.

The light-curve file is rewritten atomically after every frame, so an
interrupted run keeps every frame measured so far. A frame that cannot be
read or measured gets a row flagged ``bad_frame`` with the reason, and the
run goes on. Before anything is measured: every frame path must exist, the
output must be a table file (.ecsv, .csv, .fits) that is none of the inputs
(frames, TLE, station file). When no frame could be measured at all the
command exits 1 and leaves no light-curve file.
"""
from __future__ import annotations

import argparse
import glob
import os
import sys
from pathlib import Path

#: Exit status when every frame was bad (nothing measured).
EXIT_NOTHING_MEASURED = 1

HELP_EPILOG = """\
what it does:
  For each frame: background and noise maps, source detection (points and streaks),
  the object's predicted position from the TLE at mid-exposure (DATE-OBS + EXPTIME/2)
  through the frame's WCS, the nearest consistent detection (with a confidence),
  exact-overlap aperture photometry (circles for points, stadia for streaks) with a
  local background annulus, a zero point from the frame's Gaia DR3 stars (or the
  station's SINT when too few), and the object's magnitude and irradiance (W/m^2).

frame keywords:
  required: DATE-OBS (exposure start, UTC), EXPTIME, GAIN, a celestial WCS;
  optional: RDNOISE, SATURATE, TRACKING (SIDEREAL|RATE, else inferred from the stars),
  SITELAT/SITELONG/SITEELEV (else the station), FWHM (arcsec), NORADID/OBJECT.
  --station-defaults fills EXPTIME, GAIN, RDNOISE, SATURATE (and a north-up WCS from
  RA/DEC) from the station preset.

output columns:
  frame, t_start, t_mid, mjd_mid, exposure_s, tracking, x, y, flux_adu, flux_err_adu, mag,
  mag_err, irradiance_w_m2, irradiance_err_w_m2, zp, zp_err, n_zp_stars, calibration
  (gaia|sint|none), flags, flag_names, confidence, distance_px, fwhm_px, background_adu, note

examples:
  lcsim photometry night/*.fits --tle goes18.tle --out goes18_lc.ecsv
  lcsim photometry 'night/*.fits' --tle weather.tle --object 51850 --out lc.csv --station pogs
"""


def register(subparsers) -> None:
    """Add the ``photometry`` subcommand to an argparse ``subparsers``."""
    p = subparsers.add_parser(
        "photometry", help="FITS frames -> calibrated light curve of one object",
        description="Measure a satellite in a night's FITS frames and write its light curve.",
        epilog=HELP_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("frames", nargs="+", metavar="FRAME", help="FITS files (globs are expanded)")
    p.add_argument("--tle", required=True, metavar="FILE", help="TLE file with the object (2- or 3-line)")
    p.add_argument("--out", required=True, metavar="FILE", help="light-curve file (.ecsv, .csv or .fits)")
    p.add_argument("--object", default=None, metavar="SATNUM|NAME",
                   help="which object of the TLE file (needed when it holds several)")
    p.add_argument("--station", default="pogs", metavar="NAME|FILE",
                   help="station preset or .toml: site, SINT fallback, seeing (default: pogs)")
    p.add_argument("--station-defaults", action="store_true",
                   help="fill missing frame keywords from the station preset instead of failing")
    p.add_argument("--sint", type=float, default=None, metavar="E_PER_S_PER_W_M2",
                   help="instrumental SINT for frames with too few catalogue stars "
                        "(default: from the station's telescope and the object's airmass)")
    p.add_argument("--min-stars", type=int, default=3, metavar="N",
                   help="catalogue stars needed for a frame's own zero point (default: 3)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _same_file(a: Path, b: Path) -> bool:
    """True when ``a`` and ``b`` name one file (hard links and symlinks too), or one path once resolved."""
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.realpath(a) == os.path.realpath(b)


def check_output(out: str, inputs: list[tuple[str, str]]) -> Path:
    """``--out`` must be a table file name (not a directory, a known extension) that is none of
    ``inputs`` (``(path, what)`` pairs): writing it must never overwrite an input."""
    from lcsim_core.errors import InputError
    from lcsim_core.io import table_format

    target = Path(out)
    table_format(target, field="--out")
    for path, what in inputs:
        if _same_file(target, Path(path)):
            raise InputError(f"is also an input ({what}); the light curve would overwrite it: choose another "
                             "--out", source=str(target), field="--out")
    parent = target.parent if str(target.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise InputError("the output's parent is not a directory", source=str(target), field="--out")
    return target


def run(args) -> int:
    from lcsim_core.errors import InputError
    from lcsim_core.io import remove_stale_temporaries
    from lcsim_core.photometry import Flags, PhotometryConfig, process_night
    from station_config import load_station

    paths = []
    for f in args.frames:
        hits = sorted(glob.glob(f)) if any(c in f for c in "*?[") else [f]
        if not hits:
            raise InputError("no file matches", source=f)
        for h in hits:
            if not Path(h).is_file():
                raise InputError("frame file not found" if not Path(h).exists() else "frame is not a file",
                                 source=h)
        paths.extend(hits)
    inputs = [(p, "a frame") for p in paths] + [(args.tle, "the --tle file")]
    if args.station.lower().endswith(".toml") or os.sep in args.station:
        inputs.append((args.station, "the --station file"))
    out = check_output(args.out, inputs)
    station = load_station(args.station)
    satnum = None
    if args.object is not None:
        satnum = int(args.object) if args.object.isdigit() else args.object
    from lcsim_core import orbit
    catalog = orbit.Catalog.from_file(args.tle)
    if satnum is not None:
        catalog = catalog.select([satnum])
    elif len(catalog) != 1:
        raise InputError(f"holds {len(catalog)} objects; choose one with --object", source=args.tle)
    if args.sint is not None and not args.sint > 0:
        raise InputError(f"must be a positive number of e-/s per W/m^2, got {args.sint}", field="--sint")
    if args.min_stars < 1:
        raise InputError(f"must be at least 1, got {args.min_stars}", field="--min-stars")
    cfg = PhotometryConfig(min_zp_stars=args.min_stars, sint_e_per_s_per_w_m2=args.sint)
    if out.parent.is_dir():           # hidden temporaries of a killed earlier run writing this file
        remove_stale_temporaries(out.parent, recursive=False, name=out.name)
    bar = None
    progress = None
    if not args.no_progress:
        from tqdm import tqdm
        bar = tqdm(total=len(paths), unit="frame", desc="photometry")

        def progress(ev):
            bar.n = ev.done
            bar.refresh()
    try:
        table = process_night(paths, out, tle=catalog, station=station,
                              allow_station_defaults=args.station_defaults, config=cfg, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    flags = table["flags"] if len(table) else []
    bad = sum(1 for f in flags if int(f) & Flags.BAD_FRAME)
    found = sum(1 for f in flags if not int(f) & (Flags.BAD_FRAME | Flags.NO_MATCH | Flags.NO_PREDICTION))
    if len(table) and bad == len(table):
        # nothing was measured: no light-curve file (it would hold only failure rows); say the first reason
        out.unlink(missing_ok=True)
        first = (str(table["note"][0]).splitlines() or [""])[0] if "note" in table.colnames else ""
        print(f"lcsim photometry: error: every frame is bad ({bad} of {len(table)}), no light curve written; "
              f"first: {Path(paths[0]).name}: {first}", file=sys.stderr)
        return EXIT_NOTHING_MEASURED
    print(f"lcsim photometry: {len(table)} frames -> {out}: object measured in {found}, "
          f"bad frames {bad}", file=sys.stderr)
    return 0
