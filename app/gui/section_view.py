"""The section plane of the viewport: a draggable plane, the mesh clipped at it, the exact section.

:class:`SectionPlane` shows a VTK implicit-plane widget (drag the plane along its normal, drag
the arrow to rotate it), clips the mesh actors at the plane (a ``vtkPlane`` clipping plane on
their mappers: the half the normal points to is cut away) and lays the *exact* cross section
(:func:`marble_core.section.section_owner`, walked back through the closed-form inverses; on
the OpenCL device when the engine uses one) on the plane as a textured quad.

The image is centred on the projection of the model's (deformed) bounding box centre onto the
plane and covers the box; its right and up are ``u`` and ``v`` of
:func:`marble_core.section.plane_frame`. While the plane is dragged a coarse image (long side
:data:`COARSE`) is computed, on release a sharp one (:data:`SHARP`). An image that is expected
to take more than :data:`SYNC_BUDGET_S` is computed in the background
(:class:`~app.gui.qt_jobs.BackgroundJobs`, policy ``"finish"``): one job runs at a time, the
newest request waits (older waiting requests are dropped), and every result carries a revision
tag: a result older than the image shown, or computed for another history, is dropped.

The section follows the committed history (the timeline and a drag in progress do not change
it).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyvista as pv
from PySide6.QtCore import QObject, Signal

from marble_core import shapes
from marble_core.scene import object_births
from marble_core.section import (
    SectionHistory,
    SectionObject,
    plane_frame,
    plane_grid,
    section_colors,
    section_owner,
)
from marble_core.text import one_line

from .engine import SceneEngine
from .qt_jobs import BackgroundJobs
from .viewport import MeshView

__all__ = ["COARSE", "SHARP", "SectionPlane", "SectionRequest", "SectionResult",
           "compute_section", "engine_history", "section_frame"]

#: Long side in pixels of the image computed while the plane is dragged.
COARSE = 160
#: Long side in pixels of the image computed when the plane is released (or set).
SHARP = 512
#: Images expected to take longer than this are computed off the GUI thread.
SYNC_BUDGET_S = 0.05
#: RGBA of the plane where no object is: a faint tint that shows the plane's extent.
EMPTY_RGBA = (120, 130, 150, 40)


@dataclass(frozen=True)
class SectionRequest:
    """One section image to compute: the plane's frame, pixel size and the history.

    Attributes
    ----------
    revision : int
        Increases with every request; results older than the image shown are dropped.
    history_key : int
        The document revision the history is from.
    center, normal : numpy.ndarray
        Image centre (on the plane) and unit normal.
    size : tuple of int
        ``(width, height)`` in pixels.
    extent : float
        Half the span of the shorter side (as :func:`marble_core.section.section_image`).
    history : SectionHistory
        Tools and objects.
    """

    revision: int
    history_key: int
    center: np.ndarray
    normal: np.ndarray
    size: tuple[int, int]
    extent: float
    history: SectionHistory

    @property
    def half_sizes(self) -> tuple[float, float]:
        """Half width and half height of the image on the plane, in world units."""
        w, h = self.size
        pixel = 2.0 * self.extent / min(w, h)
        return 0.5 * w * pixel, 0.5 * h * pixel


@dataclass(frozen=True)
class SectionResult:
    """A computed section: its request, the RGBA image (row 0 at the top) and its time."""

    request: SectionRequest
    rgba: np.ndarray
    seconds: float


def engine_history(engine: SceneEngine, cache: dict[str, Any] | None = None) -> SectionHistory:
    """The committed history of ``engine`` as a :class:`SectionHistory` (no file reads).

    The engine's scene is rebuilt only when the objects change, so the tools and every
    object's birth come from the engine's current history. ``cache`` (a dict the caller keeps)
    keeps the objects, and so the winding-number trees of imported meshes, between calls.
    """
    scene = engine.scene
    if scene is None:
        return SectionHistory(tools=[], objects=[], bounds=np.zeros((2, 3)))
    on = [k for k, e in enumerate(engine.enabled) if e]
    tools = [engine.tools[k] for k in on]
    births = tuple(int(b) for b in object_births([engine.tool_steps[k] for k in on],
                                                  [o.step_index for o in scene.objects]))
    cache = cache if cache is not None else {}
    key = (id(scene), births)
    if cache.get("key") != key:
        old = {o.id: o for o in cache.get("objects", [])} if cache.get("scene") is scene \
            else {}
        objects = []
        for o, birth in zip(scene.objects, births, strict=True):
            obj = SectionObject(
                id=o.id, name=o.name, color=o.color, pattern=o.pattern,
                step_index=o.step_index, birth=birth, shape=o.shape,
                mesh=None if shapes.KINDS[o.shape.kind].analytic else (o.rest_vertices, o.faces),
            )
            if o.id in old:
                obj.share_tree(old[o.id])  # built lazily by the first section through it
            objects.append(obj)
        cache.update(key=key, scene=scene, objects=objects)
    return SectionHistory(tools=tools, objects=cache["objects"],
                          bounds=np.asarray(scene.bounds, dtype=np.float64))


def section_frame(
    bounds: np.ndarray, origin: Sequence[float], normal: Sequence[float], long_side: int
) -> tuple[np.ndarray, tuple[int, int], float]:
    """Centre, pixel size and extent of a section image that covers ``bounds`` (2, 3).

    The centre is the box centre projected onto the plane; the image spans the box's eight
    corners projected onto ``u`` and ``v`` (plus 4 %), with ``long_side`` pixels along the
    longer side and square pixels.
    """
    n, u, v = plane_frame(normal)
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    mid = (lo + hi) / 2
    o = np.asarray(origin, dtype=np.float64)
    center = mid - float((mid - o) @ n) * n
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])]) - center
    hu = max(float(np.abs(corners @ u).max()), 1e-6) * 1.04
    hv = max(float(np.abs(corners @ v).max()), 1e-6) * 1.04
    ratio = min(max(hu / hv, 0.25), 4.0)
    if ratio >= 1:
        w, h = int(long_side), max(8, int(round(long_side / ratio)))
    else:
        w, h = max(8, int(round(long_side * ratio))), int(long_side)
    m = min(w, h)
    extent = max(hu * m / w, hv * m / h)
    return center, (w, h), extent


#: Share of white mixed into the cut face: the section reads as a cut, distinct from the lit
#: surface of the same colour, while every pattern colour stays its own (the map is 1:1).
CUT_TINT = 0.3


def cut_face(rgb: np.ndarray) -> np.ndarray:
    """uint8 colours of the cut face from the objects' exact colours ``rgb`` (..., 3)."""
    c = np.asarray(rgb, dtype=np.float64)
    return np.rint(c + (255.0 - c) * CUT_TINT).astype(np.uint8)


def compute_section(request: SectionRequest, walker: Any = None) -> SectionResult:
    """Compute the RGBA image of ``request`` (any thread; ``walker``: see ``section_owner``).

    Pixels inside an object have its exact colour (as ``section_image``) lightened by
    :func:`cut_face`, and alpha 255; the others :data:`EMPTY_RGBA`.
    """
    t0 = time.perf_counter()
    pts, shape = plane_grid(request.center, request.normal, request.size, request.extent)
    owner, rest = section_owner(request.history, pts, walker)
    rgb = section_colors(request.history, owner, rest, EMPTY_RGBA[:3])
    inside = owner >= 0
    rgb[inside] = cut_face(rgb[inside])
    rgba = np.empty((len(owner), 4), dtype=np.uint8)
    rgba[:, :3] = rgb
    rgba[:, 3] = np.where(owner >= 0, 255, EMPTY_RGBA[3])
    return SectionResult(request, rgba.reshape(shape + (4,)), time.perf_counter() - t0)


class SectionPlane(QObject):
    """The section plane of a :class:`~app.gui.viewport.MeshView` (see the module docstring).

    Parameters
    ----------
    view : MeshView
        The viewport (its plotter must have an interactor for the widget: the window's).
    engine : SceneEngine
        The evaluated model (its committed history is sectioned).
    revision : callable, optional
        Returns the document revision (tags results; default: a counter of :meth:`refresh`).
    parent : QObject, optional

    Signals
    -------
    updated(int, str)
        A section image was applied: its revision and ``"coarse"`` or ``"sharp"``.
    failed(str)
        Computing a section failed (the message).
    """

    updated = Signal(int, str)
    failed = Signal(str)

    def __init__(self, view: MeshView, engine: SceneEngine, revision: Any = None,
                 parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.view = view
        self.engine = engine
        self._doc_revision = revision
        self._history_rev = 0
        self.enabled = False
        self._placed = False
        self.origin = np.zeros(3)
        self.normal = np.array([0.0, 0.0, 1.0])
        self.widget: Any = None
        self.representation: Any = None
        self.quad: pv.PolyData | None = None
        self.quad_actor: Any = None
        self.texture: Any = None
        self.image: np.ndarray | None = None  # RGBA shown, row 0 at the top
        self.shown: SectionRequest | None = None
        self.last_seconds: dict[str, float] = {}
        self._px_seconds = 2e-6  # estimated seconds per pixel (measured after each image)
        self._rev = 0
        self._cache: dict[str, Any] = {}
        self._walker: Any = None
        self._walker_backend: Any = None
        self.jobs = BackgroundJobs("section", self, policy="finish")
        self.jobs.finished.connect(lambda outcome: self._job_done(outcome.result))
        self.jobs.failed.connect(self._job_failed)
        self.jobs.cancelled.connect(lambda rev: self.quality.pop(rev, None))
        self.jobs.dropped.connect(lambda rev: self.quality.pop(rev, None))
        self.quality: dict[int, str] = {}

    # -- public API -------------------------------------------------------------------------

    @property
    def busy(self) -> bool:
        """A section image is being computed (or waits)."""
        return self.jobs.busy

    def set_enabled(self, on: bool) -> None:
        """Show or hide the plane widget, the clipping and the section."""
        on = bool(on)
        if on == self.enabled:
            return
        self.enabled = on
        if on:
            b = self.view.bounds()
            if not self._placed:
                self.origin = (b[0] + b[1]) / 2
                self._placed = True
            self._make_widget(b)
            self.view.set_clip_plane(self.origin, self.normal)
            self._request(SHARP)
        else:
            self.jobs.cancel()  # drop what waits or runs
            if self.widget is not None:
                self.widget.Off()
            if self.quad_actor is not None:
                self.view.plotter.remove_actor(self.quad_actor, render=False)
            self.quad_actor = self.quad = self.texture = None
            self.image = self.shown = None
            self.view.set_clip_plane(None)
        self.view.render()

    def set_plane(self, origin: Sequence[float], normal: Sequence[float],
                  final: bool = True) -> None:
        """Move the plane (and the widget); ``final=False``: a coarse image, as while dragging."""
        n = np.asarray(normal, dtype=np.float64)
        n = plane_frame(n)[0]
        self.origin = np.asarray(origin, dtype=np.float64).copy()
        self.normal = n
        self._placed = True
        if self.representation is not None:
            self.representation.SetOrigin(*self.origin)
            self.representation.SetNormal(*self.normal)
        if self.enabled:
            self.view.set_clip_plane(self.origin, self.normal)
            self._request(SHARP if final else COARSE)
            self.view.render()

    def refresh(self) -> None:
        """The model changed: recompute the section (sharp) for the current history."""
        self._history_rev += 1
        if self.enabled:
            self.view.set_clip_plane(self.origin, self.normal)  # the mesh may be new
            if self.representation is not None:
                self._place(self.view.bounds())
            self._request(SHARP)

    def add_copy_to(self, plotter: Any) -> Any:
        """Add the section quad shown (if any) to another plotter (screenshots)."""
        if self.quad_actor is None or self.quad is None:
            return None
        return plotter.add_mesh(self.quad.copy(), texture=self.texture, lighting=False,
                                show_scalar_bar=False)

    def wait(self, timeout_ms: int = 10000) -> bool:
        """Block until no job runs (tests); results are delivered by the event loop."""
        return self.jobs.wait_idle(timeout_ms / 1000)

    def shutdown(self) -> None:
        """Stop: drop waiting work, wait for a running job, remove the widget."""
        self.jobs.shutdown()
        if self.widget is not None:
            self.widget.Off()
            self.widget.SetInteractor(None)
            self.widget = None

    # -- the widget -------------------------------------------------------------------------

    def _make_widget(self, bounds: np.ndarray) -> None:
        if self.widget is not None:
            self._place(bounds)
            self.widget.On()
            return
        from vtkmodules.vtkInteractionWidgets import (
            vtkImplicitPlaneRepresentation,
            vtkImplicitPlaneWidget2,
        )

        rep = vtkImplicitPlaneRepresentation()
        rep.SetPlaceFactor(1.0)
        rep.DrawPlaneOff()  # the section quad is the plane
        rep.OutlineTranslationOff()
        rep.ScaleEnabledOff()
        rep.SetTubing(True)
        rep.SetEdgeColor(0.10, 0.55, 0.95)  # the plane's rim, where it meets the box
        # The app's colours, not VTK's white box: a quiet grey-blue outline, the gizmo blue
        # for the handles and the preview orange while dragging (the representation applies
        # these over its properties' colours).
        rep.SetForegroundColor(0.42, 0.46, 0.56)
        rep.SetHandleColor(0.10, 0.55, 0.95)
        rep.SetInteractionColor(1.0, 0.55, 0.10)
        for prop in (rep.GetOutlineProperty(), rep.GetSelectedOutlineProperty()):
            prop.SetColor(0.42, 0.46, 0.56)
            prop.SetOpacity(0.35)
            prop.LightingOff()
            prop.SetLineWidth(1.0)
        rep.GetNormalProperty().SetColor(0.10, 0.55, 0.95)
        rep.GetSelectedNormalProperty().SetColor(1.0, 0.55, 0.10)
        self.representation = rep
        self._place(bounds)
        widget = vtkImplicitPlaneWidget2()
        widget.SetInteractor(self.view.plotter.iren.interactor)
        widget.SetRepresentation(rep)
        widget.AddObserver("StartInteractionEvent", self._drag_start)
        widget.AddObserver("InteractionEvent", self._dragged)
        widget.AddObserver("EndInteractionEvent", self._drag_end)
        self.widget = widget
        widget.On()

    def _place(self, bounds: np.ndarray) -> None:
        b = np.asarray(bounds, dtype=np.float64)
        pad = 0.08 * max(float(np.linalg.norm(b[1] - b[0])), 1e-6)
        lo, hi = b[0] - pad, b[1] + pad
        self.origin = np.clip(self.origin, lo, hi)
        self.representation.PlaceWidget([lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]])
        self.representation.SetOrigin(*self.origin)
        self.representation.SetNormal(*self.normal)

    def _read_widget(self) -> None:
        self.origin = np.asarray(self.representation.GetOrigin(), dtype=np.float64)
        self.normal = plane_frame(self.representation.GetNormal())[0]
        self.view.set_clip_plane(self.origin, self.normal)

    def _drag_start(self, *_: Any) -> None:
        self.view.set_interactive(True)

    def _dragged(self, *_: Any) -> None:
        self._read_widget()
        self._request(COARSE)

    def _drag_end(self, *_: Any) -> None:
        self._read_widget()
        self.view.set_interactive(False)
        self._request(SHARP)
        self.view.render()

    # -- computing --------------------------------------------------------------------------

    def _history_key(self) -> int:
        if self._doc_revision is not None:
            return int(self._doc_revision())
        return self._history_rev

    def walker(self) -> Any:
        """The section walker: OpenCL on the engine's device, else ``None`` (numpy)."""
        backend = self.engine.backend
        if self.engine.backend_name != "opencl":
            return None
        if self._walker_backend is not backend:
            self._walker_backend = backend
            try:
                from opencl.section import OpenCLSectionWalker

                self._walker = OpenCLSectionWalker.from_backend(backend)
            except Exception:  # noqa: BLE001 - the numpy walker is always there
                self._walker = None
        return self._walker

    def make_request(self, long_side: int) -> SectionRequest:
        """The request for the current plane at ``long_side`` pixels (does not compute it)."""
        self._rev += 1
        center, size, extent = section_frame(self.view.bounds(), self.origin, self.normal,
                                             long_side)
        return SectionRequest(self._rev, self._history_key(), center, self.normal.copy(),
                              size, extent, engine_history(self.engine, self._cache))

    def _request(self, long_side: int) -> None:
        if self.engine.scene is None:
            return
        request = self.make_request(long_side)
        self.quality[request.revision] = "sharp" if long_side >= SHARP else "coarse"
        pixels = request.size[0] * request.size[1]
        if not self.jobs.busy and pixels * self._px_seconds <= SYNC_BUDGET_S:
            try:
                result = compute_section(request, self.walker())
            except Exception as exc:  # noqa: BLE001
                self._job_failed(request.revision, one_line(exc))
                return
            self._job_done(result)
            return
        walker = self.walker()
        self.jobs.request(request.revision, lambda _p, _c: compute_section(request, walker))

    def _job_failed(self, revision: int, message: str) -> None:
        self.quality.pop(revision, None)
        self.failed.emit(message)

    def _job_done(self, result: SectionResult) -> None:
        request = result.request
        quality = self.quality.pop(request.revision, "sharp")
        pixels = request.size[0] * request.size[1]
        self._px_seconds = max(result.seconds / max(pixels, 1), 1e-9)
        self.last_seconds[quality] = result.seconds
        stale = (not self.enabled or request.history_key != self._history_key()
                 or (self.shown is not None and request.revision <= self.shown.revision))
        if stale:
            return
        self._show(result)
        self.updated.emit(request.revision, quality)

    # -- the textured quad ------------------------------------------------------------------

    def _show(self, result: SectionResult) -> None:
        from vtkmodules.util.numpy_support import numpy_to_vtk
        from vtkmodules.vtkCommonDataModel import vtkImageData

        request = result.request
        _, u, v = plane_frame(request.normal)
        a, b = request.half_sizes
        c = request.center
        corners = np.array([c - a * u - b * v, c + a * u - b * v, c + a * u + b * v,
                            c - a * u + b * v])
        h, w = result.rgba.shape[:2]
        image = vtkImageData()
        image.SetDimensions(w, h, 1)
        flat = np.ascontiguousarray(result.rgba[::-1].reshape(-1, 4))  # VTK: bottom row first
        arr = numpy_to_vtk(flat, deep=True)
        arr.SetName("section")
        image.GetPointData().SetScalars(arr)
        if self.quad_actor is None:
            quad = pv.PolyData(corners, np.array([4, 0, 1, 2, 3]))
            quad.active_texture_coordinates = np.array([[0, 0], [1, 0], [1, 1], [0, 1]],
                                                       dtype=np.float32)
            texture = pv.Texture()
            texture.SetInputData(image)
            texture.interpolate = True
            texture.SetEdgeClamp(True)
            texture.repeat = False
            self.quad, self.texture = quad, texture
            self.quad_actor = self.view.plotter.add_mesh(
                quad, texture=texture, lighting=False, name="marble-section",
                render=False, reset_camera=False, show_scalar_bar=False,
            )
            self.quad_actor.SetPickable(False)
        else:
            assert self.quad is not None and self.texture is not None
            self.quad.points[:] = corners
            self.quad.GetPoints().Modified()
            self.quad.Modified()
            self.texture.SetInputData(image)
            self.texture.Modified()
        self.image = result.rgba
        self.shown = request
        self.view.render()
