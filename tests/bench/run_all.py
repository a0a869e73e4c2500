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


def _gather() -> None:
    import os
    parts = [
        "# Benchmark results\n",
        "Run time against error, measured with `make bench`. Ratios are measured in one run on one "
        "machine; absolute times depend on the machine and its load.\n",
        f"Last gathered {datetime.now(timezone.utc):%Y-%m-%d %H:%M UTC} on {platform.machine()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}.\n",
    ]
    for md in sorted(RESULTS.glob("*.md")):
        parts.append(md.read_text().strip() + "\n")
    (HERE / "RESULTS.md").write_text("\n".join(parts))


if __name__ == "__main__":
    sys.exit(main())
