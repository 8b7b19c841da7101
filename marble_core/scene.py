"""Scenes: a session's objects and tool history, ready for evaluation.

A session's steps apply in order. ``object`` steps create primitives or import meshes;
``sphere`` steps insert a drop (pushing every earlier object) and create a sphere object.
Each object is deformed only by the enabled tool steps after its creation.

:func:`check_scene` makes every check the commands need before any work (mesh files,
resolution, estimated tessellation sizes, the scene-wide :class:`Budget`); ``marble validate``
runs it too, so validation and the commands agree. :func:`check_deformed` refuses non-finite
results before anything is written.

Examples
--------
>>> from marble_core.session import loads_session
>>> s = loads_session('{"format": "marble-session", "version": 1, "steps": ['
...     '{"type": "object", "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1}},'
...     '{"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": 1.0}]}')
>>> scene = Scene.from_session(s)
>>> len(scene.objects), len(scene.tools), scene.objects[0].birth
(1, 1, 0)
>>> mesh = scene.evaluate()
>>> mesh.points.shape == mesh.rest.shape
True
"""

from __future__ import annotations

import math
import time
from collections.abc import MutableMapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .evaluate import DeformBackend, NumpyBackend
from .history import History
from .meshutil import is_closed, signed_volume
from .pattern import pattern_colors
from .remesh_rules import default_min_edge, min_edge_fits
from .session import (
    MeshPathError,
    MeshShape,
    ObjectStep,
    Session,
    SessionError,
    ShapeModel,
    SphereShape,
    SphereStep,
)
from .shapes import load_mesh, of
from .tools import MAX_COORDINATE, Tool, check_magnitude

__all__ = ["Budget", "DEFAULT_MAX_EDGE", "DEFAULT_MAX_FACES", "DEFAULT_MAX_REMESH_VERTICES",
           "SceneCheck", "SceneObject", "Scene", "SceneMesh", "check_deformed", "check_scene",
           "object_births", "resolved_max_edge"]

#: max_edge of an empty scene (nothing to take 2% of).
DEFAULT_MAX_EDGE = 0.04
#: Default scene-wide budget: faces of all tessellated and imported objects together (issue 16
#: measured 4 GB for 31M faces, about 130 bytes a face: 1.3 GB here).
DEFAULT_MAX_FACES = 10_000_000
#: Default scene-wide budget: the remesher's ``max_vertices`` (what refinement may reach)
#: and the vertices it starts from (measured: about 1 KB of memory a remeshed vertex).
DEFAULT_MAX_REMESH_VERTICES = 4_000_000


@dataclass
class SceneObject:
    """One object of a scene, in rest space.

    Attributes
    ----------
    id : int
        Creation order from 0 (the ``object_id`` of exports).
    step_index : int
        Index of the creating step in ``session.steps``.
    birth : int
        Number of enabled tools before the object's creation: it is deformed by
        ``scene.tools[birth:]``.
    shape : object
        The session's shape model (a :class:`~marble_core.session.SphereShape` for drops).
    """

    id: int
    name: str
    color: str
    pattern: Any
    step_index: int
    birth: int
    shape: ShapeModel
    rest_vertices: np.ndarray
    faces: np.ndarray
    closed: bool = field(init=False)
    rest_volume: float | None = field(init=False)

    def __post_init__(self) -> None:
        self.closed = bool(is_closed(self.faces))
        self.rest_volume = (
            float(signed_volume(self.rest_vertices, self.faces)) if self.closed else None
        )

    def exact_rest_volume(self) -> float | None:
        """Analytic volume of a primitive's solid (``None`` for imported meshes)."""
        return of(self.shape).volume()


@dataclass
class SceneMesh:
    """All objects of a scene in one triangle mesh, deformed.

    Attributes
    ----------
    points, rest : np.ndarray
        Deformed and rest positions, float64 (N, 3).
    faces : np.ndarray
        int64 (M, 3), indices into ``points``.
    object_id, face_object_id : np.ndarray
        int32 object id of each vertex / face.
    colors : np.ndarray
        uint8 (N, 3) vertex colours (pattern evaluated at rest positions).
    birth : np.ndarray
        int32 per-vertex birth index into ``scene.tools``.
    seconds : float
        Time the deformation took.
    """

    points: np.ndarray
    rest: np.ndarray
    faces: np.ndarray
    object_id: np.ndarray
    face_object_id: np.ndarray
    colors: np.ndarray
    birth: np.ndarray
    seconds: float = 0.0

    def object_slice(self, object_id: int) -> tuple[np.ndarray, np.ndarray]:
        """Deformed vertices and local faces of one object."""
        idx = np.flatnonzero(self.object_id == object_id)
        faces = self.faces[self.face_object_id == object_id] - (idx[0] if len(idx) else 0)
        return self.points[idx], faces


def _check_mesh_paths(
    session: Session, steps: Sequence[Any], base_dir: Path | None, allow_outside: bool
) -> None:
    """Refuse, before any file is read, mesh paths that leave ``base_dir`` (SessionError)."""
    if allow_outside or base_dir is None:
        return
    errors = []
    for index, step in enumerate(steps):
        if isinstance(step, ObjectStep) and isinstance(step.shape, MeshShape):
            try:
                step.shape.resolve(base_dir)
            except MeshPathError as err:
                errors.append((f"steps[{index}].shape.path", str(err)))
    if errors:
        raise SessionError(session.source_name, errors)


def _rest_bounds(steps: Sequence[Any], base_dir: Path | None, mesh_cache: dict) -> np.ndarray:
    """``(2, 3)`` bounds of the enabled objects of ``steps`` at rest (zeros when none)."""
    shapes = []
    for step in steps:
        if not step.enabled:
            continue
        if isinstance(step, ObjectStep):
            shapes.append(step.shape)
        elif isinstance(step, SphereStep):
            shapes.append(SphereShape(kind="sphere", center=step.center, radius=step.radius))
    if not shapes:
        return np.zeros((2, 3))
    b = np.stack([of(s, base_dir=base_dir, cache=mesh_cache).bounds() for s in shapes])
    return np.array([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])


def _auto_max_edge(bounds: np.ndarray) -> float:
    """The tessellation edge of a session that names none: 2% of its rest diagonal."""
    diag = float(np.linalg.norm(bounds[1] - bounds[0]))
    return 0.02 * diag if diag > 0 else DEFAULT_MAX_EDGE


def resolved_max_edge(session: Session, base_dir: Path | None = None) -> float:
    """The ``max_edge`` :meth:`Scene.from_session` uses for ``session`` (its own, else 2% of
    the rest diagonal of its objects), without tessellating anything."""
    if session.remesh.max_edge is not None:
        return float(session.remesh.max_edge)
    base_dir = base_dir if base_dir is not None else getattr(session, "base_dir", None)
    _check_mesh_paths(session, session.steps, base_dir, session.allow_outside)
    return _auto_max_edge(_rest_bounds(session.steps, base_dir, {}))


def object_births(tool_steps: Sequence[int], step_indices: Sequence[int]) -> np.ndarray:
    """Birth index of objects created at session steps ``step_indices``, among the enabled
    tools made by steps ``tool_steps`` (increasing): the first tool that deforms each object.

    A drop is born *after* its own insertion (the insertion opens the hole the drop fills), so a
    step that is both a tool and an object counts as before its object, as in
    :meth:`Scene.from_session`.

    >>> object_births([1, 2, 4], [0, 2, 3]).tolist()  # an object, a drop, an object
    [0, 2, 2]
    """
    return np.searchsorted(np.asarray(tool_steps, dtype=np.int64),
                           np.asarray(step_indices, dtype=np.int64), side="right").astype(np.int32)


@dataclass
class Scene:
    """A session prepared for evaluation: the enabled tools and the objects at rest.

    Attributes
    ----------
    tools : list of Tool
        Enabled deformation steps in history order (drop insertions included).
    tool_steps : list of int
        ``session.steps`` index of each tool.
    objects : list of SceneObject
        Objects in creation order.
    max_edge, min_edge : float
        Resolved remeshing edge bounds (session values or the defaults of session-v1.md).
    """

    session: Session
    tools: list[Tool]
    tool_steps: list[int]
    objects: list[SceneObject]
    max_edge: float
    min_edge: float
    bounds: np.ndarray

    @classmethod
    def from_session(
        cls,
        session: Session,
        *,
        base_dir: Path | None = None,
        max_edge: float | None = None,
        upto: int | None = None,
        allow_outside: bool | None = None,
        tessellations: MutableMapping[Any, tuple[np.ndarray, np.ndarray]] | None = None,
        mesh_cache: dict | None = None,
    ) -> Scene:
        """Build the scene of ``session``.

        Parameters
        ----------
        session
            A validated session.
        base_dir
            Folder that relative mesh paths are resolved against (default: the session's).
        max_edge
            Override the tessellation resolution (default: ``session.remesh.max_edge`` or 2% of
            the rest scene's bounding-box diagonal).
        upto
            Only the first ``upto`` steps (the model "after step upto - 1").
        allow_outside
            Accept mesh paths that leave ``base_dir`` (default: the session's
            :attr:`~marble_core.session.Session.allow_outside`); otherwise they raise
            :class:`~marble_core.session.SessionError` before any mesh is read.
        tessellations
            A mapping the caller keeps between calls: tessellations are looked up in it (by
            shape, resolution and folder) and added to it, so an unchanged object is not
            tessellated again (the app's undo and redo across an added object). The caller
            bounds it.
        mesh_cache
            Mesh files already loaded (:attr:`SceneCheck.meshes`), so they are not read again.
        """
        base_dir = base_dir if base_dir is not None else getattr(session, "base_dir", None)
        steps = list(session.steps if upto is None else session.steps[:upto])
        if allow_outside is None:
            allow_outside = bool(getattr(session, "allow_outside", False))
        _check_mesh_paths(session, steps, base_dir, allow_outside)
        mesh_cache = mesh_cache if mesh_cache is not None else {}
        bounds = _rest_bounds(steps, base_dir, mesh_cache)
        if max_edge is None:
            max_edge = session.remesh.max_edge
        if max_edge is None:
            max_edge = _auto_max_edge(bounds)
        min_edge = session.remesh.min_edge
        if min_edge is None or not min_edge_fits(min_edge, max_edge):
            min_edge = default_min_edge(max_edge)

        history = History.from_steps(steps)
        objects: list[SceneObject] = []
        for o in history.objects:
            tkey = (repr(o.shape.model_dump()), float(max_edge), str(base_dir))
            known = tessellations.get(tkey) if tessellations is not None else None
            if known is None:
                known = of(o.shape, base_dir=base_dir, cache=mesh_cache).tessellate(
                    max_edge)
                if tessellations is not None:
                    tessellations[tkey] = known
            verts, faces = known
            objects.append(
                SceneObject(
                    id=o.id, name=o.name, color=o.color, pattern=o.pattern,
                    step_index=o.step_index, birth=o.birth, shape=o.shape,
                    rest_vertices=np.asarray(verts, dtype=np.float64),
                    faces=np.asarray(faces, dtype=np.int64),
                )
            )
        tools, tool_steps = history.tools, history.tool_steps
        return cls(
            session=session,
            tools=tools,
            tool_steps=tool_steps,
            objects=objects,
            max_edge=float(max_edge),
            min_edge=float(min_edge),
            bounds=bounds,
        )

    def rest_mesh(self) -> SceneMesh:
        """All objects concatenated, undeformed (``points == rest``)."""
        if not self.objects:
            empty3 = np.zeros((0, 3))
            ei = np.zeros(0, dtype=np.int32)
            return SceneMesh(empty3, empty3.copy(), np.zeros((0, 3), np.int64), ei, ei.copy(),
                             np.zeros((0, 3), np.uint8), ei.copy())
        counts = np.array([len(o.rest_vertices) for o in self.objects])
        offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rest = np.concatenate([o.rest_vertices for o in self.objects])
        faces = np.concatenate([o.faces + off for o, off in zip(self.objects, offsets,
                                                                   strict=True)])
        object_id = np.repeat(np.arange(len(self.objects), dtype=np.int32), counts)
        face_object_id = np.repeat(
            np.arange(len(self.objects), dtype=np.int32), [len(o.faces) for o in self.objects]
        )
        birth = np.repeat(np.array([o.birth for o in self.objects], dtype=np.int32), counts)
        colors = np.concatenate(
            [pattern_colors(o.pattern, o.color, o.rest_vertices) for o in self.objects]
        )
        return SceneMesh(rest.copy(), rest, faces, object_id, face_object_id, colors, birth)

    def mesh_from_arrays(
        self, rest: np.ndarray, points: np.ndarray, faces: np.ndarray, owner: np.ndarray
    ) -> SceneMesh:
        """A :class:`SceneMesh` for new connectivity (e.g. remeshed), colours from rest points."""
        owner = np.asarray(owner, dtype=np.int32)
        faces = np.asarray(faces, dtype=np.int64)
        colors = np.zeros((len(rest), 3), dtype=np.uint8)
        birth = np.zeros(len(rest), dtype=np.int32)
        for obj in self.objects:
            idx = np.flatnonzero(owner == obj.id)
            colors[idx] = pattern_colors(obj.pattern, obj.color, rest[idx])
            birth[idx] = obj.birth
        face_owner = owner[faces[:, 0]] if len(faces) else np.zeros(0, np.int32)
        return SceneMesh(np.asarray(points, np.float64), np.asarray(rest, np.float64), faces,
                         owner, face_owner.astype(np.int32), colors, birth)

    def remeshed(
        self, backend: DeformBackend | None = None, **kw: Any
    ) -> tuple[SceneMesh, Any]:
        """Evaluate, then adaptively remesh (``marble_core.remesh``); ``kw`` go to the remesher.

        Returns the remeshed :class:`SceneMesh` (objects in creation order) and the
        :class:`~marble_core.remesh.RemeshResult` with its statistics.
        """
        from .scene_remesh import remesh_scene

        backend = backend or NumpyBackend()
        mesh = self.evaluate(backend)
        result = remesh_scene(self, backend, mesh=mesh, **kw)
        order = np.argsort(result.owner, kind="stable")  # keep objects contiguous
        inverse = np.empty_like(order)
        inverse[order] = np.arange(len(order))
        faces = inverse[result.faces]
        faces = faces[np.argsort(result.owner[result.faces[:, 0]], kind="stable")]
        out = self.mesh_from_arrays(result.rest[order], result.deformed[order], faces,
                                    result.owner[order])
        out.seconds = mesh.seconds
        return out, result

    def evaluate(self, backend: DeformBackend | None = None) -> SceneMesh:
        """Deform every object by the tools after its creation, in one backend call."""
        backend = backend or NumpyBackend()
        mesh = self.rest_mesh()
        start = time.perf_counter()
        mesh.points = backend.deform(self.tools, mesh.rest, mesh.birth)
        mesh.seconds = time.perf_counter() - start
        return mesh


# ---------------------------------------------------------------------------------------------
# checks before the work


@dataclass(frozen=True)
class Budget:
    """Scene-wide limits checked before any tessellation (the commands' ``--max-faces`` and
    ``--max-remesh-vertices``); the defaults suit a desktop with 8 GB of memory."""

    max_faces: int = DEFAULT_MAX_FACES
    max_remesh_vertices: int = DEFAULT_MAX_REMESH_VERTICES


@dataclass
class SceneCheck:
    """What :func:`check_scene` found: the resolution, the estimated size, the rest bounds.

    ``meshes`` holds the mesh files it loaded; pass it to :meth:`Scene.from_session` as
    ``mesh_cache`` so that they are not read twice.
    """

    max_edge: float
    faces: int
    bounds: np.ndarray
    meshes: dict = field(default_factory=dict)


#: A tessellation may come out this much larger than its estimate (``Shape.estimate_faces`` of
#: :mod:`marble_core.shapes`; measured: at most 1.09 for tori and cylinders; spheres are exact
#: up to one frequency step).
_ESTIMATE_MARGIN = 1.15


def _object_shapes(steps: Sequence[Any]) -> list[tuple[str, Any]]:
    """``(json path, shape)`` of every enabled object of ``steps``, in creation order."""
    out = []
    for index, step in enumerate(steps):
        if not step.enabled:
            continue
        if isinstance(step, ObjectStep):
            out.append((f"steps[{index}].shape", step.shape))
        elif isinstance(step, SphereStep):
            out.append((f"steps[{index}]",
                        SphereShape(kind="sphere", center=step.center, radius=step.radius)))
    return out


def check_scene(
    session: Session,
    *,
    budget: Budget | None = None,
    base_dir: Path | None = None,
    max_edge: float | None = None,
    remesh: bool | None = None,
) -> SceneCheck:
    """Every check the commands make before the work, without doing it.

    ``marble validate`` runs it as well as ``render``, ``info``, ``export``, ``animate`` and
    ``vary``, so they agree on what is valid. It loads the referenced mesh files (through
    :func:`marble_core.mesh_io.read_mesh`) and checks their coordinates, resolves
    ``max_edge`` as :meth:`Scene.from_session` will (and refuses a ``min_edge`` that does not
    fit it), checks the rest bounds and diagonal are finite, estimates each object's
    tessellation (:meth:`~marble_core.shapes.Shape.estimate_faces`) against the per-object
    limit and the scene's total against ``budget.max_faces``, and, when remeshing, the
    remesher's ``max_vertices`` and the vertices it would start from against
    ``budget.max_remesh_vertices``.

    Parameters
    ----------
    session
        A validated session.
    budget
        Scene-wide limits (default :class:`Budget`).
    base_dir
        Folder relative mesh paths resolve against (default: the session's).
    max_edge
        A resolution override (``--max-edge``), as given to :meth:`Scene.from_session`.
    remesh
        Whether the caller remeshes (default ``session.remesh.enabled``).

    Raises
    ------
    SessionError
        Naming the session file and the JSON path of each problem.
    """
    from .mesh_io import MeshError
    from .primitives import MAX_FACES

    budget = budget or Budget()
    base_dir = base_dir if base_dir is not None else session.base_dir
    remesh = session.remesh.enabled if remesh is None else bool(remesh)
    errors: list[tuple[str, str]] = []

    def refuse() -> SessionError:
        return SessionError(session.source_name, errors)

    # Paths that leave the session's folder are refused before any file is read.
    _check_mesh_paths(session, list(session.steps), base_dir,
                      bool(getattr(session, "allow_outside", False)))
    meshes: dict = {}
    shapes = _object_shapes(session.steps)
    for path, shape in shapes:
        if not isinstance(shape, MeshShape):
            continue
        try:
            verts = load_mesh(shape, base_dir, meshes)[0]
        except MeshError as exc:
            errors.append((f"{path}.path", str(exc)))
            continue
        worst = float(np.abs(verts).max()) if len(verts) else 0.0
        problem = check_magnitude(worst, MAX_COORDINATE)
        if problem:
            errors.append((f"{path}.path", f"every vertex coordinate {problem}"))
    if errors:
        raise refuse()

    bounds = _rest_bounds(session.steps, base_dir, meshes)
    diagonal = float(np.linalg.norm(bounds[1] - bounds[0]))
    if not (np.all(np.isfinite(bounds)) and math.isfinite(diagonal)):
        errors.append(("steps", "the objects' bounding box is not finite"))
        raise refuse()

    if max_edge is not None:
        edge, origin = float(max_edge), f"--max-edge {float(max_edge):g}"
    elif session.remesh.max_edge is not None:
        edge, origin = float(session.remesh.max_edge), "remesh.max_edge"
    else:
        edge = _auto_max_edge(bounds)
        origin = f"remesh.max_edge is not set: 2% of the scene's diagonal, {edge:.4g}"
    min_edge = session.remesh.min_edge
    if min_edge is not None and not min_edge_fits(min_edge, edge):
        errors.append(("remesh.min_edge",
                       f"must be less than max_edge / 2 ({edge / 2:.4g}; {origin}), "
                       f"got {min_edge!r}"))

    total = 0.0
    for path, shape in shapes:
        ops = of(shape, base_dir=base_dir, cache=meshes)
        faces = ops.estimate_faces(edge)
        if ops.analytic and faces * _ESTIMATE_MARGIN > MAX_FACES:
            errors.append((path, f"a {shape.kind} this size at max_edge {edge:.4g} would "
                                 f"need about {faces:,.0f} faces (at most {MAX_FACES:,} "
                                 f"an object); increase max_edge ({origin})"))
        total += faces
    if total > budget.max_faces:
        errors.append(("steps", f"the scene would need about {total:,.0f} faces in all, over "
                                f"the budget of {budget.max_faces:,} (--max-faces)"))
    elif remesh and total / 2 > budget.max_remesh_vertices:  # a closed mesh: V ~ F / 2
        errors.append(("steps", f"the remesher would start from about {total / 2:,.0f} "
                                f"vertices, over the budget of {budget.max_remesh_vertices:,} "
                                f"remeshed vertices (--max-remesh-vertices, or --no-remesh)"))
    if remesh and session.remesh.max_vertices > budget.max_remesh_vertices:
        errors.append(("remesh.max_vertices",
                       f"{session.remesh.max_vertices:,} is over the budget of "
                       f"{budget.max_remesh_vertices:,} remeshed vertices "
                       f"(--max-remesh-vertices)"))
    if errors:
        raise refuse()
    return SceneCheck(max_edge=edge, faces=int(total), bounds=bounds, meshes=meshes)


def check_deformed(scene: Scene, mesh: SceneMesh) -> None:
    """Refuse a deformed scene whose points or closed objects' volumes are not finite.

    The parameter bounds keep every session within float range; this is the last check
    before anything is written (an image, a mesh file, the ``info`` numbers).

    Raises
    ------
    SessionError
        At ``<root>`` of the session file.
    """
    problem = None
    if not np.all(np.isfinite(mesh.points)):
        problem = "the deformed scene has non-finite coordinates (a value overflows)"
    else:
        for obj in scene.objects:
            if not obj.closed:
                continue
            pts, faces = mesh.object_slice(obj.id)
            with np.errstate(over="ignore", invalid="ignore"):  # an overflow is the finding
                volume = float(signed_volume(pts, faces))
            if not math.isfinite(volume):
                problem = f"the volume of object {obj.id} is not finite (a value overflows)"
                break
    if problem is not None:
        raise SessionError(scene.session.source_name, [("<root>", problem)])
