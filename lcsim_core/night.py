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
7. flags: the measurement flags of :mod:`lcsim_core.observe` plus, where no measurement was made
   (NaN values, :data:`~lcsim_core.observe.FLAG_NOT_OBSERVABLE`), one bit per failed constraint
   (:data:`FLAG_BITS`). An exposure whose expected SNR is at or below the station limit is still
   measured (it is real, noisy data) and carries :data:`~lcsim_core.observe.FLAG_LOW_SNR`.

Î is sampled at mid-exposure (the thesis's convention); an object whose brightness changes within
one exposure (fast tumblers, glints) is not averaged over it.

Default scenes (:func:`default_scene`): GEO objects (mean motion 0.9-1.1 rev/day, e < 0.1) -> the
box-wing with Sun-tracking panels and a nadir-pointing (Earth-pointing) bus; rocket bodies and debris
(name containing ``R/B`` or ``DEB``) -> the bundled cylinder (r = 1 m, h = 2 m), tumbling torque-free
from the thesis Case 2 rates w0 = (0.405, 0, 0.405) deg/s with the mesh's own inertia; every other
object (LEO, MEO, HEO) -> the box-wing nadir-pointing with Sun-tracking panels (a guess: real
attitudes differ).

Output (``out_dir``): per object ``<satnum>_<name>.ecsv`` (all its windows, column ``window``) and
``.png``, with ``frames`` > 0 FITS frames in ``frames/`` (:mod:`lcsim_core.synth`), and
``simulation.ecsv`` (one row per finished object, rewritten after each). Every file is written
atomically (:mod:`lcsim_core.io`) when its object finishes, so an interruption keeps every finished
object intact and leaves no partial file; a ``KeyboardInterrupt`` is re-raised as
:class:`SimulationInterrupted` carrying the partial :class:`NightResult`.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import astropy.units as u
from astropy.table import Table
from astropy.time import Time

from . import attitude as att
from . import ccd, constraints, frames, observe, orbit, render, units
from .errors import InputError
from .station import Telescope
from .io import save_figure, write_table
from .paths import MODEL_DIR
from .plan import STALE_WARN_DAYS
from .time import time_grid

# --------------------------------------------------------------------------- flags
#: No orbit: SGP4 failed at this time.
FLAG_NO_ORBIT = 16
#: The Sun was above the darkness limit at the station.
FLAG_NOT_DARK = 32
#: The object was below the elevation limit (or the horizon mask).
FLAG_BELOW_LIMIT = 64
#: The object was in the Earth's shadow (f_Sun = 0).
FLAG_ECLIPSED = 128
#: The object was within the Moon exclusion angle.
FLAG_MOON = 256

#: Every flag bit of a simulated light curve: bit -> meaning.
FLAG_BITS = {
    observe.FLAG_SATURATED: "saturated pixel in the aperture",
    observe.FLAG_LOW_SNR: "expected SNR at or below the station limit (measured anyway)",
    observe.FLAG_NONPOSITIVE: "measured counts <= 0 (magnitude NaN)",
    observe.FLAG_NOT_OBSERVABLE: "not observable: no measurement (NaN); the reason bits follow",
    FLAG_NO_ORBIT: "SGP4 failed", FLAG_NOT_DARK: "station not dark",
    FLAG_BELOW_LIMIT: "below the elevation limit / horizon mask", FLAG_ECLIPSED: "in Earth shadow",
    FLAG_MOON: "within the Moon exclusion angle",
}

#: Exposures per processing chunk: bounds memory (the shadowed engine sizes its GPU atlas to the batch:
#: 256 tiles of 128^2 = a 2048^2 atlas; `make night` peaks at 0.56 GB RSS, 1.3 GB with 720, same run
#: time); progress is reported after each.
CHUNK = 256
#: Thesis Table 2.5 (Case 2) tumbling rates, rad/s, the default for rocket bodies and debris.
CASE2_W0_RAD_S = (0.00707107, 0.0, 0.00707107)
#: Default rate of ``spin`` without a rate, deg/s.
DEFAULT_SPIN_DEG_S = 1.0
_ROCKET = re.compile(r"(R/B|\bDEB\b)", re.IGNORECASE)


class SimulationInterrupted(KeyboardInterrupt):
    """A KeyboardInterrupt during :func:`simulate_night`; ``result`` holds what was finished (and written)."""

    def __init__(self, result: "NightResult"):
        super().__init__("simulation interrupted")
        self.result = result


# --------------------------------------------------------------------------- scene specs
@dataclass(frozen=True)
class AttitudeSpec:
    """How an object turns. ``kind``: "nadir" (z_b nadir, y_b = -orbit normal, see
    :func:`lcsim_core.attitude.nadir_pointing`), "fixed" (constant ``q0``, inertial->body, GCRS axes),
    "spin" (``rate_rad_s`` about ``axis_body`` from ``q0``) or "tumble" (torque-free from ``q0``, ``w0_rad_s``
    body rates, inertia ``J`` (3,) principal moments or None = the model's own, uniform density).
    ``q0`` is the attitude at the plan's start (scalar last)."""

    kind: str
    q0: tuple = (0.0, 0.0, 0.0, 1.0)
    axis_body: tuple = (0.0, 0.0, 1.0)
    rate_rad_s: float = 0.0
    w0_rad_s: tuple = (0.0, 0.0, 0.0)
    J: tuple | None = None

    def describe(self) -> str:
        """One line for tables and messages."""
        if self.kind == "spin":
            return f"spin {math.degrees(self.rate_rad_s):g} deg/s about body {tuple(self.axis_body)}"
        if self.kind == "tumble":
            w = ", ".join(f"{math.degrees(x):.4g}" for x in self.w0_rad_s)
            j = "model inertia" if self.J is None else "J " + ", ".join(f"{x:g}" for x in self.J)
            return f"tumble torque-free w0 ({w}) deg/s, {j}"
        if self.kind == "fixed":
            return f"inertially fixed q0 {tuple(self.q0)}"
        return "nadir-pointing"


def _floats(text: str, n: int, what: str, field: str) -> tuple:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise InputError(f"{what}: expected {n} comma-separated numbers, got {text!r}", field=field)
    return vals


def parse_attitude(text: str | AttitudeSpec | None) -> AttitudeSpec | None:
    """Read an attitude option: ``nadir``, ``fixed[:QX,QY,QZ,QW]``, ``spin[:RATE_DEG_S[:AX,AY,AZ]]``,
    ``tumble[:WX,WY,WZ[:J1,J2,J3]]`` (rates in deg/s, body frame; J in kg m^2, only ratios matter).
    None passes through (the object's default)."""
    if text is None or isinstance(text, AttitudeSpec):
        return text
    parts = str(text).strip().split(":")
    kind, args = parts[0].lower(), parts[1:]
    f = "attitude"
    if kind == "nadir" and not args:
        return AttitudeSpec("nadir")
    if kind == "fixed" and len(args) <= 1:
        q = _floats(args[0], 4, "fixed quaternion", f) if args else (0.0, 0.0, 0.0, 1.0)
        if not np.linalg.norm(q) > 0:
            raise InputError("fixed quaternion must be non-zero", field=f)
        return AttitudeSpec("fixed", q0=tuple(np.asarray(q) / np.linalg.norm(q)))
    if kind == "spin" and len(args) <= 2:
        rate = _floats(args[0], 1, "spin rate", f)[0] if args else DEFAULT_SPIN_DEG_S
        axis = _floats(args[1], 3, "spin axis", f) if len(args) > 1 else (0.0, 0.0, 1.0)
        if not np.linalg.norm(axis) > 0:
            raise InputError("spin axis must be non-zero", field=f)
        return AttitudeSpec("spin", axis_body=axis, rate_rad_s=math.radians(rate))
    if kind == "tumble" and len(args) <= 2:
        w0 = tuple(math.radians(x) for x in _floats(args[0], 3, "tumble w0", f)) if args else CASE2_W0_RAD_S
        J = _floats(args[1], 3, "tumble J", f) if len(args) > 1 else None
        if J is not None and not all(x > 0 for x in J):
            raise InputError("tumble J: principal moments must be > 0", field=f)
        return AttitudeSpec("tumble", w0_rad_s=w0, J=J)
    raise InputError(f"cannot read attitude {text!r}; expected nadir, fixed[:QX,QY,QZ,QW], "
                     "spin[:RATE_DEG_S[:AX,AY,AZ]] or tumble[:WX,WY,WZ[:J1,J2,J3]]", field=f)


def parse_brdf(text):
    """Read a BRDF option ``NAME`` or ``NAME:KEY=VALUE,KEY=VALUE`` (registry names of
    :mod:`lcsim_core.brdf`) into a :class:`~lcsim_core.brdf.Material`; None passes through."""
    from .brdf import BRDF, Material, get_brdf

    if text is None or isinstance(text, Material):
        return text
    if isinstance(text, BRDF):
        return Material(text.name, text)
    name, _, rest = str(text).partition(":")
    params = {}
    for item in filter(None, (x.strip() for x in rest.split(","))):
        key, eq, val = item.partition("=")
        try:
            params[key.strip()] = float(val)
        except ValueError:
            eq = ""
        if not eq:
            raise InputError(f"cannot read BRDF parameter {item!r}; expected KEY=NUMBER", field="brdf")
    try:
        brdf = get_brdf(name, **params)
    except TypeError as exc:
        raise InputError(f"BRDF {name!r}: {exc}", field="brdf") from None
    return Material(f"{brdf.name}_override", brdf)


def bundled_models() -> list[str]:
    """Names of the models in ``data/models`` (each usable as ``model``)."""
    return sorted(p.stem for p in Path(MODEL_DIR).glob("*.obj"))


def load_scene_model(model):
    """A model option as a Shape or Assembly: an object passes through; ``"box_wing"`` is the
    box-wing with Sun-tracking panels (:func:`lcsim_core.models.box_wing`); another bundled name
    (:func:`bundled_models`) or a path to an ``.obj`` file is loaded with the bundled materials
    (unknown MTL names: the thesis RGB convention)."""
    from . import models
    from .shape import Assembly, Shape, load_obj

    if isinstance(model, (Shape, Assembly)):
        return model
    key = str(model)
    if key == "box_wing":
        return models.box_wing(tracking="sun")
    if key in bundled_models():
        return models.load_model(key)
    path = Path(key).expanduser()
    if path.suffix.lower() == ".obj" or os.sep in key or path.exists():
        if not path.is_file():
            raise InputError("model file not found", source=str(path), field="model")
        return load_obj(path, material_table=models.materials_table(), thesis_rgb=True)
    raise InputError(f"unknown model {key!r}; bundled: {', '.join(bundled_models())} (or an .obj path)",
                     field="model")


def _with_material(obj, material):
    """The model with every face given ``material``."""
    from .shape import Assembly

    if material is None:
        return obj
    if isinstance(obj, Assembly):
        return Assembly([replace(p, shape=p.shape.with_materials([material])) for p in obj.parts],
                        name=obj.name)
    return obj.with_materials([material], np.zeros(obj.n_faces, dtype=np.int64))


@dataclass
class Scene:
    """What is simulated for one object: ``model`` (Shape or Assembly), ``attitude`` (AttitudeSpec),
    ``kind`` ("GEO", "rocket body/debris" or "LEO/MEO/HEO") and labels for the outputs."""

    model: Any
    attitude: AttitudeSpec
    kind: str
    model_label: str
    brdf_label: str


def object_kind(name: str, tle) -> str:
    """"rocket body/debris" (name contains R/B or DEB), "GEO" (0.9-1.1 rev/day, e < 0.1) or "LEO/MEO/HEO"."""
    if _ROCKET.search(str(name or "")):
        return "rocket body/debris"
    if 0.9 <= tle.mean_motion_rev_day <= 1.1 and tle.eccentricity < 0.1:
        return "GEO"
    return "LEO/MEO/HEO"


def default_scene(name: str, tle, *, model=None, brdf=None, attitude=None, cache: dict | None = None) -> Scene:
    """The scene for one object (module docstring), with any of ``model`` (see :func:`load_scene_model`),
    ``brdf`` (see :func:`parse_brdf`; all faces) and ``attitude`` (see :func:`parse_attitude`) overridden.
    ``cache`` (a dict kept by the caller) shares one model object between objects with the same model
    and BRDF, so the shadowed engine keeps one renderer (and one GPU atlas) per model, not per object."""
    kind = object_kind(name, tle)
    if model is None:
        model = "cylinder" if kind == "rocket body/debris" else "box_wing"
    spec = parse_attitude(attitude)
    if spec is None:
        spec = AttitudeSpec("tumble", w0_rad_s=CASE2_W0_RAD_S) if kind == "rocket body/debris" else AttitudeSpec("nadir")
    mat = parse_brdf(brdf)
    key = (model if isinstance(model, str) else id(model), mat)
    obj = None if cache is None else cache.get(key)
    if obj is None:
        obj = _with_material(load_scene_model(model), mat)
        if cache is not None:
            cache[key] = obj
    label = model if isinstance(model, str) else getattr(model, "name", type(model).__name__)
    if label == "box_wing":
        label = "box_wing (Sun-tracking panels)"
    return Scene(obj, spec, kind, str(label), "model materials" if mat is None else f"{mat.brdf.name} {mat.params}")


def _inertia(obj) -> np.ndarray:
    """(3,3) inertia of the model as a uniform solid of unit density (only ratios matter torque-free)."""
    from .shape import Assembly

    mesh = obj.merged.mesh if isinstance(obj, Assembly) else obj.mesh
    return np.asarray(mesh.moment_inertia, dtype=np.float64)


def attitude_quaternions(spec: AttitudeSpec, t_s: np.ndarray, r_m: np.ndarray, v_mps: np.ndarray | None,
                         model=None) -> np.ndarray:
    """Inertial (GCRS) -> body quaternions (n,4) at ``t_s`` seconds after the attitude epoch, for
    object positions / velocities (n,3) (used by "nadir" only)."""
    if spec.kind == "nadir":
        return att.nadir_pointing(r_m, v_mps)[0]
    if spec.kind == "fixed":
        return att.inertially_fixed(np.asarray(spec.q0), t_s)[0]
    if spec.kind == "spin":
        return att.spin(np.asarray(spec.q0), np.asarray(spec.axis_body), spec.rate_rad_s, t_s)[0]
    if spec.kind == "tumble":
        J = _inertia(model) if spec.J is None else np.asarray(spec.J, dtype=np.float64)
        return att.torque_free(np.asarray(spec.q0), np.asarray(spec.w0_rad_s), J, t_s)[0]
    raise InputError(f"unknown attitude kind {spec.kind!r}", field="attitude")


# --------------------------------------------------------------------------- results
@dataclass
class Progress:
    """Reported to the ``progress`` callback at the start of every window (done = 0) and after every
    chunk of exposures: window number ``window`` (0-based) of ``n_windows`` in the run, the object,
    exposures ``done`` of ``total`` in this window."""

    window: int
    n_windows: int
    satnum: int
    name: str
    done: int
    total: int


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

    def table(self) -> Table:
        """One row per finished object (the content of ``simulation.ecsv``)."""
        names = ["satnum", "name", "kind", "model", "attitude", "brdf", "engine", "resolution", "expected_rel_error",
                 "n_windows", "n_exposures", "n_measured", "median_magnitude", "median_snr", "lightcurve"]
        t = Table(rows=[o.row() for o in self.objects], names=names) if self.objects else Table(names=names)
        t.meta["notes"] = list(self.notes)
        t.meta["flag_bits"] = {int(k): v for k, v in FLAG_BITS.items()}
        return t

    def summary(self) -> str:
        """Human-readable lines: one per object."""
        lines = [f"Simulated {len(self.objects)} object(s) at {self.station.name}"
                 + (" (INTERRUPTED: the finished ones are kept)" if self.interrupted else "")]
        lines += [f"  note: {n}" for n in self.notes]
        for o in self.objects:
            r = o.row()
            if o.resolution is not None:
                eng = f"{o.engine} {o.resolution}px (~{o.expected_rel_error:.2%})"
            else:
                eng = o.engine + (" WITHOUT shadows (concave model)" if math.isnan(o.expected_rel_error) else "")
            lines.append(f"  {o.name[:24]:<25}{o.satnum:>6}  {o.kind:<18} {o.n_measured:>5}/{o.n_exposures:<5} "
                         f"measured  median mag {r['median_magnitude']:6.2f}  SNR {r['median_snr']:7.1f}  "
                         f"{o.model}, {o.attitude}, {eng}")
        return "\n".join(lines)


# --------------------------------------------------------------------------- one segment of exposures
def _slug(name: str, satnum: int) -> str:
    s = re.sub(r"[^A-Za-z0-9]+", "_", str(name or "")).strip("_").lower()
    return f"{satnum}_{s}" if s else str(satnum)


def _unit_rows(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1)
    return v / n[:, None], n


def simulate_exposures(obj: orbit.CatalogObject, scene: Scene, t_mid: Time, station, telescope: Telescope,
                       rng: np.random.Generator, *, t_ref: Time) -> tuple[Table, render.LightCurveResult | None]:
    """The light curve of one object at mid-exposure times ``t_mid`` (steps 2-7 of the module
    docstring); ``t_ref`` is the attitude epoch. Returns (table, the engine's result or None when
    nothing needed rendering)."""
    n = len(t_mid)
    cat = orbit.Catalog(list(obj.tles))
    states = orbit.propagate(cat, t_mid, with_velocity=scene.attitude.kind == "nadir")
    frame = constraints.station_frame(t_mid, station)
    res = constraints.evaluate(states, t_mid, station, frame=frame)
    g = res.geometry
    r = g.r_obj_m[0]
    need = g.evaluated[0] & res.valid[0]               # above the limit in darkness: Î is wanted
    ix = np.flatnonzero(need)
    ihat = np.full(n, np.nan)
    irr_true = np.full(n, np.nan)
    phase = np.full(n, np.nan)
    lc = None
    notes = {}
    if ix.size:
        sun_u, d_sun = _unit_rows(frame.r_sun_m[ix] - r[ix])
        obs_u, d_obs = _unit_rows(frame.r_obs_m[ix] - r[ix])
        v = None if states.v_gcrs_mps is None else states.v_gcrs_mps[0][ix]
        q = attitude_quaternions(scene.attitude, (t_mid[ix] - t_ref).to_value(u.s), r[ix], v, scene.model)
        C = att.quat_to_dcm(q)
        sun_b = np.einsum("nij,nj->ni", C, sun_u)
        obs_b = np.einsum("nij,nj->ni", C, obs_u)
        try:
            lc = render.normalized_irradiance(scene.model, sun_b, obs_b, engine="auto")
        except render.GLUnavailableError as exc:       # no GL: facet sum without shadows, said so
            lc = render.normalized_irradiance(scene.model, sun_b, obs_b, engine="convex")
            notes["engine_note"] = f"shadowed engine unavailable ({exc}); convex facet sum WITHOUT shadows"
        ihat[ix] = lc.Ihat
        irr_true[ix] = units.irradiance_from_normalized(lc.Ihat * g.f_sun[0][ix], d_obs,
                                                        sun_distance_au=d_sun / units.AU_M)
        phase[ix] = np.arccos(np.clip(np.einsum("ni,ni->n", sun_u, obs_u), -1.0, 1.0))
    ok = res.observable[0]
    # the sky only matters where something is measured; elsewhere a harmless zenith pointing
    el = np.where(need, g.el_rad[0], 0.5 * np.pi)
    az = np.where(need, g.az_rad[0], 0.0)
    meas, bg = observe.station_light_curve(station, t_mid, az, el, np.where(need, irr_true, 0.0), rng, valid=ok,
                                           telescope=telescope)
    notes["background_terms"] = ", ".join(bg.terms)
    notes["background_skipped"] = "; ".join(f"{k}: {v}" for k, v in bg.skipped.items())
    airmass = np.where(need, ccd.pickering_airmass(0.5 * np.pi - el), np.nan)
    flags = meas.flags.copy()
    nob = ~ok
    flags[nob & ~res.valid[0]] |= FLAG_NO_ORBIT
    flags[nob & ~res.dark] |= FLAG_NOT_DARK
    flags[nob & res.valid[0] & ~res.above[0]] |= FLAG_BELOW_LIMIT
    flags[nob & need & ~res.sunlit[0]] |= FLAG_ECLIPSED
    flags[nob & need & ~res.moon_ok[0]] |= FLAG_MOON
    with np.errstate(invalid="ignore", divide="ignore"):
        mag_err = 2.5 / math.log(10.0) * meas.sigma_e / meas.counts_e
    mag_err = np.where(meas.counts_e > 0, mag_err, np.nan)
    e = u.electron
    tab = Table({
        "time": t_mid,
        "counts": meas.counts_e * e, "counts_err": meas.sigma_e * e, "mean_counts": meas.mean_counts_e * e,
        "irradiance": meas.irradiance_W_m2 * u.W / u.m ** 2, "irradiance_true": irr_true * u.W / u.m ** 2,
        "magnitude": meas.magnitude * u.mag, "magnitude_err": mag_err * u.mag,
        "magnitude_true": observe.magnitude_from_irradiance(irr_true) * u.mag,
        "snr": meas.snr, "flags": flags,
        "Ihat": ihat * u.m ** 2, "f_sun": g.f_sun[0],
        "phase_angle": np.degrees(phase) * u.deg, "range": g.range_m[0] * u.m,
        "elevation": np.degrees(g.el_rad[0]) * u.deg, "azimuth": np.degrees(g.az_rad[0]) * u.deg,
        "moon_sep": np.degrees(g.moon_sep_rad[0]) * u.deg, "airmass": airmass,
        "background": np.where(need, meas.background_e_per_pix, np.nan) * e,
    })
    tab.meta.update(notes)
    return tab, lc


# --------------------------------------------------------------------------- frames
def _write_frames(tab: Table, idx: np.ndarray, obj, station, telescope, rng, out: Path, stem: str) -> list[Path]:
    """FITS frames of the exposures ``idx`` of ``tab`` (:func:`lcsim_core.synth.object_frame`, rate
    tracking: the object a point at the centre, the stars streaking), each written atomically."""
    from . import synth

    dt = telescope.integration_time_s
    cat = orbit.Catalog(list(obj.tles))
    paths = []
    for k in idx:
        t_start = tab["time"][k] - 0.5 * dt * u.s
        ends = t_start + np.array([0.0, 0.5 * dt, dt]) * u.s           # start, mid-exposure (frame centre), end
        r = orbit.propagate(cat, ends, with_velocity=False, interp_tol_m=None).r_gcrs_m[0]
        top = frames.topocentric(r, ends, station.location)
        fr = synth.object_frame(station, rng, t_start=t_start, ra_rad=top.ra_rad, dec_rad=top.dec_rad,
                                az_rad=math.radians(float(tab["azimuth"][k])),
                                el_rad=math.radians(float(tab["elevation"][k])),
                                irradiance_w_m2=float(tab["irradiance_true"][k]), tracking="rate",
                                telescope=telescope, object_name=str(obj.name), norad_id=int(obj.satnum))
        p = out / "frames" / f"{stem}_{k:05d}.fits"
        synth.write_fits(fr, p)
        paths.append(p)
    return paths


# --------------------------------------------------------------------------- plot
def plot_light_curve(tab: Table, title: str = ""):
    """The light-curve figure (:func:`lcsim_core.lightcurve.plot_lightcurve`)."""
    from .lightcurve import plot_lightcurve

    return plot_lightcurve(tab, title)


# --------------------------------------------------------------------------- the night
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
                   progress: Callable[[Progress], None] | None = None, out_dir=None,
                   max_objects: int | None = None, max_exposures: int | None = None) -> NightResult:
    """Simulate the light curves of a night (see the module docstring).

    ``plan_or_catalog``: a :class:`~lcsim_core.plan.NightPlan` (then ``catalog``, the Catalog / TLE list /
    file it was planned from, is required; every window of every object that has one is simulated, the
    objects in the order of their first window) or a catalog (then ``start`` and ``stop`` give one
    interval simulated for every object). ``targets``: satnums or names to simulate instead (with a
    plan, a target without a window is simulated over the darkness, its unobservable exposures flagged).
    ``model``/``brdf``/``attitude``: overrides of the default scene (:func:`default_scene`).
    ``frames``: FITS frames per window (True = 1), spread evenly over the measured exposures.
    ``rng``: numpy Generator for every noisy step. ``progress(Progress)``: called per window and chunk.
    ``out_dir``: where the files go (None: nothing is written). ``max_objects``: simulate at most this
    many objects; ``max_exposures``: at most this many exposures per window (its first ones); both
    caps are reported in ``notes``. A KeyboardInterrupt raises :class:`SimulationInterrupted`.
    """
    if not isinstance(rng, np.random.Generator):
        raise InputError("rng must be a numpy.random.Generator", field="rng")
    n_frames = int(frames)
    if n_frames < 0:
        raise InputError("frames must be >= 0", field="frames")
    for v, name in ((max_objects, "max_objects"), (max_exposures, "max_exposures")):
        if v is not None and int(v) < 1:
            raise InputError(f"{name} must be >= 1", field=name)
    telescope = Telescope.from_station(station)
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
    try:
        for obj, rows, scene in scenes:
            parts, lc_last = [], None
            for win, t0, t1 in rows:
                t_start = time_grid(_whole_second(t0), t1, dt)
                if max_exposures is not None and len(t_start) > max_exposures:
                    capped.append(f"{obj.name} window {win}: {max_exposures} of {len(t_start)}")
                    t_start = t_start[:max_exposures]
                t_mid = t_start + 0.5 * dt * u.s
                total = len(t_mid)
                if progress is not None:
                    progress(Progress(wno, n_windows, obj.satnum, obj.name, 0, total))
                for c0 in range(0, total, CHUNK):
                    tab, lc = simulate_exposures(obj, scene, t_mid[c0:c0 + CHUNK], station, telescope, rng,
                                                 t_ref=t_ref)
                    tab.add_column(np.full(len(tab), win), name="window", index=1)
                    parts.append(tab)
                    lc_last = lc or lc_last
                    if progress is not None:
                        progress(Progress(wno, n_windows, obj.satnum, obj.name, min(c0 + CHUNK, total), total))
                wno += 1
            result.objects.append(_finish_object(obj, scene, rows, parts, lc_last, station, telescope, rng,
                                                 out, n_frames, t_ref, dt))
            if out is not None:
                write_table(result.table(), out / "simulation.ecsv")
    except KeyboardInterrupt:
        result.interrupted = True
        raise SimulationInterrupted(result) from None
    finally:
        if capped:
            result.notes.append(f"windows cut to their first {max_exposures} exposures (cap max_exposures): "
                                + "; ".join(capped))
    return result


def _finish_object(obj, scene, rows, parts, lc, station, telescope, rng, out, n_frames, t_ref, dt) -> ObjectResult:
    """Stack an object's windows, add the metadata, write its files (atomically, each complete)."""
    from astropy.table import vstack

    notes = {}
    for p in parts:                              # the chunks' notes, each value once, in order
        for k, v in p.meta.items():
            notes.setdefault(k, [])
            if v and v not in notes[k]:
                notes[k].append(v)
        p.meta.clear()
    tab = vstack(parts) if len(parts) > 1 else parts[0]
    tab.meta.update({k: " | ".join(v) for k, v in notes.items()})
    age = (tab["time"][0] - obj.tles[-1].epoch).to_value(u.day) if obj.tles else np.nan
    meas = int(np.isfinite(np.asarray(tab["counts"], float)).sum())
    tab.meta.update({
        "satnum": int(obj.satnum), "name": str(obj.name), "station": station.name, "kind": scene.kind,
        "model": scene.model_label, "brdf": scene.brdf_label, "attitude": scene.attitude.describe(),
        "attitude_epoch": t_ref.utc.isot, "engine": lc.engine if lc else "none (nothing to render)",
        "resolution": None if lc is None else lc.resolution,
        "expected_rel_error": None if lc is None else float(lc.expected_rel_error),
        "exposure_s": dt, "cadence_s": dt, "time": "UTC at mid-exposure",
        "windows": [f"{w}: {a.utc.isot} .. {b.utc.isot}" for w, a, b in rows],
        "element_age_days": float(age),
        "flag_bits": {int(k): v for k, v in FLAG_BITS.items()},
        "irradiance": "at the aperture, outside the atmosphere (SINT at the airmass applied and removed)",
    })
    res = ObjectResult(obj.satnum, str(obj.name), scene.kind, scene.model_label, scene.attitude.describe(),
                       scene.brdf_label, lc.engine if lc else "none", None if lc is None else lc.resolution,
                       0.0 if lc is None else float(lc.expected_rel_error), len(rows), len(tab), meas, tab)
    if out is None:
        return res
    stem = _slug(obj.name, obj.satnum)
    if n_frames:
        frame_paths = []
        for w, _, _ in rows:
            cand = np.flatnonzero((np.asarray(tab["window"]) == w) & np.isfinite(np.asarray(tab["counts"], float)))
            if cand.size:
                pick = cand[np.unique(np.linspace(0, cand.size - 1, min(n_frames, cand.size)).round().astype(int))]
                frame_paths += _write_frames(tab, pick, obj, station, telescope, rng, out, stem)
        res.paths["frames"] = frame_paths
    res.paths["lightcurve"] = write_table(tab, out / f"{stem}.ecsv")
    title = (f"{obj.name} ({obj.satnum}) from {station.name}: {scene.model_label}, {scene.attitude.describe()}, "
             f"{dt:g} s exposures")
    res.paths["plot"] = save_figure(plot_light_curve(tab, title), out / f"{stem}.png", dpi=110)
    return res
