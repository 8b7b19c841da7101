"""Headless rendering of a deformed scene to PNG through VTK (off-screen, EGL without X)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .meshutil import vertex_normals
from .scene import SceneMesh

__all__ = [
    "RenderError",
    "SharpColors",
    "add_colored_mesh",
    "apply_camera",
    "apply_look",
    "color_texture",
    "colored_polydata",
    "default_camera",
    "render_png",
    "sharp_colors",
    "to_polydata",
    "png_bytes",
    "prepare_vtk_environment",
    "usable_up",
    "write_png_atomic",
]

#: The background of every view and render (the app's viewport, still or moving, renders,
#: screenshots, films and thumbnails): flat, because a gradient is a full-window pass that costs
#: about 10 ms a frame on a software rasteriser and the app's moving frames must look the same.
BACKGROUND = (0.88, 0.885, 0.895)
#: The surface material of every view and render (``add_mesh`` keywords).
MATERIAL: dict[str, float] = {"specular": 0.3, "specular_power": 24.0, "diffuse": 0.85,
                              "ambient": 0.3}
#: Most colour-table entries of a sharp-colour texture (more: plain vertex colours instead).
MAX_SHARP_COLORS = 4096
#: Field-data name of the colour table of a sharp-coloured polydata (uint8, K x 3).
COLOR_TABLE = "color_table"
#: Texture-coordinate array of a sharp-coloured polydata.
COLOR_TCOORDS = "color_index"


class RenderError(RuntimeError):
    """Rendering failed (no OpenGL, cannot write the image, ...)."""


def prepare_vtk_environment() -> None:
    """Choose EGL for off-screen rendering when there is no X server (before VTK loads)."""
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


def usable_up(position: Any, focal_point: Any, up: Any) -> tuple[float, float, float]:
    """``up``, or when it is (nearly) parallel to the view direction, the world axis least
    aligned with that direction: VTK builds no view matrix from a parallel up (a blank image).

    Session views are refused at load in that case (``View``); this guards views made in code.
    """
    d = np.asarray(focal_point, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    u = np.asarray(up, dtype=np.float64)
    scale = float(np.linalg.norm(d) * np.linalg.norm(u))
    if scale > 0 and float(np.linalg.norm(np.cross(d, u))) > 1e-6 * scale:
        return (float(u[0]), float(u[1]), float(u[2]))
    axis = np.zeros(3)
    axis[int(np.argmin(np.abs(d))) if np.any(d) else 1] = 1.0
    return (float(axis[0]), float(axis[1]), float(axis[2]))


def apply_camera(plotter: Any, bounds: np.ndarray, view: Any | None = None) -> None:
    """Point ``plotter``'s camera at a session ``view`` (position, focal point, up, optional
    view angle and parallel projection), or frame ``bounds`` (2, 3) in a three-quarter view."""
    cam = default_camera(bounds)
    if view is not None:
        cam.update(position=tuple(view.position), focal_point=tuple(view.focal_point),
                   up=tuple(view.up))
        if getattr(view, "view_angle", None) is not None:
            cam["view_angle"] = view.view_angle
        cam["parallel"] = bool(getattr(view, "parallel", False))
    camera = plotter.camera
    camera.position = cam["position"]
    camera.focal_point = cam["focal_point"]
    camera.up = usable_up(cam["position"], cam["focal_point"], cam["up"])
    camera.view_angle = cam["view_angle"]
    camera.parallel_projection = cam["parallel"]
    if cam["parallel"]:
        camera.parallel_scale = float(np.linalg.norm(bounds[1] - bounds[0])) / 2
    plotter.renderer.ResetCameraClippingRange()


@dataclass(frozen=True)
class SharpColors:
    """Vertex colours as indices into a colour table, for sharp boundaries mid-edge.

    A rendered vertex gets a colour *index* ``k`` (texture coordinate ``(k + 0.5) / K``) and
    the table is a nearest-neighbour texture: OpenGL interpolates the index across a triangle
    and the texture lookup picks one table colour per fragment, so a colour boundary is a
    sharp line through the middle of the edges it crosses instead of a blend over the whole
    triangle.

    An index interpolated from ``i`` to ``j`` passes through every index between them, so a
    triangle whose colour indices are not consecutive (say 0 and 2, at the boundary between a
    pattern's last and first colour) would show a third colour in its middle. Such triangles
    get their own copies of their three vertices, indexing a short extra table segment that
    holds just their colours, next to each other.

    Attributes
    ----------
    source : numpy.ndarray
        int64 ``(N',)``: the input vertex of each rendered vertex; ``source[:N]`` is
        ``arange(N)`` (the input vertices, in order), then the copies.
    faces : numpy.ndarray
        int64 ``(M, 3)``: the faces, into the rendered vertices.
    index : numpy.ndarray
        int64 ``(N',)``: the table entry of each rendered vertex.
    table : numpy.ndarray
        uint8 ``(K, 3)``: the colours.
    n_input : int
        ``N``, the number of input vertices.
    """

    source: np.ndarray
    faces: np.ndarray
    index: np.ndarray
    table: np.ndarray
    n_input: int

    @property
    def n_copies(self) -> int:
        """Vertices added (copies of the vertices of non-consecutive triangles)."""
        return len(self.source) - self.n_input

    def tcoords(self) -> np.ndarray:
        """float32 ``(N', 2)`` texture coordinates ``((index + 0.5) / K, 0.5)``."""
        tc = np.full((len(self.index), 2), 0.5, dtype=np.float32)
        tc[:, 0] = (self.index + 0.5) / max(len(self.table), 1)
        return tc


def sharp_colors(
    faces: np.ndarray, colors: np.ndarray, *, max_colors: int = MAX_SHARP_COLORS
) -> SharpColors | None:
    """Colour indices and table of a vertex-coloured triangle mesh (see :class:`SharpColors`).

    Parameters
    ----------
    faces : numpy.ndarray
        ``(M, 3)`` vertex indices.
    colors : numpy.ndarray
        uint8 ``(N, 3)`` vertex colours (one index per distinct colour: objects never share a
        triangle, so objects of the same colour can share an index).
    max_colors : int
        Largest table allowed.

    Returns
    -------
    SharpColors or None
        ``None`` when the table would exceed ``max_colors`` entries (render vertex colours).
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    rgb = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
    n = len(rgb)
    key = (rgb[:, 0].astype(np.int64) << 16) | (rgb[:, 1].astype(np.int64) << 8) | rgb[:, 2]
    uniq, label = np.unique(key, return_inverse=True)
    label = label.reshape(-1).astype(np.int64)
    table = np.stack([(uniq >> 16) & 255, (uniq >> 8) & 255, uniq & 255], axis=1)
    source = np.arange(n, dtype=np.int64)
    index = label
    out_faces = faces
    if len(faces):
        lab = label[faces]
        s = np.sort(lab, axis=1)
        distinct = 1 + (s[:, 1] != s[:, 0]) + (s[:, 2] != s[:, 1])
        bad = np.flatnonzero(s[:, 2] - s[:, 0] + 1 != distinct)
        if len(bad):
            sb = s[bad]
            second = sb[:, 1] != sb[:, 0]
            t1 = np.where(second, sb[:, 1], sb[:, 2])
            t2 = np.where(second & (sb[:, 2] != sb[:, 1]), sb[:, 2], -1)
            tuples, which = np.unique(np.stack([sb[:, 0], t1, t2], axis=1), axis=0,
                                      return_inverse=True)
            which = which.reshape(-1)
            lengths = 2 + (tuples[:, 2] >= 0)
            base = len(table) + np.concatenate([[0], np.cumsum(lengths)[:-1]])
            entries = tuples[tuples >= 0]  # row-major: each tuple's labels in order
            table = np.concatenate([table, table[entries]])
            corner = lab[bad]  # (B, 3) labels of the copied corners
            t = tuples[which]
            rank = np.where(corner == t[:, [0]], 0, np.where(corner == t[:, [1]], 1, 2))
            copies = n + np.arange(3 * len(bad), dtype=np.int64).reshape(-1, 3)
            source = np.concatenate([source, faces[bad].ravel()])
            index = np.concatenate([index, (base[which][:, None] + rank).ravel()])
            out_faces = faces.copy()
            out_faces[bad] = copies
    if len(table) > max_colors:
        return None
    return SharpColors(source=source, faces=out_faces, index=index,
                       table=table.astype(np.uint8), n_input=n)


def to_polydata(mesh: SceneMesh, *, sharp: bool = False) -> Any:
    """A pyvista PolyData of a validated scene mesh, with colours and smooth normals.

    Parameters
    ----------
    mesh
        The scene mesh.
    sharp
        Also add colour indices for sharp colour boundaries (:func:`colored_polydata`).
    """
    faces = np.asarray(mesh.faces, dtype=np.int64)
    n = len(mesh.points)
    if len(faces) and (faces.min() < 0 or faces.max() >= n):
        raise RenderError("internal error: face index out of range")  # never hand VTK bad ids
    normals = vertex_normals(mesh.points, faces)
    return colored_polydata(mesh.points, faces, mesh.colors, normals, sharp=sharp)


def colored_polydata(
    points: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
    normals: np.ndarray,
    *,
    sharp: bool | SharpColors | None = True,
    dtype: Any = np.float64,
) -> Any:
    """A pyvista PolyData with point arrays ``color`` and ``Normals``, optionally sharp.

    With ``sharp`` (True, or the precomputed :func:`sharp_colors` of ``faces`` and ``colors``;
    ``None`` or False: plain vertex colours) and a table of at most :data:`MAX_SHARP_COLORS`
    colours, the polydata is the :class:`SharpColors` mesh: the vertices ``points[source]``
    (the input vertices first, then the copies), texture coordinates :data:`COLOR_TCOORDS`
    and the colour table in field data :data:`COLOR_TABLE`; :func:`add_colored_mesh` draws it
    through a nearest-neighbour texture. ``color`` keeps the vertex colours either way.
    """
    import pyvista as pv

    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    points = np.asarray(points)
    if isinstance(sharp, SharpColors):
        sc: SharpColors | None = sharp
    else:
        sc = sharp_colors(faces, colors) if sharp else None
    if sc is not None and sc.n_copies:
        src = sc.source
        points, colors, normals = points[src], np.asarray(colors)[src], np.asarray(normals)[src]
    if sc is not None:
        faces = sc.faces
    cells = np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces]).ravel()
    poly = pv.PolyData(np.asarray(points, dtype=dtype), cells)
    poly.point_data["color"] = np.asarray(colors, dtype=np.uint8)
    poly.point_data["Normals"] = np.asarray(normals, dtype=np.float32)
    poly.point_data.active_normals_name = "Normals"
    if sc is not None:
        poly.point_data[COLOR_TCOORDS] = sc.tcoords()
        poly.point_data.active_texture_coordinates_name = COLOR_TCOORDS
        poly.field_data[COLOR_TABLE] = sc.table
    return poly


def color_texture(table: np.ndarray) -> Any:
    """A nearest-neighbour, clamped ``K x 1`` texture of a colour table (uint8 ``(K, 3)``)."""
    import pyvista as pv

    image = np.ascontiguousarray(np.asarray(table, dtype=np.uint8).reshape(1, -1, 3))
    texture = pv.Texture(image)
    texture.interpolate = False
    texture.mipmap = False
    texture.repeat = False
    texture.SetEdgeClamp(True)
    return texture


def apply_look(plotter: Any, *, background: bool = True) -> None:
    """Give ``plotter`` Marble's one look: its light and (unless ``background`` is False, for
    transparent images) its :data:`BACKGROUND`.

    One key light that follows the camera from above left, which models the forms, with the
    material's ambient share filling what it leaves dark. On Mesa's software rasteriser every
    light costs per pixel: VTK's five-light kit costs about 10 ms a frame more at 1024x768,
    which the app's moving frames cannot afford, and they keep the same light as still ones.
    """
    import pyvista as pv

    renderer = plotter.renderer
    renderer.remove_all_lights()
    renderer.add_light(pv.Light(position=(-0.6, 0.8, 1.5), focal_point=(0.0, 0.0, 0.0),
                                light_type="camera light", intensity=1.0))
    if background:
        plotter.set_background(BACKGROUND)


def add_colored_mesh(plotter: Any, poly: Any, **kwargs: Any) -> Any:
    """Add a :func:`colored_polydata` mesh to ``plotter`` in its colours; returns the actor.

    A sharp polydata (with :data:`COLOR_TABLE`) is drawn through its colour texture, otherwise
    the ``color`` array is interpolated across the triangles. ``kwargs`` go to ``add_mesh``
    (``name``, ``render``...; the material is :data:`MATERIAL` unless given).
    """
    for key, value in MATERIAL.items():
        kwargs.setdefault(key, value)
    kwargs.setdefault("show_scalar_bar", False)
    kwargs.setdefault("smooth_shading", False)
    if COLOR_TABLE in poly.field_data:
        actor = plotter.add_mesh(poly, texture=color_texture(poly.field_data[COLOR_TABLE]),
                                 color="white", scalars=None, **kwargs)
        actor.GetMapper().ScalarVisibilityOff()
    else:
        actor = plotter.add_mesh(poly, scalars="color", rgb=True, **kwargs)
    actor.prop.interpolation = "phong"
    return actor


def render_png(
    mesh: SceneMesh,
    path: str | Path,
    *,
    size: tuple[int, int] = (1024, 768),
    view: Any | None = None,
    transparent: bool = False,
    bounds: np.ndarray | None = None,
    sharp: bool = True,
) -> Path:
    """Render ``mesh`` in its vertex colours to a PNG file.

    Colour boundaries are drawn sharply through the middle of the edges they cross
    (:class:`SharpColors`); ``sharp=False`` interpolates the vertex colours instead.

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
        Transparent background instead of :data:`BACKGROUND`.
    bounds
        Bounds ``(2, 3)`` to frame (default: the mesh's).
    sharp
        Sharp colour boundaries (default) or interpolated vertex colours.
    """
    prepare_vtk_environment()
    import pyvista as pv

    path = Path(path)
    plotter = pv.Plotter(off_screen=True, window_size=list(size), lighting="none")
    try:
        apply_look(plotter, background=not transparent)
        if len(mesh.faces):
            add_colored_mesh(plotter, to_polydata(mesh, sharp=sharp))
        if bounds is None:
            pts = mesh.points if len(mesh.points) else np.zeros((1, 3))
            bounds = np.array([pts.min(axis=0), pts.max(axis=0)])
        apply_camera(plotter, bounds, view)
        image = plotter.screenshot(None, transparent_background=transparent,
                                   return_img=True)
    except RenderError:
        raise
    except Exception as exc:  # VTK/OpenGL failures surface as assorted exception types
        raise RenderError(f"rendering failed: {exc}") from exc
    finally:
        plotter.close()
    return write_png_atomic(np.asarray(image), path)


def png_bytes(image: np.ndarray, *, optimize: bool = False) -> bytes:
    """An ``(H, W, 3|4)`` uint8 image encoded as PNG (``optimize``: smaller, slower)."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(image)).save(buf, format="PNG", optimize=optimize)
    return buf.getvalue()


def write_png_atomic(image: np.ndarray, path: Path) -> Path:
    """Write an ``(H, W, 3|4)`` uint8 image to ``path`` as a PNG, atomically; returns ``path``."""
    from .fileutil import atomic_write_bytes

    atomic_write_bytes(path, png_bytes(image))
    return path
