"""Off-screen images in the app's look: one VTK plotter reused for many frames or thumbnails.

:class:`OffscreenRenderer` draws films (``marble animate``) and thumbnails (``marble vary`` and
the app's Variations panel, in a child process: :func:`thumbnail_process_main`); it looks like
:func:`marble_core.render.render_png`. Both the command line and the GUI import it from here, so
the GUI never imports a subcommand module.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from marble_core.text import one_line

__all__ = ["NotFinite", "OffscreenRenderer", "render_thumbnail", "thumbnail_process_main"]


class OffscreenRenderer:
    """One off-screen VTK plotter, reused for many images of a changing mesh.

    Looks like :func:`marble_core.render.render_png` (same lights, material and background);
    per-vertex colours may carry an alpha channel (a fading-in object). Depth peeling is off:
    on Mesa's EGL it draws no translucent surface at all.

    Parameters
    ----------
    size : (int, int)
        Image width and height in pixels.
    background : bool
        Draw the gradient background (else black).

    Examples
    --------
    >>> with OffscreenRenderer((64, 48)) as r:  # doctest: +SKIP
    ...     r.set_mesh(points, faces, rgba)
    ...     r.set_camera(camera)
    ...     image = r.snapshot()
    """

    def __init__(self, size: tuple[int, int], *, background: bool = True) -> None:
        from marble_core.render import RenderError, apply_look

        if not os.environ.get("DISPLAY"):  # as render_png: EGL, no X server
            os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
        import pyvista as pv

        self.size = (int(size[0]), int(size[1]))
        self._pv = pv
        self._error = RenderError
        self._poly: Any = None
        self._actor: Any = None
        self._faces = np.zeros((0, 3), np.int64)
        try:
            self._plotter = pv.Plotter(off_screen=True, window_size=list(self.size),
                                       lighting="none")
            apply_look(self._plotter, background=background)
        except Exception as exc:  # VTK/OpenGL failures surface as assorted exception types
            raise RenderError(f"cannot start off-screen rendering: {exc}") from exc

    def __enter__(self) -> OffscreenRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the plotter (idempotent)."""
        plotter, self._plotter = getattr(self, "_plotter", None), None
        if plotter is not None:
            with contextlib.suppress(Exception):
                plotter.close()

    def set_mesh(self, points: np.ndarray, faces: np.ndarray, colors: np.ndarray) -> None:
        """Replace the mesh: ``(N, 3)`` points, ``(F, 3)`` faces, ``(N, 3|4)`` uint8 colours."""
        from marble_core.meshutil import vertex_normals
        from marble_core.render import MATERIAL

        pv = self._pv
        points = np.asarray(points, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        if len(faces) and (faces.min() < 0 or faces.max() >= len(points)):
            raise self._error("internal error: face index out of range")
        self._faces = faces
        if len(faces) == 0:
            if self._actor is not None:
                self._actor.visibility = False
            return
        cells = np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces]).ravel()
        poly = pv.PolyData(points.copy(), cells)
        poly.point_data["color"] = self._rgba(colors, len(points))
        poly.point_data["Normals"] = vertex_normals(points, faces)
        poly.point_data.active_normals_name = "Normals"
        if self._poly is None:
            self._poly = poly
            self._actor = self._plotter.add_mesh(
                poly, scalars="color", rgb=True, smooth_shading=False, **MATERIAL)
            self._actor.prop.interpolation = "phong"
        else:
            self._poly.copy_from(poly)
            self._poly.point_data.active_normals_name = "Normals"
        self._actor.visibility = True
        self._cull_if_translucent()

    def set_points(self, points: np.ndarray) -> None:
        """Move the current mesh's vertices (same count and faces); normals are recomputed."""
        from marble_core.meshutil import vertex_normals

        if self._poly is None or len(self._faces) == 0:
            return
        points = np.asarray(points, dtype=np.float64)
        if points.shape != (self._poly.n_points, 3):
            raise ValueError(f"expected {self._poly.n_points} points, got {points.shape}")
        self._poly.points = points.copy()
        self._poly.point_data["Normals"] = vertex_normals(points, self._faces)
        self._poly.point_data.active_normals_name = "Normals"

    def set_colors(self, colors: np.ndarray) -> None:
        """Recolour the current mesh's vertices (``(N, 3|4)`` uint8)."""
        if self._poly is None or len(self._faces) == 0:
            return
        self._poly.point_data["color"] = self._rgba(colors, self._poly.n_points)
        self._cull_if_translucent()

    def _cull_if_translucent(self) -> None:
        # Without depth peeling, a translucent closed surface would show its inside blended in
        # random order; hiding back faces while anything is translucent avoids that.
        alpha = self._poly.point_data["color"][:, 3]
        self._actor.prop.backface_culling = bool(np.any(alpha < 255))

    @staticmethod
    def _rgba(colors: np.ndarray, n: int) -> np.ndarray:
        c = np.asarray(colors, dtype=np.uint8)
        if c.shape == (n, 3):
            c = np.concatenate([c, np.full((n, 1), 255, np.uint8)], axis=1)
        if c.shape != (n, 4):
            raise ValueError(f"colors must have shape ({n}, 3) or ({n}, 4), got {c.shape}")
        return np.ascontiguousarray(c)

    def set_camera(self, camera: Mapping[str, Any]) -> None:
        """Place the camera (``position``, ``focal_point``, ``up``, ``view_angle``, ...)."""
        cam = self._plotter.camera
        cam.position = tuple(camera["position"])
        cam.focal_point = tuple(camera["focal_point"])
        cam.up = tuple(camera["up"])
        cam.view_angle = float(camera.get("view_angle", 30.0))
        parallel = bool(camera.get("parallel", False))
        cam.parallel_projection = parallel
        if parallel:
            cam.parallel_scale = float(camera["parallel_scale"])

    def snapshot(self) -> np.ndarray:
        """Render and return the image, uint8 ``(height, width, 3)``.

        Raises
        ------
        RenderError
            VTK or OpenGL failed.
        """
        try:
            self._plotter.renderer.ResetCameraClippingRange()
            self._plotter.render()
            image = self._plotter.screenshot(None, return_img=True)
        except Exception as exc:
            raise self._error(f"rendering failed: {exc}") from exc
        image = np.asarray(image)[..., :3]
        return np.ascontiguousarray(image, dtype=np.uint8)


class NotFinite(ValueError):  # noqa: N818 - says what is wrong
    """A session does not replay to finite points."""


def render_thumbnail(
    renderer: OffscreenRenderer, session: Any, backend: Any = None, *,
    max_edge: float | None = None,
) -> np.ndarray:
    """Render ``session`` with ``renderer`` (its size), framed like ``marble vary``'s sheet.

    The camera looks along the session's ``view`` (or the three-quarter default) and frames the
    sphere about the model's bounding-box centre that holds every vertex.

    Returns
    -------
    numpy.ndarray
        uint8 ``(height, width, 3)``.

    Raises
    ------
    NotFinite
        The session does not replay to finite points.
    ValueError
        The session cannot be tessellated at ``max_edge``.
    """
    from marble_core.animation import framing_camera
    from marble_core.evaluate import NumpyBackend
    from marble_core.scene import Scene

    scene = Scene.from_session(session, max_edge=max_edge)
    mesh = scene.evaluate(backend or NumpyBackend())
    if not np.all(np.isfinite(mesh.points)):
        raise NotFinite("the session does not replay to finite points")
    renderer.set_mesh(mesh.points, mesh.faces, mesh.colors)
    pts = mesh.points if len(mesh.points) else np.zeros((1, 3))
    bounds = np.array([pts.min(axis=0), pts.max(axis=0)])
    radius = float(np.linalg.norm(pts - bounds.mean(axis=0), axis=1).max())
    w, h = renderer.size
    renderer.set_camera(framing_camera(bounds, session.view, radius=radius,
                                       aspect=w / h))
    return renderer.snapshot()


def thumbnail_process_main(
    texts: Sequence[str], base_dir: str | None, size: tuple[int, int],
    max_edge: float | None, allow_outside: bool, conn: Any,
) -> None:
    """Child-process entry: render session JSON ``texts`` and send them through ``conn``.

    Sends ``("thumb", i, image)`` per session (``("error", i, message)`` for one that fails,
    the others are still rendered), then ``("done", n)``; ``("fatal", message)`` when the
    renderer cannot start. ``allow_outside``: the sessions' mesh paths may leave ``base_dir``
    (the parent's session allowed it). Used by the desktop application's Variations panel,
    so that VTK's off-screen rendering never runs in the GUI process.
    """
    from marble_core.session import loads_session

    try:
        with OffscreenRenderer(tuple(size)) as renderer:
            for i, text in enumerate(texts):
                try:
                    session = loads_session(text, source=f"variant {i + 1}",
                                            base_dir=Path(base_dir) if base_dir else None,
                                            allow_outside=allow_outside)
                    conn.send(("thumb", i, render_thumbnail(renderer, session,
                                                            max_edge=max_edge)))
                except Exception as exc:  # noqa: BLE001 - reported per variant
                    conn.send(("error", i, one_line(exc)))
        conn.send(("done", len(texts)))
    except Exception as exc:  # noqa: BLE001 - reported to the parent
        conn.send(("fatal", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()
