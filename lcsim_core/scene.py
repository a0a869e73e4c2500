"""The scene vocabulary of a simulation: what an object looks like and how it turns.

- models: :func:`bundled_models`, :func:`load_scene_model` (a bundled name, ``box_wing`` with Sun-tracking
  panels, or an ``.obj`` path);
- attitudes: :class:`AttitudeSpec` and :func:`parse_attitude` (``nadir``, ``fixed[:q]``,
  ``spin[:rate[:axis]]``, ``tumble[:w0[:J]]``), :func:`attitude_quaternions`;
- materials: :func:`parse_brdf` (``NAME:KEY=VALUE,...`` over every face);
- defaults per object: :func:`object_kind` and :func:`default_scene` (GEO -> the box-wing, nadir-pointing
  with Sun-tracking panels; rocket bodies and debris -> the tumbling cylinder, thesis Case 2 rates; every
  other object -> the box-wing nadir-pointing, a guess: real attitudes differ).

Strings come from the command line or the app; every parser raises :class:`~lcsim_core.errors.InputError`
naming the option.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from . import attitude as att
from .errors import InputError, InternalError
from .paths import MODEL_DIR

__all__ = ["AttitudeSpec", "parse_attitude", "parse_brdf", "bundled_models", "load_scene_model", "Scene",
           "object_kind", "default_scene", "attitude_quaternions", "CASE2_W0_RAD_S", "DEFAULT_SPIN_DEG_S"]

#: Thesis Table 2.5 (Case 2) tumbling rates, rad/s, the default for rocket bodies and debris.
CASE2_W0_RAD_S = (0.00707107, 0.0, 0.00707107)
#: Default rate of ``spin`` without a rate, deg/s.
DEFAULT_SPIN_DEG_S = 1.0
_ROCKET = re.compile(r"(R/B|\bDEB\b)", re.IGNORECASE)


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
        key, val = key.strip(), val.strip()
        if not eq or not key or not val:
            raise InputError(f"cannot read BRDF parameter {item!r}; expected KEY=NUMBER or KEY=WORD "
                             "(e.g. fresnel=full)", field="brdf")
        try:
            params[key] = float(val)
        except ValueError:          # a word option such as cook_torrance's fresnel=full
            params[key] = val
        if isinstance(params[key], float) and not math.isfinite(params[key]):
            raise InputError(f"BRDF parameter {key} must be finite, got {val!r}", field="brdf")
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
    raise InternalError(f"unknown attitude kind {spec.kind!r} (parse_attitude makes only nadir, fixed, spin, tumble)")
