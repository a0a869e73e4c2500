"""EGI resampling in cones (2.116-2.117, ERRATA 2.117), merging (2.118-2.119) and closure (ERRATA 2.120).

Cone sampling: points with z uniform in [cos φ, 1] and azimuth uniform are
uniform on the spherical cap of half-angle φ about +z (Archimedes: the cap area
is linear in z), 2.116. Here z and the azimuth come from a Fibonacci spiral on
the cap instead of random draws (deterministic, more even). The cap is then
turned onto the axis n by the rotation taking ẑ to n: about ẑ × n (ERRATA 2.117;
the printed n × ẑ turns the other way) by θ = acos(n_z) (Rodrigues' formula).

Merging: greedy groups, largest area first; every entry within θ_merge of the
group's seed joins it (2.118) and the group becomes the sum of its vectors
(2.119), which keeps Σ E unchanged.

Closure (ERRATA 2.120): E_i ← E_i − (1/m) Σ_k E_k over the m non-zero entries;
afterwards Σ E = 0 exactly (and each normal bends slightly). The alternative,
closure rows inside the NNLS, is :func:`lcsim_core.inversion.egi.fit_egi` with
``closure_weight``.
"""
from __future__ import annotations

import numpy as np

from lcsim_core.inversion.egi import EGI, GOLDEN_ANGLE

__all__ = ["rotation_z_to", "cone_samples", "resample_candidates", "merge", "close_mean"]


def rotation_z_to(n) -> np.ndarray:
    """Rotation matrices R (k, 3, 3) with R ẑ = n for unit vectors n (k, 3): axis ẑ × n, angle acos(n_z)."""
    n = np.atleast_2d(np.asarray(n, dtype=np.float64))
    n = n / np.linalg.norm(n, axis=1)[:, None]
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, n)
    s = np.linalg.norm(axis, axis=1)            # sin θ
    c = n[:, 2]                                  # cos θ
    R = np.empty((len(n), 3, 3))
    flat = s < 1e-12                             # θ = 0 or π (about x)
    R[flat] = np.where((c[flat] > 0)[:, None, None], np.eye(3), np.diag([1.0, -1.0, -1.0]))
    ok = ~flat
    u = axis[ok] / s[ok][:, None]
    K = np.zeros((len(u), 3, 3))                 # the cross-product matrices [u]x, all at once
    K[:, 0, 1], K[:, 0, 2] = -u[:, 2], u[:, 1]
    K[:, 1, 0], K[:, 1, 2] = u[:, 2], -u[:, 0]
    K[:, 2, 0], K[:, 2, 1] = -u[:, 1], u[:, 0]
    R[ok] = np.eye(3) + s[ok][:, None, None] * K + (1.0 - c[ok])[:, None, None] * (K @ K)
    return R


def _cap_points(half_angle_rad: float, k: int) -> np.ndarray:
    """k points spread uniformly over the cap of half-angle φ about +z, (k, 3)."""
    k = int(k)
    i = np.arange(k, dtype=np.float64)
    z = 1.0 - (1.0 - np.cos(half_angle_rad)) * (i + 0.5) / k
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = GOLDEN_ANGLE * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def cone_samples(axis, half_angle_rad: float, k: int) -> np.ndarray:
    """k unit vectors spread uniformly over the cap of half-angle φ about ``axis`` (2.116-2.117), (k, 3)."""
    return _cap_points(half_angle_rad, k) @ rotation_z_to(axis)[0].T


def resample_candidates(egi: EGI, half_angle_rad: float = np.pi / 20, per_cone: int = 100) -> np.ndarray:
    """New candidate normals: each non-zero normal plus ``per_cone`` samples in its cone, (k, 3)."""
    nz = egi.nonzero()
    local = _cap_points(half_angle_rad, per_cone)     # the same cap for every cone, turned onto each axis
    out = [nz.normals]
    for R in rotation_z_to(nz.normals) if len(nz) else ():
        out.append(local @ R.T)
    return np.vstack(out)


def merge(egi: EGI, theta_merge_rad: float = np.pi / 8) -> EGI:
    """Merge entries within θ_merge of a group seed (largest area first) by summing their vectors."""
    nz = egi.nonzero()
    if len(nz) == 0:
        return nz
    order = np.argsort(-nz.areas)
    free = np.ones(len(nz), dtype=bool)
    cos_t = np.cos(theta_merge_rad)
    E = nz.vectors
    out = []
    for i in order:
        if not free[i]:
            continue
        member = free & (nz.normals @ nz.normals[i] > cos_t)
        member[i] = True
        out.append(E[member].sum(axis=0))
        free &= ~member
    merged = EGI.from_vectors(np.array(out), meta=dict(nz.meta))
    merged.meta["merged_from"] = len(nz)
    return merged


def close_mean(egi: EGI) -> EGI:
    """ERRATA 2.120: subtract the mean closure error from every non-zero entry (Σ E = 0 after)."""
    nz = egi.nonzero()
    if len(nz) == 0:
        return nz
    E = nz.vectors
    E = E - E.sum(axis=0) / len(E)
    out = EGI.from_vectors(E, meta=dict(nz.meta))
    out.meta["closure_removed"] = nz.closure_sum.tolist()
    return out
