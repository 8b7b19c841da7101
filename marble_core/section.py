"""Exact cross sections: colour a plane by walking the history backwards (closed-form inverses).

Every tool is a bijection with a closed-form inverse (``shared/spec/tools.md``), so the colour
of any point Q of space after the whole history is known exactly, without a mesh: walk Q back
through the enabled tools, last first. At each object's *birth* (the moment of its creation
step) the walked point is tested against the object's rest solid; at a ``sphere`` step the
drop's solid is the inserted ball itself (a point inside it has no preimage: it belongs to the
drop, and its rest point is the current point). The first solid that contains the walked point
owns Q (walking backwards, so later objects win where a user overlapped two), and Q is
coloured by the owner's pattern evaluated at its rest point (its colour without a pattern).

The work splits in two:

- the *walk*: map every point back through runs of tools and report its position at each
  birth time (:func:`walk_back_numpy`, the float64 reference; the OpenCL kernel of
  ``opencl.section`` evaluates the same tool records backwards in float32). A walker is any
  object with ``walk_back(tools, points, stops)``;
- the *ownership* (:func:`resolve_owner`, host numpy): analytic inside tests for primitives and
  drops, the generalized winding number (:class:`~marble_core.winding.WindingTree`) for
  imported meshes.

Accuracy
--------
With the numpy walker everything is float64 and analytic: a section of primitives is exact to
rounding. A float32 walker moves boundary points by ~1e-6 of the scene size relative (more
where an inverse is ill-conditioned: next to a drop's surface ``cbrt(d³ - r³)`` has an
unbounded derivative, and near shell/vortex axes ``1/d`` magnifies rounding), so a pixel whose
centre lies within that distance of a colour boundary may differ from the float64 image; the
tests require at least 99.5% identical owners and colours. Imported meshes are classified by
their generalized winding number ``w`` (inside where ``|w| > 1/2``), evaluated with a
far-field (dipole) approximation of Barill et al. 2018 that is accurate to a few 1e-2 in ``w``
(measured max error 0.015 on an icosphere, 0.029 on ``spot.obj``; far from the surface ``w``
is 0 or 1, so only points within about a triangle size of the surface can be classified
differently from the exact sum); ``exact=True`` sums every triangle. Cost: about 1e-4 s per
query point inside the mesh's bounding box on one CPU core (the prefilter skips the others),
O(log F) per point, so 1e5 such points take ~10 s.

Examples
--------
>>> from marble_core.session import loads_session
>>> s = loads_session('{"format": "marble-session", "version": 1, "steps": ['
...     '{"type": "object", "color": "#ff0000",'
...     ' "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1}},'
...     '{"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": 1.0}]}')
>>> img = section_image(s, (0, 0, 0), (0, 0, 1), size=(64, 64), extent=1.0)
>>> img.shape, img[32, 32].tolist(), img[0, 0].tolist()
((64, 64, 3), [255, 0, 0], [255, 255, 255])
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from . import shapes
from .history import History
from .pattern import hex_to_rgb, pattern_colors
from .session import MeshShape, Session, ShapeModel
from .tools import Tool, frame_from_normal
from .winding import WindingTree

if TYPE_CHECKING:
    from .scene import Scene

__all__ = [
    "NumpySectionWalker",
    "SectionHistory",
    "SectionObject",
    "SectionWalker",
    "inside_rest",
    "plane_frame",
    "plane_grid",
    "resolve_owner",
    "section_colors",
    "section_history",
    "section_image",
    "section_owner",
    "walk_back_numpy",
]

#: Bytes of walked positions held at once by :func:`section_owner` (float64, all stops).
CHUNK_BYTES = 96 * 2**20


# ---------------------------------------------------------------------------------------------
# the history as the section needs it (no tessellation)


@dataclass
class SectionObject:
    """One object of a section: its rest solid, colour and birth.

    Attributes
    ----------
    id : int
        Creation order from 0 (as :class:`marble_core.scene.SceneObject` and exports).
    name, color : str
        Name and ``"#rrggbb"`` colour (the palette default of the scene when the step has none).
    pattern : object or None
        The step's pattern (session-v1.md), evaluated at rest points.
    step_index : int
        Index of the creating step in ``session.steps``.
    birth : int
        Number of enabled tools before the object's creation: its rest point is the walked
        point after undoing ``tools[birth:]``.
    shape : object
        The shape model (a :class:`~marble_core.session.SphereShape` for drops).
    mesh : tuple of numpy.ndarray, optional
        ``(vertices, faces)`` of an imported mesh at rest (``None`` for primitives).
    """

    id: int
    name: str
    color: str
    pattern: Any
    step_index: int
    birth: int
    shape: ShapeModel
    mesh: tuple[np.ndarray, np.ndarray] | None = None
    _tree: WindingTree | None = field(default=None, init=False, repr=False, compare=False)

    def share_tree(self, other: SectionObject) -> None:
        """Use ``other``'s winding tree (built or not) for the same rest mesh."""
        self._tree = other._tree

    def winding_tree(self) -> WindingTree:
        """The (cached) winding-number tree of an imported mesh."""
        if self.mesh is None:
            raise ValueError(f"object {self.id} is a {self.shape.kind}, not a mesh")
        if self._tree is None:
            self._tree = WindingTree(*self.mesh)
        return self._tree

    def rest_bounds(self) -> np.ndarray:
        """Axis-aligned bounds ``(2, 3)`` of the rest solid (as ``Scene.bounds``)."""
        return shapes.of(self.shape, mesh=self.mesh).bounds()


@dataclass
class SectionHistory:
    """The enabled tools and objects of a session, without tessellation.

    Attributes
    ----------
    tools : list of Tool
        Enabled tool steps in history order (drop insertions included), as ``Scene.tools``.
    objects : list of SectionObject
        Objects in creation order.
    bounds : numpy.ndarray
        ``(2, 3)`` bounds of all rest solids (``Scene.bounds``; zeros for an empty scene).
    """

    tools: list[Tool]
    objects: list[SectionObject]
    bounds: np.ndarray

    @property
    def stops(self) -> np.ndarray:
        """Distinct birth times, latest first (int64): where the walk reports positions."""
        births = sorted({o.birth for o in self.objects}, reverse=True)
        return np.asarray(births, dtype=np.int64)

    @property
    def diagonal(self) -> float:
        """Length of the rest bounding-box diagonal."""
        return float(np.linalg.norm(self.bounds[1] - self.bounds[0]))

    @classmethod
    def from_session(cls, session: Session, *, base_dir: Path | None = None) -> SectionHistory:
        """Read the enabled steps of ``session`` (ids, colours and births as ``Scene``).

        Parameters
        ----------
        session
            A validated session.
        base_dir
            Folder relative mesh paths are resolved against (default: the session's).
        """
        from .mesh_io import read_mesh

        base_dir = base_dir if base_dir is not None else getattr(session, "base_dir", None)
        history = History.from_session(session)
        objects: list[SectionObject] = []
        meshes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for o in history.objects:
            shape = o.shape
            mesh = None
            if isinstance(shape, MeshShape):
                key = str(shape.resolve(base_dir, allow_outside=session.allow_outside))
                if key not in meshes:
                    m = read_mesh(key)
                    meshes[key] = (np.asarray(m.vertices, np.float64),
                                   np.asarray(m.faces, np.int64))
                mesh = meshes[key]
            objects.append(SectionObject(
                id=o.id, name=o.name, color=o.color, pattern=o.pattern,
                step_index=o.step_index, birth=o.birth, shape=shape, mesh=mesh,
            ))
        tools = history.tools
        return cls(tools=tools, objects=objects, bounds=_union_bounds(objects))

    @classmethod
    def from_scene(cls, scene: Scene) -> SectionHistory:
        """Reuse a :class:`marble_core.scene.Scene` (its tools, objects and bounds)."""
        objects = [
            SectionObject(
                id=o.id, name=o.name, color=o.color, pattern=o.pattern,
                step_index=o.step_index, birth=o.birth, shape=o.shape,
                mesh=(o.rest_vertices, o.faces) if isinstance(o.shape, MeshShape) else None,
            )
            for o in scene.objects
        ]
        return cls(tools=list(scene.tools), objects=objects,
                   bounds=np.asarray(scene.bounds, dtype=np.float64))


def section_history(source: Any) -> SectionHistory:
    """A :class:`SectionHistory` from a session, a scene or a history (returned as is)."""
    if isinstance(source, SectionHistory):
        return source
    if isinstance(source, Session):
        return SectionHistory.from_session(source)
    if hasattr(source, "objects") and hasattr(source, "tools"):
        return SectionHistory.from_scene(source)
    raise TypeError(f"expected a Session, Scene or SectionHistory, got {type(source).__name__}")


def _union_bounds(objects: Sequence[SectionObject]) -> np.ndarray:
    if not objects:
        return np.zeros((2, 3))
    b = np.stack([o.rest_bounds() for o in objects])
    return np.array([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])


# ---------------------------------------------------------------------------------------------
# the plane


def plane_frame(normal: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(n, u, v)`` of a section plane: the wave tool's frame rule; image right u, up v.

    Raises
    ------
    ValueError
        ``normal`` is not a finite nonzero 3-vector.
    """
    n = np.asarray(normal, dtype=np.float64)
    if n.shape != (3,) or not np.all(np.isfinite(n)) or not np.linalg.norm(n) > 1e-12:
        raise ValueError(f"plane normal must be a finite nonzero 3-vector, got {normal!r}")
    return frame_from_normal(n)


def plane_grid(
    point: Sequence[float],
    normal: Sequence[float],
    size: tuple[int, int],
    extent: float,
) -> tuple[np.ndarray, tuple[int, int]]:
    """Pixel centres of a section image, as points of space.

    Parameters
    ----------
    point : sequence of 3 floats
        The plane point, at the image centre.
    normal : sequence of 3 floats
        The plane normal; the image's right and up directions are ``u`` and ``v`` of
        :func:`plane_frame`.
    size : tuple of int
        ``(width, height)`` in pixels.
    extent : float
        Half the span of the shorter image side (pixels are square, ``2 * extent / min(W, H)``
        wide).

    Returns
    -------
    points : numpy.ndarray
        float64 ``(H * W, 3)``, row-major from the top-left pixel.
    shape : tuple of int
        ``(H, W)``.
    """
    w, h = (int(size[0]), int(size[1]))
    if w < 1 or h < 1:
        raise ValueError(f"size must be positive, got {size!r}")
    if not (math.isfinite(extent) and extent > 0):
        raise ValueError(f"extent must be a positive finite number, got {extent!r}")
    p = np.asarray(point, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"plane point must be a finite 3-vector, got {point!r}")
    _, u, v = plane_frame(normal)
    pixel = 2.0 * float(extent) / min(w, h)
    x = (np.arange(w) + 0.5 - 0.5 * w) * pixel
    y = (0.5 * h - np.arange(h) - 0.5) * pixel
    pts = p + x[None, :, None] * u + y[:, None, None] * v
    return pts.reshape(-1, 3), (h, w)


# ---------------------------------------------------------------------------------------------
# the backward walk


@runtime_checkable
class SectionWalker(Protocol):
    """Maps points backwards through a tool history, reporting them at given times."""

    name: str

    def walk_back(
        self, tools: Sequence[Tool], points: np.ndarray, stops: Sequence[int]
    ) -> np.ndarray:
        """Positions ``(len(stops), N, 3)`` after undoing ``tools[stop:]`` for each stop."""
        ...


def check_stops(stops: Sequence[int], n_tools: int) -> np.ndarray:
    """Validate stops: integers in ``[0, n_tools]``, non-increasing (latest first)."""
    s = np.asarray(stops, dtype=np.int64).reshape(-1)
    if len(s) and (s.min() < 0 or s.max() > n_tools):
        raise ValueError(f"stops must lie in [0, {n_tools}], got {s.tolist()}")
    if np.any(np.diff(s) > 0):
        raise ValueError(f"stops must be non-increasing, got {s.tolist()}")
    return s


def walk_back_numpy(
    tools: Sequence[Tool], points: np.ndarray, stops: Sequence[int]
) -> np.ndarray:
    """Float64 reference walk: undo ``tools`` last first, recording each stop.

    Parameters
    ----------
    tools : sequence of Tool
        The enabled history.
    points : numpy.ndarray
        ``(N, 3)`` points after the whole history.
    stops : sequence of int
        Non-increasing times ``t`` in ``[0, len(tools)]``; row ``j`` of the result is the
        point mapped back through ``tools[stops[j]:]``. Points inside a drop map to its centre
        (:meth:`SphereInsertion.inverse`); ownership claims them before that matters.

    Returns
    -------
    numpy.ndarray
        float64 ``(len(stops), N, 3)``.
    """
    p = np.array(points, dtype=np.float64, copy=True)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    s = check_stops(stops, len(tools))
    out = np.empty((len(s), len(p), 3))
    k = len(tools)
    for j, stop in enumerate(s):
        while k > stop:
            k -= 1
            p = tools[k].inverse(p)
        out[j] = p
    return out


class NumpySectionWalker:
    """The float64 numpy walker (:func:`walk_back_numpy`)."""

    name = "numpy"

    def walk_back(
        self, tools: Sequence[Tool], points: np.ndarray, stops: Sequence[int]
    ) -> np.ndarray:
        """See :func:`walk_back_numpy`."""
        return walk_back_numpy(tools, points, stops)


def _walker(backend: Any) -> SectionWalker:
    if backend is None or backend == "numpy":
        return NumpySectionWalker()
    if hasattr(backend, "walk_back"):
        return backend
    if getattr(backend, "name", None) == "numpy":
        return NumpySectionWalker()
    raise TypeError(
        f"{backend!r} cannot walk a section backwards: pass None, 'numpy' or a walker such as "
        "opencl.section.OpenCLSectionWalker"
    )


# ---------------------------------------------------------------------------------------------
# inside tests


def inside_rest(obj: SectionObject, points: np.ndarray, *, exact: bool = False) -> np.ndarray:
    """True where rest points lie in the object's closed rest solid.

    Primitives and drops use the analytic tests of :mod:`marble_core.primitives`; imported
    meshes their generalized winding number (``|w| > 1/2``; ``exact`` sums every triangle),
    after a bounding-box prefilter.
    """
    p = np.asarray(points, dtype=np.float64)
    lo, hi = obj.rest_bounds()
    pad = 1e-9 * max(float(np.linalg.norm(hi - lo)), 1e-300)
    box = np.all((p >= lo - pad) & (p <= hi + pad), axis=1)
    out = np.zeros(len(p), dtype=bool)
    idx = np.flatnonzero(box)
    if not len(idx):
        return out
    q = p[idx]
    hit = shapes.of(obj.shape, mesh=obj.mesh).inside(q, exact=exact, winding=obj.winding_tree)
    out[idx] = hit
    return out


def resolve_owner(
    history: SectionHistory, positions: np.ndarray, *, exact: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Owners and rest points from walked positions.

    Parameters
    ----------
    history : SectionHistory
        Objects and tools.
    positions : numpy.ndarray
        ``(len(history.stops), N, 3)`` from a walker with ``stops = history.stops``.
    exact : bool
        Exact (brute-force) winding numbers for meshes.

    Returns
    -------
    owner : numpy.ndarray
        int32 ``(N,)``: the owning object id, -1 where no object is.
    rest : numpy.ndarray
        float64 ``(N, 3)``: the owner's rest point (NaN where there is no owner).
    """
    stops = history.stops
    if positions.ndim != 3 or positions.shape[0] != len(stops) or positions.shape[2] != 3:
        raise ValueError(
            f"positions must have shape ({len(stops)}, N, 3), got {positions.shape}"
        )
    n = positions.shape[1]
    owner = np.full(n, -1, dtype=np.int32)
    rest = np.full((n, 3), np.nan)
    for j, stop in enumerate(stops):
        # walking backwards: among objects created at the same time the later one wins
        for obj in sorted((o for o in history.objects if o.birth == stop), key=lambda o: -o.id):
            free = np.flatnonzero(owner < 0)
            if not len(free):
                return owner, rest
            p = positions[j, free]
            hit = inside_rest(obj, p, exact=exact)
            owner[free[hit]] = obj.id
            rest[free[hit]] = p[hit]
    return owner, rest


def section_owner(
    source: Any,
    points: np.ndarray,
    backend: Any = None,
    *,
    exact: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Which object owns each point after the whole history, and its rest point.

    Parameters
    ----------
    source : Session, Scene or SectionHistory
        The history.
    points : numpy.ndarray
        ``(N, 3)`` query points in the final (deformed) space.
    backend : optional
        ``None``/``"numpy"`` (float64 reference) or a walker with ``walk_back`` (e.g.
        ``opencl.section.OpenCLSectionWalker``).
    exact : bool
        Brute-force winding numbers for imported meshes (default: the far-field tree).

    Returns
    -------
    owner : numpy.ndarray
        int32 ``(N,)`` object ids, -1 where no object is.
    rest : numpy.ndarray
        float64 ``(N, 3)`` rest points of the owners (NaN where there is none).
    """
    history = section_history(source)
    walker = _walker(backend)
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    stops = history.stops
    owner = np.full(len(p), -1, dtype=np.int32)
    rest = np.full((len(p), 3), np.nan)
    if not len(stops) or not len(p):
        return owner, rest
    chunk = max(4096, CHUNK_BYTES // (24 * len(stops)))
    for a in range(0, len(p), chunk):
        b = min(a + chunk, len(p))
        walked = walker.walk_back(history.tools, p[a:b], [int(s) for s in stops])
        owner[a:b], rest[a:b] = resolve_owner(history, walked, exact=exact)
    return owner, rest


def section_colors(
    history: SectionHistory,
    owner: np.ndarray,
    rest: np.ndarray,
    background: tuple[int, int, int] = (255, 255, 255),
) -> np.ndarray:
    """uint8 ``(N, 3)`` colours: each owner's pattern at its rest point, else ``background``."""
    out = np.empty((len(owner), 3), dtype=np.uint8)
    out[:] = np.asarray(background, dtype=np.uint8)
    for obj in history.objects:
        idx = np.flatnonzero(owner == obj.id)
        if len(idx):
            out[idx] = pattern_colors(obj.pattern, obj.color, rest[idx])
    return out


def section_image(
    session: Any,
    plane_point: Sequence[float],
    plane_normal: Sequence[float],
    size: tuple[int, int],
    extent: float | None = None,
    background: tuple[int, int, int] | str = (255, 255, 255),
    backend: Any = None,
    *,
    exact: bool = False,
) -> np.ndarray:
    """The exact cross section of a session through a plane, as an RGB image.

    Parameters
    ----------
    session : Session, Scene or SectionHistory
        The history.
    plane_point, plane_normal : sequence of 3 floats
        The plane; the point is the image centre, right and up are ``u`` and ``v`` of
        :func:`plane_frame` (the wave tool's frame rule).
    size : tuple of int
        ``(width, height)``.
    extent : float, optional
        Half the span of the shorter side (default: half the rest bounding-box diagonal, or 1
        for an empty scene).
    background : tuple of int or str
        RGB or ``"#rrggbb"`` where no object is.
    backend : optional
        See :func:`section_owner`.
    exact : bool
        Brute-force winding numbers for imported meshes.

    Returns
    -------
    numpy.ndarray
        uint8 ``(H, W, 3)``, row 0 at the top.
    """
    history = section_history(session)
    if extent is None:
        extent = 0.5 * history.diagonal or 1.0
    if isinstance(background, str):
        background = hex_to_rgb(background)
    pts, shape = plane_grid(plane_point, plane_normal, size, extent)
    owner, rest = section_owner(history, pts, backend, exact=exact)
    return section_colors(history, owner, rest, background).reshape(shape + (3,))
