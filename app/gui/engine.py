"""The evaluation engine behind the viewport (Qt-free).

:class:`SceneEngine` turns the document's current :class:`~marble_core.session.Session` into the
triangle mesh the viewport shows, and keeps it up to date *incrementally*:

- The rest mesh (tessellated objects, or the remesher's refined mesh) is rebuilt only when the
  objects change (an ``object`` or ``sphere`` step is added, removed, edited or toggled, or the
  tessellation resolution changes). Editing, reordering, toggling or appending tool steps keeps
  it, so a remeshed rest mesh survives later edits and live drags deform the *remeshed* rest
  points.
- Every tool step is in the evaluator's history, disabled ones with ``enabled=False``, so
  toggling a step or dragging a new last step re-evaluates only from that step (from the cached
  checkpoint before it).

Vertex normals for smooth shading are computed vectorised in float32 (:class:`FastNormals`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from marble_core import shapes
from marble_core.evaluate import NumpyBackend
from marble_core.meshutil import signed_volume
from marble_core.pattern import pattern_colors
from marble_core.scene import Scene, SceneMesh, object_births
from marble_core.session import ObjectStep, Session, SphereStep, Step
from marble_core.text import one_line
from marble_core.tools import Tool

__all__ = ["EngineStats", "FastNormals", "SceneEngine", "tool_steps_of"]


class FastNormals:
    """Area-weighted unit vertex normals of a fixed triangle connectivity, in float32.

    The vertex-face incidence is prepared once (a sparse matrix when scipy is available), so a
    call costs three gathers, a cross product and one sparse product: about 4 ms for 40k
    triangles and 25 ms for 250k on two cores.

    Parameters
    ----------
    faces : numpy.ndarray
        ``(M, 3)`` vertex indices, all in ``[0, n_points)``.
    n_points : int
        Number of vertices.
    """

    def __init__(self, faces: np.ndarray, n_points: int) -> None:
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        if len(f) and (f.min() < 0 or f.max() >= n_points):
            raise ValueError("face index out of range")
        self.n_points = int(n_points)
        m = len(f)
        # int32 gathers: half the memory a cached revision keeps (the undo cache holds more of
        # them), and np.take is no slower (than from contiguous int64; from strided columns of
        # the corners it was 3 ms slower a call at 236k faces, every frame of a drag).
        index = np.int32 if max(self.n_points, 3 * m) < 2**31 else np.int64
        self._f = [np.ascontiguousarray(f[:, i], dtype=index) for i in range(3)]
        self._flat: np.ndarray | None = None
        self._matrix: Any = None
        try:
            import scipy.sparse as sp

            # By column (a face's three corners), so the matrix is the corners as they are: a
            # CSR one from (row, column) pairs took 23 ms to sort at 236k faces, this 1 ms;
            # its product sums each vertex's faces in the same order (the same normals).
            self._matrix = sp.csc_matrix(
                (np.ones(3 * m, np.float32), np.ascontiguousarray(f, dtype=index).reshape(-1),
                 np.arange(0, 3 * m + 1, 3, dtype=index)),
                shape=(self.n_points, m),
            )
        except ImportError:  # pragma: no cover - scipy is a dependency; bincount fallback
            self._flat = f.ravel()

    @property
    def nbytes(self) -> int:
        """Memory held (for caches that are bounded in bytes)."""
        m = self._matrix
        size = sum(a.nbytes for a in self._f) + (0 if self._flat is None else self._flat.nbytes)
        if m is not None:
            size += m.data.nbytes + m.indices.nbytes + m.indptr.nbytes
        return size

    def face_normals(self, points: np.ndarray) -> np.ndarray:
        """Unnormalised face normals (length = twice the area), float32 ``(M, 3)``."""
        v = np.asarray(points, dtype=np.float32)
        a = np.take(v, self._f[0], axis=0)
        b = np.take(v, self._f[1], axis=0)
        c = np.take(v, self._f[2], axis=0)
        b -= a
        c -= a
        fn = np.empty_like(a)
        np.multiply(b[:, 1], c[:, 2], out=fn[:, 0])
        fn[:, 0] -= b[:, 2] * c[:, 1]
        np.multiply(b[:, 2], c[:, 0], out=fn[:, 1])
        fn[:, 1] -= b[:, 0] * c[:, 2]
        np.multiply(b[:, 0], c[:, 1], out=fn[:, 2])
        fn[:, 2] -= b[:, 1] * c[:, 0]
        return fn

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Unit vertex normals (zero for isolated vertices), float32 ``(N, 3)``."""
        fn = self.face_normals(points)
        if self._matrix is not None:
            n = np.asarray(self._matrix @ fn, dtype=np.float32)
        else:  # pragma: no cover
            assert self._flat is not None
            w = np.repeat(fn, 3, axis=0)
            n = np.stack(
                [np.bincount(self._flat, weights=w[:, k], minlength=self.n_points)
                 for k in range(3)], axis=1,
            ).astype(np.float32)
        length = np.sqrt(np.einsum("ij,ij->i", n, n))
        length[length == 0] = 1.0
        n /= length[:, None]
        return n


def tool_steps_of(session: Session) -> list[int]:
    """Indices of the steps that are in the engine's tool history.

    Every tool step is included (disabled ones are switched off by a flag, so toggling them is
    incremental); a ``sphere`` step only when enabled, since it also creates an object.
    """
    out = []
    for i, step in enumerate(session.steps):
        if isinstance(step, ObjectStep):
            continue
        if isinstance(step, SphereStep) and not step.enabled:
            continue
        out.append(i)
    return out


#: Object tessellations the engine keeps (shape, resolution) beyond those of its scene.
_TESSELLATIONS_KEPT = 32

#: Step keys that change how an object looks, not its geometry (edited without re-tessellating).
_LOOK_KEYS = {"color", "pattern", "name", "label"}
#: Undo and redo across an added or removed object restore a kept view before assembling the
#: objects' meshes (tests switch it off to compare with the assembly path).
KEPT_VIEW_FIRST = True


def _topology_key(session: Session) -> tuple[Any, ...]:
    """What the rest mesh depends on: the enabled object-creating steps and the resolution."""
    items: list[Any] = [session.remesh.max_edge, str(session.base_dir)]
    for step in session.steps:
        if isinstance(step, ObjectStep | SphereStep) and step.enabled:
            items.append(repr(step.model_dump(exclude=_LOOK_KEYS)))
    return tuple(items)


def _look_key(session: Session) -> tuple[Any, ...]:
    """The colours and patterns of the enabled object-creating steps."""
    return tuple(
        (step.color, repr(step.pattern))
        for step in session.steps
        if isinstance(step, ObjectStep | SphereStep) and step.enabled
    )


def _object_keys(session: Session, scene: Scene) -> list[Any]:
    """What each object's rest surface depends on: its creating step (without its look), the
    tessellation resolution and the folder its mesh files are read from."""
    base = (session.remesh.max_edge, str(session.base_dir))
    return [(base, repr(session.steps[o.step_index].model_dump(exclude=_LOOK_KEYS)))
            for o in scene.objects]


def _view_key(obj_keys: list[Any], eff: list[Any], session: Session) -> Any:
    """Key of a whole shown state whose objects (``obj_keys``) show their remeshes for the
    effective histories ``eff``, in the looks of ``session``."""
    return ("view", tuple(zip(obj_keys, eff, strict=True)), _look_key(session))


def compact_faces(faces: np.ndarray) -> np.ndarray:
    """``faces`` as int32 when every index fits (half the memory of a kept revision's faces;
    :meth:`SceneEngine._assemble` and :meth:`SceneEngine._restore_view` widen them again)."""
    faces = np.asarray(faces)
    if faces.dtype != np.int32 and (not faces.size or int(faces.max()) < 2**31 - 1):
        return faces.astype(np.int32)
    return faces


class MeshCache:
    """Least-recently-used store of remeshed rest meshes, bounded in bytes.

    Keys are ``(object key, effective history key)``; values ``(rest, faces, points)`` of one
    object (faces numbered from 0; ``points``, the rest points deformed by that history, or
    None until the engine has evaluated them). Undo, redo and toggling a step back show a
    remesh already seen, without evaluating it again when its points are there.
    """

    def __init__(self, max_bytes: int = 384 * 2**20) -> None:
        from collections import OrderedDict

        self.max_bytes = int(max_bytes)
        self.bytes = 0
        self._items: OrderedDict[Any, tuple[Any, ...]] = OrderedDict()

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, key: Any) -> bool:
        return key in self._items

    def get(self, key: Any) -> tuple[Any, ...] | None:
        """The entry for ``key`` (now the most recently used), or None."""
        item = self._items.get(key)
        if item is not None:
            self._items.move_to_end(key)
        return item

    @staticmethod
    def _size(item: tuple[Any, ...]) -> int:
        return sum(int(getattr(a, "nbytes", 0)) for a in item)

    def put(self, key: Any, rest: np.ndarray, faces: np.ndarray,
            points: np.ndarray | None = None) -> None:
        """Store an entry, dropping the least recently used ones beyond ``max_bytes`` (faces
        kept as :func:`compact_faces`)."""
        self.put_item(key, (rest, compact_faces(faces), points))

    def put_item(self, key: Any, item: tuple[Any, ...]) -> None:
        """Store any tuple of arrays (and objects with ``nbytes``) under ``key``."""
        size = self._size(item)
        if size > self.max_bytes:
            return
        old = self._items.pop(key, None)
        if old is not None:
            self.bytes -= self._size(old)
        self._items[key] = item
        self.bytes += size
        while self.bytes > self.max_bytes:
            _, dropped = self._items.popitem(last=False)
            self.bytes -= self._size(dropped)

    def add_points(self, key: Any, points: np.ndarray) -> None:
        """Keep the deformed points of the entry ``key`` (if it is there and has none)."""
        item = self._items.get(key)
        if item is not None and item[2] is None and len(points) == len(item[0]):
            self.put(key, item[0], item[1], points)


@dataclass(frozen=True)
class EngineStats:
    """Timings of the last evaluation (seconds) and what it evaluated."""

    deform: float = 0.0
    normals: float = 0.0
    tools_evaluated: int = 0
    start: int = 0


class SceneEngine:
    """The session's mesh, evaluated incrementally (see the module docstring).

    Parameters
    ----------
    backend : DeformBackend, optional
        Deformation backend with an ``evaluator`` method (numpy or OpenCL); default numpy.
    on_fallback : callable, optional
        ``on_fallback(message)`` is called once when the backend fails and the engine switches
        to the numpy backend (the evaluation is then repeated, nothing is lost).

    Attributes
    ----------
    topology_version : int
        Incremented whenever ``faces`` change (the viewport rebuilds its polydata then).
    """

    def __init__(
        self, backend: Any = None, on_fallback: Callable[[str], None] | None = None
    ) -> None:
        self.backend = backend or NumpyBackend()
        self.on_fallback = on_fallback
        self.session: Session | None = None
        self.scene: Scene | None = None
        self.topology_version = 0
        self.remeshed = False
        # Showing a remesh's first refinement (its result not in yet).
        self.refining = False
        self.stats = EngineStats()
        self._key: tuple[Any, ...] | None = None
        self.rest = np.zeros((0, 3))
        self.faces = np.zeros((0, 3), np.int64)
        self.owner = np.zeros(0, np.int32)
        self.face_owner = np.zeros(0, np.int32)
        self.colors = np.zeros((0, 3), np.uint8)
        self.birth = np.zeros(0, np.int32)
        self.points = np.zeros((0, 3))
        self.normals = np.zeros((0, 3), np.float32)
        self.tools: list[Tool] = []
        self.tool_steps: list[int] = []
        self.enabled: list[bool] = []
        self._evaluator: Any = None
        # (vertex ids, their evaluator, the full evaluator it was made beside): see
        # preview_subset.
        self._subset: tuple[np.ndarray, Any, Any] | None = None
        self._volume: tuple[np.ndarray, np.ndarray, float] | None = None
        self._normals: FastNormals | None = None
        self._closed_faces = np.zeros(0, bool)
        self._rest_volume = 0.0
        # Per object: its key, and the effective history its rest mesh was remeshed for (None:
        # the tessellation, or a remesh for another history).
        self._obj_keys: list[Any] = []
        self._remeshed_for: list[Any] = []
        self.cache = MeshCache()
        from collections import OrderedDict

        #: Tessellations of objects seen lately (undo/redo across an added object).
        self._tessellations: OrderedDict[Any, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        #: Mesh files read by :meth:`try_session` for the session about to be shown.
        self._mesh_files: dict[Any, Any] = {}

    # -- properties ---------------------------------------------------------------------------

    @property
    def closed_faces(self) -> np.ndarray:
        """Per face: it bounds a closed object (boolean ``(M,)``)."""
        return self._closed_faces

    def cullable_faces(self) -> np.ndarray:
        """Per face: no face turned away from the camera is ever seen on its object.

        The object is a closed primitive whose surface is free of self-intersections: not
        deformed yet, or remeshed for its current history (the remesher keeps surfaces
        embedded). A tessellation deformed by tools may fold where its triangles are coarse
        for the tools, and an imported mesh may intersect itself: their faces are kept.
        """
        if self.scene is None or not len(self.faces):
            return np.zeros(len(self.faces), bool)
        effective = self.effective_keys()
        ok = np.array([o.closed and shapes.KINDS[o.shape.kind].analytic
                       and (self._remeshed_for[oid] == effective[oid] or not effective[oid][2])
                       for oid, o in enumerate(self.scene.objects)], dtype=bool)
        return ok[self.face_owner] & self._closed_faces

    @property
    def backend_name(self) -> str:
        """``"numpy"`` or ``"opencl"``."""
        return str(getattr(self.backend, "name", "numpy"))

    @property
    def device_name(self) -> str:
        """The OpenCL device in use, or ``"numpy (CPU, float64)"``."""
        name = getattr(self.backend, "device_name", None)
        return f"OpenCL: {name}" if name else "numpy (CPU, float64)"

    @property
    def topology_key(self) -> Any:
        """What the current rest mesh's objects depend on (remesh results carry it)."""
        return self._key

    @property
    def n_vertices(self) -> int:
        """Vertices of the mesh."""
        return len(self.points)

    @property
    def n_faces(self) -> int:
        """Triangles of the mesh."""
        return len(self.faces)

    # -- building -----------------------------------------------------------------------------

    def try_session(self, session: Session, mesh_files: dict[Any, Any] | None = None) -> None:
        """Build ``session``'s scene without showing it (opening a file: a bad one must change
        nothing). Its tessellations and the mesh files read (``mesh_files``, e.g.
        :attr:`marble_core.scene.SceneCheck.meshes`) are kept for the :meth:`set_session` that
        follows, so opening tessellates and reads every object once.
        """
        files = dict(mesh_files or {})
        Scene.from_session(session, tessellations=self._tessellations, mesh_cache=files)
        self._mesh_files = files

    def set_session(self, session: Session) -> bool:
        """Show ``session``; returns True when the rest mesh (and so ``faces``) was rebuilt.

        When objects are added, removed or edited, every object whose creating step is
        unchanged keeps its current (possibly remeshed) rest mesh; only the others are
        tessellated. An object whose effective history (its enabled later tool steps and the
        remesh settings) has a remesh in :attr:`cache` shows it at once (undo, redo, toggling).
        """
        key = _topology_key(session)
        rebuilt = key != self._key or self.scene is None
        recolored = not rebuilt and _look_key(session) != _look_key(self.session)
        if rebuilt:
            scene = Scene.from_session(session, tessellations=self._tessellations,
                                       mesh_cache=self._mesh_files)
            while len(self._tessellations) > _TESSELLATIONS_KEPT:
                self._tessellations.popitem(last=False)
            found = self._view_before_assembly(session, scene) if KEPT_VIEW_FIRST else None
            if found is not None:
                view, eff = found
                # Undo or redo across an added or removed object, to a state shown before:
                # the kept view replaces the whole mesh, so assembling the objects' meshes
                # first (their rest volume and normals operator: 70-90 ms at 155k faces, the
                # most of such a step) would only be thrown away.
                self.scene, self.session, self._key = scene, session, key
                self._obj_keys = _object_keys(session, scene)
                self._mesh_files = {}
                self._restore_view(view, eff)
                return True
            parts = dict(zip(self._obj_keys, self._object_parts(), strict=True))
            self.scene, self.session, self._key = scene, session, key
            self._obj_keys = _object_keys(session, scene)
            rest_parts, remeshed_for = [], []
            for o, ok in zip(scene.objects, self._obj_keys, strict=True):
                kept = parts.get(ok)
                if kept is None:
                    rest_parts.append((o.rest_vertices, o.faces))
                    remeshed_for.append(None)
                else:
                    rest_parts.append(kept[:2])
                    remeshed_for.append(kept[2])
            self._remeshed_for = remeshed_for
            self._assemble(rest_parts)
        elif recolored:
            # A colour or pattern edit: re-colour the current (possibly remeshed) rest points;
            # colours live on rest positions, so neither geometry nor deformation changes.
            self.session = session
            self.scene = Scene.from_session(session, tessellations=self._tessellations,
                                            mesh_cache=self._mesh_files)
            recoloured = self.scene.mesh_from_arrays(self.rest, self.rest, self.faces,
                                                     self.owner)
            self.colors = recoloured.colors
        self.session = session
        self._mesh_files = {}  # they served this session; later edits read files afresh
        self._set_history(session)
        swapped, shown = self._use_cache(kept_view=True)
        if not shown:
            self._evaluate_committed()
        return rebuilt or recolored or swapped

    def _view_before_assembly(self, session: Session, scene: Scene
                              ) -> tuple[tuple[Any, ...], list[Any]] | None:
        """The kept view that showing ``session`` (whose objects changed: ``scene``) would end
        on, found before the objects' meshes are assembled, and the objects' effective
        histories; or None. :meth:`_kept_view` of the new objects, each showing what the
        current object of its key shows (as the assembly carries the meshes over by key)."""
        if not len(self.cache):
            return None
        eff = self._effective_keys(session, scene)
        keys = _object_keys(session, scene)
        old = dict(zip(self._obj_keys, self._remeshed_for, strict=True))

        def vertices() -> int:
            counts = dict(zip(self._obj_keys, np.bincount(
                self.owner, minlength=len(self._obj_keys)), strict=False))
            return sum(int(counts[ok]) for ok in keys)

        _, view = self._kept_view(keys, eff, [old.get(ok) for ok in keys], vertices, session)
        return None if view is None else (view, eff)

    def _kept_view(self, keys: list[Any], eff: list[Any], shown: list[Any],
                   vertices: Callable[[], int], session: Session
                   ) -> tuple[bool, tuple[Any, ...] | None]:
        """What the cache holds for objects ``keys`` with effective histories ``eff``, whose
        shown remeshes are for ``shown`` (None: not remeshed): (swap, view). ``swap``: some
        object's remesh for its history is cached and not shown; ``view``: the kept view of
        the whole state to restore, with ``swap`` the one kept for ``eff``, without it that
        one only when every object shows its remesh for its history already and the view has
        as many vertices (``vertices()``) as they do (undo and redo across an added or removed
        object)."""
        if not len(self.cache):
            return False, None
        now = [s is not None and s == e for s, e in zip(shown, eff, strict=True)]
        swap = any(not n and (ok, e) in self.cache
                   for ok, e, n in zip(keys, eff, now, strict=True))
        if not swap and not all(now):
            return False, None
        view = self.cache.get(_view_key(keys, eff, session))
        if view is not None and not swap and len(view[0]) != vertices():
            view = None
        return swap, view

    def _evaluate_committed(self) -> None:
        """Evaluate the committed history, and keep each remeshed object's points in
        :attr:`cache` beside its remesh (so undo and redo back to it need no evaluation)."""
        self.points = self._run(lambda: self._evaluator.set_tools(self.tools, self.enabled))
        self._update_normals()
        if self.scene is None or not len(self.cache):
            return
        eff = self.effective_keys()
        for oid, ok in enumerate(self._obj_keys):
            if self._remeshed_for[oid] == eff[oid] and (ok, eff[oid]) in self.cache:
                self.cache.add_points((ok, eff[oid]), self.points[self.owner == oid])
        if all(r is not None and r == e for r, e in zip(self._remeshed_for, eff, strict=True)):
            self._keep_view(eff)

    def _view_key(self, eff: list[Any]) -> Any:
        """Key of the whole shown state when every object shows its remesh for ``eff``."""
        assert self.session is not None
        return _view_key(self._obj_keys, eff, self.session)

    def _keep_view(self, eff: list[Any]) -> None:
        """Cache everything shown (mesh, colours, points, normals and the normals operator),
        so going back to this history costs no tessellation, evaluation or set-up."""
        self.cache.put_item(self._view_key(eff), (
            self.rest, compact_faces(self.faces), self.owner, self.colors, self.face_owner,
            self._closed_faces, np.float64(self._rest_volume), self._normals,
            self.points.copy(), self.normals.copy()))

    def _restore_view(self, view: tuple[Any, ...], eff: list[Any]) -> None:
        (self.rest, faces, self.owner, self.colors, self.face_owner, self._closed_faces,
         rest_volume, self._normals, points, normals) = view
        self.faces = faces.astype(np.int64)
        self.points, self.normals = points.copy(), normals.copy()  # the view stays as kept
        self._rest_volume = float(rest_volume)
        self._remeshed_for = list(eff)
        self.remeshed = True
        self.refining = False
        self._evaluator = None  # _set_history below builds one for these rest points
        self.birth = np.zeros(0, np.int32)
        self.topology_version += 1
        assert self.session is not None
        self._set_history(self.session)

    # -- per-object rest meshes -------------------------------------------------------------

    def effective_keys(self) -> list[Any]:
        """Per object: what its deformed surface, and so its remesh, depends on besides its
        rest shape: the enabled tool steps after its creation and the remesh settings."""
        assert self.scene is not None and self.session is not None
        return self._effective_keys(self.session, self.scene, self.tool_steps, self.enabled)

    @staticmethod
    def _effective_keys(session: Session, scene: Scene, tool_steps: list[int] | None = None,
                        enabled: list[bool] | None = None) -> list[Any]:
        """:meth:`effective_keys` of ``session`` shown as ``scene`` (``tool_steps`` and
        ``enabled``: its tool steps and their switches, found from it when not given)."""
        if tool_steps is None:
            tool_steps = tool_steps_of(session)
        if enabled is None:
            enabled = [bool(session.steps[i].enabled) for i in tool_steps]
        settings = repr(session.remesh.model_dump())
        out = []
        for o in scene.objects:
            steps = tuple(repr(session.steps[i].model_dump()) for k, i in
                          enumerate(tool_steps) if enabled[k] and i > o.step_index)
            out.append((settings, repr(o.pattern), steps))
        return out

    def _object_parts(self, skip: frozenset[int] = frozenset()
                      ) -> list[tuple[np.ndarray, np.ndarray, Any]]:
        """The current rest mesh of each object: (rest, faces numbered from 0, the effective
        history it was remeshed for); empty for the objects ``skip`` (their mesh is replaced:
        the rose's parts took 15-18 ms at 245k faces)."""
        out: list[tuple[np.ndarray, np.ndarray, Any]] = []
        for oid in range(len(self._obj_keys)):
            if oid in skip:
                out.append((np.zeros((0, 3)), np.zeros((0, 3), np.int64), None))
                continue
            vid = np.flatnonzero(self.owner == oid)
            local = np.full(len(self.rest), -1, np.int64)
            local[vid] = np.arange(vid.size)
            out.append((self.rest[vid], local[self.faces[self.face_owner == oid]],
                        self._remeshed_for[oid]))
        return out

    def _assemble(self, parts: Sequence[tuple[np.ndarray, np.ndarray]]) -> None:
        """Concatenate per-object rest meshes (object order) into the engine's rest mesh."""
        assert self.scene is not None
        counts = [len(r) for r, _ in parts]
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        rest = (np.concatenate([r for r, _ in parts]) if parts else np.zeros((0, 3)))
        faces = (np.concatenate([f + offsets[i] for i, (_, f) in enumerate(parts)])
                 if parts else np.zeros((0, 3), np.int64))
        owner = np.repeat(np.arange(len(parts), dtype=np.int32), counts)
        colors = np.zeros((len(rest), 3), np.uint8)
        for o in self.scene.objects:
            sl = slice(offsets[o.id], offsets[o.id + 1])
            colors[sl] = pattern_colors(o.pattern, o.color, rest[sl])
        self._set_rest(rest, faces, owner, colors)
        self.remeshed = any(k is not None for k in self._remeshed_for)
        self.refining = False

    def _use_cache(self, *, kept_view: bool) -> tuple[bool, bool]:
        """Show what the cache holds for the current histories (:meth:`_kept_view`): cached
        remeshes swapped in for the objects whose history has one, or, with none to swap and
        ``kept_view``, the kept view of the whole state when every object shows its remesh for
        it (undo and redo across an added or removed object). Returns (swapped, shown)."""
        if self.scene is None or self.session is None:
            return False, False
        eff = self.effective_keys()
        swap, view = self._kept_view(self._obj_keys, eff, self._remeshed_for,
                                     lambda: len(self.rest), self.session)
        if not swap:
            if kept_view and view is not None:
                self._restore_view(view, eff)
                return False, True
            return False, False
        if view is not None:  # shown before, whole: undo and redo land here
            self._restore_view(view, eff)
            return True, True
        parts = self._object_parts()
        new_parts, changed = [], False
        for oid, ok in enumerate(self._obj_keys):
            rest, faces, was = parts[oid]
            if was != eff[oid]:
                hit = self.cache.get((ok, eff[oid]))
                if hit is not None:
                    rest, faces = hit[:2]
                    self._remeshed_for[oid] = eff[oid]
                    changed = True
            new_parts.append((rest, faces))
        if not changed:
            return False, False
        # Every object remeshed for its history, with its points kept: nothing to evaluate.
        known = [self.cache.get((ok, eff[oid])) if self._remeshed_for[oid] == eff[oid]
                 else None for oid, ok in enumerate(self._obj_keys)]
        self._assemble(new_parts)
        self._set_history(self.session)
        if all(k is not None and k[2] is not None for k in known):
            self.points = (np.concatenate([k[2] for k in known]) if known  # type: ignore[index]
                           else np.zeros((0, 3)))
            self._update_normals()
            self._keep_view(eff)
        else:
            self._evaluate_committed()
        return True, True

    def needs_remesh(self) -> list[int]:
        """Objects whose rest mesh was not remeshed for their current effective history."""
        if self.scene is None:
            return []
        eff = self.effective_keys()
        return [oid for oid in range(len(self.scene.objects))
                if self._remeshed_for[oid] != eff[oid]]

    def _set_rest(
        self, rest: np.ndarray, faces: np.ndarray, owner: np.ndarray, colors: np.ndarray
    ) -> None:
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        if len(faces) and (faces.min() < 0 or faces.max() >= len(rest)):
            raise ValueError("face index out of range")  # never hand VTK invalid ids
        self.rest = np.asarray(rest, dtype=np.float64)
        self.faces = faces
        self.owner = np.asarray(owner, dtype=np.int32)
        self.colors = np.asarray(colors, dtype=np.uint8)
        self.face_owner = (
            self.owner[faces[:, 0]] if len(faces) else np.zeros(0, np.int32)
        ).astype(np.int32)
        assert self.scene is not None
        closed = np.array([bool(o.closed) for o in self.scene.objects] or [False])
        self._closed_faces = closed[self.face_owner] if len(faces) else np.zeros(0, bool)
        self._rest_volume = signed_volume(self.rest, self.faces[self._closed_faces], centred=False)
        self._normals = FastNormals(self.faces, len(self.rest))
        self._evaluator = None
        self.birth = np.zeros(0, np.int32)
        self.topology_version += 1

    def _set_history(self, session: Session) -> None:
        assert self.scene is not None
        self.tool_steps = tool_steps_of(session)
        self.tools = [session.steps[i].tool() for i in self.tool_steps]  # type: ignore[union-attr]
        self.enabled = [bool(session.steps[i].enabled) for i in self.tool_steps]
        obj_birth = object_births(self.tool_steps,
                                  [o.step_index for o in self.scene.objects] or [0])
        birth = obj_birth[self.owner] if len(self.owner) else np.zeros(0, np.int32)
        if self._evaluator is None or not np.array_equal(birth, self.birth):
            self.birth = birth
            self._evaluator = self._run(lambda: self.backend.evaluator(self.rest, birth))

    def _run(self, fn: Callable[[], Any]) -> Any:
        """Run an evaluation; on a backend failure switch to numpy once and run it again."""
        try:
            return fn()
        except Exception as exc:
            if self.backend_name == "numpy":
                raise
            self._fall_back(exc)
            return fn()

    def _fall_back(self, exc: Exception) -> None:
        """Switch to the numpy backend after ``exc`` and say so once."""
        device = self.device_name
        self.backend = NumpyBackend()
        self._evaluator = NumpyBackend().evaluator(self.rest, self.birth)
        self._subset = None
        if self.on_fallback is not None:
            self.on_fallback(f"{device} failed ({one_line(exc)}); using numpy instead")

    def _update_normals(self) -> None:
        t0 = time.perf_counter()
        assert self._normals is not None
        self.normals = self._normals(self.points)
        self.stats = EngineStats(
            deform=self.stats.deform, normals=time.perf_counter() - t0,
            tools_evaluated=self.stats.tools_evaluated, start=self.stats.start,
        )

    def _evaluate(self, tools: Sequence[Tool], enabled: Sequence[bool]) -> np.ndarray:
        t0 = time.perf_counter()
        points = self._run(lambda: self._evaluator.set_tools(tools, enabled))
        update = self._evaluator.last_update
        self.stats = EngineStats(
            deform=time.perf_counter() - t0, tools_evaluated=update.tools_evaluated,
            start=update.start,
        )
        return points

    # -- live evaluation ----------------------------------------------------------------------

    def evaluate_committed(self) -> np.ndarray:
        """Re-evaluate the committed history (e.g. after a preview); cheap when unchanged."""
        self.points = self._evaluate(self.tools, self.enabled)
        self._update_normals()
        return self.points

    def preview_tool(self, tool: Tool | None) -> np.ndarray:
        """Points with ``tool`` appended to the committed history (a drag in progress).

        Only the new step is evaluated, from the cached positions after the last step.
        ``None`` shows the committed history.
        """
        if tool is None:
            return self.evaluate_committed()
        self.points = self._evaluate([*self.tools, tool], [*self.enabled, True])
        self._update_normals()
        return self.points

    def preview_subset(self, tool: Tool | None, index: np.ndarray) -> np.ndarray:
        """Points of the vertices ``index`` with ``tool`` appended to the committed history.

        A drag drawn through a level-of-detail proxy (:mod:`.lod`) evaluates only the proxy's
        vertices: the same backend and the same incremental evaluation as
        :meth:`preview_tool`, so the points equal its points at those vertices. The full
        mesh's :attr:`points` stay as they are; ``None`` gives the committed positions.
        """
        sub = self._subset
        if sub is None or sub[0] is not index or sub[2] is not self._evaluator:
            idx = np.asarray(index, dtype=np.int64)
            rest, birth = self.rest[idx], self.birth[idx]
            evaluator = self._run(lambda: self.backend.evaluator(rest, birth))
            sub = self._subset = (index, evaluator, self._evaluator)
        tools, enabled = (self.tools, self.enabled) if tool is None else (
            [*self.tools, tool], [*self.enabled, True])
        t0 = time.perf_counter()
        try:
            points = sub[1].set_tools(tools, enabled)
        except Exception as exc:
            if self.backend_name == "numpy":
                raise
            self._fall_back(exc)
            return self.preview_subset(tool, index)
        update = sub[1].last_update
        self.stats = EngineStats(deform=time.perf_counter() - t0,
                                 tools_evaluated=update.tools_evaluated, start=update.start)
        return points

    def view_upto(
        self, upto: int | None, grow: float = 1.0
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The model after ``steps[:upto]``, non-destructively (for the timeline and Play).

        Parameters
        ----------
        upto : int or None
            Number of steps shown (``None``: all).
        grow : float
            Strength in [0, 1] of step ``upto - 1`` (Play grows each step from zero): a tool
            is scaled with ``Tool.at_strength``; a drop's object grows with it.

        Returns
        -------
        points : numpy.ndarray
            Deformed points (also stored as ``self.points``).
        visible_faces : numpy.ndarray or None
            Boolean mask of the faces of objects created so far (``None``: all visible).
        """
        assert self.session is not None and self.scene is not None
        n = len(self.session.steps)
        if upto is None or upto >= n and grow >= 1.0:
            return self.evaluate_committed(), None
        upto = max(0, int(upto))
        tools = list(self.tools)
        enabled = [e and s < upto for e, s in zip(self.enabled, self.tool_steps, strict=True)]
        growing = upto - 1
        if grow < 1.0 and growing in self.tool_steps:
            k = self.tool_steps.index(growing)
            tools[k] = tools[k].at_strength(max(0.0, grow))
        points = self._evaluate(tools, enabled)
        visible_objects = np.array(
            [o.step_index < upto for o in self.scene.objects] or [False], dtype=bool
        )
        if grow < 1.0:
            for o in self.scene.objects:
                if o.step_index == growing and isinstance(self.session.steps[growing],
                                                          SphereStep):
                    idx = np.flatnonzero(self.owner == o.id)
                    c = np.asarray(o.shape.center)
                    s = max(grow, 1e-3) ** (1.0 / 3.0)
                    points[idx] = c + (points[idx] - c) * s
        self.points = points
        self._update_normals()
        mask = visible_objects[self.face_owner] if len(self.faces) else None
        return points, mask

    # -- remeshing ----------------------------------------------------------------------------

    def remesh_input(self, objects: Sequence[int] | None = None,
                     preview: Step | None = None) -> dict[str, Any]:
        """Copies of everything a remesh job needs (safe to use from a worker thread).

        ``objects``: the objects to remesh (default :meth:`needs_remesh`; the others keep
        their remesh). The arrays hold those objects only, with their global object ids.
        ``preview``: a tool step being dragged, appended to the history (every object is
        remeshed for it, and ``remeshed_for`` names the history it would commit).
        """
        assert self.scene is not None and self.session is not None
        if preview is not None:
            return self._preview_input(preview)
        objects = self.needs_remesh() if objects is None else list(objects)
        on = [k for k, e in enumerate(self.enabled) if e]
        obj_birth = object_births([self.tool_steps[k] for k in on],
                                  [o.step_index for o in self.scene.objects] or [0])
        pick = np.zeros(len(self.scene.objects) + 1, dtype=bool)
        pick[list(objects)] = True
        vid = np.flatnonzero(pick[self.owner])
        local = np.full(len(self.rest), -1, np.int64)
        local[vid] = np.arange(vid.size)
        faces = local[self.faces[pick[self.face_owner]]]
        eff = self.effective_keys()
        return {
            "tools": [self.tools[k] for k in on],
            "object_birth": obj_birth,
            "session": self.session,
            "scene": self.scene,
            "rest": self.rest[vid].copy(),
            "deformed": self.points[vid].copy(),
            "faces": faces,
            "owner": self.owner[vid].copy(),
            "objects": list(objects),
            "remeshed_for": {o: eff[o] for o in objects},
            "key": self._key,
        }

    def _preview_input(self, step: Step) -> dict[str, Any]:
        assert self.scene is not None and self.session is not None
        snap = self.remesh_input(objects=range(len(self.scene.objects)))
        tool = step.tool()  # type: ignore[union-attr]
        snap["tools"] = [*snap["tools"], tool]
        snap["deformed"] = self.preview_tool(tool).copy()
        extra = repr(step.model_dump())
        snap["remeshed_for"] = {o: (eff[0], eff[1], (*eff[2], extra))
                                for o, eff in snap["remeshed_for"].items()}
        snap["preview"] = step
        return snap

    def cache_remesh(self, rest: np.ndarray, faces: np.ndarray, owner: np.ndarray,
                     remeshed_for: dict[int, Any]) -> None:
        """Keep a remesh result in :attr:`cache` without showing it (a preview's result that
        arrived after its drag ended: the committed history may be the one it was made for)."""
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        owner = np.asarray(owner, dtype=np.int32)
        face_owner = owner[faces[:, 0]] if len(faces) else np.zeros(0, np.int32)
        for oid, eff in remeshed_for.items():
            if oid >= len(self._obj_keys) or eff is None:
                continue
            vid = np.flatnonzero(owner == oid)
            local = np.full(len(rest), -1, np.int64)
            local[vid] = np.arange(vid.size)
            self.cache.put((self._obj_keys[oid], eff), np.asarray(rest)[vid],
                           local[faces[face_owner == oid]])

    def use_cached_remeshes(self) -> bool:
        """Show cached remeshes of objects whose current history has one; True if any."""
        return self._use_cache(kept_view=False)[0]

    def apply_remesh(
        self, rest: np.ndarray, faces: np.ndarray, owner: np.ndarray, key: Any = None,
        remeshed_for: dict[int, Any] | None = None, *, refined_only: bool = False,
    ) -> bool:
        """Replace the rest meshes of the remeshed objects (those in ``owner``); returns False
        if stale.

        ``key`` is the topology key of the job's input; a result for other objects is dropped.
        ``remeshed_for`` maps each object to the effective history it was remeshed for
        (:meth:`remesh_input`'s ``remeshed_for``; default: the current one); results are kept
        in :attr:`cache` under it. ``refined_only``: a remesh's first refinement
        (:func:`~marble_core.remesh.remesh`'s ``refined``), shown but never cached, and its
        objects still need their remesh.
        """
        if self.scene is None or self.session is None:
            return False
        if key is not None and key != self._key:
            return False
        rest = np.asarray(rest, dtype=np.float64)
        owner = np.asarray(owner, dtype=np.int32)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        if len(owner) != len(rest) or (len(owner) and owner.max() >= len(self.scene.objects)):
            raise ValueError("remesh result does not match the scene's objects")
        if len(faces) and (faces.min() < 0 or faces.max() >= len(rest)):
            raise ValueError("face index out of range")
        replaced = [int(o) for o in np.unique(owner)]
        new_parts = [p[:2] for p in self._object_parts(frozenset(replaced))]
        face_owner = owner[faces[:, 0]] if len(faces) else np.zeros(0, np.int32)
        current = self.effective_keys()
        for oid in replaced:
            vid = np.flatnonzero(owner == oid)
            local = np.full(len(rest), -1, np.int64)
            local[vid] = np.arange(vid.size)
            part = (rest[vid], local[faces[face_owner == oid]])
            new_parts[oid] = part
            # A first refinement is not final: neither cached nor this history's remesh.
            eff = (None if refined_only else current[oid] if remeshed_for is None
                   else remeshed_for.get(oid))
            self._remeshed_for[oid] = eff
            if eff is not None:
                self.cache.put((self._obj_keys[oid], eff), *part)
        self._assemble(new_parts)
        self.remeshed = True
        self.refining = refined_only
        self._set_history(self.session)
        self._evaluate_committed()
        return True

    # -- reports ------------------------------------------------------------------------------

    def volumes(self) -> tuple[float, float]:
        """Volume of the closed objects now and at rest.

        Kept for the same points and faces: the status bar asks at every frame of a drag drawn
        through the level-of-detail proxy, when the points stay as committed (50 ms a call on
        300k triangles).
        """
        if not len(self.faces):
            return 0.0, 0.0
        kept = self._volume
        if kept is not None and kept[0] is self.points and kept[1] is self.faces:
            return kept[2], self._rest_volume
        now = signed_volume(self.points, self.faces[self._closed_faces], centred=False)
        self._volume = (self.points, self.faces, now)
        return now, self._rest_volume

    def scene_mesh(self) -> SceneMesh:
        """The current mesh as a :class:`~marble_core.scene.SceneMesh` (for export)."""
        faces = self.faces
        return SceneMesh(
            points=self.points.copy(),
            rest=self.rest.copy(),
            faces=faces.copy(),
            object_id=self.owner.copy(),
            face_object_id=self.face_owner.copy(),
            colors=self.colors.copy(),
            birth=self.birth.copy(),
            seconds=self.stats.deform,
        )


def first_changed_step(a: Sequence[Step], b: Sequence[Step]) -> int:
    """Index of the first step that differs between two histories."""
    for i, (x, y) in enumerate(zip(a, b, strict=False)):
        if x != y:
            return i
    return min(len(a), len(b))
