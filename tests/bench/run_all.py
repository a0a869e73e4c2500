"""Run every benchmark (tests/bench/bench_*.py) and gather their tables into RESULTS.md.

Each benchmark module has a ``main()`` that prints its run time against error
table and writes ``tests/bench/results/<topic>.md``. Each runs in its own Python
process, so its peak-memory figures (``ru_maxrss``) are its own, not those of the
benchmarks before it. Timings are wall-clock on the machine at hand; compare
ratios measured in one run, not absolute figures across machines.

Usage: ``make bench`` or ``python tests/bench/run_all.py [name ...]``.
"""
from __future__ import annotations

import platform
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    benches = sorted(HERE.glob("bench_*.py"))
    if argv:
        benches = [b for b in benches if any(a in b.stem for a in argv)]
    RESULTS.mkdir(exist_ok=True)
    failed = []
    for path in benches:
        print(f"\n=== {path.stem} ===", flush=True)
        t0 = time.perf_counter()
        # a broken benchmark must not hide the others' figures: note it and go on
        if subprocess.run([sys.executable, str(path)], cwd=HERE.parent.parent).returncode != 0:
            failed.append(path.stem)
        print(f"--- {path.stem}: {time.perf_counter() - t0:.1f} s", flush=True)
    _gather()
    if failed:
        print("benchmarks that failed: " + ", ".join(failed), file=sys.stderr)
    return 1 if failed else 0


#: RESULTS.md below this line is hand-written (issue notes, analyses, figures from one-off runs):
#: re-gathering replaces the tables above it and keeps everything from it on
NOTES_MARK = ("<!-- Hand-written sections below: tests/bench/run_all.py keeps them when it re-gathers "
              "the tables above from results/*.md. -->")


def _gather(results: Path = RESULTS, out: Path | None = None) -> None:
    """RESULTS.md = the tables of results/*.md, then the hand-written sections of the old file
    (from :data:`NOTES_MARK` on), written atomically."""
    import os
    out = HERE / "RESULTS.md" if out is None else out
    old = out.read_text() if out.is_file() else ""
    notes = old[old.index(NOTES_MARK):] if NOTES_MARK in old else NOTES_MARK + "\n"
    parts = [
        "# Benchmark results\n",
        "Run time against error, measured with `make bench`. Ratios are measured in one run on one "
        "machine; absolute times depend on the machine and its load.\n",
        f"Last gathered {datetime.now(timezone.utc):%Y-%m-%d %H:%M UTC} on {platform.machine()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}.\n",
    ]
    for md in sorted(results.glob("*.md")):
        parts.append(md.read_text().strip() + "\n")
    parts.append(notes)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text("\n".join(parts))
    os.replace(tmp, out)


if __name__ == "__main__":
    sys.exit(main())
