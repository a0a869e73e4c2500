"""Light curve engines: normalized irradiance Î (m²) from body-frame Sun and observer directions.

Î is the irradiance at 1 m from the object per W/m² of sunlight (thesis 2.33);
:mod:`lcsim_core.units` turns it into W/m² and magnitudes.

Two engines:

- ``convex``: the facet sum of thesis 2.35, Î_j = Σ_i a_i f_r,i (N_i·L_j)+ (N_i·O_j)+ = G a,
  with per-face BRDFs (:func:`lcsim_core.brdf.reflected_sum`). Exact for convex meshes
  (no face can shadow another); no rendering. Parts turning relative to the bus are
  handled by rotating L and O into each part's frame.
- ``shadowed``: shadow mapping on the GPU through moderngl (a standalone EGL context;
  Mesa llvmpipe when there is no GPU), thesis 2.1.11.4, Alg. 1 and 4. For a batch of
  time steps, every step gets one tile of an atlas: a Sun-view orthographic depth
  pass (Alg. 1) into a depth atlas, then an observer-view pass (Alg. 4) into a float32
  atlas whose pixels hold f_r (N·L) with the shadow test. A pixel of the observer view
  covers (2R / r)² m² of the image plane, R the bounding radius that sets the
  orthographic half-width and r the tile resolution (this replaces the garbled 2.42);
  the projection supplies the N·O factor, so Î_j = (2R/r)² Σ pixels (2.43 with float
  pixels instead of 8-bit ones). The per-tile sums are reduced on the GPU by building
  the atlas' mipmaps: with power-of-two tiles, level log2(r) holds one texel per tile,
  the tile's mean.

  Shadow acne: for closed meshes the Sun pass draws back faces only, so a lit face is
  compared with the far side of its own part; a slope-scaled bias covers the rest.
  The hardware 2×2 percentage-closer filter smooths shadow edges, and 4× MSAA in the
  observer pass (the default) samples silhouette and face edges at 4 points per pixel.

  That is the ``pixel`` method. The ``facet`` method (GL 4.3 storage buffers) replaces
  the shading pass: Î_j = Σ_i a_i G_ij f_ij with the exact float64 G of the convex engine
  and f_ij the visible-and-lit fraction of face i, formed as the exact unshadowed sum
  minus the deficit of the faces with f < 1, so a fully lit and visible face adds its
  exact facet term and the error lives in the partly covered faces. Passes per batch: a
  Sun depth pass of the front faces and one of the back faces (closed meshes); an
  observer face-ID pass whose fragment shader also counts every fragment of every lit
  face, hidden or not (ids.frag); a counting pass with the ID pass's depth buffer that
  adds, per visible fragment, its shadow visibility (count.frag: lit = in front of the
  back-face map, and of the front-face map within a slope-scaled bias, looked up one
  texel x (1 - N.L) off the face along N); and one centroid point per face too small or
  too edge-on to be sure of a fragment (cen.vert/cen.frag). The (step, face) counts come
  back from a storage buffer; the per-step error estimate sums, over partly covered
  faces, a share of a_i G_ij set by penumbra fragments, the hidden/seen split and the
  centroid samples' doubts (constants fitted on half of tests/render_cases.py, checked
  on the other half in tests/bench/bench_render.py --concave). :func:`normalized_irradiance`
  reports, for both methods, a two-resolution estimate instead (:func:`two_resolution_estimate`:
  a second render at half the resolution, compared face by face or block by block; fitted on
  development shapes, checked on held-out ones against the exact clip engine in
  tests/bench/bench_estimate.py) and, per call, the call's RMS and worst-step error from the same
  two renders (``call_error_rms``, ``call_error_max``: :func:`call_error_estimate`, checked on calls
  of held-out shapes, tests/bench/results/render_call_estimate.md) or, with estimate="checked" (the
  default where the clip engine runs compiled), from a spot check: a few of the call's steps computed again by the exact
  clip engine (:func:`spot_check_estimate`, tests/bench/results/render_spot.md). The BRDF is evaluated in
  numpy only (the GLSL registry is used by the pixel method), so a new BRDF needs nothing
  here for the facet method.

A third engine, ``clip`` (:mod:`lcsim_core.clip`), computes the visible-and-lit fractions
exactly by clipping shadow and occlusion polygons (no GL): exact to round-off on any mesh. Its
narrow phase is compiled (:mod:`lcsim_core.clipkernel`, numba) for single concave meshes and
assemblies with concave parts, and numpy/GEOS for assemblies of convex parts (the night's
box-wing, where few part pairs meet); at ~10^3 faces it runs several times faster than the
raster methods on llvmpipe, at ~10^4 faces with deep self-occlusion slower
(tests/bench/results/render_clip.md, render_clip_speed.md).

:func:`normalized_irradiance` picks the engine: convex meshes never render, every other object
takes the exact clip engine (the shadowed engine when a resolution, method or samples is asked
for, or without numba); the result's ``reason`` says which and why.
:func:`fidelity_irradiance` chooses, per exposure, the cheapest facet resolution (or an
interpolation between rendered exposures) whose error stays under a fraction of that
exposure's photometric sigma, and reports what it decided and why.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from lcsim_core.brdf import reflected_sum, default_tangents
from lcsim_core.errors import InputError, LcsimError
from lcsim_core.shape import Assembly, Shape

__all__ = ["LightCurveResult", "normalized_irradiance", "convex_irradiance", "ShadowRenderer",
           "fidelity_irradiance", "exact_facet_sum", "FIDELITY_RESOLUTIONS", "DEFAULT_METHOD",
           "reference_irradiance", "evaluate_glsl_brdf", "gl_unavailable_reason", "GLUnavailableError",
           "DEFAULT_RESOLUTION", "DEFAULT_SAMPLES", "expected_error", "two_resolution_estimate",
           "two_resolution_terms", "call_error_estimate", "call_units", "call_floor", "spot_check_count",
           "spot_check_steps", "spot_check_estimate"]

_SHADER_DIR = Path(__file__).resolve().parent / "shaders"
MAX_PARTS = 8
MAX_MATS = 32
#: Tile resolution the shadowed engine uses unless told (and MSAA samples of its pixel
#: method). What it achieves is measured, per shape, in tests/bench/bench_render.py
#: (RESULTS.md); :func:`fidelity_irradiance` picks the resolution per exposure instead.
DEFAULT_RESOLUTION = 128
DEFAULT_SAMPLES = 4
#: Shadowed-engine method unless told. "pixel" stays the default: on the box-wing (thin
#: Sun-tracking panels, the night's model) the facet method at 128 px errs about 3x more
#: (mean 1.1 % against 0.37 %, tests/bench/bench_render.py) although it runs faster and on
#: most of the concave test set it is several times more accurate; "facet" is the method
#: with a per-step error estimate, which :func:`fidelity_irradiance` needs.
DEFAULT_METHOD = "pixel"
_ATLAS_MAX = 4096     # atlas side, pixels (tiles per batch = (4096 / r)^2)
_COUNT_BYTES = 1 << 26   # facet method: most bytes of (step, face) counts per batch
#: facet method error model (fraction of a face's a_i G_ij): per penumbra fragment and per
#: sqrt(pixels) of a partly hidden face, relative to its fragment count (calibrated in
#: tests/bench/bench_render.py on development shapes, checked on held-out ones)
ERR_PENUMBRA = 0.25
ERR_EDGE = 1.0
#: ... and of a face with no fragment, judged by its centroid sample: decided, undecided
ERR_SUBPIXEL = 0.1
ERR_UNDECIDED = 0.5
#: facet method shadow test: lookup offset along the normal (Sun-view texels, times 1 - N.L),
#: slope bias of the back-face test and of the front-face test (texels per unit tan(incidence));
#: swept on the concave set and the box-wing against the ray cast, and for acne on the gem
FACET_NORMAL_OFFSET = 1.0
FACET_NORMAL_OFFSET_OPEN = 1.0
FACET_BIAS_SLOPE = 0.1
FACET_BIAS_FRONT = 1.5
#: two-resolution error estimate: blocks per tile side over which the pixel method's two
#: images are compared
EST_BLOCKS = 16
#: (A, B, C) of :func:`two_resolution_estimate` per method and resolution (the nearest in log2 is
#: used), fitted by ``tests/bench/bench_estimate.py --fit`` on the development shapes only
#: (results/render_estimate_fit.md)
EST_CONSTANTS = {
    "pixel": {64: (1.5271, 1.1454, 0.0), 128: (2.3051, 0.5763, 0.0), 256: (2.5824, 0.6456, 0.0),
              512: (3.0362, 0.7591, 0.0)},
    "facet": {64: (2.533, 1.2665, 0.2533), 128: (0.9418, 0.7064, 0.2355), 256: (1.2029, 0.6014, 0.6014),
              512: (2.3274, 0.5818, 0.1164)}}
#: per-call estimate (:func:`call_error_estimate`): weight of the difference of the two renders'
#: totals against the block- or face-level differences, u_j = sqrt(V_j + (beta D_j)^2)
CALL_EST_BETA = 3.0
#: ... for the RMS statement, per method and resolution: chosen on the development shapes only, as
#: the beta of (0, 1, 2, 3, 5, 8, 20) whose fitted estimate sits tightest (lowest median estimate /
#: actual) over the development calls at the fit's coverage (the worst-step statement keeps
#: CALL_EST_BETA); results/render_call_estimate_fit.md
CALL_EST_BETA_RMS = {"pixel": {128: 1.0, 256: 3.0, 512: 2.0}, "facet": {128: 2.0, 256: 3.0, 512: 3.0}}
#: (k_rms, k_max) of :func:`call_error_estimate` per method and resolution (the nearest in log2 is
#: used), fitted by ``tests/bench/bench_estimate.py --calls --fit`` on the development shapes only
#: (results/render_call_estimate_fit.md: the per-step fit's five and the first fresh set, taken in
#: after a fit on the five alone covered only 75-94 % of the pixel method's calls on new shapes,
#: results/render_call_estimate_fit5_check.md); checked on held-out shapes by ``--calls``
CALL_EST_CONSTANTS = {
    "pixel": {128: (1.6772, 0.6955), 256: (0.4969, 0.6573), 512: (0.6121, 0.482)},
    "facet": {128: (0.7506, 0.5808), 256: (0.4194, 0.5148), 512: (0.4285, 0.4957)}}

#: spot check (estimate="checked", :func:`spot_check_estimate`): a call of n steps has
#: k = min(n, max(SPOT_MIN, ceil(SPOT_SQRT sqrt(n)))) of its steps computed again by the exact clip
#: engine, SPOT_TOP of them the steps of largest two-resolution term u_j, the rest drawn at random
#: (without replacement, seed SPOT_SEED: the same call gets the same statement) from the others
SPOT_MIN, SPOT_SQRT, SPOT_TOP, SPOT_SEED = 8, 3.0, 0.5, 20261215
#: (c_rms, c_max) of :func:`spot_check_estimate` per method and resolution (the nearest in log2 is
#: used), fitted by ``tests/bench/bench_estimate.py --spot --fit`` on the development shapes only
#: (results/render_spot_fit.md); checked on held-out shapes by ``--spot`` (results/render_spot.md)
SPOT_CONSTANTS = {
    "pixel": {128: (1.331, 1.571), 256: (1.4504, 1.7412), 512: (1.2848, 1.4838)},
    "facet": {128: (1.4206, 2.1229), 256: (1.3063, 1.9374), 512: (1.4036, 1.8781)}}


class GLUnavailableError(LcsimError):
    """No OpenGL 3.3 context could be made (no EGL); the shadowed engine cannot run."""


@dataclass
class LightCurveResult:
    """Normalized irradiance per time step and how it was computed.

    ``Ihat`` (n,) m²; ``engine`` "convex" or "shadowed"; ``resolution`` tile side in
    pixels (None for convex); ``expected_rel_error`` the expected relative error of
    the total Î against an exact computation (0 for convex on a convex mesh; the shadowed engine:
    ``call_error_max`` where the spot check ran (the default with the compiled clip engine); else
    facet method the largest per-step estimate over max(Î, 0.1 median Î), the bench's metric; pixel
    method ``call_error_max`` of the two-resolution estimate, else the bench-fitted
    :func:`expected_error`);
    ``shadow_pass`` whether the Sun depth pass ran; ``timings`` seconds per stage.

    Error statements, in the metric e_j = |Î_j - Î_exact,j| / max(Î_exact,j, 0.1 median Î_exact)
    (the median over the call's steps, :func:`call_floor`): ``error_estimate`` per step (m²; the
    shadowed engine's two-resolution estimate covers ~97 % of steps at a median of 5.5-8.9x the
    actual error, tests/bench/results/render_estimate.md: a per-step estimate cannot be tighter than
    ~2.9x at 95 %); ``call_error_rms`` and ``call_error_max`` per call: this call's RMS over its steps
    and its worst step. With estimate="checked" (the default where the clip engine runs compiled) from
    a spot check against the exact clip engine (:func:`spot_check_estimate`,
    results/render_spot.md: on 22 shapes held out from its fitting, 128-512 px, both methods, the RMS
    statement covers 98.0-99.1 % of the calls at a median of 1.3-1.5x the actual RMS, the worst-step
    statement 97.0-98.8 % at 1.5-2.1x; on the four shapes built last, the clean check, 95.5-99.5 % and
    93.4-100 %); with "two-resolution" from the two renders alone (:func:`call_error_estimate`,
    results/render_call_estimate.md: 95-99 % of the calls of six held-out shapes at 2.3-3.1x, but only
    75-94 % for the pixel method on shapes built after its fit). ``expected_rel_error`` is
    a worst-step statement too: ``call_error_max`` where the spot check ran (both methods) and for the
    pixel method with the two-resolution estimate; the pixel method without either, a fitted mean over
    random geometries of many shapes (:func:`expected_error`, not from the scene: it was below the
    call's mean error on 41-46 % of held-out calls); the facet method otherwise, the largest per-step
    estimate over max(Î, 0.1 median Î) (covers the call's worst step on 94-98 % of held-out calls at
    3.6-4.4x).
    """

    Ihat: np.ndarray
    engine: str
    resolution: int | None
    expected_rel_error: float
    shadow_pass: bool = False
    timings: dict = field(default_factory=dict)
    #: (n,) error estimate per step, m² (shadowed engine, both methods: the two-resolution
    #: estimate, :func:`two_resolution_estimate`, unless ``estimate=`` said otherwise; the clip
    #: engine: its round-off bound; 0 for the convex engine on a convex mesh; None where there
    #: is none)
    error_estimate: np.ndarray | None = None
    #: "facet" or "pixel" for the shadowed engine, None for convex
    method: str | None = None
    #: what :func:`fidelity_irradiance` decided per step and why (None for a plain call)
    decisions: dict | None = None
    #: why this engine was used (engine="auto" says what it chose and on what grounds)
    reason: str | None = None
    #: statement of this call's RMS over its steps of the metric error
    #: e_j = |Î_j - Î_exact,j| / max(Î_exact,j, 0.1 median_k Î_exact,k) (the median over this call's
    #: steps, :func:`call_floor`). Shadowed engine, estimate="checked" (:func:`spot_check_estimate`):
    #: sqrt(mean_j e_j^2) <= call_error_rms on 98.0-99.1 % of the calls of 22 held-out shapes at
    #: 128-512 px (95.5-99.5 % on the four built last), a median 1.3-1.5x the actual; estimate=
    #: "two-resolution" (:func:`call_error_estimate`): 97-99 % on six held-out shapes but 81-94 % (pixel
    #: method) on four built after its fit, an estimate rather than a bound. Clip engine: its round-off
    #: bound; 0 for the convex engine on a convex mesh; None otherwise
    call_error_rms: float | None = None
    #: the same for this call's worst step: max_j e_j <= call_error_max: checked 97.0-98.8 % of the
    #: held-out calls (93.4-100 % on the four built last) at a median 1.5-2.1x; two-resolution 95-100 %
    #: of the six held-out shapes' calls (76-94 % pixel on later shapes)
    call_error_max: float | None = None
    #: steps of this call computed again by the exact clip engine for the per-call statements
    #: (estimate="checked", :func:`spot_check_estimate`); None where there was no spot check
    call_checked: int | None = None


# --------------------------------------------------------------------------- inputs


def _dirs(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"expected (n,3) unit vectors, got shape {np.shape(x)}", field=name)
    nrm = np.linalg.norm(a, axis=1)
    if not np.all(np.isfinite(a)) or np.any(np.abs(nrm - 1.0) > 1e-6):
        raise InputError("vectors must be finite unit vectors (normalise them first)", field=name)
    return a


def _parts(obj, sun: np.ndarray, part_rotations):
    """(shape merged, face_part (m,), pivots (P,3), rotations (P,n,3,3) or None for identity)."""
    if isinstance(obj, Shape):
        if part_rotations is not None:
            raise InputError("part_rotations given for a single Shape", field="part_rotations")
        return obj, np.zeros(obj.n_faces, dtype=np.int64), np.zeros((1, 3)), None
    if not isinstance(obj, Assembly):
        raise InputError(f"expected a Shape or Assembly, got {type(obj).__name__}", field="shape")
    rot = obj.rotations(sun) if part_rotations is None else np.asarray(part_rotations, dtype=np.float64)
    if rot.shape != (obj.n_parts, len(sun), 3, 3):
        raise InputError(f"part_rotations shape {rot.shape}, expected {(obj.n_parts, len(sun), 3, 3)}",
                         field="part_rotations")
    return obj.merged, obj.face_part, obj.pivots, rot


# --------------------------------------------------------------------------- convex engine


def convex_irradiance(obj, sun_body, obs_body, part_rotations=None) -> np.ndarray:
    """Î (n,) m² by the facet sum 2.35, no shadows (exact for a convex mesh).

    For an :class:`Assembly`, each part's faces see L and O rotated into the part's
    frame (R_p^T L): the same as turning its normals, without per-time normals.
    """
    L = _dirs(sun_body, "sun_body")
    O = _dirs(obs_body, "obs_body")
    if L.shape != O.shape:
        raise InputError(f"sun_body {L.shape} and obs_body {O.shape} differ", field="obs_body")
    shape, face_part, _, rot = _parts(obj, L, part_rotations)
    # one material for every face: passed as one (the same single group, without hashing m faces)
    one = len(shape.materials) == 1
    mats = shape.materials[0] if one else shape.face_materials()
    if rot is None:
        return reflected_sum(shape.normals, L, O, mats, shape.areas)
    out = np.zeros(len(L))
    for p in range(rot.shape[0]):
        ix = np.flatnonzero(face_part == p)
        Lp = np.einsum("nji,nj->ni", rot[p], L)
        Op = np.einsum("nji,nj->ni", rot[p], O)
        out += reflected_sum(shape.normals[ix], Lp, Op, mats if one else [mats[i] for i in ix], shape.areas[ix])
    return out


# --------------------------------------------------------------------------- ray-cast reference


def _ray_intersector(mesh):
    """trimesh's Embree intersector when embreex is installed, else its pure-numpy one."""
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector
        return RayMeshIntersector(mesh)
    except Exception:  # embreex missing: the slow, exact trimesh intersector
        from trimesh.ray.ray_triangle import RayMeshIntersector
        return RayMeshIntersector(mesh)


def _subtriangle_centroids(level: int) -> np.ndarray:
    """Barycentric centroids (4**level, 3) of the congruent sub-triangles of a triangle
    split ``level`` times into 4: equal-area sample points (a midpoint rule)."""
    n = 2 ** level
    pts = []
    for i in range(n):
        for j in range(n - i):
            pts.append(((i + 1 / 3) / n, (j + 1 / 3) / n))          # upright sub-triangle
            if i + j < n - 1:
                pts.append(((i + 2 / 3) / n, (j + 2 / 3) / n))      # inverted sub-triangle
    uv = np.array(pts)
    return np.column_stack([1.0 - uv.sum(axis=1), uv])


def reference_irradiance(obj, sun_body, obs_body, part_rotations=None, level: int = 3) -> np.ndarray:
    """Î (n,) m² by ray casting: the independent reference for the shadowed engine.

    Every face lit and facing the observer (2.34 horizon checks) is sampled at the
    4**level equal-area sub-triangle centroids; a sample counts when a ray towards the
    Sun and one towards the observer (from 1e-6 R off the surface) both escape the mesh
    (δ_ss = δ_os = 0 of 2.34, per point instead of per face). Î_j = Σ_i a_i G_ij f_ij,
    f_ij the visible fraction of face i. Rigid parts are posed per step. Uses
    trimesh ray casting (Embree through embreex when installed).
    """
    import trimesh
    from lcsim_core.brdf import reflectance_matrix

    L = _dirs(sun_body, "sun_body")
    O = _dirs(obs_body, "obs_body")
    shape, face_part, pivots, rot = _parts(obj, L, part_rotations)
    n, m = len(L), shape.n_faces
    mats = shape.face_materials()
    if rot is None:
        rot = np.broadcast_to(np.eye(3), (1, n, 3, 3))
    G = np.empty((n, m))
    for p in range(rot.shape[0]):
        ix = np.flatnonzero(face_part == p)
        Lp = np.einsum("nji,nj->ni", rot[p], L)
        Op = np.einsum("nji,nj->ni", rot[p], O)
        G[:, ix] = reflectance_matrix(shape.normals[ix], Lp, Op, [mats[i] for i in ix])
    bary = _subtriangle_centroids(level)
    tri_ref = shape.vertices[shape.faces]                                  # (m,3,3)
    radius = float(np.linalg.norm(tri_ref.reshape(-1, 3), axis=1).max()) + \
        float(np.linalg.norm(pivots, axis=1).max())
    eps = 1e-6 * radius
    static = rot.shape[0] == 1 and np.allclose(rot[0], np.eye(3))
    inter = _ray_intersector(shape.mesh) if static else None
    out = np.zeros(n)
    for j in range(n):
        if static:
            tri, normals = tri_ref, shape.normals
        else:
            R = rot[:, j][face_part]                                        # (m,3,3)
            piv = pivots[face_part][:, None, :]
            tri = piv + np.einsum("mab,mvb->mva", R, tri_ref - piv)
            normals = np.einsum("mab,mb->ma", R, shape.normals)
            inter = _ray_intersector(trimesh.Trimesh(tri.reshape(-1, 3), np.arange(3 * m).reshape(m, 3),
                                                     process=False))
        act = np.flatnonzero(G[j] > 0.0)
        if len(act) == 0:
            continue
        pts = np.einsum("kv,mva->mka", bary, tri[act]) + eps * normals[act][:, None, :]
        pts = pts.reshape(-1, 3)
        k = len(bary)
        lit = ~inter.intersects_any(pts, np.broadcast_to(L[j], pts.shape))
        seen = ~inter.intersects_any(pts, np.broadcast_to(O[j], pts.shape))
        frac = (lit & seen).reshape(len(act), k).mean(axis=1)
        out[j] = np.sum(shape.areas[act] * G[j, act] * frac)
    return out


# --------------------------------------------------------------------------- GL context
#: Per-thread GL state: the context and the renderer cache. A GL context belongs to the thread that made it,
#: so each worker thread (the Qt app's, the command line's main thread) gets its own; nothing is shared.
_LOCAL = threading.local()


def _context():
    """This thread's standalone GL context (made on first use). An EGL context is current in the thread
    that made it, so each thread gets its own: a second thread using the first one's context fails
    ("cannot create buffer"). Programs and framebuffers are cached per context."""
    ctx = getattr(_LOCAL, "context", None)
    if ctx is None:
        try:
            import moderngl
            try:      # 4.3 for the facet method's storage buffers; llvmpipe gives 4.5
                ctx = moderngl.create_standalone_context(backend="egl", require=430)
            except Exception:
                ctx = moderngl.create_standalone_context(backend="egl", require=330)
        except Exception as exc_egl:  # no EGL library or no device
            raise GLUnavailableError(f"no OpenGL 3.3 context through EGL: {exc_egl}") from exc_egl
        _LOCAL.context = ctx
    return ctx


@lru_cache(maxsize=4)
def _parking_fbo(ctx):
    return ctx.framebuffer(color_attachments=[ctx.renderbuffer((1, 1), 1, dtype="f4")])


def _park(ctx) -> None:
    """Bind a framebuffer that is never released. Call before releasing the bound one:
    moderngl re-binds the bound framebuffer after making a new one, and a deleted name
    there raises GL_INVALID_OPERATION."""
    _parking_fbo(ctx).use()


def gl_unavailable_reason() -> str | None:
    """None when a GL context can be made, else why not (for skips and messages)."""
    try:
        _context()
    except GLUnavailableError as exc:
        return str(exc)
    return None


def _source(*names: str, defines: dict | None = None, version: int = 330) -> str:
    head = f"#version {version}\n" + "".join(f"#define {k} {v}\n" for k, v in (defines or {}).items())
    return head + "\n".join((_SHADER_DIR / n).read_text() for n in names)


_DEFINES = {"MAX_PARTS": MAX_PARTS, "MAX_MATS": MAX_MATS}

#: lcsim_core.brdf registry name -> GLSL model id in shaders/brdf.glsl
_GLSL_MODEL = {"lambertian": 0, "phong": 1, "phong_modified": 2, "blinn_phong": 3, "glossy": 4,
               "cook_torrance": 5, "oren_nayar": 7, "ashikhmin_shirley": 8, "lambert_mirror": 9,
               "gaussian_panel": 10}


def glsl_material(brdf) -> tuple[int, tuple, tuple]:
    """(model id, p, q) uniforms for one BRDF instance; InputError for a model without GLSL."""
    name = brdf.name
    if name not in _GLSL_MODEL:
        raise InputError(f"BRDF {name!r} has no GLSL implementation; known: {sorted(_GLSL_MODEL)}",
                         field="brdf")
    P = brdf.params
    cd, cs = P.get("C_d", 0.0), P.get("C_s", 0.0)
    mid = _GLSL_MODEL[name]
    if name in ("phong", "phong_modified", "blinn_phong"):
        p = (cd, cs, P["n"], 0.0)
    elif name == "glossy":
        p = (cd, cs, P["sigma"], 0.0)
    elif name == "cook_torrance":
        full = getattr(brdf, "fresnel", "schlick") == "full"
        mid = 6 if full else 5
        p = (cd, cs, P["roughness"], float(brdf.n_index) if full else 0.0)
    elif name == "oren_nayar":
        p = (cd, 0.0, P["roughness"], 0.0)
    elif name == "ashikhmin_shirley":
        p = (cd, cs, P["n_u"], P["n_v"])
    elif name == "lambert_mirror":
        kappa = 4.0 / P["width_rad"] ** 2
        p = (cd, cs, kappa, cs * kappa / (2.0 * np.pi * -np.expm1(-2.0 * kappa)))
    elif name == "gaussian_panel":      # lobe integral: closed form + grazing excess, see shaders/brdf.glsl
        sg2 = P["sigma"] ** 2
        p = (cd, cs, 2.0 / (np.pi * sg2 * -np.expm1(-2.0 / sg2)), 2.0 / sg2)
        return mid, tuple(float(x) for x in p), (float(brdf._h(0.0)), 1.5 * P["sigma"], 0.0, 0.0)
    else:
        p = (cd, 0.0, 0.0, 0.0)
    return mid, tuple(float(x) for x in p), (0.0, 0.0, 0.0, 0.0)


def _set_materials(prog, materials) -> None:
    if len(materials) > MAX_MATS:
        raise InputError(f"{len(materials)} materials; the shadowed engine takes at most {MAX_MATS}",
                         field="materials")
    ids, ps, qs = [], [], []
    for m in materials:
        mid, p, q = glsl_material(m.brdf)
        ids.append(mid)
        ps.append(p)
        qs.append(q)
    pad = MAX_MATS - len(ids)
    prog["mat_model"].value = ids + [0] * pad
    prog["mat_p"].value = ps + [(0.0,) * 4] * pad
    if "mat_q" in prog:
        prog["mat_q"].value = qs + [(0.0,) * 4] * pad


def evaluate_glsl_brdf(materials, N, L, O, U=None, material_index=None) -> np.ndarray:
    """fr (N·L)+ evaluated by the GLSL code for k rows of (N, L, O) (k,3); for tests.

    Runs shaders/brdf.glsl in a fragment shader, one pixel of a float32 target per
    row, so the tests compare the very code the shading pass uses with the numpy BRDFs.
    """
    import moderngl
    ctx = _context()
    N = np.asarray(N, dtype=np.float64)
    k = len(N)
    U = default_tangents(N) if U is None else np.asarray(U, dtype=np.float64)
    mi = np.zeros(k) if material_index is None else np.asarray(material_index, dtype=np.float64)
    prog = _programs(ctx)["eval"]
    _set_materials(prog, materials)
    width = min(k, 1024)
    height = -(-k // width)
    prog["width"].value = width
    prog["height"].value = height
    tex = ctx.texture((width, height), 1, dtype="f4")
    fbo = ctx.framebuffer(color_attachments=[tex])
    vbo = ctx.buffer(np.hstack([N, L, O, U, mi[:, None]]).astype("f4").tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f 3f 3f 3f 1f", "in_n", "in_l", "in_o", "in_u", "in_mat")])
    fbo.use()
    fbo.clear(0.0, 0.0, 0.0, 0.0)
    ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
    vao.render(moderngl.POINTS, vertices=k)
    res = np.frombuffer(fbo.read(components=1, dtype="f4"), dtype="f4")[:k].astype(np.float64)
    _park(ctx)
    for o in (vao, vbo, fbo, tex):
        o.release()
    return res


@lru_cache(maxsize=4)
def _programs(ctx):
    return {
        "depth": ctx.program(vertex_shader=_source("common.glsl", "depth.vert", defines=_DEFINES),
                             fragment_shader=_source("depth.frag", defines=_DEFINES)),
        "shade": ctx.program(vertex_shader=_source("common.glsl", "shade.vert", defines=_DEFINES),
                             fragment_shader=_source("common.glsl", "brdf.glsl", "shade.frag",
                                                     defines=_DEFINES)),
        "eval": ctx.program(vertex_shader=_source("eval_brdf.vert", defines=_DEFINES),
                            fragment_shader=_source("brdf.glsl", "eval_brdf.frag", defines=_DEFINES)),
        **(_facet_programs(ctx) if ctx.version_code >= 430 else {}),
    }


def _facet_programs(ctx):
    src = {"defines": _DEFINES, "version": 430}
    return {
        "ids": ctx.program(vertex_shader=_source("common.glsl", "shade.vert", **src),
                           fragment_shader=_source("ids.frag", **src)),
        "count": ctx.program(vertex_shader=_source("common.glsl", "shade.vert", **src),
                             fragment_shader=_source("common.glsl", "count.frag", **src)),
        "cen": ctx.program(vertex_shader=_source("common.glsl", "cen.vert", **src),
                           fragment_shader=_source("common.glsl", "cen.frag", **src)),
    }


# --------------------------------------------------------------------------- shadowed engine


def expected_error(resolution: int, samples: int = DEFAULT_SAMPLES) -> float:
    """Expected error of the raster (pixel) method: mean error over random geometries.

    The figure is the pooled mean of |Î - Î_ref| / max(Î_ref, 0.1 median Î_ref) of the
    pixel method at r = 128 with 4x MSAA over the 11 shapes of tests/render_cases.py and
    the box-wing, against the Embree ray cast (tests/bench/bench_clip.py,
    results/render_clip.md: 0.72 %). An earlier fit on the project's own two models (box-wing
    and collapsed house) gave 0.35 % and did not hold on shapes it was not fitted on, so the
    held-out figure is reported. Without MSAA the error is about 2.6x larger (the earlier
    fit's ratio), and it falls about as 1/r with the tile size. It is a mean: single steps
    on concave shapes err up to tens of percent (pooled max 43 %, a shadow edge across a
    large face). For an error bound use ``engine="clip"`` (exact, round-off only).
    """
    e128 = 0.0072 if samples >= 4 else 0.0185
    return e128 * (128.0 / float(resolution))


class ShadowRenderer:
    """Shadow-mapping engine for one object; reuse it for many calls (GPU buffers stay).

    Parameters
    ----------
    obj : Shape or Assembly
    resolution : tile side in pixels, a power of two from 16 to 4096
    shadows : None (auto: only when the object can shadow itself), True or False
    bias_const, bias_slope : shadow-test bias, in depth units of the whole 2R range
        and in texels per unit tan(incidence). Default slope: 0.25 for closed meshes
        (the Sun pass holds back faces, so the bias only moves shadow edges), 1.5 for
        open ones (both sides go into the Sun pass and a lit face meets its own depth;
        0.25 there darkens a plate by 27%, 1.5 leaves 0.26%: bench and tests)
    front_test : pixel method, closed meshes, off by default: a fragment lit by the back-face
        map must also lie in front of a front-face map within ``bias_front`` texels per unit
        tan(incidence), looked up (1 - N.L) texels off the face along N (the facet method's
        front test), for one more depth-only Sun pass. Without it light leaks onto faces grazed
        by the Sun at the foot of a step or wall. Against the clip engine, mean error at 128 /
        256 px on 120 random geometries (tests/bench/RESULTS.md): ziggurat 2.55 / 1.53 -> 0.66 /
        0.29 %, gear 3.15 / 1.45 -> 1.16 / 0.74 %, sat_panels 2.27 / 1.18 -> 1.41 / 0.65 %, cup,
        torus, open box, cross, wall on plate 14-86 % lower; but plate_stack +8 % and the
        box-wing (the project's own Sun-tracking panels on a bus) +7-45 % (grid 5 at 128 px:
        0.84 -> 1.07 % on one set, 0.94 -> 1.02 % on another; at phase > 60 deg 1.82 -> 2.11 %),
        over-shadowed where panel and bus meet in the Sun's view. Not the
        default for that reason, and the error estimates' constants were fitted without it (they
        do not apply to it)
    reduce : how the per-tile sums are formed: "mipmap" (default; on the GPU: the
        atlas' mip level log2(r) is one texel per tile) or "readback" (read the float
        atlas and sum in numpy). On llvmpipe the two cost about the same (bench); on a
        hardware GPU the mipmaps avoid copying the whole atlas to the host
    samples : MSAA samples of the observer pass (0 = off; 4 cuts the edge error
        about 3x for about 1.5-3x the shading time on llvmpipe)
    """

    def __init__(self, obj, resolution: int = DEFAULT_RESOLUTION, shadows: bool | None = None,
                 bias_const: float = 1e-5, bias_slope: float | None = None, reduce: str = "mipmap",
                 samples: int = DEFAULT_SAMPLES, method: str | None = None, normal_offset: float | None = None,
                 bias_front: float | None = None, front_test: bool = False):
        r = _check_resolution(resolution)
        method = DEFAULT_METHOD if method is None else method
        if method not in ("facet", "pixel"):
            raise InputError(f"method {method!r}; expected 'facet' or 'pixel'", field="method")
        self.obj = obj
        self.resolution = r
        self.shape = obj.merged if isinstance(obj, Assembly) else obj
        if not isinstance(self.shape, Shape):
            raise InputError(f"expected a Shape or Assembly, got {type(obj).__name__}", field="shape")
        n_parts = obj.n_parts if isinstance(obj, Assembly) else 1
        if n_parts > MAX_PARTS:
            raise InputError(f"{n_parts} parts; the shadowed engine takes at most {MAX_PARTS}",
                             field="parts")
        if shadows is None:         # the convexity test runs only when asked to decide
            shadows = not obj.is_convex
        self.shadows = bool(shadows)
        self.two_sided = not self.shape.is_closed
        self.radius = 1.001 * (obj.bounding_radius if isinstance(obj, Assembly) else self.shape.bounding_radius)
        if bias_slope is None:
            bias_slope = (FACET_BIAS_SLOPE if self.two_sided else 0.25) if method == "pixel" else FACET_BIAS_SLOPE
        #: facet method, closed meshes: the lookup starts normal_offset texels off the face and
        #: must pass the front-face map with a slope-scaled bias of bias_front texels per unit
        #: tan(incidence) and the back-face map with bias_const (two_sided: one map, no front test)
        if normal_offset is None:
            normal_offset = FACET_NORMAL_OFFSET_OPEN if self.two_sided else FACET_NORMAL_OFFSET
        self.normal_offset = float(normal_offset)
        self.bias_front = float(FACET_BIAS_FRONT if bias_front is None else bias_front)
        self.bias_const, self.bias_slope = float(bias_const), float(bias_slope)
        self.front_test = bool(front_test) and method == "pixel" and not self.two_sided and self.shadows
        self.ctx = _context()
        #: most time steps in one batch (the rotation texture's height limit)
        self.max_steps = int(self.ctx.info["GL_MAX_TEXTURE_SIZE"])
        if reduce not in ("mipmap", "readback"):
            raise InputError(f"reduce {reduce!r}; expected 'mipmap' or 'readback'", field="reduce")
        self.reduce = reduce
        self.samples = _check_samples(samples, self.ctx.max_samples)
        self.progs = _programs(self.ctx)
        if method == "facet" and "count" not in self.progs:
            raise GLUnavailableError("the facet method needs OpenGL 4.3 (storage buffers); this context "
                                     f"is {self.ctx.version_code}: use method='pixel'")
        self.method = method
        self._build_buffers(obj)
        self._atlas: dict = {}
        self.timings = {"upload": 0.0, "sun_pass": 0.0, "shade_pass": 0.0, "reduce": 0.0, "python": 0.0}
        #: (n,) error estimate of the last render(), m² (facet method; see :meth:`render`)
        self.last_error = None
        #: when True, :meth:`render` keeps per-step detail in :attr:`last_detail` for the
        #: two-resolution error estimate (:func:`two_resolution_estimate`): the pixel method
        #: the sums over EST_BLOCKS x EST_BLOCKS blocks of each tile, (n, b, b) m²; the facet
        #: method the (step, face, deficit a_i G_ij (1 - f_ij)) triples of the faces not fully
        #: visible and lit
        self.capture = False
        self.last_detail = None

    # -- set-up
    def _build_buffers(self, obj) -> None:
        import moderngl
        s = self.shape
        face_part = obj.face_part if isinstance(obj, Assembly) else np.zeros(s.n_faces, dtype=np.int64)
        self.pivots = obj.pivots if isinstance(obj, Assembly) else np.zeros((1, 3))
        self.n_parts = len(self.pivots)
        # shared vertices (indexed draw: the vertex shader runs once per vertex, not per
        # corner); every vertex belongs to one part, whose rotation reaches the fragment
        # shader as a flat varying. Flat per-face data (normal, material, tangent) is
        # fetched in the fragment shader by gl_PrimitiveID.
        vert_part = np.zeros(len(s.vertices))
        vert_part[s.faces.ravel()] = np.repeat(face_part, 3)
        ctx = self.ctx
        self.vbo = ctx.buffer(np.hstack([s.vertices, vert_part[:, None]]).astype("f4").tobytes())
        self.ibo = ctx.buffer(s.faces.astype("i4").tobytes())
        m = s.n_faces
        cols = min(m, 4096)
        rows = -(-m // cols)
        fd = np.zeros((rows * cols, 2, 4), dtype="f4")
        fd[:m, 0, :3] = s.normals
        fd[:m, 0, 3] = s.material_index + 64 * face_part       # material + 64 part (MAX_MATS <= 64)
        fd[:m, 1, :3] = default_tangents(s.normals)
        fd[:m, 1, 3] = s.supports                               # plane offset n . x, reference pose
        self.face_tex = ctx.texture((2 * cols, rows), 4, fd.reshape(rows, 2 * cols, 4).tobytes(), dtype="f4")
        self.face_tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.face_cols = cols
        self.inst = ctx.buffer(reserve=72)        # per-instance Sun and observer bases; grown on demand
        self.vao_shade = ctx.vertex_array(self.progs["shade"], [
            (self.vbo, "3f 1f", "in_pos", "in_part"),
            (self.inst, "3f 3f 3f 3f 3f 3f/i", "in_se1", "in_se2", "in_sun", "in_oe1", "in_oe2", "in_obs")],
            index_buffer=self.ibo, index_element_size=4)
        self.vao_depth = ctx.vertex_array(self.progs["depth"], [
            (self.vbo, "3f 1f", "in_pos", "in_part"),
            (self.inst, "3f 3f 3f 36x/i", "in_se1", "in_se2", "in_sun")],
            index_buffer=self.ibo, index_element_size=4)
        if self.method == "facet":
            self._build_facet_buffers(face_part)
        self._pivot_uniform = [tuple(p) for p in self.pivots] + [(0.0, 0.0, 0.0)] * (MAX_PARTS - self.n_parts)
        self._mgl = moderngl

    def _build_facet_buffers(self, face_part) -> None:
        """Face-ID pass (observer view, depth program fed the observer basis), counting pass
        and centroid points of the faces small enough to fall between pixel centres."""
        ctx, s = self.ctx, self.shape
        m = s.n_faces
        self.vao_ids = ctx.vertex_array(self.progs["ids"], [
            (self.vbo, "3f 1f", "in_pos", "in_part"),
            (self.inst, "24x 3f 3f 3f 3f/i", "in_sun", "in_oe1", "in_oe2", "in_obs")],   # Sun image axes unused
            index_buffer=self.ibo, index_element_size=4)
        self.vao_count = ctx.vertex_array(self.progs["count"], [
            (self.vbo, "3f 1f", "in_pos", "in_part"),
            (self.inst, "3f 3f 3f 3f 3f 3f/i", "in_se1", "in_se2", "in_sun", "in_oe1", "in_oe2", "in_obs")],
            index_buffer=self.ibo, index_element_size=4)
        # any face can cover no pixel centre (small, or nearly edge-on to the observer): every
        # face gets a centroid sample, used only when the counting pass gave it no fragment
        self.small = np.arange(m)
        self.vao_cen = None
        if len(self.small):
            tri = s.vertices[s.faces[self.small]]
            cen = tri.mean(axis=1)
            # inradius 2A / perimeter: a face whose projected inradius (>= inradius x N.O)
            # exceeds 0.75 px surely covers a pixel centre, and its sample is skipped (cen.vert)
            per = sum(np.linalg.norm(tri[:, a] - tri[:, b], axis=1) for a, b in ((0, 1), (1, 2), (2, 0)))
            r_in = 2.0 * s.areas[self.small] / per
            data = np.hstack([cen, face_part[self.small, None], self.small[:, None], r_in[:, None]]).astype("f4")
            self.cen_vbo = ctx.buffer(data.tobytes())
            self.vao_cen = ctx.vertex_array(self.progs["cen"], [
                (self.cen_vbo, "3f 1f 1f 1f", "in_cen", "in_part", "in_face", "in_rin"),
                (self.inst, "3f 3f 3f 3f 3f 3f/i", "in_se1", "in_se2", "in_sun", "in_oe1", "in_oe2", "in_obs")])
        # counts per (step, face): 16 + 4 bytes; a batch holds at most _COUNT_BYTES of them
        self.facet_steps = max(1, min(self.max_steps, _COUNT_BYTES // (20 * m)))
        self.cnt_buf = ctx.buffer(reserve=16 * m * min(self.facet_steps, 64))
        self.cen_buf = ctx.buffer(reserve=4 * max(1, len(self.small)) * min(self.facet_steps, 64))
        self._face_part = np.asarray(face_part)

    def _bind_object(self) -> None:
        """Set this object's uniforms (materials, pivots, half-width) on the shared programs.

        The programs are cached per context and shared by every renderer, so this runs
        before each batch: another renderer made or used in between has overwritten them.
        """
        _set_materials(self.progs["shade"], self.shape.materials)
        for prog in self._geometry_programs():
            prog["pivots"].value = self._pivot_uniform
            prog["radius"].value = self.radius

    def _geometry_programs(self):
        names = ("depth", "shade") if self.method == "pixel" else ("depth", "ids", "count", "cen")
        return [self.progs[n] for n in names]

    def _atlas_for(self, tiles_x: int, tiles_y: int):
        key = (tiles_x, tiles_y)
        if key not in self._atlas and self.method == "facet":
            ctx, r = self.ctx, self.resolution
            size = (tiles_x * r, tiles_y * r)
            shadow = ctx.depth_texture(size)
            shadow.compare_func = "<="
            shadow.filter = (self._mgl.LINEAR, self._mgl.LINEAR)
            shadow.repeat_x = shadow.repeat_y = False
            fbo_sun = ctx.framebuffer(depth_attachment=shadow)
            ids = ctx.texture(size, 1, dtype="i4")
            ids.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
            obs_depth = ctx.depth_texture(size)
            obs_depth.compare_func = ""
            obs_depth.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
            fbo_ids = ctx.framebuffer(color_attachments=[ids], depth_attachment=obs_depth)
            dummy = ctx.renderbuffer(size, 1, dtype="f1")
            fbo_count = ctx.framebuffer(color_attachments=[dummy], depth_attachment=obs_depth)
            fbo_count.color_mask = (False, False, False, False)
            fbo_count.depth_mask = False
            fbo_cen = ctx.framebuffer(color_attachments=[dummy])
            fbo_cen.color_mask = (False, False, False, False)
            back = ctx.depth_texture(size)
            back.compare_func = "<="
            back.filter = (self._mgl.LINEAR, self._mgl.LINEAR)
            back.repeat_x = back.repeat_y = False
            fbo_back = ctx.framebuffer(depth_attachment=back)
            self._atlas[key] = (None, None, shadow, fbo_sun, None,
                                (ids, obs_depth, fbo_ids, dummy, fbo_count, fbo_cen, fbo_back, back))
        if key not in self._atlas:
            ctx, r = self.ctx, self.resolution
            size = (tiles_x * r, tiles_y * r)
            color = ctx.texture(size, 1, dtype="f4")
            # allocate every mip level now: llvmpipe re-allocates the texture on the first
            # glGenerateMipmap, after which a framebuffer made earlier no longer writes into
            # it; so the levels exist from the start and the framebuffer is made per batch
            color.build_mipmaps()
            depth_rb = ctx.depth_renderbuffer(size)
            ms = None
            if self.samples:
                ms_color = ctx.renderbuffer(size, 1, samples=self.samples, dtype="f4")
                ms_depth = ctx.depth_renderbuffer(size, samples=self.samples)
                ms = ctx.framebuffer(color_attachments=[ms_color], depth_attachment=ms_depth)
            shadow = ctx.depth_texture(size)
            shadow.compare_func = "<="
            shadow.filter = (self._mgl.LINEAR, self._mgl.LINEAR)
            shadow.repeat_x = shadow.repeat_y = False
            fbo_sun = ctx.framebuffer(depth_attachment=shadow)
            front = None
            if self.front_test:
                tex = ctx.depth_texture(size)
                tex.compare_func = "<="
                tex.filter = (self._mgl.LINEAR, self._mgl.LINEAR)
                tex.repeat_x = tex.repeat_y = False
                front = (ctx.framebuffer(depth_attachment=tex), tex)
            self._atlas[key] = (color, depth_rb, shadow, fbo_sun, ms, front)
        return self._atlas[key]

    # -- main entry
    def render(self, sun_body, obs_body, part_rotations=None) -> np.ndarray:
        """Î (n,) m² for body-frame unit vectors (n,3); part rotations (P,n,3,3) or from the object.

        Facet method: Î_j = Σ_i a_i G_ij f_ij with the exact float64 G (BRDF and both
        cosines) and f_ij the visible-and-lit fraction of face i from the GPU counts; it is
        formed as the exact unshadowed sum minus the deficit of the faces with f < 1, so a
        fully lit and visible face adds exactly its facet-sum term. :attr:`last_error`
        then holds the per-step error estimate (m²) from the partially covered faces."""
        t0 = time.perf_counter()
        L = _dirs(sun_body, "sun_body")
        O = _dirs(obs_body, "obs_body")
        if L.shape != O.shape:
            raise InputError(f"sun_body {L.shape} and obs_body {O.shape} differ", field="obs_body")
        n = len(L)
        if isinstance(self.obj, Assembly):
            rot = self.obj.rotations(L) if part_rotations is None else np.asarray(part_rotations)
            if rot.shape != (self.n_parts, n, 3, 3):
                raise InputError(f"part_rotations shape {rot.shape}, expected {(self.n_parts, n, 3, 3)}",
                                 field="part_rotations")
        else:
            rot = np.broadcast_to(np.eye(3), (1, n, 3, 3))
        r = self.resolution
        per_side = _ATLAS_MAX // r
        # the part rotations go up as a texture one row per step: a batch holds no more steps
        # than the GL's largest texture side (16384 on llvmpipe; r = 16 would tile 65536, and
        # the texture would silently fail to exist, leaving the parts at garbage poses)
        per_batch = min(per_side * per_side, self.max_steps)
        out = np.empty(n)
        if self.method == "facet":
            per_batch = min(per_batch, self.facet_steps)
            err = np.empty(n)
            t1 = time.perf_counter()
            exact = self._exact_sum(L, O, rot)
            self.timings["python"] += time.perf_counter() - t1
        self.timings["python"] += time.perf_counter() - t0
        detail = []
        for s in range(0, n, per_batch):
            e = min(n, s + per_batch)
            res = self._batch(L[s:e], O[s:e], rot[:, s:e], per_side)
            if self.method == "facet":
                out[s:e], err[s:e] = exact[s:e] - res[0], res[1]
            else:
                out[s:e] = res
            if self.capture:
                d = self._detail
                detail.append(d if self.method == "pixel" else (d[0] + s,) + tuple(d[1:]))
        if self.method == "facet":
            self.last_error = err
        if self.capture:
            if self.method == "pixel":
                self.last_detail = np.concatenate(detail) if detail else np.zeros((0, EST_BLOCKS, EST_BLOCKS))
            else:
                self.last_detail = tuple(np.concatenate([d[q] for d in detail]) if detail else np.zeros(0)
                                         for q in range(4))
        return out

    # -- facet method
    def _exact_sum(self, L, O, rot) -> np.ndarray:
        return exact_facet_sum(self.obj, L, O, rot)

    def _pair_g(self, j, i, L, O, rot) -> np.ndarray:
        """a_i G_ij (float64) for pairs (step j, face i), same conventions as :meth:`_exact_sum`."""
        posed = rot.shape[0] > 1 or not np.allclose(rot[0], np.eye(3), rtol=0.0, atol=0.0)
        return pair_facet_terms(self.shape, self._face_part, self.two_sided, j, i, L, O, rot if posed else None)

    def _facet_passes(self, L, O, rot, k, shadow, facet):
        """Face-ID, counting and centroid passes for one batch; (deficit (k,), error (k,)) m²."""
        ctx, mgl, m = self.ctx, self._mgl, self.shape.n_faces
        ids, obs_depth, fbo_ids, _, fbo_count, fbo_cen, _, back = facet
        back.use(location=5)
        t2 = time.perf_counter()
        nbytes = 16 * k * m
        if self.cnt_buf.size < nbytes:
            self.cnt_buf.orphan(nbytes)
        self.cnt_buf.clear(size=nbytes)
        self.cnt_buf.bind_to_storage_buffer(0)
        shadow.use(location=0)
        self.face_tex.use(location=2)
        for name in ("ids", "count", "cen"):
            prog = self.progs[name]
            for u, v in (("shadow_map", 0), ("face_data", 2), ("id_map", 3), ("obs_depth", 4), ("shadow_back", 5),
                         ("closed", int(not self.two_sided)), ("bias_front", self.bias_front),
                         ("face_cols", self.face_cols), ("n_faces", m), ("n_small", len(self.small)),
                         ("use_shadow", int(self.shadows)), ("two_sided", int(self.two_sided)),
                         ("bias_const", self.bias_const), ("bias_slope", self.bias_slope),
                         ("normal_offset", self.normal_offset), ("texel_m", 2.0 * self.radius / self.resolution)):
                if u in prog:
                    prog[u].value = v
        fbo_ids.use()
        fbo_ids.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable(mgl.DEPTH_TEST)
        ctx.depth_func = "<"
        if self.two_sided:
            ctx.disable(mgl.CULL_FACE)
        else:
            ctx.enable(mgl.CULL_FACE)
            ctx.front_face = "ccw"
            ctx.cull_face = "back"
        self.vao_ids.render(mgl.TRIANGLES, instances=k)
        ctx.memory_barrier()
        fbo_count.use()
        ctx.depth_func = "<="
        ids.use(location=3)
        self.vao_count.render(mgl.TRIANGLES, instances=k)
        ctx.depth_func = "<"
        fbo_cen.use()
        ctx.disable(mgl.DEPTH_TEST)
        obs_depth.use(location=4)
        ms = len(self.small)
        if self.vao_cen is not None:
            cbytes = 4 * k * ms
            if self.cen_buf.size < cbytes:
                self.cen_buf.orphan(cbytes)
            self.cen_buf.clear(size=cbytes)
            self.cen_buf.bind_to_storage_buffer(1)
            ctx.enable(mgl.PROGRAM_POINT_SIZE)
            self.vao_cen.render(mgl.POINTS, instances=k)
        ctx.memory_barrier()
        ctx.finish()
        t3 = time.perf_counter()
        cnt = np.frombuffer(self.cnt_buf.read(size=nbytes), dtype=np.uint32).reshape(k, m, 4)
        cen = None
        if self.vao_cen is not None:
            cen = np.frombuffer(self.cen_buf.read(size=4 * k * ms), dtype=np.uint32).reshape(k, ms)
        t4 = time.perf_counter()
        _park(ctx)
        deficit, err = self._facet_reduce(cnt, cen, L, O, rot)
        t5 = time.perf_counter()
        self.timings["shade_pass"] += t3 - t2
        self.timings["reduce"] += t4 - t3
        self.timings["python"] += t5 - t4
        return deficit, err

    def _facet_reduce(self, cnt, cen, L, O, rot):
        """Deficit Σ a_i G_ij (1 - f_ij) over the faces not fully visible and lit, and the error estimate.

        f_ij = lit sum / (255 fragments) for a face with fragments; a face without any
        (under a pixel in projection) takes its centroid sample when it has one, else
        counts as fully visible and lit. Error per face (fraction of a_i G_ij):
        ``ERR_PENUMBRA`` per fragment inside the shadow filter's penumbra plus
        ``ERR_EDGE`` sqrt(min(hidden, seen)) for faces partly hidden from the observer
        (pixel sampling of the hiding edge), relative to the fragment count; a centroid
        sample counts with ``ERR_SUBPIXEL`` of its a_i G_ij, or ``ERR_UNDECIDED`` when the
        sample was undecided (shadow filter between 0 and 1, or its two observer tests
        disagreeing, cen.frag). The constants were fitted on five of the ten shapes of
        tests/render_cases.py (coverage >= 95 % there) and checked on the other five
        (bench_render.py). The per-step estimate is
        the sum over faces (errors are not assumed to cancel)."""
        k, m = cnt.shape[:2]
        frag, lit = cnt[..., 0], cnt[..., 1]
        flat = np.flatnonzero(lit != 255 * frag)               # faces with some fragment not lit+seen
        j, i = np.divmod(flat, m)
        c = cnt.reshape(-1, 4)[flat].astype(np.float64)
        f = c[:, 1] / (255.0 * c[:, 0])
        hidden = c[:, 0] - c[:, 2]
        e = (ERR_PENUMBRA * c[:, 3] + ERR_EDGE * np.sqrt(np.minimum(hidden, c[:, 2]))) / c[:, 0]
        e = np.minimum(e, 1.0)
        if cen is not None:
            val = np.where(frag == 0, cen, 0)           # small = every face, in face order
            drawn = np.flatnonzero(val > 0)
            if len(drawn):
                jc, sc = np.divmod(drawn, len(self.small))
                v = val.ravel()[drawn]
                j, i = np.r_[j, jc], np.r_[i, self.small[sc]]
                f = np.r_[f, np.where((v == 2) | (v == 4), 1.0, 0.0)]
                e = np.r_[e, np.where(v >= 3, ERR_UNDECIDED, ERR_SUBPIXEL)]
        if len(j) == 0:
            self._detail = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
            return np.zeros(k), np.zeros(k)
        ag = self._pair_g(j, i, L, O, rot)
        deficit = np.bincount(j, weights=ag * (1.0 - f), minlength=k)
        err = np.bincount(j, weights=ag * e, minlength=k)
        if self.capture:
            self._detail = (j, i, ag * (1.0 - f), ag * e)
        return deficit, err

    def _batch(self, L, O, rot, per_side) -> np.ndarray:
        t0 = time.perf_counter()
        ctx, r, k = self.ctx, self.resolution, len(L)
        tx = min(per_side, 1 << max(0, int(np.ceil(np.log2(k)))))       # power-of-two tile grid
        ty = 1 << max(0, int(np.ceil(np.log2(-(-k // tx)))))
        color, depth_rb, shadow, fbo_sun, ms, facet = self._atlas_for(tx, ty)
        inst = np.hstack(_camera_basis(L) + _camera_basis(O)).astype("f4")
        if self.inst.size < inst.nbytes:
            self.inst.orphan(inst.nbytes)
        self.inst.write(inst.tobytes())
        # rotation rows: texel (3p + row, step) = row of R_p at that step
        rows = np.ascontiguousarray(np.transpose(rot, (1, 0, 2, 3)).reshape(k, 3 * self.n_parts, 3))
        rgba = np.zeros((k, 3 * self.n_parts, 4), dtype="f4")
        rgba[..., :3] = rows
        rot_tex = ctx.texture((3 * self.n_parts, k), 4, rgba.tobytes(), dtype="f4")
        rot_tex.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
        rot_tex.use(location=1)
        first_rotated = 0 if not np.allclose(rot[0], np.eye(3), rtol=0.0, atol=1e-15) else 1
        self._bind_object()
        for prog in self._geometry_programs():
            prog["part_rot"].value = 1
            prog["tiles"].value = (tx, ty)
            prog["first_rotated"].value = first_rotated
        ctx.finish()
        t1 = time.perf_counter()
        self.timings["upload"] += t1 - t0
        mgl = self._mgl
        if self.shadows:
            fbo_sun.use()
            fbo_sun.clear(depth=1.0)
            ctx.enable(mgl.DEPTH_TEST)
            if self.two_sided:
                ctx.disable(mgl.CULL_FACE)
            else:
                ctx.enable(mgl.CULL_FACE)
                ctx.front_face = "ccw"
                # pixel method: back faces only (no acne on lit faces); facet method: front
                # faces (the surface nearest the Sun) here, back faces in a second map
                ctx.cull_face = "front" if self.method == "pixel" else "back"
            self.vao_depth.render(mgl.TRIANGLES, instances=k)
            if self.method == "pixel" and self.front_test:
                facet[0].use()
                facet[0].clear(depth=1.0)
                ctx.cull_face = "back"
                self.vao_depth.render(mgl.TRIANGLES, instances=k)
            if self.method == "facet" and not self.two_sided:
                fbo_back = facet[6]
                fbo_back.use()
                fbo_back.clear(depth=1.0)
                ctx.cull_face = "front"
                self.vao_depth.render(mgl.TRIANGLES, instances=k)
            ctx.finish()
        t2 = time.perf_counter()
        self.timings["sun_pass"] += t2 - t1
        if self.method == "facet":
            try:
                return self._facet_passes(L, O, rot, k, shadow, facet)
            finally:
                rot_tex.release()
        fbo_shade = ctx.framebuffer(color_attachments=[color], depth_attachment=depth_rb)
        target = fbo_shade if ms is None else ms
        target.use()
        target.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable(mgl.DEPTH_TEST)
        if self.two_sided:
            ctx.disable(mgl.CULL_FACE)
        else:
            ctx.enable(mgl.CULL_FACE)
            ctx.cull_face = "back"
        prog = self.progs["shade"]
        prog["use_shadow"].value = int(self.shadows)
        prog["two_sided"].value = int(self.two_sided)
        prog["bias_const"].value = self.bias_const
        prog["bias_slope"].value = self.bias_slope
        for u, v in (("normal_offset", self.normal_offset), ("texel_m", 2.0 * self.radius / self.resolution),
                     ("front_test", int(self.front_test)), ("bias_front", self.bias_front), ("shadow_front", 6)):
            if u in prog:
                prog[u].value = v
        if self.front_test:
            facet[1].use(location=6)
        shadow.use(location=0)
        prog["shadow_map"].value = 0
        self.face_tex.use(location=2)
        prog["face_data"].value = 2
        prog["face_cols"].value = self.face_cols
        self.vao_shade.render(mgl.TRIANGLES, instances=k)
        if ms is not None:
            ctx.copy_framebuffer(fbo_shade, ms)
        ctx.finish()
        t3 = time.perf_counter()
        pix_area = (2.0 * self.radius / r) ** 2
        nb = min(EST_BLOCKS, r)
        if self.reduce == "mipmap":
            level = int(np.log2(r))
            color.build_mipmaps(0, level)
            means = np.frombuffer(color.read(level=level), dtype="f4").reshape(ty, tx)
            sums = means.astype(np.float64).ravel()[:k] * (r * r)
            if self.capture:
                bm = np.frombuffer(color.read(level=level - int(np.log2(nb))), dtype="f4").reshape(ty, nb, tx, nb)
                blocks = bm.astype(np.float64).transpose(0, 2, 1, 3).reshape(ty * tx, nb, nb)[:k] * (r // nb) ** 2
        else:
            img = np.frombuffer(color.read(), dtype="f4").reshape(ty, r, tx, r)
            sums = img.sum(axis=(1, 3), dtype=np.float64).ravel()[:k]
            if self.capture:
                b = img.reshape(ty, nb, r // nb, tx, nb, r // nb).sum(axis=(2, 5), dtype=np.float64)
                blocks = b.transpose(0, 2, 1, 3).reshape(ty * tx, nb, nb)[:k]
        if self.capture:
            self._detail = pix_area * blocks
        t4 = time.perf_counter()
        _park(ctx)
        fbo_shade.release()
        rot_tex.release()
        self.timings["shade_pass"] += t3 - t2
        self.timings["reduce"] += t4 - t3
        return pix_area * sums

    def release(self) -> None:
        """Free the GPU objects."""
        _park(self.ctx)
        for color, depth_rb, shadow, fbo_sun, ms, facet in self._atlas.values():
            for o in (fbo_sun, depth_rb, color, shadow) + (() if facet is None else facet):
                if o is not None:
                    o.release()
            if ms is not None:
                for att in (*ms.color_attachments, ms.depth_attachment):
                    att.release()
                ms.release()
        self._atlas.clear()
        extra = ()
        if self.method == "facet":
            extra = (self.vao_ids, self.vao_count, self.cnt_buf, self.cen_buf)
            if self.vao_cen is not None:
                extra += (self.vao_cen, self.cen_vbo)
        for o in (self.vao_shade, self.vao_depth, self.vbo, self.ibo, self.inst, self.face_tex) + extra:
            o.release()


def exact_facet_sum(obj, L, O, rot) -> np.ndarray:
    """Σ_i a_i G_ij over every face, float64: the facet sum without shadows, with each
    face's part posed (L, O turned into the part frame by ``rot`` (P,n,3,3)) and, for open
    surfaces, both sides (only the side facing the observer has G > 0). The facet method's
    starting point: Î = this minus the deficit of the faces not fully visible and lit."""
    s = obj.merged if isinstance(obj, Assembly) else obj
    face_part = obj.face_part if isinstance(obj, Assembly) else np.zeros(s.n_faces, dtype=np.int64)
    mats = s.face_materials()
    N, a = s.normals, s.areas
    two_sided = not s.is_closed
    if two_sided:
        N, a, mats = np.vstack([N, -N]), np.r_[a, a], mats + mats
        face_part = np.r_[face_part, face_part]
    out = np.zeros(len(L))
    for p in range(rot.shape[0]):
        ix = np.flatnonzero(face_part == p)
        if rot.shape[0] == 1 and np.allclose(rot[0], np.eye(3), rtol=0.0, atol=0.0):
            Lp, Op = L, O
        else:
            Lp = np.einsum("nji,nj->ni", rot[p], L)
            Op = np.einsum("nji,nj->ni", rot[p], O)
        out += reflected_sum(N[ix], Lp, Op, [mats[i] for i in ix], a[ix])
    return out


def pair_facet_terms(shape, face_part, two_sided: bool, j, i, L, O, rot=None) -> np.ndarray:
    """a_i G_ij (float64) for pairs (step j, face i) of ``shape`` (a Shape, or an Assembly's merged
    Shape with ``face_part``): the convex engine's facet term with the face's part posed by
    ``rot`` (P,n,3,3; None: no part turns) and, for two-sided surfaces, the side facing the
    observer. Shared by the facet method and the clip engine (:mod:`lcsim_core.clip`)."""
    Lj, Oj = L[j], O[j]
    if rot is not None:
        R = rot[face_part[i], j]                       # (p,3,3)
        Lj = np.einsum("pji,pj->pi", R, Lj)
        Oj = np.einsum("pji,pj->pi", R, Oj)
    N = np.asarray(shape.normals, dtype=np.float64)[i]
    no = np.einsum("pi,pi->p", N, Oj)
    if two_sided:
        N = N * np.where(no < 0.0, -1.0, 1.0)[:, None]
        no = np.abs(no)
    nl = np.einsum("pi,pi->p", N, Lj)
    lo = np.einsum("pi,pi->p", Lj, Oj)
    if len(shape.materials) == 1:          # one material: every pair at once, no gathers
        out = _brdf_g_pairs(shape.materials[0].brdf, N, Lj, Oj, nl, no, lo)
        return out * np.asarray(shape.areas, dtype=np.float64)[i]
    out = np.zeros(len(i))
    mi = shape.material_index[i]
    for k in np.unique(mi):
        sel = np.flatnonzero(mi == k)
        out[sel] = _brdf_g_pairs(shape.materials[k].brdf, N[sel], Lj[sel], Oj[sel], nl[sel].copy(),
                                 no[sel].copy(), lo[sel].copy())
    return out * np.asarray(shape.areas, dtype=np.float64)[i]


def _brdf_g_pairs(brdf, N, L, O, nl, no, lo) -> np.ndarray:
    """G = fr (N.L)+ (N.O)+ for (p,) pairs of (N, L, O) rows, float64: the element-wise form
    of :meth:`lcsim_core.brdf.BRDF.g` (the same ``_g`` kernels and grazing cut, one
    value per pair instead of a times x faces matrix)."""
    from lcsim_core.brdf import GRAZING_COS
    np.copyto(nl, 0.0, where=(nl > 0.0) & (nl < GRAZING_COS))
    np.copyto(no, 0.0, where=(no > 0.0) & (no < GRAZING_COS))
    ctx = None
    if not brdf.isotropic:
        U = default_tangents(N)
        V = np.cross(N, U)
        ctx = tuple(np.einsum("pi,pi->p", a, b) for a, b in ((L, U), (O, U), (L, V), (O, V)))
    return brdf._g(nl, no, lo, ctx)


def two_resolution_terms(method: str, ihat, ihat_half, detail, detail_half, n_faces: int):
    """(sqrt(V), |D|) per step (m²) of :func:`two_resolution_estimate` from two renders'
    :attr:`ShadowRenderer.last_detail` (same steps, resolutions r and r/2)."""
    D = np.abs(np.asarray(ihat_half, dtype=np.float64) - np.asarray(ihat, dtype=np.float64))
    n = len(D)
    if method == "pixel":
        return np.sqrt(((detail - detail_half) ** 2).sum(axis=(1, 2))), D
    (j1, i1, q1, _), (j2, i2, q2, _) = detail, detail_half
    key = np.r_[j1 * n_faces + i1, j2 * n_faces + i2]
    u, inv = np.unique(key, return_inverse=True)
    dq = np.bincount(inv, weights=np.r_[q1, -q2], minlength=len(u))
    return np.sqrt(np.bincount(u // n_faces, weights=dq * dq, minlength=n)), D


def _nearest(table: dict, resolution: int):
    """The entry of a {resolution: value} table fitted at the resolution nearest to ``resolution`` (in log2)."""
    return table[min(table, key=lambda x: abs(np.log2(x) - np.log2(resolution)))]


def _est_constants(method: str, resolution: int) -> tuple:
    """(A, B, C) fitted at the resolution nearest to ``resolution`` (in log2)."""
    return _nearest(EST_CONSTANTS[method], resolution)


def two_resolution_estimate(method: str, resolution: int, ihat, ihat_half, detail, detail_half, n_faces: int,
                            model=None, terms=None) -> np.ndarray:
    """Per-step error estimate (m²) of a raster render at ``resolution`` from a second render of
    the same steps at half the resolution (the scene itself, no reference).

    Both renders use the same orthographic frames, so a pixel block (pixel method:
    :data:`EST_BLOCKS` blocks per tile side) or a face (facet method) covers the same part of
    the scene in both. With d_b the difference of block or face b between the two renders,
    V = Σ_b d_b² (how much the pixel sampling moves each piece, pooled over the pieces of the
    step) and D = Σ_b d_b the difference of the totals (what does not cancel: shadow-edge
    offsets that scale with the pixel size), the estimate is

        est = A sqrt(V) + B |D| + C M

    M the facet method's single-pass model (:attr:`ShadowRenderer.last_error`: it covers the
    faces whose state is the same at both resolutions, a sliver missed or a face decided by
    its centroid at both; 0 for the pixel method). A, B, C (:data:`EST_CONSTANTS`, per method
    and resolution) were fitted on development shapes only and are checked on held-out ones
    against the exact clip engine (tests/bench/bench_estimate.py, results/render_estimate.md):
    on six held-out shapes, 1,800 steps per setting, it covers the actual error in 96.7-98.9 %
    of steps (pixel and facet, 128-512 px; the worst single shape 90 %), at a median of 5.5-8.9x
    the actual error (figures from before the pixel method's open-mesh acne fix; the open sheet was
    its worst shape, 90-94 %). It is an estimate, not a bound: an error that does not change with
    the resolution is invisible to it. Tighter
    than ~3x at 95 % coverage is out of reach of any estimate of the error's scale alone: even
    a Gaussian error of exactly known sigma needs 1.96 sigma for 95 % and then sits at a median
    of 1.96 / 0.674 = 2.9x; per call, :func:`call_error_estimate` states the call's RMS and worst
    step from the same terms (``terms``: (sqrt V, |D|) already computed)."""
    a, b, c = _est_constants(method, resolution)
    sv, D = terms if terms is not None else two_resolution_terms(method, ihat, ihat_half, detail, detail_half,
                                                                 n_faces)
    out = a * sv + b * D
    if model is not None and c:
        out = out + c * np.asarray(model)
    return out


def call_floor(ihat) -> float:
    """The metric's floor of a call: 0.1 x the median of its Î over its steps (the issue's
    |dÎ| / max(Î, 0.1 median Î) with the call as "that shape's geometries"). A call dark over
    more than half its steps (median <= 1e-3 of its largest Î: a tumbling plate seen edge-on) takes
    the median over its other steps instead, so that its lit steps are not measured against 0."""
    a = np.asarray(ihat, dtype=np.float64)
    if a.size == 0:
        return 0.0
    top = float(np.max(a))
    m = float(np.median(a))
    if m <= 1e-3 * top:
        lit = a[a > 1e-3 * top]
        m = float(np.median(lit)) if lit.size else 0.0
    return 0.1 * m




def call_error_estimate(method: str, resolution: int, ihat, sv, D, constants=None, beta_rms=None) -> tuple:
    """(rms, worst) estimate of one call's error from its two-resolution terms (:func:`two_resolution_terms`).

    With f_j = max(Î_j, :func:`call_floor` (Î)) (the call's own Î: no reference) and per step
    u_j = sqrt(V_j + (beta D_j)^2) / f_j (:data:`CALL_EST_BETA_RMS` for the RMS, :data:`CALL_EST_BETA`
    for the worst step; V_j the pooled block- or
    face-level squared differences of the render at r and at r/2, D_j the difference of their
    totals), the estimates are

        rms = k_rms sqrt(mean_j u_j^2)   of   sqrt(mean_j e_j^2)  (the call's RMS metric error)
        worst = k_max max_j u_j          of   max_j e_j           (the call's worst step)

    e_j = |Î_j - Î_exact,j| / max(Î_exact,j, call_floor(Î_exact)). With an error falling as r^-p,
    the difference of the two renders is between 1 and sqrt(1 + 2^(2p)) times the error at r: k
    per method and resolution (:data:`CALL_EST_CONSTANTS`) is set from the development shapes
    (tests/bench/bench_estimate.py --calls --fit) to cover 96-97 % of their calls and checked on
    held-out shapes against the exact clip engine (results/render_call_estimate.md), at 128, 256
    and 512 px only (another resolution takes the nearest one's constants, unchecked). Fitted on
    five shapes, it covered 95-99 % of the calls of six held-out ones but only 75-94 % (pixel
    method) of nine shapes built later (results/render_call_estimate_fit5_check.md: a stepped
    glossy ziggurat 70 %, light leaking onto faces grazed by the Sun at the foot of a step, an
    error that moves irregularly with the resolution: one step +102, +56, +30, +56 % of the floor
    at 64-512 px). Refitted on ten (those five and the first five later ones), it covers 97-99 %
    of the held-out calls at a median of 2.4-4.1x the actual error, and of four shapes built
    after that (render_cases.build_fresh2_cases) pixel 94 / 91 / 81 % at 128 / 256 / 512 px (a
    bored block 60 % at 512 px), facet 99 / 99 / 98 % at 3.1-3.3x: for the pixel method it is an
    estimate of the call's error that new shapes can exceed, not a 95 % bound. Averaging
    over the call's steps removes most of the per-step scatter that keeps the per-step estimate
    (:func:`two_resolution_estimate`) at 5-9x the error. An estimate, not a bound: an error that
    does not change with the resolution is invisible to it. ``constants``: (k_rms, k_max) instead of
    the fitted ones (the bench fits with (1, 1)); ``beta_rms``: the RMS statement's beta instead of
    :data:`CALL_EST_BETA_RMS` (the bench's choice of it)."""
    ihat = np.asarray(ihat, dtype=np.float64)
    if ihat.size == 0:
        return 0.0, 0.0
    k_rms, k_max = _nearest(CALL_EST_CONSTANTS[method], resolution) if constants is None else constants
    u_rms = call_units(method, resolution, ihat, sv, D, beta_rms)
    return (float(k_rms * np.sqrt(np.mean(u_rms * u_rms))),
            float(k_max * np.max(call_units(method, resolution, ihat, sv, D, CALL_EST_BETA))))


def call_units(method: str, resolution: int, ihat, sv, D, beta=None) -> np.ndarray:
    """Per step u_j = sqrt(V_j + (beta D_j)^2) / max(Î_j, :func:`call_floor` (Î)) of a call's two-resolution
    terms (:func:`two_resolution_terms`); ``beta`` default the RMS statement's (:data:`CALL_EST_BETA_RMS`).
    A step with a zero denominator and a non-zero difference is inf. The per-call statements' unit
    (:func:`call_error_estimate`) and the spot check's ranking (:func:`spot_check_steps`)."""
    ihat = np.asarray(ihat, dtype=np.float64)
    sv, D = np.asarray(sv, dtype=np.float64), np.asarray(D, dtype=np.float64)
    if beta is None:
        beta = _nearest(CALL_EST_BETA_RMS[method], resolution)
    f = np.maximum(ihat, call_floor(ihat))
    num = np.sqrt(sv ** 2 + (beta * D) ** 2)
    return np.divide(num, f, out=np.where(num > 0, np.inf, 0.0), where=f > 0)


def spot_check_count(n: int) -> int:
    """Steps of a call of ``n`` steps that the spot check computes exactly (:data:`SPOT_MIN`, :data:`SPOT_SQRT`)."""
    return int(min(n, max(SPOT_MIN, np.ceil(SPOT_SQRT * np.sqrt(max(n, 0))))))


def spot_check_steps(u, seed=None) -> tuple:
    """(top, drawn): the steps the spot check computes exactly, from the per-step two-resolution
    terms ``u`` (any non-negative per-step weight; larger = more likely to err). ``top``: the
    round(:data:`SPOT_TOP` k) steps of largest u (ties by index); ``drawn``: the other k - len(top)
    drawn uniformly without replacement from the remaining steps (``seed``: default :data:`SPOT_SEED`).
    With k >= n every step is in ``top``."""
    u = np.nan_to_num(np.asarray(u, dtype=np.float64), nan=np.inf)
    n = len(u)
    k = spot_check_count(n)
    order = np.argsort(-u, kind="stable")
    if k >= n:
        return np.sort(order), np.zeros(0, dtype=np.int64)
    kt = int(round(SPOT_TOP * k))
    rest = order[kt:]
    rng = np.random.default_rng(SPOT_SEED if seed is None else seed)
    return np.sort(order[:kt]), np.sort(rest[rng.choice(len(rest), size=k - kt, replace=False)])


def spot_check_estimate(method: str, resolution: int, n: int, e_top, e_drawn, constants=None) -> tuple:
    """(rms, worst) statement of a raster call's error from some of its ``n`` steps computed again exactly.

    ``e_top``, ``e_drawn``: the metric error e_j = |Î_j - Î_exact,j| / max(Î_exact,j, :func:`call_floor` (Î))
    at the steps of :func:`spot_check_steps`, Î_exact from the exact clip engine (the floor from the
    call's own Î: the exact Î is known at the checked steps only). The top steps' e_j are known; the
    other n_r steps' sum of squares is estimated from the drawn ones (a simple random sample of them,
    k_d steps):

        T = Σ_top e_j² + n_r mean_drawn(e_j²),   Var T = n_r² (1 - k_d / n_r) s²(e_drawn²) / k_d
        up = sqrt((T + t_0.95(k_d - 1) sqrt(Var T)) / n)
        rms = c_rms up,   worst = c_max max(up, max over the checked steps of e_j)

    (c_rms, c_max) per method and resolution (:data:`SPOT_CONSTANTS`, the nearest in log2) fitted
    on the ten development shapes (tests/bench/bench_estimate.py --spot --fit, a 98 %
    leave-one-shape-out target): they cover what a sample misses (an error on a few unchecked steps
    that the two-resolution terms did not rank high). Checked on 22 shapes held out from the fit
    (results/render_spot.md; calls of 24 and 48 steps and of 240 and 480): the RMS statement covers
    98.0-99.1 % of the calls at a median of 1.3-1.5x the actual RMS, the worst-step statement
    97.0-98.8 % at 1.5-2.1x; on the four shapes built last (the clean check of this form) 95.5-99.5 %
    and 93.4-100 %. A miss is mostly small (actual over statement: median 1.2x, 90 % of the misses
    within 1.9x); the largest were 4.2x (RMS) and 6.1x (worst step). It is a statistical statement:
    a call whose error sits on a few steps that neither the ranking nor the draw finds is
    under-stated. Where every step was checked the statement is the call's actual error (no
    constant). ``constants``: (c_rms, c_max) instead of the fitted ones."""
    from scipy.stats import t as student_t
    if n == 0:
        return 0.0, 0.0
    e_top, e_drawn = (np.asarray(x, dtype=np.float64) for x in (e_top, e_drawn))
    if len(e_drawn) == 0:
        if len(e_top) < n:
            raise ValueError(f"spot check: {len(e_top)} of {n} steps checked and none drawn")
        return float(np.sqrt(np.mean(e_top ** 2))), float(np.max(e_top))
    c_rms, c_max = _nearest(SPOT_CONSTANTS[method], resolution) if constants is None else constants
    n_r = n - len(e_top)
    z = e_drawn ** 2
    kd = len(z)
    T = float(np.sum(e_top ** 2) + n_r * z.mean())
    var = n_r ** 2 * (1.0 - kd / n_r) * (z.var(ddof=1) if kd > 1 else z[0] ** 2) / kd
    up = float(np.sqrt((T + float(student_t.ppf(0.95, max(kd - 1, 1))) * np.sqrt(max(var, 0.0))) / n))
    seen = float(max(np.max(e_top, initial=0.0), np.max(e_drawn)))
    return float(c_rms * up), float(c_max * max(up, seen))


def _spot_check(shape, sun_body, obs_body, part_rotations, shadows, method, res, ihat, terms) -> tuple:
    """(rms, worst, k) of a raster call from :func:`spot_check_steps` computed again by the clip engine."""
    from lcsim_core.clip import clip_render
    top, drawn = spot_check_steps(call_units(method, res, ihat, *terms))
    ix = np.r_[top, drawn]
    sun, obs = _dirs(sun_body, "sun_body"), _dirs(obs_body, "obs_body")
    rot = None if part_rotations is None else np.asarray(part_rotations)[:, ix]
    exact = clip_render(shape, sun[ix], obs[ix], rot, shadows=shadows is not False).Ihat
    # the metric's denominator at a checked step from its exact Î (where the raster is far off, as on a
    # dark step it lights, its own Î would hide the error), the floor from the call's Î
    e = np.abs(ihat[ix] - exact) / np.maximum(np.maximum(exact, call_floor(ihat)), 1e-300)
    rms, worst = spot_check_estimate(method, res, len(ihat), e[:len(top)], e[len(top):])
    return rms, worst, len(ix)


def _bound_per_call(ihat, err) -> tuple:
    """(rms, max) of a per-step bound over the call's floor (the clip engine's round-off bound)."""
    ihat = np.asarray(ihat, dtype=np.float64)
    if ihat.size == 0:
        return 0.0, 0.0
    f = np.maximum(ihat, call_floor(ihat)) + 1e-300
    u = np.asarray(err, dtype=np.float64) / f
    return float(np.sqrt(np.mean(u * u))), float(np.max(u))


def _check_resolution(resolution) -> int:
    """A power-of-two tile side in [16, 4096] given as an integer (128.7 or 'abc' are errors)."""
    if isinstance(resolution, (bool, np.bool_)) or not isinstance(resolution, (int, np.integer, float,
                                                                                 np.floating)):
        raise InputError(f"resolution {resolution!r} must be an integer power of two in [16, {_ATLAS_MAX}]",
                         field="resolution")
    if not np.isfinite(resolution) or float(resolution) != int(resolution):
        raise InputError(f"resolution {resolution!r} must be an integer power of two in [16, {_ATLAS_MAX}]",
                         field="resolution")
    r = int(resolution)
    if r < 16 or r > _ATLAS_MAX or r & (r - 1):
        raise InputError(f"resolution {resolution} must be a power of two in [16, {_ATLAS_MAX}]",
                         field="resolution")
    return r


def _check_samples(samples, max_samples: int = 8) -> int:
    """MSAA samples of the pixel method: 0, 2, 4 or 8 (up to what the GL offers)."""
    ok = isinstance(samples, (int, np.integer)) and not isinstance(samples, (bool, np.bool_))
    if not ok or int(samples) not in (0, 2, 4, 8) or int(samples) > max_samples:
        raise InputError(f"samples {samples!r}: expected 0 or a power of two up to {max_samples}",
                         field="samples")
    return int(samples)


def _camera_basis(D: np.ndarray) -> list:
    """[e1, e2, D] (each (n,3)): orthonormal image axes of an orthographic camera looking along -D."""
    a = np.where((np.abs(D[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    e1 = np.cross(a, D)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    return [e1, np.cross(D, e1), D]


# --------------------------------------------------------------------------- entry point


def normalized_irradiance(shape, sun_body, obs_body, engine: str = "auto", resolution: int | None = None,
                          part_rotations=None, shadows: bool | None = None,
                          samples: int | None = None, method: str | None = None,
                          estimate: str | None = "auto") -> LightCurveResult:
    """Normalized irradiance Î (m²) per time step: the one entry point.

    ``engine``: "auto" (convex facet sum for a convex object, the clip engine for an
    assembly of convex parts, else shadowed; ``reason`` of the result says which and why),
    "convex" (facet sum, ignoring shadows even for a concave object: an
    approximation; reported with expected_rel_error NaN unless the object's convexity
    is already known), "shadowed" (raster) or "clip" (exact polygon clipping of shadows and
    occlusion, :mod:`lcsim_core.clip`; its error estimate is a round-off bound; it takes no
    ``method`` or ``samples``, and ``resolution`` does not apply to it). Only "auto" runs the convexity test (once per
    Shape, :attr:`lcsim_core.shape.Shape.is_convex`).
    ``method`` (shadowed engine, default :data:`DEFAULT_METHOD`): "facet" (exact float64
    facet terms times per-face visible-and-lit fractions, with a per-step error estimate;
    needs GL 4.3) or "pixel" (the shading pass summed over pixels, with MSAA).
    ``resolution``: tile side, an integer power of two in [16, 4096] (default
    :data:`DEFAULT_RESOLUTION`); ``samples``: MSAA samples of the pixel method (0, 2, 4, 8;
    default :data:`DEFAULT_SAMPLES`). ``part_rotations`` (P,n,3,3) overrides the
    rotations an :class:`Assembly` computes from its parts' motion. ``shadows``
    (shadowed engine): None = only if the object can shadow itself.
    ``estimate`` (shadowed engine): the per-step ``error_estimate``: "auto" (default: "checked" where
    the clip engine runs compiled (numba) or the object is an assembly of convex parts; else "model"
    for the facet method, which is free, and "two-resolution" for the pixel method, which has no
    single-pass estimate), "checked" (the two-resolution estimate per step, and per call a
    spot check: :func:`spot_check_count` steps computed again by the exact clip engine,
    :func:`spot_check_estimate`; see below; it costs a median 6 % of a 24-step call's time and 2 % of a
    480-step call's, but without the compiled kernel 4-20x the call), "two-resolution" (a second render
    of the same steps at half the resolution, compared block by block or face by face,
    :func:`two_resolution_estimate`: on shapes held out from its fitting it covers the
    actual error in 97-99 % of steps at a median of 5.5-8.9x the actual error,
    tests/bench/results/render_estimate.md; it costs the half-resolution render: 1.2-2.0x the
    call's wall time, median 1.4x, tests/bench/results/render_estimate_cost.md),
    "model" (facet method only: the single-pass per-face model, free: 96 % at 7.3-8.0x on the
    same held-out steps) or None (no estimate). Below 32 px there is no half resolution: the pixel method then
    has no estimate, the facet method the model's.

    Per call, ``call_error_rms`` states this call's RMS over its steps of e_j = |Î_j - Î_exact,j| /
    max(Î_exact,j, :func:`call_floor`) and ``call_error_max`` its worst step (None with estimate="model"
    or None). With estimate="checked" (the default where the clip engine runs compiled) from the spot
    check (``call_checked`` steps, ``timings["check"]``; tests/bench/results/render_spot.md: on 22 shapes
    held out from its fitting, 128-512 px, both methods, the RMS statement covers 98.0-99.1 % of the
    calls at a median of 1.3-1.5x the actual RMS, the worst-step statement 97.0-98.8 % at 1.5-2.1x;
    see :func:`spot_check_estimate`). With "two-resolution" from the two renders alone
    (:func:`call_error_estimate`): on six held-out shapes, 120 calls per setting (batches of 24 random
    geometries and 48-step light-curve arcs), 128-512 px, tests/bench/results/render_call_estimate.md:
    the RMS statement covers 95.0-99.2 % of the calls at a median of 2.3-3.1x the actual RMS
    (<= 3x in every setting but the facet method at 256 px, 3.11x); the
    worst-step statement covers 95.8-100 % at 2.8-5.0x, but on shapes built after its fit the pixel
    method's only 75-94 % (results/render_call_estimate.md). The clip engine states
    its round-off bound the same way, the convex engine on a convex mesh 0.
    """
    if engine not in ("auto", "convex", "shadowed", "clip"):
        raise InputError(f"engine {engine!r}; expected 'auto', 'convex', 'shadowed' or 'clip'", field="engine")
    if method not in (None, "facet", "pixel"):
        raise InputError(f"method {method!r}; expected 'facet' or 'pixel'", field="method")
    res = DEFAULT_RESOLUTION if resolution is None else _check_resolution(resolution)
    if samples is not None:
        _check_samples(samples)
    if estimate not in ("auto", "checked", "two-resolution", "model", None):
        raise InputError(f"estimate {estimate!r}; expected 'auto', 'checked', 'two-resolution', 'model' or None",
                         field="estimate")
    if engine == "clip" and (method is not None or samples is not None):
        raise InputError("method and samples apply to the shadowed engine; the clip engine takes neither",
                         field="method" if method is not None else "samples")
    if engine == "convex" or (engine == "auto" and shape.is_convex):
        t0 = time.perf_counter()
        ihat = convex_irradiance(shape, sun_body, obs_body, part_rotations)
        known = _known_convexity(shape)
        return LightCurveResult(ihat, "convex", None, 0.0 if known else float("nan"),
                                timings={"total": time.perf_counter() - t0},
                                error_estimate=np.zeros(len(ihat)) if known else None,
                                reason="convex object: no face can shadow another" if engine == "auto"
                                else "asked for", call_error_rms=0.0 if known else None,
                                call_error_max=0.0 if known else None)
    auto_clip = (engine == "auto" and method is None and samples is None and resolution is None
                 and _auto_clip(shape))
    if engine == "clip" or auto_clip:
        from lcsim_core.clip import clip_render
        t0 = time.perf_counter()
        out = clip_render(shape, sun_body, obs_body, part_rotations, shadows=shadows is not False)
        ihat, err = out.Ihat, out.error_estimate
        exp = float(np.max(err / np.maximum(ihat, 0.1 * np.median(ihat) + 1e-300))) if len(ihat) else 0.0
        timings = dict(out.timings)
        timings["total"] = time.perf_counter() - t0
        if not auto_clip:
            why = "asked for"
        elif _convex_parts_assembly(shape):
            why = ("assembly of convex parts: exact polygon clipping of the shadows parts cast on each other "
                   "(faster and exact; tests/bench/bench_clip.py)")
        else:
            why = ("concave object: exact polygon clipping of shadows and occlusion (compiled kernel; the raster "
                   "engine errs by ~0.7 % on average on held-out concave shapes, tests/bench/results/render_clip.md)")
        c_rms, c_max = _bound_per_call(ihat, err)
        return LightCurveResult(ihat, "clip", None, exp, shadows is not False, timings, err, "clip",
                                reason=why, call_error_rms=c_rms, call_error_max=c_max)
    if method is None:
        method = DEFAULT_METHOD if samples is None and _context().version_code >= 430 else "pixel"
    if method == "facet" and samples is not None:
        raise InputError("samples (MSAA) apply to method='pixel' only; the facet method takes none",
                         field="samples")
    if estimate == "auto":
        # per call, the spot check is the statement that held on shapes built after its fit (the two renders
        # alone fell to 75-94 % for the pixel method; the facet method's largest per-step model estimate sat
        # at 3.6-4.4x the worst step; ranking the checked steps by that free model instead of the second
        # render needed c 2.4-4.4, 4.2-4.4x: results/render_spot.md, RESULTS.md). Only where the clip engine
        # is fast: without its compiled kernel the numpy/GEOS path took 17-163 s for the 66 steps of a
        # 480-step call at 6-15k faces, 4-20x the raster call; there the facet method keeps its free
        # single-pass model (96 % of steps at 7.3-8.0x) and the pixel method the two renders
        estimate = "checked" if _auto_clip(shape) else "model" if method == "facet" else "two-resolution"
    if estimate == "model" and method != "facet":
        raise InputError("estimate='model' is the facet method's single-pass estimate; the pixel method has "
                         "only 'checked', 'two-resolution' or None", field="estimate")
    smp = DEFAULT_SAMPLES if samples is None else int(samples)
    renderer = _renderer(shape, res, shadows, smp, method)
    checked = estimate == "checked" and res >= 32
    two = estimate in ("two-resolution", "checked") and res >= 32
    t0 = time.perf_counter()
    before = dict(renderer.timings)
    renderer.capture = two
    try:
        ihat = renderer.render(sun_body, obs_body, part_rotations)
    finally:
        renderer.capture = False
    timings = {k: renderer.timings[k] - before[k] for k in before}
    err = renderer.last_error if method == "facet" and estimate is not None else None
    c_rms = c_max = None
    if two:
        t1 = time.perf_counter()
        detail = renderer.last_detail
        half = _renderer(shape, res // 2, shadows, smp, method)
        half.capture = True
        try:
            ihat_half = half.render(sun_body, obs_body, part_rotations)
        finally:
            half.capture = False
        terms = two_resolution_terms(method, ihat, ihat_half, detail, half.last_detail, renderer.shape.n_faces)
        err = two_resolution_estimate(method, res, ihat, ihat_half, detail, half.last_detail,
                                      renderer.shape.n_faces, renderer.last_error if method == "facet" else None,
                                      terms=terms)
        timings["estimate"] = time.perf_counter() - t1
        if checked:
            t1 = time.perf_counter()
            c_rms, c_max, n_checked = _spot_check(shape, sun_body, obs_body, part_rotations, shadows, method, res,
                                                  ihat, terms)
            timings["check"] = time.perf_counter() - t1
        else:
            c_rms, c_max = call_error_estimate(method, res, ihat, *terms)
    timings["total"] = time.perf_counter() - t0
    if checked:
        # the spot check's worst-step statement (both methods: it held on shapes built after its fit,
        # results/render_spot.md)
        exp = c_max
    elif method == "facet" and err is not None:
        exp = float(np.max(err / np.maximum(ihat, 0.1 * np.median(ihat) + 1e-300))) if len(ihat) else 0.0
    elif c_max is not None:
        # the pixel method with the two-resolution estimate: the call's worst-step statement, from
        # the scene (the fitted mean expected_error sat below the call's mean error on 41-46 % of
        # held-out calls)
        exp = c_max
    else:
        exp = expected_error(res, smp)
    return LightCurveResult(ihat, "shadowed", res, exp, renderer.shadows, timings, err, method,
                            reason="asked for" if engine == "shadowed" else
                            "concave object: raster shadows (a resolution, method or samples was given, or the "
                            "clip engine's compiled kernel is unavailable)", call_error_rms=c_rms,
                            call_error_max=c_max, call_checked=n_checked if checked else None)


def _auto_clip(obj) -> bool:
    """engine="auto" takes the exact clip engine for every object that is not convex: an assembly
    of several closed convex parts (the night's box-wing: parts shadow only each other) and,
    with the compiled narrow phase (:mod:`lcsim_core.clipkernel`, numba), any concave mesh or
    assembly (tests/bench/results/render_clip.md: exact, and at ~10^3 faces several times
    faster than the raster engine on llvmpipe)."""
    if _convex_parts_assembly(obj):
        return True
    from lcsim_core.clip import kernel_available
    return kernel_available()


def _convex_parts_assembly(obj) -> bool:
    if not isinstance(obj, Assembly) or obj.n_parts < 2:
        return False
    return all(p.shape.is_closed and p.shape.is_convex for p in obj.parts)


def _known_convexity(obj) -> bool:
    """True when the object is known to be convex without running the test now."""
    if isinstance(obj, Shape):
        return bool(obj.__dict__.get("is_convex", False))
    if isinstance(obj, Assembly):
        return obj.n_parts == 1 and _known_convexity(obj.parts[0].shape) and obj.is_convex
    return False


def _renderer(shape, resolution: int, shadows, samples: int, method: str | None = None) -> ShadowRenderer:
    """A cached renderer per (object, resolution, shadows, samples, method) in this thread; the key holds
    the object's id and the entry the object itself, so an id reused after the object died never hits."""
    cache = getattr(_LOCAL, "renderers", None)
    if cache is None:
        cache = _LOCAL.renderers = {}
    key = (id(shape), resolution, shadows, samples, method)
    hit = cache.get(key)
    if hit is None or hit.obj is not shape:
        if len(cache) >= 8:
            cache.pop(next(iter(cache))).release()
        hit = cache[key] = ShadowRenderer(shape, resolution, shadows, samples=samples, method=method)
    return hit


# --------------------------------------------------------------------------- fidelity from the noise

#: resolutions :func:`fidelity_irradiance` tries, cheapest first
FIDELITY_RESOLUTIONS = (64, 128, 256, 512)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


def fidelity_irradiance(shape, sun_body, obs_body, sigma, fraction: float = 0.1, part_rotations=None,
                        resolutions=FIDELITY_RESOLUTIONS, max_span_deg: float = 3.0,
                        interpolate: bool = True) -> LightCurveResult:
    """Î (m²) per exposure at the cheapest engine setting whose error stays below
    ``fraction`` of that exposure's photometric σ (``sigma`` (n,), in the same m² units
    as Î: σ_Î = Î σ_flux / flux).

    Decisions, per exposure (reported in ``result.decisions``):

    1. Convex object: the exact facet sum, nothing rendered (error 0).
    2. Otherwise the exact unshadowed facet sum C_j is formed for every exposure (float64,
       cheap) and only the shadow deficit D_j = C_j - Î_j needs the GPU. Exposures are
       cut into runs where the Sun and observer directions (body frame) move less than
       ``max_span_deg`` from the run's first exposure; the ends of each run are rendered
       and the run is bisected: its middle exposure is rendered and compared with the
       deficit interpolated linearly (in exposure index) from the ends; when the
       difference is under half the budget of every exposure in the run, the others are
       interpolated (``skipped``), else both halves are bisected in turn. ``interpolate=False`` renders every
       exposure.
    3. Every rendered exposure starts at the cheapest of ``resolutions``; one whose
       facet-method error estimate exceeds half its budget (the single-pass model,
       ``estimate="model"``: against the exact clip engine it bounds ~96 % of the steps on
       held-out shapes, not all, tests/bench/results/render_estimate.md; the two-resolution
       estimate would cost a half-resolution render per try) is rendered again at the next,
       up to the last (then flagged ``over_budget``).

    ``decisions``: ``rendered`` (n,) bool, ``resolution`` (n,) int (0 = interpolated or
    not rendered), ``budget`` (n,) m², ``estimate`` (n,) m² (per exposure: the engine's
    estimate for a rendered one, the bisection check plus its ends' interpolated estimates
    for an interpolated one), ``over_budget`` (n,) bool, ``reason`` one line, ``renders``
    (steps rendered, per resolution) and ``skipped`` (exposures interpolated).
    The skips are tested against the full path (every exposure at the top resolution)
    in tests/test_render_fidelity.py.
    """
    t0 = time.perf_counter()
    L = _dirs(sun_body, "sun_body")
    O = _dirs(obs_body, "obs_body")
    n = len(L)
    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n,)).copy()
    if not np.all(np.isfinite(sig)) or np.any(sig <= 0.0):
        raise InputError("sigma must be finite and positive for every exposure", field="sigma")
    if not (0.0 < float(fraction) < 1.0):
        raise InputError(f"fraction {fraction} must lie in (0, 1)", field="fraction")
    res_list = [_check_resolution(r) for r in resolutions]
    if not res_list:
        raise InputError("resolutions is empty", field="resolutions")
    budget = float(fraction) * sig
    decisions = {"rendered": np.zeros(n, dtype=bool), "resolution": np.zeros(n, dtype=np.int64),
                 "budget": budget, "estimate": np.zeros(n), "over_budget": np.zeros(n, dtype=bool),
                 "renders": {r: 0 for r in res_list}, "skipped": 0}
    if shape.is_convex:
        ihat = convex_irradiance(shape, L, O, part_rotations)
        decisions["reason"] = "convex object: exact facet sum, nothing rendered"
        return LightCurveResult(ihat, "convex", None, 0.0, timings={"total": time.perf_counter() - t0},
                                error_estimate=np.zeros(n), decisions=decisions)
    if isinstance(shape, Assembly):
        rot = shape.rotations(L) if part_rotations is None else np.asarray(part_rotations, dtype=np.float64)
    else:
        rot = np.broadcast_to(np.eye(3), (1, n, 3, 3))
    exact = exact_facet_sum(shape, L, O, rot)
    deficit = np.full(n, np.nan)
    est = np.zeros(n)

    def render_steps(ix):
        """Render steps ix, each at the cheapest resolution meeting its budget."""
        todo = np.asarray(ix, dtype=np.int64)
        for k, r in enumerate(res_list):
            if len(todo) == 0:
                break
            one = normalized_irradiance(shape, L[todo], O[todo], engine="shadowed", resolution=r,
                                        part_rotations=rot[:, todo] if isinstance(shape, Assembly) else None,
                                        method="facet", estimate="model")
            got, err = one.Ihat, one.error_estimate
            deficit[todo] = exact[todo] - got
            est[todo] = err
            decisions["resolution"][todo] = r
            decisions["renders"][r] += len(todo)
            ok = err <= 0.5 * budget[todo]     # half the budget: the estimate bounds ~90 % of cases
            if k == len(res_list) - 1:
                decisions["over_budget"][todo[~ok]] = True
            todo = todo[~ok]
        decisions["rendered"][np.asarray(ix, dtype=np.int64)] = True

    if not interpolate or n <= 2:
        render_steps(np.arange(n))
    else:
        # runs: a new run starts where L or O has moved max_span_deg from the run's start
        starts = [0]
        for j in range(1, n):
            s0 = starts[-1]
            if _angle_deg(L[s0:s0 + 1], L[j:j + 1])[0] > max_span_deg or \
                    _angle_deg(O[s0:s0 + 1], O[j:j + 1])[0] > max_span_deg:
                starts.append(j)
        ends = np.unique(np.r_[starts, np.array(starts[1:]) - 1, n - 1])
        render_steps(ends)
        segs = [(int(a), int(b)) for a, b in zip(ends[:-1], ends[1:]) if b - a > 1]
        while segs:
            mids = np.array([(a + b) // 2 for a, b in segs])
            render_steps(mids)
            nxt = []
            for (a, b), m in zip(segs, mids):
                w = (m - a) / (b - a)
                pred = (1 - w) * deficit[a] + w * deficit[b]
                resid = abs(pred - deficit[m])          # the interpolation's error at m
                if resid <= 0.5 * budget[a:b + 1].min():
                    inner = np.setdiff1d(np.arange(a + 1, b), [m])
                    ww = (inner - a) / (b - a)
                    # interpolate each half from its own ends (m is rendered)
                    for lo, hi in ((a, m), (m, b)):
                        sel = inner[(inner > lo) & (inner < hi)]
                        if len(sel):
                            wv = (sel - lo) / (hi - lo)
                            deficit[sel] = (1 - wv) * deficit[lo] + wv * deficit[hi]
                            est[sel] = resid + (1 - wv) * est[lo] + wv * est[hi]
                    decisions["skipped"] += len(inner)
                    del ww
                else:
                    nxt += [(a, int(m)), (int(m), b)]
            segs = [(a, b) for a, b in nxt if b - a > 1]
    ihat = exact - deficit
    decisions["estimate"] = est
    n_r = int(decisions["rendered"].sum())
    decisions["reason"] = (f"{n_r} of {n} exposures rendered ({', '.join(f'{v} at {r}px' for r, v in decisions['renders'].items() if v)}), "
                           f"{decisions['skipped']} interpolated where the bisection check stayed under half the "
                           f"budget ({fraction:.0%} of sigma); {int(decisions['over_budget'].sum())} over budget at "
                           f"{res_list[-1]}px")
    floor = 0.1 * np.median(ihat) + 1e-300
    exp = float(np.max(est / np.maximum(ihat, floor))) if n else 0.0
    return LightCurveResult(ihat, "shadowed", int(decisions["resolution"].max()), exp, True,
                            {"total": time.perf_counter() - t0}, est, "facet", decisions)
