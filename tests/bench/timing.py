"""Timing helper shared by the benchmarks."""
from __future__ import annotations

import time


def best_of(fn, repeat: int = 3):
    """(min wall s, min process CPU s, last result) over ``repeat`` calls of ``fn``.

    On a shared, loaded machine the CPU time is the steadier figure.
    """
    best = cpu = float("inf")
    out = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return best, cpu, out
