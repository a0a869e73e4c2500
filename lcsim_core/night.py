"""Full night simulation: from a night plan (or a catalog and an interval) to noisy light curves.

:func:`simulate_night` takes the observable windows of a :class:`~lcsim_core.plan.NightPlan` (or, for a
catalog, one interval per target) and, for every exposure, runs the one-way chain of the design notes:

1. exposures: back-to-back at the station's integration time ``dt`` (readout neglected), the first
   starting at the window start (rounded up to a whole UTC second), the last starting at or before
   the window end; every quantity is evaluated at mid-exposure (start + dt/2), the time written to
   the light curve;
2. geometry: SGP4 -> GCRS (:func:`lcsim_core.orbit.propagate`), Sun and Moon (:mod:`lcsim_core.ephemeris`
   through :func:`lcsim_core.constraints.station_frame`), the station, and every observer constraint
   re-evaluated at the exposure times (:func:`lcsim_core.constraints.evaluate`: elevation and horizon
   mask, darkness, Earth shadow with the penumbra fraction f_Sun, Moon exclusion). Directions are
   geometric (no light time, no aberration), as in the constraints;
3. attitude (:mod:`lcsim_core.attitude`, GCRS axes as the inertial frame): nadir-pointing,
   inertially fixed, uniform spin or torque-free tumbling (exact solution; the attitude clock starts
   at the plan's start, so an object's windows continue one motion);
4. normalized irradiance Î from the body-frame unit vectors to the Sun and the observer
   (:func:`lcsim_core.render.normalized_irradiance`, engine "auto": convex meshes use the facet sum and
   never render; the shadowed engine is used otherwise, and its resolution and expected error are
   recorded), only where the object is above the limit in darkness;
5. irradiance at the aperture ``I = f_Sun I_s Î / r^2`` (thesis 2.102 with 2.36; :mod:`lcsim_core.units`,
   the solar constant scaled to the object's actual distance from the Sun);
6. sky background along the line of sight, airmass (Pickering) and stamp-mode noisy measurements
   with SINT at the airmass (:func:`lcsim_core.observe.station_light_curve`, thesis 2.103-2.109
   fixed);
7. flags (:class:`lcsim_core.lightcurve.Flag`, the one registry): the measurement bits plus, where no
   measurement was made (NaN values, ``NOT_OBSERVABLE``), one bit per failed constraint. An exposure
   whose expected SNR is at or below the station limit is still measured (it is real, noisy data) and
   carries ``LOW_SNR``.

The work is split by job: :mod:`lcsim_core.scene` (models, attitudes, BRDF strings, default scenes),
:mod:`lcsim_core.geometry` (one :class:`~lcsim_core.geometry.SceneGeometry` per chunk of exposures,
computed once), :mod:`lcsim_core.exposures` (steps 2-7 on a chunk, FITS frames) and this module (the
night: windows, chunks, progress and cancellation, results and files).

Î is sampled at mid-exposure (the thesis's convention); an object whose brightness changes within
one exposure (fast tumblers, glints) is not averaged over it.

Default scenes (:func:`lcsim_core.scene.default_scene`): GEO objects (mean motion 0.9-1.1 rev/day, e < 0.1) -> the
box-wing with Sun-tracking panels and a nadir-pointing (Earth-pointing) bus; rocket bodies and debris
(name containing ``R/B`` or ``DEB``) -> the bundled cylinder (r = 1 m, h = 2 m), tumbling torque-free
from the thesis Case 2 rates w0 = (0.405, 0, 0.405) deg/s with the mesh's own inertia; every other
object (LEO, MEO, HEO) -> the box-wing nadir-pointing with Sun-tracking panels (a guess: real
attitudes differ).

Output (``out_dir``): per object ``<satnum>_<name>.ecsv`` (all its windows, column ``window``), a light
curve in the schema of :mod:`lcsim_core.lightcurve` (with the GCRS and body-frame Sun/observer unit
vectors, the velocity direction, the attitude quaternion, and the metadata: station, object, element
epoch, attitude, model, BRDF, engine, resolution, seed), and ``.png``, with ``frames`` > 0 FITS frames in
``frames/`` (:mod:`lcsim_core.synth`), and ``simulation.ecsv`` (one row per finished object, rewritten
after each; ``meta['complete']`` is False until the run ends, and ``meta['status']`` says why a run
stopped early).

Long work follows :mod:`lcsim_core.progress`: ``progress=`` receives
:class:`~lcsim_core.progress.ProgressEvent` s (stage "simulate", per window and chunk; ``data`` holds the
window number, the window count and the satnum), ``cancel=`` is polled between chunks and frames. On a
cancel, Ctrl-C or an error the run stops at the next poll, every file on disk is complete (atomic
writes, :mod:`lcsim_core.io`), every finished object is kept, ``simulation.ecsv`` is rewritten marked
incomplete, nothing of the unfinished object is left (its frames are removed), and
:class:`~lcsim_core.progress.Interrupted` is raised carrying the partial :class:`NightResult`.

Threads: one call per worker thread is safe (all state is per call; the shadowed engine's renderers
are per thread, :mod:`lcsim_core.render`).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import astropy.units as u
from astropy.table import Table
from astropy.time import Time

from . import orbit
from .errors import InputError
from .exposures import clip_engine, describe_budget, simulate_exposures, write_frames
from .io import save_figure, write_table
from .lightcurve import Flag, plot_lightcurve, write_lightcurve
from .plan import STALE_WARN_DAYS
from .progress import Cancelled, CancelSpec, ProgressFn, Task, interrupted
from .scene import default_scene
from .time import time_grid

__all__ = ["simulate_night", "NightResult", "ObjectResult", "resolve_targets", "CHUNK", "CHUNK_NO_GL"]

#: Exposures per processing chunk: bounds memory (the shadowed engine sizes its GPU atlas to the batch:
#: 256 tiles of 128^2 = a 2048^2 atlas; `make night` peaks at 0.56 GB RSS, 1.3 GB with 720, same run
#: time); progress is reported and cancellation polled after each.
CHUNK = 256
#: Exposures per chunk for a model that needs no GL (convex facet sum, or the clip engine): no atlas to
#: bound, and each chunk's fixed cost (station frame, ephemerides, time scales) is then most of the
#: chunk's time, so 1,024 halves the simulation's CPU (GOES 16, 2,161 exposures: 0.48 -> 0.27 s); a
#: chunk takes ~0.2 s, so cancellation stays prompt.
CHUNK_NO_GL = 1024


# --------------------------------------------------------------------------- results
@dataclass
class ObjectResult:
    """One simulated object: its light curve ``table`` (all windows), the scene, engine report and
    the files written (``paths``: kind -> Path or list of Paths)."""

    satnum: int
    name: str
    kind: str
    model: str
    attitude: str
    brdf: str
    engine: str
    resolution: int | None
    expected_rel_error: float
    n_windows: int
    n_exposures: int
    n_measured: int
    table: Table
    paths: dict = field(default_factory=dict)

    def row(self) -> dict:
        """The summary row of ``simulation.ecsv``."""
        mag = np.asarray(self.table["magnitude"], dtype=np.float64)
        snr = np.asarray(self.table["snr"], dtype=np.float64)
        ok = np.isfinite(mag)
        return {"satnum": self.satnum, "name": self.name, "kind": self.kind, "model": self.model,
                "attitude": self.attitude, "brdf": self.brdf, "engine": self.engine,
                "resolution": -1 if self.resolution is None else self.resolution,
                "expected_rel_error": self.expected_rel_error, "n_windows": self.n_windows,
                "n_exposures": self.n_exposures, "n_measured": self.n_measured,
                "median_magnitude": float(np.median(mag[ok])) if ok.any() else np.nan,
                "median_snr": float(np.median(snr[ok])) if ok.any() else np.nan,
                "lightcurve": Path(self.paths.get("lightcurve", "")).name}


@dataclass
class NightResult:
    """The simulated night: ``objects`` (finished ones, in order), ``out_dir`` (or None), ``notes``
    (lines about caps, element age, engines), ``interrupted``."""

    station: Any
    objects: list = field(default_factory=list)
    out_dir: Path | None = None
    notes: list = field(default_factory=list)
    interrupted: bool = False
    #: why the run stopped early: "cancelled", "keyboard" or "error" (None: it ran to the end, or is running)
    cause: str | None = None
    complete: bool = False

    def table(self) -> Table:
        """One row per finished object (the content of ``simulation.ecsv``)."""
        names = ["satnum", "name", "kind", "model", "attitude", "brdf", "engine", "resolution", "expected_rel_error",
                 "n_windows", "n_exposures", "n_measured", "median_magnitude", "median_snr", "lightcurve"]
        t = Table(rows=[o.row() for o in self.objects], names=names) if self.objects else Table(names=names)
        t.meta["notes"] = list(self.notes)
        t.meta["complete"] = bool(self.complete)
        t.meta["status"] = self.status
        t.meta["flag_bits"] = Flag.meanings()
        return t

    @property
    def status(self) -> str:
        """"complete", "running" or "incomplete (<cause>): <n> finished object(s) kept"."""
        if self.complete:
            return "complete"
        if self.cause is None:
            return f"running: {len(self.objects)} object(s) finished"
        return f"incomplete ({self.cause}): {len(self.objects)} finished object(s) kept"

    def summary(self) -> str:
        """Human-readable lines: one per object."""
        lines = [f"Simulated {len(self.objects)} object(s) at {self.station.name}"
                 + (f" (INTERRUPTED, {self.cause}: the finished ones are kept)" if self.interrupted else "")]
        lines += [f"  note: {n}" for n in self.notes]
        for o in self.objects:
            r = o.row()
            if o.resolution is not None:
                eng = f"{o.engine} {o.resolution}px (~{o.expected_rel_error:.2%})"
            elif o.engine == "clip":
                dec = str(o.table.meta.get("engine_decisions", ""))
                m = re.search(r"at (\d+) of (\d+) exposures", dec)
                w = re.search(r"at most ([0-9.]+) sigma, budget ([0-9.]+) sigma", dec)
                if m and m.group(1) == m.group(2):
                    eng = "clip (exact) at every exposure"
                else:
                    eng = "clip (exact)" + (f", {m.group(1)}/{m.group(2)} exposures exact" if m else "") + (
                        f", the rest interpolated within {w.group(1)} sigma (budget {w.group(2)})" if w else "")
            else:
                eng = o.engine + (" WITHOUT shadows (concave model)" if math.isnan(o.expected_rel_error) else "")
            lines.append(f"  {o.name[:24]:<25}{o.satnum:>6}  {o.kind:<18} {o.n_measured:>5}/{o.n_exposures:<5} "
                         f"measured  median mag {r['median_magnitude']:6.2f}  SNR {r['median_snr']:7.1f}  "
                         f"{o.model}, {o.attitude}, {eng}")
        return "\n".join(lines)




# --------------------------------------------------------------------------- the night
def _slug(name: str, satnum: int) -> str:
    s = re.sub(r"[^A-Za-z0-9]+", "_", str(name or "")).strip("_").lower()
    return f"{satnum}_{s}" if s else str(satnum)


def resolve_targets(objects: Sequence[orbit.CatalogObject], targets) -> list[orbit.CatalogObject]:
    """Objects by satnum (int or digits) or name (case-insensitive); InputError naming the unknown ones."""
    by_num = {o.satnum: o for o in objects}
    by_name = {str(o.name).strip().lower(): o for o in objects}
    out, missing = [], []
    for key in targets:
        s = str(key).strip()
        hit = by_num.get(int(s)) if s.isdigit() else by_name.get(s.lower())
        if hit is None:
            missing.append(s)
        elif hit not in out:
            out.append(hit)
    if missing:
        raise InputError(f"unknown target(s) {', '.join(missing)}; known: "
                         f"{', '.join(f'{o.name} ({o.satnum})' for o in objects)}", field="target")
    return out


def _segments(plan_or_catalog, catalog, targets, start, stop):
    """[(CatalogObject, [(window_no, Time start, Time end), ...])], the attitude epoch, and notes."""
    from .plan import NightPlan, as_catalog

    notes = []
    if isinstance(plan_or_catalog, NightPlan):
        plan = plan_or_catalog
        if catalog is None:
            raise InputError("simulate_night with a NightPlan needs the catalog it was planned from", field="catalog")
        cat = as_catalog(catalog)
        objs = [o for o in cat.objects if o.satnum in set(plan.satnums)]
        w = plan.windows
        if targets:
            chosen = resolve_targets(objs, targets)
        else:   # every object with a window, by its first window's start
            first = {}
            for row in w:
                first.setdefault(int(row["satnum"]), row["start"].jd)
            chosen = sorted((o for o in objs if o.satnum in first), key=lambda o: first[o.satnum])
        out = []
        for o in chosen:
            rows = [(i, row["start"], row["end"]) for i, row in enumerate(r for r in w if int(r["satnum"]) == o.satnum)]
            if not rows:
                if plan.dark_start is None:
                    notes.append(f"{o.name} ({o.satnum}): no window and no darkness in the plan; not simulated")
                    continue
                rows = [(0, plan.dark_start, plan.dark_stop)]
                notes.append(f"{o.name} ({o.satnum}): no observable window; simulated over the darkness "
                             "with the unobservable exposures flagged")
            out.append((o, rows))
        return out, plan.start, notes
    cat = as_catalog(plan_or_catalog)
    if start is None or stop is None:
        raise InputError("simulate_night with a catalog needs start and stop", field="start")
    from .time import as_time
    t0, t1 = as_time(start, field="start"), as_time(stop, field="stop")
    if not t1 > t0:
        raise InputError("stop must be after start", field="stop")
    chosen = resolve_targets(cat.objects, targets) if targets else list(cat.objects)
    return [(o, [(0, t0, t1)]) for o in chosen], t0, notes


def _whole_second(t: Time) -> Time:
    """``t`` rounded up to the next whole UTC second (exposure times without fractions of a second)."""
    whole = Time(t.utc.isot[:19], format="isot", scale="utc")
    return whole if whole >= t else whole + 1 * u.s




def simulate_night(plan_or_catalog, station, *, catalog=None, targets=None, start=None, stop=None, model=None,
                   brdf=None, attitude=None, frames: int | bool = False, rng: np.random.Generator,
                   seed: int | None = None, progress: ProgressFn | None = None, cancel: CancelSpec = None,
                   out_dir=None, max_objects: int | None = None, max_exposures: int | None = None,
                   fidelity: float | None = None, plots=None) -> NightResult:
    """Simulate the light curves of a night (see the module docstring).

    ``plan_or_catalog``: a :class:`~lcsim_core.plan.NightPlan` (then ``catalog``, the Catalog / TLE list /
    file it was planned from, is required; every window of every object that has one is simulated, the
    objects in the order of their first window) or a catalog (then ``start`` and ``stop`` give one
    interval simulated for every object). ``targets``: satnums or names to simulate instead (with a
    plan, a target without a window is simulated over the darkness, its unobservable exposures flagged).
    ``model``/``brdf``/``attitude``: overrides of the default scene (:func:`lcsim_core.scene.default_scene`).
    ``frames``: FITS frames per window (True = 1), spread evenly over the measured exposures.
    ``rng``: numpy Generator for every noisy step; ``seed``: the seed it came from, recorded in the files.
    ``progress``/``cancel``: the long-work protocol (:mod:`lcsim_core.progress`). ``out_dir``: where the
    files go (None: nothing is written). ``max_objects``: simulate at most this many objects;
    ``max_exposures``: at most this many exposures per window (its first ones); both caps are reported
    in ``notes``. ``fidelity``: render concave models only as finely and as often as keeps the error
    under this fraction of each exposure's sigma (:func:`lcsim_core.render.fidelity_irradiance`; e.g. 0.1);
    None or 0 (the default, :data:`lcsim_core.exposures.FIDELITY_FRACTION`) renders every exposure at the
    engine's default. ``plots``: a :class:`~lcsim_core.plotworker.PlotWorker` to draw the light-curve PNGs
    in (default: one of this call; on two or more cores the figures are drawn in a second process
    while the simulation goes on, and all of them are on disk before this returns or raises).
    An interruption raises :class:`~lcsim_core.progress.Interrupted` (module docstring).
    """
    if not isinstance(rng, np.random.Generator):
        raise InputError("rng must be a numpy.random.Generator", field="rng")
    n_frames = int(frames)
    if n_frames < 0:
        raise InputError("frames must be >= 0", field="frames")
    for v, name in ((max_objects, "max_objects"), (max_exposures, "max_exposures")):
        if v is not None and int(v) < 1:
            raise InputError(f"{name} must be >= 1", field=name)
    if fidelity is not None and not (np.isfinite(fidelity) and 0 <= fidelity <= 10):
        raise InputError(f"fidelity must be a fraction of sigma in [0, 10], got {fidelity!r}", field="fidelity")
    task = Task(progress, cancel)
    telescope = station.telescope
    dt = telescope.integration_time_s
    segs, t_ref, notes = _segments(plan_or_catalog, catalog, targets, start, stop)
    shared: dict = {}
    scenes = [(o, rows, default_scene(o.name, o.tles[-1], model=model, brdf=brdf, attitude=attitude, cache=shared))
              for o, rows in segs]
    if max_objects is not None and len(scenes) > max_objects:
        notes.append(f"simulated the first {max_objects} of {len(scenes)} objects (cap max_objects); skipped: "
                     + ", ".join(str(o.name) for o, _, _ in scenes[max_objects:]))
        scenes = scenes[:max_objects]
    ages = [abs((rows[0][1] - o.tles[-1].epoch).to_value(u.day)) for o, rows, _ in scenes]
    stale = [a for a in ages if a > STALE_WARN_DAYS]
    if stale:
        notes.append(f"elements up to {max(stale):.0f} days old ({len(stale)} of {len(ages)} objects > "
                     f"{STALE_WARN_DAYS:g} d): the simulated geometry is the old elements' prediction, "
                     "not where the objects really are")
    out = None if out_dir is None else Path(out_dir)
    result = NightResult(station=station, out_dir=out, notes=notes)
    n_windows = sum(len(rows) for _, rows, _ in scenes)
    capped = []
    wno = 0
    if plots is None and out is not None:
        from .plotworker import PlotWorker
        plots = PlotWorker().start()
    try:
        for obj, rows, scene in scenes:
            parts, pointing, lc_last = [], [], None
            chunk = CHUNK_NO_GL if scene.model.is_convex or clip_engine(scene.model) is not None else CHUNK
            for win, t0, t1 in rows:
                t_start = time_grid(_whole_second(t0), t1, dt)
                if max_exposures is not None and len(t_start) > max_exposures:
                    capped.append(f"{obj.name} window {win}: {max_exposures} of {len(t_start)}")
                    t_start = t_start[:max_exposures]
                t_mid = t_start + 0.5 * dt * u.s
                total = len(t_mid)
                info = {"window": wno, "n_windows": n_windows, "satnum": int(obj.satnum)}
                label = f"window {wno + 1}/{n_windows} {obj.name}"
                task.check()                           # each window's start is always reported (not rate-
                task.report("simulate", 0, total, label, str(obj.name), info, force=True)   # limited away)
                for c0 in range(0, total, chunk):
                    tab, lc, geom = simulate_exposures(obj, scene, t_mid[c0:c0 + chunk], station, telescope, rng,
                                                       t_ref=t_ref, fidelity=fidelity)
                    tab.add_column(np.full(len(tab), win), name="window", index=1)
                    parts.append(tab)
                    pointing.append((geom.az_rad, geom.el_rad))
                    lc_last = lc or lc_last
                    task.step("simulate", min(c0 + chunk, total), total, label, str(obj.name), info)
                wno += 1
            result.objects.append(_finish_object(obj, scene, rows, parts, pointing, lc_last, station, telescope, rng,
                                                 out, n_frames, t_ref, dt, seed, task, plots, result))
            if out is not None:
                write_table(result.table(), out / "simulation.ecsv")
        if plots is not None:
            plots.wait()                           # every figure on disk before the set is called complete
        result.complete = True
        if out is not None:
            write_table(result.table(), out / "simulation.ecsv")
    except (Cancelled, KeyboardInterrupt, Exception) as exc:
        if plots is not None:                      # the finished objects' figures: on disk, or (failed) the
            try:                                   # object's files removed and the object dropped
                plots.wait()
            except BaseException as plot_exc:  # noqa: BLE001 - the interruption is what the caller must see
                result.notes.append(f"a light-curve figure failed: {type(plot_exc).__name__}: {plot_exc}")
        stop_exc = interrupted(result, exc)
        result.interrupted, result.cause = True, stop_exc.cause
        if out is not None and result.objects is not None:
            try:                                       # the summary says the run is incomplete
                write_table(result.table(), out / "simulation.ecsv")
            except Exception as write_exc:  # noqa: BLE001 - the interruption is what the caller must see
                result.notes.append(f"could not rewrite simulation.ecsv: {write_exc}")
        raise stop_exc from (None if isinstance(exc, (Cancelled, KeyboardInterrupt)) else exc)
    finally:
        if capped:
            result.notes.append(f"windows cut to their first {max_exposures} exposures (cap max_exposures): "
                                + "; ".join(capped))
    return result


def _finish_object(obj, scene, rows, parts, pointing, lc, station, telescope, rng, out, n_frames, t_ref, dt, seed,
                   task, plots=None, result=None) -> ObjectResult:
    """Stack an object's windows, add the metadata, write its files (atomically, each complete); an
    interruption while writing removes the object's files already written (no orphan frames). With a
    ``plots`` worker in the background the light curve's ECSV and PNG are written by its second process
    (the table validated here first); should that fail, the object's files are removed and the object
    taken out of ``result``; without one both are written here."""
    from astropy.table import vstack

    notes = {}
    budget_parts = [p.meta.pop("_budget") for p in parts if "_budget" in p.meta]
    if budget_parts:                             # fidelity from the noise: one line for the whole light curve
        notes["engine_decisions"] = [describe_budget(budget_parts)]
    for p in parts:                              # the chunks' notes, each value once, in order
        for k, v in p.meta.items():
            notes.setdefault(k, [])
            if v and v not in notes[k]:
                notes[k].append(v)
        p.meta.clear()
    tab = vstack(parts) if len(parts) > 1 else parts[0]
    tab.meta.update({k: " | ".join(v) for k, v in notes.items()})
    epoch = obj.tles[-1].epoch if obj.tles else None
    age = (tab["time"][0] - obj.tles[-1].epoch).to_value(u.day) if obj.tles else np.nan
    meas = int(np.isfinite(np.asarray(tab["counts"], float)).sum())
    tab.meta.update({
        "kind": "simulated", "satnum": int(obj.satnum), "name": str(obj.name), "station": station.name,
        "object_kind": scene.kind, "element_epoch": None if epoch is None else epoch.utc.isot,
        "model": scene.model_label, "brdf": scene.brdf_label, "attitude": scene.attitude.describe(),
        "attitude_epoch": t_ref.utc.isot, "engine": lc.engine if lc else "none (nothing to render)",
        "resolution": None if lc is None else lc.resolution,
        "expected_rel_error": None if lc is None else float(lc.expected_rel_error), "seed": seed,
        "exposure_s": dt, "cadence_s": dt, "time": "UTC at mid-exposure",
        "windows": [f"{w}: {a.utc.isot} .. {b.utc.isot}" for w, a, b in rows],
        "element_age_days": float(age),
        "irradiance": "at the aperture, outside the atmosphere (SINT at the airmass applied and removed)",
        "body_vectors": "sun_body, obs_body, quaternion where the object was above the limit in darkness "
                        "(NaN elsewhere)",
    })
    res = ObjectResult(obj.satnum, str(obj.name), scene.kind, scene.model_label, scene.attitude.describe(),
                       scene.brdf_label, lc.engine if lc else "none", None if lc is None else lc.resolution,
                       0.0 if lc is None else float(lc.expected_rel_error), len(rows), len(tab), meas, tab)
    if out is None:
        return res
    stem = _slug(obj.name, obj.satnum)
    written: list[Path] = []
    try:
        if n_frames:
            az = np.concatenate([a for a, _ in pointing])
            el = np.concatenate([e for _, e in pointing])
            for w, _, _ in rows:
                cand = np.flatnonzero((np.asarray(tab["window"]) == w) & np.isfinite(np.asarray(tab["counts"], float)))
                if cand.size:
                    pick = cand[np.unique(np.linspace(0, cand.size - 1, min(n_frames, cand.size)).round().astype(int))]
                    for k in pick:                   # one at a time: each is known (and removable) once written
                        written += write_frames(tab, [k], az, el, obj, station, telescope, rng, out, stem, task)
            res.paths["frames"] = list(written)
        ecsv = out / f"{stem}.ecsv"
        title = (f"{obj.name} ({obj.satnum}) from {station.name}: {scene.model_label}, "
                 f"{scene.attitude.describe()}, {dt:g} s exposures")
        png = out / f"{stem}.png"
        if plots is None or not plots.background:
            written.append(write_lightcurve(tab, ecsv))
            res.paths["lightcurve"] = written[-1]
            written.append(save_figure(plot_lightcurve(tab, title), png, dpi=110))
        else:                                        # both files written by the second process, in order
            from .lightcurve import validate
            from .plotworker import lightcurve_files
            validate(tab, source=str(ecsv))          # a bad table is refused here, as write_lightcurve would
            files = list(written) + [ecsv, png]

            def failed(files=files, res=res):      # nothing of an object without both files stays on disk
                for p in files:
                    Path(p).unlink(missing_ok=True)
                if result is not None:
                    result.objects[:] = [o for o in result.objects if o is not res]

            plots.submit(lightcurve_files, tab, ecsv, title, png, on_error=failed)
            written += [ecsv, png]
            res.paths["lightcurve"] = ecsv
        res.paths["plot"] = written[-1]
    except BaseException:
        for p in written:                            # nothing of an unfinished object stays on disk
            Path(p).unlink(missing_ok=True)
        raise
    return res
