"""Compiled narrow phase of the clip engine (:mod:`lcsim_core.clip`): exact lit-and-visible
fractions of every face, per step, with numba.

The geometry is that of :mod:`lcsim_core.clip` (see its docstring): for a receiver face f
turned towards the Sun L and the observer O, every occluding triangle g is clipped to the
open half-space in front of f's plane and projected along L (its shadow) or O (what it
hides) onto f's plane; the part of f that is lit and visible is f minus the union of those
convex polygons. This module computes that union's area exactly (up to round-off) for every
(step, face) in compiled loops, where the numpy/GEOS path spends its time in array
bookkeeping and GEOS calls:

- broad phase, per step and direction D: every face that can occlude along D (closed mesh:
  those with N·D > 0, where a ray leaves the solid; open surfaces: all) is projected on the
  plane perpendicular to D and binned by its bounding box in a uniform grid (counting sort);
  each receiver visits only the occluders in the cells its own projected box covers.
  Cells hold their occluders in order of decreasing far depth (a counting sort into depth
  buckets), so a receiver stops scanning a cell at the first bucket wholly behind it.
  Occluders enter the grid as units: a pair of triangles sharing an edge (paired once per
  shape, :func:`lcsim_core.clip.quad_pairs`) whose two faces both occlude along D and whose
  projection perpendicular to D is a strictly convex quadrilateral is one unit (the union of
  the two triangles' projections along D onto any plane is then that quadrilateral: the
  projection is affine); before the pairs, a convex coplanar patch (three or more faces of one
  plane whose union is a convex polygon of at most 8 corners, :func:`lcsim_core.clip.convex_patches`)
  whose faces all occlude is one unit; every other occluding face is a unit of its own. The
  scan reads the units' boxes as float32 rounded outwards (a looser box test, never a missed
  overlap). A receiver skips the units of its own coplanar patch (:func:`lcsim_core.clip.plane_groups`:
  every vertex of them within a bound under eps / 4 of its plane, so the depth test below would
  reject each of their triangles: the skip changes nothing but the time; on the ~10^4-face gear
  60 % of the candidates visited had been such neighbours). A receiver of one of the largest
  planes also skips a direction where the box of everything in front of its plane
  (:func:`lcsim_core.clip.plane_fronts`, rigid shapes) seen along it misses its own box.
- narrow phase: the occluder is clipped to s = n_f·(x - o_f) > 0 and projected along D onto
  f's plane (orthonormal 2-D basis of the plane). A pair unit lying wholly in front of f's
  plane (all four corners s > 0, each triangle reaching past the depth tolerance like a single
  triangle must) needs no clip: its four projected corners are subtracted as one convex
  polygon, one subtraction where its triangles took two and no cut along the shared diagonal.
  Otherwise (it straddles f's plane, where clipping a bent quadrilateral is not the union of its
  clipped triangles, or f is one of its faces) its two triangles are done apart as above.
  A patch unit is flat, so clipping it to s > 0 and projecting its corners is the union of its
  clipped, projected triangles wherever each triangle passes its own test (a vertex past eps):
  taken as one polygon when a bound says so (smin + wmin (smax - smin) / diam > 2 eps, wmin the
  smallest member altitude, diam the corners' diameter) or, where it straddles f's plane, when
  each member's own test either takes it or finds it wholly behind; a patch with no corner past
  eps / 2 is skipped (no member can reach past eps); otherwise its triangles are done apart.
- the uncovered part of f is kept as a list of disjoint convex fragments (at first f's
  triangle); each projection is subtracted from it by successive convex differences (each
  fragment it overlaps is cut along its edges in turn: the part outside an edge is a new
  fragment, the rest goes on to the next edge, what is left inside all of them is dropped).
  f's covered fraction is 1 - (area of the fragments) / (area of f): exact, as the union below.
  The face's work ends as soon as no fragment is left (fully shadowed or hidden, however many
  occluders that takes), and an occluder whose projection misses the box of what is left is
  skipped unclipped. Fragments of area under 1e-15 of the face are dropped (round-off slivers
  along the shared edges of the pieces). Over FC fragments (rare: many overlapping layers
  crossing at odd angles), the face is done again the older way below: each projection clipped
  to f's triangle (Sutherland-Hodgman) and the pieces united.
- union of a face's pieces (that fallback): when the Sun pieces are pairwise disjoint and so are the
  observer pieces (a ray leaving a closed mesh crosses one layer), |union| = Σ Sun pieces +
  Σ observer pieces - Σ |Sun ∩ observer| pairwise (each a convex clip), exact; otherwise the
  vertical-slab method: the x of every vertex and of every crossing of two pieces' edges cut
  the plane into slabs inside which each piece is a trapezoid and the union's vertical length
  is linear in x, so its value at the slab's middle times the width is the slab's area,
  exact, and a continuous function of the input (shared and collinear edges, which the
  pieces of a mesh have everywhere, need no special case).
- degenerate input to the clipping: vertices of a piece within 1e-12 of the face's size are
  merged and edges under 1e-9 of it are no clip lines (the direction of such an edge is
  round-off: one of 2e-18 cut away part of a face before this rule), so every tolerance
  moves a face's covered fraction by ~1e-12 at most, the size of the reported bound (the
  dropped fragments: at most FC plus the cuts made, 1e-15 of the face each).

Why hand-written and compiled: no library computes polygonal shadow fractions for light
curves; GEOS (shapely) unites polygons exactly but costs ~10 µs a call from Python, and the
union per face here is a few hundred flops. numba (a well-kept compiler for numeric Python)
keeps the code in Python and the speed of C; compiled functions are cached on disk
(``cache=True``: the first call on a machine compiles for ~20-50 s on 2 cores; later
processes load it in well under a second). The helpers that allocate nothing are compiled
without numba's reference counting (``_nrt=False``), and no array variable is reassigned inside
the scan loops: numba's atomic reference-count updates had taken ~60 % of the kernel's time.
"""
from __future__ import annotations

import numpy as np
from numba import njit

_J = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
#: the helpers that allocate nothing are compiled without numba's reference counting: its atomic
#: increments and decrements of every array passed or sliced took ~60 % of the kernel's time
#: (perf on cup_10k), which LLVM's pruning of them did not remove across these calls
_JX = dict(_J, _nrt=False)

#: a piece smaller than this share of the receiver's area is dropped (it is round-off)
PIECE_MIN = 1e-15
#: a piece covering this share of the receiver covers all of it
PIECE_FULL = 1.0 - 1e-12
#: two pieces of one family overlapping by more than this share are not disjoint
OVERLAP_TOL = 1e-12
#: vertices of a piece closer than this (times the receiver's size) are merged
VERTEX_TOL = 1e-12
#: clip edges shorter than this (times the receiver's size) are not used as clip lines
EDGE_MIN = 1e-9
#: grid cell of the broad phase, in mean projected occluder extents (1.0: 7-10 % faster than 0.5 on
#: the gear and the tori with the coplanar patches, same elsewhere; 0.25-2 tried)
GRID_CELL = 1.0
#: vertices per clipped piece (4-gon clipped by 3 edges: 7)
NV = 8
#: fragments of a receiver's uncovered region kept (more: the union of its pieces instead)
FC = 128
#: vertices per fragment (each cut adds at most one)
FV = 24
#: vertices of the scratch polygons: a fragment (FV) cut by every edge of a projection (a patch's
#: clipped polygon: at most 9) gains one vertex per edge (FC 64 / FV 16 overflowed on the gear's
#: edge-on views, each such face done again by the union of its pieces: 2.5x that step's time)
SCR = 48


@njit(**_JX)
def _area(x, y, n):
    s = 0.0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        s += x[i] * y[j] - x[j] * y[i]
    return 0.5 * s


@njit(**_JX)
def _clip_edge(xi, yi, n, ax, ay, bx, by, xo, yo):
    """Keep the part of the polygon (xi, yi)[:n] left of (or on) the directed line a->b."""
    if n == 0:
        return 0
    dx = bx - ax
    dy = by - ay
    m = 0
    px = xi[n - 1]
    py = yi[n - 1]
    dp = dx * (py - ay) - dy * (px - ax)
    for i in range(n):
        cx = xi[i]
        cy = yi[i]
        dc = dx * (cy - ay) - dy * (cx - ax)
        if dc >= 0.0:
            if dp < 0.0:
                t = dp / (dp - dc)
                xo[m] = px + t * (cx - px)
                yo[m] = py + t * (cy - py)
                m += 1
            xo[m] = cx
            yo[m] = cy
            m += 1
        elif dp >= 0.0:
            if dp > 0.0:
                t = dp / (dp - dc)
                xo[m] = px + t * (cx - px)
                yo[m] = py + t * (cy - py)
                m += 1
        px = cx
        py = cy
        dp = dc
    return m


@njit(**_JX)
def _dedupe(x, y, n, tol):
    """Drop the vertices within tol of the previous one kept (cyclically): clipping leaves
    repeated and near-repeated vertices (a clip line through a vertex), whose edges have no
    meaningful direction. Returns the new count."""
    if n == 0:
        return 0
    t2 = tol * tol
    m = 1
    for i in range(1, n):
        dx = x[i] - x[m - 1]
        dy = y[i] - y[m - 1]
        if dx * dx + dy * dy > t2:
            x[m] = x[i]
            y[m] = y[i]
            m += 1
    while m > 1:
        dx = x[m - 1] - x[0]
        dy = y[m - 1] - y[0]
        if dx * dx + dy * dy > t2:
            break
        m -= 1
    return m


@njit(**_JX)
def _clip_convex(xa, ya, na, xb, yb, nb, w1x, w1y, w2x, w2y, emin):
    """Polygon a clipped to the counter-clockwise convex polygon b; result in (w1x, w1y).
    Edges of b shorter than emin are not used as clip lines (their direction is round-off:
    one of 2e-18 cut away half a face in a random box union before this rule)."""
    for i in range(na):
        w1x[i] = xa[i]
        w1y[i] = ya[i]
    n = na
    e2 = emin * emin
    for e in range(nb):
        f = e + 1 if e + 1 < nb else 0
        dx = xb[f] - xb[e]
        dy = yb[f] - yb[e]
        if dx * dx + dy * dy <= e2:
            continue
        inside = True           # every vertex on the inner side (or on it): nothing to cut, no copy
        for i in range(n):
            if dx * (w1y[i] - yb[e]) - dy * (w1x[i] - xb[e]) < 0.0:
                inside = False
                break
        if inside:
            continue
        n = _clip_edge(w1x, w1y, n, xb[e], yb[e], xb[f], yb[f], w2x, w2y)
        for i in range(n):
            w1x[i] = w2x[i]
            w1y[i] = w2y[i]
        if n == 0:
            break
    return n


@njit(**_JX)
def _y_range(x, y, n, xm):
    """Vertical extent (lo, hi) of the convex polygon at abscissa xm (lo > hi: none)."""
    lo = np.inf
    hi = -np.inf
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        x0 = x[i]
        x1 = x[j]
        if (x0 <= xm <= x1) or (x1 <= xm <= x0):
            if x1 != x0:
                yy = y[i] + (xm - x0) * (y[j] - y[i]) / (x1 - x0)
                if yy < lo:
                    lo = yy
                if yy > hi:
                    hi = yy
    return lo, hi


@njit(**_JX)
def _poly_box(x, y, n):
    """(x0, x1, y0, y1): the box of the polygon's first n vertices."""
    x0 = np.inf
    x1 = -np.inf
    y0 = np.inf
    y1 = -np.inf
    for v in range(n):
        x0 = min(x0, x[v])
        x1 = max(x1, x[v])
        y0 = min(y0, y[v])
        y1 = max(y1, y[v])
    return x0, x1, y0, y1


@njit(**_J)
def _piece_boxes(px, py, pn, k):
    """(k,4) boxes (x0, x1, y0, y1) of the k pieces."""
    bx = np.empty((k, 4))
    for a in range(k):
        _frag_box(px, py, pn, a, bx)
    return bx


@njit(**_J)
def _union_slabs(px, py, pn, k):
    """Exact area of the union of k convex polygons (vertical slabs, see the module docstring).
    Crossings are sought only between pieces whose boxes overlap; each slab evaluates only the
    pieces whose x-range spans it (swept in order of their left ends)."""
    bx = _piece_boxes(px, py, pn, k)
    bx0 = bx[:, 0]
    bx1 = bx[:, 1]
    by0 = bx[:, 2]
    by1 = bx[:, 3]
    nxs = 0
    for a in range(k):
        nxs += pn[a]
    cap = nxs + 64
    xs = np.empty(cap)
    c = 0
    for a in range(k):
        for i in range(pn[a]):
            xs[c] = px[a, i]
            c += 1
    # crossings of edges of different pieces whose boxes overlap
    for a in range(k):
        na = pn[a]
        for b in range(a + 1, k):
            if min(bx1[a], bx1[b]) <= max(bx0[a], bx0[b]) or min(by1[a], by1[b]) <= max(by0[a], by0[b]):
                continue
            nb = pn[b]
            for i in range(na):
                i2 = i + 1 if i + 1 < na else 0
                p1x = px[a, i]
                p1y = py[a, i]
                rx = px[a, i2] - p1x
                ry = py[a, i2] - p1y
                for j in range(nb):
                    j2 = j + 1 if j + 1 < nb else 0
                    q1x = px[b, j]
                    q1y = py[b, j]
                    sx = px[b, j2] - q1x
                    sy = py[b, j2] - q1y
                    den = rx * sy - ry * sx
                    if den == 0.0:
                        continue
                    qpx = q1x - p1x
                    qpy = q1y - p1y
                    t = (qpx * sy - qpy * sx) / den
                    if not (0.0 < t < 1.0):
                        continue
                    u = (qpx * ry - qpy * rx) / den
                    if 0.0 < u < 1.0:
                        if c >= cap:
                            cap2 = 2 * cap
                            xs2 = np.empty(cap2)
                            xs2[:c] = xs[:c]
                            xs = xs2
                            cap = cap2
                        xs[c] = p1x + t * rx
                        c += 1
    xs = np.sort(xs[:c])
    order = np.argsort(bx0)
    active = np.empty(k, np.int64)
    n_act = 0
    nxt = 0
    lo = np.empty(k)
    hi = np.empty(k)
    area = 0.0
    for s in range(c - 1):
        w = xs[s + 1] - xs[s]
        if w <= 0.0:
            continue
        xm = 0.5 * (xs[s] + xs[s + 1])
        while nxt < k and bx0[order[nxt]] < xm:
            active[n_act] = order[nxt]
            n_act += 1
            nxt += 1
        m = 0
        q2 = 0
        for q in range(n_act):
            a = active[q]
            if bx1[a] <= xm:
                continue                   # left behind for good
            active[q2] = a
            q2 += 1
            l, h = _y_range(px[a], py[a], pn[a], xm)
            if h > l:
                r = m
                while r > 0 and lo[r - 1] > l:
                    lo[r] = lo[r - 1]
                    hi[r] = hi[r - 1]
                    r -= 1
                lo[r] = l
                hi[r] = h
                m += 1
        n_act = q2
        if m == 0:
            continue
        length = 0.0
        cl = lo[0]
        ch = hi[0]
        for q in range(1, m):
            if lo[q] > ch:
                length += ch - cl
                cl = lo[q]
                ch = hi[q]
            elif hi[q] > ch:
                ch = hi[q]
        length += ch - cl
        area += w * length
    return area


@njit(**_JX)
def _separated(xa, ya, na, xb, yb, nb, tol, emin):
    """True if an edge line of one counter-clockwise convex polygon has the other wholly on its
    outer side, within tol (a length): their interiors overlap by at most a strip of width tol.
    Edges shorter than emin are not tried (clipping leaves repeated vertices, and the line of a
    near-zero edge is not a supporting line): the test can only say False more often."""
    for side in range(2):
        if side == 0:
            xp, yp, n, xq, yq, m = xa, ya, na, xb, yb, nb
        else:
            xp, yp, n, xq, yq, m = xb, yb, nb, xa, ya, na
        for e in range(n):
            f = e + 1 if e + 1 < n else 0
            dx = xp[f] - xp[e]
            dy = yp[f] - yp[e]
            ll2 = dx * dx + dy * dy
            if ll2 <= emin * emin:
                continue
            lim2 = tol * tol * ll2            # cross > tol |edge|, squared (no square root)
            sep = True
            for i in range(m):
                c = dx * (yq[i] - yp[e]) - dy * (xq[i] - xp[e])
                if c > 0.0 and c * c > lim2:
                    sep = False
                    break
            if sep:
                return True
    return False


@njit(**_JX)
def _bbox_overlap(bx, a, b):
    return (min(bx[a, 1], bx[b, 1]) > max(bx[a, 0], bx[b, 0])) and \
        (min(bx[a, 3], bx[b, 3]) > max(bx[a, 2], bx[b, 2]))


@njit(**_J)
def _union_area(px, py, pn, pfam, parea, k, tri_area, w1x, w1y, w2x, w2y):
    """Area of the union of the k pieces (all inside the receiver triangle); returns (area, used_slabs)."""
    if k == 1:
        return parea[0], False
    bx = _piece_boxes(px, py, pn, k)
    tol = OVERLAP_TOL * tri_area
    tot = 0.0
    cross = 0.0
    for a in range(k):
        tot += parea[a]
    tol_len = OVERLAP_TOL * np.sqrt(tri_area)
    emin = EDGE_MIN * np.sqrt(tri_area)
    # each family (Sun pieces, observer pieces) pairwise disjoint? (else: slabs)
    fam_sum = np.zeros(2)
    for a in range(k):
        fam_sum[pfam[a]] += parea[a]
        for b in range(a + 1, k):
            if pfam[a] != pfam[b] or not _bbox_overlap(bx, a, b):
                continue
            if _separated(px[a], py[a], pn[a], px[b], py[b], pn[b], tol_len, emin):
                continue
            n = _clip_convex(px[a], py[a], pn[a], px[b], py[b], pn[b], w1x, w1y, w2x, w2y, emin)
            if n >= 3 and abs(_area(w1x, w1y, n)) > tol:
                return _union_slabs(px, py, pn, k), True
    # a disjoint family inside the face that adds up to the face covers it
    if fam_sum[0] >= PIECE_FULL * tri_area or fam_sum[1] >= PIECE_FULL * tri_area:
        return tri_area, False
    for a in range(k):
        for b in range(a + 1, k):
            if pfam[a] == pfam[b] or not _bbox_overlap(bx, a, b):
                continue
            if _separated(px[a], py[a], pn[a], px[b], py[b], pn[b], tol_len, emin):
                continue
            n = _clip_convex(px[a], py[a], pn[a], px[b], py[b], pn[b], w1x, w1y, w2x, w2y, emin)
            if n >= 3:
                cross += abs(_area(w1x, w1y, n))
    return tot - cross, False


@njit(**_JX)
def _split_edge(xi, yi, n, dcs, xin, yin, xout, yout):
    """Both sides of the polygon (xi, yi)[:n] about a line, from the vertices' signed distances
    dcs (left > 0): the part left of or on it into (xin, yin) (the rule of _clip_edge) and the
    part right of or on it into (xout, yout), in one pass. Returns (n_in, n_out)."""
    mi = 0
    mo = 0
    px = xi[n - 1]
    py = yi[n - 1]
    dp = dcs[n - 1]
    for i in range(n):
        cx = xi[i]
        cy = yi[i]
        dc = dcs[i]
        if (dc >= 0.0 and dp < 0.0) or (dc < 0.0 and dp > 0.0) or (dc <= 0.0 and dp > 0.0) or \
                (dc > 0.0 and dp < 0.0):
            t = dp / (dp - dc)
            ix = px + t * (cx - px)
            iy = py + t * (cy - py)
            if (dc >= 0.0 and dp < 0.0) or (dc < 0.0 and dp > 0.0):
                xin[mi] = ix
                yin[mi] = iy
                mi += 1
            if (dc <= 0.0 and dp > 0.0) or (dc > 0.0 and dp < 0.0):
                xout[mo] = ix
                yout[mo] = iy
                mo += 1
        if dc >= 0.0:
            xin[mi] = cx
            yin[mi] = cy
            mi += 1
        if dc <= 0.0:
            xout[mo] = cx
            yout[mo] = cy
            mo += 1
        px = cx
        py = cy
        dp = dc
    return mi, mo


@njit(**_JX)
def _frag_box(ux, uy, un, i, fbox):
    """fbox[i] = the box of polygon i (rows of ux, uy; un[i] vertices)."""
    fbox[i, 0], fbox[i, 1], fbox[i, 2], fbox[i, 3] = _poly_box(ux[i], uy[i], un[i])


@njit(**_JX)
def _subtract(ux, uy, un, fbox, nf, qx, qy, nq, emin, vtol, amin, cur_x, cur_y, tmp_x, tmp_y, scr):
    """Uncovered region U (nf disjoint convex fragments ux, uy, un, boxes fbox) minus the convex
    counter-clockwise polygon q: each fragment C overlapping q is cut along q's edges in turn,
    the part of C outside an edge becoming a new fragment, the rest going on to the next edge;
    what is left inside every edge is inside q and dropped. A fragment wholly outside one edge
    is kept as it was. Edges of q shorter than emin are no cut lines (as in _clip_convex);
    fragments of area under amin are dropped (round-off slivers along shared edges).
    Returns the new fragment count, -1 if the fragments would exceed FC or FV vertices."""
    qx0, qx1, qy0, qy1 = _poly_box(qx, qy, nq)
    e2 = emin * emin
    cap = ux.shape[0]
    vcap = ux.shape[1]
    dcs = scr[0]
    out_x = scr[1]
    out_y = scr[2]
    n_end = nf                       # new fragments appended after the old ones
    for i in range(nf):
        if min(fbox[i, 1], qx1) <= max(fbox[i, 0], qx0) or min(fbox[i, 3], qy1) <= max(fbox[i, 2], qy0):
            continue
        n = un[i]
        for v in range(n):
            cur_x[v] = ux[i, v]
            cur_y[v] = uy[i, v]
        start = n_end
        apart = False
        for e in range(nq):
            f = e + 1 if e + 1 < nq else 0
            ax = qx[e]
            ay = qy[e]
            dx = qx[f] - ax
            dy = qy[f] - ay
            if dx * dx + dy * dy <= e2:
                continue
            n_in = 0
            n_out = 0
            for v in range(n):
                dc = dx * (cur_y[v] - ay) - dy * (cur_x[v] - ax)
                dcs[v] = dc
                if dc > 0.0:
                    n_in += 1
                elif dc < 0.0:
                    n_out += 1
            if n_out == 0:
                continue                 # wholly inside this edge: nothing cut off
            if n_in == 0:
                apart = True             # wholly outside: C and q do not overlap
                break
            # the part outside (right of a->b) is a new fragment, the rest goes on
            n, m = _split_edge(cur_x, cur_y, n, dcs, tmp_x, tmp_y, out_x, out_y)
            m = _dedupe(out_x, out_y, m, vtol)
            if m >= 3 and abs(_area(out_x, out_y, m)) > amin:
                if n_end >= cap or m > vcap:
                    return -1
                for v in range(m):
                    ux[n_end, v] = out_x[v]
                    uy[n_end, v] = out_y[v]
                un[n_end] = m
                _frag_box(ux, uy, un, n_end, fbox)
                n_end += 1
            n = _dedupe(tmp_x, tmp_y, n, vtol)
            for v in range(n):
                cur_x[v] = tmp_x[v]
                cur_y[v] = tmp_y[v]
            if n < 3:
                break
        if apart:
            n_end = start                # C stays as it was
            continue
        un[i] = 0                        # C is replaced by its pieces outside q
    # compact
    c = 0
    for i in range(n_end):
        if un[i] == 0:
            continue
        if c != i:
            for v in range(un[i]):
                ux[c, v] = ux[i, v]
                uy[c, v] = uy[i, v]
            un[c] = un[i]
            for a in range(4):
                fbox[c, a] = fbox[i, a]
        c += 1
    return c


@njit(**_JX)
def _seen_range(c, a, b, u0, u1, v0, v1, marg):
    """(lo, hi) along one image axis, x = c + a u + b v, of the box [u0, u1] x [v0, v1] in a face's
    plane, widened by marg: where what is left uncovered of the face can be seen along D."""
    return (c + min(a * u0, a * u1) + min(b * v0, b * v1) - marg,
            c + max(a * u0, a * u1) + max(b * v0, b * v1) + marg)


@njit(**_JX)
def _basis(D):
    if abs(D[0]) < 0.9:
        ax, ay, az = 1.0, 0.0, 0.0
    else:
        ax, ay, az = 0.0, 1.0, 0.0
    e1x = ay * D[2] - az * D[1]
    e1y = az * D[0] - ax * D[2]
    e1z = ax * D[1] - ay * D[0]
    nn = np.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
    e1x /= nn
    e1y /= nn
    e1z /= nn
    e2x = D[1] * e1z - D[2] * e1y
    e2y = D[2] * e1x - D[0] * e1z
    e2z = D[0] * e1y - D[1] * e1x
    return e1x, e1y, e1z, e2x, e2y, e2z


@njit(**_JX)
def _convex4(x, y):
    """True if the quadrilateral (x, y)[:4] is strictly convex (every corner turns the same way, by
    more than 1e-9 of its two edges' lengths: a near-straight corner is left to the triangles)."""
    sgn = 0.0
    for i in range(4):
        j = i + 1 if i < 3 else 0
        k = j + 1 if j < 3 else 0
        ax = x[j] - x[i]
        ay = y[j] - y[i]
        bx = x[k] - x[j]
        by = y[k] - y[j]
        c = ax * by - ay * bx
        if c * c <= 1e-18 * (ax * ax + ay * ay) * (bx * bx + by * by):
            return False
        if sgn == 0.0:
            sgn = c
        elif (c > 0.0) != (sgn > 0.0):
            return False
    return True


@njit(**_JX)
def _clip_project(T, gf, gk, off, s, n, D, nD, ox, oy, oz, ux, uy, uz, wx, wy, wz, cx, cy):
    """The convex polygon of corners T[gf[off + v], gk[off + v]], v < n (s[v]: each corner's height
    above the receiver's plane), clipped to s > 0 and projected along D onto that plane: its 2-D
    coordinates (basis u, w about o) into cx, cy; returns how many. One code for a triangle and a
    coplanar patch (the arithmetic of each corner and each cut is the same)."""
    nv = 0
    for v in range(n):
        v2 = v + 1 if v + 1 < n else 0
        g = gf[off + v]
        k = gk[off + v]
        if s[v] > 0.0:
            t = s[v] / nD
            qx = T[g, k, 0] - t * D[0] - ox
            qy = T[g, k, 1] - t * D[1] - oy
            qz = T[g, k, 2] - t * D[2] - oz
            cx[nv] = qx * ux + qy * uy + qz * uz
            cy[nv] = qx * wx + qy * wy + qz * wz
            nv += 1
        if (s[v] > 0.0) != (s[v2] > 0.0):
            g2 = gf[off + v2]
            k2 = gk[off + v2]
            lam = s[v] / (s[v] - s[v2])
            qx = T[g, k, 0] + lam * (T[g2, k2, 0] - T[g, k, 0]) - ox
            qy = T[g, k, 1] + lam * (T[g2, k2, 1] - T[g, k, 1]) - oy
            qz = T[g, k, 2] + lam * (T[g2, k2, 2] - T[g, k, 2]) - oz
            cx[nv] = qx * ux + qy * uy + qz * uz
            cy[nv] = qx * wx + qy * wy + qz * wz
            nv += 1
    return nv


@njit(**_J)
def _units(T, occ, D, qf, qv, fpair, ucode, inq, counters, fpatch, pm_start, pm_mem, fplane):
    """The occluding units along D into ucode[:nu] (returns nu), in the order of the faces (units
    near in the mesh near in memory): code m + p for a pair p of triangles sharing an edge (corners
    (qf[p, c], qv[p, c]), c = 0..3: faces qf[p, 0] = corners 0, 1, 2 and qf[p, 3] = corners 0, 2,
    3; fpair[g] the pair of face g or -1) whose two faces both occlude and whose projection
    perpendicular to D is a strictly convex quadrilateral (then the union of the two triangles'
    projections, along D onto any plane, is that quadrilateral: an affine image), and code g for
    every other occluding face g. counters[11] += the pairs whose projection is not convex.
    Before the pairs, code m + P + r for a convex coplanar patch r (:func:`lcsim_core.clip.convex_patches`:
    members pm_mem[pm_start[r]:pm_start[r + 1]], fpatch[g] the patch of face g or -1) whose members
    all occlude and whose plane is usable (fplane >= 0): inq 2 for its members, 1 for a pair's."""
    m = T.shape[0]
    npq = qf.shape[0]
    e1x, e1y, e1z, e2x, e2y, e2z = _basis(D)
    xs = np.empty(4)
    ys = np.empty(4)
    nu = 0
    for f in range(m):
        inq[f] = 0
    for r in range(pm_start.shape[0] - 1):
        ok = fplane[pm_mem[pm_start[r]]] >= 0
        for i in range(pm_start[r], pm_start[r + 1]):
            if not occ[pm_mem[i]]:
                ok = False
                break
        if ok:
            for i in range(pm_start[r], pm_start[r + 1]):
                inq[pm_mem[i]] = 2
    for p in range(qf.shape[0]):
        if not (occ[qf[p, 0]] and occ[qf[p, 3]]):
            continue
        for c in range(4):
            g = qf[p, c]
            k = qv[p, c]
            xs[c] = T[g, k, 0] * e1x + T[g, k, 1] * e1y + T[g, k, 2] * e1z
            ys[c] = T[g, k, 0] * e2x + T[g, k, 1] * e2y + T[g, k, 2] * e2z
        if _convex4(xs, ys):
            inq[qf[p, 0]] = 1
            inq[qf[p, 3]] = 1
        else:
            counters[11] += 1
    for f in range(m):
        if inq[f] == 2:
            r = fpatch[f]
            if f == pm_mem[pm_start[r]]:
                ucode[nu] = m + npq + r
                nu += 1
        elif inq[f] == 1:
            p = fpair[f]
            if f == min(qf[p, 0], qf[p, 3]):
                ucode[nu] = m + p
                nu += 1
        elif occ[f]:
            ucode[nu] = f
            nu += 1
    return nu


@njit(**_JX)
def _unit_planes(ucode, nu, qf, fplane, upl, pm_start, pm_mem):
    """upl[u] = the plane (:func:`lcsim_core.clip.plane_groups`) of unit ucode[u] (see _units): its
    face's, a pair's if both its faces lie in it, else -1. A receiver f skips the units of its own
    plane q = fplane[f] >= 0: every vertex g of them has |n_f . (g - o_f)| <= pbound[q] <= eps / 4
    in exact arithmetic (float round-off adds ~1e-15 of the size), so the per-triangle test (some
    vertex more than eps in front) would reject each of their triangles, and a pair is never taken
    as a quadrilateral (it needs a corner past eps): skipping them changes no covered fraction."""
    m = fplane.shape[0]
    npq = qf.shape[0]
    for u in range(nu):
        code = ucode[u]
        if code < m:
            upl[u] = fplane[code]
        elif code >= m + npq:          # a patch: its members' plane (usable, see _units)
            upl[u] = fplane[pm_mem[pm_start[code - m - npq]]]
        else:
            a = fplane[qf[code - m, 0]]
            upl[u] = a if a == fplane[qf[code - m, 3]] else -1


@njit(**_JX)
def _f32_down(x, pad):
    """A float32 <= x: x less pad (pad >= 1e-7 |x|, more than float32's rounding of 6e-8 |x|)."""
    return np.float32(x - pad)


@njit(**_JX)
def _f32_up(x, pad):
    """A float32 >= x (as _f32_down)."""
    return np.float32(x + pad)


@njit(**_J)
def _grid(T, ucode, nu, qf, qv, D, box, qz, cb, zb, cell, pc_start, pc_face, pc_vert):
    """Project the occluding units ucode[:nu] (see _units) on the plane perpendicular to D: boxes
    box (nu,6) of each (x, y ranges in the plane, depth range along D), and a uniform grid of their
    boxes, each cell's units in order of decreasing far depth (by buckets). Returns (x0, y0, h, nx,
    ny, start, items, btop): btop[b] the largest far depth in bucket b, qz[u] (filled) the bucket of
    unit u; cb[u] (filled) the unit's x, y ranges and zb[u] its far depth as float32, rounded
    outwards (what the receivers' scans read: 20 bytes a unit instead of 48, so the rows stay in
    cache; a box test on boxes rounded outwards only lets more candidates through to the exact
    tests)."""
    m = T.shape[0]
    e1x, e1y, e1z, e2x, e2y, e2z = _basis(D)
    X0 = np.inf
    X1 = -np.inf
    Y0 = np.inf
    Y1 = -np.inf
    ext = 0.0
    n_occ = nu
    for u in range(nu):
        code = ucode[u]
        x0 = np.inf
        x1 = -np.inf
        y0 = np.inf
        y1 = -np.inf
        z0 = np.inf
        z1 = -np.inf
        npq = qf.shape[0]
        if code < m:
            nc = 3
        elif code < m + npq:
            nc = 4
        else:
            c0 = pc_start[code - m - npq]
            nc = pc_start[code - m - npq + 1] - c0
        for v in range(nc):
            if code < m:
                g = code
                k = v
            elif code < m + npq:
                g = qf[code - m, v]
                k = qv[code - m, v]
            else:
                g = pc_face[c0 + v]
                k = pc_vert[c0 + v]
            xx = T[g, k, 0] * e1x + T[g, k, 1] * e1y + T[g, k, 2] * e1z
            yy = T[g, k, 0] * e2x + T[g, k, 1] * e2y + T[g, k, 2] * e2z
            zz = T[g, k, 0] * D[0] + T[g, k, 1] * D[1] + T[g, k, 2] * D[2]
            x0 = min(x0, xx)
            x1 = max(x1, xx)
            y0 = min(y0, yy)
            y1 = max(y1, yy)
            z0 = min(z0, zz)
            z1 = max(z1, zz)
        box[u, 0] = x0
        box[u, 1] = x1
        box[u, 2] = y0
        box[u, 3] = y1
        box[u, 4] = z0
        box[u, 5] = z1
        pad = 1e-7 * (abs(x0) + abs(x1) + abs(y0) + abs(y1) + abs(z0) + abs(z1)) + 1e-300
        cb[u, 0] = _f32_down(x0, pad)
        cb[u, 1] = _f32_up(x1, pad)
        cb[u, 2] = _f32_down(y0, pad)
        cb[u, 3] = _f32_up(y1, pad)
        zb[u] = _f32_up(z1, pad)
        X0 = min(X0, x0)
        X1 = max(X1, x1)
        Y0 = min(Y0, y0)
        Y1 = max(Y1, y1)
        ext += max(x1 - x0, y1 - y0)
    if n_occ == 0:
        return 0.0, 0.0, 1.0, 0, 0, np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(1)
    h = max(cell * ext / n_occ, 1e-300)
    span = max(X1 - X0, Y1 - Y0, 1e-300)
    h = max(h, span / 1024.0)
    nx = int((X1 - X0) / h) + 1
    ny = int((Y1 - Y0) / h) + 1
    while nx * ny > 16 * n_occ + 16:
        h *= 1.5
        nx = int((X1 - X0) / h) + 1
        ny = int((Y1 - Y0) / h) + 1
    count = np.zeros(nx * ny + 1, np.int64)
    for f in range(nu):
        ix0 = min(nx - 1, int((box[f, 0] - X0) / h))
        ix1 = min(nx - 1, int((box[f, 1] - X0) / h))
        iy0 = min(ny - 1, int((box[f, 2] - Y0) / h))
        iy1 = min(ny - 1, int((box[f, 3] - Y0) / h))
        for ix in range(ix0, ix1 + 1):
            for iy in range(iy0, iy1 + 1):
                count[ix * ny + iy + 1] += 1
    for c in range(nx * ny):
        count[c + 1] += count[c]
    items = np.empty(count[nx * ny], np.int64)
    fill = count[:-1].copy()
    # filled in order of decreasing far end z1 along D, in n_occ buckets of z1 (a counting sort:
    # numba's argsort cost as much as the rest of the grid): a receiver stops at the first occluder
    # whose bucket lies wholly behind its own near end (a ray from the receiver only goes further
    # along D); the bucket index is monotone in z1, so every later occluder is behind too
    Z0 = np.inf
    Z1 = -np.inf
    for f in range(nu):
        Z0 = min(Z0, box[f, 5])
        Z1 = max(Z1, box[f, 5])
    dz = (Z1 - Z0) / n_occ
    if not dz > 0.0:
        dz = 1.0
    bcount = np.zeros(n_occ + 1, np.int64)
    btop = np.full(n_occ, -np.inf)
    for f in range(nu):
        b = min(n_occ - 1, int((Z1 - box[f, 5]) / dz))
        qz[f] = b
        bcount[b + 1] += 1
        btop[b] = max(btop[b], box[f, 5])
    for b in range(n_occ):
        bcount[b + 1] += bcount[b]
    idx = np.empty(n_occ, np.int64)
    for f in range(nu):
        b = qz[f]
        idx[bcount[b]] = f
        bcount[b] += 1
    for f in idx:
        ix0 = min(nx - 1, int((box[f, 0] - X0) / h))
        ix1 = min(nx - 1, int((box[f, 1] - X0) / h))
        iy0 = min(ny - 1, int((box[f, 2] - Y0) / h))
        iy1 = min(ny - 1, int((box[f, 3] - Y0) / h))
        for ix in range(ix0, ix1 + 1):
            for iy in range(iy0, iy1 + 1):
                c = ix * ny + iy
                items[fill[c]] = f
                fill[c] += 1
    return X0, Y0, h, nx, ny, count, items, btop


@njit(**_J)
def _step(T, N, L, O, recv_ok, face_part, part_convex, two_sided, shadows, eps, out, stamp, counters,
          fc, qf, qv, fpair, fplane, fpatch, pm_start, pm_mem, pc_start, pc_face, pc_vert, p_diam, p_wmin,
          fbox3, fbok, cell=GRID_CELL):
    """Covered fraction out[f] (0 = fully lit and visible) of every face at one step.
    counters: [pieces, faces covered, slab unions]."""
    m = T.shape[0]
    nl = np.empty(m)
    no = np.empty(m)
    for f in range(m):
        nl[f] = N[f, 0] * L[0] + N[f, 1] * L[1] + N[f, 2] * L[2]
        no[f] = N[f, 0] * O[0] + N[f, 1] * O[1] + N[f, 2] * O[2]
        out[f] = 0.0
    ndir = 2
    boxes = np.empty((ndir, m, 6))
    cbs = np.empty((ndir, m, 4), np.float32)
    zbs = np.empty((ndir, m), np.float32)
    occ = np.empty((ndir, m), np.bool_)
    gx0 = np.zeros(ndir)
    gy0 = np.zeros(ndir)
    gh = np.ones(ndir)
    gnx = np.zeros(ndir, np.int64)
    gny = np.zeros(ndir, np.int64)
    starts = []
    itemss = []
    btops = []
    qzs = np.zeros((ndir, m), np.int64)
    ucode = np.empty((ndir, m), np.int64)
    upl = np.empty((ndir, m), np.int64)
    inq = np.empty(m, np.int8)
    npq = qf.shape[0]
    maxc = 4
    for r in range(pc_start.shape[0] - 1):
        maxc = max(maxc, pc_start[r + 1] - pc_start[r])
    if FV + maxc + 2 > SCR:
        raise ValueError("patch with too many corners for the scratch polygons (SCR)")
    for d in range(ndir):
        D = L if d == 0 else O
        for f in range(m):
            if two_sided:
                occ[d, f] = True
            else:
                occ[d, f] = (nl[f] if d == 0 else no[f]) > 0.0
            if d == 0 and not shadows:
                occ[d, f] = False
        nu = _units(T, occ[d], D, qf, qv, fpair, ucode[d], inq, counters, fpatch, pm_start, pm_mem, fplane)
        _unit_planes(ucode[d], nu, qf, fplane, upl[d], pm_start, pm_mem)
        x0, y0, h, nx, ny, start, items, btop = _grid(T, ucode[d], nu, qf, qv, D, boxes[d], qzs[d], cbs[d], zbs[d],
                                                      cell, pc_start, pc_face, pc_vert)
        gx0[d] = x0
        gy0[d] = y0
        gh[d] = h
        gnx[d] = nx
        gny[d] = ny
        starts.append(start)
        itemss.append(items)
        btops.append(btop)
    bas = np.empty((ndir, 6))
    for d in range(ndir):
        e1x, e1y, e1z, e2x, e2y, e2z = _basis(L if d == 0 else O)
        bas[d, 0] = e1x
        bas[d, 1] = e1y
        bas[d, 2] = e1z
        bas[d, 3] = e2x
        bas[d, 4] = e2y
        bas[d, 5] = e2z
    # the boxes of what lies in front of each plane (clip.plane_fronts), seen along each direction
    npl = fbok.shape[0]
    fb2 = np.empty((ndir, max(npl, 1), 2, 4))
    for d in range(ndir):
        for q in range(npl):
            for side in range(2):
                if fbok[q, side] != 1:
                    continue
                x0 = np.inf
                x1 = -np.inf
                y0 = np.inf
                y1 = -np.inf
                for c in range(8):
                    px_ = fbox3[q, side, 0 + (c & 1)]
                    py_ = fbox3[q, side, 2 + ((c >> 1) & 1)]
                    pz_ = fbox3[q, side, 4 + ((c >> 2) & 1)]
                    xx = px_ * bas[d, 0] + py_ * bas[d, 1] + pz_ * bas[d, 2]
                    yy = px_ * bas[d, 3] + py_ * bas[d, 4] + pz_ * bas[d, 5]
                    x0 = min(x0, xx)
                    x1 = max(x1, xx)
                    y0 = min(y0, yy)
                    y1 = max(y1, yy)
                fb2[d, q, side, 0] = x0
                fb2[d, q, side, 1] = x1
                fb2[d, q, side, 2] = y0
                fb2[d, q, side, 3] = y1
    cap = 64
    px = np.empty((cap, NV))
    py = np.empty((cap, NV))
    pn = np.empty(cap, np.int64)
    pfam = np.empty(cap, np.int64)
    parea = np.empty(cap)
    cx = np.empty(max(8, maxc + 2))
    cy = np.empty(max(8, maxc + 2))
    sK = np.empty(maxc)
    w1x = np.empty(SCR)
    w1y = np.empty(SCR)
    w2x = np.empty(SCR)
    w2y = np.empty(SCR)
    tx = np.empty(3)
    ty = np.empty(3)
    sv = np.empty(3)
    tri_g = np.empty(3, np.int64)           # a triangle as a polygon for _clip_project: its face,
    tri_k = np.arange(3)                    # its corners 0, 1, 2
    qf_flat = qf.reshape(-1)                # the pairs' corners, 4 per pair, for _clip_project
    qv_flat = qv.reshape(-1)
    s4 = np.empty(4)
    frx = np.empty((fc, FV))
    fry = np.empty((fc, FV))
    frn = np.empty(fc, np.int64)
    fbox = np.empty((fc, 4))
    cur_x = np.empty(SCR)
    cur_y = np.empty(SCR)
    scr = np.empty((3, SCR))
    mark = 0
    for f in range(m):
        if not recv_ok[f]:
            continue
        if two_sided:
            if no[f] == 0.0 or nl[f] * no[f] <= 0.0:
                continue
            flip = 1.0 if no[f] > 0.0 else -1.0
        else:
            if nl[f] <= 0.0 or no[f] <= 0.0:
                continue
            flip = 1.0
        nfx = flip * N[f, 0]
        nfy = flip * N[f, 1]
        nfz = flip * N[f, 2]
        ox = T[f, 0, 0]
        oy = T[f, 0, 1]
        oz = T[f, 0, 2]
        ux = T[f, 1, 0] - ox
        uy = T[f, 1, 1] - oy
        uz = T[f, 1, 2] - oz
        nu = np.sqrt(ux * ux + uy * uy + uz * uz)
        if nu == 0.0:
            continue
        ux /= nu
        uy /= nu
        uz /= nu
        wx = nfy * uz - nfz * uy
        wy = nfz * ux - nfx * uz
        wz = nfx * uy - nfy * ux
        for v in range(3):
            qx = T[f, v, 0] - ox
            qy = T[f, v, 1] - oy
            qz = T[f, v, 2] - oz
            tx[v] = qx * ux + qy * uy + qz * uz
            ty[v] = qx * wx + qy * wy + qz * wz
        ta = _area(tx, ty, 3)
        if ta < 0.0:                       # make the receiver counter-clockwise
            tx[1], tx[2] = tx[2], tx[1]
            ty[1], ty[2] = ty[2], ty[1]
            ta = -ta
        if ta <= 0.0:
            continue
        vtol = VERTEX_TOL * np.sqrt(ta)
        emin = EDGE_MIN * np.sqrt(ta)
        fpl = fplane[f]
        attempt = 0
        while True:
            u_ok = attempt == 0
            k = 0
            full = False
            redo = False
            grow = False
            # the uncovered part of the face, as disjoint convex fragments (starts as the face)
            for v in range(3):
                frx[0, v] = tx[v]
                fry[0, v] = ty[v]
            frn[0] = 3
            nf = 1
            _frag_box(frx, fry, frn, 0, fbox)
            ub0 = fbox[0, 0]
            ub1 = fbox[0, 1]
            ub2 = fbox[0, 2]
            ub3 = fbox[0, 3]
            for d in range(ndir):
                if d == 0 and not shadows:
                    continue
                D = L if d == 0 else O
                nD = nfx * D[0] + nfy * D[1] + nfz * D[2]
                if nD <= 0.0:
                    continue
                nx = gnx[d]
                ny = gny[d]
                if nx == 0:
                    continue
                h = gh[d]
                X0 = gx0[d]
                Y0 = gy0[d]
                # f's own box seen along D (the grid's boxes are those of the occluding units)
                fx0 = np.inf
                fx1 = -np.inf
                fy0 = np.inf
                fy1 = -np.inf
                fz0 = np.inf
                for v in range(3):
                    xx = T[f, v, 0] * bas[d, 0] + T[f, v, 1] * bas[d, 1] + T[f, v, 2] * bas[d, 2]
                    yy = T[f, v, 0] * bas[d, 3] + T[f, v, 1] * bas[d, 4] + T[f, v, 2] * bas[d, 5]
                    zz = T[f, v, 0] * D[0] + T[f, v, 1] * D[1] + T[f, v, 2] * D[2]
                    fx0 = min(fx0, xx)
                    fx1 = max(fx1, xx)
                    fy0 = min(fy0, yy)
                    fy1 = max(fy1, yy)
                    fz0 = min(fz0, zz)
                fz0 += eps
                if fpl >= 0 and fpl < npl:
                    # nothing in front of f's plane is seen over f along D: no unit can cover any of it
                    side = 0 if flip > 0.0 else 1
                    fk = fbok[fpl, side]
                    if fk == 2:
                        continue
                    if fk == 1 and (min(fx1, fb2[d, fpl, side, 1]) <= max(fx0, fb2[d, fpl, side, 0]) or
                                    min(fy1, fb2[d, fpl, side, 3]) <= max(fy0, fb2[d, fpl, side, 2])):
                        continue
                # what is left uncovered (its box in f's plane) seen along D: an occluder whose
                # projected box misses it cannot add to the cover (a margin of 1e-9 of the sizes)
                a1 = ux * bas[d, 0] + uy * bas[d, 1] + uz * bas[d, 2]
                b1 = wx * bas[d, 0] + wy * bas[d, 1] + wz * bas[d, 2]
                c1 = ox * bas[d, 0] + oy * bas[d, 1] + oz * bas[d, 2]
                a2 = ux * bas[d, 3] + uy * bas[d, 4] + uz * bas[d, 5]
                b2 = wx * bas[d, 3] + wy * bas[d, 4] + wz * bas[d, 5]
                c2 = ox * bas[d, 3] + oy * bas[d, 4] + oz * bas[d, 5]
                marg = 1e-9 * (np.sqrt(ta) + abs(c1) + abs(c2))
                lo, hi = _seen_range(c1, a1, b1, ub0, ub1, ub2, ub3, marg)
                fx0 = max(fx0, lo)
                fx1 = min(fx1, hi)
                lo, hi = _seen_range(c2, a2, b2, ub0, ub1, ub2, ub3, marg)
                fy0 = max(fy0, lo)
                fy1 = min(fy1, hi)
                ix0 = max(0, int((fx0 - X0) / h))
                ix1 = min(nx - 1, int((fx1 - X0) / h))
                iy0 = max(0, int((fy0 - Y0) / h))
                iy1 = min(ny - 1, int((fy1 - Y0) / h))
                if fx1 < X0 or fy1 < Y0:
                    continue
                mark += 1
                start = starts[d]
                items = itemss[d]
                btop = btops[d]
                for ix in range(ix0, ix1 + 1):
                    for iy in range(iy0, iy1 + 1):
                        c = ix * ny + iy
                        for it in range(start[c], start[c + 1]):
                            u = items[it]
                            if zbs[d, u] <= fz0:
                                if btop[qzs[d, u]] <= fz0:
                                    break              # this one's bucket and the rest are behind f
                                continue
                            if fpl >= 0 and upl[d, u] == fpl:
                                continue               # in f's plane: never in front of it (see _unit_planes)
                            # the box test (the row just read) before the once-only stamp: the
                            # same for every cell, so the same candidates pass
                            if min(fx1, cbs[d, u, 1]) - max(fx0, cbs[d, u, 0]) <= eps:
                                continue
                            if min(fy1, cbs[d, u, 3]) - max(fy0, cbs[d, u, 2]) <= eps:
                                continue
                            if stamp[u] == mark:
                                continue
                            stamp[u] = mark
                            counters[4] += 1
                            code = ucode[d, u]
                            quad = False
                            poly = False
                            r = -1
                            if code < m:
                                g1 = code
                                g2 = code
                                nsub = 1
                            elif code >= m + npq:
                                # a convex coplanar patch (not f's plane: skipped above) as one convex
                                # polygon, clipped to s > 0 and projected, where each member triangle
                                # reaches past eps (the triangles' own rule, then the union of their
                                # clipped projections is the clipped polygon's): for s affine on the
                                # patch, a member's largest s is at least smin + (its altitude) x
                                # |grad s| >= smin + wmin (smax - smin) / diam; asked > 2 eps (round-off
                                # and the patch's flatness, pbound < eps / 4). Else the members apart.
                                r = code - m - npq
                                g1 = pm_mem[pm_start[r]]
                                g2 = g1
                                nsub = pm_start[r + 1] - pm_start[r]
                                c0 = pc_start[r]
                                nc = pc_start[r + 1] - c0
                                if u_ok:
                                    smin = np.inf
                                    smax = -np.inf
                                    for v in range(nc):
                                        gv = pc_face[c0 + v]
                                        kv = pc_vert[c0 + v]
                                        sK[v] = nfx * (T[gv, kv, 0] - ox) + nfy * (T[gv, kv, 1] - oy) + \
                                            nfz * (T[gv, kv, 2] - oz)
                                        smin = min(smin, sK[v])
                                        smax = max(smax, sK[v])
                                    if smax <= 0.5 * eps:
                                        # no member vertex past eps (they lie within eps / 4 of the
                                        # corners' plane, inside their polygon): each member's own
                                        # test would reject it
                                        continue
                                    if smax > eps and smin + p_wmin[r] * (smax - smin) / p_diam[r] > 2.0 * eps:
                                        poly = True
                                    elif smax > eps and smax - smin >= 1e-3 * p_diam[r]:
                                        # straddling f's plane (not nearly parallel to it: |grad s| >= 1e-3): each member's own test on its vertices,
                                        # which either takes it (a vertex past eps) or leaves nothing of
                                        # it to the clip (none in front: the clip to s > 0 drops it too,
                                        # but for a strip within pbound < eps / 4 of f's plane)
                                        poly = True
                                        for i in range(pm_start[r], pm_start[r + 1]):
                                            gv = pm_mem[i]
                                            ms = -np.inf
                                            for v in range(3):
                                                ms = max(ms, nfx * (T[gv, v, 0] - ox) + nfy * (T[gv, v, 1] - oy) +
                                                         nfz * (T[gv, v, 2] - oz))
                                            if 0.0 < ms <= eps:
                                                poly = False
                                                break
                                    if poly:
                                        nsub = 1
                                    else:
                                        counters[13] += 1
                            else:
                                p = code - m
                                g1 = qf[p, 0]
                                g2 = qf[p, 3]
                                nsub = 2
                                if g1 != f and g2 != f:
                                    # the pair as one convex quadrilateral if it lies wholly in front
                                    # of f's plane (then clipping is a no-op and its projection is
                                    # the union of the two triangles'; each triangle reaching past
                                    # eps, as the triangles' own rule); else the two triangles
                                    smin = np.inf
                                    for v in range(4):
                                        gv = qf[p, v]
                                        kv = qv[p, v]
                                        s4[v] = nfx * (T[gv, kv, 0] - ox) + nfy * (T[gv, kv, 1] - oy) + \
                                            nfz * (T[gv, kv, 2] - oz)
                                        smin = min(smin, s4[v])
                                    if smin > 0.0 and max(s4[0], s4[1], s4[2]) > eps and \
                                            max(s4[0], s4[2], s4[3]) > eps:
                                        quad = True
                                        nsub = 1
                                    else:
                                        counters[10] += 1
                            if face_part[g1] == face_part[f] and part_convex[face_part[f]]:
                                continue               # (a pair's faces are of one part)
                            for sub in range(nsub):
                                if quad:
                                    counters[9] += 1
                                    counters[5] += 1
                                    # every corner in front (smin > 0): nothing to clip, the 4 corners projected
                                    nv = _clip_project(T, qf_flat, qv_flat, 4 * p, s4, 4, D, nD, ox, oy, oz, ux, uy,
                                                       uz, wx, wy, wz, cx, cy)
                                elif poly:
                                    counters[12] += 1
                                    counters[5] += 1
                                    nv = _clip_project(T, pc_face, pc_vert, c0, sK, nc, D, nD, ox, oy, oz, ux, uy,
                                                       uz, wx, wy, wz, cx, cy)
                                else:
                                    if r >= 0:
                                        g = pm_mem[pm_start[r] + sub]
                                    else:
                                        g = g1 if sub == 0 else g2
                                    if g == f:
                                        continue
                                    smax = -np.inf
                                    for v in range(3):
                                        sv[v] = nfx * (T[g, v, 0] - ox) + nfy * (T[g, v, 1] - oy) + \
                                            nfz * (T[g, v, 2] - oz)
                                        smax = max(smax, sv[v])
                                    if smax <= eps:
                                        continue
                                    # clip g to s > 0, project along D onto f's plane, 2-D coordinates
                                    counters[5] += 1
                                    tri_g[0] = g
                                    tri_g[1] = g
                                    tri_g[2] = g
                                    nv = _clip_project(T, tri_g, tri_k, 0, sv, 3, D, nD, ox, oy, oz, ux, uy, uz, wx,
                                                       wy, wz, cx, cy)
                                nv = _dedupe(cx, cy, nv, vtol)
                                if nv < 3:
                                    continue
                                sa = _area(cx, cy, nv)
                                if sa == 0.0:
                                    continue
                                if sa < 0.0:
                                    for i in range(nv // 2):
                                        cx[i], cx[nv - 1 - i] = cx[nv - 1 - i], cx[i]
                                        cy[i], cy[nv - 1 - i] = cy[nv - 1 - i], cy[i]
                                # nothing to do where the face is already covered: the box of what
                                # is left uncovered (only shrinks) misses this projection
                                qx0 = cx[0]
                                qx1 = cx[0]
                                qy0 = cy[0]
                                qy1 = cy[0]
                                for i in range(1, nv):
                                    qx0 = min(qx0, cx[i])
                                    qx1 = max(qx1, cx[i])
                                    qy0 = min(qy0, cy[i])
                                    qy1 = max(qy1, cy[i])
                                if min(qx1, ub1) <= max(qx0, ub0) or min(qy1, ub3) <= max(qy0, ub2):
                                    counters[7] += 1
                                    continue
                                if u_ok:
                                    # the projection itself comes off the uncovered fragments (they lie
                                    # inside the face: no clip to the face needed)
                                    nf = _subtract(frx, fry, frn, fbox, nf, cx, cy, nv, emin, vtol, PIECE_MIN * ta,
                                                   cur_x, cur_y, w2x, w2y, scr)
                                    k += 1
                                    if nf == 0:
                                        full = True
                                        break
                                    if nf < 0:
                                        redo = True          # too many fragments: again, uniting the pieces
                                        break
                                    ub0 = np.inf
                                    ub1 = -np.inf
                                    ub2 = np.inf
                                    ub3 = -np.inf
                                    for i in range(nf):
                                        ub0 = min(ub0, fbox[i, 0])
                                        ub1 = max(ub1, fbox[i, 1])
                                        ub2 = min(ub2, fbox[i, 2])
                                        ub3 = max(ub3, fbox[i, 3])
                                    lo, hi = _seen_range(c1, a1, b1, ub0, ub1, ub2, ub3, marg)
                                    fx0 = max(fx0, lo)
                                    fx1 = min(fx1, hi)
                                    lo, hi = _seen_range(c2, a2, b2, ub0, ub1, ub2, ub3, marg)
                                    fy0 = max(fy0, lo)
                                    fy1 = min(fy1, hi)
                                    continue
                                n = _clip_convex(cx, cy, nv, tx, ty, 3, w1x, w1y, w2x, w2y, emin)
                                n = _dedupe(w1x, w1y, n, vtol)
                                if n < 3:
                                    continue
                                a = abs(_area(w1x, w1y, n))
                                if a <= PIECE_MIN * ta:
                                    continue
                                if a >= PIECE_FULL * ta:
                                    full = True
                                    break
                                if k >= cap:
                                    grow = True      # more piece rows: again with twice as many
                                    break
                                for i in range(n):
                                    px[k, i] = w1x[i]
                                    py[k, i] = w1y[i]
                                pn[k] = n
                                pfam[k] = d
                                parea[k] = a
                                k += 1
                            if full or redo or grow:
                                break
                        if full or redo or grow:
                            break
                    if full or redo or grow:
                        break
                if full or redo or grow:
                    break
            if grow:
                # the piece arrays are replaced here, outside the scan loops: an array variable
                # reassigned inside them made numba count references on every cell entry read
                cap = 2 * cap
                px = np.empty((cap, NV))
                py = np.empty((cap, NV))
                pn = np.empty(cap, np.int64)
                pfam = np.empty(cap, np.int64)
                parea = np.empty(cap)
                continue
            if not redo:
                break
            counters[6] += 1
            attempt = 1
        counters[0] += k
        if full:
            out[f] = 1.0
            counters[1] += 1
            continue
        if k == 0:
            continue
        counters[1] += 1
        if u_ok:
            if k >= 2:
                counters[8] += 1
            left = 0.0
            for i in range(nf):
                left += abs(_area(frx[i], fry[i], frn[i]))
            out[f] = min(max(1.0 - left / ta, 0.0), 1.0)
            continue
        ua, slab = _union_area(px, py, pn, pfam, parea, k, ta, w1x, w1y, w2x, w2y)
        if slab:
            counters[2] += 1
            counters[3] += k
        out[f] = min(max(ua / ta, 0.0), 1.0)


@njit(**_J)
def covered_fractions(tri, normals, L, O, recv_ok, face_part, part_convex, two_sided, shadows, eps,
                      rot, pivots, out, counters, j0, j1, fc, stride, qf, qv, fplane, pbound, pm_start, pm_mem,
                      pc_start, pc_face, pc_vert, p_diam, p_wmin, fbox3, fbok):
    """Covered fraction out[j, f] of face f at steps j0 <= j < j1 (L, O (n,3) unit rows).
    ``rot`` (P,n,3,3) poses part p of an assembly about ``pivots[p]`` at step j (empty first
    axis: rigid shape); faces of a part with ``part_convex[p]`` never shadow each other;
    ``recv_ok`` (m,) False for faces nothing can cover (convex-hull faces of a rigid closed shape).
    counters (n,14): pieces, faces covered, slab unions, pieces in slab unions, candidates visited,
    candidates clipped, fragment overflows (the union of the pieces instead), candidates skipped
    (their projection misses what is left uncovered), unions of >= 2 pieces done by fragments,
    pairs projected as one quadrilateral, pairs done as their two triangles (not wholly in front
    of the receiver), pairs whose projection is not convex (entered as two triangles), patches
    projected as one polygon, patches done as their member triangles, per step. ``fc``:
    fragments kept per face (FC; tests lower it to force the union of the pieces). ``qf``, ``qv``
    (P,4) int64: the pairs of edge-sharing triangles that may occlude as one quadrilateral, as
    (face, vertex) per corner (see _units; :func:`lcsim_core.clip.quad_pairs`; P = 0: none).
    ``fplane`` (m,) int64 and ``pbound``: the coplanar patches of :func:`lcsim_core.clip.plane_groups`
    (a receiver skips the occluders of its own plane; eps must be well above the round-off, callers
    pass 1e-12 R). ``pm_start`` ... ``p_wmin``: the convex patches of
    :func:`lcsim_core.clip.convex_patches` (``Patches.kernel_args``; none: pm_start = [0]), disjoint
    from the pairs' faces. ``fbox3``, ``fbok``: the planes' front boxes of
    :func:`lcsim_core.clip.plane_fronts` (empty: no cull; not used for posed parts).
    Steps j0, j0 + stride, ... below j1. Releases the GIL: callers run disjoint sets of steps in
    threads (interleaved, ``stride`` = threads: neighbouring steps cost alike, so the threads
    finish together)."""
    m = tri.shape[0]
    posed = rot.shape[0] > 0
    stamp = np.zeros(m, np.int64)
    fpair = np.full(m, -1, np.int64)
    for p in range(qf.shape[0]):
        fpair[qf[p, 0]] = p
        fpair[qf[p, 3]] = p
    # the front boxes hold for the rigid shape only (posed parts move)
    fbk = np.zeros((0, 2), np.int64) if posed else fbok
    fpatch = np.full(m, -1, np.int64)
    for r in range(pm_start.shape[0] - 1):
        for i in range(pm_start[r], pm_start[r + 1]):
            fpatch[pm_mem[i]] = r
    # the planes within which no face can be in front of another by more than a quarter of eps
    fpv = np.full(m, -1, np.int64)
    for f in range(fplane.shape[0]):
        q = fplane[f]
        if q >= 0 and pbound[q] < 0.25 * eps:
            fpv[f] = q
    T = np.empty((m, 3, 3)) if posed else tri
    N = np.empty((m, 3)) if posed else normals
    for j in range(j0, j1, stride):
        if posed:
            for f in range(m):
                p = face_part[f]
                R = rot[p, j]
                for v in range(3):
                    for a in range(3):
                        s = pivots[p, a]
                        for b in range(3):
                            s += R[a, b] * (tri[f, v, b] - pivots[p, b])
                        T[f, v, a] = s
                for a in range(3):
                    s = 0.0
                    for b in range(3):
                        s += R[a, b] * normals[f, b]
                    N[f, a] = s
        stamp[:] = 0
        _step(T, N, L[j], O[j], recv_ok, face_part, part_convex, two_sided, shadows, eps, out[j], stamp,
              counters[j], fc, qf, qv, fpair, fpv, fpatch, pm_start, pm_mem, pc_start, pc_face, pc_vert, p_diam,
              p_wmin, fbox3, fbk)
