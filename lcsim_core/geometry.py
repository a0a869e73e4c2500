"""One scene geometry per chunk of exposures: computed once, handed to every later step.

:func:`scene_geometry` evaluates, for one object at n exposure times, everything the constraints, the sky
model, the light-curve engines, the stamp measurement and the frame synthesis need, and nothing twice:

- the station frame (:func:`lcsim_core.constraints.station_frame`: station position, GCRS -> ENU, the Sun
  and the Moon, each from SPICE once);
- the object's GCRS position and velocity (SGP4, :func:`lcsim_core.orbit.propagate`);
- the observer constraints (:func:`lcsim_core.constraints.evaluate` on that frame): elevation, range,
  azimuth, Moon separation, penumbra fraction f_Sun and the masks;
- the unit vectors object -> Sun and object -> observer (GCRS), the velocity direction, the Sun
  distance and the phase angle;
- the pointing used for the sky (the object where it is above the limit in darkness, the zenith
  elsewhere, where nothing is measured), its line of sight in GCRS and ENU and its airmass (Pickering,
  evaluated once for the sky, the extinction and the output column);
- after :meth:`SceneGeometry.with_attitude`: the attitude quaternions and the body-frame Sun and observer
  unit vectors (where Î is wanted).

Every array has the time axis first, (n,) or (n, 3); directions are geometric (no light time, no
aberration), as in the constraints.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from . import ccd, constraints, sky
from .constraints import ConstraintResult, StationFrame

__all__ = ["SceneGeometry", "scene_geometry", "unit_rows"]


def unit_rows(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit vectors, norms) of the rows of ``v`` (n, 3)."""
    n = np.linalg.norm(v, axis=-1)
    return v / n[:, None], n


@dataclass(frozen=True)
class SceneGeometry:
    """The geometry of one object at n exposure times (see the module docstring). Angles in rad, SI.

    ``need``: valid orbit, above the limit, station dark (where Î is wanted); ``observable``: every
    constraint passed. ``sun_gcrs``/``obs_gcrs`` object -> Sun / observer unit vectors, ``vel_gcrs`` the
    velocity direction (NaN where SGP4 failed); ``sun_dist_m``, ``obs_dist_m`` (|r_obs - r|), ``range_m``
    (the constraints' elevation range), ``phase_rad``.
    ``pointing_az_rad``/``pointing_el_rad``: the sky's line of sight, ``los_gcrs``/``los_enu`` its unit
    vector, ``airmass`` its Pickering airmass. ``quaternion`` (GCRS -> body, scalar last), ``sun_body`` and
    ``obs_body``: None until :meth:`with_attitude`, then NaN where Î is not wanted.
    """

    times: Any
    frame: StationFrame
    result: ConstraintResult
    r_obj_m: np.ndarray
    v_obj_mps: np.ndarray | None
    need: np.ndarray
    observable: np.ndarray
    el_rad: np.ndarray
    az_rad: np.ndarray
    range_m: np.ndarray
    moon_sep_rad: np.ndarray
    f_sun: np.ndarray
    sun_gcrs: np.ndarray
    obs_gcrs: np.ndarray
    vel_gcrs: np.ndarray
    sun_dist_m: np.ndarray
    obs_dist_m: np.ndarray
    phase_rad: np.ndarray
    pointing_az_rad: np.ndarray
    pointing_el_rad: np.ndarray
    los_gcrs: np.ndarray
    los_enu: np.ndarray
    airmass: np.ndarray
    quaternion: np.ndarray | None = None
    sun_body: np.ndarray | None = None
    obs_body: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.need)

    @property
    def ix(self) -> np.ndarray:
        """Indices where Î is wanted (``need``)."""
        return np.flatnonzero(self.need)

    def with_attitude(self, q_need: np.ndarray) -> "SceneGeometry":
        """A copy with the attitude ``q_need`` (len(ix), 4), GCRS -> body, at the ``need`` times: the
        quaternion column and the body-frame unit vectors (NaN elsewhere)."""
        from .attitude import quat_to_dcm

        ix = self.ix
        n = len(self)
        q = np.full((n, 4), np.nan)
        sun_b = np.full((n, 3), np.nan)
        obs_b = np.full((n, 3), np.nan)
        if ix.size:
            C = quat_to_dcm(q_need)
            q[ix] = q_need
            sun_b[ix] = np.einsum("nij,nj->ni", C, self.sun_gcrs[ix])
            obs_b[ix] = np.einsum("nij,nj->ni", C, self.obs_gcrs[ix])
        return replace(self, quaternion=q, sun_body=sun_b, obs_body=obs_b)


def scene_geometry(states, t, station, *, frame: StationFrame | None = None) -> SceneGeometry:
    """The :class:`SceneGeometry` of the first object of ``states`` (an OrbitStates, positions (1, n, 3))
    at times ``t`` from ``station``. ``frame``: a :func:`~lcsim_core.constraints.station_frame` for the same
    times (computed here when None)."""
    frame = constraints.station_frame(t, station) if frame is None else frame
    res = constraints.evaluate(states, t, station, frame=frame)
    g = res.geometry
    r = g.r_obj_m[0]
    v = None if getattr(states, "v_gcrs_mps", None) is None else states.v_gcrs_mps[0]
    need = g.evaluated[0] & res.valid[0]                   # above the limit in darkness: Î is wanted
    with np.errstate(invalid="ignore"):
        sun_u, d_sun = unit_rows(frame.r_sun_m - r)
        obs_u, d_obs = unit_rows(frame.r_obs_m - r)
        vel_u = np.full_like(r, np.nan) if v is None else unit_rows(v)[0]
        phase = np.arccos(np.clip(np.einsum("ni,ni->n", sun_u, obs_u), -1.0, 1.0))
    # the sky only matters where something is measured; elsewhere a harmless zenith pointing
    el = np.where(need, g.el_rad[0], 0.5 * np.pi)
    az = np.where(need, g.az_rad[0], 0.0)
    los_enu, los_gcrs = sky.los_vectors(az, el, frame.gcrs_to_enu)
    return SceneGeometry(t, frame, res, r, v, need, res.observable[0], g.el_rad[0], g.az_rad[0], g.range_m[0],
                         g.moon_sep_rad[0], g.f_sun[0], sun_u, obs_u, vel_u, d_sun, d_obs, phase, az, el, los_gcrs,
                         los_enu, ccd.pickering_airmass(0.5 * np.pi - el))
