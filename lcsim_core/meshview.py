"""A small picture of a mesh for viewers: flat Lambert-shaded triangles, orthographic, through the
project's moderngl offscreen context (EGL standalone, one per thread: :func:`lcsim_core.render._context`).

:func:`render_mesh` returns an RGB ``uint8`` array (rows top to bottom); the desk app turns it into a
QImage. No Qt here. ``rotation`` is a 3x3 matrix applied to the body-frame vertices (view = R @ v);
the camera looks along -z of the view frame, x to the right, y up.
"""
from __future__ import annotations

import numpy as np

__all__ = ["render_mesh", "rotation_from_drag"]

_VS = """
#version 330
uniform mat3 R;
uniform float scale;
uniform vec3 centre;
in vec3 pos;
in vec3 nrm;
out vec3 v_n;
void main() {
    vec3 p = R * (pos - centre) * scale;
    v_n = R * nrm;
    gl_Position = vec4(p.x, p.y, -p.z * 0.5, 1.0);
}
"""
_FS = """
#version 330
uniform vec3 light;
uniform vec3 colour;
in vec3 v_n;
out vec4 f;
void main() {
    float d = max(dot(normalize(v_n), light), 0.0);
    f = vec4(colour * (0.18 + 0.82 * d), 1.0);
}
"""


def rotation_from_drag(dx: float, dy: float, R: np.ndarray | None = None, deg_per_px: float = 0.5) -> np.ndarray:
    """Trackball-style update: a drag of (dx, dy) pixels turns the view about its y axis (dx) and x axis
    (dy, screen y down), composed on the left of ``R``."""
    R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    ay, ax = np.radians(dx * deg_per_px), np.radians(dy * deg_per_px)
    cy, sy, cx, sx = np.cos(ay), np.sin(ay), np.cos(ax), np.sin(ax)
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    return Rx @ Ry @ R


def render_mesh(vertices, faces, rotation=None, size=(400, 400), colour=(0.85, 0.72, 0.45),
                background=(0.08, 0.09, 0.12), light=(0.35, 0.45, 0.82)) -> np.ndarray:
    """Render a triangle mesh (n,3 vertices, m,3 faces) to an (h, w, 3) uint8 image on this thread's GL
    context. The mesh is centred on its bounding-box centre and scaled to fill ~85 % of the shorter side."""
    from lcsim_core.render import _context, _park

    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    w, h = int(size[0]), int(size[1])
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    tri = V[F]                                               # (m, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0))
    radius = float(np.max(np.linalg.norm(V - centre, axis=1))) or 1.0
    aspect = w / h
    data = np.concatenate([tri.reshape(-1, 3), np.repeat(n, 3, axis=0)], axis=1).astype("f4")
    ctx = _context()
    prog = ctx.program(vertex_shader=_VS, fragment_shader=_FS)
    vbo = ctx.buffer(data.tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f 3f", "pos", "nrm")])
    fbo = ctx.simple_framebuffer((w, h), components=4)
    try:
        fbo.use()
        ctx.enable(ctx.DEPTH_TEST)
        fbo.clear(*background, 1.0, depth=1.0)
        # rows of R (column-major upload: send the transpose so GLSL's R*v equals numpy's R @ v)
        prog["R"].write(R.T.astype("f4").tobytes())
        prog["scale"].value = 0.85 / radius
        prog["centre"].value = tuple(float(c) for c in centre)
        L = np.asarray(light, dtype=np.float64)
        prog["light"].value = tuple(float(c) for c in L / np.linalg.norm(L))
        prog["colour"].value = tuple(float(c) for c in colour)
        if aspect != 1.0:                                    # keep the mesh's proportions
            ctx.viewport = ((w - min(w, h)) // 2, (h - min(w, h)) // 2, min(w, h), min(w, h))
        vao.render()
        ctx.finish()
        img = np.frombuffer(fbo.read(components=3, alignment=1), dtype=np.uint8).reshape(h, w, 3)
        return np.ascontiguousarray(img[::-1])
    finally:
        ctx.disable(ctx.DEPTH_TEST)
        _park(ctx)
        for o in (vao, vbo, fbo, prog):
            o.release()
