"""The viewport's corner axes gizmo: where X, Y and Z point, click a ball to look along it.

VTK's ``vtkCameraOrientationWidget`` (what the window used before) cost 7-17 ms of every frame
on Mesa's software rasteriser, a third of a moving frame, whatever its resolution. This gizmo
draws what a sculptor's viewport shows there (Blender's navigation gizmo): three coloured shafts,
a ball at each end (the positive ones lettered) and nothing translucent, in two unlit actors of a
small renderer layered over the corner. Hit tests are done here in display coordinates (no VTK
picker). A drag that starts on the gizmo orbits the camera, as the trackball does.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pyvista as pv
from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper, vtkRenderer

from .viewport import sphere_at

__all__ = ["AXIS_VIEWS", "AxesGizmo"]

#: The named view of each ball (``+x``: the camera looks from +X), as the numpad keys name them.
AXIS_VIEWS = {"+x": "right", "-x": "left", "+y": "top", "-y": "bottom", "+z": "front",
              "-z": "back"}

_COLORS = np.array([(222, 72, 82), (120, 190, 60), (70, 135, 225)], dtype=np.float64)
_BACK = np.array([236, 236, 236], dtype=np.float64)
_RADIUS = (0.2, 0.15)  # positive and negative balls, in axis lengths
_SCALE = 1.32  # half the corner square, in axis lengths
_DRAG_PIXELS = 3  # farther from the press than this: an orbit, not a click


def _colored(poly: pv.PolyData, colors: np.ndarray) -> pv.PolyData:
    """``poly`` with per-point RGB bytes as its active scalars (drawn as they are)."""
    poly.point_data["rgb"] = np.ascontiguousarray(colors, dtype=np.uint8)
    poly.point_data.active_scalars_name = "rgb"
    return poly


def _segments(points: np.ndarray, colors: np.ndarray) -> pv.PolyData:
    """Line segments between consecutive pairs of ``points`` (2K, 3)."""
    n = len(points) // 2
    cells = np.column_stack([np.full(n, 2), 2 * np.arange(n), 2 * np.arange(n) + 1]).ravel()
    return _colored(pv.PolyData(np.asarray(points, dtype=np.float64), lines=cells), colors)


def _actor(poly: pv.PolyData, line_width: float = 1.0) -> vtkActor:
    mapper = vtkPolyDataMapper()
    mapper.SetInputData(poly)
    mapper.SetColorModeToDirectScalars()
    actor = vtkActor()
    actor.SetMapper(mapper)
    prop = actor.GetProperty()
    prop.LightingOff()  # flat discs and lines, as drawn gizmos are; and no light to shade
    prop.SetLineWidth(line_width)
    actor.PickableOff()
    return actor


class AxesGizmo:
    """Axes in a corner of ``render_window`` that turn with ``camera``.

    Parameters
    ----------
    render_window : vtkRenderWindow
        Gets a renderer in layer 1 (added after any already there, so it draws over them).
    camera : vtkCamera
        The scene's camera: the gizmo shows its orientation, and its drags orbit it.
    on_snap : callable
        Called with a named view (:data:`AXIS_VIEWS`) when a ball is clicked.
    size : int
        Side of the corner square in pixels.

    Notes
    -----
    The window routes the viewport's mouse events here first (:meth:`press`, :meth:`move`,
    :meth:`release`, :meth:`hover`); each returns whether the gizmo took the event.
    """

    def __init__(self, render_window: Any, camera: Any, on_snap: Callable[[str], None],
                 *, size: int = 112, margin: int = 6) -> None:
        self.render_window = render_window
        self.camera = camera
        self.on_snap = on_snap
        self.size = int(size)
        self.margin = int(margin)
        self.enabled = True
        #: Ball under the pointer (``"+x"`` ...), or None.
        self.hovered: str | None = None
        self._press: tuple[int, int] | None = None
        self._pressed_ball: str | None = None
        self.orbiting = False
        self._oriented: tuple[float, ...] | None = None
        self.names = [f"{s}{a}" for s in "+-" for a in "xyz"]
        self.centers = np.vstack([np.eye(3), -np.eye(3)])
        self.radii = np.repeat(_RADIUS, 3)
        self._base = np.vstack([_COLORS, 0.45 * _COLORS + 0.55 * _BACK])

        balls = [sphere_at(c, r, theta=16, phi=10) for c, r in zip(self.centers, self.radii,
                                                                      strict=True)]
        self._ball_points = balls[0].n_points
        self._ball_poly = _colored(pv.merge(balls, merge_points=False),
                                   np.repeat(self._base, self._ball_points, 0))
        # Shafts to the positive balls only, as Blender's gizmo: the negative ones float.
        shafts = np.column_stack([np.zeros((3, 3)), np.eye(3) * (1 - _RADIUS[0])]).reshape(-1, 3)
        self._shaft_poly = _segments(shafts, np.repeat(_COLORS, 2, 0))
        # Letters X, Y, Z: 8 line strokes on the positive balls, turned to face the camera on
        # every change of view (a text actor costs several ms a frame on llvmpipe).
        self._letter_poly = _segments(np.zeros((16, 3)), np.full((16, 3), 255))

        self.renderer = vtkRenderer()
        self.renderer.SetLayer(1)
        self.renderer.InteractiveOff()
        cam = self.renderer.GetActiveCamera()
        cam.ParallelProjectionOn()
        cam.SetParallelScale(_SCALE)
        for actor in (_actor(self._shaft_poly, 2.0), _actor(self._ball_poly),
                      _actor(self._letter_poly, 2.0)):
            self.renderer.AddActor(actor)
        render_window.SetNumberOfLayers(max(2, render_window.GetNumberOfLayers()))
        render_window.AddRenderer(self.renderer)
        self._observer = render_window.AddObserver("StartEvent", lambda *_: self.update())

    # -- drawing ------------------------------------------------------------------------------

    def set_enabled(self, on: bool) -> None:
        """Show or hide the gizmo (hidden, it takes no events)."""
        self.enabled = bool(on)
        self.renderer.SetDraw(self.enabled)
        if not on:
            self.hovered = None
            self._press = None
            self.orbiting = False

    def _viewport_pixels(self) -> tuple[int, int, int]:
        """Left, bottom and side of the corner square, in display pixels."""
        w, h = self.render_window.GetSize()
        side = max(min(self.size, w - 2 * self.margin, h - 2 * self.margin), 1)
        return w - self.margin - side, h - self.margin - side, side

    def _frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The scene camera's right, up and towards-the-eye unit vectors."""
        pos = np.asarray(self.camera.GetPosition(), dtype=np.float64)
        focal = np.asarray(self.camera.GetFocalPoint(), dtype=np.float64)
        toward = pos - focal
        toward /= max(float(np.linalg.norm(toward)), 1e-300)
        up = np.asarray(self.camera.GetViewUp(), dtype=np.float64)
        right = np.cross(up, toward)
        n = float(np.linalg.norm(right))
        right = right / n if n > 1e-12 else np.array([1.0, 0.0, 0.0])
        return right, np.cross(toward, right), toward

    def update(self) -> None:
        """Before every frame: follow the scene camera and the window size (cheap when
        neither changed)."""
        if not self.enabled:
            return
        w, h = self.render_window.GetSize()
        if w <= 0 or h <= 0:
            return
        x0, y0, side = self._viewport_pixels()
        self.renderer.SetViewport(x0 / w, y0 / h, (x0 + side) / w, (y0 + side) / h)
        right, up, toward = self._frame()
        key = tuple(np.round(np.concatenate([right, up]), 9))
        if key == self._oriented:
            return
        self._oriented = key
        cam = self.renderer.GetActiveCamera()
        cam.SetFocalPoint(0.0, 0.0, 0.0)
        cam.SetPosition(*(5.0 * toward))
        cam.SetViewUp(*up)
        cam.SetClippingRange(1.0, 9.0)
        self._place_letters(right, up, toward)

    def _place_letters(self, right: np.ndarray, up: np.ndarray, toward: np.ndarray) -> None:
        s = 0.085
        r, u = s * right, s * up
        strokes = [  # X, Y, Z as pairs of end points around the ball centre
            [(-r - u, r + u), (-r + u, r - u)],
            [(-r + u, np.zeros(3)), (r + u, np.zeros(3)), (np.zeros(3), -u - 0.2 * u)],
            [(-r + u, r + u), (r + u, -r - u), (-r - u, r - u)],
        ]
        points = []
        for axis, pairs in enumerate(strokes):
            c = self.centers[axis] + 1.05 * _RADIUS[0] * toward  # just in front of the ball
            points += [c + p for pair in pairs for p in pair]
        self._letter_poly.points = np.asarray(points)

    def _set_hovered(self, name: str | None) -> bool:
        """Highlight ``name``'s ball; True if that changed what is drawn."""
        if name == self.hovered:
            return False
        self.hovered = name
        colors = self._base.copy()
        if name is not None:
            k = self.names.index(name)
            colors[k] = 0.55 * colors[k] + 0.45 * 255.0
        self._ball_poly.point_data["rgb"][:] = np.repeat(colors, self._ball_points, 0)
        self._ball_poly.Modified()
        return True

    # -- hit tests ------------------------------------------------------------------------------

    def contains(self, x: float, y: float) -> bool:
        """Whether display ``(x, y)`` lies in the gizmo's corner square."""
        if not self.enabled:
            return False
        x0, y0, side = self._viewport_pixels()
        return bool(x0 <= x <= x0 + side and y0 <= y <= y0 + side)

    def ball_at(self, x: float, y: float) -> str | None:
        """The ball drawn at display ``(x, y)`` (the nearest to the eye where they overlap)."""
        if not self.contains(x, y):
            return None
        x0, y0, side = self._viewport_pixels()
        ppu = side / (2 * _SCALE)
        right, up, toward = self._frame()
        sx = x0 + side / 2 + ppu * (self.centers @ right)
        sy = y0 + side / 2 + ppu * (self.centers @ up)
        hit = np.hypot(sx - x, sy - y) <= 1.1 * ppu * self.radii
        if not hit.any():
            return None
        depth = np.where(hit, self.centers @ toward, -np.inf)
        return self.names[int(np.argmax(depth))]

    # -- events ----------------------------------------------------------------------------------

    def hover(self, x: float, y: float) -> tuple[bool, bool]:
        """The pointer is at ``(x, y)`` with no button down: (over the gizmo, redraw needed)."""
        changed = self._set_hovered(self.ball_at(x, y))
        return self.contains(x, y), changed

    def press(self, x: float, y: float) -> bool:
        """A left press: True if it is the gizmo's (a click or an orbit follows)."""
        if not self.contains(x, y):
            return False
        self._press = (int(x), int(y))
        self._pressed_ball = self.ball_at(x, y)
        self.orbiting = False
        return True

    def move(self, x: float, y: float) -> bool:
        """The pointer moved with the gizmo's press held: True once it is an orbit (the caller
        starts its camera rotation then)."""
        if self._press is None or self.orbiting:
            return False
        if max(abs(x - self._press[0]), abs(y - self._press[1])) > _DRAG_PIXELS:
            self.orbiting = True
            return True
        return False

    def release(self, x: float, y: float) -> bool:
        """The press ends; a click on a ball (no orbit) snaps the view. True if the gizmo had
        the press."""
        if self._press is None:
            return False
        ball = self.ball_at(x, y)
        clicked = not self.orbiting and ball is not None and ball == self._pressed_ball
        self._press = None
        self.orbiting = False
        if clicked:
            self.on_snap(AXIS_VIEWS[ball])
        return True

    def close(self) -> None:
        """Take the renderer out of the window and let go of the window (idempotent).

        A closed main window's Python object can outlive it (held by what Qt still holds);
        the render window must not, as its X display is closed only when it is freed."""
        if self.render_window is None:
            return
        self.set_enabled(False)
        self.render_window.RemoveObserver(self._observer)
        self.render_window.RemoveRenderer(self.renderer)
        self.render_window = None
