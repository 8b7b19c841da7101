"""Mouse interaction: a trackball style that hands left-drags to the chosen tool.

:class:`MarbleStyle` is a ``vtkInteractorStyleTrackballCamera`` observing its *own* events (an
observer on the interactor would only see the press: the style grabs the mouse). With no tool
chosen it forwards everything to the trackball camera; with a tool, a left-drag goes to a
:class:`DragController`, which turns it into a live preview and, on release, one step.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pyvista as pv
from vtkmodules.vtkInteractionStyle import vtkInteractorStyleTrackballCamera

from marble_core.scene import Scene
from marble_core.session import ObjectStep, Session, SphereStep, Step

from .axes_gizmo import AxesGizmo
from .engine import SceneEngine
from .gestures import (
    Gizmo,
    build_step,
    centres_swirl,
    gizmos_of,
    hover_radius,
    surface_clearance,
)
from .viewport import FrameTimes, MeshView, sphere_at

__all__ = ["DragController", "MarbleStyle"]


class DragController:
    """A drag with a tool: press picks, moves preview live, release commits, Esc cancels.

    Parameters
    ----------
    view : MeshView
    engine : SceneEngine
    on_commit : callable
        ``on_commit(step)`` on release with a valid step (the owner pushes the undo command).
    settings : callable
        Returns the per-tool defaults (properties panel).
    on_frame : callable, optional
        ``on_frame(times)`` after every preview frame (status bar, benchmark).
    """

    def __init__(
        self,
        view: MeshView,
        engine: SceneEngine,
        on_commit: Callable[[Step], None],
        settings: Callable[[], dict[str, dict[str, Any]]],
        on_frame: Callable[[FrameTimes], None] | None = None,
    ) -> None:
        self.view = view
        self.engine = engine
        self.on_commit = on_commit
        self.settings = settings
        self.on_frame = on_frame
        self.on_end: Callable[[], None] | None = None
        self.on_hover_end: Callable[[], None] | None = None
        self.hovering = False
        self._hover_shown: tuple[Any, ...] | None = None
        self.kind: str | None = None
        self.active = False
        self.press_point = np.zeros(3)
        self.view_dir = np.array([0.0, 0.0, -1.0])
        self.step: Step | None = None
        self.radius = 1.0
        self.bounds = np.array([[-1.0, -1, -1], [1, 1, 1]])
        self.hit_model = False
        self.frames: list[FrameTimes] = []
        #: Milliseconds of the last preview frame, all of it (picking and gizmos included).
        self.last_frame_ms = 0.0
        self._last_xy = (0.0, 0.0)
        self._clearance: Any = None

    def scene_radius(self) -> float:
        """Half the diagonal of the mesh bounds."""
        b = self.view.bounds()
        return max(float(np.linalg.norm(b[1] - b[0])) / 2, 1e-6)

    def press(self, x: float, y: float) -> bool:
        """Start a drag at display ``(x, y)``; False when no tool is chosen."""
        if self.kind is None or self.kind == "navigate":
            return False
        self.hovering = False  # the drag's gizmo replaces the brush circle
        self.press_point, self.hit_model = self.view.pick(x, y)
        self.view_dir = self.view.view_direction()
        # The scale of the drag (the weld's twist per length) is fixed at the press: the model
        # the drag deforms (or a remesh of it shown meanwhile) must not change what it means.
        self.radius = self.scene_radius()
        self.bounds = self.view.bounds()
        # Where a spherical swirl may be centred: away from the surface (gestures.centre_depth)
        self._clearance = None
        if centres_swirl(self.kind, self.settings().get(self.kind, {})):
            self._clearance = surface_clearance(self.engine.points, self.engine.faces)
        self.step = None
        self.active = True
        self.view.set_interactive(True)
        return True

    def move(self, x: float, y: float, *, full: bool = False, notify: bool = True) -> None:
        """Update the preview for the cursor at display ``(x, y)``.

        A large mesh is previewed through the view's level-of-detail proxy (only its vertices
        are evaluated); ``full`` evaluates and draws the whole mesh (release, a pause).
        """
        if not self.active or self.kind is None:
            return
        times = FrameTimes()
        t_frame = time.perf_counter()
        self._last_xy = (float(x), float(y))
        here = self.view.plane_point(x, y, self.press_point)
        drag = here - self.press_point
        n_objects = len(self.engine.scene.objects) if self.engine.scene else 0
        step = build_step(self.kind, self.press_point, drag, self.view_dir,
                          scene_radius=self.radius, settings=self.settings(),
                          drop_index=n_objects, clearance=self._clearance)
        self.step = step
        surface = None
        tool = None if step is None or isinstance(step, ObjectStep) else step.tool()
        if isinstance(step, ObjectStep):
            surface = _object_preview(step)
        index = None
        if full:
            self.view.show_full()
        else:
            index = self.view.lod_index()
        if index is None:
            points = self.engine.preview_tool(tool)
            times.deform = self.engine.stats.deform * 1e3
            times.normals = self.engine.stats.normals * 1e3
            times.upload = self.view.update_points(points, self.engine.normals) * 1e3
        else:
            points = self.engine.preview_subset(tool, index)
            times.deform = self.engine.stats.deform * 1e3
            normals, upload = self.view.update_proxy_points(points)
            times.normals, times.upload = normals * 1e3, upload * 1e3
        t_gizmos = time.perf_counter()
        gizmos = (gizmos_of(step, self.radius, self.bounds, self.view_dir) if step is not None
                  else [])
        drop = None
        if isinstance(step, SphereStep):  # the paint itself, in its colour, fills the cavity
            drop = (sphere_at(step.center, step.radius, 48, 32), step.color or "white")
        self.view.set_gizmos(gizmos, preview=True, scale=self.radius, surface=surface,
                             drop=drop)
        times.gizmos = (time.perf_counter() - t_gizmos) * 1e3
        times.render = self.view.render() * 1e3
        self.last_frame_ms = (time.perf_counter() - t_frame) * 1e3
        self.frames.append(times)
        if notify and self.on_frame is not None:
            self.on_frame(times)

    def settle(self) -> None:
        """The mouse stopped: draw the full mesh (a drag's whole preview evaluated, or the model
        as it is after a camera move)."""
        if self.active and self.view.lod_shown:
            # Not a frame of the drag's own (on_frame): the window's pause timers stay as set.
            self.move(*self._last_xy, full=True, notify=False)
        elif not self.active and self.view.lod_shown:
            self.view.show_full()
            self.view.render()

    def release(self, x: float, y: float) -> Step | None:
        """End the drag: commit its step (if any); returns it."""
        if not self.active:
            return None
        self.move(x, y, full=True)
        step = self.step
        self._finish()
        if step is not None:
            self.on_commit(step)
        return step

    def hover(self, x: float, y: float) -> bool:
        """Before a press: a brush circle where the tool would act on the model under display
        ``(x, y)``, facing the camera, as large as the tool reaches; True while one is shown."""
        if self.active or self.kind is None or self.kind == "navigate":
            return self.clear_hover()
        point, hit = self.view.pick(x, y)
        if not hit:
            return self.clear_hover()
        scale = self.scene_radius()
        r = hover_radius(self.kind, self.settings(), scale)
        shown = (tuple(point), r, tuple(self.view.view_direction()))
        if self.hovering and shown == self._hover_shown:
            return True  # the same circle: no rebuild, no render
        self._hover_shown = shown
        self.view.set_gizmos([Gizmo("circle", center=tuple(point), normal=tuple(
            self.view.view_direction()), radius=r), Gizmo("point", center=tuple(point))],
            scale=scale)
        self.hovering = True
        self.view.render()
        return True

    def clear_hover(self) -> bool:
        """Take the brush circle away (the owner shows the selection's gizmo again)."""
        if self.hovering:
            self.hovering = False
            if self.on_hover_end is not None:
                self.on_hover_end()
            else:
                self.view.set_gizmos([])
            self.view.render()
        return False

    def cancel(self) -> bool:
        """Esc: drop the drag, restore the committed model; True if a drag was active."""
        if not self.active:
            return False
        self._finish()
        points = self.engine.evaluate_committed()
        self.view.update_points(points, self.engine.normals)
        self.view.render()
        return True

    def _finish(self) -> None:
        self.active = False
        self.step = None
        self.view.set_interactive(False)
        self.view.set_gizmos([])
        if self.on_end is not None:
            self.on_end()


def _object_preview(step: ObjectStep) -> Any:
    """A coarse translucent preview mesh of a primitive being placed."""

    try:
        scene = Scene.from_session(Session.new([step.model_copy(update={"color": "#ffffff"})]),
                                   max_edge=_coarse_edge(step))
        mesh = scene.rest_mesh()
    except Exception:  # noqa: BLE001 - a preview only
        return None
    cells = np.hstack([np.full((len(mesh.faces), 1), 3), mesh.faces]).ravel()
    return pv.PolyData(mesh.rest, cells)


def _coarse_edge(step: ObjectStep) -> float:
    shape = step.shape
    size = max(float(getattr(shape, name, 0.0) or 0.0) for name in
               ("radius", "major_radius", "height")) if shape.kind != "box" else max(shape.size)
    return max(size / 6.0, 1e-3)


class MarbleStyle(vtkInteractorStyleTrackballCamera):
    """Trackball camera, except that a left-drag with a tool goes to ``controller``.

    The camera follows sculptors' habits (Blender, ZBrush): middle-drag orbits, Shift+middle pans,
    Alt+left orbits whatever tool is chosen, and the wheel zooms in fine steps
    (:attr:`WHEEL_STEP` a notch). VTK's single-key bindings (``w``, ``s``, ``e``, ``q``, ...) are
    switched off: the window's actions own the keyboard. Escape cancels a drag. Events in the
    corner's :attr:`axes` gizmo (if set) are its: a click snaps the view, a drag orbits.
    """

    #: Zoom factor of one wheel notch (three notches zoom about 1.3x).
    WHEEL_STEP = 1.09

    def __init__(self, controller: DragController,
                 on_interaction: Callable[[bool], None] | None = None) -> None:
        super().__init__()
        self.controller = controller
        self.on_interaction = on_interaction
        #: Called at every frame of a camera move (the window settles the view on a pause).
        self.on_motion: Callable[[], None] | None = None
        #: The corner's axes gizmo (:class:`~.axes_gizmo.AxesGizmo`), offered events first.
        self.axes: AxesGizmo | None = None
        self._dragging = False
        self._on_axes = False
        self._middle = False
        self._wheel = False
        self.AddObserver("LeftButtonPressEvent", self._press)
        self.AddObserver("MouseMoveEvent", self._move)
        self.AddObserver("LeftButtonReleaseEvent", self._release)
        self.AddObserver("MiddleButtonPressEvent", self._middle_press)
        self.AddObserver("MiddleButtonReleaseEvent", self._middle_release)
        # vtkInteractorStyleTrackballCamera dollies by 1.1 ** (0.2 * MotionFactor * this) a notch.
        self.SetMouseWheelMotionFactor(
            float(np.log(self.WHEEL_STEP) / np.log(1.1) / (0.2 * self.GetMotionFactor())))
        self.AddObserver("MouseWheelForwardEvent", lambda *_: self._wheel_notch(True))
        self.AddObserver("MouseWheelBackwardEvent", lambda *_: self._wheel_notch(False))
        self.AddObserver("CharEvent", lambda *_: None)
        self.AddObserver("KeyPressEvent", self._key)
        self.AddObserver("StartInteractionEvent", lambda *_: self._interacting(True))
        self.AddObserver("EndInteractionEvent", lambda *_: self._interacting(False))

    def _interacting(self, on: bool) -> None:
        # A wheel notch renders its full frame at once: a proxy frame before it would only flash.
        self.controller.view.set_interactive(on, lod=not self._wheel)
        if self.on_interaction is not None:
            self.on_interaction(on)

    def _wheel_notch(self, forward: bool) -> None:
        self._wheel = True
        try:
            if forward:
                self.OnMouseWheelForward()
            else:
                self.OnMouseWheelBackward()
        finally:
            self._wheel = False

    def _pos(self) -> tuple[int, int]:
        x, y = self.GetInteractor().GetEventPosition()
        return int(x), int(y)

    def drag_cancelled(self) -> None:
        """The drag was cancelled elsewhere (Esc): the button's release ends nothing."""
        self._dragging = False

    def _press(self, *_: Any) -> None:
        if self.axes is not None and not self._middle and self.axes.press(*self._pos()):
            self._on_axes = True
            return
        # Alt+left orbits with any tool: the trackball's left button rotates (Shift pans).
        if not self.GetInteractor().GetAltKey() and self.controller.press(*self._pos()):
            self._dragging = True
        else:
            self.OnLeftButtonDown()

    def _middle_press(self, *_: Any) -> None:
        # VTK's middle button pans; sculptors orbit with it and pan with Shift+middle, which is
        # what the trackball's left button does with the same modifiers.
        if not self._dragging:
            self._middle = True
            self.OnLeftButtonDown()

    def _middle_release(self, *_: Any) -> None:
        if self._middle:
            self._middle = False
            self.OnLeftButtonUp()

    def _move(self, *_: Any) -> None:
        if self._on_axes and self.axes is not None and self.axes.move(*self._pos()):
            self.OnLeftButtonDown()  # the gizmo's drag orbits from here, as the trackball does
            return
        if self._on_axes and not (self.axes is not None and self.axes.orbiting):
            return
        if self._dragging:
            if self.controller.active:
                self.controller.move(*self._pos())
        else:
            self.OnMouseMove()
            if self.GetState() == 0:  # VTKIS_NONE: no orbit or pan under way
                self._hover(*self._pos())
            elif self.on_motion is not None:
                self.on_motion()

    def _hover(self, x: int, y: int) -> None:
        if self.axes is not None:
            over, changed = self.axes.hover(x, y)
            if over:  # no brush circle under the gizmo
                if self.controller.hovering:
                    self.controller.clear_hover()  # renders
                elif changed:
                    self.controller.view.render()
                return
            if changed:
                self.controller.view.render()
        self.controller.hover(x, y)

    def _release(self, *_: Any) -> None:
        if self._on_axes:
            self._on_axes = False
            orbited = self.axes is not None and self.axes.orbiting
            if self.axes is not None:
                self.axes.release(*self._pos())
            if orbited:
                self.OnLeftButtonUp()
            return
        if self._dragging:
            self._dragging = False
            self.controller.release(*self._pos())
        else:
            self.OnLeftButtonUp()

    def _key(self, *_: Any) -> None:
        if self.GetInteractor().GetKeySym() == "Escape":
            self.controller.cancel()

