"""Benchmark: albedo-area estimators (seed 001) and the sail parameters A, B, C (seed 002), run time
against error.

- 2FM and SP on one simulated night of 3,000 points (lcsim_core.albedo.geo_scene, box bus 2 x 3 x 2.5 m
  albedo 0.25, a 20 m^2 Gaussian panel C_s 0.8 sigma 0.1 with SPO 7 deg, 2 % noise); error against the
  truth (2FM: the same weighted mean from the bus faces; SP: C_s A = 16 m^2). Targets <= 0.2 s.
- DM against a catalogue of >= 100,000 points (simulated objects of the four types); error: the aA
  ratio of two objects against the true ratio. Target <= 0.5 s (the first call also builds the
  four cKDTrees; both are listed).
- A, B, C for a 10k-facet box-wing (opposite-sense wings, grid 17: 10,404 facets) by the spin average
  of the facet torques, for several numbers of spin samples; error against 3,600 samples.
  Target <= 1 s.

Usage: ``python tests/bench/bench_albedo.py`` (writes tests/bench/results/albedo.md). The machine
is shared: times are best of 3 (wall and process CPU); compare ratios within one run.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from timing import best_of  # noqa: E402
from lcsim_core import albedo as A  # noqa: E402
from lcsim_core import srp  # noqa: E402


def main() -> None:
    lines = ["# Albedo-area and SRP sail-parameter benchmark", ""]
    load = os.getloadavg()[0]
    lines.append(f"Machine: {os.cpu_count()} CPUs, load average {load:.1f} (shared; compare ratios within this run).")
    lines.append("")
    sc = A.geo_scene(3000, sun_dec_deg=-2.0, obs_lat_deg=35.0, obs_dlon_deg=5.0)
    sat = A.geo_satellite(bus_dims_m=(2.0, 3.0, 2.5), bus_albedo=0.25, spo_deg=7.0)
    sig = A.simulate_signature(sc, sat, rng=np.random.default_rng(1), rel_noise=0.02)
    bus = sat.parts[0].shape
    rows = []
    for label, fn in (("2FM (glint exclusion by SP, default)", lambda: A.two_facet(sig)),
                      ("2FM (glint=None, clip on)", lambda: A.two_facet(sig, glint=None)),
                      ("SP (SPO search + LFM)", lambda: A.solar_panel(sig))):
        w, c, r = best_of(fn)
        if r.method == "2fm":
            truth = A.two_facet_truth(bus.normals, bus.areas, 0.25, sig, r.used)
            extra = ""
        else:
            truth = 16.0
            extra = f"SPO {r.spo_deg:+.3f} deg (truth +7)"
        rows.append(f"| {label} | 3,000 | {w:.3f} | {c:.3f} | {r.aA:.4g} +- {r.aA_err:.2g} | {truth:.4g} | "
                    f"{abs(r.aA / truth - 1):.2%} | {extra} |")
    lines += ["| method | points | wall s | CPU s | aA (m^2) | truth | rel. error | |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |"] + rows + [""]

    # DM against a 100k-point catalogue
    cat = A.synthetic_catalog(n_points=13000)
    sc2 = A.geo_scene(3000, sun_dec_deg=3.0, obs_lat_deg=35.0, obs_dlon_deg=5.0)
    s1 = A.simulate_signature(sc2, A.geo_satellite(bus_dims_m=(2.0, 2.0, 2.0), bus_albedo=0.2),
                              rng=np.random.default_rng(2), rel_noise=0.02)
    s2 = A.simulate_signature(sc2, A.geo_satellite(bus_dims_m=(3.0, 3.0, 3.0), bus_albedo=0.3),
                              rng=np.random.default_rng(3), rel_noise=0.02)
    cat._trees.clear()
    import time
    t0 = time.perf_counter()
    A.differential(s1, cat)
    first = time.perf_counter() - t0
    w, c, r1 = best_of(lambda: A.differential(s1, cat))
    r2 = A.differential(s2, cat)
    ratio = r2.aA / r1.aA
    lines += ["| DM | catalogue points | new points | wall s (trees built) | wall s | CPU s | aA ratio | true | error |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
              f"| type rule + N = 25 neighbours | {cat.size:,} | 3,000 | {first:.3f} | {w:.3f} | {c:.3f} | "
              f"{ratio:.4f} | 3.375 | {abs(ratio / 3.375 - 1):.2%} |", ""]

    # A, B, C for ~10k facets
    surf = srp.box_wing_surface((30.0, -30.0), grid=17)
    ref = srp.sail_parameters(surf, n_spin=3600)
    lines += [f"Sail parameters, box-wing (30, -30), {surf.n_faces:,} facets; reference 3,600 spin samples: "
              f"A = {ref.A:.6e}, B = {ref.B:.3e}, C = {ref.C:.6e} N m.", "",
              "| spin samples | wall s | CPU s | max rel. error of A, C |", "| ---: | ---: | ---: | ---: |"]
    for ns in (36, 90, 180, 360):
        w, c, p = best_of(lambda ns=ns: srp.sail_parameters(surf, n_spin=ns))
        err = max(abs(p.A / ref.A - 1), abs(p.C / ref.C - 1))
        lines.append(f"| {ns} | {w:.3f} | {c:.3f} | {err:.1e} |")
    w, c, _ = best_of(lambda: srp.sail_parameters_printed(surf))
    lines += ["", f"Printed eqs 38-40 over the same mesh (comparison only): {w * 1e3:.1f} ms.", ""]
    # (e): the box-wings' low-pass correlation against the simulated span (not a speed figure)
    lines += ["Box-wing spin-averaged curve vs facet light curve (Table 1 start, grid 4, moving average over 360 s,",
              "glints above 3 x the running median removed): Pearson correlation against the simulated span.", "",
              "| twist | 1,200 s | 1,800 s | 2,400 s | 3,600 s | 6,000 s |", "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for tw in ((10.0, 10.0), (30.0, -30.0)):
        s4 = srp.box_wing_surface(tw, grid=4)
        cs = [srp.simulate_table1(s4, srp.J_BOX_WING, d, rtol=1e-8, atol=1e-10).correlation
              for d in (1200, 1800, 2400, 3600, 6000)]
        lines.append(f"| ({tw[0]:g}, {tw[1]:g}) | " + " | ".join(f"{c:.3f}" for c in cs) + " |")
    lines.append("")
    text = "\n".join(lines) + "\n"
    out = HERE / "results" / "albedo.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
