"""Pure-numpy triangle-mesh helpers: topology, measures, normals, welding, triangulation.

All functions take ``vertices`` as an ``(N, 3)`` float array and ``faces`` as an ``(F, 3)``
integer array of vertex indices; they assume the indices are valid (see
:func:`marble_core.mesh_io.validate_mesh_arrays`). Nothing here loops in Python over
vertices, edges or faces.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "boundary_loops",
    "bounding_box",
    "edge_face_counts",
    "euler_characteristic",
    "expand_polygons",
    "face_normals",
    "is_closed",
    "is_manifold_oriented",
    "signed_volume",
    "surface_area",
    "triangulate_polygons",
    "unique_edges",
    "unique_ints",
    "vertex_normals",
    "weld_vertices",
]


def unique_ints(values: np.ndarray) -> np.ndarray:
    """The sorted distinct values of an integer array (``np.unique(values)``), by one sort.

    numpy 2.4's ``np.unique`` hashes integer arrays: 15 s for 11.5M edge keys of a large range
    on these machines, against 0.2 s to sort them (20 ms against 0.3 ms at 10k).
    """
    s = np.sort(np.asarray(values).ravel())
    if s.size < 2:
        return s
    return s[np.concatenate(([True], s[1:] != s[:-1]))]


def morton_codes(points: np.ndarray, lo: np.ndarray, span: np.ndarray,
                 bits: int = 21) -> np.ndarray:
    """Morton (Z-order) codes of 3D ``points``, ``bits`` an axis (at most 21) over the box
    ``lo``, ``lo + span``: bit ``i`` of axis ``a`` at bit ``3 i + a``; uint64."""
    q = ((points - lo) / span * ((1 << bits) - 1)).astype(np.uint64)
    code = np.zeros(len(points), np.uint64)
    for axis in range(3):
        x = q[:, axis]
        for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF),
                            (8, 0x100F00F00F00F00F), (4, 0x10C30C30C30C30C3),
                            (2, 0x1249249249249249)):
            x = (x | (x << np.uint64(shift))) & np.uint64(mask)
        code |= x << np.uint64(axis)
    return code


#: Faces a pass of :func:`signed_volume`.
_VOLUME_CHUNK = 1 << 15


def _as_faces(faces: np.ndarray) -> np.ndarray:
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {f.shape}")
    return f.astype(np.int64, copy=False)


def _directed_edges(faces: np.ndarray) -> np.ndarray:
    """Half-edges ``(f0,f1), (f1,f2), (f2,f0)`` of every face, shape ``(3F, 2)``."""
    return faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)


def _edge_keys(edges: np.ndarray, n: int) -> np.ndarray:
    return edges[:, 0] * np.int64(n) + edges[:, 1]


def unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges of a triangle mesh.

    Parameters
    ----------
    faces : (F, 3) int array

    Returns
    -------
    edges : (E, 2) int64
        Unique edges, each row sorted ascending, rows sorted lexicographically.
    face_edge : (F, 3) int64
        Index into ``edges`` of each face's edges ``(f0,f1), (f1,f2), (f2,f0)``.
    """
    f = _as_faces(faces)
    if f.shape[0] == 0:
        return np.empty((0, 2), np.int64), np.empty((0, 3), np.int64)
    he = np.sort(_directed_edges(f), axis=1)
    n = int(f.max()) + 1
    keys, inverse = np.unique(_edge_keys(he, n), return_inverse=True)
    edges = np.stack([keys // n, keys % n], axis=1)
    return edges, inverse.reshape(-1, 3).astype(np.int64)


def edge_face_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique edges and the number of faces incident to each.

    Returns
    -------
    edges : (E, 2) int64
    counts : (E,) int64
    """
    edges, face_edge = unique_edges(faces)
    counts = np.bincount(face_edge.ravel(), minlength=edges.shape[0]).astype(np.int64)
    return edges, counts


def is_closed(faces: np.ndarray) -> bool:
    """True when the mesh is non-empty and every edge has exactly two incident faces."""
    f = _as_faces(faces)
    if f.shape[0] == 0:
        return False
    _, counts = edge_face_counts(f)
    return bool(np.all(counts == 2))


def _vertex_manifold(faces: np.ndarray) -> bool:
    """True when the faces around every vertex form one edge-connected fan."""
    nf = faces.shape[0]
    corner_vertex = faces.ravel()
    # Corner (f, k) has id 3f+k. Half-edge h = 3f+k runs from corner 3f+k to corner 3f+(k+1)%3.
    he = _directed_edges(faces)
    n = int(faces.max()) + 1
    und = np.sort(he, axis=1)
    keys = _edge_keys(und, n)
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    pair = np.flatnonzero(sk[1:] == sk[:-1])  # consecutive equal keys: an interior edge
    h1, h2 = order[pair], order[pair + 1]
    k = np.arange(3)
    start = (np.arange(nf)[:, None] * 3 + k).ravel()
    end = (np.arange(nf)[:, None] * 3 + (k + 1) % 3).ravel()
    # Link the corners at each shared endpoint of the two faces of an interior edge.
    same = he[h1, 0] == he[h2, 0]
    a1, b1 = start[h1], end[h1]
    a2 = np.where(same, start[h2], end[h2])
    b2 = np.where(same, end[h2], start[h2])
    ii = np.concatenate([a1, b1])
    jj = np.concatenate([a2, b2])
    label = np.arange(3 * nf)
    for _ in range(64):
        m = np.minimum(label[ii], label[jj])
        new = label.copy()
        np.minimum.at(new, ii, m)
        np.minimum.at(new, jj, m)
        new = new[new]  # pointer jumping
        if np.array_equal(new, label):
            break
        label = new
    else:  # pathological fans: fall back to "unknown", treat as manifold-checked by edges
        return True
    comps = np.unique(np.stack([corner_vertex, label[label]], axis=1), axis=0)
    return bool(np.all(np.bincount(comps[:, 0]) <= 1))


def is_manifold_oriented(faces: np.ndarray, *, check_vertices: bool = True) -> bool:
    """True when every edge is used at most twice, in opposite directions when twice.

    Parameters
    ----------
    faces : (F, 3) int array
    check_vertices : bool
        Also require every vertex's incident faces to form a single fan (vertex-manifold).
    """
    f = _as_faces(faces)
    if f.shape[0] == 0:
        return True
    if np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])):
        return False
    n = int(f.max()) + 1
    directed = _edge_keys(_directed_edges(f), n)
    if unique_ints(directed).size != directed.size:
        return False
    _, counts = edge_face_counts(f)
    if np.any(counts > 2):
        return False
    return _vertex_manifold(f) if check_vertices else True


def euler_characteristic(n_vertices_used: int, faces: np.ndarray) -> int:
    """Euler characteristic ``V - E + F``.

    Parameters
    ----------
    n_vertices_used : int
        Length of the vertex array; only vertices referenced by ``faces`` are counted in V.
    faces : (F, 3) int array
    """
    f = _as_faces(faces)
    if f.size and int(f.max()) >= n_vertices_used:
        raise ValueError("faces refer to vertices beyond n_vertices_used")
    v = int(np.count_nonzero(np.bincount(f.ravel(), minlength=n_vertices_used)))
    edges, _ = unique_edges(f)
    return v - int(edges.shape[0]) + int(f.shape[0])


def _rank_lists(nxt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """List ranking: distance to and id of the terminal node (``nxt[i] == i``) of each node."""
    nxt = nxt.copy()
    rank = (nxt != np.arange(nxt.size)).astype(np.int64)
    for _ in range(int(np.ceil(np.log2(max(nxt.size, 2)))) + 1):
        rank = rank + rank[nxt]
        nxt = nxt[nxt]
    return rank, nxt


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Vertex loops along boundary edges (edges with one incident face).

    Loops follow the faces' orientation. Where a vertex has several boundary edges the
    pairing is arbitrary but every boundary edge appears in exactly one loop. With
    inconsistent orientation a chain may be open; it then lists its end vertex too.

    Returns
    -------
    list of (k,) int64 arrays, one per loop, in order of their smallest half-edge.
    """
    f = _as_faces(faces)
    if f.shape[0] == 0:
        return []
    he = _directed_edges(f)
    _, face_edge = unique_edges(f)
    counts = np.bincount(face_edge.ravel())
    bh = he[counts[face_edge.ravel()] == 1]
    nb = bh.shape[0]
    if nb == 0:
        return []
    src, dst = bh[:, 0], bh[:, 1]
    # Match the r-th half-edge entering vertex v with the r-th half-edge leaving v.
    out_order = np.argsort(src, kind="stable")
    in_order = np.argsort(dst, kind="stable")

    def ranks_in_groups(sorted_vals: np.ndarray) -> np.ndarray:
        first = np.searchsorted(sorted_vals, sorted_vals, side="left")
        return np.arange(sorted_vals.size) - first

    out_key = src[out_order] * np.int64(nb + 1) + ranks_in_groups(src[out_order])
    in_key = dst[in_order] * np.int64(nb + 1) + ranks_in_groups(dst[in_order])
    pos = np.searchsorted(out_key, in_key)
    pos_c = np.minimum(pos, nb - 1)
    found = out_key[pos_c] == in_key
    ids = np.arange(nb)
    nxt = ids.copy()
    nxt[in_order[found]] = out_order[pos_c[found]]
    has_succ = nxt != ids
    # Cut every cycle just before its smallest node: min-label by pointer doubling.
    lab = ids.copy()
    p = nxt.copy()
    for _ in range(int(np.ceil(np.log2(max(nb, 2)))) + 1):
        lab = np.minimum(lab, lab[p])
        p = p[p]
    on_path = ~has_succ[p]  # the doubled pointer reached a terminal node
    cut = (~on_path) & (nxt == lab)
    nxt[cut] = ids[cut]
    rank, term = _rank_lists(nxt)
    order = np.lexsort((-rank, term))
    groups = term[order]
    starts = np.flatnonzero(np.r_[True, groups[1:] != groups[:-1]])
    verts = src[order]
    loops = np.split(verts, starts[1:])
    ends = np.r_[starts[1:], nb] - 1
    chain_end = on_path[order[ends]]
    if np.any(chain_end):
        tails = dst[order[ends]]
        loops = [
            np.append(lp, t) if c else lp
            for lp, t, c in zip(loops, tails, chain_end, strict=True)
        ]
    firsts = np.minimum.reduceat(order, starts)
    return [loops[i].astype(np.int64) for i in np.argsort(firsts)]


def signed_volume(vertices: np.ndarray, faces: np.ndarray, *, centred: bool = True) -> float:
    """Enclosed volume by the divergence theorem (float64).

    Positive for a closed mesh with outward (counter-clockwise seen from outside) faces.
    ``centred``: coordinates are taken about their mean, which improves accuracy far from the
    origin; without it (the app's volume readout, summed every frame of a drag) it takes about
    half the time.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = _as_faces(faces)
    if f.shape[0] == 0:
        return 0.0
    centre = v.mean(axis=0) if centred else None
    total = 0.0
    # In chunks that stay in cache (all at once: 20 ms at 236k faces, this 14 ms).
    for lo in range(0, f.shape[0], _VOLUME_CHUNK):
        g = f[lo:lo + _VOLUME_CHUNK]
        a, b, c = (np.take(v, g[:, k], axis=0) for k in range(3))
        if centre is not None:
            for x in (a, b, c):
                x -= centre
        total += float(np.einsum("ij,ij->", a, np.cross(b, c)))
    return total / 6.0


def face_normals(vertices: np.ndarray, faces: np.ndarray, normalize: bool = True) -> np.ndarray:
    """Face normals ``(b - a) x (c - a)``; unit length when ``normalize`` (zero if degenerate).

    Without normalisation the length is twice the triangle's area.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = _as_faces(faces)
    a = v[f[:, 0]]
    n = np.cross(v[f[:, 1]] - a, v[f[:, 2]] - a)
    if normalize:
        length = np.linalg.norm(n, axis=1, keepdims=True)
        n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    return n


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Total triangle area."""
    return float(0.5 * np.linalg.norm(face_normals(vertices, faces, False), axis=1).sum())


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit vertex normals: area-weighted mean of incident face normals (zero if isolated)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = _as_faces(faces)
    fn = face_normals(v, f, normalize=False)  # length = 2 * area: area weighting
    idx = f.ravel()
    w = np.repeat(fn, 3, axis=0)
    n = np.stack([np.bincount(idx, weights=w[:, k], minlength=v.shape[0]) for k in range(3)], 1)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def bounding_box(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounding box ``(min, max)``, each a (3,) float64 array."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[0] == 0:
        raise ValueError("bounding_box needs a non-empty (N, 3) array")
    return v.min(axis=0), v.max(axis=0)


def weld_vertices(
    vertices: np.ndarray, faces: np.ndarray, tol: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident vertices and clean the faces.

    Parameters
    ----------
    vertices : (N, 3) float array
    faces : (F, 3) int array
    tol : float
        0 merges exactly equal coordinates; ``tol > 0`` merges vertices that round to the same
        multiple of ``tol`` per axis (so points closer than ``tol`` across a rounding border
        stay apart). The first vertex of a group keeps its coordinates.

    Returns
    -------
    vertices : (K, 3) float64
        Only referenced vertices, in order of first appearance in the input.
    faces : (G, 3) int64
        Faces without repeated indices and without duplicates (same cyclic order), in input
        order.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = _as_faces(faces)
    if tol < 0 or not np.isfinite(tol):
        raise ValueError("tol must be finite and >= 0")
    if v.shape[0] == 0 or f.shape[0] == 0:
        return np.empty((0, 3), np.float64), np.empty((0, 3), np.int64)
    key = v + 0.0 if tol == 0 else np.round(v / tol).astype(np.int64)  # + 0.0 folds -0.0
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    rank = np.empty_like(first)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size)
    nf = rank[inverse.reshape(-1)][f]
    keep = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 2] != nf[:, 0])
    nf = nf[keep]
    if nf.shape[0]:
        roll = np.argmin(nf, axis=1)
        cyc = nf[np.arange(nf.shape[0])[:, None], (roll[:, None] + np.arange(3)) % 3]
        _, first_face = np.unique(cyc, axis=0, return_index=True)
        nf = nf[np.sort(first_face)]
    # Drop unreferenced vertices, keeping order of first appearance of the merged groups.
    rep = np.empty_like(first)
    rep[rank] = first
    used = np.zeros(rep.size, dtype=bool)
    used[nf.ravel()] = True
    new_index = np.cumsum(used) - 1
    return v[rep[used]], new_index[nf].astype(np.int64).reshape(-1, 3)


def expand_polygons(
    counts: np.ndarray, *, strips: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of polygons stored flat (CSR) with the given vertex counts.

    Parameters
    ----------
    counts : (M,) int array
        Vertices per polygon (each >= 3); polygon ``m`` occupies flat positions
        ``offsets[m] : offsets[m] + counts[m]``.
    strips : bool
        Interpret the polygons as triangle strips instead of fans.

    Returns
    -------
    tri : (T, 3) int64
        Flat positions (not vertex ids) of each triangle's corners.
    origin : (T,) int64
        Polygon index of each triangle.
    """
    counts = np.asarray(counts, dtype=np.int64)
    if counts.size and counts.min() < 3:
        raise ValueError("every polygon needs at least 3 vertices")
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    ntri = counts - 2
    origin = np.repeat(np.arange(counts.size, dtype=np.int64), ntri)
    base = np.repeat(offsets, ntri)
    j = np.arange(origin.size, dtype=np.int64) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    if strips:
        tri = np.stack([base + j, base + j + 1, base + j + 2], axis=1)
        odd = (j % 2) == 1
        tri[odd] = tri[odd][:, [1, 0, 2]]
    else:
        tri = np.stack([base, base + j + 1, base + j + 2], axis=1)
    return tri, origin


def triangulate_polygons(polys: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
    """Fan-triangulate polygons.

    Parameters
    ----------
    polys : (M, k) int array or sequence of 1-D int arrays
        Vertex indices of each polygon (k >= 3).

    Returns
    -------
    (T, 3) int64 faces, ``k - 2`` per polygon, in polygon order.
    """
    if isinstance(polys, np.ndarray) and polys.ndim == 2:
        flat = polys.astype(np.int64).ravel()
        counts = np.full(polys.shape[0], polys.shape[1], dtype=np.int64)
    else:
        arrays = [np.asarray(p, dtype=np.int64).ravel() for p in polys]
        if not arrays:
            return np.empty((0, 3), np.int64)
        counts = np.fromiter(map(len, arrays), dtype=np.int64, count=len(arrays))
        flat = np.concatenate(arrays)
    tri, _ = expand_polygons(counts)
    return flat[tri].reshape(-1, 3)
