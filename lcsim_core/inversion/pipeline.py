"""The inversion entry point: light curve -> EGI -> resample -> merge -> close -> supports -> mesh.

:func:`invert` runs the convex pipeline of thesis 2.7.1 (and, with ``concavity=True``,
the concavity search of 2.7.2) and returns an :class:`InversionResult` whose
:meth:`~InversionResult.report` gives the fit residual, the observability (rank and
condition of GᵀG, candidate normals never lit and seen together), the time per stage
and, with a truth mesh, IoU and Hausdorff distance. Progress and cancel follow the
project protocol (``progress=`` callable of ProgressEvent, ``cancel=`` Event/callable).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import trimesh

from lcsim_core.brdf import get_brdf
from lcsim_core.errors import InputError, LcsimError
from lcsim_core.inversion import metrics
from lcsim_core.progress import Task
from lcsim_core.inversion.egi import (EGI, design_matrix, fibonacci_sphere, fit_egi, observability,
                                      one_blas_thread)
from lcsim_core.inversion.input import InversionData
from lcsim_core.inversion.reconstruct import ReconstructionError, SupportResult, reconstruct
from lcsim_core.inversion.resample import close_mean, merge, resample_candidates

__all__ = ["THESIS_BRDF", "InversionConfig", "InversionResult", "LowObservabilityError", "invert",
           "fit_stages", "DesignCache"]


def THESIS_BRDF():
    """The thesis's inversion BRDF (2.8-2.13): Phong C_d 0.5, C_s 0.5, n 10."""
    return get_brdf("phong", C_d=0.5, C_s=0.5, n=10.0)


class LowObservabilityError(LcsimError):
    """The light curve does not constrain a shape (rank-deficient GᵀG, no signal, too few faces)."""

    def __init__(self, message, observability=None):
        super().__init__(message)
        self.observability = observability


@dataclass
class InversionConfig:
    """Settings (thesis defaults: 2,000 candidates, cones of π/20 with 100 samples, θ_merge π/8)."""

    n_candidates: int = 2000
    cone_half_angle_rad: float = np.pi / 20
    per_cone: int = 100
    resample_budget: int | None = 2000   # cap on resampled candidates (per cone = min(per_cone, budget/nnz))
    merge_angle_rad: float | str = "auto"   # a number, or "auto": the largest of merge_angles_auto
    merge_angles_auto: tuple = (np.pi / 8, np.pi / 10, np.pi / 16, np.pi / 24, np.pi / 32)  # residual <= target
    residual_target: float = 0.01       # RMS / mean Î for "auto" (else the least residual wins)
    resample: bool = True
    closure: str = "auto"               # "mean" (ERRATA 2.120), "nnls" (closure rows), "none", or
                                        # "auto": both mean and nnls, the lower re-simulated residual wins
    closure_weight: float = 100.0       # for closure="nnls"
    support_maxiter: int = 100
    support_method: str = "trust-exact"
    h0: float = 1.0
    observability_rank: bool = True     # rank/cond of GᵀG (eigenvalues of the smaller Gram matrix)
    nnls_solver: str = "auto"           # "auto" (normal equations, egi.nnls_gram), "gram" or "scipy"
    reuse: bool = True                  # share G, GᵀG and the observability between the closure
                                        # variants, reuse G's columns and warm-start the NNLS on the
                                        # resampled candidates (False: every fit from scratch)
    refit: bool | str = "auto"          # NNLS re-fit of the areas at the merged normals (after the merge
                                        # angle is chosen on the un-refitted merge), kept only if its
                                        # re-simulated residual is lower; "auto": on, except on the
                                        # concavity path (the re-fit shrinks the lid over a pit: see invert)
    unobservable_fraction_limit: float = 0.05
    concavity: bool = False
    concavity_kw: dict = field(default_factory=dict)


@dataclass
class InversionResult:
    mesh: trimesh.Trimesh | None
    egi_initial: EGI
    egi_resampled: EGI | None
    egi_merged: EGI
    egi_closed: EGI
    supports: SupportResult | None
    observability: dict
    residual_rms: float                 # re-simulated model vs the data, RMS / mean Î
    fit_residual_rms: float             # NNLS fit (G a vs Î) of the merged EGI, RMS / mean Î
    timings: dict
    flags: list
    complete: bool = True
    iou: float | None = None
    hausdorff: float | None = None
    convex_mesh: trimesh.Trimesh | None = None
    concavity: object = None
    n_obs: int = 0
    dropped: dict = field(default_factory=dict)

    @property
    def low_observability(self) -> bool:
        return any(f.startswith("low_observability") for f in self.flags)

    def report(self) -> dict:
        r = {
            "complete": self.complete,
            "n_obs": self.n_obs, "dropped": dict(self.dropped),
            "residual_rms_rel": self.residual_rms, "fit_residual_rms_rel": self.fit_residual_rms,
            "faces": {"initial": len(self.egi_initial.nonzero()),
                      "resampled": None if self.egi_resampled is None else len(self.egi_resampled.nonzero()),
                      "merged": len(self.egi_merged), "closed": len(self.egi_closed)},
            "closure_sum_before": self.egi_merged.closure_sum.tolist(),
            "closure_sum_after": self.egi_closed.closure_sum.tolist(),
            "observability": self.observability,
            "timings_s": dict(self.timings),
            "flags": list(self.flags),
        }
        if self.supports is not None:
            r["supports"] = {"iterations": self.supports.iterations, "converged": self.supports.converged,
                             "area_misfit": self.supports.area_misfit, "message": self.supports.status}
        if self.mesh is not None:
            r["mesh"] = {"vertices": int(len(self.mesh.vertices)), "faces": int(len(self.mesh.faces)),
                         "volume_m3": float(self.mesh.volume), "area_m2": float(self.mesh.area)}
        if self.iou is not None:
            r["iou"] = self.iou
            r["hausdorff_rel"] = self.hausdorff
        if self.concavity is not None:
            r["concavity"] = self.concavity.report()
        return r

    def summary(self) -> str:
        r = self.report()
        lines = [f"inversion {'complete' if self.complete else 'INCOMPLETE'}: {self.n_obs} observations"
                 + (f" ({', '.join(f'{k} {v}' for k, v in self.dropped.items())} dropped)" if self.dropped else ""),
                 f"  faces: initial {r['faces']['initial']}, resampled {r['faces']['resampled']}, "
                 f"merged {r['faces']['merged']}",
                 f"  fit residual {self.fit_residual_rms:.4%} RMS of mean Î; re-simulated {self.residual_rms:.4%}"]
        o = self.observability
        lines.append(f"  observability: rank(GᵀG) {o.get('rank_GtG')} of {o.get('n_normals')} candidates, "
                     f"cond {o.get('cond_GtG'):.3g}, never lit and seen together: {o.get('n_never_lit_and_seen')} "
                     f"({o.get('fraction_never_lit_and_seen', 0):.1%}); merged EGI rank "
                     f"{o.get('merged_rank')} of {o.get('merged_faces')}, cond {o.get('merged_cond', float('nan')):.3g}")
        if self.supports is not None:
            lines.append(f"  supports: {self.supports.iterations} iterations, "
                         f"{'converged' if self.supports.converged else 'NOT converged'}")
        if self.iou is not None:
            lines.append(f"  truth: IoU {self.iou:.4f}, Hausdorff {self.hausdorff:.4f} of the diameter")
        if self.concavity is not None:
            lines.append(f"  concavity: {self.concavity.summary()}")
        lines.append("  time: " + ", ".join(f"{k} {v:.3f} s" for k, v in self.timings.items()))
        if self.flags:
            lines.append("  flags: " + ", ".join(self.flags))
        return "\n".join(lines)


def _brdf(brdf):
    if brdf is None:
        return THESIS_BRDF()
    if isinstance(brdf, str):
        from lcsim_core.scene import parse_brdf
        return parse_brdf(brdf).brdf
    return getattr(brdf, "brdf", brdf)


class DesignCache:
    """What the closure variants of one inversion share: the initial candidates N0, their reflection
    matrix G0 and Gram matrix G0ᵀG0, the observability report, and the first variant's initial areas
    (the second variant's NNLS starts from them). Everything is computed on first use."""

    def __init__(self, data: InversionData, brdf, n_candidates: int):
        self.data, self.brdf, self.n = data, brdf, int(n_candidates)
        self._N0 = self._G0 = self._gram0 = self._obs = None
        self.warm0 = None

    @property
    def N0(self):
        if self._N0 is None:
            self._N0 = fibonacci_sphere(self.n)
        return self._N0

    @property
    def G0(self):
        if self._G0 is None:
            self._G0 = design_matrix(self.N0, self.data, self.brdf)
        return self._G0

    @property
    def gram0(self):
        if self._gram0 is None:
            self._gram0 = self.G0.T @ self.G0
        return self._gram0

    def observability(self, compute_rank: bool) -> dict:
        if self._obs is None or (compute_rank and self._obs.get("rank_GtG", -1) < 0 and len(self.data)):
            G = self.G0
            # GᵀG's eigenvalues when G is tall: the NNLS's Gram matrix, already formed
            gram = self.gram0 if (compute_rank and G.shape[1] <= G.shape[0]) else None
            self._obs = observability(G, self.N0, compute_rank=compute_rank, gram=gram).as_dict()
        return dict(self._obs)


def fit_stages(data: InversionData, brdf, cfg: InversionConfig, task: Task, timings: dict,
               cache: DesignCache | None = None):
    """Initial NNLS and resampling + re-fit. Returns (initial, resampled or None, observability dict).

    ``cache``: a :class:`DesignCache` shared with other closure variants (``cfg.reuse``)."""
    reuse = cfg.reuse
    if cache is None or not reuse:
        cache = DesignCache(data, brdf, cfg.n_candidates)
    solver = cfg.nnls_solver
    t = time.perf_counter()
    task.step("egi", 0, 4, "initial NNLS")
    N0, G0 = cache.N0, cache.G0
    gram = cache.gram0 if solver != "scipy" and fit_uses_gram(solver, G0) else None
    timings["design_matrix"] = time.perf_counter() - t
    t = time.perf_counter()
    cw = cfg.closure_weight if cfg.closure == "nnls" else None
    e0 = fit_egi(G0, data.ihat, N0, closure_weight=cw, weights=data.weights, solver=solver, gram=gram,
                 x0=cache.warm0 if reuse else None)
    if reuse and cache.warm0 is None:
        cache.warm0 = e0.areas
    timings["egi_nnls"] = time.perf_counter() - t
    t = time.perf_counter()
    obs = cache.observability(cfg.observability_rank)
    timings["observability"] = time.perf_counter() - t
    task.check()
    e1 = None
    nz = e0.nonzero_index()
    if cfg.resample and len(nz):
        t = time.perf_counter()
        task.step("resample", 1, 4, "resampling in cones")
        k = cfg.per_cone
        nnz = len(nz)
        if cfg.resample_budget:
            k = max(4, min(k, int(cfg.resample_budget) // max(nnz, 1)))
        N1 = resample_candidates(e0, cfg.cone_half_angle_rad, k)
        obs["resample_candidates"] = int(len(N1))
        obs["resample_per_cone"] = int(k)
        if reuse:
            # the first nnz candidates are e0's non-zero normals: their columns are G0's
            G1 = np.empty((G0.shape[0], len(N1)))
            G1[:, :nnz] = G0[:, nz]
            G1[:, nnz:] = design_matrix(N1[nnz:], data, brdf)
            x0 = np.zeros(len(N1))
            x0[:nnz] = e0.areas[nz]
        else:
            G1, x0 = design_matrix(N1, data, brdf), None
        e1 = fit_egi(G1, data.ihat, N1, closure_weight=cw, weights=data.weights, solver=solver, x0=x0)
        timings["resample_nnls"] = time.perf_counter() - t
    return e0, e1, obs


def fit_uses_gram(solver: str, G) -> bool:
    """Whether :func:`fit_egi` with ``solver`` works on the normal equations for this G."""
    from lcsim_core.inversion.egi import GRAM_MAX_CANDIDATES
    return solver == "gram" or (solver == "auto" and G.shape[1] <= GRAM_MAX_CANDIDATES)


def _merge_close(egi: EGI, theta: float, closure: str):
    em = merge(egi, theta)
    em.meta["merge_angle_rad"] = float(theta)
    return em, (close_mean(em) if closure == "mean" else em)


def _refit_merged(em: EGI, data: InversionData, brdf, cfg: InversionConfig):
    """The areas re-fitted by NNLS at the merged normals (merging sums the areas of a cluster at its
    area-weighted mean normal, which no longer fits the light curve exactly: Fig 2.47), closed as the
    pipeline closes, and reconstructed. Returns (residual, merged, closed, mesh, supports), or None
    when the re-fit leaves fewer than 4 faces or no convex shape."""
    cw = cfg.closure_weight if cfg.closure == "nnls" else None
    G = design_matrix(em.normals, data, brdf)
    er = fit_egi(G, data.ihat, em.normals, closure_weight=cw, weights=data.weights).nonzero()
    if len(er.areas) < 4:
        return None
    er.meta.update(em.meta)
    er.meta["refit"] = True
    erc = close_mean(er) if cfg.closure == "mean" else er
    try:
        mesh, sup = _supports(erc, cfg)
    except ReconstructionError:
        return None
    return _resimulated(mesh, data, brdf), er, erc, mesh, sup


def _supports(ec: EGI, cfg: InversionConfig):
    """(mesh, SupportResult) of a closed EGI; raises ReconstructionError."""
    with one_blas_thread():      # the trust region's small Hessian solves
        return reconstruct(ec, h0=cfg.h0, maxiter=cfg.support_maxiter, method=cfg.support_method)


def _resimulated(mesh, data: InversionData, brdf) -> float:
    """The re-simulated light curve's residual (RMS / mean Î) of a convex mesh."""
    return metrics.residual_rms(metrics.simulate(mesh, data.sun_body, data.obs_body, brdf, "convex"), data.ihat)


def invert(data: InversionData, brdf=None, *, truth: trimesh.Trimesh | None = None, progress=None, cancel=None,
           config: InversionConfig | None = None, _cache: DesignCache | None = None,
           **overrides) -> InversionResult:
    """Invert one light curve (or several concatenated) for a convex (optionally concave) shape.

    ``brdf``: a BRDF / Material / "NAME:K=V" string (default: the thesis Phong). ``truth``:
    a mesh to score against (IoU, Hausdorff). Settings: :class:`InversionConfig` fields as
    keywords. Raises :class:`LowObservabilityError` when the data cannot define a shape, and
    ``Cancelled`` when ``cancel`` is set (nothing is left half-done: no file is written here).
    ``_cache``: internal, the :class:`DesignCache` the closure variants share.
    """
    cfg = config or InversionConfig()
    for k, v in overrides.items():
        if not hasattr(cfg, k):
            raise InputError(f"unknown inversion setting {k!r}", field=k)
        setattr(cfg, k, v)
    if cfg.closure not in ("mean", "nnls", "none", "auto"):
        raise InputError(f"closure {cfg.closure!r}; expected 'auto', 'mean', 'nnls' or 'none'", field="closure")
    if cfg.refit not in (True, False, "auto"):
        raise InputError(f"refit {cfg.refit!r}; expected True, False or 'auto'", field="refit")
    if cfg.nnls_solver not in ("auto", "gram", "scipy"):
        raise InputError(f"NNLS solver {cfg.nnls_solver!r}; expected 'auto', 'gram' or 'scipy'", field="nnls_solver")
    if cfg.closure == "auto" and cfg.concavity:
        # 2.7.2.1: concavities are found from the open EGI with the closure correction after the
        # fit; closure rows would close the convex guess over the concavity (a flat lid that fits
        # the light curve better but is a worse shape: tests/bench), so the concavity path uses "mean".
        # For the same reason refit="auto" is off there: the NNLS re-fit of the merged areas spreads
        # the pit's missing light over the faces around the lid, so the displaced lid finds no valley
        # (collapsed icosahedron, tests/test_inversion_concavity.py: the pit's area cluster 2.21 %
        # against the re-fitted convex guess's 2.09 %; without the re-fit the pit wins)
        import dataclasses
        cfg = dataclasses.replace(cfg, closure="mean")
    if cfg.closure == "auto":
        # ERRATA 2.120's mean correction is exact when the open EGI is nearly closed, but bends the
        # small faces when it is far from closed (weakly observed normals: a GEO night's narrow
        # phase-angle range); closure rows inside the NNLS do not. Run both, keep the better fit.
        import dataclasses
        t_all = time.perf_counter()
        out = {}
        # both variants fit the same candidates to the same data: G0, G0ᵀG0 and the observability
        # are formed once, and the second variant's NNLS starts from the first's solution
        cache = DesignCache(data, _brdf(brdf), cfg.n_candidates) if cfg.reuse else None
        for mode in ("mean", "nnls"):
            sub = dataclasses.replace(cfg, closure=mode, concavity=False)
            try:
                out[mode] = invert(data, brdf, progress=progress, cancel=cancel, config=sub, _cache=cache)
            except LowObservabilityError as exc:
                out[mode] = exc
        ok = {k: v for k, v in out.items() if isinstance(v, InversionResult)}
        if not ok:
            raise out["mean"]
        best_mode = min(ok, key=lambda k: ok[k].residual_rms)
        result = ok[best_mode]
        result.observability["closure"] = best_mode
        result.observability["closure_tried"] = {k: v.residual_rms for k, v in ok.items()}
        for k, v in ok.items():
            if k != best_mode:
                result.timings.update({f"{key}[{k}]": val for key, val in v.timings.items() if key != "total"})
        return _finish(result, data, _brdf(brdf), cfg, Task(progress, cancel), truth, t_all)
    brdf = _brdf(brdf)
    task = Task(progress, cancel)
    timings: dict = {}
    t_all = time.perf_counter()
    flags: list = []
    if not np.any(data.ihat > 0):
        raise LowObservabilityError("the light curve has no signal (every normalized irradiance is <= 0): "
                                    "no shape can be fitted")
    e0, e1, obs = fit_stages(data, brdf, cfg, task, timings, cache=_cache)
    fitted = e1 if e1 is not None else e0
    angles = (list(cfg.merge_angles_auto) if isinstance(cfg.merge_angle_rad, str) else [cfg.merge_angle_rad])
    if isinstance(cfg.merge_angle_rad, str) and cfg.merge_angle_rad != "auto":
        raise InputError(f"merge angle {cfg.merge_angle_rad!r}; expected a number or 'auto'", field="merge_angle")
    task.step("merge", 2, 4, "merging, closure and supports")
    tried = []
    last_exc = None
    t_merge = t_sup = t_sim = 0.0
    for theta in sorted(angles, reverse=True):
        task.check()
        t = time.perf_counter()
        em, ec = _merge_close(fitted, theta, cfg.closure)
        t_merge += time.perf_counter() - t
        t = time.perf_counter()
        try:
            mesh, sup = _supports(ec, cfg)
        except ReconstructionError as exc:
            last_exc = exc
            t_sup += time.perf_counter() - t
            continue
        t_sup += time.perf_counter() - t
        t = time.perf_counter()
        res_rms = _resimulated(mesh, data, brdf)
        t_sim += time.perf_counter() - t
        tried.append((theta, res_rms, em, ec, mesh, sup))
        if res_rms <= cfg.residual_target:
            break                      # the largest angle (fewest faces) that meets the target
    timings["merge_close"], timings["supports"], timings["resimulate"] = t_merge, t_sup, t_sim
    if not tried:
        raise LowObservabilityError(
            f"no convex shape: {last_exc} (rank(GᵀG) {obs.get('rank_GtG')} of {obs['n_normals']} candidates, "
            f"{obs['n_never_lit_and_seen']} never lit and seen together)", obs)
    ok = [x for x in tried if x[1] <= cfg.residual_target]
    theta, res_rms, em, ec, mesh, sup = ok[0] if ok else min(tried, key=lambda x: x[1])
    if cfg.refit is True or (cfg.refit == "auto" and not cfg.concavity):
        task.check()
        t = time.perf_counter()
        refit = _refit_merged(em, data, brdf, cfg)
        timings["refit"] = time.perf_counter() - t
        obs["refit_residual"] = None if refit is None else refit[0]
        obs["refit_kept"] = refit is not None and refit[0] < res_rms
        if obs["refit_kept"]:
            res_rms, em, ec, mesh, sup = refit
    obs["merge_angle_rad"] = float(theta)
    obs["merge_angles_tried"] = {round(float(x[0]), 6): x[1] for x in tried}
    # observability of the merged faces
    t = time.perf_counter()
    Gm = design_matrix(em.normals, data, brdf)
    om = observability(Gm, em.normals)
    obs.update({"merged_faces": len(em), "merged_rank": om.rank, "merged_cond": om.condition})
    fit_res = metrics.residual_rms((Gm @ em.areas) / (1 if data.weights is None else data.weights), data.ihat)
    timings["observability"] += time.perf_counter() - t
    if obs.get("rank_GtG", 0) >= 0 and obs.get("rank_GtG", 0) < min(4, obs["n_normals"]):
        flags.append("low_observability:rank")
    if obs["fraction_never_lit_and_seen"] > cfg.unobservable_fraction_limit:
        flags.append("low_observability:unlit_normals")
    if obs["merged_rank"] < obs["merged_faces"]:
        flags.append("low_observability:merged_rank_deficient")
    if not sup.converged:
        flags.append("supports_not_converged")
    if res_rms > cfg.residual_target:
        flags.append("residual_above_target")
    obs["closure"] = cfg.closure
    result = InversionResult(mesh, e0, e1, em, ec, sup, obs, res_rms, fit_res, timings, flags, True,
                             convex_mesh=mesh, n_obs=len(data), dropped=dict(data.dropped))
    return _finish(result, data, brdf, cfg, task, truth, t_all)


def _finish(result: InversionResult, data, brdf, cfg: InversionConfig, task: Task, truth, t_all) -> InversionResult:
    """Concavity search (optional), truth scores, total time, the final progress event."""
    timings, flags = result.timings, result.flags
    mesh = result.convex_mesh
    e0, e1 = result.egi_initial, result.egi_resampled
    if cfg.concavity:
        from lcsim_core.inversion.concavity import add_concavity
        t = time.perf_counter()
        open_egi = e1 if e1 is not None else e0
        # the initial fit's closure error against the open one's: the closure noise (concavity.closure_noise)
        initial_egi = e0 if e1 is not None else None
        if result.observability.get("closure") == "nnls":
            # closure rows closed the fit: the closure-error vector needs the OPEN fit (2.7.2.1)
            open_egi = fit_egi(design_matrix(open_egi.normals, data, brdf), data.ihat, open_egi.normals,
                               weights=data.weights)
            initial_egi = None
        kw = dict({"initial_egi": initial_egi}, **cfg.concavity_kw)
        conc = add_concavity(mesh, open_egi, data, brdf, task=task, **kw)
        timings["concavity"] = time.perf_counter() - t
        result.concavity = conc
        # both sides of the comparison come from the same (cheap) shadowed render: psi = 180 is the
        # convex guess itself, so a smaller angle wins only if it fits better in that engine
        if conc.best_mesh is not None and conc.best_psi_deg < 180.0:
            result.mesh = conc.best_mesh
            flags.append(f"concavity:psi={conc.best_psi_deg:.0f}")
    if truth is not None:
        t = time.perf_counter()
        result.iou = metrics.iou(result.mesh, truth)
        result.hausdorff = metrics.hausdorff(result.mesh, truth)
        timings["truth_metrics"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_all
    task.report("done", 4, 4, "inversion finished")
    return result


def load_light_curves(sources, *, attitude=None, snr_limit: float | None = None,
                      keep_low_snr: bool = False) -> InversionData:
    """Read light curves (paths to ECSV/FITS/CSV tables, astropy Tables or LightCurve objects) and
    concatenate them into one :class:`InversionData` (several nights of one object, one body frame).

    ``attitude``: an attitude spec string (``lcsim night --attitude`` syntax: fixed, spin, tumble with J)
    or a callable t_s -> q (n, 4), for tables without body-frame vectors (they need sun_gcrs,
    obs_gcrs and time); the clock starts at the first point of the first light curve.
    """
    from astropy.table import Table

    from lcsim_core.inversion.input import from_lightcurve, from_table

    if isinstance(sources, (str, bytes)) or hasattr(sources, "__fspath__") or hasattr(sources, "colnames"):
        sources = [sources]
    att = attitude
    if isinstance(attitude, str):
        from lcsim_core.scene import attitude_quaternions, parse_attitude
        spec = parse_attitude(attitude)
        if spec.kind == "nadir":
            raise InputError("a nadir attitude needs the orbit; give body-frame vectors or a quaternion column",
                             field="attitude")
        if spec.kind == "tumble" and spec.J is None:
            raise InputError("a tumble attitude for inversion needs the inertia (tumble:WX,WY,WZ:J1,J2,J3)",
                             field="attitude")
        att = spec
    parts = []
    t0 = None
    for src in sources:
        name = str(src) if not hasattr(src, "colnames") else getattr(src, "meta", {}).get("source", "table")
        if hasattr(src, "colnames"):
            table = src
        elif hasattr(src, "irradiance") and not isinstance(src, (str, bytes)) and not hasattr(src, "__fspath__"):
            parts.append(from_lightcurve(src, snr_limit=snr_limit, keep_low_snr=keep_low_snr))
            continue
        else:
            try:
                table = Table.read(str(src))
            except FileNotFoundError:
                raise InputError("no such light-curve file", source=name) from None
            except Exception as exc:          # astropy raises many types for unreadable files
                raise InputError(f"cannot read the light curve ({type(exc).__name__}: {exc})", source=name) from None
        fn = None
        if att is not None:
            if "time" not in table.colnames:
                raise InputError("an attitude needs the time column", source=name, field="time")
            from astropy.time import Time
            tt = table["time"] if isinstance(table["time"], Time) else Time(table["time"])
            t0 = tt[0] if t0 is None else t0
            t_s = (tt - t0).sec
            if callable(att):
                q = np.asarray(att(t_s), dtype=np.float64)
            else:
                q = attitude_quaternions(att, t_s, None, None)
            fn = q
        parts.append(from_table(table, attitude=fn, snr_limit=snr_limit, keep_low_snr=keep_low_snr, source=name))
    if not parts:
        raise InputError("no light curves given", field="LIGHTCURVE")
    return parts[0] if len(parts) == 1 else InversionData.concatenate(parts)


def write_mesh(mesh: trimesh.Trimesh, path) -> None:
    """Write a mesh atomically (format from the extension: .obj, .stl, .ply)."""
    from pathlib import Path

    from lcsim_core.io import atomic_path
    path = Path(path)
    with atomic_path(path) as tmp:
        mesh.export(tmp, file_type=path.suffix.lstrip(".").lower() or "obj")


def invert_light_curves(sources, brdf=None, *, out=None, truth=None, attitude=None, snr_limit=None,
                        keep_low_snr: bool = False, progress=None, cancel=None, **settings) -> InversionResult:
    """The library front door: light curves -> :class:`InversionResult`; the mesh is written to ``out``
    (atomically) when given. ``truth``: a mesh, an OBJ path or a bundled model name."""
    data = load_light_curves(sources, attitude=attitude, snr_limit=snr_limit, keep_low_snr=keep_low_snr)
    if isinstance(truth, str) or hasattr(truth, "__fspath__"):
        truth = load_truth(truth)
    result = invert(data, brdf, truth=truth, progress=progress, cancel=cancel, **settings)
    if out is not None and result.mesh is not None:
        write_mesh(result.mesh, out)
    return result


def load_truth(name_or_path) -> trimesh.Trimesh:
    """A truth mesh: a bundled model name or a mesh file."""
    from pathlib import Path

    from lcsim_core.models import load_model
    p = Path(str(name_or_path))
    if p.suffix:
        if not p.is_file():
            raise InputError("no such mesh file", source=str(p), field="truth")
        from lcsim_core.shape import load_obj
        return load_obj(p).mesh if p.suffix.lower() == ".obj" else trimesh.load_mesh(p)
    return load_model(str(name_or_path)).mesh
