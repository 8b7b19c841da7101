"""Untangling the singular cores of a deformed mesh, where no finite mesh can follow ``f``.

Where a vortex or shell axis pierces a surface, the swirl ``θ = D(d - r) / d`` grows without
bound as the distance ``d`` to the axis goes to 0: the true surface ``f(S)`` winds infinitely
often around the pierce point. Refinement resolves it down to about one ``max_edge`` from the
axis; inside that, triangles of ``M'`` that join points at different distances from the axis
are wrapped around it and cross each other.

A rotation about the axis keeps the distance to the axis and the height along it, so near a
pierce point ``f(S)`` is still a graph over the plane across the axis. The points of ``M'``
there are on ``f(S)``; only their connectivity is wrong. So a tangled core is repaired by
keeping its boundary loop (where ``M'`` is orderly again) and triangulating the points inside
afresh: a Delaunay triangulation of their projection onto the plane of the loop's vector
area, lifted back to ``M'``. A triangulation that is positively oriented in one projection is
a graph over it, so the new core cannot cross itself. The vertices keep their rest points
(``deformed == f(rest)`` still holds); the rest mesh is scrambled inside the core, as ``f``
scrambles it.

Cores are found as clusters of folded triangles (normal against a corner's vertex normal)
that really do intersect each other; folds that do not (the crease of a weld's plane, a
shell's rim) are left alone. A core is replaced only when the new one is crack-free, within
``max_edge``, and free of intersections with the mesh around it.

Examples
--------
A grid on a paraboloid whose middle points were shuffled (so its middle triangles cross) is
ordered again:

>>> import numpy as np
>>> n = 9
>>> g = np.linspace(-1.0, 1.0, n)
>>> x, y = np.tile(g, n), np.repeat(g, n)
>>> pts = np.c_[x, y, 0.3 * (x**2 + y**2)]
>>> v = (np.arange(n - 1)[None, :] + n * np.arange(n - 1)[:, None]).ravel()
>>> faces = np.concatenate([np.c_[v, v + 1, v + n + 1], np.c_[v, v + n + 1, v + n]])
>>> middle = np.flatnonzero((abs(x) < 0.6) & (abs(y) < 0.6))
>>> pts[middle] = pts[np.roll(middle, 7)]
>>> bool(intersecting_faces(pts, faces).any())
True
>>> out = untangle(pts, faces, max_edge=0.6)
>>> out.cores, bool(intersecting_faces(pts, out.faces).any())
(1, False)
>>> bool((mu.face_normals(pts, out.faces)[:, 2] > 0).all())
True
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

# At import, not at the first tangle: importing scipy.spatial takes about half a second, which
# would delay a cancellation that much.
from scipy.spatial import Delaunay, QhullError, cKDTree

from marble_core import meshutil as mu
from marble_core import remesh_kernels as K
from marble_core.threads import in_two

__all__ = ["TooManyPairs", "Untangled", "folded_faces", "intersecting_faces", "untangle"]

ArrayF = NDArray[np.float64]
ArrayI = NDArray[np.int64]
Mask = NDArray[np.bool_]

#: A face is folded when its normal makes more than 120° with one of its corners' normals.
FOLD_COS = -0.5
#: Rings by which a core's region may grow before the core is given up (the bunny's vortex
#: and weld need 10 for one core; a region's rounds that stall stop early, so the clusters
#: given up cost about what they did at 8).
MAX_RINGS = 10
#: A region of more faces is not retriangulated (the 2D tests are quadratic in its size).
MAX_REGION_FACES = 20_000
#: Rings around a new core checked for intersections with it.
CHECK_RINGS = 3
#: Interior points of a new core are thinned to this spacing (times ``max_edge``).
SPACING = 0.45
#: At most this many faces of a retriangulated core too long for the flips that shorten them.
FLIP_LONG_SIDES = 64
# Rounds of a new core's Delaunay, each bringing back points where a face is too long.
_FILL_ROUNDS = 8
# Rounds in a row without fewer long faces after which they stop (the last resort follows).
_FILL_STALLED = 2
#: Grid cells per face, on average, at most (the grid coarsens beyond).
_CELLS_PER_FACE = 8
#: Candidate pairs generated and tested at a time.
_PAIR_BATCH = 25_000
#: The cores step's work bounds. Cores are local: around the clusters of a converged mesh there
#: are tens of thousands of faces and about 25 candidate pairs per face (1.0M pairs at most on
#: the demos). A mesh folded over a large part of it (refinement stopped at ``max_vertices``
#: under thousands of singular swirls: 4M faces, half of them folded, faces 30 times
#: ``max_edge``) is no core; its exact intersection test would take hours and gigabytes, so it
#: is left as it is and its clusters are reported as tangled.
MAX_CHECKED_FACES = 400_000
MAX_PAIRS = 100_000_000


class TooManyPairs(RuntimeError):
    """:func:`intersecting_faces` would test more candidate pairs than its ``max_pairs``."""


@dataclass(frozen=True)
class Untangled:
    """Result of :func:`untangle`.

    Attributes
    ----------
    faces : (F, 3) int64
        The new faces (vertices are not renumbered; some may be left unused).
    cores : int
        Cores replaced.
    failed : int
        Tangled clusters that no region around them could repair (left as they were); beyond
        the work bounds (:data:`MAX_CHECKED_FACES`, :data:`MAX_PAIRS`) every folded cluster,
        left unchecked.
    faces_replaced : int
        Faces removed from the input (the new cores have fewer).
    """

    faces: ArrayI
    cores: int = 0
    failed: int = 0
    faces_replaced: int = 0


#: Whether every cluster is first repaired against the faces as they are (on two threads),
#: before those whose surroundings an earlier core changed are repaired in turn (False: all
#: in turn; the same result).
AHEAD = True
# Faces per compiled call between two calls of ``check`` (about 10 ms each).
_FACE_CHUNK = 500_000


def folded_faces(points: ArrayF, faces: ArrayI, cos: float = FOLD_COS, *,
                 check: Callable[[], None] | None = None) -> Mask:
    """Faces whose normal turns from one of their corners' vertex normals beyond ``acos(cos)``
    (``check`` is called between chunks: at 4M faces this is 0.3 s)."""
    check = check or (lambda: None)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    p = np.ascontiguousarray(points, dtype=np.float64)
    vn = np.zeros_like(p)
    for lo in range(0, len(f), _FACE_CHUNK):
        K.normal_sums(f, p, lo, min(len(f), lo + _FACE_CHUNK), vn)
        check()
    for lo in range(0, len(vn), _FACE_CHUNK):
        part = vn[lo:lo + _FACE_CHUNK]
        ln = np.sqrt(part[:, 0] ** 2 + part[:, 1] ** 2 + part[:, 2] ** 2)
        np.divide(part, ln[:, None], out=part, where=ln[:, None] > 0.0)
        check()
    out = np.zeros(len(f), dtype=bool)
    for lo in range(0, len(f), _FACE_CHUNK):
        K.folded_faces(f, p, vn, float(cos), lo, min(len(f), lo + _FACE_CHUNK), out)
        check()
    return out


def _ragged_arange(count: ArrayI) -> ArrayI:
    """``concatenate([arange(c) for c in count])``."""
    return np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)


def intersecting_faces(points: ArrayF, faces: ArrayI,
                       check: Callable[[], None] | None = None, *, any_only: bool = False,
                       groups: ArrayI | None = None, max_pairs: int | None = None) -> Mask:
    """Faces crossing another face of ``faces`` that shares no vertex with them.

    ``check`` (optional) is called between the stages (a cancellation hook: it may raise).
    With ``any_only`` the search stops at the first crossing pair (only ``.any()`` of the
    result is then meaningful). With ``groups`` ((F,) ints, -1 for none) faces of two different
    groups are not tested against each other, and a face in a group only until some face of
    its group crosses: every group that crosses itself (or a face without group) has a marked
    face, not every crossing face is marked. The tangled core of a vortex is a pile of
    thousands of faces that all cross each other (all their pairs take minutes); it takes one.

    Candidates are the pairs of faces in a common cell of a uniform grid (cells the mean
    face extent) with overlapping bounding boxes, each tested exactly: an edge of one
    triangle through the other, both ways. With ``max_pairs``, :class:`TooManyPairs` is raised
    before testing when the cells hold more pairs (memory stays linear in the faces either way).
    """
    hit = np.zeros(len(faces), dtype=bool)
    if len(faces) < 2:
        return hit
    poll = check if check is not None else (lambda: None)
    tri = points[faces]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    cell = float(np.mean((hi - lo).max(axis=1)))
    if not cell > 0:
        cell = float((hi - lo).max()) or 1.0
    base = lo.min(axis=0)
    # Faces far larger than the mean (a few stretched ones) would each cover many cells: the
    # grid coarsens until the face-cell entries stay within a few per face (bounded memory).
    while True:
        c0 = np.floor((lo - base) / cell).astype(np.int64)
        c1 = np.floor((hi - base) / cell).astype(np.int64)
        span = c1 - c0 + 1
        per = span.prod(axis=1)
        if per.sum() <= _CELLS_PER_FACE * len(faces):
            break
        cell *= 2.0
        poll()
    poll()
    dims = c1.max(axis=0) + 1
    face = np.repeat(np.arange(len(faces)), per)
    k = _ragged_arange(per)
    sx, sy = span[face, 0], span[face, 1]
    cx = c0[face, 0] + k % sx
    cy = c0[face, 1] + (k // sx) % sy
    cz = c0[face, 2] + k // (sx * sy)
    key = (cz * dims[1] + cy) * dims[0] + cx
    poll()
    order = np.argsort(key, kind="stable")
    key, face = key[order], face[order]
    first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    size = np.diff(np.r_[first, key.size])
    # Crowded cells first: a pile of crossing faces is found (and, with groups, its group done)
    # before the rest is tested pair by pair.
    crowded = np.argsort(-size, kind="stable")
    first, size = first[crowded], size[crowded]
    # Every pair within each cell, tested by compiled code a batch of cells at a time (cancel
    # is polled between batches; crowded cells cost time, never memory).
    pairs = size * (size - 1) // 2
    total = int(pairs.sum())
    if max_pairs is not None and total > max_pairs:
        raise TooManyPairs(f"{total:,} candidate pairs among {len(faces):,} faces")
    # A batch ends where the running pair count passes a multiple of _PAIR_BATCH (one bound per
    # cell at most: an array of pairs.sum() // _PAIR_BATCH bounds asked for terabytes).
    batch = np.cumsum(pairs) // _PAIR_BATCH
    bounds = np.flatnonzero(batch[1:] != batch[:-1]) + 1
    tri = np.ascontiguousarray(tri)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    # Each face's plane once (normal and its two edge lengths), not once per pair it is in.
    u, v = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    planes = np.ascontiguousarray(np.column_stack([
        np.cross(u, v), np.linalg.norm(u, axis=1), np.linalg.norm(v, axis=1)]))
    if groups is None:
        group = np.full(len(faces), -1, np.int64)
    else:
        group = np.ascontiguousarray(groups, dtype=np.int64)
        if group.shape != (len(faces),):
            raise ValueError(f"groups must have shape ({len(faces)},), got {group.shape}")
    group_hit = np.zeros(int(group.max(initial=-1)) + 1, dtype=bool)
    poll()
    for lo_c, hi_c in zip(np.r_[0, bounds], np.r_[bounds, len(first)], strict=True):
        if hi_c <= lo_c:
            continue
        poll()
        if K.cell_pair_hits(tri, planes, faces, lo, hi, face, first, size, int(lo_c), int(hi_c),
                            hit, any_only, group, group_hit) and any_only:
            break
    return hit


def _crosses(points: ArrayF, faces: ArrayI, check: Callable[[], None]) -> bool | None:
    """Whether some face of ``faces`` crosses another; None beyond :data:`MAX_PAIRS`."""
    try:
        return bool(intersecting_faces(points, faces, check, any_only=True,
                                       max_pairs=MAX_PAIRS).any())
    except TooManyPairs:
        return None


def _clusters(label: ArrayI, vmask: Mask) -> int:
    """Number of clusters of the vertices in ``vmask`` (labelled by :func:`_components`)."""
    return int(mu.unique_ints(label[vmask]).size)


def _components(edges: ArrayI, n: int) -> ArrayI:
    """Connected-component label of each of ``n`` vertices (the smallest vertex id in it).

    Hooking and pointer jumping: every round links each edge's larger root under the smaller
    one and then flattens the trees, so it takes a few rounds, not a component's diameter.
    """
    label = np.arange(n, dtype=np.int64)
    u, v = edges[:, 0], edges[:, 1]
    while True:
        lu, lv = label[u], label[v]
        differ = lu != lv
        if not differ.any():
            return label
        np.minimum.at(label, np.maximum(lu, lv)[differ], np.minimum(lu, lv)[differ])
        while True:
            up = label[label]
            if np.array_equal(up, label):
                break
            label = up


def _grow(vmask: Mask, faces: ArrayI, rings: int) -> Mask:
    """``vmask`` grown by ``rings`` rings of faces."""
    out = vmask.copy()
    for _ in range(rings):
        touch = out[faces].any(axis=1)
        out[faces[touch].ravel()] = True
    return out


class _VertexFaces:
    """The faces around each vertex of a mesh (CSR), for growing rings locally."""

    def __init__(self, faces: ArrayI, n: int) -> None:
        self.faces = faces
        self.n = n
        self.face_of, self.start = K.vertex_faces(np.ascontiguousarray(faces, dtype=np.int64), n)

    def near(self, verts: ArrayI, rings: int) -> ArrayI:
        """Sorted ids of the faces touching ``verts`` grown by ``rings`` rings of faces: every
        face that :func:`_grow` of ``verts`` by up to ``rings`` rings reads. Each ring walks
        only the faces around the vertices the last ring added."""
        vseen = np.zeros(self.n, dtype=bool)
        fseen = np.zeros(len(self.faces), dtype=bool)
        vseen[verts] = True
        frontier = np.asarray(verts, dtype=np.int64)
        for ring in range(rings + 1):
            lo, hi = self.start[frontier], self.start[frontier + 1]
            count = hi - lo
            fs = self.face_of[np.repeat(lo, count) + _ragged_arange(count)]
            fs = fs[~fseen[fs]]
            fseen[fs] = True
            if ring == rings:
                break
            vs = self.faces[fs].ravel()
            vs = vs[~vseen[vs]]
            vseen[vs] = True
            frontier = mu.unique_ints(vs)
        return np.flatnonzero(fseen)


def _in_polygon(pts: ArrayF, poly: ArrayF) -> Mask:
    """Points strictly inside a simple 2D polygon (crossing number).

    Each side is tested only against the points in its band of y (found by sorting the points
    by y): a horizontal line meets a few sides, so the work is about the points times that
    few, not points times sides (a loop of hundreds of sides around thousands of points).
    """
    a, b = poly, np.roll(poly, -1, axis=0)
    inside = np.zeros(len(pts), dtype=bool)
    if not len(pts) or not len(poly):
        return inside
    order = np.argsort(pts[:, 1], kind="stable")
    ys = pts[order, 1]
    # A side straddles y where (a_y > y) != (b_y > y), i.e. min(a_y, b_y) <= y < max(...).
    lo = np.searchsorted(ys, np.minimum(a[:, 1], b[:, 1]), side="left")
    hi = np.searchsorted(ys, np.maximum(a[:, 1], b[:, 1]), side="left")
    count = np.maximum(hi - lo, 0)
    if not count.any():
        return inside
    side = np.repeat(np.arange(len(poly)), count)
    point = order[np.repeat(lo, count) + _ragged_arange(count)]
    y, ax, ay, bx, by = pts[point, 1], a[side, 0], a[side, 1], b[side, 0], b[side, 1]
    xc = ax + (y - ay) * (bx - ax) / (by - ay)
    crossings = np.bincount(point[pts[point, 0] < xc], minlength=len(pts))
    return (crossings % 2) == 1


def _near_any(pts: ArrayF, centres: ArrayF, radii: ArrayF) -> Mask:
    """Points closer than ``radii[j]`` to some ``centres[j]`` (a k-d tree finds the pairs
    within the largest radius, a little beyond it; the test itself is the exact one)."""
    near = np.zeros(len(pts), dtype=bool)
    if not len(pts) or not len(centres):
        return near
    pairs = cKDTree(centres).sparse_distance_matrix(
        cKDTree(pts), float(radii.max()) * (1 + 1e-9), output_type="ndarray")
    centre, point = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    near[point[np.linalg.norm(pts[point] - centres[centre], axis=1) < radii[centre]]] = True
    return near


def _orient(p: ArrayF, q: ArrayF, r: ArrayF) -> ArrayF:
    """Twice the signed areas of 2D triangles ``pqr`` (positive counter-clockwise)."""
    return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])


def _simple_polygon(poly: ArrayF) -> bool:
    """No two non-adjacent sides of a 2D polygon touch or cross."""
    if len(poly) < 3:
        return False
    return bool(K.simple_polygon(np.ascontiguousarray(poly, dtype=np.float64)))


def _thin(pts: ArrayF, fixed: ArrayF, spacing: float) -> NDArray[np.int64]:
    """Indices of ``pts`` no closer than ``spacing`` to each other or to ``fixed`` (greedy)."""
    if not len(pts):
        return np.empty(0, np.int64)
    alive = np.ones(len(pts), dtype=bool)
    if len(fixed):
        d, _ = cKDTree(fixed).query(pts, distance_upper_bound=spacing)
        alive &= ~np.isfinite(d)
    pairs = cKDTree(pts).query_pairs(spacing, output_type="ndarray")
    chosen = np.zeros(len(pts), dtype=bool)
    undecided = alive.copy()
    i, j = (pairs[:, 0], pairs[:, 1]) if len(pairs) else (np.empty(0, int), np.empty(0, int))
    rank = np.arange(len(pts))
    while undecided.any():
        # A point wins when no undecided neighbour ranks lower (Luby's rounds by index).
        low = np.full(len(pts), len(pts))
        live = undecided[i] & undecided[j]
        np.minimum.at(low, i[live], rank[j[live]])
        np.minimum.at(low, j[live], rank[i[live]])
        win = undecided & (rank < low)
        chosen |= win
        undecided &= ~win
        lose = np.zeros(len(pts), dtype=bool)
        lose[i[win[j]]] = True
        lose[j[win[i]]] = True
        undecided &= ~lose
    return np.flatnonzero(chosen)


def _flip_long_sides(tri: ArrayI, xy: ArrayF, pts: ArrayF, max_edge: float) -> ArrayI:
    """``tri`` (counter-clockwise in the plane ``xy``) with its inner sides longer than
    ``max_edge`` in space (``pts``) flipped where the two faces form a convex quad in the
    plane and the other diagonal is shorter in space. Only for a few such sides
    (:data:`FLIP_LONG_SIDES`; more need points, not flips), in a few sweeps."""
    tri = tri.copy()
    nxt = [1, 2, 0]
    n = np.int64(len(xy))
    for _ in range(4):
        p = pts[tri]
        lengths = np.linalg.norm(p - p[:, nxt], axis=2)
        long = np.flatnonzero(lengths.max(axis=1) > max_edge)
        if long.size == 0 or long.size > FLIP_LONG_SIDES:
            break
        # The face of each directed side, looked up by key (a scan of every face for each
        # side took 0.2 ms at 20k faces: up to 180 ms between two polls of cancel).
        keys = (tri * n + tri[:, nxt]).ravel()
        order = np.argsort(keys)
        keys = keys[order]
        changed = np.zeros(len(tri), dtype=bool)
        for f in long:
            if changed[f]:
                continue
            k = int(np.argmax(lengths[f]))
            a, b, c = tri[f, k], tri[f, (k + 1) % 3], tri[f, (k + 2) % 3]
            at = int(np.searchsorted(keys, b * n + a))
            if at == keys.size or keys[at] != b * n + a or changed[order[at] // 3]:
                continue  # a side of the loop, or a face flipped this sweep
            g = int(order[at] // 3)
            d = int(tri[g][(tri[g] != a) & (tri[g] != b)][0])
            if np.linalg.norm(pts[c] - pts[d]) >= lengths[f, k]:
                continue
            q = xy[[a, d, b, c]]
            if _orient(q[[0, 1]], q[[1, 2]], q[[3, 3]]).min() <= 0:
                continue  # not convex: the other diagonal leaves the quad
            tri[f], tri[g] = (a, d, c), (d, b, c)
            changed[f] = changed[g] = True
        if not changed.any():
            break
    return tri


def _retriangulate(points: ArrayF, faces: ArrayI, region: ArrayI, max_edge: float,
                   check: Callable[[], None] = lambda: None) -> ArrayI | None:
    """New faces for the disk ``faces[region]`` (same boundary loop), or None; ``check`` is
    polled between its Delaunay rounds (up to 20 ms each at 1,600 faces)."""
    sub = faces[region]
    loops = mu.boundary_loops(sub)
    if len(loops) != 1:
        return None
    loop = loops[0]
    used = mu.unique_ints(sub)
    if mu.euler_characteristic(len(points), sub) != 1 or len(mu.unique_ints(loop)) != len(loop):
        return None
    lp = points[loop]
    area = 0.5 * np.cross(lp, np.roll(lp, -1, axis=0)).sum(axis=0)
    norm = float(np.linalg.norm(area))
    if norm == 0.0:
        return None
    nrm = area / norm
    helper = np.eye(3)[int(np.argmin(np.abs(nrm)))]
    u = np.cross(nrm, helper)
    u /= np.linalg.norm(u)
    v = np.cross(nrm, u)
    basis = np.stack([u, v], axis=1)
    poly = lp @ basis
    if not _simple_polygon(poly):
        return None
    inner = np.setdiff1d(used, loop)
    ip = points[inner] @ basis
    inside = _in_polygon(ip, poly)
    # Keep the loop's sides Delaunay edges: no point in the disk on a side as diameter.
    a, b = poly, np.roll(poly, -1, axis=0)
    mid, rad = 0.5 * (a + b), 0.5 * np.linalg.norm(b - a, axis=1)
    enc = _near_any(ip, mid, 1.05 * rad)
    cand = np.flatnonzero(inside & ~enc)
    keep = cand[_thin(ip[cand], poly, SPACING * max_edge)]
    dropped = np.setdiff1d(cand, keep)
    # Crack-free: every side of the loop must be an edge, in the loop's direction.
    want = loop * np.int64(len(points)) + np.roll(loop, -1)
    fewest, stalled = math.inf, 0  # the fewest long faces of a round so far
    for attempt in range(_FILL_ROUNDS):
        check()
        ids = np.concatenate([loop, inner[keep]])
        xy = np.concatenate([poly, ip[keep]])
        try:
            tri = Delaunay(xy).simplices.astype(np.int64)
        except QhullError:
            return None
        t = xy[tri]
        ccw = _orient(t[:, 0], t[:, 1], t[:, 2])
        tri = np.where((ccw > 0)[:, None], tri, tri[:, ::-1])
        t = xy[tri]
        tri = tri[_in_polygon(t.mean(axis=1), poly)]
        new = ids[tri]
        have = (new[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2) * np.array([len(points), 1])).sum(1)
        if len(tri) != 2 * keep.size + len(loop) - 2 or not np.isin(want, have).all():
            return None
        p3 = points[new]
        lengths = np.linalg.norm(p3 - p3[:, [1, 2, 0]], axis=2)
        long = lengths.max(axis=1) > max_edge
        if not long.any():
            return new
        count = int(np.count_nonzero(long))
        fewest, stalled = (count, 0) if count < fewest else (fewest, stalled + 1)
        # Rounds that bring points back but leave no fewer long faces than before rarely get
        # anywhere later (the clusters the cores step gives up on spent most of its time there).
        if not dropped.size or attempt == _FILL_ROUNDS - 1 or stalled >= _FILL_STALLED:
            # Last: Delaunay in the plane may have picked the longer diagonal in space (a chord
            # between loop points, which no point brought back can cut: the loop's sides keep
            # them off); flip it where that shortens it (once: 20 ms at 700 faces).
            check()
            tri = _flip_long_sides(tri, xy, points[ids], max_edge)
            p3 = points[ids[tri]]
            if np.linalg.norm(p3 - p3[:, [1, 2, 0]], axis=2).max() <= max_edge:
                return ids[tri]
            return None
        # Fill the gaps: bring back the dropped point nearest to each long face's centroid.
        _, near = cKDTree(ip[dropped]).query(xy[tri[long]].mean(axis=1))
        back = mu.unique_ints(dropped[near])
        keep = np.union1d(keep, back)
        dropped = np.setdiff1d(dropped, back)
    return None


@dataclass(frozen=True)
class _Repair:
    """What :func:`_repair` made of one cluster: ``new`` faces for ``faces[local[region]]``
    (None: left as it was), and the counts it adds."""

    local: ArrayI
    region: ArrayI
    new: ArrayI | None
    cores: int = 0
    failed: int = 0
    replaced: int = 0


def _repair(points: ArrayF, faces: ArrayI, incidence: _VertexFaces, cluster: Mask,
            max_edge: float, check: Callable[[], None]) -> _Repair:
    """A new core for one folded cluster (``cluster``: its vertices) that crosses itself:
    the smallest disk around it, grown ring by ring, whose retriangulation crosses nothing
    around it. Reads only the faces within ``MAX_RINGS + CHECK_RINGS`` rings of it."""
    local = incidence.near(np.flatnonzero(cluster), MAX_RINGS + CHECK_RINGS)
    none = np.zeros(0, np.int64)
    lf = faces[local]
    region_v = _grow(cluster, lf, 1)
    near = np.flatnonzero(region_v[lf].any(axis=1))
    crosses = _crosses(points, lf[near], check)
    if crosses is None:  # over the bound: not repaired
        return _Repair(local, none, None, failed=1)
    if not crosses:
        return _Repair(local, none, None)  # a fold, not a tangle
    for rings in range(1, MAX_RINGS + 1):
        check()
        if rings > 1:
            region_v = _grow(region_v, lf, 1)
        region = np.flatnonzero(region_v[lf].all(axis=1))
        if region.size > MAX_REGION_FACES:
            break
        new = _retriangulate(points, lf, region, max_edge, check)
        check()
        if new is None:
            continue
        outside = np.ones(len(lf), dtype=bool)
        outside[region] = False
        candidate = np.concatenate([lf[outside], new])
        core_v = np.zeros(len(points), dtype=bool)
        core_v[new.ravel()] = True
        around = _grow(core_v, candidate, CHECK_RINGS)
        check()
        checked = np.flatnonzero(around[candidate].any(axis=1))
        if _crosses(points, candidate[checked], check) is not False:
            continue  # it crosses, or is not known not to: not taken
        return _Repair(local, region, new, cores=1, replaced=int(region.size))
    return _Repair(local, none, None, failed=1)


def untangle(points: ArrayF, faces: ArrayI, max_edge: float, *,
             seeds: Mask | None = None, check: Callable[[], None] | None = None) -> Untangled:
    """Replace the tangled cores of a mesh by graphs over their loops' planes.

    Parameters
    ----------
    points : (N, 3) float
        The deformed mesh's vertices (the rest points are not needed: no vertex moves).
    faces : (F, 3) int
        Consistently oriented, manifold triangles.
    max_edge : float
        No new edge is longer.
    seeds : (F,) bool, optional
        Faces to start from (default: :func:`folded_faces`). Only clusters that intersect
        themselves are repaired.
    check : callable, optional
        Called between steps (a cancellation hook: it may raise).

    Returns
    -------
    Untangled
        Where the clusters' surroundings hold more than :data:`MAX_CHECKED_FACES` faces or
        :data:`MAX_PAIRS` candidate pairs (no local core: a mesh folded over a large part of
        it), the faces as they were and every cluster counted in ``failed`` (one, when the
        folded faces alone are more than the bound); a cluster or a new core whose own test
        is over :data:`MAX_PAIRS` is not repaired.
    """
    faces = np.asarray(faces, dtype=np.int64)
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    check = check or (lambda: None)
    seeds = (folded_faces(points, faces, check=check) if seeds is None
             else np.asarray(seeds, dtype=bool))
    check()
    if not seeds.any():
        return Untangled(faces)
    if np.count_nonzero(seeds) > MAX_CHECKED_FACES:
        # Folded over much of the mesh: beyond the bound before its surroundings are grown
        # and its clusters labelled (seconds at millions of faces), reported as one tangle.
        return Untangled(faces, failed=1)
    vmask = np.zeros(n, dtype=bool)
    vmask[faces[seeds].ravel()] = True
    vmask = _grow(vmask, faces, 2)
    check()
    inner = faces[vmask[faces].all(axis=1)]
    label = _components(inner[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), n)
    check()
    # One intersection test over every cluster's surroundings: most folds (a weld's crease, a
    # shell's rim) cross nothing, and then no cluster needs its own.
    around = _grow(vmask, faces, 1)
    near_all = np.flatnonzero(around[faces].any(axis=1))
    check()
    # Grouped by cluster (a face whose vertices in clusters are all in one; the label is the
    # cluster's smallest vertex), so a tangled pile is known to cross at its first crossing.
    near_faces = faces[near_all]
    if len(near_faces) > MAX_CHECKED_FACES:
        return Untangled(faces, failed=_clusters(label, vmask))  # no core: see MAX_PAIRS
    vlabel = np.where(vmask, label, -1)[near_faces]
    top = vlabel.max(axis=1)
    low = np.where(vlabel >= 0, vlabel, n).min(axis=1)
    group = np.where((top >= 0) & (low == top), top, -1)
    crossing = np.zeros(n, dtype=bool)
    try:
        hit = intersecting_faces(points, near_faces, check, groups=group, max_pairs=MAX_PAIRS)
    except TooManyPairs:
        return Untangled(faces, failed=_clusters(label, vmask))
    crossing[near_faces[hit].ravel()] = True
    # Each cluster's rings run on the faces it can reach (every test below grows at most
    # MAX_RINGS + CHECK_RINGS rings from it), not on the whole mesh: on a scene of 240k faces
    # with a few dozen folded clusters, whole-mesh rings took seconds.
    comps = mu.unique_ints(label[vmask & _grow(crossing, faces, 1)])
    if not comps.size:
        return Untangled(faces)
    # Every cluster is first repaired against the faces as they are, half of them on a helper
    # thread. A repair reads only the faces it can reach, so one whose reach holds no face an
    # earlier core replaced is the repair the cluster gets after those cores, face for face;
    # from the first that does on, the clusters are repaired in turn (the same result as
    # repairing every cluster in turn, whatever the threads' timing).
    incidence = _VertexFaces(faces, n)

    def repairs(which: ArrayI) -> Callable[[Callable[[], None]], list[_Repair]]:
        return lambda poll: [_repair(points, faces, incidence, vmask & (label == c), max_edge,
                                     poll) for c in which]

    ahead = comps if AHEAD else comps[:0]
    here, there = in_two(repairs(ahead[0::2]), repairs(ahead[1::2]), check,
                         threaded=ahead.size > 1)
    first: list[_Repair] = [None] * ahead.size  # type: ignore[list-item]
    first[0::2], first[1::2] = here, there
    cores = failed = replaced = 0
    gone = np.zeros(len(faces), dtype=bool)  # faces replaced so far
    news = []
    k = 0
    while k < ahead.size and not gone[first[k].local].any():
        fix = first[k]
        cores, failed, replaced = cores + fix.cores, failed + fix.failed, replaced + fix.replaced
        if fix.new is not None:
            gone[fix.local[fix.region]] = True
            news.append(fix.new)
        k += 1
    faces = np.concatenate([faces[~gone], *news]) if news else faces
    for comp in comps[k:]:
        check()
        fix = _repair(points, faces, _VertexFaces(faces, n), vmask & (label == comp), max_edge,
                      check)
        cores, failed, replaced = cores + fix.cores, failed + fix.failed, replaced + fix.replaced
        if fix.new is not None:
            keep = np.ones(len(faces), dtype=bool)
            keep[fix.local[fix.region]] = False
            faces = np.concatenate([faces[keep], fix.new])
    return Untangled(faces, cores=cores, failed=failed, faces_replaced=replaced)
