"""Compare two ``lcsim night`` output directories number by number (issue 9 acceptance).

    python tests/bench/compare_night.py BASE_DIR NEW_DIR [--rtol 1e-12] [--floor 1e-12]

Every ECSV file of BASE_DIR (``windows.ecsv``, ``objects.ecsv``, ``lightcurves/*.ecsv``) must exist in
NEW_DIR with every one of its columns; numeric columns must agree element by element within
``rtol * |base|`` or ``floor * max|base column|`` (the absolute floor for values near zero), with NaN
in the same places; time columns to 1 ns; text and boolean columns exactly. Columns only in NEW_DIR
are listed as added (with their shape). Exit status 0 when everything agrees, 1 otherwise.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from astropy.table import Table
from astropy.time import Time


def _values(col):
    if isinstance(col, Time):
        return col
    return np.asarray(getattr(col, "value", col))


def compare_column(name: str, a, b, rtol: float, floor: float) -> str | None:
    """None when the columns agree, else a one-line reason."""
    if isinstance(a, Time) or isinstance(b, Time):
        if not (isinstance(a, Time) and isinstance(b, Time)):
            return f"{name}: time column in one file only"
        if a.shape != b.shape:
            return f"{name}: shape {b.shape} != {a.shape}"
        d = np.abs((b - a).to_value("s"))
        return None if np.all(d <= 1e-9) else f"{name}: times differ by up to {np.nanmax(d):.3g} s"
    va, vb = _values(a), _values(b)
    if va.shape != vb.shape:
        return f"{name}: shape {vb.shape} != {va.shape}"
    if va.dtype.kind in "fiu" and vb.dtype.kind in "fiu":
        fa, fb = va.astype(np.float64), vb.astype(np.float64)
        na, nb = np.isnan(fa), np.isnan(fb)
        if np.any(na != nb):
            return f"{name}: NaN in different places ({int(np.sum(na != nb))} elements)"
        ok = ~na
        if not ok.any():
            return None
        big = float(np.max(np.abs(fa[ok])))
        tol = np.maximum(rtol * np.abs(fa[ok]), floor * big)
        d = np.abs(fb[ok] - fa[ok])
        if np.all(d <= tol):
            return None
        k = int(np.argmax(d - tol))
        return f"{name}: {int(np.sum(d > tol))} values differ, worst {fb[ok][k]!r} vs {fa[ok][k]!r}"
    if va.dtype.kind == "O" or vb.dtype.kind == "O" or va.dtype.kind != vb.dtype.kind:
        same = [str(x) == str(y) for x, y in zip(va.ravel(), vb.ravel())]
        return None if all(same) else f"{name}: {same.count(False)} text values differ"
    return None if np.array_equal(va, vb) else f"{name}: values differ"


def compare_dirs(base: Path, new: Path, rtol: float = 1e-12, floor: float = 1e-12) -> tuple[list, list, int]:
    """(problems, added-column lines, number of values compared)."""
    problems, added, n_values = [], [], 0
    files = sorted(p.relative_to(base) for p in base.rglob("*.ecsv"))
    if not files:
        problems.append(f"no ECSV files under {base}")
    for rel in files:
        pb = new / rel
        if not pb.exists():
            problems.append(f"{rel}: missing in {new}")
            continue
        ta, tb = Table.read(base / rel, format="ascii.ecsv"), Table.read(pb, format="ascii.ecsv")
        if len(ta) != len(tb):
            problems.append(f"{rel}: {len(tb)} rows, base has {len(ta)}")
            continue
        for c in ta.colnames:
            if c not in tb.colnames:
                problems.append(f"{rel}: column {c!r} missing")
                continue
            why = compare_column(c, ta[c], tb[c], rtol, floor)
            n_values += int(np.size(_values(ta[c]))) if not isinstance(ta[c], Time) else len(ta)
            if why:
                problems.append(f"{rel}: {why}")
        extra = [c for c in tb.colnames if c not in ta.colnames]
        if extra:
            added.append(f"{rel}: + " + ", ".join(f"{c}{tuple(np.shape(tb[c])[1:]) or ''}" for c in extra))
    return problems, added, n_values


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("base", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--rtol", type=float, default=1e-12)
    ap.add_argument("--floor", type=float, default=1e-12)
    a = ap.parse_args(argv)
    problems, added, n = compare_dirs(a.base, a.new, a.rtol, a.floor)
    for line in added:
        print("added", line)
    for line in problems:
        print("DIFF ", line)
    print(f"{n} values compared (rtol {a.rtol:g}, floor {a.floor:g} of each column's max): "
          + ("all equal" if not problems else f"{len(problems)} problem(s)"))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
