"""Shape error against a truth mesh, and the re-simulated light-curve residual.

- IoU: volumetric intersection over union after scaling the estimate to the truth's
  volume and moving both centroids to the origin (the orientation is known). Volumes of
  the intersection are exact mesh booleans (trimesh with the manifold3d engine), not
  voxels.
- Hausdorff: the symmetric Hausdorff distance between the two surfaces (same alignment),
  from dense surface samples of each (``n_samples`` per mesh, plus the vertices) matched
  with scipy cKDTree, relative to the truth's size (its diameter, 2 × the largest
  vertex distance from its centroid). The sampled distance under-estimates the true one
  by at most about the sample spacing.
- Residual: RMS(Î_model − Î) / mean(Î) of the model re-simulated on the same geometry
  (convex engine ``G a`` for a convex model, the shadowed engine otherwise).
"""
from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

__all__ = ["aligned", "iou", "hausdorff", "diameter", "simulate", "residual_rms"]


def _centred(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    m = mesh.copy()
    m.apply_translation(-m.center_mass)
    return m


def aligned(estimate: trimesh.Trimesh, truth: trimesh.Trimesh) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """Copies: the truth centred on its centroid, the estimate centred and scaled to the truth's volume."""
    t = _centred(truth)
    e = _centred(estimate)
    e.apply_scale((abs(t.volume) / abs(e.volume)) ** (1.0 / 3.0))
    return e, t


def iou(estimate: trimesh.Trimesh, truth: trimesh.Trimesh, align: bool = True) -> float:
    """Volumetric IoU (exact boolean intersection, manifold3d)."""
    e, t = aligned(estimate, truth) if align else (estimate, truth)
    inter = trimesh.boolean.intersection([e, t], engine="manifold")
    vi = abs(inter.volume) if len(inter.faces) else 0.0
    return float(vi / (abs(e.volume) + abs(t.volume) - vi))


def diameter(mesh: trimesh.Trimesh) -> float:
    c = mesh.center_mass
    return 2.0 * float(np.linalg.norm(mesh.vertices - c, axis=1).max())


def hausdorff(estimate: trimesh.Trimesh, truth: trimesh.Trimesh, n_samples: int = 20000, align: bool = True,
              seed: int = 0) -> float:
    """Symmetric Hausdorff distance between the surfaces, relative to the truth's diameter."""
    e, t = aligned(estimate, truth) if align else (estimate, truth)
    rng = np.random.default_rng(seed)
    pe = np.vstack([trimesh.sample.sample_surface(e, n_samples, seed=rng)[0], e.vertices])
    pt = np.vstack([trimesh.sample.sample_surface(t, n_samples, seed=rng)[0], t.vertices])
    d1 = cKDTree(pt).query(pe)[0].max()
    d2 = cKDTree(pe).query(pt)[0].max()
    return float(max(d1, d2) / diameter(t))


def simulate(mesh: trimesh.Trimesh, sun_body, obs_body, brdf, engine: str = "auto", resolution=None) -> np.ndarray:
    """Î of ``mesh`` with one BRDF: the convex facet sum if convex (or engine="convex"), else shadowed."""
    if engine == "convex" or (engine == "auto" and mesh.is_convex):
        from lcsim_core.brdf import reflectance_matrix
        return reflectance_matrix(mesh.face_normals, sun_body, obs_body, brdf) @ mesh.area_faces
    from lcsim_core.brdf import Material
    from lcsim_core.render import normalized_irradiance
    from lcsim_core.shape import Shape
    mat = brdf if isinstance(brdf, Material) else Material("inversion", brdf)
    shape = Shape(mesh, [mat], name="inversion_model", repair=False)
    # only Î is wanted: no error estimate (the pixel method would render a second time for it)
    return normalized_irradiance(shape, sun_body, obs_body, engine="shadowed", resolution=resolution,
                                 estimate=None).Ihat


def residual_rms(model_ihat, ihat) -> float:
    """RMS(model − observed) / mean(observed)."""
    model_ihat, ihat = np.asarray(model_ihat), np.asarray(ihat)
    return float(np.sqrt(np.mean((model_ihat - ihat) ** 2)) / np.mean(ihat))
