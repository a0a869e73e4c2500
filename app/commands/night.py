"""``lcsim night``: plan the coming night at a station.

Writes ``windows.ecsv`` (one row per observable window), ``objects.ecsv`` (one row per
object, with the reason when it is never observable) and ``elevation.png`` into ``--out``,
and prints a summary. Everything is computed before anything is written, and each file is
written atomically, so a bad input leaves no partial output.
"""
from __future__ import annotations

import argparse
import sys

DEFAULT_TLE = "celestrak-weather-2024-06-17.tle"

HELP_EPILOG = """\
what it does:
  Finds the coming night at the station (the next interval with the Sun at or below
  --sun-alt, from --date on), propagates every TLE with SGP4, and keeps the times when
  an object is above the station's elevation limit (and horizon mask), sunlit (not in
  the Earth's shadow) and far enough from the Moon. The SNR limit is not evaluated yet:
  windows are geometric only, and the output says so.

examples:
  lcsim night
      POGS, bundled TLEs, the coming night from now, 10 s steps, output in results/night
  lcsim night --date 2024-06-17 --out results/june
      the night after 2024-06-17 00:00 UTC (the bundled TLEs date from then)
  lcsim night --station my_site.toml --tle fresh.tle --step 30 --sun-alt -18
  lcsim night --list-stations

Element age: TLE predictions degrade by ~1-10 km per day for LEO; the plan prints each
object's element age and warns when elements are older than 30 days (the bundled ones
are from 2024-06-17). Stations: presets in station_config/presets, your own in
$LCSIM_STATIONS or ~/.config/lcsim/stations (same TOML layout).
"""


def register(subparsers) -> None:
    """Add the ``night`` subcommand to an argparse ``subparsers``."""
    p = subparsers.add_parser(
        "night", help="plan the coming night: observable windows per object",
        description="Plan the coming night: when each satellite is observable from a station, "
                    "and why not when it never is.",
        epilog=HELP_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--station", default="pogs", metavar="NAME|FILE",
                   help="station preset name or a station .toml file (default: pogs)")
    p.add_argument("--tle", default=None, metavar="FILE",
                   help=f"TLE file, 2- or 3-line (default: the bundled data/tle/{DEFAULT_TLE})")
    p.add_argument("--date", default=None, metavar="UTC",
                   help="look for the night from this UTC time, ISO 8601, e.g. 2024-06-17 (00:00 UTC) or "
                        "2024-06-17T03:00 (default: now)")
    p.add_argument("--hours", type=float, default=None, metavar="H",
                   help="plan exactly H hours from --date instead of the coming night")
    p.add_argument("--step", type=float, default=10.0, metavar="S",
                   help="time step in seconds (default: 10)")
    p.add_argument("--sun-alt", type=float, default=None, metavar="DEG",
                   help="darkness: Sun altitude at or below DEG (default: the station's, -12 for POGS)")
    p.add_argument("--max-age", type=float, default=None, metavar="DAYS",
                   help="exclude objects whose elements are older than DAYS (default: only warn)")
    p.add_argument("--out", default="results/night", metavar="DIR",
                   help="output directory (default: results/night)")
    p.add_argument("--no-plot", action="store_true", help="do not write the elevation plot")
    p.add_argument("--quiet", action="store_true", help="no summary table and no progress bar")
    p.add_argument("--list-stations", action="store_true", help="list the available stations and exit")
    p.set_defaults(func=run)


def run(args) -> int:
    """Handler of ``lcsim night``; returns the exit status."""
    import astropy.units as u
    from astropy.time import Time

    from lcsim_core.errors import InputError
    from lcsim_core.orbit import Catalog
    from lcsim_core.paths import TLE_DIR
    from lcsim_core.plan import plan_night
    from lcsim_core.time import as_time, quiet_eop
    from station_config import list_stations, load_station

    if args.list_stations:
        for name in list_stations():
            st = load_station(name)
            print(f"{name:<16} {st.name:<24} {st.lat_deg:8.3f} {st.lon_deg:9.3f}  {st.source}")
        return 0
    station = load_station(args.station)
    catalog = Catalog.from_file(args.tle if args.tle else TLE_DIR / DEFAULT_TLE)
    sun_alt = station.constraints.sun_altitude_max_deg if args.sun_alt is None else args.sun_alt
    with quiet_eop():  # astropy/ERFA repeat 'dubious year' per call; check_eop says it once
        start = stop = None
        if args.date is not None:
            start = as_time(args.date, field="--date")
        if args.hours is not None:
            if not args.hours > 0:
                raise InputError(f"--hours must be positive, got {args.hours}", field="--hours")
            start = Time.now() if start is None else start
            stop = start + args.hours * u.h
        plan = plan_night(catalog, station, start=start, stop=stop, step_s=args.step, sun_alt_max_deg=sun_alt,
                          max_element_age_days=args.max_age, progress=None if not args.quiet else False)
        paths = plan.write(args.out, plot=not args.no_plot)
        summary = None if args.quiet else plan.summary()
    if summary is not None:
        print(summary)
        print()
    else:  # the summary shows the warnings; without it they go to stderr
        for w in plan.warnings:
            print(f"lcsim night: warning: {w}", file=sys.stderr)
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0
