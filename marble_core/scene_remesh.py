"""The remesher applied to a scene: one picklable job, built once for the CLI and the app.

:mod:`marble_core.remesh` works on arrays and callbacks only. A :class:`RemeshJob` holds what a
remesh of a scene needs (rest and deformed mesh, the enabled tools, per object its birth index,
shape and pattern, the settings) as plain data, so it runs here, in a worker thread or in a
child process alike; :meth:`RemeshJob.of_scene` builds it from a :class:`~marble_core.scene.Scene`
(the command line, animations), the app builds it from its current remeshed mesh.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from .evaluate import DeformBackend, NumpyBackend
from .remesh import ArrayF, ArrayI, Evaluate, Label, Project, RemeshResult, RemeshSettings, remesh
from .session import Pattern, ShapeModel
from .shapes import of
from .tools import Tool


class Scene(Protocol):
    """What a remesh needs of a :class:`marble_core.scene.Scene` (which imports this module:
    the protocol keeps the two out of an import circle)."""

    session: Any
    tools: list[Tool]
    objects: list[Any]
    max_edge: float
    min_edge: float

    def evaluate(self, backend: DeformBackend | None = None) -> Any:
        """The deformed scene mesh."""
        ...

__all__ = ["RemeshJob", "evaluate_callback", "pattern_label", "project_callback",
           "remesh_scene"]


_POINT_TOOLS = 1 << 23


def evaluate_callback(tools: Sequence[Tool], births: np.ndarray,
                      backend: DeformBackend | None = None) -> Evaluate:
    """The ``evaluate`` callback: points of object ``o`` through ``tools[births[o]:]``."""
    backend = backend or NumpyBackend()
    tools = list(tools)
    births = np.asarray(births, dtype=np.int32)

    def evaluate(points: ArrayF, owner: NDArray[np.int32]) -> ArrayF:
        return np.asarray(backend.deform(tools, points, births[owner]), dtype=np.float64)

    # Points per call for the remesher: about 8M point-tool evaluations (15 ms on PoCL's CPU
    # device), so a history of thousands of tools still lets cancel be polled often (5,000
    # tools: 1,677 points a call, longest gap 150 -> 43 ms; half that was 18% slower, the
    # launches' fixed cost); every history of up to 512 tools keeps the full batch.
    evaluate.batch = max(1, _POINT_TOOLS // max(len(tools), 1))  # type: ignore[attr-defined]
    return evaluate


def project_callback(shapes: Sequence[ShapeModel]) -> Project:
    """The ``project`` callback of objects' rest ``shapes``: each object's points through
    :meth:`Shape.project <marble_core.shapes.Shape.project>` (spheres, drops and tori on their
    exact surfaces, cylinders' points strictly between the caps on the side; boxes and
    imported meshes left alone)."""
    ops = [of(shape) for shape in shapes]

    def project(points: ArrayF, owner: NDArray[np.int32]) -> ArrayF:
        out = np.array(points, dtype=np.float64, copy=True)
        if len(out) == 0:
            return out
        order = np.argsort(owner, kind="stable")
        ids, starts = np.unique(owner[order], return_index=True)
        for oid, idx in zip(ids, np.split(order, starts[1:]), strict=True):
            out[idx] = ops[int(oid)].project(out[idx])
        return out

    return project


def pattern_label(patterns: Sequence[Pattern | None]) -> Label | None:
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


@dataclass(frozen=True)
class RemeshJob:
    """A remesh of a scene's mesh as plain, picklable data.

    Attributes
    ----------
    rest, deformed : numpy.ndarray
        ``(N, 3)`` rest vertices and their deformed positions.
    faces : numpy.ndarray
        ``(M, 3)`` triangles.
    owner : numpy.ndarray
        ``(N,)`` object id of each vertex.
    tools : list of Tool
        The enabled tools in order.
    births : numpy.ndarray
        Per object, the index of the first tool that deforms it.
    shapes, patterns : list
        Per object, its rest shape (for exact projection) and colour pattern (or ``None``).
    settings : RemeshSettings
    """

    rest: np.ndarray
    deformed: np.ndarray
    faces: np.ndarray
    owner: np.ndarray
    tools: list[Tool]
    births: np.ndarray
    shapes: list[ShapeModel]
    patterns: list[Pattern | None]
    settings: RemeshSettings = field(repr=False)

    @classmethod
    def of_scene(cls, scene: Scene, backend: DeformBackend | None = None,
                 settings: RemeshSettings | None = None, *, mesh: Any = None) -> RemeshJob:
        """The job of remeshing ``scene`` from its tessellation (or ``mesh``, an evaluated
        ``scene.evaluate(backend)``), with the session's settings by default."""
        if settings is None:
            settings = RemeshSettings.from_session(
                getattr(scene.session, "remesh", None), scene.max_edge, scene.min_edge)
        if mesh is None:
            mesh = scene.evaluate(backend)
        return cls(rest=mesh.rest, deformed=mesh.points, faces=mesh.faces,
                   owner=mesh.object_id, tools=list(scene.tools),
                   births=np.array([o.birth for o in scene.objects], dtype=np.int32),
                   shapes=[o.shape for o in scene.objects],
                   patterns=[o.pattern for o in scene.objects], settings=settings)

    def run(self, backend: DeformBackend | None = None, **kw: Any) -> RemeshResult:
        """Remesh (``kw``: ``progress``, ``cancel``, ``max_passes``, ``refined``,
        ``local_order`` of :func:`~marble_core.remesh.remesh`); new points are evaluated with
        ``backend``. The result is numbered for locality unless ``local_order=False``: the
        app remeshes its results again, and the command line's must be the app's, vertex for
        vertex."""
        kw.setdefault("local_order", True)
        return remesh(self.rest, self.deformed, self.faces, self.owner,
                      evaluate_callback(self.tools, self.births, backend), self.settings,
                      project=project_callback(self.shapes), label=pattern_label(self.patterns),
                      **kw)


def remesh_scene(
    scene: Scene,
    backend: DeformBackend | None = None,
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
        ``progress``, ``cancel``, ``max_passes`` of :func:`~marble_core.remesh.remesh`.
    """
    return RemeshJob.of_scene(scene, backend, settings, mesh=mesh).run(backend, **kw)
