"""Headless rendering of a deformed scene to PNG through VTK (off-screen, EGL without X)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from .meshutil import vertex_normals
from .scene import SceneMesh

__all__ = ["RenderError", "render_png", "default_camera"]

BACKGROUND_TOP = (0.96, 0.95, 0.93)
BACKGROUND_BOTTOM = (0.80, 0.82, 0.86)


class RenderError(RuntimeError):
    """Rendering failed (no OpenGL, cannot write the image, ...)."""


def _prepare_vtk_environment() -> None:
    # Without an X server VTK would try X first and warn "bad X server connection".
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def default_camera(bounds: np.ndarray) -> dict[str, Any]:
    """A framing three-quarter view of axis-aligned ``bounds`` (2, 3)."""
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    center = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-6)
    direction = np.array([1.0, 0.75, 1.3])
    direction /= np.linalg.norm(direction)
    view_angle = 30.0
    distance = radius / np.sin(np.radians(view_angle / 2)) * 1.05
    return {
        "position": tuple(center + direction * distance),
        "focal_point": tuple(center),
        "up": (0.0, 1.0, 0.0),
        "view_angle": view_angle,
        "parallel": False,
    }


def to_polydata(mesh: SceneMesh) -> Any:
    """A pyvista PolyData of a validated scene mesh, with colours and smooth normals."""
    import pyvista as pv

    faces = np.asarray(mesh.faces, dtype=np.int64)
    n = len(mesh.points)
    if len(faces) and (faces.min() < 0 or faces.max() >= n):
        raise RenderError("internal error: face index out of range")  # never hand VTK bad ids
    cells = np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces]).ravel()
    poly = pv.PolyData(np.asarray(mesh.points, dtype=np.float64), cells)
    poly.point_data["color"] = np.asarray(mesh.colors, dtype=np.uint8)
    poly.point_data["Normals"] = vertex_normals(mesh.points, faces)
    poly.point_data.active_normals_name = "Normals"
    return poly


def render_png(
    mesh: SceneMesh,
    path: str | Path,
    *,
    size: tuple[int, int] = (1024, 768),
    view: Any | None = None,
    transparent: bool = False,
    bounds: np.ndarray | None = None,
) -> Path:
    """Render ``mesh`` in its vertex colours to a PNG file.

    Parameters
    ----------
    mesh
        The deformed scene (see :meth:`marble_core.scene.Scene.evaluate`).
    path
        Output PNG path; written atomically.
    size
        Image width and height in pixels.
    view
        A session ``view`` (``position``, ``focal_point``, ``up``, optional ``view_angle`` and
        ``parallel``), or ``None`` to frame the whole mesh.
    transparent
        Transparent background instead of the default gradient.
    """
    _prepare_vtk_environment()
    import pyvista as pv

    path = Path(path)
    plotter = pv.Plotter(off_screen=True, window_size=list(size), lighting="light_kit")
    try:
        if len(mesh.faces):
            actor = plotter.add_mesh(
                to_polydata(mesh), scalars="color", rgb=True, smooth_shading=False,
                specular=0.25, specular_power=20.0, diffuse=0.85, ambient=0.12,
            )
            actor.prop.interpolation = "phong"
        if not transparent:
            plotter.set_background(BACKGROUND_BOTTOM, top=BACKGROUND_TOP)
        if bounds is None:
            pts = mesh.points if len(mesh.points) else np.zeros((1, 3))
            bounds = np.array([pts.min(axis=0), pts.max(axis=0)])
        cam = default_camera(bounds)
        if view is not None:
            cam.update(
                position=tuple(view.position),
                focal_point=tuple(view.focal_point),
                up=tuple(view.up),
            )
            if getattr(view, "view_angle", None) is not None:
                cam["view_angle"] = view.view_angle
            cam["parallel"] = bool(getattr(view, "parallel", False))
        camera = plotter.camera
        camera.position = cam["position"]
        camera.focal_point = cam["focal_point"]
        camera.up = cam["up"]
        camera.view_angle = cam["view_angle"]
        camera.parallel_projection = cam["parallel"]
        if cam["parallel"]:
            camera.parallel_scale = float(np.linalg.norm(bounds[1] - bounds[0])) / 2
        plotter.renderer.ResetCameraClippingRange()
        image = plotter.screenshot(None, transparent_background=transparent,
                                   return_img=True)
    except RenderError:
        raise
    except Exception as exc:  # VTK/OpenGL failures surface as assorted exception types
        raise RenderError(f"rendering failed: {exc}") from exc
    finally:
        plotter.close()
    return _write_png_atomic(np.asarray(image), path)


def _write_png_atomic(image: np.ndarray, path: Path) -> Path:
    import io

    from PIL import Image

    from .fileutil import atomic_write_bytes

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())
    return path
