"""The ``lcsim`` command line: argparse with one subcommand per module in :mod:`app.commands`.

Subcommand modules are found by name (``pkgutil``); when the first argument names one,
only that module is imported, otherwise all are (for ``--help``). A module that fails to
import is skipped with a one-line note. With no command (no arguments, or options only)
``lcsim`` runs ``lcsim night``.

Errors at the edge (:class:`lcsim_core.errors.LcsimError`, unreadable files) print one
line on stderr and exit with status 2; warnings print as one line each. Anything else (an
:class:`lcsim_core.errors.InternalError`, an unexpected exception) is a bug: one line saying so
and exit status 3, with the traceback when ``--debug`` is given anywhere on the line (or
``LCSIM_DEBUG=1``).
"""
from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
import traceback
import warnings

import app.commands as _commands

DEFAULT_COMMAND = "night"
EXIT_INPUT_ERROR = 2
#: Exit status of an internal error (a bug in lcsim, not the user's input).
EXIT_BUG = 3

DESCRIPTION = """\
lcsim: operations tool for optical satellite ground stations.

Plan which satellites a station can observe tonight, simulate what the telescope will
record, extract photometry, and drive the mount. Run a command with --help for details.
"""
EPILOG = """\
examples:
  lcsim                          plan the coming night at POGS with the bundled TLEs
  lcsim night --date 2024-06-17 --out results/night
  lcsim night --help             all options of the night planner
  lcsim albedo LC.ecsv --method sp   albedo-area of a GEO satellite (also: lcsim srp box_wing)
  lcsim night --debug ...        show the traceback of an internal error (a bug)
  lcsim invert LC.ecsv --out shape.obj   shape inversion from light curves
"""


def _command_modules() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(_commands.__path__) if not m.name.startswith("_"))


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``lcsim`` parser with the subcommands of ``app/commands`` (just ``only`` if given and present)."""
    parser = argparse.ArgumentParser(prog="lcsim", description=DESCRIPTION, epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    names = _command_modules()
    if only is not None and only in names:
        names = [only]
    for name in names:
        try:
            mod = importlib.import_module(f"app.commands.{name}")
        except ImportError as exc:
            print(f"lcsim: note: command module '{name}' is unavailable ({exc})", file=sys.stderr)
            continue
        mod.register(sub)
    return parser


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    text = str(message).splitlines()[0]
    text = text[len("lcsim: "):] if text.startswith("lcsim: ") else text
    print(f"lcsim: warning: {text}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    """Run ``lcsim`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    from lcsim_core.errors import LcsimError

    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get("LCSIM_DEBUG", "") not in ("", "0")
    argv = [a for a in argv if a != "--debug"]
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv = [DEFAULT_COMMAND] + argv   # options without a command are the night planner's
    first = argv[0].replace("-", "_")
    parser = build_parser(only=None if argv[0].startswith("-") else first)
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return EXIT_INPUT_ERROR
    previous = warnings.showwarning
    warnings.showwarning = _one_line_warning
    try:
        return int(args.func(args) or 0)
    except (LcsimError, OSError) as exc:
        print(f"lcsim {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT_ERROR
    except KeyboardInterrupt:
        print(f"lcsim {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - InternalError or unexpected: a bug, never reported as bad input
        if debug:
            traceback.print_exc()
        print(f"lcsim {args.command}: internal error (a bug in lcsim, please report it): "
              f"{type(exc).__name__}: {exc}" + ("" if debug else " (rerun with --debug for the traceback)"),
              file=sys.stderr)
        return EXIT_BUG
    finally:
        warnings.showwarning = previous


if __name__ == "__main__":
    sys.exit(main())
