"""Exact pixel-overlap weights for circular, annular and stadium ("pill") apertures.

Pixel convention (as astropy.wcs and photutils): pixel ``[i, j]`` covers
``x in [j - 0.5, j + 0.5]``, ``y in [i - 0.5, i + 0.5]``; its centre is ``(j, i)``.

Circle: the method of pixel-corner cumulants. For a disk of radius r centred
at the origin let ``Q(x, y)`` be the *signed* area of the disk inside the
rectangle spanned by the origin and the point (x, y) (positive when x and y
have the same sign). Q is analytic: with x, y clipped to [0, r],
``Q = y * xa + S(x) - S(xa)``, ``xa = min(x, sqrt(r^2 - y^2))`` and
``S(x) = (x sqrt(r^2 - x^2) + r^2 asin(x / r)) / 2`` the primitive of the
circle's half-height. The overlap of the disk with any pixel is the mixed
second difference of Q over the pixel's four corners, so a stamp of s x s
pixels needs Q at its (s + 1)^2 corners only: one vectorized evaluation for
all stamps at once, exact to rounding, and the interior pixels come out as
exactly 1 and the far ones as exactly 0 without a separate test.

Stadium (the Minkowski sum of a segment of length L and a disk of radius r):
in the streak's own frame (u along, v across) it is the rectangle
``|u| <= L/2, |v| <= r`` plus the two half-disks beyond its ends. Only the
boundary pixels (centre within r +- sqrt(2)/2 of the segment) need work; the
others are 0 or 1. For those, the pixel square is clipped against the
rectangle (Sutherland-Hodgman, vectorized with a fixed vertex count, outside
vertices projected onto the clip line, which adds only zero-area
degeneracies) and its area taken by the shoelace formula; for each cap the
square clipped to the half-plane beyond the end is intersected with the disk
exactly, by summing over polygon edges the signed area of the triangle
(centre, edge) inside the disk (triangle pieces inside, circular sectors
outside).
"""
from __future__ import annotations

import numpy as np

__all__ = ["circular_weights", "pill_weights"]


def _prim(x: np.ndarray, r: float | np.ndarray) -> np.ndarray:
    """Primitive of sqrt(r^2 - x^2) on [0, r]."""
    return 0.5 * (x * np.sqrt(np.maximum(r * r - x * x, 0.0)) + r * r * np.arcsin(np.clip(x / r, -1.0, 1.0)))


def _quadrant(x: np.ndarray, y: np.ndarray, r) -> np.ndarray:
    """Signed area of the disk (origin, r) in the rectangle between the origin and (x, y)."""
    sx, sy = np.sign(x), np.sign(y)
    ax = np.minimum(np.abs(x), r)
    ay = np.minimum(np.abs(y), r)
    xa = np.minimum(ax, np.sqrt(np.maximum(r * r - ay * ay, 0.0)))
    return sx * sy * (ay * xa + _prim(ax, r) - _prim(xa, r))


def circular_weights(x: np.ndarray, y: np.ndarray, r, x0: np.ndarray, y0: np.ndarray, size: int) -> np.ndarray:
    """Exact overlap of disks (x, y, r) with ``size`` x ``size`` stamps whose pixel [0, 0] is (x0, y0).

    All arguments broadcast over n apertures; returns (n, size, size) float64 in [0, 1].
    """
    x = np.atleast_1d(np.asarray(x, float))
    y = np.atleast_1d(np.asarray(y, float))
    r = np.broadcast_to(np.asarray(r, float), x.shape)[:, None, None]
    edges = np.arange(size + 1) - 0.5
    ex = (np.asarray(x0)[..., None] + edges) - x[:, None]          # (n, s+1) corner x offsets
    ey = (np.asarray(y0)[..., None] + edges) - y[:, None]
    q = _quadrant(ex[:, None, :], ey[:, :, None], r)               # (n, s+1, s+1), [row = y, col = x]
    return q[:, 1:, 1:] - q[:, 1:, :-1] - q[:, :-1, 1:] + q[:, :-1, :-1]


# ---------------------------------------------------------------- stadium ---

def _clip(poly: np.ndarray, a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Clip polygons (m, k, 2) to the half-planes a . p <= c (a (m, 2), c (m,)); returns (m, 2k, 2).

    Each vertex gives two outputs: itself (projected onto the line when
    outside) and the edge's crossing point (or a copy of the first output when
    the edge does not cross). The projections and copies are collinear with
    their neighbours on the clip line, so they add no area.
    """
    d = np.einsum("mkj,mj->mk", poly, a) - c[:, None]               # signed distance * |a|
    nxt = np.roll(poly, -1, axis=1)
    dn = np.roll(d, -1, axis=1)
    inside = (d <= 0)[..., None]
    proj = poly - (np.maximum(d, 0.0) / np.einsum("mj,mj->m", a, a)[:, None])[..., None] * a[:, None, :]
    first = np.where(inside, poly, proj)
    cross = ((d < 0) & (dn > 0)) | ((d > 0) & (dn < 0))
    t = np.where(cross, d / np.where(cross, d - dn, 1.0), 0.0)[..., None]
    second = np.where(cross[..., None], poly + t * (nxt - poly), first)
    return np.stack([first, second], axis=2).reshape(poly.shape[0], -1, 2)


def _shoelace(poly: np.ndarray) -> np.ndarray:
    nxt = np.roll(poly, -1, axis=1)
    return 0.5 * np.sum(poly[..., 0] * nxt[..., 1] - poly[..., 1] * nxt[..., 0], axis=1)


def _disk_polygon_area(poly: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Exact area of (counter-clockwise) polygons (m, k, 2), relative to a disk centre at 0, inside radius r (m,)."""
    p = poly
    q = np.roll(poly, -1, axis=1)
    d = q - p
    rr = (r * r)[:, None]
    aa = np.sum(d * d, axis=-1)
    bb = np.sum(p * d, axis=-1)
    cc = np.sum(p * p, axis=-1) - rr
    disc = bb * bb - aa * cc
    ok = (disc > 0) & (aa > 0)
    sq = np.sqrt(np.where(ok, disc, 0.0))
    safe_a = np.where(aa > 0, aa, 1.0)
    t1 = np.where(ok, np.clip((-bb - sq) / safe_a, 0.0, 1.0), 0.0)
    t2 = np.where(ok, np.clip((-bb + sq) / safe_a, 0.0, 1.0), 0.0)
    p1 = p + t1[..., None] * d
    p2 = p + t2[..., None] * d

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    def sector(u, v):
        return 0.5 * rr * np.arctan2(cross(u, v), np.sum(u * v, axis=-1))

    return np.sum(sector(p, p1) + 0.5 * cross(p1, p2) + sector(p2, q), axis=1)


def pill_weights(x1, y1, x2, y2, r, x0, y0, shape: tuple[int, int]) -> np.ndarray:
    """Exact overlap of stadia (segment (x1, y1)-(x2, y2), radius r) with stamps of ``shape`` (rows, cols).

    Arguments broadcast over n apertures; (x0, y0) is each stamp's pixel [0, 0].
    Returns (n, rows, cols) float64 in [0, 1]. A zero-length segment gives the disk.
    """
    x1, y1, x2, y2 = (np.atleast_1d(np.asarray(v, float)) for v in (x1, y1, x2, y2))
    n = x1.shape[0]
    r = np.broadcast_to(np.asarray(r, float), (n,))
    x0 = np.broadcast_to(np.asarray(x0), (n,))
    y0 = np.broadcast_to(np.asarray(y0), (n,))
    ny, nx = shape
    mx, my = 0.5 * (x1 + x2), 0.5 * (y1 + y2)
    dx, dy = x2 - x1, y2 - y1
    length = np.hypot(dx, dy)
    ux = np.where(length > 0, dx / np.where(length > 0, length, 1.0), 1.0)
    uy = np.where(length > 0, dy / np.where(length > 0, length, 1.0), 0.0)
    half = 0.5 * length
    # pixel centres in the streak frame (u along, v across), (n, ny, nx)
    px = (x0[:, None, None] + np.arange(nx)[None, None, :]) - mx[:, None, None]
    py = (y0[:, None, None] + np.arange(ny)[None, :, None]) - my[:, None, None]
    px, py = np.broadcast_arrays(px, py)
    u = px * ux[:, None, None] + py * uy[:, None, None]
    v = -px * uy[:, None, None] + py * ux[:, None, None]
    du = np.maximum(np.abs(u) - half[:, None, None], 0.0)
    dist = np.hypot(du, v)                                          # distance to the segment
    w = (dist <= r[:, None, None] - np.sqrt(0.5)).astype(float)
    edge = np.abs(dist - r[:, None, None]) < np.sqrt(0.5)
    k, i, j = np.nonzero(edge)
    if k.size:
        corners = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])   # CCW in (x, y)
        cx = px[k, i, j][:, None] + corners[:, 0]
        cy = py[k, i, j][:, None] + corners[:, 1]
        uk, vk = ux[k][:, None], uy[k][:, None]
        sq = np.stack([cx * uk + cy * vk, -cx * vk + cy * uk], axis=-1)   # rotation keeps CCW
        hk, rk = half[k], r[k]
        one = np.ones_like(hk)
        zero = np.zeros_like(hk)
        rect = sq
        for a, c in (((one, zero), hk), ((-one, zero), hk), ((zero, one), rk), ((zero, -one), rk)):
            rect = _clip(rect, np.stack(a, axis=-1), c)
        area = _shoelace(rect)
        for sgn in (1.0, -1.0):                                     # caps beyond u = +-L/2
            cap = _clip(sq, np.stack([-sgn * one, zero], axis=-1), -hk)
            cap = cap - np.stack([sgn * hk, zero], axis=-1)[:, None, :]
            area = area + _disk_polygon_area(cap, rk)
        w[k, i, j] = np.clip(area, 0.0, 1.0)
    return w
