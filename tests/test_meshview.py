"""lcsim_core.meshview against Lambert's law: an axis-aligned cube seen along -z shows only its +z face,
whose every pixel is colour * (ambient + (1 - ambient) * n·l); a quarter turn shows another face."""
from __future__ import annotations

import numpy as np
import pytest

from lcsim_core.render import gl_unavailable_reason

pytestmark = pytest.mark.skipif(gl_unavailable_reason() is not None, reason=str(gl_unavailable_reason()))


def test_cube_face_shading_and_rotation():
    from lcsim_core.meshview import render_mesh, rotation_from_drag
    from lcsim_core.models import load_model
    m = load_model("cube").mesh
    colour, bg, light = (0.8, 0.6, 0.4), (0.0, 0.0, 0.0), np.array([0.3, 0.4, 0.866])
    light = light / np.linalg.norm(light)
    img = render_mesh(m.vertices, m.faces, np.eye(3), (120, 80), colour=colour, background=bg, light=light)
    assert img.shape == (80, 120, 3) and img.dtype == np.uint8
    face = img[40, 60].astype(float) / 255
    expect = np.array(colour) * (0.18 + 0.82 * light[2])
    assert np.allclose(face, expect, atol=2 / 255)
    lit = np.any(img > 0, axis=2)
    # the face is a square of side 2 in a bounding sphere of radius sqrt(3), scaled to 0.85 of the
    # 80-px viewport half-height: side 80 * 0.85 / sqrt(3) px, centred (the 120-px width is letterboxed)
    side = 80 * 0.85 / np.sqrt(3)
    rows, cols = np.nonzero(lit)
    assert abs((rows.max() - rows.min() + 1) - side) <= 2 and abs((cols.max() - cols.min() + 1) - side) <= 2
    assert abs(cols.mean() - 59.5) < 1 and abs(rows.mean() - 39.5) < 1
    # a quarter turn about y (a drag of 180 px at 0.5 deg/px) brings the -x face to the front: n = (0,0,1)
    # again, so the same shade; a 45-degree turn shows two faces with different shades
    R90 = rotation_from_drag(180.0, 0.0)
    assert np.allclose(R90 @ [-1, 0, 0], [0, 0, 1], atol=1e-12)
    img90 = render_mesh(m.vertices, m.faces, R90, (120, 80), colour=colour, background=bg, light=light)
    assert np.allclose(img90[40, 60].astype(float) / 255, expect, atol=2 / 255)
    img45 = render_mesh(m.vertices, m.faces, rotation_from_drag(90.0, 0.0), (120, 80), colour=colour,
                        background=bg, light=light)
    assert len({tuple(p) for p in img45[40, 30:90]} - {(0, 0, 0)}) >= 2
