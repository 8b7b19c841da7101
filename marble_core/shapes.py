"""Per shape kind, the geometry of an object's rest shape, in one place.

An object is a sphere, torus, box or cylinder (the analytic primitives of
:mod:`marble_core.primitives`) or an imported mesh. :func:`of` wraps a shape model of
:mod:`marble_core.session` in the adapter of its kind (:data:`KINDS`): it is the only place
where a shape's kind is dispatched. Every adapter has

- :meth:`Shape.bounds`: exact axis-aligned bounds at rest;
- :meth:`Shape.tessellate`: the rest mesh at a ``max_edge`` (a mesh: its file's);
- :meth:`Shape.estimate_faces`: the faces of that tessellation, without making it;
- :meth:`Shape.volume`: the exact volume of the solid (``None`` for a mesh);
- :meth:`Shape.project`: where the remesher puts a new rest point (on the curved surface);
- :meth:`Shape.inside`: the inside test of the closed solid.

Examples
--------
>>> from marble_core.session import SphereShape
>>> ball = of(SphereShape(center=(0, 0, 1), radius=2.0))
>>> ball.kind, round(ball.volume(), 6), ball.bounds().tolist()
('sphere', 33.510322, [[-2.0, -2.0, -1.0], [2.0, 2.0, 3.0]])
>>> ball.inside([[0, 0, 2.9], [0, 0, 3.1]]).tolist()
[True, False]
>>> ball.project([[0, 0, 5.0]]).tolist()
[[0.0, 0.0, 3.0]]
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, MutableMapping
from pathlib import Path
from typing import Any, ClassVar, Generic, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import primitives
from .session import BoxShape, CylinderShape, MeshShape, ShapeModel, SphereShape, TorusShape
from .winding import WindingTree, winding_number

__all__ = ["KINDS", "Box", "Cylinder", "Mesh", "MeshArrays", "Shape", "Sphere", "Torus",
           "load_mesh", "of"]

#: ``(vertices, faces)``: float64 ``(N, 3)`` and int64 ``(M, 3)``.
MeshArrays = tuple[NDArray[np.float64], NDArray[np.int64]]

_M = TypeVar("_M")

_SQRT3_2 = math.sqrt(3.0) / 2.0
_SQRT3_4 = _SQRT3_2 / 2.0


def load_mesh(shape: MeshShape, base_dir: Path | None,
              cache: MutableMapping[str, Any]) -> MeshArrays:
    """The ``(vertices, faces)`` of a mesh shape's file, read once a path into ``cache``.

    The path is resolved against ``base_dir`` without the outside check: callers refuse
    paths that leave the session's folder first (with their JSON paths).
    """
    from .mesh_io import read_mesh

    path = shape.resolve(base_dir, allow_outside=True)
    key = str(path)
    if key not in cache:
        mesh = read_mesh(path)
        cache[key] = (mesh.vertices, mesh.faces)
    return cache[key]


def _disc(axis: ArrayLike) -> NDArray[np.float64]:
    """Per world axis, the half extent of a unit disc with normal ``axis``, and ``|a|``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    # Exact bounds of a disc of radius R with normal a: R * sqrt(1 - a_i^2) per axis.
    return np.stack([np.sqrt(np.clip(1.0 - a**2, 0.0, 1.0)), np.abs(a)])


@functools.cache
def _ico_constant() -> float:
    """``max_edge * frequency / radius`` of a fine icosphere (its frequency rule)."""
    return 64 * primitives.ico_unit_max_edge(64)


class Shape(Generic[_M]):
    """The geometry of one rest shape (base of the adapters; build them with :func:`of`).

    Parameters
    ----------
    model
        The session's shape model, as :attr:`model`.
    mesh, base_dir, cache
        Where a mesh shape's ``(vertices, faces)`` come from: given, or read from its file
        (resolved against ``base_dir``) into ``cache`` on first use. Primitives ignore them.
    """

    #: The session's ``kind`` of the shape.
    kind: ClassVar[str]
    #: Whether the shape is an analytic primitive (not an imported mesh).
    analytic: ClassVar[bool] = True

    def __init__(self, model: _M, *, mesh: MeshArrays | None = None,
                 base_dir: Path | None = None,
                 cache: MutableMapping[str, Any] | None = None) -> None:
        self.model = model

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.model!r})"

    def bounds(self) -> NDArray[np.float64]:
        """Exact axis-aligned bounds ``(2, 3)`` of the rest solid (a mesh: its vertices')."""
        raise NotImplementedError

    def tessellate(self, max_edge: float) -> MeshArrays:
        """The closed rest mesh, no edge longer than ``max_edge`` (a mesh: its file's)."""
        raise NotImplementedError

    def estimate_faces(self, max_edge: float) -> float:
        """Faces :meth:`tessellate` would make at ``max_edge`` (within about 10%), from the
        formulas of :mod:`marble_core.primitives`, without tessellating (a mesh: exact)."""
        raise NotImplementedError

    def volume(self) -> float | None:
        """Exact volume of the solid (``None`` for an imported mesh)."""
        raise NotImplementedError

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        """Rest points ``(N, 3)`` moved onto the curved rest surface (new float64 array).

        The remesher places a new point between two surface points, which lies on the
        surface where that is flat: the points are left where they are on boxes, on the
        caps' side of cylinders (``|z| >= h/2``, up to 1e-9 relative) and on imported
        meshes; spheres and tori move them to their closest surface point, cylinders
        radially onto the side.
        """
        raise NotImplementedError

    def inside(self, points: ArrayLike, *, exact: bool = False,
               winding: Callable[[], WindingTree] | None = None) -> NDArray[np.bool_]:
        """True where points ``(N, 3)`` lie in the closed rest solid.

        Primitives use the analytic tests of :mod:`marble_core.primitives`; a mesh its
        generalized winding number (``|w| > 1/2``): the tree ``winding()`` returns (a cached
        :class:`~marble_core.winding.WindingTree`; a new one by default), or the exact sum
        over every triangle with ``exact``.
        """
        raise NotImplementedError


class Sphere(Shape[SphereShape]):
    """A sphere of ``center`` and ``radius`` (drops are spheres too)."""

    kind = "sphere"

    def bounds(self) -> NDArray[np.float64]:
        c = np.asarray(self.model.center, dtype=np.float64)
        ext = np.full(3, float(self.model.radius))
        return np.array([c - ext, c + ext])

    def tessellate(self, max_edge: float) -> MeshArrays:
        return primitives.icosphere(self.model.center, self.model.radius, max_edge)

    def estimate_faces(self, max_edge: float) -> float:
        n = max(1.0, math.ceil(_ico_constant() * self.model.radius / float(max_edge)))
        return 20.0 * n * n

    def volume(self) -> float | None:
        return 4.0 / 3.0 * np.pi * self.model.radius**3

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        return primitives.project_sphere(points, self.model.center, self.model.radius)

    def inside(self, points: ArrayLike, *, exact: bool = False,
               winding: Callable[[], WindingTree] | None = None) -> NDArray[np.bool_]:
        return primitives.inside_sphere(points, self.model.center, self.model.radius)


class Torus(Shape[TorusShape]):
    """A torus of ``center``, ``axis``, ``major_radius`` and ``minor_radius``."""

    kind = "torus"

    def bounds(self) -> NDArray[np.float64]:
        s = self.model
        c = np.asarray(s.center, dtype=np.float64)
        ext = s.major_radius * _disc(s.axis)[0] + s.minor_radius
        return np.array([c - ext, c + ext])

    def tessellate(self, max_edge: float) -> MeshArrays:
        s = self.model
        return primitives.torus(s.center, s.axis, s.major_radius, s.minor_radius, max_edge)

    def estimate_faces(self, max_edge: float) -> float:
        # primitives.torus's first ring layout: an even number (>= 4) of rings around the
        # tube, each of about 2 pi R / s vertices (a thin tube keeps 4 rings: not an area)
        s = 0.745 * float(max_edge)
        minor, major = self.model.minor_radius, self.model.major_radius
        rings = max(4, math.ceil(2.0 * math.pi * minor / (_SQRT3_2 * s)))
        rings += rings % 2
        s = min(s, 2.0 * math.pi * minor / rings / _SQRT3_2)
        return 2.0 * rings * max(3.0, 2.0 * math.pi * major / s)

    def volume(self) -> float | None:
        return 2.0 * np.pi**2 * self.model.major_radius * self.model.minor_radius**2

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        s = self.model
        return primitives.project_torus(points, s.center, s.axis, s.major_radius,
                                        s.minor_radius)

    def inside(self, points: ArrayLike, *, exact: bool = False,
               winding: Callable[[], WindingTree] | None = None) -> NDArray[np.bool_]:
        s = self.model
        return primitives.inside_torus(points, s.center, s.axis, s.major_radius,
                                       s.minor_radius)


class Box(Shape[BoxShape]):
    """An axis-aligned box of ``center`` and ``size``."""

    kind = "box"

    def bounds(self) -> NDArray[np.float64]:
        c = np.asarray(self.model.center, dtype=np.float64)
        ext = np.asarray(self.model.size, dtype=np.float64) / 2
        return np.array([c - ext, c + ext])

    def tessellate(self, max_edge: float) -> MeshArrays:
        return primitives.box(self.model.center, self.model.size, max_edge)

    def estimate_faces(self, max_edge: float) -> float:
        h = float(max_edge)
        nx, ny, nz = (max(1.0, math.ceil(math.sqrt(2.0) * x / h)) for x in self.model.size)
        return 4.0 * (nx * ny + ny * nz + nz * nx)

    def volume(self) -> float | None:
        return float(np.prod(self.model.size))

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        return np.array(points, dtype=np.float64, copy=True)  # flat faces

    def inside(self, points: ArrayLike, *, exact: bool = False,
               winding: Callable[[], WindingTree] | None = None) -> NDArray[np.bool_]:
        return primitives.inside_box(points, self.model.center, self.model.size)


class Cylinder(Shape[CylinderShape]):
    """A closed cylinder of ``center`` (mid-axis), ``axis``, ``radius`` and ``height``."""

    kind = "cylinder"

    def bounds(self) -> NDArray[np.float64]:
        s = self.model
        c = np.asarray(s.center, dtype=np.float64)
        disc, along = _disc(s.axis)
        ext = s.radius * disc + s.height / 2 * along
        return np.array([c - ext, c + ext])

    def tessellate(self, max_edge: float) -> MeshArrays:
        s = self.model
        return primitives.cylinder(s.center, s.axis, s.radius, s.height, max_edge)

    def estimate_faces(self, max_edge: float) -> float:
        h = float(max_edge)
        r = self.model.radius
        n = max(3.0, math.ceil(2.0 * math.pi * r / h))
        m = max(1.0, math.ceil(self.model.height / (math.sqrt(3.0) / 2.0 * 2.0 * math.pi * r
                                                    / n)))
        return 2.0 * n * m + 2.0 * (2.0 * math.pi * r * r) / (_SQRT3_4 * h * h)

    def volume(self) -> float | None:
        return np.pi * self.model.radius**2 * self.model.height

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        s = self.model
        p = np.asarray(points, dtype=np.float64)
        _, _, w = primitives.axis_frame(s.axis)
        z = (p - np.asarray(s.center)) @ w
        side = np.abs(z) < 0.5 * s.height * (1.0 - 1e-9)
        proj = primitives.project_cylinder_side(p, s.center, s.axis, s.radius)
        return np.where(side[:, None], proj, p)

    def inside(self, points: ArrayLike, *, exact: bool = False,
               winding: Callable[[], WindingTree] | None = None) -> NDArray[np.bool_]:
        s = self.model
        return primitives.inside_cylinder(points, s.center, s.axis, s.radius, s.height)


class Mesh(Shape[MeshShape]):
    """An imported triangle mesh (its file's vertices and faces, at rest)."""

    kind = "mesh"
    analytic = False

    def __init__(self, model: MeshShape, *, mesh: MeshArrays | None = None,
                 base_dir: Path | None = None,
                 cache: MutableMapping[str, Any] | None = None) -> None:
        super().__init__(model)
        self._mesh = mesh
        self._base_dir = base_dir
        self._cache: MutableMapping[str, Any] = cache if cache is not None else {}

    @property
    def arrays(self) -> MeshArrays:
        """``(vertices, faces)``: given, else read once (:func:`load_mesh`)."""
        if self._mesh is None:
            self._mesh = load_mesh(self.model, self._base_dir, self._cache)
        return self._mesh

    def bounds(self) -> NDArray[np.float64]:
        v = self.arrays[0]
        return np.array([v.min(axis=0), v.max(axis=0)])

    def tessellate(self, max_edge: float) -> MeshArrays:
        return self.arrays

    def estimate_faces(self, max_edge: float) -> float:
        return float(len(self.arrays[1]))

    def volume(self) -> float | None:
        return None

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        return np.array(points, dtype=np.float64, copy=True)  # no surface to go back to

    def inside(self, points: ArrayLike, *, exact: bool = False,
               winding: Callable[[], WindingTree] | None = None) -> NDArray[np.bool_]:
        q = np.asarray(points, dtype=np.float64)
        vertices, faces = self.arrays
        if exact:
            w = winding_number(vertices, faces, q)
        else:
            w = (winding() if winding is not None else WindingTree(vertices, faces))(q)
        return np.abs(w) > 0.5


#: The adapter of each shape kind of the session format.
KINDS: dict[str, type[Shape[Any]]] = {
    cls.kind: cls for cls in (Sphere, Torus, Box, Cylinder, Mesh)
}


def of(shape: ShapeModel, *, mesh: MeshArrays | None = None, base_dir: Path | None = None,
       cache: MutableMapping[str, Any] | None = None) -> Shape[Any]:
    """The adapter of a session shape model, by its ``kind``.

    Parameters
    ----------
    shape
        A shape model (``SphereShape``, ..., ``MeshShape`` of :mod:`marble_core.session`).
    mesh, base_dir, cache
        A mesh shape's ``(vertices, faces)``, or the folder its path resolves against and
        the files already read (see :class:`Shape`); primitives ignore them.

    Raises
    ------
    ValueError
        An unknown kind.

    Examples
    --------
    >>> from marble_core.session import BoxShape
    >>> box = of(BoxShape(center=(0, 0, 0), size=(1, 2, 3)))
    >>> type(box).__name__, box.volume(), box.analytic
    ('Box', 6.0, True)
    """
    kind = shape.kind
    cls = KINDS.get(kind)
    if cls is None:
        raise ValueError(f"unknown shape kind {kind!r}")
    return cls(shape, mesh=mesh, base_dir=base_dir, cache=cache)
