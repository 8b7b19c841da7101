"""Adaptive remeshing of deformed meshes (the seed paper's Sect. 4), vectorised in batches.

Two meshes share one connectivity: ``M``, the rest mesh, and ``M' = f(M)``, its image under
the object's later tools. Edges of ``M'`` that are too long, or across which the vertex normals
turn too much, are split at the midpoint of the *rest* edge (projected onto the exact primitive
surface where there is one), and the new vertex's deformed position is ``f`` of that point, so
refinement converges to ``f(S)`` rather than to the chords of the tessellation. Short or flat
edges are collapsed, and edges are flipped where that improves the minimum angle of ``M'``,
only where no face of ``M`` or ``M'`` flips or degenerates.

Everything is done on whole arrays: all marked edges split at once with crack-free templates,
collapses and flips on independent sets chosen by priority, one ``evaluate`` call per round.
At the end, the cores where ``M'`` crosses itself because ``f`` swirls without bound (a vortex
or shell axis through the surface) are retriangulated (:mod:`marble_core.cores`).
The module depends on numpy (and scipy.spatial, for the cores) and is a pure function over
arrays, so a GUI can run it in a worker thread (``cancel`` and ``progress`` callbacks).

Examples
--------
>>> import numpy as np
>>> from marble_core.primitives import icosphere, project_sphere
>>> rest, faces = icosphere((0, 0, 0), 1.0, 0.5)
>>> stretch = np.array([1.0, 1.0, 3.0])                    # f: a (non volume-preserving) stretch
>>> res = remesh(rest, rest * stretch, faces, np.zeros(len(rest), np.int32),
...              evaluate=lambda p, o: p * stretch,
...              settings=RemeshSettings(max_edge=0.5, min_edge=0.1),
...              project=lambda p, o: project_sphere(p, (0, 0, 0), 1.0))
>>> bool(res.converged), bool(np.allclose(res.deformed, res.rest * stretch))
(True, True)
>>> bool(np.allclose(np.linalg.norm(res.rest, axis=1), 1.0))
True
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from marble_core.cores import untangle as untangle_cores

__all__ = [
    "Evaluate",
    "Label",
    "Progress",
    "Project",
    "RemeshCancelled",
    "RemeshResult",
    "RemeshSettings",
    "cores_note",
    "remesh",
    "remesh_scene",
    "pattern_label",
    "scene_callbacks",
]

ArrayF = NDArray[np.float64]
ArrayI = NDArray[np.int64]

#: ``evaluate(rest_points (K, 3), owner (K,)) -> deformed (K, 3)``.
Evaluate = Callable[[ArrayF, NDArray[np.int32]], ArrayF]
#: ``project(rest_points (K, 3), owner (K,)) -> rest points on the exact surfaces``.
Project = Callable[[ArrayF, NDArray[np.int32]], ArrayF]
#: ``label(rest_points (K, 3), owner (K,)) -> (K,) int``: colour index of solid patterns.
Label = Callable[[ArrayF, NDArray[np.int32]], NDArray[np.integer]]
#: ``progress(fraction in [0, 1], message)``.
Progress = Callable[[float, str], None]

# A collapse or flip may turn a face normal of the rest mesh M by at most this much: keeps the
# rest surface (and so its volume) where it is.
_REST_NORMAL_TOL = math.radians(20.0)
# ... and a face normal of M' by at most this much (no fold-overs in the deformed mesh).
_DEFORMED_NORMAL_TOL = math.radians(30.0)
# A collapse may not make any triangle of M' worse than this, unless its star already was.
_COLLAPSE_MIN_QUALITY = math.radians(15.0)
# A flip must raise the smaller minimum angle of the pair of triangles by this much.
_FLIP_GAIN = math.radians(0.5)
# Rest edges across which the rest face normals turn by more than this are features (box
# creases, sharp edges of imported meshes); boundary edges are features too. Feature edges are
# never flipped, a vertex on a feature line only slides along it, corners never move.
_FEATURE_ANGLE = math.radians(30.0)
# A vertex with two feature edges is a corner when the feature line turns by more than this.
_CORNER_TURN = math.radians(30.0)
# Rounds of the greedy independent-set selection per collapse / flip round.
_MIS_ITERATIONS = 16
#: A round whose region (see :func:`_region_faces`) holds more of the faces runs on them all.
_REGION_MAX_FRACTION = 0.5
_REGION_RINGS = 2
# Round caps: split rounds per split phase, collapse-and-flip rounds per pass (what is left
# goes to the next pass).
_SPLIT_ROUNDS = 400
_COLLAPSE_ROUNDS = 24
# An edge of a face of M' whose normal turns from one of its corners' vertex normals by more
# than this is split like a bent edge (folds of M' where f has a kink, e.g. a weld's plane).
_FOLD_ANGLE = math.radians(90.0)
# Normal-driven (angle and fold) splits stop at this generation of midpoints: where f crumples
# the surface (near a vortex axis) the normals never settle. Length-driven splits never stop.
_MAX_ANGLE_GENERATION = 8
# Safety net for length-driven splits (generations of midpoints); edges left longer than
# max_edge are counted in RemeshResult.long_edges and the result is not converged.
_MAX_LENGTH_GENERATION = 1000
# Rounds of the longest-edge closure of one split round.
_CLOSURE_ROUNDS = 64
# A face whose three edges f stretches alike within this ratio, none of them bent, skips the
# longest-edge closure (see split_phase).
_CALM = 3.0
# Relative area below which a triangle counts as degenerate (times the squared edge length).
_DEGENERATE = 1e-10
# Safety net only: rest edges shorter than this times the rest scene's size are never split.
# (Near a vortex axis f is singular, but a rotation keeps the distance to the axis, so
# length-driven refinement terminates long before this.)
_REST_FLOOR = 1e-6
# Clamp of the normalised curvature weights of the curvature-weighted edge length.
_CURVATURE_CLAMP = (0.25, 4.0)


class RemeshCancelled(Exception):  # noqa: N818 - the name says what happened
    """Raised by :func:`remesh` when its ``cancel`` callable returned True."""


@dataclass(frozen=True)
class RemeshSettings:
    """Thresholds of the remesher (session-v1.md ``remesh`` table).

    Parameters
    ----------
    max_edge : float
        d_max: split a deformed edge longer than this.
    min_edge : float, optional
        d_min: collapse a deformed edge shorter than this (default ``max_edge / 4``). Must be
        less than ``max_edge / 2``, so splits and collapses cannot oscillate.
    max_angle : float
        θ_max in degrees: split an edge whose vertex normals differ by more, while it is longer
        than ``2 * min_edge``.
    min_angle : float
        θ_min in degrees: an edge whose vertex normals differ by less may be collapsed when no
        resulting edge would exceed ``max_edge``.
    max_vertices : int
        Refinement stops once the mesh would exceed this many vertices (reported).
    curvature_weighted : bool
        Measure lengths as ``|e| * (w_a + w_b) / 2`` with ``w`` the vertices' estimated
        curvatures normalised by their mean over the mesh (clamped to [0.25, 4]); splitting
        still guarantees plain lengths of at most ``max_edge``.
    """

    max_edge: float
    min_edge: float | None = None
    max_angle: float = 15.0
    min_angle: float = 2.0
    max_vertices: int = 2_000_000
    curvature_weighted: bool = False

    def __post_init__(self) -> None:
        max_edge = float(self.max_edge)
        if not (math.isfinite(max_edge) and max_edge > 0):
            raise ValueError(f"max_edge must be a positive finite number, got {self.max_edge!r}")
        min_edge = max_edge / 4 if self.min_edge is None else float(self.min_edge)
        if not (math.isfinite(min_edge) and 0 < min_edge < max_edge / 2):
            raise ValueError(
                f"min_edge must be in (0, max_edge / 2) = (0, {max_edge / 2:g}), got {min_edge!r}"
            )
        for name in ("max_angle", "min_angle"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and 0 <= value <= 180):
                raise ValueError(f"{name} must be in [0, 180] degrees, got {value!r}")
        if not float(self.min_angle) < float(self.max_angle):
            raise ValueError("min_angle must be less than max_angle")
        if isinstance(self.max_vertices, bool) or int(self.max_vertices) < 3:
            raise ValueError(f"max_vertices must be an integer >= 3, got {self.max_vertices!r}")
        object.__setattr__(self, "max_edge", max_edge)
        object.__setattr__(self, "min_edge", min_edge)
        object.__setattr__(self, "max_angle", float(self.max_angle))
        object.__setattr__(self, "min_angle", float(self.min_angle))
        object.__setattr__(self, "max_vertices", int(self.max_vertices))
        object.__setattr__(self, "curvature_weighted", bool(self.curvature_weighted))

    @classmethod
    def from_session(cls, remesh: Any, max_edge: float, min_edge: float | None = None):
        """Settings from a session's ``remesh`` model with the scene's resolved edge bounds.

        Parameters
        ----------
        remesh : object
            Has ``max_angle``, ``min_angle``, ``max_vertices`` and ``curvature_weighted``
            attributes (missing ones take the defaults).
        max_edge, min_edge : float
            Resolved bounds (``Scene.max_edge`` / ``Scene.min_edge``).
        """
        kw = {
            name: getattr(remesh, name)
            for name in ("max_angle", "min_angle", "max_vertices", "curvature_weighted")
            if getattr(remesh, name, None) is not None
        }
        return cls(max_edge=max_edge, min_edge=min_edge, **kw)


@dataclass
class RemeshResult:
    """Output of :func:`remesh`.

    Attributes
    ----------
    rest, deformed : (N, 3) float64
        Rest mesh M and deformed mesh M' = f(M) (same connectivity).
    faces : (M, 3) int64
    owner : (N,) int32
        Object id of each vertex, carried through.
    splits, collapses, flips, passes : int
        Operation counts and the number of passes run.
    seconds : float
        Wall time of the call.
    stopped_by_max_vertices : bool
        Refinement stopped at ``settings.max_vertices``.
    converged : bool
        The last pass changed nothing (False when stopped by ``max_vertices`` or ``max_passes``).
    long_edges : int
        Edges of M' still longer than ``max_edge`` (0 at convergence, unless rest edges reached
        the safety floor; nonzero when refinement was stopped).
    cores : int
        Tangled singular cores (a vortex or shell axis through the surface) retriangulated
        at the end (see :mod:`marble_core.cores`).
    tangled : int
        Tangled clusters left as they were: no disk around them is a graph over a plane
        (e.g. a spherical vortex centred on the surface with its axis along it).
    """

    rest: ArrayF
    deformed: ArrayF
    faces: ArrayI
    owner: NDArray[np.int32]
    splits: int = 0
    collapses: int = 0
    flips: int = 0
    passes: int = 0
    seconds: float = 0.0
    stopped_by_max_vertices: bool = False
    converged: bool = False
    long_edges: int = 0
    cores: int = 0
    tangled: int = 0


# --------------------------------------------------------------------------- small helpers


def _norm(v: ArrayF) -> ArrayF:
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def _unit(v: ArrayF) -> ArrayF:
    n = _norm(v)[..., None]
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def _ragged(ptr: ArrayI, idx: ArrayI) -> tuple[ArrayI, ArrayI]:
    """Concatenated CSR rows ``ptr[idx[i]]:ptr[idx[i]+1]``: (row of each item, flat position)."""
    starts = ptr[idx]
    counts = ptr[idx + 1] - starts
    total = int(counts.sum())
    row = np.repeat(np.arange(idx.size, dtype=np.int64), counts)
    offs = np.cumsum(counts) - counts
    pos = np.arange(total, dtype=np.int64) - offs[row] + starts[row]
    return row, pos


def _min_angles(p0: ArrayF, p1: ArrayF, p2: ArrayF) -> ArrayF:
    """Smallest interior angle (radians) of each triangle; 0 for degenerate ones."""
    e0, e1, e2 = p1 - p0, p2 - p1, p0 - p2
    l0, l1, l2 = _norm(e0), _norm(e1), _norm(e2)
    twice_area = _norm(_cross(e0, -e2))
    # The smallest angle is opposite the shortest side: sin = 2A / (product of the other two).
    with np.errstate(invalid="ignore", divide="ignore"):  # degenerate: angle 0
        prod = (l0 * l1) * l2 / np.minimum(np.minimum(l0, l1), l2)
        s = np.where(prod > 0, twice_area / prod, 0.0)
    return np.arcsin(np.clip(s, 0.0, 1.0))


def _curvature_weights(edges: ArrayI, length: ArrayF, cos: ArrayF, n: int) -> ArrayF:
    """Vertex curvature (mean normal turn per length over its edges) over its mean, clamped."""
    with np.errstate(invalid="ignore", divide="ignore"):
        k_edge = np.where(length > 0, np.arccos(np.clip(cos, -1, 1)) / length, 0.0)
    idx = edges.ravel()
    deg = np.bincount(idx, minlength=n)
    k = np.bincount(idx, weights=np.repeat(k_edge, 2), minlength=n)
    k = np.divide(k, deg, out=np.zeros_like(k), where=deg > 0)
    used = deg > 0
    mean = float(k[used].mean()) if used.any() else 0.0
    return np.clip(k / mean, *_CURVATURE_CLAMP) if mean > 0 else np.ones_like(k)


def _cross(u: ArrayF, v: ArrayF) -> ArrayF:
    """``np.cross`` of (..., 3) arrays, the same arithmetic without its axis bookkeeping
    (a third of the remesher's cross-product time went there)."""
    u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    out = np.empty(np.broadcast_shapes(u.shape, v.shape))
    np.subtract(u1 * v2, u2 * v1, out=out[..., 0])
    np.subtract(u2 * v0, u0 * v2, out=out[..., 1])
    np.subtract(u0 * v1, u1 * v0, out=out[..., 2])
    return out


def _any_corner(mask: NDArray[np.bool_], faces: ArrayI) -> NDArray[np.bool_]:
    """Whether ``mask`` holds at any of each row's three entries (``mask[faces].any(1)``
    without numpy's slow reduction over a length-3 axis)."""
    return mask[faces[:, 0]] | mask[faces[:, 1]] | mask[faces[:, 2]]


def _face_normals(v: ArrayF, faces: ArrayI) -> ArrayF:
    a = v[faces[:, 0]]
    return _cross(v[faces[:, 1]] - a, v[faces[:, 2]] - a)


def _normal_sums(faces: ArrayI, fn: ArrayF, n: int) -> ArrayF:
    """(n, 3) sums of the (area-weighted) face normals ``fn`` at each face's corners."""
    idx = faces.ravel()
    return np.stack(
        [np.bincount(idx, weights=np.repeat(fn[:, k], 3), minlength=n) for k in range(3)],
        axis=1,
    )


def _vertex_normals(v: ArrayF, faces: ArrayI, fn: ArrayF | None = None) -> ArrayF:
    fn = _face_normals(v, faces) if fn is None else fn
    return _unit(_normal_sums(faces, fn, len(v)))


@dataclass
class _Topology:
    """Edges and incidences of a triangle mesh, built with one sort of the half-edge keys."""

    edges: ArrayI  # (E, 2), row-sorted
    keys: ArrayI  # (E,) sorted edge keys lo * n + hi
    face_edge: ArrayI  # (F, 3) edge of half-edge (f, k): corners k -> k+1
    count: ArrayI  # (E,) faces per edge
    he1: ArrayI  # (E,) first half-edge id (3 f + k)
    he2: ArrayI  # (E,) second half-edge id, -1 on boundary edges
    n: int
    faces: ArrayI  # (F, 3) the faces the half-edge ids refer to

    @classmethod
    def build(cls, faces: ArrayI, n: int) -> _Topology:
        nh = faces.size
        a = faces.ravel()
        b = faces[:, [1, 2, 0]].ravel()
        key = np.minimum(a, b) * np.int64(n) + np.maximum(a, b)
        order = np.argsort(key)
        sk = key[order]
        first = np.empty(nh, dtype=bool)
        first[:1] = True
        np.not_equal(sk[1:], sk[:-1], out=first[1:])
        starts = np.flatnonzero(first)
        eid = np.cumsum(first) - 1
        face_edge = np.empty(nh, dtype=np.int64)
        face_edge[order] = eid
        keys = sk[starts]
        count = np.diff(np.append(starts, nh))
        he1 = order[starts]
        second = np.minimum(starts + 1, nh - 1)
        he2 = np.where(count >= 2, order[second], -1)
        edges = np.stack([keys // n, keys % n], axis=1)
        return cls(edges, keys, face_edge.reshape(-1, 3), count, he1, he2, n, faces)

    def vertex_neighbours(self) -> tuple[ArrayI, ArrayI]:
        """CSR ``(ptr, nbr)`` of vertex neighbours."""
        src = np.concatenate([self.edges[:, 0], self.edges[:, 1]])
        dst = np.concatenate([self.edges[:, 1], self.edges[:, 0]])
        order = np.argsort(src, kind="stable")
        ptr = np.zeros(self.n + 1, dtype=np.int64)
        np.cumsum(np.bincount(src, minlength=self.n), out=ptr[1:])
        return ptr, dst[order]

    def has_edge(self, a: ArrayI, b: ArrayI) -> NDArray[np.bool_]:
        q = np.minimum(a, b) * np.int64(self.n) + np.maximum(a, b)
        pos = np.minimum(np.searchsorted(self.keys, q), max(self.keys.size - 1, 0))
        return self.keys[pos] == q if self.keys.size else np.zeros(q.shape, bool)


def _region_faces(faces: ArrayI, seed: NDArray[np.bool_]) -> ArrayI | None:
    """Faces touching a vertex within two rings of the ``seed`` vertices, or ``None`` when
    that is most of the mesh.

    A collapse or flip round judges only edges at a seed vertex (nothing else changed since
    it was last judged). Everything those judgements read (the stars, links and valences of
    the edge's end and opposite vertices, and the vertex normals of their neighbours) lies
    in these faces, so a round can build its topology on them alone: the late rounds, with a
    few dozen seeds, then cost milliseconds instead of a whole-mesh rebuild each.
    """
    limit = _REGION_MAX_FRACTION * len(faces)
    mark = seed.copy()
    for ring in range(_REGION_RINGS + 1):
        hit = np.flatnonzero(_any_corner(mark, faces))
        if hit.size > limit:
            return None  # most of the mesh: cheaper to build it whole
        if ring < _REGION_RINGS:
            mark[faces[hit].ravel()] = True
    return hit


def _opposite(faces: ArrayI, he: ArrayI) -> ArrayI:
    """Vertex opposite half-edge ``he`` in its face (``he >= 0``)."""
    return faces.ravel()[3 * (he // 3) + (he % 3 + 2) % 3]


def _greedy_independent(
    rank: ArrayI, claim_row: ArrayI, claim_item: ArrayI, n_rows: int
) -> NDArray[np.bool_]:
    """Greedy independent set: rows whose claimed items no better-ranked chosen row claims.

    Parameters
    ----------
    rank : (R,) int
        Distinct priorities (lower is better).
    claim_row, claim_item : (K,) int
        Row ``claim_row[k]`` claims item ``claim_item[k]``.
    """
    chosen = np.zeros(n_rows, dtype=bool)
    if claim_row.size == 0:
        return chosen
    # Claims sorted by (item, rank), once, and compressed to the live rows each iteration:
    # the best live claim of an item is then the first of its run.
    order = np.argsort(claim_item * np.int64(n_rows) + rank[claim_row])
    row, item = claim_row[order], claim_item[order]
    rk = rank[row]
    alive = np.ones(n_rows, dtype=bool)
    taken = np.zeros(int(item.max()) + 1, dtype=bool)
    for _ in range(_MIS_ITERATIONS):
        live = alive[row]
        if not live.any():
            break
        row, item, rk = row[live], item[live], rk[live]
        head = np.empty(row.size, dtype=bool)
        head[0] = True
        np.not_equal(item[1:], item[:-1], out=head[1:])
        first = np.maximum.accumulate(np.where(head, np.arange(row.size), 0))
        lost = np.zeros(n_rows, dtype=bool)
        lost[row[rk != rk[first]]] = True
        win = alive & ~lost
        if not win.any():
            break
        chosen |= win
        taken[item[win[row]]] = True
        alive &= ~win
        alive[row[taken[item]]] = False
    return chosen


# --------------------------------------------------------------------------- the remesher


class _Remesher:
    """State of one :func:`remesh` call (arrays grow by splits, shrink by compaction)."""

    def __init__(
        self,
        rest: ArrayF,
        deformed: ArrayF,
        faces: ArrayI,
        owner: NDArray[np.integer],
        evaluate: Evaluate,
        settings: RemeshSettings,
        project: Project | None,
        progress: Progress | None,
        cancel: Callable[[], bool] | None,
        max_passes: int,
        label: Label | None = None,
    ) -> None:
        self.rest = np.array(rest, dtype=np.float64, copy=True)
        self.deformed = np.array(deformed, dtype=np.float64, copy=True)
        self.faces = np.array(faces, dtype=np.int64, copy=True).reshape(-1, 3)
        self.owner = np.array(owner, dtype=np.int32, copy=True)
        n = len(self.rest)
        if self.rest.shape != (n, 3) or self.deformed.shape != (n, 3):
            raise ValueError("rest and deformed must both have shape (N, 3)")
        if self.owner.shape != (n,):
            raise ValueError(f"owner must have shape ({n},), got {self.owner.shape}")
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= n):
            raise ValueError("faces refer to vertices out of range")
        self.evaluate = evaluate
        self.project = project
        # Colour index of every vertex (solid patterns), or None: edges across a colour
        # boundary are split like bent ones, so boundaries are crisp.
        self.label_cb = label
        self.labels = None if label is None else self.labels_of(self.rest, self.owner)
        self.s = settings
        self.progress_cb = progress
        self.cancel_cb = cancel
        self.max_passes = int(max_passes)
        size = float(np.linalg.norm(np.ptp(self.rest, axis=0))) if n else 0.0
        self.rest_floor = _REST_FLOOR * (size if size > 0 else settings.max_edge)
        # Generation of each vertex (0: input, midpoints one more than their edge's ends):
        # normal-driven splits stop after _MAX_ANGLE_GENERATION generations.
        self.gen = np.zeros(n, dtype=np.int32)
        # Vertices made by the split phases after the second are never collapsed: what a
        # collapse undid and a split redid could otherwise alternate for ever.
        self.keep = np.zeros(n, dtype=bool)
        self.keep_new = False
        self.splits = self.collapses = self.flips = 0
        # Vertices around which collapses / flips must be judged again (None: all).
        self.dirty_c: NDArray[np.bool_] | None = None
        self.dirty_f: NDArray[np.bool_] | None = None
        self.split_touched = np.zeros(n, dtype=bool)
        # Vertices whose position or star changed since the last split phase (None: all).
        self.changed: NDArray[np.bool_] | None = None
        self.stopped = False
        self._fraction = 0.0
        self.cos_max = math.cos(math.radians(settings.max_angle))
        self.cos_min = math.cos(math.radians(settings.min_angle))

    def labels_of(self, rest_pts: ArrayF, owner: NDArray[np.int32]) -> ArrayI:
        """Colour indices of rest points (the ``label`` callback)."""
        out = np.asarray(self.label_cb(rest_pts, owner), dtype=np.int64)
        if out.shape != (len(rest_pts),):
            raise ValueError(f"label returned shape {out.shape}, expected ({len(rest_pts)},)")
        return out

    def mark_dirty(self, vertices: ArrayI) -> None:
        """Collapses and flips around ``vertices`` must be judged again (and splits)."""
        for name in ("dirty_c", "dirty_f", "changed"):
            mask = getattr(self, name)
            if mask is not None:
                mask[vertices] = True

    # ---------------------------------------------------------------- callbacks

    def check(self) -> None:
        """Raise :class:`RemeshCancelled` when the ``cancel`` callback says so."""
        if self.cancel_cb is not None and self.cancel_cb():
            raise RemeshCancelled("remeshing cancelled")

    def report(self, fraction: float, message: str) -> None:
        """Report nondecreasing progress, then poll ``cancel``."""
        self._fraction = max(self._fraction, min(1.0, fraction))
        if self.progress_cb is not None:
            self.progress_cb(self._fraction, message)
        self.check()

    def new_points(self, rest_pts: ArrayF, owner: NDArray[np.int32]) -> tuple[ArrayF, ArrayF]:
        """Project new rest points and map them through f (one callback call)."""
        if len(rest_pts) == 0:
            return rest_pts.reshape(0, 3), rest_pts.reshape(0, 3)
        if self.project is not None:
            rest_pts = np.asarray(self.project(rest_pts, owner), dtype=np.float64)
        self.check()
        out = np.asarray(self.evaluate(rest_pts, owner), dtype=np.float64)
        if out.shape != rest_pts.shape:
            raise ValueError(f"evaluate returned shape {out.shape}, expected {rest_pts.shape}")
        self.check()
        return rest_pts, out

    # ---------------------------------------------------------------- measures

    def edge_measures(
        self, topo: _Topology, vn: ArrayF
    ) -> tuple[ArrayF, ArrayF, ArrayF]:
        """Plain deformed lengths, measured lengths, cosines between end vertex normals."""
        d = self.deformed
        e = topo.edges
        length = _norm(d[e[:, 1]] - d[e[:, 0]])
        cos = np.einsum("ij,ij->i", vn[e[:, 0]], vn[e[:, 1]])
        measured = length
        if self.s.curvature_weighted and len(e):
            w = _curvature_weights(e, length, cos, len(d))
            measured = length * 0.5 * (w[e[:, 0]] + w[e[:, 1]])
        return length, measured, cos

    def features(
        self, topo: _Topology, near: NDArray[np.bool_] | None = None
    ) -> tuple[NDArray[np.bool_], NDArray[np.int8]]:
        """Feature edges of the rest mesh and vertex classes (0 smooth, 1 on a line, 2 corner).

        Boundary and non-manifold edges, and edges across which the rest face normals turn by
        more than ``_FEATURE_ANGLE``, are features. A vertex with two feature edges that
        continue each other (turn below ``_CORNER_TURN``) lies on a feature line; one with
        one, three or more, or a sharp turn, is a corner. With ``near`` (a vertex mask) only
        the edges at those vertices are tested for creases: the edge flags there and the
        classes of those vertices are exact, the rest are not to be read.
        """
        n = len(self.rest)
        feat = topo.count != 2
        ends = topo.edges
        judge = (np.arange(len(topo.keys)) if near is None
                 else np.flatnonzero(near[ends[:, 0]] | near[ends[:, 1]]))
        feat[judge] |= self.creases(topo, judge)
        e = ends[feat]
        deg = np.bincount(e.ravel(), minlength=n)
        cls = np.zeros(n, dtype=np.int8)
        if e.size:
            u = _unit(self.rest[e[:, 1]] - self.rest[e[:, 0]])
            s = np.stack(
                [np.bincount(e[:, 0], weights=u[:, k], minlength=n)
                 - np.bincount(e[:, 1], weights=u[:, k], minlength=n) for k in range(3)],
                axis=1,
            )
            turn = _norm(s) > 2.0 * math.sin(0.5 * _CORNER_TURN)
            cls[deg > 0] = 2
            cls[(deg == 2) & ~turn] = 1
        return feat, cls

    def creases(self, topo: _Topology, edges: ArrayI) -> NDArray[np.bool_]:
        """Whether the rest face normals turn by more than ``_FEATURE_ANGLE`` across ``edges``
        (a boundary edge compares its face with itself: no crease)."""
        h1, h2 = topo.he1[edges], topo.he2[edges]
        f1 = topo.faces[h1 // 3]
        f2 = topo.faces[np.where(h2 >= 0, h2, h1) // 3]
        n1 = _unit(_face_normals(self.rest, f1))
        n2 = _unit(_face_normals(self.rest, f2))
        return np.einsum("ij,ij->i", n1, n2) < math.cos(_FEATURE_ANGLE)

    # ---------------------------------------------------------------- split

    def split_phase(self, base: float, span: float) -> int:
        """Split rounds until no edge qualifies; the number of edges split.

        Splits never move a vertex, so an edge that passed the length test once passes it
        for good: each round examines only the faces created by the previous one (vertex
        normal sums are updated in place), and one round over the whole mesh confirms the end
        (vertex normals, so the angle test, change around every split).

        After the first phase, only faces with a corner in ``self.changed`` can fail the tests
        (an edge's length, end normals, labels and generations, and a face's fold test, change
        only where a collapse or flip touched a vertex): the phase starts there, and ends
        without a whole-mesh round when nothing there splits.
        """
        s = self.s
        faces = self.faces
        if not len(faces):
            self.changed = np.zeros(len(self.rest), dtype=bool)
            return 0
        n = len(self.rest)
        vns = _normal_sums(faces, _face_normals(self.deformed, faces), n)
        self.check()
        weight = self.curvature_weights(faces) if s.curvature_weighted else None
        seed = None if weight is not None else self.changed  # weights change a ring further
        dirty = np.arange(len(faces)) if seed is None else np.flatnonzero(_any_corner(seed, faces))
        confirming = True
        # Vertices whose star this phase changed (see run: later passes judge only there).
        self.split_touched = np.zeros(n, dtype=bool)
        total = 0
        cos_fold = math.cos(_FOLD_ANGLE)
        for r in range(_SPLIT_ROUNDS):
            if self.stopped:
                break
            if dirty.size == 0:
                if confirming:
                    break
                dirty, confirming = np.arange(len(faces)), True
            n = len(self.rest)
            fd = faces[dirty]
            a = fd.ravel()
            b = fd[:, [1, 2, 0]].ravel()
            d = self.deformed
            length = _norm(d[b] - d[a])
            measured = length if weight is None else length * 0.5 * (weight[a] + weight[b])
            vf = _unit(vns[fd])  # corner normals of the faces examined, (k, 3, 3)
            cos = np.einsum("ij,ij->i", vf.reshape(-1, 3), vf[:, [1, 2, 0]].reshape(-1, 3))
            gen = np.maximum(self.gen[a], self.gen[b])
            # Faces of M' folded over (against their corners' normals) split like bent edges.
            fu = _unit(_face_normals(d, fd))
            c3 = np.einsum("fkj,fj->fk", vf, fu)
            fold = np.minimum(np.minimum(c3[:, 0], c3[:, 1]), c3[:, 2]) < cos_fold
            self.check()
            bent = (cos < self.cos_max) | np.repeat(fold, 3)
            if self.labels is not None:
                bent |= self.labels[a] != self.labels[b]
            bent &= (length > 2.0 * s.min_edge) & (gen < _MAX_ANGLE_GENERATION)
            # A face bisects its longest edge in M' (where f shears, the rest triangles then
            # grow thin across the shear instead of being refined evenly in every direction,
            # which costs the square of the shear in vertices; the other long edges become the
            # longest of the children later) and its longest edge in M (where f scrambles
            # triangles, close to a vortex axis, the rest triangles must still shrink; see the
            # closure below). Split decisions use the measured length, and never let a plain
            # length exceed max_edge.
            m3 = np.maximum(measured, length).reshape(-1, 3)
            r3 = _norm(self.rest[b] - self.rest[a]).reshape(-1, 3)
            rows = np.arange(len(m3))
            lm, lr = np.argmax(m3, axis=1), np.argmax(r3, axis=1)
            # Where the face is folded in M', or its M'-longest edge is short in M, bisecting
            # that edge would not shrink the rest triangle: the M-longest is split alone.
            use_m = ~fold & (r3[rows, lm] >= 0.5 * r3[rows, lr])
            use_m |= m3[rows, lr] <= s.max_edge  # ... unless nothing else would be split
            longest = np.zeros(m3.shape, dtype=bool)
            longest[rows[use_m], lm[use_m]] = True
            longest[rows, lr] = True
            long = m3.ravel() > s.max_edge
            long &= longest.ravel() & (gen < _MAX_LENGTH_GENERATION)
            mark = long | bent
            mark &= r3.ravel() > self.rest_floor
            if not mark.any():
                dirty = dirty[:0]
                continue
            confirming = False
            # The split edges as a mask over the edge table (the closure grows it).
            topo = _Topology.build(faces, n)
            self.check()
            split = np.zeros(len(topo.keys), dtype=bool)
            split[topo.face_edge[dirty].ravel()[mark]] = True
            bent_edge = np.zeros(len(topo.keys), dtype=bool)
            bent_edge[topo.face_edge[dirty].ravel()[bent & mark]] = True
            # The edge each face's closure cuts (-1: none), judged once per face and round.
            closure = np.full(len(faces), -2, dtype=np.int64)
            for _ in range(_CLOSURE_ROUNDS):
                # Every face with a split edge (both sides of it: no cracks) ...
                aff = np.flatnonzero(_any_corner(split, topo.face_edge))
                # ... also bisects its longest edge in M (Rivara's closure): forced cuts of
                # short sides would otherwise build fans of medians that never shrink, where
                # f scrambles the faces, or where angle and colour splits cut the same fan
                # again and again. A calm face (f stretches its edges alike, none is bent)
                # needs no closure: its edges' lengths in M' follow M, so it is refined where
                # it is long, and forced cuts there only made edges that were collapsed again.
                new = aff[closure[aff] == -2]
                f3 = faces[new]
                r3 = _norm(self.rest[f3[:, [1, 2, 0]]] - self.rest[f3])
                stretch = _norm(self.deformed[f3[:, [1, 2, 0]]] - self.deformed[f3])
                stretch /= np.maximum(r3, np.finfo(np.float64).tiny)
                calm = stretch.max(axis=1) < _CALM * stretch.min(axis=1)
                calm &= ~bent_edge[topo.face_edge[new]].any(axis=1)
                closure[new] = np.where(calm, -1, topo.face_edge[new, np.argmax(r3, axis=1)])
                need = closure[aff]
                need = need[need >= 0]
                need = need[~split[need]]
                if need.size == 0:
                    break
                split[need] = True
            else:
                aff = np.flatnonzero(_any_corner(split, topo.face_edge))  # closure cut short
            keys = topo.keys[split]  # sorted: the new vertices are numbered in key order
            h = np.flatnonzero(split[topo.face_edge].ravel())
            pos = (np.cumsum(split) - 1)[topo.face_edge.ravel()[h]]
            if keys.size > s.max_vertices - n:
                self.stopped = True
                break
            ea, eb = keys // n, keys % n
            self.check()
            mid_rest, mid_def = self.new_points(0.5 * (self.rest[ea] + self.rest[eb]),
                                                self.owner[ea])
            fm = np.full((aff.size, 3), -1, dtype=np.int64)
            fm[np.searchsorted(aff, h // 3), h % 3] = n + pos
            self.rest = np.concatenate([self.rest, mid_rest])
            self.deformed = np.concatenate([self.deformed, mid_def])
            if self.labels is not None:
                self.labels = np.concatenate(
                    [self.labels, self.labels_of(mid_rest, self.owner[ea])])
            self.owner = np.concatenate([self.owner, self.owner[ea]])
            self.keep = np.concatenate([self.keep, np.full(keys.size, self.keep_new)])
            self.gen = np.concatenate(
                [self.gen, np.maximum(self.gen[ea], self.gen[eb]) + 1])
            if weight is not None:
                weight = np.concatenate([weight, 0.5 * (weight[ea] + weight[eb])])
            parents = faces[aff]
            children = self._split_faces(parents, fm, self.deformed)
            self.check()
            vns = np.concatenate([vns, np.zeros((keys.size, 3))])
            n2 = len(self.rest)
            vns += _normal_sums(children, _face_normals(self.deformed, children), n2)
            vns -= _normal_sums(parents, _face_normals(self.deformed, parents), n2)
            alive = np.ones(len(faces), dtype=bool)
            alive[aff] = False
            faces = np.concatenate([faces[alive], children])
            self.faces = faces
            # The new faces, and every face whose corners' normals the split changed.
            touched = np.zeros(n2, dtype=bool)
            touched[parents.ravel()] = True
            dirty = np.flatnonzero(_any_corner(touched, faces))
            self.split_touched = np.concatenate(
                [self.split_touched, np.ones(keys.size, dtype=bool)])
            self.split_touched[parents.ravel()] = True
            total += int(keys.size)
            self.splits += int(keys.size)
            self.report(base + span * (1 - 0.5 ** (r + 1)), f"split {keys.size} edges")
        self.changed = np.zeros(len(self.rest), dtype=bool)  # judged from here on
        return total

    def curvature_weights(self, faces: ArrayI) -> ArrayF:
        """Per-vertex curvature weights of the curvature-weighted edge length."""
        topo = _Topology.build(faces, len(self.rest))
        vn = _vertex_normals(self.deformed, faces)
        length, _, cos = self.edge_measures(topo, vn)
        return _curvature_weights(topo.edges, length, cos, len(self.rest))

    @staticmethod
    def _split_faces(faces: ArrayI, fm: ArrayI, d: ArrayF) -> ArrayI:
        """Crack-free 1-to-2, 1-to-3 and 1-to-4 templates; ``fm[f, k]`` splits edge k or is -1.

        A face with two split edges leaves a quad; it is cut along the diagonal that gives
        the larger minimum angle in M'.
        """
        split = fm >= 0
        ns = split.sum(axis=1)
        out = [faces[ns == 0]]
        rows = np.arange(3)
        # One split: rotate it to edge 0 = (v0, v1); triangles (v0, m, v2), (m, v1, v2).
        f1 = np.flatnonzero(ns == 1)
        if f1.size:
            r = np.argmax(split[f1], axis=1)
            idx = (r[:, None] + rows) % 3
            v = np.take_along_axis(faces[f1], idx, 1)
            m = fm[f1, r]
            out += [np.stack([v[:, 0], m, v[:, 2]], 1), np.stack([m, v[:, 1], v[:, 2]], 1)]
        # Two splits: rotate the unsplit edge to edge 2 = (v2, v0).
        f2 = np.flatnonzero(ns == 2)
        if f2.size:
            u = np.argmin(split[f2], axis=1)
            idx = (u[:, None] + 1 + rows) % 3
            v = np.take_along_axis(faces[f2], idx, 1)
            mm = np.take_along_axis(fm[f2], idx, 1)
            m0, m1 = mm[:, 0], mm[:, 1]
            v0, v2 = v[:, 0], v[:, 2]
            # Quad (v0, m0, m1, v2): diagonal v0-m1 or m0-v2, whichever gives better triangles.
            qa = np.minimum(_min_angles(d[v0], d[m0], d[m1]), _min_angles(d[v0], d[m1], d[v2]))
            qb = np.minimum(_min_angles(d[v0], d[m0], d[v2]), _min_angles(d[m0], d[m1], d[v2]))
            first = (qa >= qb)[:, None]
            t1 = np.where(first, np.stack([v0, m0, m1], 1), np.stack([v0, m0, v2], 1))
            t2 = np.where(first, np.stack([v0, m1, v2], 1), np.stack([m0, m1, v2], 1))
            out += [np.stack([m0, v[:, 1], m1], 1), t1, t2]
        f3 = np.flatnonzero(ns == 3)
        if f3.size:
            v, m = faces[f3], fm[f3]
            out += [
                np.stack([v[:, 0], m[:, 0], m[:, 2]], 1),
                np.stack([v[:, 1], m[:, 1], m[:, 0]], 1),
                np.stack([v[:, 2], m[:, 2], m[:, 1]], 1),
                m.copy(),
            ]
        return np.concatenate(out).astype(np.int64, copy=False)

    # ---------------------------------------------------------------- collapse

    def collapse_round(self, rejected_keys: ArrayI) -> tuple[int, ArrayI]:
        """One round of independent collapses; returns the count and the rejected edge keys.

        ``rejected_keys`` are edge keys (``lo * N + hi`` with the current N) not to retry.
        """
        n = len(self.rest)
        faces = self.faces
        none = np.empty(0, np.int64)
        if not len(faces) or (self.dirty_c is not None and not self.dirty_c.any()):
            return 0, none  # nothing changed since every edge was judged
        # (curvature weights are relative to the mean over the mesh: no region then)
        if self.dirty_c is not None and not self.s.curvature_weighted:
            region = _region_faces(faces, self.dirty_c)
            if region is not None:
                faces = faces[region]
        topo = _Topology.build(faces, n)
        self.check()
        vn = _vertex_normals(self.deformed, faces)
        self.check()
        length, measured, cos = self.edge_measures(topo, vn)
        s = self.s
        short = measured < s.min_edge
        flat = (cos > self.cos_min) & (length < 0.5 * s.max_edge)
        e = topo.edges
        free = ~self.keep[e[:, 0]] & ~self.keep[e[:, 1]]
        cand = np.flatnonzero((short | flat) & (topo.count <= 2) & free)
        dirty = self.dirty_c
        self.dirty_c = np.zeros(n, dtype=bool)
        if dirty is not None and cand.size:
            # Nothing around a clean edge changed since it was last judged.
            cand = cand[dirty[e[cand, 0]] | dirty[e[cand, 1]]]
        if rejected_keys.size and cand.size:
            cand = cand[~np.isin(topo.keys[cand], rejected_keys, assume_unique=False)]
        if cand.size == 0:
            return 0, none
        self.check()
        ends = np.zeros(n, dtype=bool)
        ends[e[cand].ravel()] = True
        feat, cls = self.features(topo, ends)
        ptr, nbr = topo.vertex_neighbours()
        self.check()
        valence = np.diff(ptr)
        bnd_v = np.zeros(n, dtype=bool)
        bnd_v[topo.edges[topo.count == 1].ravel()] = True
        a, b = topo.edges[cand, 0], topo.edges[cand, 1]
        fe = feat[cand]
        # Which targets keep the rest surface's features: a corner never moves, a vertex on a
        # feature line only slides along it (so two lines are never pinched together).
        ca, cb = cls[a], cls[b]
        allow_mid = ((ca == 0) & (cb == 0)) | ((ca == 1) & (cb == 1) & fe)
        allow_a = (cb == 0) | ((cb == 1) & fe)  # b moves onto a
        allow_b = (ca == 0) | ((ca == 1) & fe)  # a moves onto b
        ok = allow_mid | allow_a | allow_b
        # Topology: the link condition, no valence-2 (or boundary valence-1) vertex left behind.
        ra, pa = _ragged(ptr, a)
        rb, pb = _ragged(ptr, b)
        both = np.concatenate([ra * np.int64(n) + nbr[pa], rb * np.int64(n) + nbr[pb]])
        both.sort()
        dup = both[1:][both[1:] == both[:-1]] // n
        common = np.bincount(dup, minlength=cand.size)
        ok &= common == topo.count[cand]
        o1 = _opposite(faces, topo.he1[cand])
        ok &= valence[o1] >= np.where(bnd_v[o1], 3, 4)
        h2 = topo.he2[cand]
        o2 = _opposite(faces, np.maximum(h2, 0))
        ok &= (h2 < 0) | (valence[o2] >= np.where(bnd_v[o2], 3, 4))
        # Two boundary vertices joined by an interior edge would pinch the surface.
        ok &= ~(bnd_v[a] & bnd_v[b] & (topo.count[cand] == 2))
        bad_topo = topo.keys[cand[~ok]]
        keep = np.flatnonzero(ok)
        self.check()
        cand, a, b = cand[keep], a[keep], b[keep]
        allow = np.stack([allow_mid[keep], allow_a[keep], allow_b[keep]])
        if cand.size == 0:
            return 0, bad_topo
        # Independent set by priority (shortest first): claim the closed 1-rings of a and b.
        order = np.argsort(measured[cand], kind="stable")
        rank = np.empty(cand.size, dtype=np.int64)
        rank[order] = np.arange(cand.size)
        ra, pa = _ragged(ptr, a)
        rb, pb = _ragged(ptr, b)
        rows = np.arange(cand.size, dtype=np.int64)
        claim_row = np.concatenate([rows, rows, ra, rb])
        claim_item = np.concatenate([a, b, nbr[pa], nbr[pb]])
        win = _greedy_independent(rank, claim_row, claim_item, cand.size)
        self.dirty_c[a[~win]] = True  # not judged yet: retry next round
        self.dirty_c[b[~win]] = True
        sel = np.flatnonzero(win)
        cand, a, b, allow = cand[sel], a[sel], b[sel], allow[:, sel]
        self.check()
        # Candidate targets: the (projected) midpoint, or either end point.
        mids = np.flatnonzero(allow[0])
        mr, md = self.new_points(0.5 * (self.rest[a[mids]] + self.rest[b[mids]]),
                                 self.owner[a[mids]])
        k = cand.size
        tr = np.stack([np.zeros((k, 3)), self.rest[a], self.rest[b]])  # (3, k, 3)
        td = np.stack([np.zeros((k, 3)), self.deformed[a], self.deformed[b]])
        tr[0, mids], td[0, mids] = mr, md
        tl = None
        if self.labels is not None:
            tl = np.stack([self.labels[a], self.labels[a], self.labels[b]])
            tl[0, mids] = self.labels_of(mr, self.owner[a[mids]])
        valid = allow & self._collapse_geometry(faces, a, b, tr, td, allow, vn, tl)
        self.check()
        choice = np.argmax(valid, axis=0)
        good = valid[choice, np.arange(k)]
        rej = topo.keys[cand[~good]]
        g = np.flatnonzero(good)
        if g.size == 0:
            return 0, np.concatenate([bad_topo, rej])
        a, b, c = a[g], b[g], choice[g]
        self.gen[a] = np.maximum(self.gen[a], self.gen[b])
        self.rest[a] = tr[c, g]
        if tl is not None:
            self.labels[a] = tl[c, g]
        self.deformed[a] = td[c, g]
        remap = np.arange(n, dtype=np.int64)
        remap[b] = a
        nf = remap[self.faces]
        alive = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 2] != nf[:, 0])
        self.faces = nf[alive]
        moved = np.zeros(n, dtype=bool)
        moved[a] = True
        touched = self.faces[_any_corner(moved, self.faces)].ravel()
        self.mark_dirty(touched)
        self.collapses += int(g.size)
        # Rejected keys refer to the current numbering; collapses keep it (compaction is later).
        return int(g.size), np.concatenate([bad_topo, rej])

    def _collapse_geometry(
        self, faces: ArrayI, a: ArrayI, b: ArrayI, tr: ArrayF, td: ArrayF,
        allow: NDArray[np.bool_], vn: ArrayF, tl: ArrayI | None = None,
    ) -> NDArray[np.bool_]:
        """(3, k) validity of collapsing ``a``-``b`` to each of the targets ``tr``/``td``.

        A target is valid when no surviving star face of M or M' degenerates or turns too far,
        no triangle of M' drops below the quality floor, and no edge from the new vertex would
        be split again (longer than ``max_edge``, or bent beyond ``max_angle`` while longer
        than ``2 * min_edge``). ``faces`` holds every face around ``a`` and ``b``; the edges
        are independent (no two share a vertex of their closed 1-rings), so a face touches the
        end points of one edge at most.
        """
        n = len(self.rest)
        k = a.size
        vrow = np.full(n, -1, dtype=np.int64)
        vrow[a] = np.arange(k)
        vrow[b] = np.arange(k)
        fv = faces[_any_corner(vrow >= 0, faces)]
        fr = vrow[fv]
        row = np.maximum(np.maximum(fr[:, 0], fr[:, 1]), fr[:, 2])
        hit = (fv == a[row][:, None]) | (fv == b[row][:, None])
        # Faces holding both end points disappear; every other star face appears exactly once.
        keep = hit.sum(axis=1) == 1
        row, fv, hit = row[keep], fv[keep], hit[keep]
        s = self.s
        valid = np.zeros((3, k), dtype=bool)
        p_r = self.rest[fv]
        p_d = self.deformed[fv]
        old_r = _cross(p_r[:, 1] - p_r[:, 0], p_r[:, 2] - p_r[:, 0])
        old_d = _cross(p_d[:, 1] - p_d[:, 0], p_d[:, 2] - p_d[:, 0])
        old_q = _min_angles(p_d[:, 0], p_d[:, 1], p_d[:, 2])
        star_q = np.full(k, np.inf)
        np.minimum.at(star_q, row, old_q)
        floor_q = np.minimum(star_q, _COLLAPSE_MIN_QUALITY)[row]
        cos_r, cos_d = math.cos(_REST_NORMAL_TOL), math.cos(_DEFORMED_NORMAL_TOL)
        hit3 = hit[..., None]
        other_n = vn[fv]  # (m, 3, 3) current vertex normals of the star faces' corners
        for opt in range(3):
            live = allow[opt, row]
            if not live.any():
                continue
            rr, hh, h3 = row[live], hit[live], hit3[live]
            qr = np.where(h3, tr[opt, rr][:, None, :], p_r[live])
            qd = np.where(h3, td[opt, rr][:, None, :], p_d[live])
            fails = np.zeros(rr.size, dtype=bool)
            nn_d = None
            for q, old, cmin in ((qr, old_r[live], cos_r), (qd, old_d[live], cos_d)):
                nn = _cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
                ed = q - q[:, [1, 2, 0]]
                l2 = np.einsum("fij,fij->f", ed, ed)
                area2 = _norm(nn)
                lo = _norm(old)
                fails |= area2 <= _DEGENERATE * l2
                dot = np.einsum("ij,ij->i", nn, old)
                fails |= (lo > 0) & (dot < cmin * area2 * lo)
                nn_d = nn
            fails |= _min_angles(qd[:, 0], qd[:, 1], qd[:, 2]) < floor_q[live]
            # The new vertex's normal in M', from its new star.
            nt = _unit(np.stack(
                [np.bincount(rr, weights=nn_d[:, j], minlength=k) for j in range(3)], axis=1))
            t = td[opt, rr]
            dist = _norm(qd - t[:, None, :])  # 0 at the new vertex itself
            cosn = np.einsum("fj,fij->fi", nt[rr], other_n[live])
            bent = cosn < self.cos_max
            if tl is not None:  # an edge across a colour boundary would be split again
                bent |= self.labels[fv[live]] != tl[opt, rr][:, None]
            resplit = (dist > s.max_edge) | ((dist > 2.0 * s.min_edge) & bent)
            fails |= (resplit & ~hh).any(axis=1)
            bad = np.bincount(rr[fails], minlength=k) > 0
            valid[opt] = allow[opt] & ~bad
        return valid

    # ---------------------------------------------------------------- flip

    def flip_round(self) -> int:
        """One round of independent edge flips that raise the minimum angle of M'."""
        faces = self.faces
        n = len(self.rest)
        if not len(faces) or (self.dirty_f is not None and not self.dirty_f.any()):
            return 0  # nothing changed since every edge was judged
        region = None if self.dirty_f is None else _region_faces(faces, self.dirty_f)
        if region is not None:
            faces = faces[region]
        topo = _Topology.build(faces, n)
        self.check()
        inner = np.flatnonzero(topo.count == 2)
        if inner.size == 0:
            return 0
        h1, h2 = topo.he1[inner], topo.he2[inner]
        f1 = h1 // 3
        # Face f1 runs a -> b -> c, face f2 runs b -> a -> d.
        flat = faces.ravel()
        va, vb = flat[h1], flat[3 * f1 + (h1 % 3 + 1) % 3]
        vc, vd = _opposite(faces, h1), _opposite(faces, h2)
        dirty = self.dirty_f
        self.dirty_f = np.zeros(n, dtype=bool)
        if dirty is not None:
            # The gain of a flip depends on its two faces only: judge edges near changes.
            live = dirty[va] | dirty[vb] | dirty[vc] | dirty[vd]
            inner, h1, h2, f1 = inner[live], h1[live], h2[live], f1[live]
            va, vb, vc, vd = va[live], vb[live], vc[live], vd[live]
            if inner.size == 0:
                return 0
        d = self.deformed
        pa, pb, pc, pd = d[va], d[vb], d[vc], d[vd]
        vn = _vertex_normals(d, faces)
        self.check()
        avg = _unit(vn[va] + vn[vb] + vn[vc] + vn[vd])

        def quality(p0: ArrayF, p1: ArrayF, p2: ArrayF) -> ArrayF:
            # Minimum angle, negative for a face folded against the local surface normal.
            q = _min_angles(p0, p1, p2)
            up = np.einsum("ij,ij->i", _cross(p1 - p0, p2 - p0), avg) > 0
            return np.where(up, q, -q)

        old_q = np.minimum(quality(pa, pb, pc), quality(pb, pa, pd))
        self.check()
        new_q = np.minimum(quality(pa, pd, pc), quality(pd, pb, pc))
        gain = new_q - old_q
        cand = np.flatnonzero((gain > _FLIP_GAIN) & (vc != vd))
        if cand.size == 0:
            return 0
        self.check()
        valence = np.bincount(topo.edges.ravel(), minlength=n)
        i = inner[cand]
        va, vb, vc, vd = va[cand], vb[cand], vc[cand], vd[cand]
        # Feature edges of the rest mesh (creases) are never flipped.
        ok = (valence[va] > 3) & (valence[vb] > 3) & ~self.creases(topo, i)
        ok &= ~topo.has_edge(vc, vd)
        # The new edge must not be split again.
        s = self.s
        new_len = _norm(d[vc] - d[vd])
        avg = avg[cand]
        cos_cd = np.einsum("ij,ij->i", vn[vc], vn[vd])
        same = cos_cd >= self.cos_max
        if self.labels is not None:
            same &= self.labels[vc] == self.labels[vd]
        ok &= (new_len <= s.max_edge) & ((new_len <= 2.0 * s.min_edge) | same)
        # M: the new faces keep the rest surface (the old normals). M': the new faces agree with
        # each other and with the vertex normals around (so a fold of M' may be flipped away).
        pa, pb, pc, pd = (self.rest[x] for x in (va, vb, vc, vd))
        o1, o2 = _unit(_cross(pb - pa, pc - pa)), _unit(_cross(pa - pb, pd - pb))
        n1, n2 = _unit(_cross(pd - pa, pc - pa)), _unit(_cross(pb - pd, pc - pd))
        dots = [np.einsum("ij,ij->i", x, y) for x, y in
                ((o1, o2), (n1, n2), (n1, o1), (n1, o2), (n2, o1), (n2, o2))]
        ok &= np.min(np.stack(dots), axis=0) >= math.cos(_REST_NORMAL_TOL)
        pa, pb, pc, pd = d[va], d[vb], d[vc], d[vd]
        n1, n2 = _unit(_cross(pd - pa, pc - pa)), _unit(_cross(pb - pd, pc - pd))
        dots = [np.einsum("ij,ij->i", x, y) for x, y in ((n1, n2), (n1, avg), (n2, avg))]
        ok &= np.min(np.stack(dots), axis=0) >= math.cos(_DEFORMED_NORMAL_TOL)
        cand, i = cand[ok], i[ok]
        va, vb, vc, vd = va[ok], vb[ok], vc[ok], vd[ok]
        if cand.size == 0:
            return 0
        order = np.argsort(-gain[cand], kind="stable")
        rank = np.empty(cand.size, dtype=np.int64)
        rank[order] = np.arange(cand.size)
        rows = np.arange(cand.size, dtype=np.int64)
        fa, fb = topo.he1[i] // 3, topo.he2[i] // 3
        win = _greedy_independent(rank, np.concatenate([rows, rows]),
                                  np.concatenate([fa, fb]), cand.size)
        # Two flips creating the same new edge: drop both.
        key = np.minimum(vc, vd) * np.int64(n) + np.maximum(vc, vd)
        wk = key[win]
        uniq, cnt = np.unique(wk, return_counts=True)
        win[win] &= np.isin(wk, uniq[cnt == 1])
        self.dirty_f[va[~win]] = True  # not flipped this round: retry next round
        self.dirty_f[vb[~win]] = True
        w = np.flatnonzero(win)
        if w.size == 0:
            return 0
        fa, fb = fa[w], fb[w]
        if region is not None:
            fa, fb = region[fa], region[fb]
        new = self.faces.copy()
        new[fa] = np.stack([va[w], vd[w], vc[w]], 1)
        new[fb] = np.stack([vd[w], vb[w], vc[w]], 1)
        self.faces = new
        self.mark_dirty(np.concatenate([va[w], vb[w], vc[w], vd[w]]))
        self.flips += int(w.size)
        return int(w.size)

    # ---------------------------------------------------------------- driver

    def compact(self) -> None:
        """Drop vertices no face uses (left behind by collapses)."""
        n = len(self.rest)
        used = np.zeros(n, dtype=bool)
        used[self.faces.ravel()] = True
        if used.all():
            return
        new_index = np.cumsum(used) - 1
        self.faces = new_index[self.faces]
        self.rest = self.rest[used]
        self.deformed = self.deformed[used]
        self.owner = self.owner[used]
        if self.labels is not None:
            self.labels = self.labels[used]
        if self.changed is not None:
            self.changed = self.changed[used]
        self.gen = self.gen[used]
        self.keep = self.keep[used]

    def long_edges(self) -> int:
        """Number of edges of M' longer than ``max_edge``."""
        if not len(self.faces):
            return 0
        topo = _Topology.build(self.faces, len(self.rest))
        e = topo.edges
        return int(np.count_nonzero(
            _norm(self.deformed[e[:, 1]] - self.deformed[e[:, 0]]) > self.s.max_edge))

    def run(self) -> tuple[int, bool]:
        """Split, then collapse and flip rounds, until a pass changes nothing."""
        converged = False
        passes = 0
        settled = False
        self.report(0.0, "remeshing")
        self.compact()
        self.split_phase(0.0, 0.25)
        for p in range(self.max_passes):
            passes = p + 1
            base = 1.0 - 0.5 ** (p + 1)
            span = 0.5 ** (p + 2)
            if self.stopped:
                break
            # The first pass judges every edge; later ones only around the last split phase's
            # work (everything else was judged before and has not changed since).
            around = None if p == 0 or not settled else self.split_touched
            self.dirty_c = None if around is None else around.copy()
            self.dirty_f = None if around is None else around.copy()
            rejected = np.empty(0, np.int64)
            settled = False
            for r in range(_COLLAPSE_ROUNDS):
                done, rej = self.collapse_round(rejected)
                if rej.size:
                    rejected = np.concatenate([rejected, rej])
                flipped = self.flip_round()
                self.report(base + span * (1 - 0.5 ** (r + 1)) / 2,
                            f"pass {passes}: collapsed {done}, flipped {flipped} edges")
                if done == 0 and flipped == 0:
                    settled = True
                    break
            self.compact()
            self.keep_new = p >= 1  # from the third split phase on
            split = self.split_phase(base + span / 2, span / 2)
            if split == 0 and settled:
                converged = True
                break
        return passes, converged


def remesh(
    rest: ArrayF,
    deformed: ArrayF,
    faces: ArrayI,
    owner: NDArray[np.integer],
    evaluate: Evaluate,
    settings: RemeshSettings,
    *,
    project: Project | None = None,
    label: Label | None = None,
    progress: Progress | None = None,
    cancel: Callable[[], bool] | None = None,
    max_passes: int = 50,
    untangle: bool = True,
) -> RemeshResult:
    """Adaptively remesh a deformed mesh and its rest mesh together.

    Parameters
    ----------
    rest, deformed : (N, 3) float arrays
        Rest mesh M and deformed mesh M' = f(M), same connectivity.
    faces : (F, 3) int array
        Consistently oriented, edge-manifold triangles (several disjoint objects allowed).
    owner : (N,) int array
        Object id of each vertex; edges never join two objects.
    evaluate : callable
        ``evaluate(rest_points (K, 3), owner (K,)) -> (K, 3)``: maps new rest points through
        their objects' later tools. Called once per round.
    settings : RemeshSettings
    project : callable, optional
        ``project(rest_points, owner) -> rest_points`` on the exact primitive surfaces; identity
        when omitted (imported meshes).
    label : callable, optional
        ``label(rest_points, owner) -> int`` colour index of each point (solid patterns): edges
        whose ends differ are split while longer than ``2 * min_edge``, and no collapse or
        flip makes such an edge longer, so colour boundaries are resolved down to ``min_edge``.
    progress : callable, optional
        ``progress(fraction, message)``; fractions are nondecreasing and end at 1.0.
    cancel : callable, optional
        Polled between and within rounds; when it returns True, :class:`RemeshCancelled` is
        raised.
    max_passes : int
        Passes of split / collapse / flip before giving up (``converged`` is then False).
    untangle : bool
        At the end, retriangulate the cores where ``M'`` crosses itself because ``f`` swirls
        without bound (a vortex or shell axis through the surface; see
        :func:`marble_core.cores.untangle`). The points stay; only the connectivity changes.

    Returns
    -------
    RemeshResult
        Compact arrays (no unused vertices) and statistics.

    Raises
    ------
    RemeshCancelled
        When ``cancel()`` returned True.
    ValueError
        On inconsistent array shapes.
    """
    start = time.perf_counter()
    state = _Remesher(rest, deformed, faces, owner, evaluate, settings, project, progress,
                      cancel, max_passes, label)
    passes, converged = state.run()
    cores = tangled = 0
    if untangle and len(state.faces):
        state.report(state._fraction, "untangling singular cores")
        fixed = untangle_cores(state.deformed, state.faces, settings.max_edge, check=state.check)
        state.faces, cores, tangled = fixed.faces, fixed.cores, fixed.failed
    state.compact()
    long_edges = state.long_edges()
    result = RemeshResult(
        rest=state.rest,
        deformed=state.deformed,
        faces=state.faces,
        owner=state.owner,
        splits=state.splits,
        collapses=state.collapses,
        flips=state.flips,
        passes=passes,
        seconds=time.perf_counter() - start,
        stopped_by_max_vertices=state.stopped,
        converged=converged and not state.stopped and long_edges == 0,
        long_edges=long_edges,
        cores=cores,
        tangled=tangled,
    )
    state.report(1.0, "remeshing done")
    return result


def cores_note(cores: int, tangled: int) -> str:
    """What a status line adds about singular cores (``""`` when there were none)."""
    text = f", {cores} singular cores untangled" if cores else ""
    if tangled:
        text += f", {tangled} tangled cores left (no plane to untangle them over)"
    return text


# --------------------------------------------------------------------------- scenes


def scene_callbacks(scene: Any, backend: Any = None) -> tuple[Evaluate, Project]:
    """``evaluate`` and ``project`` callbacks of a :class:`~marble_core.scene.Scene`.

    ``evaluate`` maps points of object ``o`` through ``scene.tools[birth_o:]`` with the
    backend (default :class:`~marble_core.evaluate.NumpyBackend`). ``project`` puts points of
    spheres (and drops) and tori on their exact surfaces, points of a cylinder strictly
    between its caps on its side, and leaves boxes and imported meshes alone.
    """
    from . import primitives
    from .evaluate import NumpyBackend

    backend = backend or NumpyBackend()
    tools = list(scene.tools)
    births = np.array([o.birth for o in scene.objects], dtype=np.int32)
    shapes = [o.shape for o in scene.objects]

    def evaluate(points: ArrayF, owner: NDArray[np.int32]) -> ArrayF:
        return np.asarray(backend.deform(tools, points, births[owner]), dtype=np.float64)

    def project(points: ArrayF, owner: NDArray[np.int32]) -> ArrayF:
        out = np.array(points, dtype=np.float64, copy=True)
        if len(out) == 0:
            return out
        order = np.argsort(owner, kind="stable")
        ids, starts = np.unique(owner[order], return_index=True)
        for oid, idx in zip(ids, np.split(order, starts[1:]), strict=True):
            shape = shapes[int(oid)]
            kind = shape.kind
            p = out[idx]
            if kind == "sphere":
                out[idx] = primitives.project_sphere(p, shape.center, shape.radius)
            elif kind == "torus":
                out[idx] = primitives.project_torus(
                    p, shape.center, shape.axis, shape.major_radius, shape.minor_radius
                )
            elif kind == "cylinder":
                _, _, w = primitives.axis_frame(shape.axis)
                z = (p - np.asarray(shape.center)) @ w
                side = np.abs(z) < 0.5 * shape.height * (1.0 - 1e-9)
                proj = primitives.project_cylinder_side(p, shape.center, shape.axis,
                                                        shape.radius)
                out[idx] = np.where(side[:, None], proj, p)
        return out

    return evaluate, project


def pattern_label(patterns: list[Any]) -> Label | None:
    """The ``label`` callback of objects' solid patterns (``None`` entries: plain colour).

    Returns None when no object has a pattern (nothing to resolve).
    """
    from .pattern import pattern_index

    if all(p is None for p in patterns):
        return None
    # Distinct ranges per object are not needed (edges never join objects).

    def label(points: ArrayF, owner: NDArray[np.int32]) -> ArrayI:
        out = np.zeros(len(points), dtype=np.int64)
        for oid in np.unique(owner):
            pattern = patterns[int(oid)]
            if pattern is not None:
                sel = owner == oid
                out[sel] = pattern_index(pattern, points[sel])
        return out

    return label


def remesh_scene(
    scene: Any,
    backend: Any = None,
    settings: RemeshSettings | None = None,
    *,
    mesh: Any = None,
    **kw: Any,
) -> RemeshResult:
    """Remesh a whole :class:`~marble_core.scene.Scene` after deformation.

    Parameters
    ----------
    scene : Scene
    backend : DeformBackend, optional
        Default :class:`~marble_core.evaluate.NumpyBackend`.
    settings : RemeshSettings, optional
        Default: the session's ``remesh`` table with the scene's resolved edge bounds.
    mesh : SceneMesh, optional
        An already evaluated ``scene.evaluate(backend)`` (saves one deformation).
    **kw
        ``progress``, ``cancel``, ``max_passes`` of :func:`remesh`.
    """
    if settings is None:
        settings = RemeshSettings.from_session(
            getattr(scene.session, "remesh", None), scene.max_edge, scene.min_edge
        )
    evaluate, project = scene_callbacks(scene, backend)
    if mesh is None:
        mesh = scene.evaluate(backend)
    label = pattern_label([o.pattern for o in scene.objects])
    return remesh(mesh.rest, mesh.points, mesh.faces, mesh.object_id, evaluate, settings,
                  project=project, label=label, **kw)
