"""Probe (not part of `make bench`): Fig 2.47's 'the merged EGI gives the most accurate shape' on the
Table 2.6 geometry, noiseless, thesis Phong, closure by the mean correction: the pipeline's merged EGI,
the resampled (unmerged) one, and the merged normals with their areas re-fitted by NNLS (a re-optimisation
after merging, now the pipeline default: refit="auto"). Prints IoU and re-simulated residual per shape.
Run: ``python tests/bench/probe_merge_refit.py``."""
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent.parent))

import bench_inversion as b  # noqa: E402
from lcsim_core.inversion import egi as E, metrics, reconstruct as RC, resample as R  # noqa: E402
from lcsim_core.inversion.pipeline import invert  # noqa: E402
from lcsim_core.models import load_model  # noqa: E402


def _score(mesh, s, d, brdf):
    sim = metrics.simulate(mesh, d.sun_body, d.obs_body, brdf, "convex")
    return metrics.iou(mesh, s.mesh), metrics.residual_rms(sim, d.ihat)


def main():
    geo = b.geometry()
    brdf = b.THESIS_BRDF()
    print("| shape | merged (pipeline) IoU / residual | resampled | merged + NNLS re-fit (faces) |")
    print("| --- | --- | --- | --- |")
    for name in ("cube", "icosahedron", "cylinder", "gem"):
        s = load_model(name).with_materials([b.THESIS])
        d = b.noiseless(geo, s)
        r = invert(d, brdf, truth=s.mesh, observability_rank=False, closure="mean")
        mesh_r, _ = RC.reconstruct(R.close_mean(r.egi_resampled.nonzero()))
        em = r.egi_merged.nonzero()
        refit = E.fit_egi(E.design_matrix(em.normals, d, brdf), d.ihat, em.normals).nonzero()
        mesh_f, _ = RC.reconstruct(R.close_mean(refit))
        (ir, rr), (iff, rf) = _score(mesh_r, s, d, brdf), _score(mesh_f, s, d, brdf)
        print(f"| {name} | {r.iou:.4f} / {r.residual_rms:.2%} | {ir:.4f} / {rr:.2%} | {iff:.4f} / {rf:.2%} "
              f"({len(refit.areas)}) |", flush=True)


if __name__ == "__main__":
    main()
