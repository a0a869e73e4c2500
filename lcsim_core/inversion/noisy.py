"""Noisy, multi-night inversion (thesis 2.7.3): per-face uncertainty, spherical weights, SDF merge.

- Uncertainty (2.133-2.139): H_ij = a_j G_ij; data quantity u_quant,j = 1 − minmax(Σ_i H_ij);
  data quality from the residual of the WHOLE model, |Σ_k G_ik a_k − Î_i| (ERRATA 2.137; the
  printed G_ij a_j is one face only): δ_j = Σ_i |r_i| H_ij (the printed extra factor a_j is
  dropped: H already carries the area), u_qual,j = minmax(δ_j); u_j = (u_qual,j + u_quant,j)/2.
- Spherical weights (2.140 with ERRATA): a query point takes the weight of the NEAREST reference
  point on the unit sphere (scipy cKDTree; the printed w_q = min distance is the distance, not
  the weight). Reference points: the directions of the face centroids from the shape's
  centroid, weight w_j = 1 − u_j, floored at ``w_min`` > 0 (2.132 needs w > 0 everywhere).
- SDF merge (Alg. 3 generalised, 2.132): at each grid point a weighted location statistic of
  the candidates' SDF values with the weights w_i(x) normalised to sum to 1 there (Alg. 3
  requires Σ w = 1), zero level set by marching cubes (scikit-image). ``statistic="mean"`` is
  Alg. 3 as printed, Σ_i w_i(x) SDF_i(x) / Σ_i w_i(x). The default is the weighted
  interquartile ("midmean") L-estimator: the candidates are sorted by SDF value at each point
  and only the weight inside the middle half (cumulative weight 0.25-0.75) is averaged;
  ``"median"`` keeps only the weighted median. Why not the plain mean: with noisy nights a few
  candidates go wrong where the data hardly constrain them (the cylinder's unlit +z cap comes
  out as a 3-5 % roof on 4 of 16 nights, tests/bench section G), and the face weights of
  2.133-2.139 cannot flag that across nights: their min-max scaling is per shape, so every
  night gives its least-seen face u_quant = 1 and a face that reflects nothing has no "false
  counts" (u_qual = 0): the cap gets w = 0.5 on every night. The mean then carries the roofs
  into the merge (16-night merge below the median night); the midmean drops them point by
  point and still averages the rest. Each SDF is sampled on a regular grid: for a convex
  candidate max_i(n_i·x − h_i) (exact inside, the nearest face plane's distance outside; its
  zero set is the polytope exactly, so marching cubes on 64³ reproduces a night's IoU to
  about 1e-4); otherwise the Euclidean distance transform (scipy.ndimage) of the solid
  voxelised by trimesh's containment test, good to about half a voxel.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from lcsim_core.brdf import reflectance_matrix
from lcsim_core.errors import InputError
from lcsim_core.inversion import metrics
from lcsim_core.progress import Task

__all__ = ["face_uncertainty", "sphere_weights", "sdf_on_grid", "sdf_merge", "weighted_trimmed_mean",
           "merge_grid", "MultiNightResult", "invert_nights"]


def _minmax(x, atol: float = 0.0):
    x = np.asarray(x, dtype=np.float64)
    span = x.max() - x.min()
    return np.zeros_like(x) if span <= atol else (x - x.min()) / span


def face_uncertainty(mesh: trimesh.Trimesh, data, brdf, model_ihat=None) -> dict:
    """{"u", "u_quant", "u_qual"} per face of ``mesh`` for the light curve ``data`` (2.133-2.139)."""
    G = reflectance_matrix(mesh.face_normals, data.sun_body, data.obs_body, brdf)
    a = mesh.area_faces
    H = G * a[None, :]
    quantity = H.sum(axis=0)
    u_quant = 1.0 - _minmax(quantity)
    model = H.sum(axis=1) if model_ihat is None else np.asarray(model_ihat)
    r = np.abs(model - data.ihat)
    # a residual at rounding level (a noiseless fit) is no information: the quality term is 0
    u_qual = _minmax(r @ H, atol=1e-9 * float(np.abs(data.ihat) @ H.max(axis=1)))
    return {"u": 0.5 * u_qual + 0.5 * u_quant, "u_quant": u_quant, "u_qual": u_qual}


def sphere_weights(ref_dirs, ref_weights, query_dirs) -> np.ndarray:
    """The weight of the nearest reference direction for each query direction (ERRATA 2.140)."""
    ref = np.asarray(ref_dirs, dtype=np.float64)
    ref = ref / np.linalg.norm(ref, axis=1)[:, None]
    q = np.asarray(query_dirs, dtype=np.float64)
    nq = np.linalg.norm(q, axis=1)
    q = np.where(nq[:, None] > 0, q / np.where(nq > 0, nq, 1.0)[:, None], ref[:1])
    idx = cKDTree(ref).query(q)[1]
    return np.asarray(ref_weights, dtype=np.float64)[idx]


def _planes(mesh: trimesh.Trimesh):
    """The distinct face planes n·x = h of a convex mesh (its triangles share planes: 2-4 per face)."""
    n = mesh.face_normals
    h = np.einsum("ij,ij->i", n, mesh.triangles_center)
    scale = max(float(np.abs(mesh.vertices).max()), 1e-300)
    key = np.round(np.column_stack([n, h / scale]) * 1e9).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return n[first], h[first]


def _inside(mesh: trimesh.Trimesh, X: np.ndarray) -> np.ndarray:
    if mesh.is_convex:
        n, h = _planes(mesh)
        out = np.zeros(len(X), dtype=bool)
        for s in range(0, len(X), 65536):
            out[s:s + 65536] = np.all(X[s:s + 65536] @ n.T <= h[None, :], axis=1)
        return out
    return mesh.contains(X)


def sdf_on_grid(mesh: trimesh.Trimesh, axes) -> np.ndarray:
    """Signed distance (negative inside, m) of ``mesh`` on the grid ``axes`` = (x, y, z) 1-D arrays.

    Convex mesh: max_i (n_i·x − h_i), exact inside and on the surface, the distance to the
    nearest face plane outside (a lower bound near edges and corners). Otherwise the Euclidean
    distance transform of the voxelised solid (about half a voxel)."""
    if mesh.is_convex:
        # one term per distinct face plane, and n·x on the grid separable: n_x x_i + n_y y_j + n_z z_k,
        # no (points × planes) product
        n, h = _planes(mesh)
        ax, ay, az = (np.asarray(a, dtype=np.float64) for a in axes)
        out = np.full((len(ax), len(ay), len(az)), -np.inf)
        for (nx, ny, nz), hh in zip(n, h):
            np.maximum(out, (ax[:, None, None] * nx + ay[None, :, None] * ny) + (az[None, None, :] * nz - hh), out=out)
        return out
    X = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    inside = _inside(mesh, X).reshape(len(axes[0]), len(axes[1]), len(axes[2]))
    sp = [float(a[1] - a[0]) for a in axes]
    d_out = ndimage.distance_transform_edt(~inside, sampling=sp)
    d_in = ndimage.distance_transform_edt(inside, sampling=sp)
    # half-voxel offset so the zero level sits on the boundary between the voxels
    return np.where(inside, -(d_in - 0.5 * sp[0]), d_out - 0.5 * sp[0])


def _trim_fraction(statistic) -> float:
    if statistic == "mean":
        return 0.0
    if statistic == "midmean":
        return 0.25
    if statistic == "median":
        return 0.5
    try:
        t = float(statistic)
    except (TypeError, ValueError):
        t = -1.0
    if not 0.0 <= t <= 0.5:
        raise InputError(f"merge statistic {statistic!r}; expected 'midmean', 'mean', 'median' or a trim "
                         "fraction in [0, 0.5]", field="statistic")
    return t


def weighted_trimmed_mean(values, weights, trim: float) -> np.ndarray:
    """Row-wise weighted trimmed mean of ``values`` (p, n) with ``weights`` (p, n) > 0.

    Each row's values are sorted and each value owns the interval of cumulative (normalised)
    weight it spans; only the part of that interval inside [trim, 1 − trim] counts. ``trim``
    0: the weighted mean; 0.25: the weighted interquartile mean; 0.5: the weighted median
    (the value whose interval holds 0.5, the lower one on a tie)."""
    v = np.asarray(values, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if trim <= 0.0:
        return (w * v).sum(axis=1) / w.sum(axis=1)
    order = np.argsort(v, axis=1)
    vs = np.take_along_axis(v, order, axis=1)
    ws = np.take_along_axis(w, order, axis=1)
    ws = ws / ws.sum(axis=1, keepdims=True)
    hi = np.cumsum(ws, axis=1)
    lo = hi - ws
    if trim >= 0.5:
        i = np.argmax(hi >= 0.5 - 1e-12, axis=1)
        return vs[np.arange(len(vs)), i]
    part = np.clip(np.minimum(hi, 1.0 - trim) - np.maximum(lo, trim), 0.0, None)
    return (part * vs).sum(axis=1) / part.sum(axis=1)


def merge_grid(meshes, resolution: int = 64, margin: float = 0.1):
    """The common grid of :func:`sdf_merge`: (meshes centred on their centroids, axes, lower corner, step)."""
    ms = [m.copy() for m in meshes]
    for m in ms:
        m.apply_translation(-m.center_mass)
    lo = np.min([m.bounds[0] for m in ms], axis=0)
    hi = np.max([m.bounds[1] for m in ms], axis=0)
    pad = margin * float((hi - lo).max())
    lo, hi = lo - pad, hi + pad
    step = float((hi - lo).max()) / (resolution - 1)
    axes = [np.arange(lo[k], hi[k] + step, step) for k in range(3)]
    return ms, axes, lo, step


def sdf_merge(meshes, weight_fns=None, resolution: int = 64, margin: float = 0.1,
              statistic="midmean") -> trimesh.Trimesh:
    """Weighted SDF merge of ``meshes`` (each centred on its centroid first) and its zero surface.

    ``weight_fns``: per mesh a function of the grid points (k, 3) -> (k,) weights > 0 (None: equal).
    ``statistic``: "midmean" (default: weighted interquartile mean), "mean" (Alg. 3 / 2.132 as
    printed), "median", or a trim fraction in [0, 0.5] (see :func:`weighted_trimmed_mean`).
    """
    from skimage.measure import marching_cubes

    trim = _trim_fraction(statistic)
    if not len(meshes):
        raise InputError("no shapes to merge", field="meshes")
    ms, axes, lo, step = merge_grid(meshes, resolution, margin)
    shape = tuple(len(a) for a in axes)
    X = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    S = np.empty((len(X), len(ms)))
    W = np.empty((len(X), len(ms)))
    for i, m in enumerate(ms):
        w = np.ones(len(X)) if weight_fns is None or weight_fns[i] is None else np.asarray(weight_fns[i](X), float)
        if not np.all(w > 0):              # also catches NaN
            raise ValueError("SDF weights must be > 0 everywhere (2.132)")
        W[:, i] = w
        S[:, i] = sdf_on_grid(m, axes).reshape(-1)
    sdf = weighted_trimmed_mean(S, W, trim).reshape(shape)
    if not (sdf.min() < 0 < sdf.max()):
        raise ValueError("the merged SDF has no zero level inside the grid")
    # EDT distances are multiples of half voxels: grid values exactly at 0 make marching cubes
    # emit degenerate pieces, so the level sits a hair off zero
    verts, faces, _, _ = marching_cubes(sdf, level=1e-6 * step, spacing=(step, step, step),
                                        allow_degenerate=False)
    out = trimesh.Trimesh(verts + lo, faces[:, ::-1], process=True)
    if out.volume < 0:
        out.invert()
    return out


@dataclass
class MultiNightResult:
    merged: trimesh.Trimesh
    nights: list                       # InversionResult per night that gave a shape
    uncertainties: list                # dict per night
    merged_iou: float | None = None
    merged_hausdorff: float | None = None
    night_iou: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    statistic: str = "midmean"
    skipped: dict = field(default_factory=dict)   # night index -> why it gave no shape
    night_index: list = field(default_factory=list)   # input index of each entry of ``nights``
    weight_fns: list = field(default_factory=list)    # the spherical weight function of each night
    merged_nights: list = field(default_factory=list)  # positions in ``nights`` that entered the merge

    @property
    def flags(self) -> list:
        f = []
        if self.skipped:
            f.append(f"nights_without_shape:{len(self.skipped)}")
        if any(n.low_observability for n in self.nights):
            f.append("low_observability:some_nights")
        if self.nights and all(n.low_observability for n in self.nights):
            f.append("low_observability:all_nights")
        return f

    def report(self) -> dict:
        r = {"nights": len(self.nights), "statistic": self.statistic, "timings_s": dict(self.timings),
             "night_residual_rms_rel": [n.residual_rms for n in self.nights],
             "skipped": {str(k): v for k, v in self.skipped.items()}, "flags": self.flags,
             "merged_nights": [self.night_index[i] for i in self.merged_nights] if self.night_index
             else list(self.merged_nights)}
        if self.merged_iou is not None:
            r.update({"merged_iou": self.merged_iou, "merged_hausdorff_rel": self.merged_hausdorff,
                      "night_iou": list(self.night_iou), "median_night_iou": float(np.median(self.night_iou))})
        return r


def invert_nights(datasets, brdf=None, *, truth=None, resolution: int = 64, w_min: float = 1e-3,
                  statistic="midmean", exclude_low_observability: bool = True, progress=None, cancel=None,
                  **settings) -> MultiNightResult:
    """2.7.3.4: a shape per night (convex; concave with ``concavity=True``), per-face uncertainty,
    spherical weights, SDF-weighted merge (``statistic``: see :func:`sdf_merge`).
    ``datasets``: InversionData per night. A night that gives no shape (no signal, rank-deficient)
    is skipped and listed in ``skipped``; none at all raises :class:`LowObservabilityError`.
    ``exclude_low_observability``: a night whose own observability report is flagged (rank of
    GᵀG, unlit candidate normals, rank-deficient merged EGI: ``InversionResult.low_observability``)
    is inverted and reported but left out of the merge, unless no night passes (then all are
    merged and the result is flagged ``low_observability:all_nights``). The per-face weights
    cannot do this: they are scaled per night (2.135, 2.138), so a badly observed night's best
    faces weigh as much as a good night's."""
    from lcsim_core.inversion.pipeline import LowObservabilityError, _brdf, invert

    _trim_fraction(statistic)
    brdf = _brdf(brdf)
    task = Task(progress, cancel)
    t0 = time.perf_counter()
    nights, unc, fns, skipped, index = [], [], [], {}, []
    datasets = list(datasets)
    if not datasets:
        raise InputError("no nights given", field="datasets")
    for k, d in enumerate(datasets):
        task.step("nights", k, len(datasets), f"night {k + 1}")
        try:
            r = invert(d, brdf, truth=truth, **settings)
        except LowObservabilityError as exc:
            skipped[k] = str(exc)
            continue
        u = face_uncertainty(r.mesh, d, brdf)
        c = r.mesh.center_mass
        dirs = r.mesh.triangles_center - c
        w = np.maximum(1.0 - u["u"], w_min)
        fns.append(lambda X, dirs=dirs, w=w: sphere_weights(dirs, w, X))
        nights.append(r)
        unc.append(u)
        index.append(k)
    if not nights:
        raise LowObservabilityError("no night gave a shape: " + "; ".join(f"night {k + 1}: {v}"
                                                                         for k, v in skipped.items()))
    t1 = time.perf_counter()
    task.step("merge", len(datasets), len(datasets) + 1, "SDF merge")
    use = [i for i, n in enumerate(nights) if not (exclude_low_observability and n.low_observability)]
    use = use or list(range(len(nights)))
    merged = sdf_merge([nights[i].mesh for i in use], [fns[i] for i in use], resolution=resolution,
                       statistic=statistic)
    timings = {"nights": t1 - t0, "sdf_merge": time.perf_counter() - t1}
    res = MultiNightResult(merged, nights, unc, timings=timings, statistic=str(statistic), skipped=skipped,
                           night_index=index, weight_fns=fns, merged_nights=use)
    if truth is not None:
        res.merged_iou = metrics.iou(merged, truth)
        res.merged_hausdorff = metrics.hausdorff(merged, truth)
        res.night_iou = [n.iou for n in nights]
    timings["total"] = time.perf_counter() - t0
    return res
