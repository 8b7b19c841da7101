"""Generalized winding numbers of triangle meshes (Jacobson et al. 2013): inside or outside.

:func:`winding_number` is the exact brute-force sum of solid angles, the reference;
:class:`WindingTree` is its Barnes-Hut approximation over a Morton-ordered tree of the
triangles, for many queries against one mesh (cross sections of imported meshes).
"""

from __future__ import annotations

import math

import numpy as np

from marble_core.meshutil import morton_codes

__all__ = ["WindingTree", "winding_number"]

_FOUR_PI = 4.0 * math.pi



def _solid_angles(tri: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Signed solid angles of triangles ``tri (..., 3, 3)`` seen from ``q (..., 3)``.

    Van Oosterom & Strackee (1983): ``tan(Ω/2) = a·(b×c) / (|a||b||c| + (a·b)|c| + (b·c)|a|
    + (c·a)|b|)`` with ``a, b, c`` the vertices relative to ``q``; positive when ``q`` lies on
    the inner side of a counter-clockwise (outward-facing) triangle.
    """
    d = tri - q[..., None, :]
    return _solid_angles_soa(*(d[..., i, j] for i in range(3) for j in range(3)))


def _solid_angles_soa(ax, ay, az, bx, by, bz, cx, cy, cz):
    """:func:`_solid_angles` on coordinate arrays relative to the query (any equal shapes)."""
    la = np.sqrt(ax * ax + ay * ay + az * az)
    lb = np.sqrt(bx * bx + by * by + bz * bz)
    lc = np.sqrt(cx * cx + cy * cy + cz * cz)
    det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
    den = la * lb * lc
    den += (ax * bx + ay * by + az * bz) * lc
    den += (bx * cx + by * cy + bz * cz) * la
    den += (cx * ax + cy * ay + cz * az) * lb
    return 2.0 * np.arctan2(det, den)


def winding_number(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, *, batch: int = 2**22
) -> np.ndarray:
    """Exact generalized winding number ``Σ Ω_t / 4π`` of a triangle mesh at ``points``.

    Brute force, O(points × faces), in batches of ``batch`` point-triangle pairs; the
    reference for :class:`WindingTree`. 1 inside a closed outward-oriented mesh, 0 outside.
    """
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[np.asarray(faces, dtype=np.int64)]
    p = np.asarray(points, dtype=np.float64)
    out = np.zeros(len(p))
    step = max(1, batch // max(len(tri), 1))
    for a in range(0, len(p), step):
        q = p[a:a + step]
        out[a:a + step] = _solid_angles(tri[None], q[:, None]).sum(axis=1) / _FOUR_PI
    return out


def _morton_order(centroids: np.ndarray) -> np.ndarray:
    """Permutation sorting points along a 3D Morton (Z-order) curve, 10 bits per axis."""
    lo = centroids.min(axis=0)
    span = np.maximum(centroids.max(axis=0) - lo, 1e-300)
    return np.argsort(morton_codes(centroids, lo, span, bits=10), kind="stable")


class WindingTree:
    """Fast generalized winding numbers (Barill et al. 2018, first-order far field).

    Triangles are sorted along a Morton curve and grouped into an implicit binary tree: level 0
    holds leaves of ``leaf_size`` consecutive triangles, node ``i`` of level ``l + 1`` the
    children ``2i`` and ``2i + 1`` of level ``l``. Each node keeps its area-weighted centroid
    ``p``, the sum of its triangles' area vectors ``N`` (the dipole) and the radius ``r`` of
    the ball about ``p`` holding its triangles. A query ``q`` with ``|q - p| > beta * r``
    takes the node's far-field term ``N·(p - q) / (4π |p - q|³)``; otherwise it descends,
    and at a leaf sums the exact solid angles. The traversal is vectorised over
    (query, node) pairs, one tree level at a time.

    Accuracy: the neglected (quadrupole and higher) terms of a node are of relative size
    ``r / |p - q| < 1 / beta`` of its contribution, which itself falls off as
    ``r² / |p - q|²``; with ``beta = 2.5`` the winding number is within a few 1e-2 of the
    exact sum (measured max error 0.015 on an icosphere, 0.029 on ``spot.obj``; the tests
    bound it by 0.02 and 0.05), so ``|w| > 1/2`` classifies every point farther than about one
    triangle size from the surface exactly as the exact winding number.

    Parameters
    ----------
    vertices, faces : numpy.ndarray
        The mesh, float ``(V, 3)`` and int ``(F, 3)``.
    leaf_size : int
        Triangles per leaf.
    beta : float
        Far-field acceptance ratio ``|q - p| / r``.
    """

    def __init__(
        self, vertices: np.ndarray, faces: np.ndarray, *, leaf_size: int = 8, beta: float = 2.5
    ) -> None:
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        if f.ndim != 2 or f.shape[1] != 3 or not len(f):
            raise ValueError(f"faces must have shape (F, 3) with F > 0, got {f.shape}")
        self.beta = float(beta)
        self.leaf_size = int(leaf_size)
        tri = v[f]
        tri = tri[_morton_order(tri.mean(axis=1))]
        n = len(tri)
        size = self.leaf_size
        n_leaves = -(-n // size)
        pad = n_leaves * size - n
        # degenerate padding triangles (three copies of one vertex) have zero solid angle
        filler = np.repeat(tri[-1:, :1, :], 3, axis=1)
        leaf = np.concatenate([tri, np.repeat(filler, pad, axis=0)]).reshape(n_leaves, size, 9)
        #: leaf triangle coordinates, SoA per leaf: ``[leaf, 3 * vertex + axis, triangle]``
        self.leaf_coords = np.ascontiguousarray(leaf.transpose(0, 2, 1))
        area_vec = 0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = np.linalg.norm(area_vec, axis=1)
        centroid = tri.mean(axis=1)
        self.centers: list[np.ndarray] = []
        self.dipoles: list[np.ndarray] = []
        self.radii: list[np.ndarray] = []
        span = size
        while True:
            starts = np.arange(0, n, span)
            weight = np.add.reduceat(area, starts)
            wsum = np.add.reduceat(area[:, None] * centroid, starts, axis=0)
            plain = np.add.reduceat(centroid, starts, axis=0) / np.diff(
                np.append(starts, n)
            )[:, None]
            safe = weight > 0
            center = np.where(safe[:, None], wsum / np.where(safe, weight, 1.0)[:, None], plain)
            node = np.arange(n) // span
            far = np.linalg.norm(tri - center[node][:, None, :], axis=2).max(axis=1)
            self.centers.append(center)
            self.dipoles.append(np.add.reduceat(area_vec, starts, axis=0))
            self.radii.append(np.maximum.reduceat(far, starts))
            if len(starts) == 1:
                break
            span *= 2

    @property
    def levels(self) -> int:
        """Number of tree levels (leaves are level 0)."""
        return len(self.centers)

    def __call__(self, points: np.ndarray, *, chunk: int = 8192, batch: int = 2**16) -> np.ndarray:
        """Winding numbers at ``points (N, 3)`` (float64 ``(N,)``).

        ``chunk`` queries are traversed together; leaf sums run ``batch`` (query, leaf) pairs
        at a time.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {p.shape}")
        out = np.zeros(len(p))
        if not len(p):
            return out
        order = _morton_order(p)  # coherent chunks share their near nodes
        ps = p[order]
        for a in range(0, len(p), chunk):
            out[order[a:a + chunk]] = self._query(ps[a:a + chunk], batch)
        return out

    def _query(self, q: np.ndarray, batch: int) -> np.ndarray:
        m = len(q)
        w = np.zeros(m)
        pi = np.arange(m)
        ni = np.zeros(m, dtype=np.int64)
        for level in range(self.levels - 1, -1, -1):
            if not len(pi):
                break
            x = self.centers[level][ni] - q[pi]
            dist2 = np.einsum("ij,ij->i", x, x)
            far = dist2 > (self.beta * self.radii[level][ni]) ** 2
            if np.any(far):
                xf = x[far]
                term = np.einsum("ij,ij->i", self.dipoles[level][ni[far]], xf)
                term /= _FOUR_PI * dist2[far] ** 1.5
                w += np.bincount(pi[far], weights=term, minlength=m)
            pi, ni = pi[~far], ni[~far]
            if level == 0:
                for a in range(0, len(pi), batch):
                    qa, na = pi[a:a + batch], ni[a:a + batch]
                    t = self.leaf_coords[na]  # (K, 9, leaf_size)
                    rel = [t[:, i] - q[qa, i % 3][:, None] for i in range(9)]
                    omega = _solid_angles_soa(*rel).sum(axis=1)
                    w += np.bincount(qa, weights=omega / _FOUR_PI, minlength=m)
            else:
                n_child = len(self.centers[level - 1])
                pi = np.concatenate([pi, pi])
                ni = np.concatenate([2 * ni, 2 * ni + 1])
                keep = ni < n_child
                pi, ni = pi[keep], ni[keep]
        return w
