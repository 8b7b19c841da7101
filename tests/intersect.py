"""Triangle-triangle self-intersection test for tests (uniform grid candidates, vectorised).

Candidates: every triangle is binned into the cells of a uniform grid that its bounding box
overlaps; pairs sharing a cell, not sharing a vertex and with overlapping boxes are tested
exactly. Two non-coplanar triangles intersect iff an edge of one crosses the other, so the
exact test is six vectorised segment-triangle (Möller–Trumbore) tests per pair. Coplanar
overlaps are not detected (they do not arise between curved surfaces).
"""

from __future__ import annotations

import numpy as np


def _segment_hits(p0, p1, a, b, c, eps=1e-12) -> np.ndarray:
    """True where segment p0-p1 crosses triangle abc (strict interior, Möller–Trumbore)."""
    d = p1 - p0
    e1, e2 = b - a, c - a
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    scale = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1) * np.linalg.norm(d, axis=1)
    ok = np.abs(det) > eps * np.maximum(scale, 1e-300)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p0 - a
    u = np.einsum("ij,ij->i", s, h) * inv
    q = np.cross(s, e1)
    v = np.einsum("ij,ij->i", d, q) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    tol = 1e-12
    return ok & (u > tol) & (v > tol) & (u + v < 1 - tol) & (t > tol) & (t < 1 - tol)


def triangle_pairs_intersect(t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
    """Exact test for pairs of triangles ``t1[i]``, ``t2[i]`` (each (K, 3, 3))."""
    hit = np.zeros(len(t1), dtype=bool)
    for x, y in ((t1, t2), (t2, t1)):
        for k in range(3):
            hit |= _segment_hits(x[:, k], x[:, (k + 1) % 3], y[:, 0], y[:, 1], y[:, 2])
    return hit


def self_intersections(vertices: np.ndarray, faces: np.ndarray, max_pairs: int = 2_000_000):
    """Pairs ``(i, j)`` of faces (no shared vertex) that intersect, as an (K, 2) array."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    size = np.median(np.max(hi - lo, axis=1))
    cell = max(float(size) * 2.0, 1e-12)
    origin = lo.min(axis=0)
    clo = np.floor((lo - origin) / cell).astype(np.int64)
    chi = np.floor((hi - origin) / cell).astype(np.int64)
    ext = chi - clo + 1
    ncell = ext.prod(axis=1)
    owner = np.repeat(np.arange(len(f)), ncell)
    local = np.arange(ncell.sum()) - np.repeat(np.cumsum(ncell) - ncell, ncell)
    ex = ext[owner]
    ix = clo[owner, 0] + local % ex[:, 0]
    iy = clo[owner, 1] + (local // ex[:, 0]) % ex[:, 1]
    iz = clo[owner, 2] + local // (ex[:, 0] * ex[:, 1])
    dims = chi.max(axis=0) + 2
    key = (ix * dims[1] + iy) * dims[2] + iz
    order = np.argsort(key, kind="stable")
    key, owner = key[order], owner[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, len(key)])
    out = []
    # Pairs within each cell, generated in chunks of cells.
    big = counts > 1
    gs, gc = starts[big], counts[big]
    npairs = gc * gc
    bounds = np.r_[0, np.cumsum(npairs)]
    chunk_edges = np.searchsorted(bounds, np.arange(0, bounds[-1] + max_pairs, max_pairs))
    for c0, c1 in zip(chunk_edges[:-1], chunk_edges[1:], strict=False):
        if c1 <= c0:
            continue
        s, c = gs[c0:c1], gc[c0:c1]
        m = c * c
        g = np.repeat(np.arange(len(s)), m)
        loc = np.arange(m.sum()) - np.repeat(np.cumsum(m) - m, m)
        i = owner[s[g] + loc // c[g]]
        j = owner[s[g] + loc % c[g]]
        keep = i < j
        i, j = i[keep], j[keep]
        shared = (f[i][:, :, None] == f[j][:, None, :]).any(axis=(1, 2))
        overlap = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
        keep = ~shared & overlap
        i, j = i[keep], j[keep]
        if len(i):
            pair = np.unique(np.stack([i, j], 1), axis=0)
            hit = triangle_pairs_intersect(tri[pair[:, 0]], tri[pair[:, 1]])
            out.append(pair[hit])
    if not out:
        return np.empty((0, 2), np.int64)
    return np.unique(np.concatenate(out), axis=0)
