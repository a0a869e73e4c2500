"""Fidelity from the noise: an exact engine only at the exposures the photometric noise asks for.

A night's concave model (the box-wing: bus and Sun-tracking panels) is brightest-first a sum of
facet terms: Î = Î_convex - D, with Î_convex the exact unshadowed facet sum
(:func:`lcsim_core.render.convex_irradiance`, microseconds per exposure) and D >= 0 the
*deficit* of the shadows and occlusions between parts, which only an exact (polygon clipping) or
rendering engine gives. Along a window the geometry changes slowly (GEO: 0.04 deg per 10 s
exposure), so D(t) is smooth between the instants where a shadow edge starts or stops crossing a
face. :func:`budget_irradiance` therefore

1. computes Î_convex at every exposure (exact);
2. runs the exact engine at *nodes* every ``stride`` consecutive exposures and at the midpoint of
   each pair of neighbouring nodes;
3. for each node interval, takes the midpoint's departure from the straight line through the two
   nodes, e = |D(mid) - (D(a) + D(b)) / 2|, as the error estimate of the piecewise-linear
   interpolant through (a, mid, b) on that interval: for a smooth D the interpolant on half the
   spacing errs about e / 4 (so e carries a factor ~4 of margin); for a kink (a shadow edge
   reaching a face edge) inside the interval, up to about 2 e;
4. accepts the interpolation where e <= ``fraction`` x the smallest photometric sigma of the
   exposures inside the interval (sigma from the formula SNR of the interpolated brightness,
   :func:`lcsim_core.observe.expected_snr`, no random draws), and otherwise runs the exact
   engine at every exposure of the interval.

So every exposure is either exact (the engine's own error) or interpolated with an estimated
error under the budget. What it cannot see: a shadow that starts and ends entirely between two
samples ``stride / 2`` exposures apart (at POGS 160 s; such an episode would
need the panels to sweep a shadow across a face and back within 160 s). Checked against running
the exact engine at every exposure in tests/test_budget.py and, for the default night, in
tests/bench/bench_night.py --fidelity (every light-curve point in units of its sigma).

Hand-written: no library offers noise-driven adaptive sampling of a light-curve engine; the
interpolation itself is numpy's ``interp``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["budget_irradiance", "BudgetResult", "DEFAULT_STRIDE", "consecutive_runs"]

#: exposures between two nodes of the exact engine (the midpoint halves it): 32 x 10 s at POGS. On the
#: default night 16, 32 and 64 all kept every point within 0.05 sigma of the full path; 32: 6 % exact
DEFAULT_STRIDE = 32


@dataclass
class BudgetResult:
    """What :func:`budget_irradiance` returns: Î (n,) m²; ``exact`` (n,) bool, True where the exact
    engine ran; ``estimate`` (n,) m², the estimated error of each Î (0 where exact: the engine's own,
    reported in ``engine_error``); ``budget`` (n,) m², ``fraction`` x sigma per exposure; counts and
    the reasons in ``stats``."""

    Ihat: np.ndarray
    exact: np.ndarray
    estimate: np.ndarray
    budget: np.ndarray
    engine: str
    engine_error: float
    stats: dict = field(default_factory=dict)

    def describe(self) -> str:
        """One line: what was decided and why."""
        s = self.stats
        n = len(self.Ihat)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(self.budget > 0, self.estimate / self.budget, 0.0)
        worst = float(np.max(ratio)) if n else 0.0
        return (f"{self.engine} engine at {int(self.exact.sum())} of {n} exposures (nodes every "
                f"{s['stride']} exposures and their midpoints: {s['nodes']}; intervals over budget, run "
                f"exposure by exposure: {s['refined_intervals']} of {s['intervals']}, {s['refined']} exposures); "
                f"{n - int(self.exact.sum())} interpolated (shadow deficit linear between exact exposures), "
                f"estimated error at most {worst * s['fraction']:.3f} sigma against the budget "
                f"{s['fraction']:g} sigma; engine's own relative error {self.engine_error:.1e}")


def consecutive_runs(index: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) positions in ``index`` of each run of consecutive integers (exposures next to
    each other in time: interpolation never bridges a gap)."""
    index = np.asarray(index)
    if index.size == 0:
        return []
    cut = np.flatnonzero(np.diff(index) != 1)
    starts = np.concatenate([[0], cut + 1])
    stops = np.concatenate([cut, [index.size - 1]])
    return list(zip(starts.tolist(), stops.tolist()))


def budget_irradiance(obj, sun_body, obs_body, sigma_of, exact_fn, *, fraction: float = 0.1,
                      runs: list[tuple[int, int]] | None = None, stride: int = DEFAULT_STRIDE) -> BudgetResult:
    """Î of ``obj`` at body-frame unit vectors ``sun_body``, ``obs_body`` (n, 3), the exact engine run
    only where the noise asks for it (module docstring).

    ``sigma_of(ihat) -> (n,)``: the photometric sigma of each exposure in Î units (m²) for a
    brightness ``ihat`` (n,); ``exact_fn(sun_b, obs_b) -> LightCurveResult``: the exact engine (e.g.
    ``lambda L, O: render.normalized_irradiance(obj, L, O, engine="clip")``); ``fraction``: the
    budget, a fraction of sigma; ``runs``: (first, last) of each stretch of consecutive exposures
    (default: all n consecutive); ``stride``: exposures between nodes (>= 2).
    """
    from .errors import InputError
    from .render import convex_irradiance

    L = np.asarray(sun_body, dtype=np.float64)
    O = np.asarray(obs_body, dtype=np.float64)
    n = len(L)
    stride = int(stride)
    if stride < 2:
        raise InputError(f"stride must be >= 2, got {stride}", field="stride")
    if not (np.isfinite(fraction) and fraction > 0):
        raise InputError(f"fraction must be a positive fraction of sigma, got {fraction!r}", field="fraction")
    runs = [(0, n - 1)] if runs is None else runs
    if n == 0:
        z = np.zeros(0)
        return BudgetResult(z, np.zeros(0, bool), z, z, "none", 0.0,
                            {"stride": stride, "nodes": 0, "intervals": 0, "refined_intervals": 0, "refined": 0,
                             "fraction": fraction})
    base = convex_irradiance(obj, L, O)
    exact = np.zeros(n, bool)
    intervals = []                                   # (a, mid, b) positions
    for a0, b0 in runs:
        if b0 - a0 < 2:
            exact[a0:b0 + 1] = True
            continue
        pts = list(range(a0, b0 + 1, stride))
        if pts[-1] != b0:
            pts.append(b0)
        for a, b in zip(pts[:-1], pts[1:]):
            exact[a] = exact[b] = True
            if b - a >= 2:
                m = (a + b) // 2
                exact[m] = True
                if b - a > 2:
                    intervals.append((a, m, b))
    D = np.zeros(n)
    first = np.flatnonzero(exact)
    res = exact_fn(L[first], O[first])
    D[first] = base[first] - res.Ihat
    engine, engine_err = res.engine, float(res.expected_rel_error)
    n_nodes = int(first.size)
    # interpolated deficit and its estimate per interval
    est = np.zeros(n)
    e_int = np.zeros(len(intervals))
    for k, (a, m, b) in enumerate(intervals):
        e_int[k] = abs(D[m] - (D[a] + (D[b] - D[a]) * (m - a) / (b - a)))      # midpoint off the chord
        xs = np.arange(a + 1, b)
        D[xs] = np.interp(xs, [a, m, b], [D[a], D[m], D[b]])
        inner = xs[xs != m]
        est[inner] = e_int[k]
    ihat = base - D
    budget = fraction * np.asarray(sigma_of(np.maximum(ihat, 0.0)), dtype=np.float64)
    redo = []
    for k, (a, m, b) in enumerate(intervals):
        if e_int[k] > np.min(budget[a + 1:b]):
            redo.extend(x for x in range(a + 1, b) if x != m)
    refined = 0
    if redo:
        redo = np.asarray(redo)
        r2 = exact_fn(L[redo], O[redo])
        ihat[redo] = r2.Ihat
        est[redo] = 0.0
        exact[redo] = True
        refined = int(redo.size)
        engine_err = max(engine_err, float(r2.expected_rel_error))
        budget = fraction * np.asarray(sigma_of(np.maximum(ihat, 0.0)), dtype=np.float64)
    refined_intervals = sum(1 for a, m, b in intervals if exact[a + 1:b].all())
    stats = {"stride": stride, "nodes": n_nodes, "intervals": len(intervals), "refined_intervals": refined_intervals,
             "refined": refined, "fraction": float(fraction)}
    return BudgetResult(ihat, exact, est, budget, engine, engine_err, stats)
