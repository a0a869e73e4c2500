"""``lcsim night``: plan the coming night at a station, then simulate what the telescope records.

Planning writes ``windows.ecsv`` (one row per observable window), ``objects.ecsv`` (one row per
object, with the reason when it is never observable) and ``elevation.png`` into ``--out``, and
prints a summary. Unless ``--plan-only``, the observable windows are then simulated
(:func:`lcsim_core.night.simulate_night`): one light curve (ECSV + PNG) per object in
``--out/lightcurves``, FITS frames with ``--frames N``, a summary ``simulation.ecsv``. Every
input is checked before anything is written, and each file is written atomically, so a bad
input leaves no output and Ctrl-C keeps every finished object (exit status 130).

The output directory is one run's: it is locked while the run writes (a second run into it is
refused), a non-empty one is refused unless ``--overwrite`` (then it is replaced whole, and only
if it holds nothing but lcsim's own outputs), and while a run writes it holds ``INCOMPLETE.txt``,
removed when the set is complete; an interrupted or failed run leaves it saying why.
"""
from __future__ import annotations

import argparse
import contextlib
import sys

DEFAULT_TLE = "celestrak-weather-2024-06-17.tle"

HELP_EPILOG = """\
what it does:
  Finds the coming night at the station (the next interval with the Sun at or below
  --sun-alt, from --date on), propagates every TLE with SGP4, and keeps the times when
  an object is above the station's elevation limit (and horizon mask), sunlit (not in
  the Earth's shadow), far enough from the Moon and bright enough: the SNR limit is
  evaluated for a Lambertian sphere of --snr-albedo-area m^2 (default 1 m^2, about
  magnitude 12.7 at GEO range) against the sky background at the line of sight
  (--no-snr: geometric windows only).
  Then it simulates the windows: one exposure of the station's integration time (10 s
  at POGS) after another, each object's model and attitude (defaults: GEO -> box-wing with
  Sun-tracking panels, nadir-pointing bus; name with R/B or DEB -> tumbling cylinder;
  others -> box-wing nadir-pointing), rendered brightness, sky background, CCD noise
  (postage-stamp photometry) and flags. Caps keep the default run short: at most
  --max-objects objects (first windows first) and --max-exposures exposures per window.

simulation options:
  --model NAME|FILE.obj   a bundled model (box_wing, cylinder, cube, ...) or an OBJ file
  --brdf NAME[:K=V,...]   one BRDF for every face, e.g. lambertian:C_d=0.5 or
                          phong:C_d=0.3,C_s=0.5,n=10
  --attitude SPEC         nadir | fixed[:QX,QY,QZ,QW] | spin[:DEG_S[:AX,AY,AZ]] |
                          tumble[:WX,WY,WZ[:J1,J2,J3]]  (rates deg/s, body axes)

examples:
  lcsim night
      POGS, bundled TLEs, the coming night from now, 10 s steps, output in results/night
  lcsim night --date 2024-06-17 --out results/june
      the night after 2024-06-17 00:00 UTC (the bundled TLEs date from then)
  lcsim night --plan-only --station my_site.toml --tle fresh.tle --step 30 --sun-alt -18
  lcsim night --target "GOES 16" --target 43226 --attitude spin:0.5 --frames 2 --seed 7
  lcsim night --list-stations

Element age: TLE predictions degrade by ~1-10 km per day for LEO; the plan prints each
object's element age and warns when elements are older than 30 days (the bundled ones
are from 2024-06-17); the simulation still runs on them and says so. Stations: presets
in station_config/presets, your own in $LCSIM_STATIONS or ~/.config/lcsim/stations
(same TOML layout).
"""

#: Default caps of the simulation (the default run finishes in well under a minute of CPU).
DEFAULT_MAX_OBJECTS = 5
DEFAULT_MAX_EXPOSURES = 5400
#: Peak memory of one synthesized FITS frame per pixel (synth.synthesize_frame + write_fits, measured
#: with tracemalloc at 2048^2: 29 B/pixel; with a margin).
FRAME_BYTES_PER_PIXEL = 48.0
#: The marker of an output set that is not complete (being written, interrupted or failed).
INCOMPLETE = "INCOMPLETE.txt"
#: What an lcsim night run writes at the top of --out; lightcurves/ holds .ecsv/.png and frames/*.fits.
_TOP_OUTPUTS = {"windows.ecsv", "objects.ecsv", "elevation.png", "lightcurves", INCOMPLETE}


def register(subparsers) -> None:
    """Add the ``night`` subcommand to an argparse ``subparsers``."""
    p = subparsers.add_parser(
        "night", help="plan the coming night and simulate its light curves",
        description="Plan the coming night: when each satellite is observable from a station, "
                    "and why not when it never is; then simulate what the telescope records in "
                    "those windows (light curves, optionally FITS frames).",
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
                   help="output directory (default: results/night); must be new or empty unless --overwrite")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the previous run's outputs in --out (all of them; refused when --out holds "
                        "files lcsim did not write)")
    p.add_argument("--no-plot", action="store_true", help="do not write the elevation plot")
    p.add_argument("--quiet", action="store_true", help="no summary table and no progress bar")
    p.add_argument("--list-stations", action="store_true", help="list the available stations and exit")
    p.add_argument("--no-snr", action="store_true", help="plan without the SNR constraint (geometric windows)")
    p.add_argument("--snr-albedo-area", type=float, default=1.0, metavar="M2",
                   help="albedo-area of the planning SNR model, m^2 (default: 1)")
    s = p.add_argument_group("simulation")
    s.add_argument("--plan-only", action="store_true", help="plan only, do not simulate")
    s.add_argument("--target", action="append", default=None, metavar="NAME|SATNUM",
                   help="simulate this object (repeatable; default: every object with a window)")
    s.add_argument("--model", default=None, metavar="NAME|FILE", help="object model (default: per object kind)")
    s.add_argument("--brdf", default=None, metavar="NAME[:K=V,...]", help="BRDF for every face (default: the model's)")
    s.add_argument("--attitude", default=None, metavar="SPEC", help="attitude (default: per object kind)")
    s.add_argument("--frames", type=int, default=0, metavar="N",
                   help="FITS frames per window (4096x4096, ~3 s each; default 0)")
    s.add_argument("--seed", type=int, default=None, metavar="N", help="random seed (default: fresh, printed)")
    s.add_argument("--max-objects", type=int, default=DEFAULT_MAX_OBJECTS, metavar="K",
                   help=f"simulate at most K objects, 0 = all (default: {DEFAULT_MAX_OBJECTS})")
    s.add_argument("--max-exposures", type=int, default=DEFAULT_MAX_EXPOSURES, metavar="N",
                   help=f"at most N exposures per window, 0 = all (default: {DEFAULT_MAX_EXPOSURES}, "
                        "15 h of POGS's 10 s exposures)")
    s.add_argument("--fidelity", type=float, nargs="?", const=0.1, default=None, metavar="F",
                   help="error budget of the brightness model as F x each exposure's sigma. Models of convex "
                        "parts (the default box-wing): the exact clipping engine runs only where the noise asks "
                        "for it, the rest interpolated (default 0.1; 0: exact at every exposure). Other concave "
                        "models: rendered only as finely and as often as F needs (off unless given; bare "
                        "--fidelity: 0.1; slower on a software renderer)")
    p.set_defaults(func=run)


def run(args) -> int:
    """Handler of ``lcsim night``; returns the exit status."""
    from pathlib import Path

    import astropy.units as u
    from astropy.time import Time

    from lcsim_core import night, observe, scene
    from lcsim_core.errors import InputError
    from lcsim_core.io import check_memory, output_lock
    from lcsim_core.orbit import Catalog
    from lcsim_core.paths import TLE_DIR
    from lcsim_core.plan import plan_night
    from lcsim_core.time import as_time, quiet_eop
    from station_config import load_station

    if args.list_stations:
        return _list_stations()
    _check_numbers(args)
    out_dir = Path(args.out)
    _check_out_dir(out_dir, args.overwrite)           # before the work, so a refusal is quick
    station = load_station(args.station)
    from lcsim_core.plotworker import PlotWorker
    plots = PlotWorker().start()                    # the figures' process imports matplotlib meanwhile
    tle_path = Path(args.tle) if args.tle else TLE_DIR / DEFAULT_TLE
    with _tle_bar(tle_path, args.quiet) as tle_progress:
        catalog = Catalog.from_file(tle_path, progress=tle_progress)
    sun_alt = station.constraints.sun_altitude_max_deg if args.sun_alt is None else args.sun_alt
    if args.frames and not args.plan_only:
        nx, ny = station.telescope.pixels
        check_memory(FRAME_BYTES_PER_PIXEL * nx * ny, f"one {nx} x {ny} FITS frame of station {station.name}",
                     field="--frames", hint="use --frames 0 or a station with fewer pixels")
    # every simulation option is checked before anything is computed or written
    if args.model is not None:
        scene.load_scene_model(args.model)
    scene.parse_brdf(args.brdf)
    scene.parse_attitude(args.attitude)
    if args.target:
        night.resolve_targets(catalog.objects, args.target)
    with quiet_eop():  # astropy/ERFA repeat 'dubious year' per call; check_eop says it once
        start = stop = None
        if args.date is not None:
            start = as_time(args.date, field="--date")
        if args.hours is not None:
            start = Time.now() if start is None else start
            stop = start + args.hours * u.h
        _check_ephemeris_span(start, stop)
        snr_fn = None if args.no_snr else observe.make_snr_fn(station, albedo_area_m2=args.snr_albedo_area)
        try:
            with _bar(args.quiet, "planning", "chunk") as bar:
                plan = plan_night(catalog, station, start=start, stop=stop, step_s=args.step,
                                  sun_alt_max_deg=sun_alt, snr_fn=snr_fn, max_element_age_days=args.max_age,
                                  progress=bar)
        except InputError as exc:      # name the command-line option rather than the library argument
            raise InputError(exc.bare_message, source=exc.source, line=exc.line,
                             field=_OPTION.get(exc.field, exc.field)) from None
        summary = None if args.quiet else plan.summary()
    with output_lock(out_dir, "--out directory"):
        _prepare_out_dir(out_dir, args.overwrite)
        with _incomplete_marker(out_dir) as marker, plots:
            with quiet_eop():
                paths = plan.write(out_dir, plot=not args.no_plot, plots=plots)
            rc = _report_plan(args, plan, paths, summary, snr_fn, station)
            if args.plan_only:
                plots.wait()
                return rc
            return _simulate(args, plan, catalog, station, marker, plots)


#: plan_night's argument names -> the options that set them
_OPTION = {"step": "--step", "sun_alt": "--sun-alt", "max_age": "--max-age", "date": "--date", "start": "--date",
           "stop": "--hours", "time": "--date"}


#: TLE files larger than this (bytes) show a reading bar on a terminal (a 200 MB file takes ~80 s).
TLE_BAR_MIN_BYTES = 10_000_000


@contextlib.contextmanager
def _tle_bar(path, quiet: bool):
    """A progress callable (tqdm on a terminal) for reading a big TLE file; None for small ones."""
    try:
        big = not quiet and path.stat().st_size > TLE_BAR_MIN_BYTES
    except OSError:
        big = False
    if not big:
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(unit="line", desc=f"reading {path.name}", disable=None, leave=False)

    def progress(ev):
        bar.total = ev.total
        bar.update(ev.done - bar.n)

    try:
        yield progress
    finally:
        bar.close()


#: The span of the bundled DE421 ephemeris (lcsim_core.ephemeris), less the coming-night search (36 h).
EPHEMERIS_SPAN_UTC = ("1899-07-29T00:00:00", "2053-10-07T00:00:00")


def _check_ephemeris_span(start, stop) -> None:
    """A --date (or --date + --hours) outside the ephemeris is refused at once, before any warning."""
    from astropy.time import Time

    from lcsim_core.errors import InputError
    from lcsim_core.time import quiet_eop

    lo, hi = (Time(x, scale="utc") for x in EPHEMERIS_SPAN_UTC)
    with quiet_eop():
        for t, name in ((start, "--date"), (stop, "--hours")):
            if t is not None and not (lo <= t <= hi):
                raise InputError(f"{t.utc.isot[:19]} UTC is outside the bundled DE421 ephemeris "
                                 f"({EPHEMERIS_SPAN_UTC[0][:10]} to {EPHEMERIS_SPAN_UTC[1][:10]})", field=name)


def _list_stations() -> int:
    """Every station file: the good ones, and each bad one with its error (exit 2 if any is bad)."""
    from station_config import scan_stations

    bad = 0
    for name, st, err in scan_stations():
        if st is not None:
            print(f"{name:<16} {st.name:<24} {st.lat_deg:8.3f} {st.lon_deg:9.3f}  {st.source}")
        else:
            bad += 1
            print(f"{name:<16} BAD FILE: {err}")
    if bad:
        print(f"lcsim night: error: {bad} station file(s) cannot be loaded (listed above)", file=sys.stderr)
    return 2 if bad else 0


def _check_numbers(args) -> None:
    """Every numeric option in its range (finite), before anything is read or computed."""
    import math

    from lcsim_core.errors import InputError
    from lcsim_core.plan import MAX_STEP_S

    for value, name in ((args.frames, "--frames"), (args.max_objects, "--max-objects"),
                        (args.max_exposures, "--max-exposures")):
        if value < 0:
            raise InputError(f"{name} must be >= 0, got {value}", field=name)
    if args.seed is not None and args.seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {args.seed}", field="--seed")
    fid = getattr(args, "fidelity", None)
    if fid is not None and not (math.isfinite(fid) and 0 <= fid <= 10):
        raise InputError(f"--fidelity must be a fraction of sigma in [0, 10], got {fid}", field="--fidelity")
    if not (math.isfinite(args.snr_albedo_area) and args.snr_albedo_area > 0):
        raise InputError(f"--snr-albedo-area must be a finite number > 0 (m^2), got {args.snr_albedo_area}",
                         field="--snr-albedo-area")
    if not (math.isfinite(args.step) and 0 < args.step <= MAX_STEP_S):
        raise InputError(f"--step must be a number of seconds in (0, {MAX_STEP_S:g}], got {args.step:g}",
                         field="--step")
    if args.sun_alt is not None and not (math.isfinite(args.sun_alt) and -90 <= args.sun_alt <= 0):
        raise InputError(f"--sun-alt must be a Sun altitude in [-90, 0] deg (darkness), got {args.sun_alt:g}",
                         field="--sun-alt")
    if args.max_age is not None and not (math.isfinite(args.max_age) and args.max_age >= 0):
        raise InputError(f"--max-age must be a number of days >= 0, got {args.max_age:g}", field="--max-age")
    if not str(args.out).strip():
        raise InputError("must name a directory, got an empty string", field="--out")
    if args.hours is not None and not (math.isfinite(args.hours) and args.hours > 0):
        raise InputError(f"--hours must be a positive number of hours, got {args.hours:g}", field="--hours")


def _foreign_files(out: Path) -> list[Path]:
    """Entries of ``out`` an lcsim night run does not write (stale temporaries count as lcsim's)."""
    from lcsim_core.io import stale_temporaries

    temps = set(stale_temporaries(out))
    foreign = []
    for p in out.iterdir():
        if p in temps:
            continue
        if p.name not in _TOP_OUTPUTS or (p.name == "lightcurves") != p.is_dir():
            foreign.append(p)
    lc = out / "lightcurves"
    if lc.is_dir():
        for p in lc.rglob("*"):
            if p in temps or (p.is_dir() and p == lc / "frames"):
                continue
            rel = p.relative_to(lc)
            ok = (p.is_file() and ((len(rel.parts) == 1 and p.suffix in (".ecsv", ".png"))
                                   or (rel.parts[0] == "frames" and len(rel.parts) == 2 and p.suffix == ".fits")))
            if not ok:
                foreign.append(p)
    return foreign


def _check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse an --out that is a file, in use, or (without --overwrite) not empty."""
    from lcsim_core.errors import InputError
    from lcsim_core.io import output_lock, stale_temporaries

    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a directory", source=str(out), field="--out")
    if not out.is_dir():
        return
    with output_lock(out, "--out directory"):     # only to say 'in use' now rather than later
        pass
    temps = set(stale_temporaries(out))
    entries = [p for p in out.rglob("*") if p not in temps and not p.is_dir()]
    if not entries:
        return
    if not overwrite:
        what = ("holds an incomplete earlier run" if (out / INCOMPLETE).exists()
                else f"is not empty ({len(entries)} files)")
        raise InputError(f"{what}; pass --overwrite to replace that run's outputs, or choose a new directory",
                         source=str(out), field="--out")
    foreign = _foreign_files(out)
    if foreign:
        raise InputError(f"holds files lcsim did not write (e.g. {foreign[0].relative_to(out)}); --overwrite "
                         "only replaces lcsim's own outputs: choose an empty or new directory",
                         source=str(out), field="--out")


def _prepare_out_dir(out: Path, overwrite: bool) -> None:
    """Under the lock: check again, then empty the directory (the previous run's set, stale temporaries)."""
    import shutil

    from lcsim_core.io import remove_stale_temporaries

    _check_out_dir_locked(out, overwrite)
    remove_stale_temporaries(out)
    for p in out.iterdir():
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink()


def _check_out_dir_locked(out: Path, overwrite: bool) -> None:
    from lcsim_core.errors import InputError
    from lcsim_core.io import stale_temporaries

    temps = set(stale_temporaries(out))
    entries = [p for p in out.rglob("*") if p not in temps and not p.is_dir()]
    if entries and not overwrite:
        raise InputError("is not empty (another run wrote into it meanwhile); pass --overwrite or choose a new "
                         "directory", source=str(out), field="--out")
    foreign = _foreign_files(out) if entries else []
    if foreign:
        raise InputError(f"holds files lcsim did not write (e.g. {foreign[0].relative_to(out)})",
                         source=str(out), field="--out")


class _Marker:
    """``INCOMPLETE.txt`` of an output set: written at the start, rewritten with the reason when the
    run stops early, removed when the set is complete."""

    def __init__(self, out: Path):
        self.path = out / INCOMPLETE
        self.done = False
        self.interrupted: str | None = None    # set by the simulation when Ctrl-C stopped it

    def write(self, text: str) -> None:
        from lcsim_core.io import atomic_path

        with contextlib.suppress(OSError):     # a full disk must not hide the original error
            with atomic_path(self.path) as tmp:
                tmp.write_text(text + "\n")

    def complete(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        self.done = True


@contextlib.contextmanager
def _incomplete_marker(out: Path):
    import datetime
    import os

    m = _Marker(out)
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    m.write(f"lcsim night: this output set is INCOMPLETE: a run (pid {os.getpid()}) started writing it at "
            f"{started} and has not finished (if no run is going on, it was killed): do not use these files as a "
            "complete night")
    try:
        yield m
    except KeyboardInterrupt:
        m.write(f"lcsim night: this output set is INCOMPLETE: the run started at {started} was interrupted "
                "(Ctrl-C); the files present are complete, but objects after the interruption are missing")
        raise
    except BaseException as exc:
        m.write(f"lcsim night: this output set is INCOMPLETE: the run started at {started} failed: "
                f"{type(exc).__name__}: {exc}")
        raise
    else:
        if m.interrupted:
            m.write(f"lcsim night: this output set is INCOMPLETE: the run started at {started} was interrupted "
                    f"(Ctrl-C) {m.interrupted}")
        else:
            m.complete()


def _report_plan(args, plan, paths, summary, snr_fn, station) -> int:
    """Print the plan's summary (or its warnings) and what was written."""
    if summary is not None:
        print(summary)
        print()
    else:  # the summary shows the warnings; without it they go to stderr
        for w in plan.warnings:
            print(f"lcsim night: warning: {w}", file=sys.stderr)
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    if snr_fn is not None:
        print(f"SNR constraint: a Lambertian sphere of albedo-area {args.snr_albedo_area:g} m^2 against the sky at the "
              f"line of sight, limit {station.constraints.snr_limit:g} (--snr-albedo-area, --no-snr)")
    return 0


class _bar:
    """Progress events (:mod:`lcsim_core.progress`) -> a tqdm bar on stderr, one per item (a window, the
    planning run); tqdm lives only in the command line. A context manager that closes the last bar."""

    def __init__(self, quiet: bool, desc: str = "", unit: str = "it"):
        self.quiet, self.desc, self.unit, self.bar, self.key = quiet, desc, unit, None, None

    def __call__(self, ev) -> None:
        from tqdm import tqdm

        key = (ev.stage, ev.message)
        if self.bar is None or key != self.key:
            self.close()
            self.key = key
            self.bar = tqdm(total=ev.total, unit=self.unit, leave=False, disable=self.quiet or None,
                            desc=(ev.message or self.desc)[:40])
        self.bar.update(ev.done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _simulate(args, plan, catalog, station, marker, plots=None) -> int:
    """Simulate the plan's windows (or --target); print what was written; 130 on Ctrl-C."""
    from pathlib import Path

    import numpy as np

    from lcsim_core import night
    from lcsim_core.progress import Interrupted
    from lcsim_core.time import quiet_eop

    seed = int(np.random.SeedSequence().entropy % 2 ** 32) if args.seed is None else args.seed
    out = Path(args.out) / "lightcurves"
    print(f"simulating (seed {seed}; --seed {seed} repeats it) ...")
    result = None
    try:
        with quiet_eop(), _bar(args.quiet, unit="exp") as bar:
            result = night.simulate_night(plan, station, catalog=catalog, targets=args.target, model=args.model,
                                          brdf=args.brdf, attitude=args.attitude, frames=args.frames,
                                          rng=np.random.default_rng(seed), seed=seed, progress=bar, out_dir=out,
                                          max_objects=args.max_objects or None,
                                          max_exposures=args.max_exposures or None,
                                          fidelity=getattr(args, "fidelity", None), plots=plots)
    except Interrupted as exc:
        if exc.cause == "error":        # an error mid-run: the finished objects are kept; report the error
            print(exc.result.summary(), file=sys.stderr)
            raise exc.error from None
        result = exc.result
    if result.interrupted:
        kept = result.objects
        print(result.summary())
        files = [str(p) for o in kept for k, p in o.paths.items() if k != "frames"]
        marker.interrupted = (f"after {len(kept)} finished object(s); the unfinished object's files were removed")
        print(f"lcsim night: interrupted; kept {len(kept)} finished object(s)"
              + (": " + ", ".join(files) if files else "") + "; nothing partial was written; the set is marked "
              f"incomplete in {marker.path}", file=sys.stderr)
        return 130
    print(result.summary())
    if not result.objects:
        print("no object to simulate (no observable window); nothing written")
        return 0
    n_frames = sum(len(o.paths.get("frames", [])) for o in result.objects)
    print(f"wrote {len(result.objects)} light curve(s) (.ecsv + .png) and simulation.ecsv"
          + (f", {n_frames} FITS frame(s) in {out / 'frames'}" if n_frames else "") + f" in {out}")
    return 0
