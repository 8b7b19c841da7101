"""Tessellations of the analytic primitives, plus exact projections and inside tests.

Every tessellation takes a target edge length ``max_edge`` (the remesher's d_max) and returns
``(vertices, faces)``: float64 ``(N, 3)`` and int64 ``(M, 3)``. The meshes are closed,
edge-manifold, consistently oriented with outward normals (positive signed volume), have no
duplicate vertices and no degenerate faces, and no edge is longer than ``max_edge``. Vertices
lie exactly (to rounding) on the analytic surface, so refinement can keep placing new points
on it with the ``project_*`` functions.

Local frames for an ``axis`` follow the wave tool's convention (tools.md): with ``w`` the
normalised axis and ``e`` the world axis least aligned with it (first of x, y, z on ties),
``u = normalise(w × e)`` and ``v = w × u``, so ``(u, v, w)`` is right-handed.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MAX_FACES",
    "axis_frame",
    "box",
    "cylinder",
    "icosphere",
    "inside_box",
    "inside_cylinder",
    "inside_sphere",
    "inside_torus",
    "project_cylinder_side",
    "project_sphere",
    "project_torus",
    "torus",
]

Mesh = tuple[NDArray[np.float64], NDArray[np.int64]]

#: Largest face count a tessellation may produce; larger requests raise ``ValueError``.
MAX_FACES = 5_000_000

_TWO_PI = 2.0 * math.pi
_SQRT3_2 = math.sqrt(3.0) / 2.0


# --------------------------------------------------------------------------- validation


def _vec3(x: ArrayLike, name: str) -> NDArray[np.float64]:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite 3-vector, got {x!r}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite 3-vector, got {x!r}")
    return a


def _positive(x: float, name: str) -> float:
    if isinstance(x, bool):
        raise ValueError(f"{name} must be a positive finite number, got {x!r}")
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive finite number, got {x!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {x!r}")
    return v


def _points(points: ArrayLike) -> NDArray[np.float64]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 0 or p.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., 3), got {p.shape}")
    return p


def _check_faces(n_faces: float, what: str) -> None:
    if n_faces > MAX_FACES:
        raise ValueError(
            f"{what} at this max_edge would need about {int(n_faces):,} faces "
            f"(limit {MAX_FACES:,}); increase max_edge"
        )


def axis_frame(axis: ArrayLike) -> tuple[NDArray[np.float64], ...]:
    """Right-handed orthonormal frame ``(u, v, w)`` with ``w`` along ``axis``.

    Parameters
    ----------
    axis : array_like, shape (3,)
        Any nonzero finite vector.

    Returns
    -------
    u, v, w : ndarray, shape (3,)
        ``w = axis/|axis|``, ``u = normalise(w × e)`` with ``e`` the world axis least aligned
        with ``w`` (first of x, y, z on ties), ``v = w × u``.
    """
    a = _vec3(axis, "axis")
    norm = float(np.linalg.norm(a))
    if not norm > 0.0:
        raise ValueError(f"axis must be a nonzero 3-vector, got {axis!r}")
    w = a / norm
    e = np.zeros(3)
    e[int(np.argmin(np.abs(w)))] = 1.0
    u = np.cross(w, e)
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    return u, v, w


def _max_edge_length(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> float:
    p = vertices[faces]
    d = p - np.roll(p, -1, axis=1)
    return float(np.sqrt(np.max(np.einsum("fij,fij->fi", d, d))))


# --------------------------------------------------------------------------- ring zipper


def _ring_angles(count: int, offset: float) -> NDArray[np.float64]:
    return _TWO_PI * (np.arange(count) + offset) / count


def _zip_rings(
    ia: NDArray[np.int64],
    ta: NDArray[np.float64],
    ib: NDArray[np.int64],
    tb: NDArray[np.float64],
    flip: bool,
) -> NDArray[np.int64]:
    """Triangulate the band between two closed vertex rings (a merge of their edge lists).

    ``ia``/``ib`` are the ring vertex indices in increasing angle ``ta``/``tb`` (radians,
    one turn). Ring edges are merged by midpoint angle; each edge becomes one triangle whose
    apex is the other ring's current vertex, so any merge order gives a valid closed band of
    ``len(ia) + len(ib)`` triangles. Without ``flip`` the triangles are oriented so that the
    normal is ``(d × t)`` with ``t`` the ring direction and ``d`` pointing from ring a to b.
    """
    na, nb = len(ia), len(ib)
    ma = (ta + 0.5 * np.diff(ta, append=ta[0] + _TWO_PI)) % _TWO_PI
    mb = (tb + 0.5 * np.diff(tb, append=tb[0] + _TWO_PI)) % _TWO_PI
    keys = np.concatenate([ma, mb])
    is_b = np.concatenate([np.zeros(na, dtype=bool), np.ones(nb, dtype=bool)])
    edge = np.concatenate([np.arange(na), np.arange(nb)])
    order = np.lexsort((is_b, keys))
    is_b, edge = is_b[order], edge[order]
    ia0, ib0 = edge[~is_b][0], edge[is_b][0]
    cnt_b = np.cumsum(is_b) - is_b
    cnt_a = np.cumsum(~is_b) - ~is_b
    a = (ia0 + cnt_a) % na
    b = (ib0 + cnt_b) % nb
    t0 = np.where(is_b, ib[b], ia[(a + 1) % na])
    t1 = np.where(is_b, ib[(b + 1) % nb], ia[a])
    t2 = np.where(is_b, ia[a], ib[b])
    faces = np.stack([t0, t2, t1] if flip else [t0, t1, t2], axis=1)
    return faces.astype(np.int64)


def _shrink(scale: float, longest: float, max_edge: float) -> float:
    return scale * min(0.98, max(0.5, max_edge / longest))


# --------------------------------------------------------------------------- sphere

_PHI = (1.0 + math.sqrt(5.0)) / 2.0
_ICO_VERTS = np.array(
    [
        [-1, _PHI, 0], [1, _PHI, 0], [-1, -_PHI, 0], [1, -_PHI, 0],
        [0, -1, _PHI], [0, 1, _PHI], [0, -1, -_PHI], [0, 1, -_PHI],
        [_PHI, 0, -1], [_PHI, 0, 1], [-_PHI, 0, -1], [-_PHI, 0, 1],
    ],
    dtype=np.float64,
)  # fmt: skip
_ICO_VERTS /= np.linalg.norm(_ICO_VERTS, axis=1, keepdims=True)
_ICO_FACES = np.array(
    [
        [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
        [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
        [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
        [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
    ],
    dtype=np.int64,
)  # fmt: skip


def _tri_grid(n: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Barycentric lattice ``(i, j)``, ``i + j <= n``, and its n² triangles (local indices)."""
    i, j = np.triu_indices(n + 1)
    i, j = j - i, i  # all pairs with i + j <= n, j-major
    ij = np.stack([i, j], axis=1)
    index = np.full((n + 1, n + 1), -1, dtype=np.int64)
    index[i, j] = np.arange(len(i))
    ui, uj = np.nonzero(np.add.outer(np.arange(n), np.arange(n)) <= n - 1)
    up = np.stack([index[ui, uj], index[ui + 1, uj], index[ui, uj + 1]], axis=1)
    di, dj = np.nonzero(np.add.outer(np.arange(n), np.arange(n)) <= n - 2)
    down = np.stack([index[di + 1, dj], index[di + 1, dj + 1], index[di, dj + 1]], axis=1)
    return ij.astype(np.int64), np.concatenate([up, down]).astype(np.int64)


def _unit_face_points(
    n: int, corners: NDArray[np.float64], ij: NDArray[np.int64]
) -> NDArray[np.float64]:
    w = np.stack([n - ij[:, 0] - ij[:, 1], ij[:, 0], ij[:, 1]], axis=1) / n
    p = w @ corners
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def ico_unit_max_edge(n: int) -> float:
    """Longest edge of the unit icosphere of frequency ``n`` (its tessellations are scaled)."""
    ij, tri = _tri_grid(n)
    p = _unit_face_points(n, _ICO_VERTS[_ICO_FACES[0]], ij)
    return _max_edge_length(p, tri)


def _ico_frequency(ratio: float) -> int:
    """Smallest frequency whose longest unit-sphere edge is <= ``ratio``."""
    c_inf = 64 * ico_unit_max_edge(64)  # n * (longest edge) converges quickly
    n_est = max(1, math.ceil(c_inf / ratio))
    _check_faces(20.0 * max(1, n_est - 2) ** 2, "icosphere")  # early, before any big work
    n = n_est
    while n > 1 and ico_unit_max_edge(n - 1) <= ratio:
        n -= 1
    while ico_unit_max_edge(n) > ratio:
        n += 1
    return n


def icosphere(center: ArrayLike, radius: float, max_edge: float) -> Mesh:
    """Geodesic sphere: class-I frequency-n subdivision of the icosahedron.

    Each icosahedron face is split into n² triangles on its barycentric lattice and every
    vertex is projected radially onto the sphere; n is the smallest frequency whose longest
    edge is at most ``max_edge``. Lattice points shared between faces are welded through an
    integer key of their (corner, weight) pairs.

    Parameters
    ----------
    center : array_like, shape (3,)
    radius, max_edge : float
        Positive and finite.

    Returns
    -------
    vertices : ndarray, float64 (10 n² + 2, 3)
    faces : ndarray, int64 (20 n², 3)
        Outward oriented.
    """
    c = _vec3(center, "center")
    r = _positive(radius, "radius")
    h = _positive(max_edge, "max_edge")
    n = _ico_frequency(h / r)
    _check_faces(20.0 * n * n, "icosphere")
    ij, tri = _tri_grid(n)
    k = len(ij)
    wts = np.stack([n - ij[:, 0] - ij[:, 1], ij[:, 0], ij[:, 1]], axis=1)  # (k, 3)
    corner = np.broadcast_to(_ICO_FACES[:, None, :], (20, k, 3)).reshape(-1, 3)
    wts = np.broadcast_to(wts[None], (20, k, 3)).reshape(-1, 3)
    # Canonical key: (corner, weight) pairs, zero weights replaced by a sentinel, sorted.
    pair = np.where(wts > 0, corner * (n + 1) + wts, 12 * (n + 1))
    pair = np.sort(pair, axis=1).astype(np.int64)
    base = 13 * (n + 1)
    keys = (pair[:, 0] * base + pair[:, 1]) * base + pair[:, 2]
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    flat = np.einsum("pk,pkd->pd", wts[first].astype(np.float64), _ICO_VERTS[corner[first]])
    unit = flat / np.linalg.norm(flat, axis=1, keepdims=True)
    vertices = c + r * unit
    faces = (tri[None, :, :] + k * np.arange(20)[:, None, None]).reshape(-1, 3)
    faces = inverse.reshape(-1)[faces].astype(np.int64)
    return vertices, faces


# --------------------------------------------------------------------------- torus


def _torus_mesh(
    c: NDArray[np.float64],
    u: NDArray[np.float64],
    v: NDArray[np.float64],
    w: NDArray[np.float64],
    major: float,
    minor: float,
    s: float,
) -> Mesh:
    nv = max(4, math.ceil(_TWO_PI * minor / (_SQRT3_2 * s)))
    nv += nv % 2  # even, so the half-step stagger closes up
    s = min(s, _TWO_PI * minor / nv / _SQRT3_2)  # thin tubes: keep triangles equilateral
    phi = _TWO_PI * np.arange(nv) / nv
    rho = major + minor * np.cos(phi)
    counts = np.maximum(3, np.ceil(_TWO_PI * rho / s)).astype(np.int64)
    offsets = 0.5 * (np.arange(nv) % 2)
    start = np.concatenate([[0], np.cumsum(counts)])
    ring = np.repeat(np.arange(nv), counts)
    local = np.arange(start[-1]) - start[ring]
    theta = _TWO_PI * (local + offsets[ring]) / counts[ring]
    radial = np.cos(theta)[:, None] * u + np.sin(theta)[:, None] * v
    vertices = c + rho[ring, None] * radial + (minor * np.sin(phi))[ring, None] * w
    bands = []
    for k in range(nv):
        k1 = (k + 1) % nv
        ia = np.arange(start[k], start[k + 1])
        ib = np.arange(start[k1], start[k1 + 1])
        bands.append(_zip_rings(ia, theta[ia], ib, theta[ib], flip=True))
    return vertices, np.concatenate(bands)


def torus(
    center: ArrayLike,
    axis: ArrayLike,
    major_radius: float,
    minor_radius: float,
    max_edge: float,
) -> Mesh:
    """Ring-of-rings torus with near-equilateral triangles.

    The tube is cut into an even number of meridian positions; each one carries a circle
    around ``axis`` whose vertex count follows its own circumference (so the inner side is not
    crowded), alternate circles are staggered by half a step and neighbouring circles are
    zipped together. The ring spacing starts at 0.745 ``max_edge`` (a zipped band's cross
    edges reach ~1.34x the spacing) and shrinks until no edge exceeds ``max_edge``.

    Parameters
    ----------
    center, axis : array_like, shape (3,)
        ``axis`` is the symmetry axis (any nonzero vector).
    major_radius, minor_radius : float
        ``0 < minor_radius < major_radius``.
    max_edge : float
        Target (and maximum) edge length.

    Returns
    -------
    vertices : ndarray, float64 (N, 3)
    faces : ndarray, int64 (M, 3)
        Outward oriented.
    """
    c = _vec3(center, "center")
    u, v, w = axis_frame(axis)
    big = _positive(major_radius, "major_radius")
    small = _positive(minor_radius, "minor_radius")
    if not small < big:
        raise ValueError(f"minor_radius must be < major_radius, got {small} >= {big}")
    h = _positive(max_edge, "max_edge")
    est = 2.0 * (4.0 * math.pi**2 * big * small) / (_SQRT3_2 / 2.0 * h * h)
    _check_faces(est, "torus")
    scale = 0.745  # staggered rings of unequal counts: cross edges reach ~1.34 x spacing
    for _ in range(40):
        vertices, faces = _torus_mesh(c, u, v, w, big, small, scale * h)
        _check_faces(len(faces), "torus")
        longest = _max_edge_length(vertices, faces)
        if longest <= h:
            return vertices, faces
        scale = _shrink(scale, longest, h)
    raise RuntimeError("torus tessellation did not reach max_edge")  # pragma: no cover


# --------------------------------------------------------------------------- cylinder


def _cap(
    rim: NDArray[np.int64], rim_offset: float, radius: float, s: float, first: int, top: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Concentric-ring disc inside ``rim``: new vertex (radius, angle) and all cap faces."""
    n_rim = len(rim)
    rings = max(1, math.ceil(radius / (_SQRT3_2 * s)))
    j = np.arange(rings - 1, 0, -1)  # inner rings, outside in
    rho = radius * j / rings
    want = np.maximum(3, np.ceil(_TWO_PI * rho / s)).astype(np.int64)
    counts = np.minimum.accumulate(np.minimum(want, n_rim)) if len(j) else want
    offsets = rim_offset + 0.5 * (rings - j)
    ring_idx, ring_ang = [rim], [_ring_angles(n_rim, rim_offset)]
    new_r, new_t = [], []
    nxt = first
    for cnt, off, rr in zip(counts, offsets, rho, strict=True):
        ring_idx.append(np.arange(nxt, nxt + cnt))
        ring_ang.append(_ring_angles(int(cnt), float(off)))
        new_r.append(np.full(cnt, rr))
        new_t.append(ring_ang[-1])
        nxt += int(cnt)
    centre = nxt
    new_r.append(np.zeros(1))
    new_t.append(np.zeros(1))
    faces = []
    for k in range(len(ring_idx) - 1):  # ring k is outer (b), ring k+1 inner (a)
        faces.append(
            _zip_rings(ring_idx[k + 1], ring_ang[k + 1], ring_idx[k], ring_ang[k], not top)
        )
    inner = ring_idx[-1]
    fan = np.stack([inner, np.roll(inner, -1), np.full(len(inner), centre)], axis=1)
    faces.append(fan if top else fan[:, [0, 2, 1]])
    return np.concatenate(new_r), np.concatenate(new_t), np.concatenate(faces).astype(np.int64)


def cylinder(
    center: ArrayLike, axis: ArrayLike, radius: float, height: float, max_edge: float
) -> Mesh:
    """Closed, capped cylinder centred on ``center``, extending ``height/2`` along ±axis.

    The side is a staggered (equilateral) lattice of rings with spacing at most
    ``max_edge``; each cap is a disc of concentric rings whose counts follow their
    circumference (never above the rim's), sharing the side's rim vertices, with a centre
    vertex; the cap spacing starts at 0.745 ``max_edge`` and shrinks until no edge exceeds
    ``max_edge``. A cylinder shorter than about ``max_edge`` has a one-band side of slivers.

    Parameters
    ----------
    center, axis : array_like, shape (3,)
    radius, height, max_edge : float
        Positive and finite.

    Returns
    -------
    vertices : ndarray, float64 (N, 3)
    faces : ndarray, int64 (M, 3)
        Outward oriented.
    """
    c = _vec3(center, "center")
    u, v, w = axis_frame(axis)
    r = _positive(radius, "radius")
    hh = _positive(height, "height")
    h = _positive(max_edge, "max_edge")
    n = max(3, math.ceil(_TWO_PI * r / h))
    m = max(1, math.ceil(hh / (_SQRT3_2 * _TWO_PI * r / n)))  # equilateral side lattice
    est = 2.0 * n * m + 2.0 * (2.0 * math.pi * r * r) / (_SQRT3_2 / 2.0 * h * h)
    _check_faces(est, "cylinder")
    # side: (m + 1) rings of n vertices, alternate rings staggered by half a step
    k = np.repeat(np.arange(m + 1), n)
    local = np.tile(np.arange(n), m + 1)
    side_t = _TWO_PI * (local + 0.5 * (k % 2)) / n
    side_r = np.full(len(k), r)
    side_z = -0.5 * hh + hh * k / m
    side_z[k == m] = 0.5 * hh
    faces = [
        _zip_rings(
            np.arange(i * n, (i + 1) * n),
            side_t[:n] if i % 2 == 0 else side_t[n : 2 * n],
            np.arange((i + 1) * n, (i + 2) * n),
            side_t[:n] if (i + 1) % 2 == 0 else side_t[n : 2 * n],
            flip=True,
        )
        for i in range(m)
    ]
    side_faces = np.concatenate(faces)
    n_side = n * (m + 1)
    bottom_rim = np.arange(n)
    top_rim = np.arange(m * n, (m + 1) * n)
    top_off = 0.5 * (m % 2)
    scale = 0.745
    for _ in range(40):
        s = scale * h
        br, bt, bf = _cap(bottom_rim, 0.0, r, s, n_side, top=False)
        tr, tt, tf = _cap(top_rim, top_off, r, s, n_side + len(br), top=True)
        rr = np.concatenate([side_r, br, tr])
        tt_all = np.concatenate([side_t, bt, tt])
        zz = np.concatenate([side_z, np.full(len(br), -0.5 * hh), np.full(len(tr), 0.5 * hh)])
        radial = np.cos(tt_all)[:, None] * u + np.sin(tt_all)[:, None] * v
        vertices = c + rr[:, None] * radial + zz[:, None] * w
        cap_faces = np.concatenate([bf, tf])
        _check_faces(len(side_faces) + len(cap_faces), "cylinder")
        longest = _max_edge_length(vertices, cap_faces)
        if longest <= h:
            return vertices, np.concatenate([side_faces, cap_faces]).astype(np.int64)
        scale = _shrink(scale, longest, h)
    raise RuntimeError("cylinder tessellation did not reach max_edge")  # pragma: no cover


# --------------------------------------------------------------------------- box

# (normal axis, side, u axis, v axis) with u × v = outward normal
_BOX_FACES = ((0, 1, 1, 2), (0, 0, 2, 1), (1, 1, 2, 0), (1, 0, 0, 2), (2, 1, 0, 1), (2, 0, 1, 0))


def box(center: ArrayLike, size: ArrayLike, max_edge: float) -> Mesh:
    """Axis-aligned box; each face a welded grid split along one diagonal.

    Each axis i gets ``n_i = ceil(sqrt(2) * size_i / max_edge)`` segments, so that the grid
    cells' diagonals (the longest edges) are at most ``max_edge``; grid edges are then at
    most ``max_edge / sqrt(2)``. All triangles are right-angled (45°-45°-90° for cubic cells).

    Parameters
    ----------
    center : array_like, shape (3,)
    size : array_like, shape (3,)
        Positive edge lengths ``[sx, sy, sz]``.
    max_edge : float

    Returns
    -------
    vertices : ndarray, float64 (N, 3)
    faces : ndarray, int64 (M, 3)
        Outward oriented; the signed volume is ``sx * sy * sz`` exactly up to rounding.
    """
    c = _vec3(center, "center")
    sz = _vec3(size, "size")
    if not np.all(sz > 0):
        raise ValueError(f"size must have three positive entries, got {size!r}")
    h = _positive(max_edge, "max_edge")
    cells = np.maximum(1, np.ceil(math.sqrt(2.0) * sz / h)).astype(np.int64)
    nx, ny, nz = (int(x) for x in cells)
    _check_faces(4.0 * (nx * ny + ny * nz + nz * nx), "box")
    lattice, faces, offset = [], [], 0
    for d, side, a, b in _BOX_FACES:
        na, nb = cells[a], cells[b]
        ga, gb = np.meshgrid(np.arange(na + 1), np.arange(nb + 1), indexing="ij")
        ijk = np.empty((ga.size, 3), dtype=np.int64)
        ijk[:, d] = side * cells[d]
        ijk[:, a] = ga.ravel()
        ijk[:, b] = gb.ravel()
        lattice.append(ijk)
        qa, qb = np.meshgrid(np.arange(na), np.arange(nb), indexing="ij")
        p00 = (qa * (nb + 1) + qb).ravel() + offset
        p10, p01 = p00 + (nb + 1), p00 + 1
        p11 = p10 + 1
        faces.append(np.stack([p00, p10, p11], axis=1))
        faces.append(np.stack([p00, p11, p01], axis=1))
        offset += ga.size
    ijk = np.concatenate(lattice)
    keys = (ijk[:, 0] * (ny + 1) + ijk[:, 1]) * (nz + 1) + ijk[:, 2]
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    vertices = c + sz * (ijk[first] / cells - 0.5)
    return vertices, inverse.reshape(-1)[np.concatenate(faces)].astype(np.int64)


# --------------------------------------------------------------------------- projections


def _axial(
    points: ArrayLike, center: ArrayLike, axis: ArrayLike
) -> tuple[NDArray[np.float64], ...]:
    """Centre, frame u and w, axial coordinate, radial vector and its length."""
    c = _vec3(center, "center")
    u, _, w = axis_frame(axis)
    q = _points(points) - c
    z = q @ w
    radial = q - z[..., None] * w
    radial -= (radial @ w)[..., None] * w  # second pass: exactly perpendicular near the axis
    rho = np.linalg.norm(radial, axis=-1)
    return c, u, w, z, radial, rho


def _safe_dir(
    vec: NDArray[np.float64], length: NDArray[np.float64], fallback: NDArray[np.float64]
) -> NDArray[np.float64]:
    ok = length > 0.0
    return np.where(ok[..., None], vec / np.where(ok, length, 1.0)[..., None], fallback)


def project_sphere(points: ArrayLike, center: ArrayLike, radius: float) -> NDArray[np.float64]:
    """Closest points on the sphere (radial projection); the centre maps to ``c + r·x̂``."""
    c = _vec3(center, "center")
    r = _positive(radius, "radius")
    q = _points(points) - c
    d = np.linalg.norm(q, axis=-1)
    return c + r * _safe_dir(q, d, np.array([1.0, 0.0, 0.0]))


def project_torus(
    points: ArrayLike, center: ArrayLike, axis: ArrayLike, major: float, minor: float
) -> NDArray[np.float64]:
    """Closest points on the torus surface.

    Points on the axis use the frame's ``u`` direction; points on the core circle move
    radially outward.
    """
    big = _positive(major, "major")
    small = _positive(minor, "minor")
    c, u, w, z, radial, rho = _axial(points, center, axis)
    e_r = _safe_dir(radial, rho, u)
    # work in the meridian half-plane (e_r, w): offset (s, z) from the core circle
    s = rho - big
    t = np.hypot(s, z)
    ok = t > 0.0
    t = np.where(ok, t, 1.0)
    a = np.where(ok, s / t, 1.0)
    b = np.where(ok, z / t, 0.0)
    return c + (big + small * a)[..., None] * e_r + (small * b)[..., None] * w


def project_cylinder_side(
    points: ArrayLike, center: ArrayLike, axis: ArrayLike, radius: float
) -> NDArray[np.float64]:
    """Radial projection onto the infinite side surface (the axial coordinate is kept)."""
    r = _positive(radius, "radius")
    c, u, w, z, radial, rho = _axial(points, center, axis)
    return c + z[..., None] * w + r * _safe_dir(radial, rho, u)


# --------------------------------------------------------------------------- inside tests


def inside_sphere(points: ArrayLike, center: ArrayLike, radius: float) -> NDArray[np.bool_]:
    """``|p - c| <= r`` (the closed ball)."""
    c = _vec3(center, "center")
    r = _positive(radius, "radius")
    q = _points(points) - c
    return np.einsum("...i,...i->...", q, q) <= r * r


def inside_torus(
    points: ArrayLike, center: ArrayLike, axis: ArrayLike, major: float, minor: float
) -> NDArray[np.bool_]:
    """``(rho - R)² + z² <= r²`` in the axis frame (the closed solid torus)."""
    big = _positive(major, "major")
    small = _positive(minor, "minor")
    _, _, _, z, _, rho = _axial(points, center, axis)
    return (rho - big) ** 2 + z**2 <= small * small


def inside_cylinder(
    points: ArrayLike, center: ArrayLike, axis: ArrayLike, radius: float, height: float
) -> NDArray[np.bool_]:
    """``rho <= r`` and ``|z| <= height/2`` in the axis frame (the closed solid cylinder)."""
    r = _positive(radius, "radius")
    hh = _positive(height, "height")
    _, _, _, z, _, rho = _axial(points, center, axis)
    return (rho <= r) & (np.abs(z) <= 0.5 * hh)


def inside_box(points: ArrayLike, center: ArrayLike, size: ArrayLike) -> NDArray[np.bool_]:
    """``|p_i - c_i| <= size_i / 2`` on every axis (the closed box)."""
    c = _vec3(center, "center")
    sz = _vec3(size, "size")
    if not np.all(sz > 0):
        raise ValueError(f"size must have three positive entries, got {size!r}")
    return np.all(np.abs(_points(points) - c) <= 0.5 * sz, axis=-1)
