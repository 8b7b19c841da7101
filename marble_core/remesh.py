"""Adaptive remeshing of deformed meshes (the seed paper's Sect. 4), with a compiled core.

Two meshes share one connectivity: ``M``, the rest mesh, and ``M' = f(M)``, its image under
the object's later tools. Edges of ``M'`` that are too long, or across which the vertex normals
turn too much, are split at the midpoint of the *rest* edge (projected onto the exact primitive
surface where there is one), and the new vertex's deformed position is ``f`` of that point, so
refinement converges to ``f(S)`` rather than to the chords of the tessellation. Short or flat
edges are collapsed, and edges are flipped where that improves the minimum angle of ``M'``,
only where no face of ``M`` or ``M'`` flips or degenerates.

The local edits run sequentially in compiled code over a flat-array half-edge table
(:mod:`marble_core.remesh_kernels`, numba); this module drives them in rounds: each round
collects its candidates, evaluates ``f`` of all their new rest points in one batched
``evaluate`` call (so the deformation runs on the caller's backend, OpenCL included), then
applies them. Every edit marks the vertices it changed and each phase judges only there.
At the end, the cores where ``M'`` crosses itself because ``f`` swirls without bound (a vortex
or shell axis through the surface) are retriangulated (:mod:`marble_core.cores`).
:func:`remesh` is a pure function over arrays, so a GUI can run it in a worker thread
(``cancel`` and ``progress`` callbacks; the compiled kernels release the interpreter lock).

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
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from marble_core import remesh_kernels as K
from marble_core import threads
from marble_core.cores import folded_faces
from marble_core.cores import untangle as untangle_cores
from marble_core.meshutil import morton_codes
from marble_core.remesh_rules import MIN_REMESH_VERTICES, default_min_edge, min_edge_fits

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
    "warm_up",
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

# The local checks' limits live beside the code that applies them (remesh_kernels): a collapse
# or flip turns no face normal of M by more than 20° nor of M' by more than 30°, a collapse
# leaves no triangle of M' under 15° unless its star already was, a flip raises the smaller
# minimum angle of its pair by more than 0.5°; rest edges across which the rest normals turn
# by more than 30° (and boundary edges) are features: never flipped, a vertex on a feature
# line slides only along it, corners never move.

# A first refinement is handed over early, after the first split round that brings the
# splits to this fraction of the input's vertices (then again when the phase ends): the first
# round of an incremental remesh does most of the phase's splits, and its points are in after
# 3-12% of the remesh's time (its flips take most of the round's).
_EARLY_REFINED = 0.1
# Split rounds per split phase (one batched evaluate each).
_SPLIT_ROUNDS = 200
# Collapse rounds per pass (each judges only around the last round's collapses).
_COLLAPSE_ROUNDS = 16
# Flip sweeps per pass (the first over every edge, then around the last sweep's flips).
_FLIP_SWEEPS = 8
# Candidates per compiled call between two polls of ``cancel`` (about 10 ms of work each).
_SPLIT_CHUNK = 20_000
_COLLAPSE_CHUNK = 2_000
_FLIP_CHUNK = 5_000
_NORMAL_CHUNK = 50_000
_CLOSURE_CHUNK = 200_000  # faces popped by the split closure a call
# Entries per call of a chunked sort pass (about 10 ms), and the size below which one numpy
# sort is quicker than its passes (and short enough between polls).
_SORT_CHUNK = 1 << 17
_SORT_DIRECT = 1 << 17
# New rest points per evaluate call (bounds memory and the time between polls).
_BATCH = 16_384
_MIN_BATCH = 256
# Normal-driven (angle, colour and fold) splits stop at this generation of midpoints: where f
# crumples the surface (near a vortex axis) the normals never settle. A crease of f (a weld's
# plane) is followed down to edges of 2 * min_edge, never resolved further.
_MAX_ANGLE_GENERATION = 8
# A split owed to the vertex normals alone, of an edge shorter at rest than _FLAT_REST times
# max_edge (where f has stretched the rest mesh that much), is made only where f's midpoint of
# the edge lies off its chord in M' by at least _FLAT_SHARE of what a circular bend of
# max_angle would put it (a third: about 1% of the chord at 15 degrees). There, normals that
# differ across an edge along which f is flat come from the crumpled fans of a sheared,
# twisted region, not from a curve to resolve: on the app's incremental remeshes their splits
# cascaded for generations and were collapsed again (a line gesture on the worked rose: 50k
# splits and 47k collapses for 6k new vertices). Edges longer at rest are split as before: on
# a tessellation the test also skipped splits that kept a sharp fold of a narrow line tool
# from crossing itself (the rose demo at one resolution of six).
_FLAT_SHARE = 1.0 / 3.0
_FLAT_REST = 1.0 / 16.0
# Safety net for length-driven splits (generations of midpoints); edges left longer than
# max_edge are counted in RemeshResult.long_edges and the result is not converged.
_MAX_LENGTH_GENERATION = 64
# Safety net only: rest edges shorter than this times the rest scene's size are never split.
# (Near a vortex axis f is singular, but a rotation keeps the distance to the axis, so
# length-driven refinement terminates long before this.)
_REST_FLOOR = 1e-6
# Clamp of the normalised curvature weights of the curvature-weighted edge length.
_CURVATURE_CLAMP = (0.25, 4.0)
_WARM = False  # warm_up() ran in this process
# Work of a phase below which both halves run on the calling thread (a hand-over to the
# helper thread costs about 0.1 ms); the result is the same either way.
_THREAD_MIN = 4096
# _KEEP: vertices made by the split phases after the second are never collapsed, so what a
# collapse undid and a split redid cannot alternate for ever.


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
        than ``2 * min_edge`` (an edge shorter at rest than ``max_edge / 16`` only where f bends
        across it: see ``_FLAT_SHARE``).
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
        min_edge = default_min_edge(max_edge) if self.min_edge is None else float(self.min_edge)
        if not (math.isfinite(min_edge) and min_edge_fits(min_edge, max_edge)):
            raise ValueError(
                f"min_edge must be in (0, max_edge / 2) = (0, {max_edge / 2:g}), got {min_edge!r}"
            )
        for name in ("max_angle", "min_angle"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and 0 <= value <= 180):
                raise ValueError(f"{name} must be in [0, 180] degrees, got {value!r}")
        if not float(self.min_angle) < float(self.max_angle):
            raise ValueError("min_angle must be less than max_angle")
        if isinstance(self.max_vertices, bool) or int(self.max_vertices) < MIN_REMESH_VERTICES:
            raise ValueError(f"max_vertices must be an integer >= {MIN_REMESH_VERTICES}, "
                             f"got {self.max_vertices!r}")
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


# --------------------------------------------------------------------------- the driver


#: The per-vertex arrays of :class:`_Remesher` and the value of a row not yet used.
_VERTEX_ARRAYS = (("R", 0.0), ("D", 0.0), ("owner", 0), ("labels", 0), ("gen", 0),
                  ("weight", 1.0), ("vhe", -1), ("flags", 0), ("touched", K.ALL), ("vn", 0.0),
                  ("part", 0))


@dataclass(frozen=True)
class _Midpoints:
    """New points made for edges (one half-edge of each, increasing): rest, deformed,
    labels."""

    half_edges: ArrayI
    rest: ArrayF
    deformed: ArrayF
    labels: ArrayI


class _Remesher:
    """State of one :func:`remesh` call: the half-edge arrays of
    :mod:`marble_core.remesh_kernels`, grown by splits, compacted at the end."""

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
        refined: Callable[[RemeshResult], None] | None = None,
    ) -> None:
        rest = np.asarray(rest, dtype=np.float64)
        deformed = np.asarray(deformed, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        owner = np.asarray(owner, dtype=np.int32)
        n = len(rest)
        if rest.shape != (n, 3) or deformed.shape != (n, 3):
            raise ValueError("rest and deformed must both have shape (N, 3)")
        if owner.shape != (n,):
            raise ValueError(f"owner must have shape ({n},), got {owner.shape}")
        if faces.size and (faces.min() < 0 or faces.max() >= n):
            raise ValueError("faces refer to vertices out of range")
        self.evaluate = evaluate
        self.project = project
        # Colour index of every vertex (solid patterns): edges across a colour boundary are
        # split like bent ones, so boundaries are crisp.
        self.label_cb = label
        self.s = settings
        self.progress_cb = progress
        self.cancel_cb = cancel
        self.refined_cb = refined
        self.shown_splits = 0  # splits in the last refinement handed over (0: none yet)
        self.max_passes = int(max_passes)
        self._fraction = 0.0
        # New points a call of evaluate: fewer where the callback says one point costs more (a
        # long history; cancel is polled between calls). Fixed per call of remesh, so the same
        # input gives the same batches, and the same float32 origins on OpenCL.
        self.batch = int(min(_BATCH, max(_MIN_BATCH, getattr(evaluate, "batch", _BATCH))))
        self.cos_max = math.cos(math.radians(settings.max_angle))
        self.cos_min = math.cos(math.radians(settings.min_angle))
        # A circular arc whose end normals differ by theta: sagitta / chord = tan(theta / 4) / 2.
        self.flat_tol = _FLAT_SHARE * math.tan(math.radians(settings.max_angle) / 4) / 2
        size = float(np.linalg.norm(np.ptp(rest, axis=0))) if n else 0.0
        self.rest_floor = _REST_FLOOR * (size if size > 0 else settings.max_edge)
        self.splits = self.collapses = self.flips = 0
        self.stopped = False
        self.keep_new = False
        # Capacity grows geometrically; nv / nf count the used rows (dead ones included).
        self.nv, self.nf = n, len(faces)
        vcap, fcap = n + n // 2 + 16, len(faces) + len(faces) // 2 + 16
        self.R = np.zeros((vcap, 3))
        self.D = np.zeros((vcap, 3))
        self.R[:n], self.D[:n] = rest, deformed
        self.owner = np.zeros(vcap, np.int32)
        self.owner[:n] = owner
        self.labels = np.zeros(vcap, np.int64)
        if label is not None and n:
            self.labels[:n] = self.labels_of(rest, owner)
        self.gen = np.zeros(vcap, np.int32)
        self.weight = np.ones(vcap)
        self.F = np.full((fcap, 3), -1, np.int64)
        self.F[: self.nf] = faces
        opp, vhe, flags = K.build(faces, n)
        self.opp = np.full(3 * fcap, -1, np.int64)
        self.opp[: 3 * self.nf] = opp
        self.vhe = np.full(vcap, -1, np.int64)
        self.vhe[:n] = vhe
        self.flags = np.zeros(vcap, np.int8)
        self.flags[:n] = flags
        self.part = np.zeros(vcap, np.int8)  # the half of M' a vertex lies in (split_parts)
        # Which candidates must be judged again around each vertex (remesh_kernels.SPLIT ...).
        self.touched = np.full(vcap, K.ALL, np.uint8)
        # Unit vertex normals of M', kept current by refreshing the touched ones (NORMAL).
        self.vn = np.zeros((vcap, 3))
        self.vn[:n] = K.vertex_normals(self.F, self.nf, self.D, n)
        self.touched[:n] &= ~K.NORMAL
        K.pin_nonmanifold(self.F, self.nf, self.opp, self.vhe, n, self.flags)

    # ---------------------------------------------------------------- callbacks

    def labels_of(self, rest_pts: ArrayF, owner: NDArray[np.integer]) -> ArrayI:
        """Colour indices of rest points (the ``label`` callback)."""
        assert self.label_cb is not None
        out = np.asarray(self.label_cb(rest_pts, np.asarray(owner, dtype=np.int32)),
                         dtype=np.int64)
        if out.shape != (len(rest_pts),):
            raise ValueError(f"label returned shape {out.shape}, expected ({len(rest_pts)},)")
        return out

    def check(self) -> None:
        """Raise :class:`RemeshCancelled` when the ``cancel`` callback says so."""
        if self.cancel_cb is not None and self.cancel_cb():
            raise RemeshCancelled("remeshing cancelled")

    def both(self, first: Callable[[threads.Poll], Any], second: Callable[[threads.Poll], Any],
             work: int) -> tuple[Any, Any]:
        """``first(poll)`` here and ``second(poll)`` on the helper thread
        (:func:`marble_core.threads.in_two`; both here when ``work`` is small); the two must
        touch disjoint entries. A cancel stops the helper before it is raised."""
        return threads.in_two(first, second, self.check, threaded=work >= _THREAD_MIN)

    def halves(self, n: int, step: int, run: Callable[[int, int], Any]) -> list[Any]:
        """``run(lo, hi)`` over the chunks of ``range(n)`` (``step`` long), the second half of
        them on the helper thread (:meth:`both`), results in chunk order: for kernels whose
        chunks write disjoint entries, the result of one loop."""
        chunks = [(lo, min(n, lo + step)) for lo in range(0, n, step)]
        if len(chunks) == 1:  # one chunk: split it, so two threads share it
            chunks = [(0, n // 2), (n // 2, n)]
        mid = len(chunks) // 2

        def part(span: list[tuple[int, int]]) -> Callable[[Callable[[], None]], list[Any]]:
            def go(poll: Callable[[], None]) -> list[Any]:
                out = []
                for lo, hi in span:
                    out.append(run(lo, hi))
                    poll()
                return out
            return go

        a, b = self.both(part(chunks[:mid]), part(chunks[mid:]), n)
        return a + b

    def report(self, fraction: float, message: str) -> None:
        """Report nondecreasing progress, then poll ``cancel``."""
        self._fraction = max(self._fraction, min(1.0, fraction))
        if self.progress_cb is not None:
            self.progress_cb(self._fraction, message)
        self.check()

    def new_points(self, ea: ArrayI, eb: ArrayI) -> tuple[ArrayF, ArrayF, ArrayI]:
        """The midpoints of rest edges ``ea``-``eb``: projected, mapped through f and labelled,
        in batches of at most ``self.batch`` points (cancel is polled between batches; each
        batch's midpoints are made there, not all at once: at 2M splits that was 150 MB)."""
        k = len(ea)
        out_r = np.empty((k, 3))
        out_d = np.empty((k, 3))
        out_l = np.zeros(k, np.int64)
        lo = 0
        while lo < k:
            hi = min(k, lo + self.batch)
            a, b = ea[lo:hi], eb[lo:hi]
            p, o = 0.5 * (self.R[a] + self.R[b]), self.owner[a]
            if self.project is not None:
                p = np.asarray(self.project(p, o), dtype=np.float64)
            self.check()
            d = np.asarray(self.evaluate(p, o), dtype=np.float64)
            if d.shape != p.shape:
                raise ValueError(f"evaluate returned shape {d.shape}, expected {p.shape}")
            out_r[lo:hi], out_d[lo:hi] = p, d
            if self.label_cb is not None:
                out_l[lo:hi] = self.labels_of(p, o)
            self.check()
            lo = hi
        return out_r, out_d, out_l

    # ---------------------------------------------------------------- storage

    def grow(self, vertices: int, faces: int) -> None:
        """Make room for ``vertices`` more vertices and ``faces`` more faces."""
        need_v, need_f = self.nv + vertices, self.nf + faces
        # Never beyond what max_vertices allows (rows of deleted vertices count: a split needs
        # room below it, and adds at most two faces): at 2M vertices the 1.5x growth left up to
        # 1M rows and 2M faces unused, 200 MB.
        room = max(self.s.max_vertices - need_v, 0)
        if need_v > len(self.R):
            cap = max(need_v, min(len(self.R) * 3 // 2, need_v + room))
            for name, fill in _VERTEX_ARRAYS:
                setattr(self, name, self.regrown(getattr(self, name), cap, self.nv, fill))
        if need_f > len(self.F):
            cap = max(need_f, min(len(self.F) * 3 // 2, need_f + 2 * room))
            self.F = self.regrown(self.F, cap, self.nf, -1)
            self.opp = self.regrown(self.opp, 3 * cap, 3 * self.nf, -1)

    def regrown(self, old: NDArray[Any], cap: int, n: int, fill: Any) -> NDArray[Any]:
        """``old``'s first ``n`` rows in a new array of ``cap`` rows, the rest ``fill``, in
        chunks with polls between them (the arrays at 4M faces are 0.6 GB: 0.4 s to copy)."""
        new = np.empty((cap,) + old.shape[1:], dtype=old.dtype)
        for lo, hi in _spans(cap, self.check):
            if lo < n:
                new[lo:min(n, hi)] = old[lo:min(n, hi)]
            if hi > n:
                new[max(lo, n):hi] = fill
        return new

    def live(self) -> tuple[ArrayF, ArrayF, ArrayI, NDArray[np.int32]]:
        """Compact copies: rest, deformed, faces and owner."""
        # In chunks with polls between them: at 4M faces this took 0.3 s.
        parts = []
        used = np.zeros(self.nv, dtype=bool)
        for lo, hi in _spans(self.nf, self.check):
            f = self.F[lo:hi]
            f = f[f[:, 0] >= 0]
            used[f.ravel()] = True
            parts.append(f)
        idx = np.flatnonzero(used)
        del used
        remap = np.full(self.nv, -1, np.int64)
        remap[idx] = np.arange(idx.size)
        faces = np.empty((sum(len(f) for f in parts), 3), np.int64)
        at = 0
        while parts:
            f = parts.pop(0)
            faces[at:at + len(f)] = remap[f]
            at += len(f)
            self.check()
        del remap
        return (_gathered(self.R, idx, self.check), _gathered(self.D, idx, self.check), faces,
                _gathered(self.owner, idx, self.check))

    def release(self) -> None:
        """Drop the half-edge arrays once :meth:`live` has compacted them: the cores step
        after it needs the memory (at ``max_vertices`` they are about 0.6 GB)."""
        for name in [name for name, _ in _VERTEX_ARRAYS] + ["F", "opp"]:
            old = getattr(self, name)
            setattr(self, name, np.zeros((0,) + old.shape[1:], dtype=old.dtype))

    # ---------------------------------------------------------------- phases

    def normals(self) -> ArrayF:
        """The current unit vertex normals of M' (a view of the first ``nv`` rows)."""
        self.halves(self.nv, _NORMAL_CHUNK, lambda lo, hi: K.refresh_normals(
            self.F, self.opp, self.vhe, self.D, self.vn, self.touched, lo, hi))
        return self.vn[: self.nv]

    def weights(self) -> None:
        """Curvature weights of the current mesh (all ones unless curvature-weighted)."""
        if self.s.curvature_weighted:
            new = K.curvature_weights(self.F, self.nf, self.opp, self.D, self.nv,
                                      *_CURVATURE_CLAMP)
            # Over their mean: an edit anywhere changes every weight, and with it measured
            # lengths far from the edit, so the vertices whose weight changed are judged again
            # (else judging only around edits decides otherwise than judging everything).
            changed = (new != self.weight[: self.nv]) & (self.vhe[: self.nv] >= 0)
            self.touched[: self.nv][changed] |= K.SPLIT | K.COLLAPSE
            self.weight[: self.nv] = new

    def split_phase(self, base: float, span: float, first: bool = False) -> int:
        """Split rounds until no edge qualifies (one batched ``evaluate`` a round); in the
        ``first`` phase, a refinement is handed over once enough is split (see
        :func:`remesh`'s ``refined``)."""
        s = self.s
        total = 0
        early = _EARLY_REFINED * self.nv
        for r in range(_SPLIT_ROUNDS):
            if self.stopped:
                break
            self.weights()
            vn = self.normals()
            faces = self.around(K.SPLIT, K.STAR_FACES)
            mark = np.zeros(3 * self.nf, dtype=bool)
            kind = np.zeros(3 * self.nf, dtype=np.int8)
            marked, m = self.split_marks(faces, vn, mark, kind)
            # Not in a round that max_vertices cuts short (its longest edges at rest are split,
            # and refinement stops): there the test's points would be thrown away (the 2,500
            # swirls tested 1.7M edges, 10 s of f, in a round cut to 216k).
            room = s.max_vertices - self.nv
            tested = None
            if m <= room:
                m, tested = self.drop_flat(mark, kind, marked, m)
            del kind
            ea, eb, el, eh = self.split_edges(mark, marked, m)
            # Longest in M first, ties in half-edge order (rest lengths are positive: their
            # bits order as they do, inverted for descending; in place, in chunks: a fresh
            # array of millions takes tens of ms to touch).
            key = el.view(np.uint64)
            for lo, hi in _spans(key.size, self.check):
                np.invert(key[lo:hi], out=key[lo:hi])
            order = _sorted_order([eh.view(np.uint64), key], self.check)
            ea, eb = _gathered(ea, order, self.check), _gathered(eb, order, self.check)
            if tested is not None:
                eh = _gathered(eh, order, self.check)
            self.touched[: self.nv] &= ~K.SPLIT
            self.check()
            if ea.size == 0:
                break
            if ea.size > room:
                ea, eb, eh = ea[:max(room, 0)], eb[:max(room, 0)], eh[:max(room, 0)]
                self.stopped = True
                if ea.size == 0:
                    break
            self.grow(ea.size, 2 * ea.size)  # first: the old arrays go before the points come
            self.check()
            mr, md, ml = (self.new_points(ea, eb) if tested is None
                          else self.known_points(ea, eb, eh, tested))
            del tested
            for lo in range(0, ea.size, _SPLIT_CHUNK):
                self.nf, self.nv, done = K.apply_splits(
                    ea, eb, lo, min(ea.size, lo + _SPLIT_CHUNK), mr, md, ml, self.F, self.opp,
                    self.vhe, self.R, self.D, self.owner, self.labels, self.gen, self.flags,
                    self.weight, self.nf, self.nv, self.keep_new, self.touched)
                total += done
                self.check()
            count = ea.size
            del faces, ea, eb, el, eh, key, mark, marked, mr, md, ml, order  # not alive next round
            self.report(base + span * (1 - 0.6 ** (r + 1)), f"split {count} edges")
            # Before this round's flips: on the app's incremental remeshes they take most of
            # the round's time, and the surface shown has the new points either way.
            if first and self.shown_splits == 0 and total >= early and not self.stopped \
                    and self.refined_cb is not None:
                self.show_refined(self.splits + total)
            # Flips around the new vertices before the next round: bisecting the longest edge
            # of a thin triangle of M' makes a short edge that a collapse would undo.
            self.flip_phase(sweeps=2)
        self.splits += total
        return total

    def split_marks(self, faces: ArrayI, vn: ArrayF, mark: NDArray[np.bool_],
                    kind: NDArray[np.int8]) -> tuple[ArrayI, int]:
        """:func:`~marble_core.remesh_kernels.split_marks` over ``faces``: the marked
        half-edges ``marked[:m]``, in face order (room for a few more, for the closure), and
        in ``kind`` why (``HARD``, ``SOFT``)."""
        s = self.s

        def marks(lo: int, hi: int) -> ArrayI:
            # Each chunk lists its marks apart (a face marks only its own half-edges), in room
            # for all of its half-edges: split_marks then never grows it.
            out, k = K.split_marks(
                faces, lo, hi, self.F, self.opp, self.R, self.D, self.labels, self.gen,
                self.weight, vn, s.max_edge, s.min_edge, self.cos_max, self.rest_floor,
                _FLAT_REST * s.max_edge, _MAX_ANGLE_GENERATION, _MAX_LENGTH_GENERATION, mark,
                np.empty(3 * (hi - lo) + 16, np.int64), 0, kind, self.touched)
            return out[:k]

        lists = self.halves(faces.size, _NORMAL_CHUNK, marks)
        m = sum(x.size for x in lists)
        marked = np.empty(m + m // 4 + 16, np.int64)
        at = 0
        for x in lists:  # one at a time, polled: at 4M faces they are 10M entries
            marked[at:at + x.size] = x
            at += x.size
            self.check()
        return marked, m

    def drop_flat(self, mark: NDArray[np.bool_], kind: NDArray[np.int8], marked: ArrayI,
                  m: int) -> tuple[int, _Midpoints | None]:
        """Unmark the edges marked for their normals alone and short at rest (``kind`` ``SOFT``,
        neither side ``HARD``: see :func:`~marble_core.remesh_kernels.split_marks`) where f is
        flat across them: f's midpoint lies within ``flat_tol`` times the chord of the chord's
        midpoint in M' (see ``_FLAT_SHARE``). Compacts ``marked[:m]`` in place (before the
        closure: nothing is closed around a dropped mark); returns its new length and the
        midpoints made for the edges kept (:meth:`known_points`; None when none). The test
        reads only the edge's ends, so a dropped edge is dropped again until an edit there
        touches it: judging only around changes still decides as judging everything."""
        # Few, or none (one pass over an int8 a half-edge, in chunks: 12M at 4M faces).
        found = []
        for lo, hi in _spans(kind.size, self.check):
            hh = np.flatnonzero(kind[lo:hi] == K.SOFT) + lo
            if hh.size:
                t = self.opp[hh]
                tk = np.where(t >= 0, kind[np.maximum(t, 0)], 0)
                # Neither side hard; one entry per edge (the smaller where both are soft).
                found.append(hh[(tk != K.HARD) & ((tk != K.SOFT) | (hh < t))])
        h = np.concatenate(found) if found else np.zeros(0, np.int64)  # increasing
        del found
        if h.size == 0:
            return m, None
        flat_f = self.F.reshape(-1)
        a, b = np.empty_like(h), np.empty_like(h)
        for lo, hi in _spans(h.size, self.check):
            hh = h[lo:hi]
            a[lo:hi], b[lo:hi] = flat_f[hh], flat_f[hh - hh % 3 + (hh % 3 + 1) % 3]
        mr, md, ml = self.new_points(a, b)
        drop = np.empty(h.size, dtype=bool)
        for lo, hi in _spans(h.size, self.check):
            da, db = self.D[a[lo:hi]], self.D[b[lo:hi]]
            off = md[lo:hi] - 0.5 * (da + db)
            chord = db - da
            drop[lo:hi] = (np.einsum("ij,ij->i", off, off)
                           < self.flat_tol ** 2 * np.einsum("ij,ij->i", chord, chord))
        del a, b
        left = np.flatnonzero(~drop)
        known = None if left.size == 0 else _Midpoints(
            h[left], _gathered(mr, left, self.check), _gathered(md, left, self.check),
            _gathered(ml, left, self.check))
        gone = h[drop]
        del mr, md, ml, h, left, drop
        if gone.size == 0:
            return m, known
        mark[gone] = False
        twins = self.opp[gone]
        mark[twins[twins >= 0]] = False
        del gone, twins
        n = 0
        for lo, hi in _spans(m, self.check):  # in place: n never passes lo
            kept = marked[lo:hi][mark[marked[lo:hi]]]
            marked[n:n + kept.size] = kept
            n += kept.size
        return n, known

    def known_points(self, ea: ArrayI, eb: ArrayI, eh: ArrayI, known: _Midpoints
                     ) -> tuple[ArrayF, ArrayF, ArrayI]:
        """:meth:`new_points` of the edges ``ea``-``eb`` (half-edges ``eh``), those that
        :meth:`drop_flat` made this round taken from ``known`` (the same points: each point
        is made on its own; with a long history f costs the most, made once)."""
        k = len(ea)
        at = np.empty(k, np.int64)
        hk = known.half_edges
        for lo, hi in _spans(k, self.check):  # the listed half-edge, or its twin
            e = eh[lo:hi]
            pos = np.minimum(np.searchsorted(hk, e), hk.size - 1)
            got = np.where(hk[pos] == e, pos, -1)
            t = self.opp[e]
            pos = np.minimum(np.searchsorted(hk, t), hk.size - 1)
            at[lo:hi] = np.where((got < 0) & (t >= 0) & (hk[pos] == t), pos, got)
        rest = np.flatnonzero(at < 0)
        made = self.new_points(ea[rest], eb[rest])
        out = (np.empty((k, 3)), np.empty((k, 3)), np.empty(k, np.int64))
        at[rest] = -1 - np.arange(rest.size)  # -1 - its row in made
        del rest
        for lo, hi in _spans(k, self.check):  # in chunks: millions of rows at 4M faces
            sel = at[lo:hi]
            old = sel >= 0
            for arr, src, new in zip(out, (known.rest, known.deformed, known.labels), made,
                                     strict=True):
                part = arr[lo:hi]
                part[old] = src[sel[old]]
                part[~old] = new[-1 - sel[~old]]
        return out

    def split_edges(self, mark: NDArray[np.bool_], marked: ArrayI, m: int
                    ) -> tuple[ArrayI, ArrayI, ArrayF, ArrayI]:
        """The edges of a round's marked half-edges ``marked[:m]``, closed: their ends, rest
        lengths and half-edges (:func:`~marble_core.remesh_kernels.split_closure`, then
        :func:`~marble_core.remesh_kernels.split_list`), in calls of bounded work."""
        stack, top = np.empty(2 * m + 16, np.int64), 0
        for lo, hi in _spans(m, self.check):
            h = marked[lo:hi]
            sides = np.stack([h // 3, self.opp[h] // 3], axis=1).ravel()  # both, in order
            sides = sides[sides >= 0]  # (a boundary's missing twin: -1 // 3 is -1)
            stack[top:top + sides.size] = sides
            top += sides.size
        while top > 0:
            marked, m, stack, top = K.split_closure(self.F, self.opp, self.R, mark, marked, m,
                                                    stack, top, _CLOSURE_CHUNK, self.rest_floor)
            self.check()
        del stack
        ea, eb, eh = (np.empty(m, np.int64) for _ in range(3))
        el = np.empty(m)
        n = 0
        for lo, hi in _spans(m, self.check, _NORMAL_CHUNK):
            n = K.split_list(self.F, self.opp, self.R, mark, marked, lo, hi, ea, eb, el, eh, n)
        return ea[:n], eb[:n], el[:n], eh[:n]

    def collapse_pass(self) -> int:
        """Collapse short and flat edges, shortest first, where every check passes; rounds
        until none is left (a collapse can make its neighbours' edges collapsible)."""
        total = 0
        for _ in range(_COLLAPSE_ROUNDS):
            done = self.collapse_round()
            total += done
            if done == 0:
                break
        self.collapses += total
        return total

    def collapse_round(self) -> int:
        """One round of :meth:`collapse_pass` (one batched ``evaluate`` of midpoints)."""
        s = self.s
        self.weights()
        vn = self.normals()
        cls = np.full(self.nv, -1, np.int8)
        hs = self.around(K.COLLAPSE, K.STAR_EDGES)
        # (Both threads may fill one entry of the class cache, with the same value.)
        found = self.halves(hs.size, _SPLIT_CHUNK, lambda lo, hi: K.collapse_candidates(
            hs, lo, hi, self.F, self.opp, self.vhe, self.R, self.D, self.flags, self.weight,
            vn, cls, s.min_edge, s.max_edge, self.cos_min, self.touched))
        if not found:
            found.append(tuple(np.zeros(0, t) for t in (np.int64, np.int64, float, bool)))
        ea, eb, el, em = (np.concatenate([c[k] for c in found]) for k in range(4))
        order = np.argsort(el, kind="stable")  # shortest first
        ea, eb, em = ea[order], eb[order], em[order]
        self.touched[: self.nv] &= ~K.COLLAPSE
        self.check()
        if ea.size == 0:
            return 0
        mr = np.zeros((ea.size, 3))
        md = np.zeros((ea.size, 3))
        ml = np.zeros(ea.size, np.int64)
        m = np.flatnonzero(em)
        if m.size:
            mr[m], md[m], ml[m] = self.new_points(ea[m], eb[m])
        moved = np.zeros(self.nv, dtype=bool)

        def collapse(idx: ArrayI, which: int, poll: Callable[[], None]) -> tuple[int, ArrayI]:
            a, b, m, r, d, lab = (np.take(x, idx, axis=0) for x in (ea, eb, em, mr, md, ml))
            return _deferring(idx, _COLLAPSE_CHUNK, poll, lambda lo, hi, out: K.apply_collapses(
                a, b, m, r, d, lab, lo, hi, self.F, self.opp, self.vhe, self.R, self.D,
                self.labels, self.gen, self.flags, self.weight, vn, moved, s.min_edge,
                s.max_edge, self.cos_min, self.cos_max, self.touched, self.part, which, out))

        return self.in_parts(ea.size, ea[:: max(1, ea.size // 1024)],
                             lambda lo, hi: (self.part[ea[lo:hi]], self.part[eb[lo:hi]]),
                             collapse)

    def in_parts(self, n: int, sample: ArrayI,
                 ends: Callable[[int, int], tuple[NDArray[np.int8], ...]],
                 edit: Callable[[ArrayI, int, Callable[[], None]], tuple[int, ArrayI]]) -> int:
        """Edits of a list of ``n`` entries, in its order, by part (:meth:`split_parts` of the
        vertices ``sample``, a sample of the list's): ``edit(indices, part, poll)`` makes those
        of the entries ``indices`` that lie in ``part`` and returns (count, the indices it
        deferred). ``ends(lo, hi)``: the parts of the ends of entries ``lo:hi``. Entries with
        every end in part 0 go to one thread, in part 1 to the other; the rest and what the
        two deferred are edited after them, in list order, anywhere (``part`` -1). In chunks
        with polls between them (millions of entries at 4M faces)."""
        self.split_parts(sample)
        code = np.empty(n, np.int8)  # the entry's part, 2 for both
        for lo, hi in _spans(n, self.check):
            first, *others = ends(lo, hi)
            out = code[lo:hi]
            out[:] = first
            for other in others:
                out[other != first] = 2

        def part(which: int) -> Callable[[Callable[[], None]], int]:
            def go(poll: Callable[[], None]) -> int:
                done = 0
                for lo, hi in _spans(n, poll):
                    d, left = edit(np.flatnonzero(code[lo:hi] == which) + lo, which, poll)
                    code[left] = 2  # (the other thread reads only its own part's entries)
                    done += d
                return done
            return go

        done = sum(self.both(part(0), part(1), n))
        for lo, hi in _spans(n, self.check):
            done += edit(np.flatnonzero(code[lo:hi] == 2) + lo, -1, self.check)[0]
        return done

    def split_parts(self, work: ArrayI) -> None:
        """Part of each vertex, for one :meth:`in_parts`: the side of M' it lies on of a plane
        that halves the work, across the longest extent of the vertices ``work`` through their
        median there (see :func:`~marble_core.remesh_kernels.in_part`)."""
        d = self.D[: self.nv]
        sample = d[work]
        axis = int(np.argmax(np.ptp(sample, axis=0))) if len(sample) else 0
        cut = float(np.median(sample[:, axis])) if len(sample) else 0.0
        for lo, hi in _spans(self.nv, self.check):
            np.greater(d[lo:hi, axis], cut, out=self.part[lo:hi], casting="unsafe")

    def around(self, bit: int | np.integer, what: int | np.integer) -> NDArray[np.int64]:
        """The :func:`~marble_core.remesh_kernels.star` (``what``) of the vertices whose
        ``touched`` has ``bit``, increasing. Edges for collapses and faces for splits: every
        one when most vertices have the bit (cheaper than gathering them, and the same
        candidates, as the kernels re-check ``touched``); a flip sweep, which edits as it goes,
        always gets the edges as they were when it started."""
        verts = np.flatnonzero(self.touched[: self.nv] & bit)
        if what != K.STAR_LINKS and 4 * verts.size > self.nv:
            return np.arange(self.nf if what == K.STAR_FACES else 3 * self.nf, dtype=np.int64)
        seen = np.zeros(self.nf if what == K.STAR_FACES else 3 * self.nf, dtype=bool)
        # (The two threads may both list an element that both see unseen: np.unique.)
        parts = self.halves(verts.size, _SPLIT_CHUNK, lambda lo, hi: K.star(
            verts[lo:hi], self.F, self.opp, self.vhe, seen, what))
        if not parts:
            return np.zeros(0, np.int64)
        found = sum(p.size for p in parts)
        # ``seen`` marks exactly what star returned: its nonzeros are those, sorted, and
        # cheaper to read than a sort of many (0.2 s at 4M faces, between two polls).
        return np.flatnonzero(seen) if 16 * found > seen.size else np.unique(np.concatenate(parts))

    def flip_phase(self, sweeps: int = _FLIP_SWEEPS) -> int:
        """Sweeps of edge flips that raise the minimum angle of M', until none is left (or
        ``sweeps`` of them)."""
        vn = self.normals()
        total = 0
        for _ in range(sweeps):
            dirty = (self.touched[: self.nv] & K.FLIP) != 0
            hs = self.around(K.FLIP, K.STAR_LINKS)
            self.touched[: self.nv] &= ~K.FLIP
            done = self.flip_sweep(hs, vn, dirty)
            total += done
            if done == 0:
                break
        self.flips += total
        return total

    def flip_sweep(self, hs: ArrayI, vn: ArrayF, dirty: NDArray[np.bool_]) -> int:
        """One sweep of :func:`~marble_core.remesh_kernels.flip_sweep` over the half-edges
        ``hs``, by part (:meth:`in_parts`); returns the flips made."""
        s = self.s

        def flip(idx: ArrayI, which: int, poll: Callable[[], None]) -> tuple[int, ArrayI]:
            h = np.take(hs, idx)
            return _deferring(idx, _FLIP_CHUNK, poll, lambda lo, hi, out: K.flip_sweep(
                h, lo, hi, self.F, self.opp, self.vhe, self.R, self.D, self.labels, self.flags,
                vn, dirty, self.touched, s.max_edge, s.min_edge, self.cos_max, self.part, which,
                out))

        # By the part of the half-edge's origin (the kernel checks the other corners).
        flat = self.F.reshape(-1)
        return self.in_parts(hs.size, np.maximum(flat[hs[:: max(1, hs.size // 1024)]], 0),
                             lambda lo, hi: (self.part[np.maximum(flat[hs[lo:hi]], 0)],), flip)

    def show_refined(self, splits: int) -> None:
        """Hand the current mesh, ``splits`` made, to the ``refined`` callback."""
        assert self.refined_cb is not None
        rest, deformed, faces, owner = self.live()
        self.shown_splits = splits
        self.refined_cb(RemeshResult(rest=rest, deformed=deformed, faces=faces, owner=owner,
                                     splits=splits, flips=self.flips, passes=1,
                                     stopped_by_max_vertices=self.stopped))
        self.check()

    def run(self) -> tuple[int, bool]:
        """Split, collapse and flip passes until one changes nothing."""
        converged = False
        passes = 0
        self.report(0.0, "remeshing")
        for p in range(self.max_passes):
            passes = p + 1
            # The first pass does most of the work: it maps to the first 80% of the bar.
            base, span = (0.0, 0.8) if p == 0 else (0.8 + 0.15 * (1 - 0.5 ** (p - 1)),
                                                     0.15 * 0.5 ** p)
            self.keep_new = p >= 2  # from the third split phase on (see _KEEP)
            split = self.split_phase(base, 0.6 * span, first=p == 0)
            # Not when refinement stopped at max_vertices: the result follows at once, and a
            # display would take up to 4M faces twice.
            if p == 0 and self.splits > self.shown_splits and self.refined_cb is not None \
                    and not self.stopped:
                self.show_refined(self.splits)
            if self.stopped:
                break
            # Collapses and flips enable each other: alternate until neither finds work.
            collapsed = flipped = 0
            for _ in range(_COLLAPSE_ROUNDS):
                c = self.collapse_pass()
                self.report(base + 0.8 * span, f"pass {passes}: collapsed {c} edges")
                f = self.flip_phase()
                self.report(base + 0.9 * span, f"pass {passes}: flipped {f} edges")
                collapsed, flipped = collapsed + c, flipped + f
                if c == 0 and f == 0:
                    break
            self.report(base + span, f"pass {passes}: collapsed {collapsed}, flipped {flipped}")
            if split == 0 and collapsed == 0 and flipped == 0:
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
    refined: Callable[[RemeshResult], None] | None = None,
    local_order: bool = False,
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
        their objects' later tools. Called once per round, in batches of at most 16,384 points,
        or of its ``batch`` attribute where it has one (fewer where a point costs more).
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
    refined : callable, optional
        ``refined(result)``, called on the calling thread with the mesh refined so far, at
        most twice: after the first split round that brings the splits to a tenth of the
        input's vertices (before that round's flips), and after the first split phase when it
        split anything since; never where refinement stopped at ``max_vertices`` (the result
        then follows at once). A progressive display can show them while the rest runs: on
        the app's incremental remeshes the first comes after 3-12% of the time, the second
        after 20-40%. Each is compact, f-consistent, closed and manifold like the final mesh,
        but not yet cleaned up: short edges not collapsed, singular cores not untangled,
        ``converged`` False; the one after the phase has every edge of M' within ``max_edge``.
    local_order : bool
        Number the result's vertices along a space-filling (Morton) curve of M' and its faces
        by their lowest vertex (the result without it, renumbered), so neighbours lie close in
        memory. For a result that will be remeshed again (the app's incremental remeshes):
        the compiled kernels' accesses follow the numbering, and a remeshed mesh's own (its
        new points appended as made) made the next remesh 5-40% slower on the app's captured
        jobs. Costs a few sorts and gathers (about 80 ms at 240k faces).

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
                      cancel, max_passes, label, refined)
    passes, converged = state.run()
    rest_out, deformed_out, faces_out, owner_out = state.live()
    state.release()
    cores = tangled = 0
    if untangle and len(faces_out):
        state.report(state._fraction, "untangling singular cores")
        fixed = untangle_cores(deformed_out, faces_out, settings.max_edge, check=state.check)
        faces_out, cores, tangled = fixed.faces, fixed.cores, fixed.failed
        state.check()
    long_edges = _long_edges(deformed_out, faces_out, settings.max_edge, state.check)
    if local_order:  # last: the mesh is the one without it, renumbered
        rest_out, deformed_out, faces_out, owner_out = _local_order(
            rest_out, deformed_out, faces_out, owner_out, state.check)
    result = RemeshResult(
        rest=rest_out,
        deformed=deformed_out,
        faces=faces_out,
        owner=owner_out,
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


def _spans(n: int, check: Callable[[], None],
           size: int | None = None) -> Iterator[tuple[int, int]]:
    """The chunks ``(lo, hi)`` of ``range(n)`` (``_SORT_CHUNK`` long unless ``size``), with
    ``check`` called after each."""
    step = _SORT_CHUNK if size is None else size
    for lo in range(0, n, step):
        yield lo, min(n, lo + step)
        check()


def _deferring(idx: ArrayI, step: int, poll: Callable[[], None],
               run: Callable[[int, int, ArrayI], tuple[int, int]]) -> tuple[int, ArrayI]:
    """``run(lo, hi, deferred)`` of a kernel that edits entries ``lo:hi`` of a gathered list
    and writes the ones it defers into ``deferred``, returning (edits, deferred count), over
    chunks of ``step`` with ``poll`` after each; returns the edits and the deferred entries
    as indices of ``idx``."""
    deferred = np.empty(idx.size, np.int64)
    done = nd = 0
    for lo in range(0, idx.size, step):
        c, k = run(lo, min(idx.size, lo + step), deferred[nd:])
        done, nd = done + c, nd + k
        poll()
    return done, idx[deferred[:nd]]


def _sorted_order(keys: list[NDArray[np.uint64]], check: Callable[[], None], *,
                  direct: int | None = None) -> ArrayI:
    """``np.lexsort(keys)`` (the last key primary, a stable sort), in passes of bounded work
    with ``check`` between them: one sort of 5M split candidates took 0.4 s, a gap in the
    polls of ``cancel``. A stable LSD radix sort of 16-bit digits gives the same order; up to
    ``direct`` keys (default ``_SORT_DIRECT``), numpy sorts them at once."""
    n = keys[0].size
    if n <= (_SORT_DIRECT if direct is None else direct):
        return np.lexsort(keys).astype(np.int64, copy=False)
    order, out = np.empty(n, np.int64), np.empty(n, np.int64)
    for lo, hi in _spans(n, check):
        order[lo:hi] = np.arange(lo, hi)
        out[lo:hi] = 0  # touched here: a scatter's first chunk faulted it all in
    for key in keys:
        key = np.ascontiguousarray(key)
        counts = np.zeros((4, 1 << 16), np.int64)
        for lo, hi in _spans(n, check):
            K.radix_counts(key, lo, hi, counts)
        for d in range(4):
            if counts[d].max() == n:  # one digit everywhere: the pass would change nothing
                continue
            offsets = np.concatenate([[0], np.cumsum(counts[d][:-1])])
            for lo, hi in _spans(n, check):
                K.radix_scatter(key, order, lo, hi, 16 * d, offsets, out)
            order, out = out, order
    return order


def _local_order(rest: ArrayF, deformed: ArrayF, faces: ArrayI, owner: NDArray[np.int32],
                 check: Callable[[], None]) -> tuple[ArrayF, ArrayF, ArrayI, NDArray[np.int32]]:
    """The mesh renumbered: vertices along the Morton curve of ``deformed``, faces by their
    lowest vertex (in chunks with ``check`` between them, as every step at 4M faces)."""
    if len(rest) == 0:
        return rest, deformed, faces, owner
    # Per column: min(axis=0) of (N, 3) rows took 9x the time (67 ms at 2M vertices).
    lo = np.array([deformed[:, k].min() for k in range(3)])
    span = np.maximum(np.array([deformed[:, k].max() for k in range(3)]) - lo, 1e-300)
    check()
    codes = np.empty(len(rest), np.uint64)
    for a, b in _spans(len(rest), check):
        codes[a:b] = morton_codes(deformed[a:b], lo, span)
    order = _sorted_order([codes], check)
    del codes
    inverse = np.empty(len(order), np.int64)
    for a, b in _spans(len(order), check):
        inverse[order[a:b]] = np.arange(a, b)
    renumbered = _gathered(inverse, faces.ravel(), check).reshape(-1, 3)
    low = np.empty(len(renumbered), np.uint64)
    for a, b in _spans(len(renumbered), check):
        r = renumbered[a:b]  # (np.minimum of columns: min(axis=1) took 3x)
        low[a:b] = np.minimum(np.minimum(r[:, 0], r[:, 1]), r[:, 2])
    by_low = _sorted_order([low], check)
    return (_gathered(rest, order, check), _gathered(deformed, order, check),
            _gathered(renumbered, by_low, check), _gathered(owner, order, check))


def _gathered(values: NDArray[Any], order: ArrayI, check: Callable[[], None]) -> NDArray[Any]:
    """``values[order]``, in chunks with ``check`` between them."""
    out = np.empty((order.size,) + values.shape[1:], values.dtype)
    for lo, hi in _spans(order.size, check):
        # (np.take: a third of fancy indexing's time on rows of 3 here)
        np.take(values, order[lo:hi], axis=0, out=out[lo:hi])
    return out


def _long_edges(deformed: ArrayF, faces: ArrayI, max_edge: float,
                check: Callable[[], None] | None = None) -> int:
    """Number of edges of M' longer than ``max_edge`` (``check`` is called between chunks)."""
    poll = check or (lambda: None)
    keys = []
    for lo_f in range(0, len(faces), _NORMAL_CHUNK):
        f = faces[lo_f:lo_f + _NORMAL_CHUNK]
        a, b = f.ravel(), f[:, [1, 2, 0]].ravel()
        d = deformed[a] - deformed[b]
        long = np.einsum("ij,ij->i", d, d) > max_edge * max_edge
        if long.any():
            lo, hi = np.minimum(a[long], b[long]), np.maximum(a[long], b[long])
            keys.append(lo * np.int64(len(deformed)) + hi)
        poll()
    if not keys:
        return 0
    # Distinct keys, by a sort in passes: a remesh stopped at max_vertices has millions.
    key = np.concatenate(keys).view(np.uint64)
    del keys
    key = _gathered(key, _sorted_order([key], poll), poll)
    return 1 + sum(int(np.count_nonzero(key[lo + 1:hi + 1] != key[lo:hi]))  # neighbours differ
                   for lo, hi in _spans(key.size - 1, poll))


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel of the remesher; returns seconds.

    A remesh of a small stretched, labelled sphere runs every compiled path once. Call it in
    a background worker at start-up so the first real remesh does not wait for the compiler.
    With an empty cache a second process compiles half of the kernels meanwhile (11-17 s in
    all on a 2-core machine, against 18-28 s in one process); loading the cache takes 0.3-0.6 s.
    """
    from .primitives import icosphere, project_sphere

    global _WARM
    if _WARM:
        return 0.0  # this process has the kernels already
    start = time.perf_counter()
    helper = _compile_helper() if K.cache_is_cold() else None
    if helper is not None:
        # Two processes compile half each; this one then loads the helper's half from the cache.
        K.compile_kernels([k for k in K.SIGNATURES if k not in K.HELPER_KERNELS])
        try:
            helper.wait(timeout=300)
        except subprocess.TimeoutExpired:
            helper.kill()
    rest, faces = icosphere((0, 0, 0), 1.0, 0.6)
    stretch = np.array([1.6, 1.0, 0.7])
    for weighted in (False, True):
        remesh(rest, rest * stretch, faces, np.zeros(len(rest), np.int32),
               lambda p, o: p * stretch,
               RemeshSettings(max_edge=0.3, curvature_weighted=weighted),
               project=lambda p, o: project_sphere(p, (0, 0, 0), 1.0),
               label=lambda p, o: (p[:, 0] > 0).astype(np.int64), untangle=False)
    # The exact intersection test (the cores step), on two crossing triangles.
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]],
                    [[0.2, 0.2, -1], [0.3, 0.2, 1], [0.2, 0.4, 1]]], dtype=np.float64)
    planes = np.zeros((2, 5))
    K.cell_pair_hits(tri, planes, np.array([[0, 1, 2], [3, 4, 5]]), tri.min(axis=1),
                     tri.max(axis=1), np.array([0, 1]), np.array([0]), np.array([2]), 0, 1,
                     np.zeros(2, dtype=bool), False, np.array([0, -1]), np.zeros(1, dtype=bool))
    folded_faces(tri[0], np.array([[0, 1, 2]]), 0.5)
    K.simple_polygon(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
    K.vertex_faces(np.array([[0, 1, 2]]), 3)
    _sorted_order([np.arange(3, dtype=np.uint64)], lambda: None, direct=0)  # the radix kernels
    _WARM = True
    return time.perf_counter() - start


def _compile_helper() -> subprocess.Popen[bytes] | None:
    """A process compiling :data:`~marble_core.remesh_kernels.HELPER_KERNELS` into numba's
    cache (the same cache: this environment), or None where none can be started."""
    if getattr(sys, "frozen", False):
        return None  # sys.executable is the app itself, not an interpreter
    root = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}
    code = ("from marble_core.remesh_kernels import HELPER_KERNELS, compile_kernels; "
            "compile_kernels(HELPER_KERNELS)")
    try:
        return subprocess.Popen([sys.executable, "-c", code], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        return None


def cores_note(cores: int, tangled: int) -> str:
    """What a status line adds about singular cores (``""`` when there were none)."""
    text = f", {cores} singular {'core' if cores == 1 else 'cores'} untangled" if cores else ""
    if tangled:
        text += (f", {tangled} tangled {'core' if tangled == 1 else 'cores'} left (no plane to "
                 f"untangle {'it' if tangled == 1 else 'them'} over)")
    return text


# --------------------------------------------------------------------------- scenes
