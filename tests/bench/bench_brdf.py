"""Benchmark: BRDF evaluation for the convex engine, I_hat = G a with
G_ij = fr_ij (N_j.L_i)+ (N_j.O_i)+, on 10,000 times x 1,000 faces (10^7 pairs).

Phong C_d 0.7, C_s 0.3, n 5 (thesis Case 1).  Rows: the plain numpy expression of thesis
2.20 on whole (n, m) arrays ("naive": np.power, divide by N.L, multiply the cosines back),
``BRDF.fr`` (n, m), ``reflectance_matrix`` then ``G @ a``, and ``reflected_sum`` (G a in time
blocks, G never stored).  Error: max relative difference of I_hat to an independent
per-pair evaluation with explicit mirror vectors R on 2,000 sampled times (all faces).
Then every registered model through ``reflected_sum`` on the same problem.  Target
(issue 3): G a <= 0.2 s.

Usage: ``python tests/bench/bench_brdf.py`` (writes tests/bench/results/brdf.md).  The machine is
shared: wall and process-CPU times are best of 3; compare ratios within one run.
"""
from __future__ import annotations

import os
import sys
import tracemalloc
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from timing import best_of  # noqa: E402  (tests/bench is on sys.path when run)
from lcsim_core import brdf as B  # noqa: E402

N_T, N_F = 10_000, 1_000
CD, CS, NEXP = 0.7, 0.3, 5.0


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)



def _best_of(fn, repeat=3):
    return best_of(fn, repeat)


def _peak_mb(fn):
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def _naive(N, L, O, a):
    nl, no = L @ N.T, O @ N.T
    ro = 2 * nl * no - (L * O).sum(1)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        fr = CD / np.pi + CS * (NEXP + 2) / (2 * np.pi) * np.power(np.maximum(ro, 0), NEXP) / nl
        G = np.where((nl > 0) & (no > 0), fr * nl * no, 0.0)
    return G @ a


def _reference(N, L, O, a, idx):
    """Per-pair, explicit vectors: R_ij = 2 (N_j.L_i) N_j - L_i (independent of the identities)."""
    out = np.empty(idx.size)
    for k, i in enumerate(idx):
        nl = N @ L[i]
        no = N @ O[i]
        R = 2 * nl[:, None] * N - L[i]
        spec = CS * (NEXP + 2) / (2 * np.pi) * np.maximum(R @ O[i], 0) ** NEXP
        g = np.where((nl > 0) & (no > 0), (CD / np.pi) * nl * no + spec * no, 0.0)
        out[k] = g @ a
    return out


def main() -> None:
    rng = np.random.default_rng(7)
    N = _unit(rng.normal(size=(N_F, 3)))
    a = rng.uniform(0.001, 0.01, N_F)
    L = _unit(rng.normal(size=(N_T, 3)))
    O = _unit(rng.normal(size=(N_T, 3)))
    phong = B.Phong(C_d=CD, C_s=CS, n=NEXP)
    idx = rng.choice(N_T, 2000, replace=False)
    ref = _reference(N, L, O, a, idx)

    def err(I):
        return float(np.max(np.abs(I[idx] - ref)) / np.max(np.abs(ref)))

    rows = []
    cases = [
        ("naive numpy (thesis 2.20, whole arrays)", lambda: _naive(N, L, O, a)),
        ("fr (n,m) only, no cosines", lambda: phong.fr(N, L, O)),
        ("reflectance_matrix + G @ a", lambda: B.reflectance_matrix(N, L, O, phong) @ a),
        ("reflected_sum (G a, blocked)", lambda: B.reflected_sum(N, L, O, phong, a)),
    ]
    for label, fn in cases:
        wall, cpu, out = _best_of(fn)
        e = "" if out.ndim == 2 else f"{err(out):.1e}"
        rows.append((label, wall, cpu, e, _peak_mb(fn)))

    models = [
        B.Lambertian(C_d=0.5), B.Phong(C_d=CD, C_s=CS, n=8.9), B.PhongModified(C_d=0.5, C_s=0.4, n=10),
        B.BlinnPhong(C_d=0.5, C_s=0.5, n=30), B.Glossy(C_d=0.4, C_s=0.5, sigma=0.2),
        B.CookTorrance(C_d=0.3, C_s=0.4, roughness=0.3),
        B.CookTorrance(fresnel="full", C_d=0.3, C_s=0.04, roughness=0.3),
        B.OrenNayar(C_d=0.8, roughness=0.4), B.AshikhminShirley(C_d=0.5, C_s=0.3, n_u=40),
        B.AshikhminShirley(C_d=0.5, C_s=0.3, n_u=10, n_v=300), B.LambertMirror(C_d=0.3, C_s=0.6),
    ]
    mrows = []
    for b in models:
        wall, cpu, out = _best_of(lambda: B.reflected_sum(N, L, O, b, a), repeat=2)
        # consistency of the fused G with fr * cosines on a sample of times
        sub = idx[:200]
        gf = (b.fr(N, L[sub], O[sub]) * np.maximum(L[sub] @ N.T, 0) * np.maximum(O[sub] @ N.T, 0)) @ a
        mrows.append((repr(b), wall, cpu, float(np.max(np.abs(out[sub] - gf)) / np.max(np.abs(gf)))))

    load = os.getloadavg()[0]
    t_naive = rows[0][2]
    text = "\n".join([
        "# BRDF benchmark: convex-engine reflection sum I_hat = G a",
        "",
        f"{N_T:,} times x {N_F:,} faces (random unit normals, Sun and observer directions), Phong "
        f"C_d {CD} C_s {CS} n {NEXP:g}. Machine: {os.cpu_count()} CPUs, load average {load:.1f} "
        "(shared; compare ratios within this run). Target: G a <= 0.2 s.",
        "",
        "| path | wall s | CPU s | CPU vs naive | max rel. error of I_hat | peak traced MB |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
        *[f"| {l} | {w:.3f} | {c:.3f} | {c / t_naive:.2f}x | {e} | {m:.0f} |" for l, w, c, e, m in rows],
        "",
        "Error: against a per-pair evaluation with explicit mirror vectors on 2,000 sampled times.",
        "",
        "| model (reflected_sum, same problem) | wall s | CPU s | fused G vs fr x cosines, rel. |",
        "| --- | ---: | ---: | ---: |",
        *[f"| {l} | {w:.3f} | {c:.3f} | {e:.1e} |" for l, w, c, e in mrows],
    ])
    print(text)
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    (out / "brdf.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
