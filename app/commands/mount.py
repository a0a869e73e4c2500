"""``lcsim mount`` (status | goto | park | unpark | stop | track) and ``lcsim mount-sim``.

``lcsim mount`` drives a real (or simulated) LX200-compatible mount through
:class:`app.mount.Mount` with the station's serial settings and safety rules;
every exchange goes to this night's log file (``--log-dir``). ``lcsim
mount-sim`` starts the mount simulator on a pseudo-terminal and prints the
device path to give to ``--port``.

Every option is checked before the port is opened (one line naming the option).
An interruption (Ctrl-C) or an unexpected error while the driver is connected ends
with a stop attempt (``:Q#`` and zero rate offsets) and a line saying whether it got
through; the exit status is then 130 (interrupted) or 2.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

MOUNT_EPILOG = """\
examples:
  lcsim mount status --port /dev/ttyUSB0
  lcsim mount goto --port /dev/ttyUSB0 --ra 05:35:17 --dec=-05:23:28      (ICRS, J2000; note the =)
  lcsim mount goto --port /dev/ttyUSB0 --az 180 --el 45
  lcsim mount track --port /dev/ttyUSB0 --tle data/tle/celestrak-weather-2024-06-17.tle --object "GOES 16"
  lcsim mount park --port /dev/ttyUSB0
  lcsim mount unpark --port /dev/ttyUSB0

safety: targets below the station's horizon (mask included) or within the Sun exclusion cone
are refused, as is any motion while the Sun is up unless --override-sun is given (the override
lifts only that daylight rule, never the Sun cone); a refusal names the rule. Ctrl-C stops the
mount (:Q#) and says whether the stop got through. The log of every serial exchange is in --log-dir/mount-YYYY-MM-DD.log.
"""

SIM_EPILOG = """\
The simulator speaks the LX200 subset on the master side of a pseudo-terminal; open the
printed device with `lcsim mount ... --port DEVICE` from another shell. Ctrl-C stops it.
"""


def register(subparsers) -> None:
    """Add ``mount`` and ``mount-sim`` to an argparse ``subparsers``."""
    p = subparsers.add_parser("mount", help="drive the telescope mount (LX200 over a serial port)",
                              description="Drive an LX200-compatible mount with the station's safety rules.",
                              epilog=MOUNT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    acts = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--port", default=None, help="serial device or pyserial URL (default: the station's)")
    common.add_argument("--station", default="pogs", metavar="NAME|FILE", help="station preset or .toml")
    common.add_argument("--model", default=None, help="mount model (default: the station's; 'auto' asks the mount)")
    common.add_argument("--baudrate", type=_number(int), default=None, help="override the station's baud rate")
    common.add_argument("--timeout-s", type=_number(float), default=None, help="serial read timeout (s)")
    common.add_argument("--log-dir", default="logs", help="directory of the per-night log (default: logs)")
    common.add_argument("--override-sun", action="store_true", help="operator override: allow motion with the Sun up")
    acts.add_parser("status", parents=[common], help="position, state and tracking rate")
    g = acts.add_parser("goto", parents=[common], help="slew to RA/Dec or az/el")
    g.add_argument("--ra", help="right ascension HH:MM:SS (or decimal hours)")
    g.add_argument("--dec", help="declination sDD:MM:SS (or decimal degrees)")
    g.add_argument("--frame", choices=("icrs", "jnow"), default="icrs", help="frame of --ra/--dec (default icrs)")
    g.add_argument("--az", type=float, help="azimuth, degrees from North through East")
    g.add_argument("--el", type=float, help="elevation, degrees")
    g.add_argument("--no-wait", action="store_true", help="return once the slew has started")
    acts.add_parser("park", parents=[common], help="slew to the park position and stop")
    acts.add_parser("unpark", parents=[common], help="leave the park state (starts the sidereal drive)")
    acts.add_parser("stop", parents=[common], help="abort any slew (:Q#)")
    t = acts.add_parser("track", parents=[common], help="track a satellite from a TLE")
    t.add_argument("--tle", required=True, help="TLE file (2- or 3-line)")
    t.add_argument("--object", default=None, metavar="SATNUM|NAME", help="which object (needed if several)")
    t.add_argument("--duration-s", type=_number(float), default=600.0, help="how long to track (default 600)")
    t.add_argument("--fov-deg", type=_number(float), default=None, help="field of view (default: the station's camera)")
    t.add_argument("--mode", choices=("auto", "geo", "leapfrog", "rates"), default="auto")
    p.set_defaults(func=run_mount)

    s = subparsers.add_parser("mount-sim", help="start the mount simulator on a pseudo-terminal",
                              description="Start the LX200 mount simulator and print its device path.",
                              epilog=SIM_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("--station", default="pogs", metavar="NAME|FILE", help="station preset or .toml (site)")
    s.add_argument("--model", default="lcsim-sim", help="capability set to emulate (default lcsim-sim)")
    s.add_argument("--slew-rate-deg-s", type=_number(float), default=None, help="slew rate (default: the model's)")
    s.add_argument("--seconds", type=_number(float), default=None, help="stop after this many seconds (default: Ctrl-C)")
    s.set_defaults(func=run_sim)


class _Bad(str):
    """An option value that did not parse as a number: checked (one line) before the port opens."""


def _number(kind):
    def conv(text: str):
        try:
            return kind(text)
        except ValueError:
            return _Bad(text)
    conv.__name__ = kind.__name__
    return conv


def _angle(text: str, hours: bool) -> float:
    """RA (hours, [0, 24)) / Dec (degrees, [-90, 90]) from 'HH:MM:SS' / 'sDD:MM:SS' or a decimal
    number; radians. InputError (naming --ra/--dec) for anything else, e.g. minutes >= 60."""
    from lcsim_core.errors import InputError
    want = "HH:MM:SS with 0 <= HH < 24, or decimal hours" if hours else \
        "sDD:MM:SS with -90 <= sDD:MM:SS <= +90, or decimal degrees"

    def bad(why: str) -> InputError:
        return InputError(f"cannot use {text!r} ({why}): expected {want}", field="ra" if hours else "dec")

    try:
        parts = [float(x) for x in text.replace("h", ":").replace("m", ":").replace("s", "").split(":")]
    except ValueError:
        raise bad("not a number") from None
    if len(parts) > 3 or not all(math.isfinite(p) for p in parts):
        raise bad("not a number")
    if any(p != int(p) for p in parts[:-1]) or any(not 0.0 <= p < 60.0 for p in parts[1:]):
        raise bad("minutes and seconds must be in [0, 60), the fields before the last whole numbers")
    sign = -1.0 if text.strip().startswith("-") else 1.0
    val = sign * (abs(parts[0]) + sum(p / 60.0 ** (i + 1) for i, p in enumerate(parts[1:])))
    if not (0.0 <= val < 24.0 if hours else -90.0 <= val <= 90.0):
        raise bad("out of range")
    return math.radians(val * (15.0 if hours else 1.0))


def _mount(args):
    from app.mount import Mount, night_log
    from station_config import load_station

    st = load_station(args.station)
    if st.mount is None:
        from lcsim_core.errors import InputError
        raise InputError(f"station {st.name!r} has no [mount] section", source=st.source, field="mount")
    path = night_log(args.log_dir, st.lon_deg)
    m = Mount.from_station(st, port=args.port, model=args.model or st.mount.model)
    if args.baudrate:
        m.transport.baudrate = args.baudrate
    if args.timeout_s:
        m.transport.timeout_s = args.timeout_s
    print(f"log: {path}", file=sys.stderr)
    return st, m


def run_mount(args) -> int:
    """Handler of ``lcsim mount``."""
    from app.mount.errors import MountError, MountFault, MountRefused, SafetyError

    _check_options(args)
    target = _goto_target(args) if args.action == "goto" else None   # bad input: no port opened
    st, m = _mount(args)
    connected = False
    try:
        p = m.connect()
        connected = True
        if args.action == "status":
            print(p)
            print(f"model {m.caps.model}, tracking {m.tracking_mode}")
        elif args.action == "stop":
            m.stop()
            print(m.where_am_i())
        elif args.action == "park":
            print(m.park())
        elif args.action == "unpark":
            print(m.unpark(override_sun=args.override_sun, assume_parked=True))
        elif args.action == "goto":
            print(_goto(m, args, target))
        elif args.action == "track":
            return _track(st, m, args)
        return 0
    except KeyboardInterrupt:
        if connected or m.transport.is_open:
            print(f"lcsim mount {args.action}: interrupted: {_stop_quietly(m, 'interrupted (Ctrl-C)')}",
                  file=sys.stderr)
        raise
    except (SafetyError, MountRefused, MountFault) as e:   # refused: nothing moved; a FAULT tried the stop
        print(f"lcsim mount {args.action}: error: {e}", file=sys.stderr)
        return 2
    except MountError as e:
        tail = f"; {_stop_quietly(m, str(e))}" if connected else ""
        print(f"lcsim mount {args.action}: error: {e}{tail}", file=sys.stderr)
        return 2
    except Exception as e:
        if connected:
            print(f"lcsim mount {args.action}: {type(e).__name__}: {_stop_quietly(m, str(e))}", file=sys.stderr)
        raise
    finally:
        m.close()


def _stop_quietly(m, reason: str) -> str:
    """Emergency stop with a second Ctrl-C held off while it runs (main thread only)."""
    import signal
    import threading
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        return m.emergency_stop(reason)
    finally:
        if main:
            signal.signal(signal.SIGINT, old)


def _check_options(args) -> None:
    """One-line InputErrors, before any port is opened, for every option the driver would reject:
    an unknown --model, an empty --port, a non-positive or non-finite --baudrate, --timeout-s,
    --duration-s, --fov-deg, --slew-rate-deg-s, --seconds."""
    from app.mount.capabilities import capabilities
    from lcsim_core.errors import InputError
    model = getattr(args, "model", None)
    if model not in (None, "auto"):
        try:
            capabilities(model)
        except ValueError as exc:
            raise InputError(str(exc), field="model") from None
    if getattr(args, "port", None) is not None and not args.port.strip():
        raise InputError("--port '': expected a serial device path or pyserial URL", field="port")
    limits = {"baudrate": (1, 10_000_000), "timeout_s": (0, 3600), "duration_s": (0, 7 * 86400),
              "fov_deg": (0, 180), "slew_rate_deg_s": (0, 100), "seconds": (0, None)}
    for name, (lo, hi) in limits.items():
        v = getattr(args, name, None)
        if v is None:
            continue
        opt = "--" + name.replace("_", "-")
        if isinstance(v, _Bad) or not math.isfinite(v) or v <= lo or (hi is not None and v > hi):
            rng = f"in ({lo:g}, {hi:g}]" if hi is not None else f"> {lo:g}"
            raise InputError(f"{opt} {v}: expected a number {rng}", field=name)


def _goto_target(args):
    """The goto target from the options: ("altaz", az, el) or (frame, ra, dec), radians."""
    from lcsim_core.errors import InputError
    if args.az is not None or args.el is not None:
        if args.az is None or args.el is None or args.ra or args.dec:
            raise InputError("give either --az and --el, or --ra and --dec", field="goto")
        if not (math.isfinite(args.az) and math.isfinite(args.el)) or not -90.0 <= args.el <= 90.0:
            raise InputError(f"--az {args.az:g} --el {args.el:g}: expected a finite azimuth (degrees from "
                             f"North through East) and an elevation in [-90, 90] degrees", field="el")
        return "altaz", math.radians(args.az), math.radians(args.el)
    if not (args.ra and args.dec):
        raise InputError("give either --az and --el, or --ra and --dec", field="goto")
    return args.frame, _angle(args.ra, True), _angle(args.dec, False)


def _goto(m, args, target):
    kind, a, b = target
    if kind == "altaz":
        return m.goto_altaz(a, b, wait=not args.no_wait, override_sun=args.override_sun)
    return m.goto(a, b, frame=kind, wait=not args.no_wait, override_sun=args.override_sun)


def _track(st, m, args) -> int:
    from app.mount.tracking import SatelliteTracker, prediction_from_tle
    from lcsim_core.errors import InputError
    from lcsim_core.orbit import Catalog

    cat = Catalog.from_file(args.tle)
    if args.object is not None:
        key = int(args.object) if args.object.isdigit() else args.object
        cat = cat.select([key])
    elif len(cat.satnums) != 1:
        raise InputError(f"{args.tle} holds {len(cat.satnums)} objects; choose one with --object", field="object")
    fov = args.fov_deg or min(st.telescope.fov_deg)
    t0 = m.clock.now()
    _warn_element_age(cat, t0)
    pred = prediction_from_tle(cat, st.location, t0, t0 + args.duration_s + 120.0)

    def show(w):
        print(f"window {time.strftime('%H:%M:%S', time.gmtime(w.start))}-"
              f"{time.strftime('%H:%M:%S', time.gmtime(w.end))} UTC ({w.duration:.1f} s, {w.mode})", flush=True)

    rep = SatelliteTracker(m, pred, fov, on_window=show, override_sun=args.override_sun,
                           settle_s=getattr(st.mount, "settle_s", 2.0)).run(t0 + args.duration_s, mode=args.mode)
    print(f"{rep.mode}: {len(rep.windows)} windows, {rep.exposed_s:.0f} s in the field, {rep.gotos} gotos, "
          f"{len(rep.skipped)} aim points refused by the sky rules")
    if rep.stopped_by:
        print(f"lcsim mount track: stopped early: {rep.stopped_by}", file=sys.stderr)
    return 0


def _warn_element_age(cat, t_unix: float) -> None:
    """Warn (one line) when the object's newest elements are older than STALE_WARN_DAYS at t."""
    import warnings
    from astropy.time import Time

    from lcsim_core.plan import STALE_WARN_DAYS
    tles = cat.objects[0].tles
    jd = Time(t_unix, format="unix").utc.jd
    age = min(abs(jd - (x.epoch_jd + x.epoch_fr)) for x in tles)
    if age > STALE_WARN_DAYS:
        warnings.warn(f"the elements of {cat.names[0]} are "
                      f"{age:.0f} days old (more than {STALE_WARN_DAYS:g}): the predicted track may be off "
                      f"by degrees; fetch fresh elements")


def run_sim(args) -> int:
    """Handler of ``lcsim mount-sim``: run the simulator until Ctrl-C (or ``--seconds``)."""
    from app.mount.clock import SystemClock
    from app.mount.coords import Site
    from app.mount.simulator import MountSimulator
    from station_config import load_station

    _check_options(args)
    st = load_station(args.station)
    sim = MountSimulator(Site.from_station(st), SystemClock(), model=args.model,
                         slew_rate_deg_s=args.slew_rate_deg_s, trajectory_len=10_000)
    port = sim.start()
    print(port, flush=True)
    print(f"mount simulator ({sim.caps.model}) for {st.name} on {port}; Ctrl-C to stop", file=sys.stderr)
    try:
        t_end = None if args.seconds is None else time.monotonic() + args.seconds
        while t_end is None or time.monotonic() < t_end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        sim.stop()
    return 0
