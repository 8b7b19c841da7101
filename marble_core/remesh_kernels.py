"""The remesher's sequential core, compiled with numba: local edits of a half-edge table.

A mesh is held in flat arrays that :mod:`marble_core.remesh` owns and grows:

- ``F`` (face capacity, 3) int64: corners; a deleted face has ``F[f, 0] == -1``.
- ``opp`` (3 × face capacity,) int64: the twin of half-edge ``h = 3 f + k`` (corner ``k`` to
  corner ``k + 1`` of face ``f``), or -1 on a boundary.
- ``vhe`` (vertex capacity,) int64: one half-edge leaving each vertex, -1 for deleted ones.
- ``R``, ``D`` (vertex capacity, 3) float64: rest mesh M and deformed mesh M' = f(M).
- per vertex: ``label`` (colour index), ``gen`` (generation of midpoints), ``flags``
  (``PINNED``: a non-manifold vertex, never moved or removed; ``KEEP``: never collapsed).

Every function edits in place and never calls back into Python; the driver polls ``cancel``
between calls, each of which does a bounded amount of work. ``f`` of new rest points is
evaluated by the driver in batches (a split round's midpoints, a collapse pass's midpoints), so
the deformation itself still runs on whatever backend the caller chose (OpenCL included).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

PINNED = np.int8(1)
KEEP = np.int8(2)
# Why split_marks marked a half-edge (its ``kind`` output): for more than the normals, or for
# the normals alone with the edge short at rest (the caller then tests f across it).
HARD = np.int8(1)
SOFT = np.int8(2)
# Bits of ``touched``: the vertex's position or star changed since the split / collapse / flip
# candidates around it were last judged. Every edit sets all three on the vertices it changes.
SPLIT = np.uint8(1)
COLLAPSE = np.uint8(2)
FLIP = np.uint8(4)
ALL = np.uint8(15)  # with NORMAL (below): the vertex normal must be recomputed

# Limits of the local checks (see remesh.py, where they are documented with the settings).
_REST_NORMAL_COS = math.cos(math.radians(20.0))
_DEFORMED_NORMAL_COS = math.cos(math.radians(30.0))
_COLLAPSE_MIN_QUALITY = math.radians(15.0)
_FLIP_GAIN = math.radians(0.5)
# No collapse or flip makes a rest triangle thinner than this (unless one already was): where f
# shears, good triangles of M' are thin in M, but collinear rest corners would put later
# midpoints onto existing vertices.
_REST_MIN_QUALITY = math.radians(1.0)
# Rest triangles thinner than this are split along their longest rest edge (see
# split_closure). Not more: where f shears, a good triangle of M' is a thin one of M, and a
# closure at 25 degrees forced the cuts across the shear that the collapses then undid (the
# app's captured release jobs: 12-18% fewer edits at 15 degrees, the same quality). Not
# less: at 5-10 degrees the rose's narrow folds crossed themselves at one resolution of six
# (none at all let rest triangles degenerate).
_CLOSURE_SIN = math.sin(math.radians(15.0))
_COLLAPSE_MIN_SIN = math.sin(_COLLAPSE_MIN_QUALITY)
_REST_MIN_SIN = math.sin(_REST_MIN_QUALITY)
NORMAL = np.uint8(8)
_FEATURE_COS = math.cos(math.radians(30.0))
_CORNER_SIN = 2.0 * math.sin(0.5 * math.radians(30.0))
_DEGENERATE = 1e-10
_FAN = 512  # longest vertex fan walked (a longer one is treated as pinned)


# --------------------------------------------------------------------------- half-edge basics


@njit(cache=True, nogil=True)
def _nxt(h):
    return h - h % 3 + (h % 3 + 1) % 3


@njit(cache=True, nogil=True)
def _prv(h):
    return h - h % 3 + (h % 3 + 2) % 3


@njit(cache=True, nogil=True)
def _org(F, h):
    return F[h // 3, h % 3]


@njit(cache=True, nogil=True)
def _dst(F, h):
    return F[h // 3, (h % 3 + 1) % 3]


@njit(cache=True, nogil=True)
def _fan(v, F, opp, vhe, buf):
    """Half-edges leaving ``v``, into ``buf``: (count, closed); count -1 when too long."""
    h0 = vhe[v]
    if h0 < 0:
        return 0, False
    n = 0
    h = h0
    cap = buf.shape[0]
    while True:
        if n >= cap:
            return -1, False
        buf[n] = h
        n += 1
        t = opp[_prv(h)]
        if t < 0:
            break
        if t == h0:
            return n, True
        h = t
    t = opp[h0]
    while t >= 0:
        h = _nxt(t)
        if n >= cap:
            return -1, False
        buf[n] = h
        n += 1
        t = opp[h]
    return n, False


@njit(cache=True, nogil=True)
def _neighbours(v, F, opp, vhe, hbuf, nbuf):
    """Vertices joined to ``v`` by an edge, into ``nbuf``: (count, closed); -1 when too long."""
    n, closed = _fan(v, F, opp, vhe, hbuf)
    if n < 0:
        return -1, False
    k = 0
    for i in range(n):
        h = hbuf[i]
        nbuf[k] = _dst(F, h)
        k += 1
        if not closed and opp[_prv(h)] < 0:
            nbuf[k] = _org(F, _prv(h))
            k += 1
    return k, closed


@njit(cache=True, nogil=True)
def _find(a, b, F, opp, vhe, hbuf):
    """The half-edge a -> b, or -1."""
    n, closed = _fan(a, F, opp, vhe, hbuf)
    for i in range(n):
        if _dst(F, hbuf[i]) == b:
            return hbuf[i]
    return -1


@njit(cache=True, nogil=True)
def _grown(buf, n):
    """``buf`` twice as long, its first ``n`` entries kept (an element loop: an array slice
    assignment would compile numba's shape-mismatch error path, seconds of compile time)."""
    out = np.empty(2 * buf.shape[0] + 16, buf.dtype)
    for i in range(n):
        out[i] = buf[i]
    return out


@njit(cache=True, nogil=True)
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(cache=True, nogil=True)
def _tri_normal(P, i, j, k):
    """Area-weighted (twice the area) normal of the triangle (P[i], P[j], P[k])."""
    return _cross(P[j, 0] - P[i, 0], P[j, 1] - P[i, 1], P[j, 2] - P[i, 2],
                  P[k, 0] - P[i, 0], P[k, 1] - P[i, 1], P[k, 2] - P[i, 2])


@njit(cache=True, nogil=True)
def _min_sin(P, i, j, k):
    """Sine of the smallest interior angle (at most 60°, so it orders like the angle)."""
    x0, y0, z0 = P[i, 0], P[i, 1], P[i, 2]
    ax, ay, az = P[j, 0] - x0, P[j, 1] - y0, P[j, 2] - z0
    bx, by, bz = P[k, 0] - P[j, 0], P[k, 1] - P[j, 1], P[k, 2] - P[j, 2]
    cx, cy, cz = x0 - P[k, 0], y0 - P[k, 1], z0 - P[k, 2]
    la = math.sqrt(ax * ax + ay * ay + az * az)
    lb = math.sqrt(bx * bx + by * by + bz * bz)
    lc = math.sqrt(cx * cx + cy * cy + cz * cz)
    nx, ny, nz = _cross(ax, ay, az, -cx, -cy, -cz)
    prod = la * lb * lc
    lo = min(la, lb, lc)
    if lo <= 0.0 or prod <= 0.0:
        return 0.0
    return min(1.0, math.sqrt(nx * nx + ny * ny + nz * nz) * lo / prod)


@njit(cache=True, nogil=True)
def _vertex_normal(v, F, opp, vhe, P, hbuf):
    """Unit sum of the area-weighted normals of the faces around ``v`` (zero if none)."""
    n, _ = _fan(v, F, opp, vhe, hbuf)
    sx = sy = sz = 0.0
    for i in range(n):
        f = hbuf[i] // 3
        x, y, z = _tri_normal(P, F[f, 0], F[f, 1], F[f, 2])
        sx += x
        sy += y
        sz += z
    ln = math.sqrt(sx * sx + sy * sy + sz * sz)
    if ln > 0.0:
        return sx / ln, sy / ln, sz / ln
    return 0.0, 0.0, 0.0


@njit(cache=True, nogil=True)
def normal_sums(F, P, start, stop, out):
    """Add the area-weighted normals of the live faces ``start:stop`` of ``F`` to their
    corners' rows of ``out`` (:func:`vertex_normals` in parts, before its normalisation)."""
    _normal_sums(F, P, start, stop, out)


@njit(cache=True, nogil=True)
def _normal_sums(F, P, start, stop, out):
    # (Called by both kernels: a kernel calling another compiles it for a second signature,
    # its literal arguments' types.)
    for f in range(start, stop):
        if F[f, 0] < 0:
            continue
        x, y, z = _tri_normal(P, F[f, 0], F[f, 1], F[f, 2])
        for k in range(3):
            v = F[f, k]
            out[v, 0] += x
            out[v, 1] += y
            out[v, 2] += z


@njit(cache=True, nogil=True)
def vertex_normals(F, nf, P, nv):
    """(nv, 3) unit vertex normals of the live faces (area-weighted face normals)."""
    out = np.zeros((nv, 3))
    _normal_sums(F, P, 0, nf, out)
    for v in range(nv):
        ln = math.sqrt(out[v, 0] ** 2 + out[v, 1] ** 2 + out[v, 2] ** 2)
        if ln > 0.0:
            out[v, 0] /= ln
            out[v, 1] /= ln
            out[v, 2] /= ln
    return out


@njit(cache=True, nogil=True)
def folded_faces(F, D, vn, cos, start, stop, out):
    """Mark in ``out`` the faces ``start:stop`` of ``F`` whose normal makes more than
    ``acos(cos)`` with one of their corners' unit vertex normals ``vn`` (as
    :func:`marble_core.cores.folded_faces`, compiled)."""
    for f in range(start, stop):
        x, y, z = _tri_normal(D, F[f, 0], F[f, 1], F[f, 2])
        ln = math.sqrt(x * x + y * y + z * z)
        if ln <= 0.0:
            continue
        for k in range(3):
            v = F[f, k]
            if x * vn[v, 0] + y * vn[v, 1] + z * vn[v, 2] < cos * ln:
                out[f] = True


@njit(cache=True, nogil=True)
def refresh_normals(F, opp, vhe, D, vn, touched, start, stop):
    """Recompute the unit vertex normals ``vn`` of the vertices ``start:stop`` whose
    ``touched`` has the ``NORMAL`` bit (an edit changed their fan or moved a neighbour), and
    clear the bit."""
    hbuf = np.empty(_FAN, np.int64)
    for v in range(start, stop):
        if touched[v] & NORMAL:
            x, y, z = _vertex_normal(v, F, opp, vhe, D, hbuf)
            vn[v, 0], vn[v, 1], vn[v, 2] = x, y, z
            touched[v] &= ~NORMAL


@njit(cache=True, nogil=True)
def _is_feature(h, F, opp, R):
    """A boundary edge, or one across which the rest face normals turn by more than 30°."""
    t = opp[h]
    if t < 0:
        return True
    f, g = h // 3, t // 3
    ax, ay, az = _tri_normal(R, F[f, 0], F[f, 1], F[f, 2])
    bx, by, bz = _tri_normal(R, F[g, 0], F[g, 1], F[g, 2])
    la = math.sqrt(ax * ax + ay * ay + az * az)
    lb = math.sqrt(bx * bx + by * by + bz * bz)
    if la <= 0.0 or lb <= 0.0:
        return False
    return ax * bx + ay * by + az * bz < _FEATURE_COS * la * lb


@njit(cache=True, nogil=True)
def _vertex_class(v, F, opp, vhe, R, flags, hbuf):
    """0: smooth, 1: on a feature line (moves only along it), 2: corner or pinned (never moves)."""
    if flags[v] & PINNED:
        return 2
    n, closed = _fan(v, F, opp, vhe, hbuf)
    if n < 0:
        return 2
    count = 0
    sx = sy = sz = 0.0
    for i in range(n):
        h = hbuf[i]
        # Feature edges at v: the leaving ones, and the incoming boundary edge at the end of
        # an open fan.
        for w, on in ((_dst(F, h), _is_feature(h, F, opp, R)),
                      (_org(F, _prv(h)), not closed and opp[_prv(h)] < 0)):
            if on:
                count += 1
                x, y, z = _unit3(R[w, 0] - R[v, 0], R[w, 1] - R[v, 1], R[w, 2] - R[v, 2])
                sx, sy, sz = sx + x, sy + y, sz + z
    if count == 0:
        return 0
    # Two feature edges that continue each other: their unit vectors nearly cancel.
    if count == 2 and math.sqrt(sx * sx + sy * sy + sz * sz) <= _CORNER_SIN:
        return 1
    return 2


# --------------------------------------------------------------------------- building


@njit(cache=True, nogil=True)
def pin_nonmanifold(F, nf, opp, vhe, nv, flags):
    """Pin vertices whose faces do not form one fan (the walk from ``vhe`` misses some)."""
    count = np.zeros(nv, np.int64)
    for f in range(nf):
        if F[f, 0] >= 0:
            for k in range(3):
                count[F[f, k]] += 1
    hbuf = np.empty(_FAN, np.int64)
    pinned = 0
    for v in range(nv):
        if vhe[v] < 0:
            continue
        n, _ = _fan(v, F, opp, vhe, hbuf)
        if n != count[v]:
            flags[v] |= PINNED
            pinned += 1
    return pinned


def build(F: np.ndarray, nv: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Twin table, a leaving half-edge per vertex and the pinned vertices of faces ``F``.

    Half-edges with no unique twin (a non-manifold edge, or two faces that disagree in
    orientation) become boundaries and their end points are pinned.
    """
    return half_edges(np.ascontiguousarray(F, dtype=np.int64).reshape(-1, 3), int(nv))


@njit(cache=True, nogil=True)
def half_edges(F, nv):
    """:func:`build` in linear time: each half-edge a -> b finds its twin among b's leaving
    half-edges and its duplicates among a's (a table of them per vertex, by counting sort).
    The twin is the lowest-numbered b -> a; ``vhe[v]`` the highest-numbered half-edge leaving
    ``v``. (Element loops and ``np.empty`` only: each other numpy call would add to the
    compile time.)"""
    nh = 3 * F.shape[0]
    org = np.empty(nh, np.int64)
    dst = np.empty(nh, np.int64)
    for f in range(F.shape[0]):
        for k in range(3):
            org[3 * f + k] = F[f, k]
            dst[3 * f + k] = F[f, (k + 1) % 3]
    start = np.empty(nv + 1, np.int64)
    fill = np.empty(nv, np.int64)
    flags = np.empty(nv, np.int8)
    vhe = np.empty(nv, np.int64)
    for v in range(nv + 1):
        start[v] = 0
    for h in range(nh):
        start[org[h] + 1] += 1
    for v in range(nv):
        start[v + 1] += start[v]
        fill[v] = start[v]
        flags[v] = 0
        vhe[v] = -1
    out_dst = np.empty(nh, np.int64)  # per vertex, its leaving half-edges' ends, increasing h
    out_h = np.empty(nh, np.int64)
    for h in range(nh):
        a = org[h]
        out_h[fill[a]] = h
        out_dst[fill[a]] = dst[h]
        fill[a] += 1
    opp = np.empty(nh, np.int64)
    state = np.empty(nh, np.int8)  # 1: a duplicate key, 2: also bad (a duplicate twin), 4: lost
    for h in range(nh):
        a, b = org[h], dst[h]
        opp[h] = -1
        state[h] = 0
        for i in range(start[a], start[a + 1]):
            if out_dst[i] == b and out_h[i] != h:
                state[h] = 1
                break
        for i in range(start[b], start[b + 1]):
            if out_dst[i] == a:
                opp[h] = out_h[i]
                break
    for h in range(nh):
        if state[h] & 1 or (opp[h] >= 0 and state[opp[h]] & 1):
            state[h] |= 2
    for h in range(nh):
        if state[h] & 2:
            opp[h] = -1
    for h in range(nh):
        if opp[h] >= 0 and opp[opp[h]] != h:
            state[h] |= 4
    for h in range(nh):
        if state[h] & 4:
            opp[h] = -1
        if state[h] & 6:
            flags[org[h]] |= PINNED
            flags[dst[h]] |= PINNED
        vhe[org[h]] = h
    return opp, vhe, flags


# --------------------------------------------------------------------------- splits


@njit(cache=True, nogil=True)
def split_marks(faces, start, stop, F, opp, R, D, labels, gen, weight, vn, max_edge, min_edge,
                cos_max, rest_floor, flat_rest, max_angle_gen, max_length_gen, mark, marked, m,
                kind, touched):
    """Mark the half-edges to split this round among ``faces[start:stop]`` (all faces, or
    those around touched vertices), in ``mark`` (per half-edge) and ``marked[:m]`` (the list,
    as set); returns ``(marked, m)``. :func:`split_closure` then closes them.

    An edge is split when its (measured) length in M' exceeds ``max_edge``, or while it is
    longer than ``2 * min_edge``, when the vertex normals across it differ by more than
    ``max_angle`` or its ends differ in colour. A face of M' folded against its corners'
    normals (a kink of f) splits its longest rest edge, so the rest triangles shrink there.
    Only faces with a corner whose ``touched`` has the ``SPLIT`` bit are judged: nothing
    else changed since they were last judged. ``vn``: current unit vertex normals.

    ``kind`` (per half-edge) is set to :data:`HARD` where a mark is owed to length, a fold or
    colour, to :data:`SOFT` where it is owed to the normals alone and the edge is shorter at
    rest than ``flat_rest`` (for the caller to test f across it); left 0 otherwise.
    """
    two_min = 2.0 * min_edge
    for j in range(start, stop):
        f = faces[j]
        if F[f, 0] < 0:
            continue
        if not ((touched[F[f, 0]] | touched[F[f, 1]] | touched[F[f, 2]]) & SPLIT):
            continue
        # Fold: the face normal against one of its corners' vertex normals.
        x, y, z = _tri_normal(D, F[f, 0], F[f, 1], F[f, 2])
        ln = math.sqrt(x * x + y * y + z * z)
        fold = False
        if ln > 0.0:
            for k in range(3):
                v = F[f, k]
                if x * vn[v, 0] + y * vn[v, 1] + z * vn[v, 2] < 0.0:
                    fold = True
        best = -1
        best_len = -1.0
        longest = -1
        longest_len = max_edge
        for k in range(3):
            a, b = F[f, k], F[f, (k + 1) % 3]
            h = 3 * f + k
            dx, dy, dz = D[b, 0] - D[a, 0], D[b, 1] - D[a, 1], D[b, 2] - D[a, 2]
            length = math.sqrt(dx * dx + dy * dy + dz * dz)
            rx, ry, rz = R[b, 0] - R[a, 0], R[b, 1] - R[a, 1], R[b, 2] - R[a, 2]
            rest = math.sqrt(rx * rx + ry * ry + rz * rz)
            if rest <= rest_floor:
                continue
            g = max(gen[a], gen[b])
            measured = max(length * 0.5 * (weight[a] + weight[b]), length)
            # Too long: only a face's longest edge in M' is bisected this round (the others
            # may be short enough once it is), so a face slightly too big is cut in two, not
            # in four.
            if measured > longest_len and g < max_length_gen:
                longest, longest_len = h, measured
            if length > two_min and g < max_angle_gen:
                cos = vn[a, 0] * vn[b, 0] + vn[a, 1] * vn[b, 1] + vn[a, 2] * vn[b, 2]
                if labels[a] != labels[b]:
                    kind[h] = HARD
                elif cos < cos_max and rest < flat_rest and kind[h] != HARD:
                    kind[h] = SOFT
                if (cos < cos_max or labels[a] != labels[b]) and not mark[h]:
                    mark[h] = True
                    if m >= marked.shape[0]:
                        marked = _grown(marked, m)
                    marked[m] = h
                    m += 1
            if fold and length > two_min and g < max_angle_gen and rest > best_len:
                best, best_len = h, rest
        for h in (longest, best):
            if h >= 0:
                kind[h] = HARD
            if h >= 0 and not mark[h]:
                mark[h] = True
                if m >= marked.shape[0]:
                    marked = _grown(marked, m)
                marked[m] = h
                m += 1
    return marked, m


@njit(cache=True, nogil=True)
def split_closure(F, opp, R, mark, marked, m, stack, top, budget, rest_floor):
    """Close :func:`split_marks`' half-edges: at most ``budget`` faces popped from ``stack``
    (``stack[:top]``: the faces on both sides of every marked half-edge, in order); returns
    ``(marked, m, stack, top)``, done when ``top`` is 0. :func:`split_list` then lists them."""
    # Longest-edge closure (Rivara) on thin rest triangles: a face thinner than
    # _CLOSURE_ANGLE in M with a split edge also bisects its longest rest edge, so repeated
    # splits never thin a rest triangle towards collinear corners (whose later midpoints would
    # land on existing vertices). Faces of good shape may be split along any edge: where f
    # shears, that lets M' be refined evenly without forced cuts that collapses would undo.
    # The budget keeps a call short (cancel is polled between calls): the closure of a round
    # at 4M faces visited 20M faces in one call, 1.3 s.
    popped = 0
    while top > 0 and popped < budget:
        top -= 1
        popped += 1
        f = stack[top]
        if _min_sin(R, F[f, 0], F[f, 1], F[f, 2]) >= _CLOSURE_SIN:
            continue
        best = -1
        best_len = -1.0
        for k in range(3):
            a, b = F[f, k], F[f, (k + 1) % 3]
            rest = math.sqrt((R[b, 0] - R[a, 0]) ** 2 + (R[b, 1] - R[a, 1]) ** 2
                             + (R[b, 2] - R[a, 2]) ** 2)
            if rest > best_len:
                best, best_len = 3 * f + k, rest
        t = opp[best]
        if mark[best] or (t >= 0 and mark[t]) or best_len <= rest_floor:
            continue
        mark[best] = True
        if m >= marked.shape[0]:
            marked = _grown(marked, m)
        marked[m] = best
        m += 1
        if t >= 0:
            if top >= stack.shape[0]:
                stack = _grown(stack, top)
            stack[top] = t // 3
            top += 1
    return marked, m, stack, top


@njit(cache=True, nogil=True)
def split_list(F, opp, R, mark, marked, start, stop, ea, eb, el, eh, n):
    """List the edges of ``marked[start:stop]`` (closed by :func:`split_closure`) from entry
    ``n`` of ``ea``, ``eb`` (ends), ``el`` (rest length) and ``eh`` (half-edge); returns the
    new count. One entry per edge: a half-edge stands for its twin too (the caller splits the
    longest first, ties in half-edge order)."""
    for j in range(start, stop):
        h = marked[j]
        t = opp[h]
        if t >= 0 and mark[t] and t < h:
            continue
        a, b = _org(F, h), _dst(F, h)
        ea[n], eb[n], eh[n] = a, b, h
        el[n] = math.sqrt((R[b, 0] - R[a, 0]) ** 2 + (R[b, 1] - R[a, 1]) ** 2
                          + (R[b, 2] - R[a, 2]) ** 2)
        n += 1
    return n


_DIGIT = np.uint64(0xFFFF)


@njit(cache=True, nogil=True)
def radix_counts(key, start, stop, counts):
    """Add the 16-bit digits of ``key[start:stop]`` to ``counts[d]`` (digit ``d`` from the
    least significant) for :func:`radix_scatter`."""
    for i in range(start, stop):
        k = key[i]
        for d in range(4):
            counts[d, (k >> np.uint64(16 * d)) & _DIGIT] += 1


@njit(cache=True, nogil=True)
def radix_scatter(key, order, start, stop, shift, offsets, out):
    """One stable pass of an LSD radix sort: ``order[start:stop]`` to ``out`` by the digit of
    ``key`` at bit ``shift``, ``offsets`` (next slot per digit) advanced."""
    s = np.uint64(shift)
    for i in range(start, stop):
        j = order[i]
        d = (key[j] >> s) & _DIGIT
        out[offsets[d]] = j
        offsets[d] += 1


@njit(cache=True, nogil=True)
def _split_face(h, m, F, opp, vhe, g):
    """Cut the face of half-edge ``h`` (x -> y, opposite corner z) at ``m`` on that edge: the
    face becomes (x, m, z), the new face ``g`` is (m, y, z). Twins across h are left to the
    caller."""
    f = h // 3
    k = h % 3
    y = F[f, (k + 1) % 3]
    z = F[f, (k + 2) % 3]
    n = _nxt(h)  # y -> z, becomes m -> z
    o = opp[n]
    F[f, (k + 1) % 3] = m
    F[g, 0], F[g, 1], F[g, 2] = m, y, z
    opp[3 * g + 1] = o
    if o >= 0:
        opp[o] = 3 * g + 1
    opp[n] = 3 * g + 2
    opp[3 * g + 2] = n
    if vhe[y] == n:
        vhe[y] = 3 * g + 1


@njit(cache=True, nogil=True)
def _split(h, m, F, opp, vhe, nf):
    """Split the edge of half-edge ``h`` at the new vertex ``m``; returns the face count."""
    h1 = opp[h]
    g0 = nf
    _split_face(h, m, F, opp, vhe, g0)
    vhe[m] = 3 * g0
    if h1 < 0:
        opp[h] = -1
        opp[3 * g0] = -1
        return nf + 1
    g1 = nf + 1
    _split_face(h1, m, F, opp, vhe, g1)
    # Twins across the split edge: a -> m with m -> a, b -> m with m -> b.
    opp[h] = 3 * g1
    opp[3 * g1] = h
    opp[h1] = 3 * g0
    opp[3 * g0] = h1
    return nf + 2


@njit(cache=True, nogil=True)
def apply_splits(ea, eb, start, stop, mid_r, mid_d, mid_label, F, opp, vhe, R, D, owner,
                 labels, gen, flags, weight, nf, nv, keep_new, touched):
    """Split edges ``start:stop`` of a :func:`split_edges` list at the given midpoints.

    The caller has grown the arrays for them. Returns (faces, vertices, splits done).
    """
    hbuf = np.empty(_FAN, np.int64)
    done = 0
    for i in range(start, stop):
        a, b = ea[i], eb[i]
        h = _find(a, b, F, opp, vhe, hbuf)
        if h < 0:
            h = _find(b, a, F, opp, vhe, hbuf)
        if h < 0:
            continue  # only where both ends are pinned and the edge lies off their walks
        m = nv
        nv += 1
        for k in range(3):
            R[m, k] = mid_r[i, k]
            D[m, k] = mid_d[i, k]
        owner[m] = owner[a]
        labels[m] = mid_label[i]
        gen[m] = max(gen[a], gen[b]) + 1
        flags[m] = KEEP if keep_new else 0
        weight[m] = 0.5 * (weight[a] + weight[b])
        touched[m] = touched[a] = touched[b] = touched[_org(F, _prv(h))] = ALL
        if opp[h] >= 0:
            touched[_org(F, _prv(opp[h]))] = ALL
        nf = _split(h, m, F, opp, vhe, nf)
        done += 1
    return nf, nv, done


# --------------------------------------------------------------------------- collapses


@njit(cache=True, nogil=True)
def in_part(verts, n, part, which):
    """Whether ``verts[:n]`` all have ``part == which``.

    The remesher edits two parts of the mesh at once, one a thread (the kernels release the
    interpreter lock). An edit of part p reads and writes only vertices of part p and faces
    whose corners are all of part p, or (a flip's outer twins) two of them: so the two
    threads never touch the same entry, and the result does not depend on their timing.
    """
    for i in range(n):
        if part[verts[i]] != which:
            return False
    return True


@njit(cache=True, nogil=True)
def _collapsible(a, b, D, vn, weight, min_edge, max_edge, cos_min):
    """The measured length of edge a-b if it is short (below ``min_edge``) or flat (vertex
    normals within ``min_angle``, shorter than ``max_edge / 2``), else -1."""
    dx, dy, dz = D[b, 0] - D[a, 0], D[b, 1] - D[a, 1], D[b, 2] - D[a, 2]
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    measured = length * 0.5 * (weight[a] + weight[b])
    cos = vn[a, 0] * vn[b, 0] + vn[a, 1] * vn[b, 1] + vn[a, 2] * vn[b, 2]
    if measured < min_edge or (cos > cos_min and length < 0.5 * max_edge):
        return measured
    return -1.0


@njit(cache=True, nogil=True)
def collapse_candidates(hs, start, stop, F, opp, vhe, R, D, flags, weight, vn, cls, min_edge,
                        max_edge, cos_min, touched):
    """Edges to collapse among half-edges ``hs[start:stop]`` (increasing: all half-edges, or
    :func:`star` of the touched vertices, sorted): (a, b, measured length, whether the
    midpoint may be the target); the caller sorts them, shortest first.

    Short edges (measured length below ``min_edge``) and flat ones (vertex normals within
    ``min_angle``, shorter than ``max_edge / 2``), neither end kept or pinned, an end whose
    ``touched`` has the ``COLLAPSE`` bit. ``cls`` caches vertex classes (-1: not yet known).
    """
    hbuf = np.empty(_FAN, np.int64)
    n = 0
    size = stop - start
    ea = np.empty(size, np.int64)
    eb = np.empty(size, np.int64)
    el = np.empty(size)
    em = np.empty(size, np.bool_)
    for j in range(start, stop):
        h = hs[j]
        f = h // 3
        if F[f, 0] < 0:
            continue
        t = opp[h]
        if t >= 0 and t < h:
            continue
        a, b = _org(F, h), _dst(F, h)
        if ((flags[a] | flags[b]) & (PINNED | KEEP)) or not ((touched[a] | touched[b]) & COLLAPSE):
            continue
        measured = _collapsible(a, b, D, vn, weight, min_edge, max_edge, cos_min)
        if measured < 0.0:
            continue
        for v in (a, b):
            if cls[v] < 0:
                cls[v] = _vertex_class(v, F, opp, vhe, R, flags, hbuf)
        ca, cb = cls[a], cls[b]
        if ca == 2 and cb == 2:
            continue
        feat = _is_feature(h, F, opp, R)
        if ca == 1 and cb == 1 and not feat:
            continue  # two feature lines are never pinched together
        ea[n], eb[n], el[n] = a, b, measured
        em[n] = (ca == 0 and cb == 0) or (ca == 1 and cb == 1 and feat)
        n += 1
    return ea[:n], eb[:n], el[:n], em[:n]


@njit(cache=True, nogil=True)
def _star_floors(fa, na, fb, nb, F, R, D):
    """The quality floors of a collapse of a-b (fans ``fa[:na]``, ``fb[:nb]``): the worst
    triangle of the star in M' and in M, capped at the limits a new triangle must meet."""
    star_q = 1.0
    star_r = 1.0
    for fan, n in ((fa, na), (fb, nb)):
        for i in range(n):
            f = fan[i] // 3
            star_q = min(star_q, _min_sin(D, F[f, 0], F[f, 1], F[f, 2]))
            star_r = min(star_r, _min_sin(R, F[f, 0], F[f, 1], F[f, 2]))
    return min(star_q, _COLLAPSE_MIN_SIN), min(star_r, _REST_MIN_SIN)


@njit(cache=True, nogil=True)
def _target_ok(a, b, tr, td, fa, na, fb, nb, ra, nra, rb, nrb, floor_q, floor_r, F, R, D,
               vn, min_edge, cos_max, f0, f1, pr, pd):
    """Whether moving ``a`` and ``b`` to the target (``tr`` in M, ``td`` in M') keeps M and M'
    sound: no surviving face degenerates or turns too far, no triangle of M' drops below the
    quality floor (:func:`_star_floors`), no new edge would be split again. ``fa[:na]`` and
    ``fb[:nb]``: the fans of a and b; ``ra[:nra]`` and ``rb[:nrb]``: their neighbours (what
    does not change between the targets of one candidate is gathered once by the caller)."""
    # (The caller has checked the new edges' lengths and colours: _near_ok.)
    # Rows of the 3x3 corner buffers as typed integers: literal 0, 1, 2 in the calls below
    # would compile second copies of _tri_normal and _min_sin.
    r0 = a - a
    r1, r2 = r0 + 1, r0 + 2
    sx = sy = sz = 0.0
    for fan, n in ((fa, na), (fb, nb)):
        for i in range(n):
            f = fan[i] // 3
            if f == f0 or f == f1:
                continue
            # Corners of the face with a or b replaced by the target.
            for k in range(3):
                w = F[f, k]
                if w == a or w == b:
                    for j in range(3):
                        pr[k, j] = tr[j]
                        pd[k, j] = td[j]
                else:
                    for j in range(3):
                        pr[k, j] = R[w, j]
                        pd[k, j] = D[w, j]
            for P, Q, cmin in ((pr, R, _REST_NORMAL_COS), (pd, D, _DEFORMED_NORMAL_COS)):
                nx, ny, nz = _tri_normal(P, r0, r1, r2)
                ox, oy, oz = _tri_normal(Q, F[f, 0], F[f, 1], F[f, 2])
                l2 = 0.0
                for k in range(3):
                    for j in range(3):
                        l2 += (P[(k + 1) % 3, j] - P[k, j]) ** 2
                area2 = math.sqrt(nx * nx + ny * ny + nz * nz)
                lo = math.sqrt(ox * ox + oy * oy + oz * oz)
                if area2 <= _DEGENERATE * l2:
                    return False
                if lo > 0.0 and nx * ox + ny * oy + nz * oz < cmin * area2 * lo:
                    return False
            if _min_sin(pd, r0, r1, r2) < floor_q or _min_sin(pr, r0, r1, r2) < floor_r:
                return False
            nx, ny, nz = _tri_normal(pd, r0, r1, r2)
            sx += nx
            sy += ny
            sz += nz
    ln = math.sqrt(sx * sx + sy * sy + sz * sz)
    if ln > 0.0:
        sx, sy, sz = sx / ln, sy / ln, sz / ln
    # New edges from the target: none bent while long.
    for ring, n in ((ra, nra), (rb, nrb)):
        for i in range(n):
            w = ring[i]
            if w == a or w == b:
                continue
            dist = math.sqrt((D[w, 0] - td[0]) ** 2 + (D[w, 1] - td[1]) ** 2
                             + (D[w, 2] - td[2]) ** 2)
            if dist > 2.0 * min_edge:
                cos = sx * vn[w, 0] + sy * vn[w, 1] + sz * vn[w, 2]
                if cos < cos_max:
                    return False
    return True


@njit(cache=True, nogil=True)
def _near_ok(a, b, x, y, z, tl, D, labels, na, nbuf, nb, bbuf, max_edge, min_edge):
    """The cheap tests of a collapse target at (x, y, z) in M' with colour ``tl``, over the
    neighbours of ``a`` (``nbuf[:na]``) and ``b`` (``bbuf[:nb]``): no new edge longer than
    ``max_edge``, none longer than ``2 * min_edge`` across colours (it would be split again).
    Most rejected targets fail here, before the costlier tests of :func:`_target_ok`."""
    far = 4.0 * min_edge * min_edge
    cap = max_edge * max_edge
    for side in range(2):
        n = na if side == 0 else nb
        for i in range(n):
            w = nbuf[i] if side == 0 else bbuf[i]
            if w == a or w == b:
                continue
            d2 = (D[w, 0] - x) ** 2 + (D[w, 1] - y) ** 2 + (D[w, 2] - z) ** 2
            if d2 > cap or (d2 > far and labels[w] != tl):
                return False
    return True


@njit(cache=True, nogil=True)
def _collapse(h, F, opp, vhe, hbuf):
    """Collapse half-edge ``h`` = a -> b onto ``a`` (``b`` is deleted)."""
    a, b = _org(F, h), _dst(F, h)
    h1 = opp[h]
    f0 = h // 3
    o1 = opp[_nxt(h)]  # c -> b
    o2 = opp[_prv(h)]  # a -> c
    c = _org(F, _prv(h))
    o3 = -1
    o4 = -1
    d = -1
    f1 = -1
    if h1 >= 0:
        f1 = h1 // 3
        o3 = opp[_nxt(h1)]  # d -> a
        o4 = opp[_prv(h1)]  # b -> d, becomes a -> d
        d = _org(F, _prv(h1))
    # Rename b to a in every face around b.
    n, _ = _fan(b, F, opp, vhe, hbuf)
    for i in range(n):
        hh = hbuf[i]
        F[hh // 3, hh % 3] = a
    # The twins of the deleted faces' outer edges become twins of each other.
    if o1 >= 0:
        opp[o1] = o2
    if o2 >= 0:
        opp[o2] = o1
    if h1 >= 0:
        if o3 >= 0:
            opp[o3] = o4
        if o4 >= 0:
            opp[o4] = o3
    for k in range(3):
        opp[3 * f0 + k] = -1
    F[f0, 0] = F[f0, 1] = F[f0, 2] = -1
    if f1 >= 0:
        for k in range(3):
            opp[3 * f1 + k] = -1
        F[f1, 0] = F[f1, 1] = F[f1, 2] = -1
    vhe[b] = -1
    # Leaving half-edges that still exist.
    if o2 >= 0:
        vhe[a] = o2
    elif o4 >= 0:
        vhe[a] = o4
    elif o1 >= 0:
        vhe[a] = _nxt(o1)
    else:
        vhe[a] = _nxt(o3)
    if vhe[c] // 3 == f0 or vhe[c] // 3 == f1:
        vhe[c] = o1 if o1 >= 0 else _nxt(o2)
    if d >= 0 and (vhe[d] // 3 == f0 or vhe[d] // 3 == f1):
        vhe[d] = o3 if o3 >= 0 else _nxt(o4)


@njit(cache=True, nogil=True)
def apply_collapses(ea, eb, has_mid, mid_r, mid_d, mid_label, start, stop, F, opp, vhe, R, D,
                    labels, gen, flags, weight, vn, moved, min_edge, max_edge, cos_min,
                    cos_max, touched, part, which, deferred):
    """Collapse edges ``start:stop`` of a :func:`collapse_candidates` list where they are still
    short or flat and every check passes. ``moved`` marks vertices moved this pass (their
    precomputed midpoints are stale: only the end points remain targets). Returns (count,
    deferred count).

    With ``which >= 0`` only collapses whose ends and their neighbours all have
    ``part == which`` are made (see :func:`in_part`); the others are listed in ``deferred``
    (their indices) for a later call with ``which = -1``, which makes any."""
    hbuf = np.empty(_FAN, np.int64)
    hbuf2 = np.empty(2 * _FAN, np.int64)
    nbuf = np.empty(2 * _FAN, np.int64)
    cbuf = np.empty(2 * _FAN, np.int64)
    fa = np.empty(_FAN, np.int64)
    fb = np.empty(_FAN, np.int64)
    tr = np.empty(3)
    td = np.empty(3)
    pr = np.empty((3, 3))
    pd = np.empty((3, 3))
    done = 0
    n_def = 0
    for i in range(start, stop):
        a, b = ea[i], eb[i]
        if vhe[a] < 0 or vhe[b] < 0:
            continue
        h = _find(a, b, F, opp, vhe, hbuf)
        if h < 0:
            h = _find(b, a, F, opp, vhe, hbuf)
            if h < 0:
                continue
        measured = _collapsible(a, b, D, vn, weight, min_edge, max_edge, cos_min)
        if measured < 0.0:
            continue
        h1 = opp[h]
        # Topology: the link condition; no vertex of valence below 3 left behind; two
        # boundary vertices joined by an interior edge would pinch the surface.
        na, ca_closed = _neighbours(a, F, opp, vhe, hbuf, nbuf)
        nb, cb_closed = _neighbours(b, F, opp, vhe, hbuf, hbuf2)
        if na < 0 or nb < 0:
            continue
        if which >= 0 and not (in_part(nbuf, na, part, which)
                               and in_part(hbuf2, nb, part, which)):
            deferred[n_def] = i
            n_def += 1
            continue
        common = 0
        for p in range(na):
            for q in range(nb):
                if nbuf[p] == hbuf2[q]:
                    common += 1
        if common != (2 if h1 >= 0 else 1):
            continue
        if h1 >= 0 and not ca_closed and not cb_closed:
            continue
        # The cheap target tests on the neighbour lists at hand: most candidates end here.
        mid_ok = has_mid[i] and not moved[a] and not moved[b] and _near_ok(
            a, b, mid_d[i, 0], mid_d[i, 1], mid_d[i, 2], mid_label[i], D, labels, na, nbuf,
            nb, hbuf2, max_edge, min_edge)
        a_ok = _near_ok(a, b, D[a, 0], D[a, 1], D[a, 2], labels[a], D, labels, na, nbuf, nb,
                        hbuf2, max_edge, min_edge)
        b_ok = _near_ok(a, b, D[b, 0], D[b, 1], D[b, 2], labels[b], D, labels, na, nbuf, nb,
                        hbuf2, max_edge, min_edge)
        if not (mid_ok or a_ok or b_ok):
            continue
        c = _org(F, _prv(h))
        nc, c_closed = _neighbours(c, F, opp, vhe, hbuf, cbuf)
        if nc < (4 if c_closed else 3):
            continue
        f1 = -1
        d = -1
        if h1 >= 0:
            f1 = h1 // 3
            d = _org(F, _prv(h1))
            nd, d_closed = _neighbours(d, F, opp, vhe, hbuf, cbuf)
            if nd < (4 if d_closed else 3):
                continue
        f0 = h // 3
        ca = _vertex_class(a, F, opp, vhe, R, flags, hbuf)
        cb = _vertex_class(b, F, opp, vhe, R, flags, hbuf)
        feat = _is_feature(h, F, opp, R)
        nfa, _ = _fan(a, F, opp, vhe, fa)
        nfb, _ = _fan(b, F, opp, vhe, fb)
        floor_q, floor_r = _star_floors(fa, nfa, fb, nfb, F, R, D)
        # Targets in order: the midpoint, a's place (b moves), b's place (a moves).
        ok = False
        tl = labels[a]
        for opt in range(3):
            if opt == 0:
                if not mid_ok:
                    continue
                if not ((ca == 0 and cb == 0) or (ca == 1 and cb == 1 and feat)):
                    continue
                for k in range(3):
                    tr[k], td[k] = mid_r[i, k], mid_d[i, k]
                tl = mid_label[i]
            elif opt == 1:
                if not a_ok or not (cb == 0 or (cb == 1 and feat)):
                    continue
                for k in range(3):
                    tr[k], td[k] = R[a, k], D[a, k]
                tl = labels[a]
            else:
                if not b_ok or not (ca == 0 or (ca == 1 and feat)):
                    continue
                for k in range(3):
                    tr[k], td[k] = R[b, k], D[b, k]
                tl = labels[b]
            if _target_ok(a, b, tr, td, fa, nfa, fb, nfb, nbuf, na, hbuf2, nb, floor_q,
                          floor_r, F, R, D, vn, min_edge, cos_max, f0, f1, pr, pd):
                ok = True
                break
        if not ok:
            continue
        _collapse(h, F, opp, vhe, hbuf)
        for k in range(3):
            R[a, k], D[a, k] = tr[k], td[k]
        labels[a] = tl
        gen[a] = max(gen[a], gen[b])
        weight[a] = 0.5 * (weight[a] + weight[b])
        moved[a] = True
        moved[b] = True
        x, y, z = _vertex_normal(a, F, opp, vhe, D, hbuf)
        vn[a, 0], vn[a, 1], vn[a, 2] = x, y, z
        touched[a] = ALL
        n, _ = _neighbours(a, F, opp, vhe, hbuf, nbuf)
        for p in range(n):
            touched[nbuf[p]] = ALL
        done += 1
    return done, n_def


# --------------------------------------------------------------------------- flips


@njit(cache=True, nogil=True)
def _quality(nx, ny, nz, la, lb, lc, ax, ay, az):
    """Sine of the minimum angle of a triangle of M' with normal (nx, ny, nz)
    (:func:`_tri_normal`) and side lengths la, lb, lc, negative when it faces against
    (ax, ay, az): ordered as the signed angle (``asin`` of it), without the ``asin``; the
    value of :func:`_min_sin` with the sign, from lengths its neighbour shares."""
    prod = la * lb * lc
    lo = min(la, lb, lc)
    q = 0.0 if lo <= 0.0 or prod <= 0.0 else min(1.0, math.sqrt(nx * nx + ny * ny + nz * nz)
                                                  * lo / prod)
    return q if nx * ax + ny * ay + nz * az > 0.0 else -q


@njit(cache=True, nogil=True)
def _dist(P, i, j):
    return math.sqrt((P[j, 0] - P[i, 0]) ** 2 + (P[j, 1] - P[i, 1]) ** 2
                     + (P[j, 2] - P[i, 2]) ** 2)


@njit(cache=True, nogil=True)
def _unit3(x, y, z):
    ln = math.sqrt(x * x + y * y + z * z)
    if ln > 0.0:
        return x / ln, y / ln, z / ln
    return 0.0, 0.0, 0.0


#: What :func:`star` gathers around vertices.
STAR_EDGES, STAR_LINKS, STAR_FACES = 0, 1, 2


@njit(cache=True, nogil=True)
def star(verts, F, opp, vhe, seen, what):
    """Elements around ``verts`` not yet ``seen`` (marked here), in the order found.

    ``what``: :data:`STAR_EDGES`, the canonical half-edges (the smaller of a twin pair; a
    boundary half-edge itself) of the edges with an end among ``verts``; :data:`STAR_LINKS`,
    those and the edges opposite them in their faces (the edges whose flip a change there may
    affect); :data:`STAR_FACES`, the faces with a corner among them (``seen`` per face).
    """
    out = np.empty(12 * len(verts) + 16, np.int64)
    n = 0
    hbuf = np.empty(_FAN, np.int64)
    for v in verts:
        k, closed = _fan(v, F, opp, vhe, hbuf)
        for i in range(k):
            h = hbuf[i]
            for e in (h, _prv(h), _nxt(h)):
                t = opp[e]
                if what == STAR_FACES:
                    if e != h:
                        continue
                    c = h // 3
                else:
                    if e == _prv(h) and (closed or t >= 0):
                        continue  # an interior edge into v: another fan entry leaves along it
                    if e == _nxt(h) and what != STAR_LINKS:
                        continue
                    c = min(e, t) if t >= 0 else e
                if seen[c]:
                    continue
                seen[c] = True
                if n >= out.shape[0]:
                    out = _grown(out, n)
                out[n] = c
                n += 1
    return out[:n]


@njit(cache=True, nogil=True)
def flip_sweep(hs, start, stop, F, opp, vhe, R, D, labels, flags, vn, dirty, touched, max_edge,
               min_edge, cos_max, part, which, deferred):
    """Flip edges among half-edges ``hs[start:stop]`` (see :func:`star`) that raise the
    smaller minimum angle of their two triangles in M' by more than 0.5°, where M and M' stay
    sound. Only edges with an end or opposite corner in ``dirty`` are judged; flips mark their
    corners in ``touched``. Returns (flips, deferred count).

    With ``which >= 0`` only edges whose ends and opposite corners all have
    ``part == which`` are flipped; the others are listed in ``deferred`` (their indices in
    ``hs``) for a later call with ``which = -1``."""
    hbuf = np.empty(_FAN, np.int64)
    nbuf = np.empty(2 * _FAN, np.int64)
    done = 0
    n_def = 0
    for i in range(start, stop):
        h = hs[i]
        f0 = h // 3
        if F[f0, 0] < 0:
            continue
        h1 = opp[h]
        if h1 < 0 or h1 < h:
            continue
        f1 = h1 // 3
        a, b = _org(F, h), _dst(F, h)
        c = _org(F, _prv(h))
        d = _org(F, _prv(h1))
        if not (dirty[a] or dirty[b] or dirty[c] or dirty[d]):
            continue
        if which >= 0 and not (part[a] == which and part[b] == which and part[c] == which
                               and part[d] == which):
            deferred[n_def] = i
            n_def += 1
            continue
        if c == d or ((flags[a] | flags[b] | flags[c] | flags[d]) & PINNED):
            continue
        # The new edge must not be split again (first: one distance rejects most edges).
        lcd = _dist(D, c, d)
        if lcd > max_edge:
            continue
        if lcd > 2.0 * min_edge:
            cos = vn[c, 0] * vn[d, 0] + vn[c, 1] * vn[d, 1] + vn[c, 2] * vn[d, 2]
            if cos < cos_max or labels[c] != labels[d]:
                continue
        ax, ay, az = _unit3(vn[a, 0] + vn[b, 0] + vn[c, 0] + vn[d, 0],
                            vn[a, 1] + vn[b, 1] + vn[c, 1] + vn[d, 1],
                            vn[a, 2] + vn[b, 2] + vn[c, 2] + vn[d, 2])
        # The two triangles now, (a, b, c) and (b, a, d), and after, (a, d, c) and (d, b, c):
        # six sides and four normals between them.
        lab, lbc, lca = _dist(D, a, b), _dist(D, b, c), _dist(D, c, a)
        lad, ldb = _dist(D, a, d), _dist(D, d, b)
        u1x, u1y, u1z = _tri_normal(D, a, b, c)
        u2x, u2y, u2z = _tri_normal(D, b, a, d)
        m1x, m1y, m1z = _tri_normal(D, a, d, c)
        m2x, m2y, m2z = _tri_normal(D, d, b, c)
        old_q = min(_quality(u1x, u1y, u1z, lab, lbc, lca, ax, ay, az),
                    _quality(u2x, u2y, u2z, lab, lad, ldb, ax, ay, az))
        new_q = min(_quality(m1x, m1y, m1z, lad, lcd, lca, ax, ay, az),
                    _quality(m2x, m2y, m2z, ldb, lbc, lcd, ax, ay, az))
        if new_q <= old_q or math.asin(new_q) - math.asin(old_q) <= _FLIP_GAIN:
            continue
        old_r = min(_min_sin(R, a, b, c), _min_sin(R, b, a, d))
        new_r = min(_min_sin(R, a, d, c), _min_sin(R, d, b, c))
        if new_r < min(old_r, _REST_MIN_SIN):
            continue
        if _is_feature(h, F, opp, R):
            continue
        # Valence: a and b each lose an edge.
        na, _ = _neighbours(a, F, opp, vhe, hbuf, nbuf)
        if na <= 3:
            continue
        nb, _ = _neighbours(b, F, opp, vhe, hbuf, nbuf)
        if nb <= 3:
            continue
        nc, _ = _neighbours(c, F, opp, vhe, hbuf, nbuf)
        exists = False
        for p in range(nc):
            if nbuf[p] == d:
                exists = True
        if exists or nc < 0:
            continue
        # M: the new faces keep the rest surface (its old normals).
        o1x, o1y, o1z = _tri_normal(R, a, b, c)
        o2x, o2y, o2z = _tri_normal(R, b, a, d)
        n1x, n1y, n1z = _tri_normal(R, a, d, c)
        n2x, n2y, n2z = _tri_normal(R, d, b, c)
        o1x, o1y, o1z = _unit3(o1x, o1y, o1z)
        o2x, o2y, o2z = _unit3(o2x, o2y, o2z)
        n1x, n1y, n1z = _unit3(n1x, n1y, n1z)
        n2x, n2y, n2z = _unit3(n2x, n2y, n2z)
        lim = _REST_NORMAL_COS
        if (o1x * o2x + o1y * o2y + o1z * o2z < lim or n1x * n2x + n1y * n2y + n1z * n2z < lim
                or n1x * o1x + n1y * o1y + n1z * o1z < lim
                or n1x * o2x + n1y * o2y + n1z * o2z < lim
                or n2x * o1x + n2y * o1y + n2z * o1z < lim
                or n2x * o2x + n2y * o2y + n2z * o2z < lim):
            continue
        # M': the new faces agree with each other and with the vertex normals around.
        n1x, n1y, n1z = _unit3(m1x, m1y, m1z)
        n2x, n2y, n2z = _unit3(m2x, m2y, m2z)
        lim = _DEFORMED_NORMAL_COS
        if (n1x * n2x + n1y * n2y + n1z * n2z < lim or n1x * ax + n1y * ay + n1z * az < lim
                or n2x * ax + n2y * ay + n2z * az < lim):
            continue
        # Rewrite f0 = (a, d, c) and f1 = (d, b, c).
        o_bc, o_ca = opp[_nxt(h)], opp[_prv(h)]
        o_ad, o_db = opp[_nxt(h1)], opp[_prv(h1)]
        F[f0, 0], F[f0, 1], F[f0, 2] = a, d, c
        F[f1, 0], F[f1, 1], F[f1, 2] = d, b, c
        e0, e1 = 3 * f0, 3 * f1
        opp[e0] = o_ad
        opp[e0 + 1] = e1 + 2
        opp[e0 + 2] = o_ca
        opp[e1] = o_db
        opp[e1 + 1] = o_bc
        opp[e1 + 2] = e0 + 1
        for x, y in ((o_ad, e0), (o_ca, e0 + 2), (o_db, e1), (o_bc, e1 + 1)):
            if x >= 0:
                opp[x] = y
        vhe[a], vhe[b], vhe[c], vhe[d] = e0, e1 + 1, e0 + 2, e1
        touched[a] = touched[b] = touched[c] = touched[d] = ALL
        done += 1
    return done, n_def


# --------------------------------------------------------------------------- weights


@njit(cache=True, nogil=True)
def curvature_weights(F, nf, opp, D, nv, lo, hi):
    """Per-vertex curvature (mean normal turn per length over its edges) over its mean,
    clamped to [lo, hi]."""
    vn = vertex_normals(F, nf, D, nv)
    k = np.zeros(nv)
    deg = np.zeros(nv)
    for h in range(3 * nf):
        if F[h // 3, 0] < 0:
            continue
        t = opp[h]
        if t >= 0 and t < h:
            continue
        a, b = _org(F, h), _dst(F, h)
        length = math.sqrt((D[b, 0] - D[a, 0]) ** 2 + (D[b, 1] - D[a, 1]) ** 2
                           + (D[b, 2] - D[a, 2]) ** 2)
        cos = vn[a, 0] * vn[b, 0] + vn[a, 1] * vn[b, 1] + vn[a, 2] * vn[b, 2]
        ke = math.acos(min(1.0, max(-1.0, cos))) / length if length > 0.0 else 0.0
        k[a] += ke
        k[b] += ke
        deg[a] += 1.0
        deg[b] += 1.0
    total = 0.0
    used = 0
    for v in range(nv):
        if deg[v] > 0:
            k[v] /= deg[v]
            total += k[v]
            used += 1
    out = np.ones(nv)
    if used == 0 or total <= 0.0:
        return out
    mean = total / used
    for v in range(nv):
        out[v] = min(hi, max(lo, k[v] / mean))
    return out


# --------------------------------------------------------------------------- intersections


@njit(cache=True, nogil=True)
def _vol_sign(w, x, y, z):
    """Sign of the volume of tetrahedron wxyz (rows of 3 floats), 0 within rounding of flat."""
    ux, uy, uz = w[0] - z[0], w[1] - z[1], w[2] - z[2]
    vx, vy, vz = x[0] - z[0], x[1] - z[1], x[2] - z[2]
    tx, ty, tz = y[0] - z[0], y[1] - z[1], y[2] - z[2]
    cx, cy, cz = _cross(vx, vy, vz, tx, ty, tz)
    vol = ux * cx + uy * cy + uz * cz
    scale = (math.sqrt(ux * ux + uy * uy + uz * uz) * math.sqrt(vx * vx + vy * vy + vz * vz)
             * math.sqrt(tx * tx + ty * ty + tz * tz))
    if abs(vol) <= 1e-12 * scale:
        return 0
    return 1 if vol > 0 else -1


@njit(cache=True, nogil=True)
def _off_plane(plane, a, s):
    """Triangle ``s`` (rows of 3 floats) lies strictly on one side of the plane through ``a``
    of a triangle whose ``plane`` is (normal, |u|, |v|) with u, v its edges from ``a``, by a
    margin far above rounding: then they cannot cross. A cheap reject before the exact edge
    tests (about 20 flops against their 72 square roots)."""
    nx, ny, nz, lu, lv = plane[0], plane[1], plane[2], plane[3], plane[4]
    side = 0
    for k in range(3):
        px, py, pz = s[k, 0] - a[0], s[k, 1] - a[1], s[k, 2] - a[2]
        d = nx * px + ny * py + nz * pz
        # Relative to the products the determinant is made of (not to |n|, which a sliver
        # makes small while the rounding stays).
        margin = 1e-9 * lu * lv * (math.sqrt(px * px + py * py + pz * pz) + lu + lv)
        if d > margin:
            sk = 1
        elif d < -margin:
            sk = -1
        else:
            return False
        if side == 0:
            side = sk
        elif sk != side:
            return False
    return True


@njit(cache=True, nogil=True)
def _segment_hits(p0, p1, a, b, c):
    """The segment p0-p1 crosses the interior of triangle abc (strictly; touching is not)."""
    if _vol_sign(a, b, c, p0) * _vol_sign(a, b, c, p1) >= 0:
        return False
    e1 = _vol_sign(p0, p1, a, b)
    if e1 == 0:
        return False
    return e1 == _vol_sign(p0, p1, b, c) and e1 == _vol_sign(p0, p1, c, a)


@njit(cache=True, nogil=True)
def vertex_faces(faces, n):
    """The faces around each of ``n`` vertices, by a counting sort: ``(face_of, start)`` with
    the faces of vertex ``v`` in ``face_of[start[v]:start[v + 1]]``, increasing."""
    start = np.zeros(n + 1, np.int64)
    for f in range(faces.shape[0]):
        for k in range(3):
            start[faces[f, k] + 1] += 1
    for v in range(n):
        start[v + 1] += start[v]
    fill = start[:n].copy()
    face_of = np.empty(3 * faces.shape[0], np.int64)
    for f in range(faces.shape[0]):
        for k in range(3):
            v = faces[f, k]
            face_of[fill[v]] = f
            fill[v] += 1
    return face_of, start


@njit(cache=True, nogil=True)
def _orient2(px, py, qx, qy, rx, ry):
    """Twice the signed area of the 2D triangle pqr (positive counter-clockwise)."""
    return (qx - px) * (ry - py) - (qy - py) * (rx - px)


@njit(cache=True, nogil=True)
def simple_polygon(poly):
    """No two non-adjacent sides of the closed 2D polygon ``poly`` (M, 2), M >= 3, touch or
    cross (sides i and j touch when the orientations of each one's ends against the other are
    both of opposite or zero sign)."""
    m = poly.shape[0]
    for i in range(m):
        ax, ay = poly[i, 0], poly[i, 1]
        bx, by = poly[(i + 1) % m, 0], poly[(i + 1) % m, 1]
        for j in range(i + 2, m):
            if i == 0 and j == m - 1:
                continue  # the last side meets the first
            cx, cy = poly[j, 0], poly[j, 1]
            dx, dy = poly[(j + 1) % m, 0], poly[(j + 1) % m, 1]
            d1 = _orient2(ax, ay, bx, by, cx, cy)
            d2 = _orient2(ax, ay, bx, by, dx, dy)
            if d1 * d2 > 0.0:
                continue
            d3 = _orient2(cx, cy, dx, dy, ax, ay)
            d4 = _orient2(cx, cy, dx, dy, bx, by)
            if d3 * d4 <= 0.0:
                return False
    return True


@njit(cache=True, nogil=True)
def cell_pair_hits(tri, planes, faces, lo, hi, cell_faces, first, size, start, stop, hit,
                   any_only, group, group_hit):
    """Mark in ``hit`` the faces that cross another face sharing no vertex with them, among
    the pairs of faces listed in grid cells ``start:stop`` (``cell_faces[first[c]:first[c] +
    size[c]]``) whose bounding boxes overlap. ``tri``: (F, 3, 3) corners; ``planes``: (F, 5)
    each face's normal (u x v, from its first corner) and edge lengths |u|, |v|. With ``any_only``
    it returns at the first crossing. Returns whether any pair crossed.

    ``group`` (F,) sorts faces into groups (-1: none) and ``group_hit`` marks the groups known
    to cross: a pair is skipped when each face is hit or in such a group, so a pile of crossing
    faces costs one crossing, not all of its pairs; faces of two different groups are never
    tested against each other."""
    found = False
    for c in range(start, stop):
        s0 = first[c]
        s1 = s0 + size[c]
        for p in range(s0, s1):
            i = cell_faces[p]
            gi = group[i]
            # Pairs are visited from their undone face (a done one is hit or in a crossing
            # group): a cell whose faces are all done costs its length, not its pairs. A pair of
            # two undone faces is visited once, from the first.
            if hit[i] or (gi >= 0 and group_hit[gi]):
                continue
            for q in range(s0, s1):
                if q == p:
                    continue
                j = cell_faces[q]
                gj = group[j]
                if q < p and not (hit[j] or (gj >= 0 and group_hit[gj])):
                    continue
                if gi >= 0 and gj >= 0 and gi != gj:
                    continue
                if (lo[i, 0] > hi[j, 0] or lo[j, 0] > hi[i, 0] or lo[i, 1] > hi[j, 1]
                        or lo[j, 1] > hi[i, 1] or lo[i, 2] > hi[j, 2] or lo[j, 2] > hi[i, 2]):
                    continue
                shared = False
                for x in range(3):
                    for y in range(3):
                        if faces[i, x] == faces[j, y]:
                            shared = True
                if shared:
                    continue
                if (_off_plane(planes[i], tri[i, 0], tri[j])
                        or _off_plane(planes[j], tri[j, 0], tri[i])):
                    continue
                cross = False
                for k in range(3):
                    if (_segment_hits(tri[i, k], tri[i, (k + 1) % 3], tri[j, 0], tri[j, 1],
                                      tri[j, 2])
                            or _segment_hits(tri[j, k], tri[j, (k + 1) % 3], tri[i, 0],
                                             tri[i, 1], tri[i, 2])):
                        cross = True
                        break
                if cross:
                    hit[i] = True
                    hit[j] = True
                    if gi >= 0:
                        group_hit[gi] = True
                    if gj >= 0:
                        group_hit[gj] = True
                    found = True
                    if any_only:
                        return True
                    break  # i is done: the undone faces after it are visited from themselves
    return found


# --------------------------------------------------------------------------- compiling


#: The argument types of every kernel as the remesher calls it (numba's type syntax), so they
#: can be compiled before their first call, two processes at a time (:func:`compile_kernels`;
#: tests/test_remesh_kernels.py checks that the calls use exactly these).
SIGNATURES = {
    "apply_collapses": "(int64[::1], int64[::1], bool[::1], float64[:, ::1], float64[:, ::1], "
                       "int64[::1], int64, int64, int64[:, ::1], int64[::1], int64[::1], "
                       "float64[:, ::1], float64[:, ::1], int64[::1], int32[::1], int8[::1], "
                       "float64[::1], float64[:, ::1], bool[::1], float64, float64, float64, "
                       "float64, uint8[::1], int8[::1], int64, int64[::1])",
    "apply_splits": "(int64[::1], int64[::1], int64, int64, float64[:, ::1], float64[:, ::1], "
                    "int64[::1], int64[:, ::1], int64[::1], int64[::1], float64[:, ::1], "
                    "float64[:, ::1], int32[::1], int64[::1], int32[::1], int8[::1], "
                    "float64[::1], int64, int64, bool, uint8[::1])",
    "cell_pair_hits": "(float64[:, :, ::1], float64[:, ::1], int64[:, ::1], float64[:, ::1], "
                      "float64[:, ::1], int64[::1], int64[::1], int64[::1], int64, int64, "
                      "bool[::1], bool, int64[::1], bool[::1])",
    "collapse_candidates": "(int64[::1], int64, int64, int64[:, ::1], int64[::1], int64[::1], "
                           "float64[:, ::1], float64[:, ::1], int8[::1], float64[::1], "
                           "float64[:, ::1], int8[::1], float64, float64, float64, uint8[::1])",
    "curvature_weights": "(int64[:, ::1], int64, int64[::1], float64[:, ::1], int64, float64, "
                         "float64)",
    "flip_sweep": "(int64[::1], int64, int64, int64[:, ::1], int64[::1], int64[::1], "
                  "float64[:, ::1], float64[:, ::1], int64[::1], int8[::1], float64[:, ::1], "
                  "bool[::1], uint8[::1], float64, float64, float64, int8[::1], int64, "
                  "int64[::1])",
    "folded_faces": "(int64[:, ::1], float64[:, ::1], float64[:, ::1], float64, int64, int64, "
                    "bool[::1])",
    "half_edges": "(int64[:, ::1], int64)",
    "normal_sums": "(int64[:, ::1], float64[:, ::1], int64, int64, float64[:, ::1])",
    "pin_nonmanifold": "(int64[:, ::1], int64, int64[::1], int64[::1], int64, int8[::1])",
    "radix_counts": "(uint64[::1], int64, int64, int64[:, ::1])",
    "radix_scatter": "(uint64[::1], int64[::1], int64, int64, int64, int64[::1], int64[::1])",
    "refresh_normals": "(int64[:, ::1], int64[::1], int64[::1], float64[:, ::1], "
                       "float64[:, ::1], uint8[::1], int64, int64)",
    "simple_polygon": "(float64[:, ::1],)",
    "split_closure": "(int64[:, ::1], int64[::1], float64[:, ::1], bool[::1], int64[::1], "
                     "int64, int64[::1], int64, int64, float64)",
    "split_list": "(int64[:, ::1], int64[::1], float64[:, ::1], bool[::1], int64[::1], int64, "
                  "int64, int64[::1], int64[::1], float64[::1], int64[::1], int64)",
    "split_marks": "(int64[::1], int64, int64, int64[:, ::1], int64[::1], float64[:, ::1], "
                   "float64[:, ::1], int64[::1], int32[::1], float64[::1], float64[:, ::1], "
                   "float64, float64, float64, float64, float64, int64, int64, bool[::1], "
                   "int64[::1], int64, int8[::1], uint8[::1])",
    "star": "(int64[::1], int64[:, ::1], int64[::1], int64[::1], bool[::1], int64)",
    "vertex_faces": "(int64[:, ::1], int64)",
    "vertex_normals": "(int64[:, ::1], int64, float64[:, ::1], int64)",
}

#: What a helper process compiles while the first compiles the rest: about half of the time
#: (the collapse kernel alone is a quarter of it).
HELPER_KERNELS = ("apply_collapses", "collapse_candidates", "cell_pair_hits", "folded_faces",
                  "simple_polygon", "vertex_faces")


def compile_kernels(names: tuple[str, ...] | list[str]) -> None:
    """Compile (or load from numba's cache) the kernels ``names`` for :data:`SIGNATURES`."""
    from numba.core.sigutils import normalize_signature

    for name in names:
        # As the argument types' tuple: numba keys its cache by the signature object given
        # (a string here would be a different key from the tuple a call looks up).
        args, _ = normalize_signature(SIGNATURES[name])
        globals()[name].compile(tuple(args))


def cache_is_cold() -> bool:
    """Whether numba's cache holds no compiled collapse kernel for this source (a first use, or
    the remesher changed): then compiling takes tens of seconds, worth a second process. False
    when it cannot tell (numba's cache layout is not public API)."""
    try:
        return not apply_collapses._cache._cache_file._load_index()
    except Exception:  # noqa: BLE001 - unknown numba internals: compile as before
        return False
