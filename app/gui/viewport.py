"""The 3D view: one pyvista mesh updated in place, gizmos, picking, the look of ``render_png``.

:class:`MeshView` works with any pyvista plotter: the window's ``pyvistaqt.QtInteractor`` or an
off-screen ``pyvista.Plotter`` (the GUI benchmark). The mesh is kept: a frame assigns the new
points and normals into the VTK arrays (float32) and renders; only a change of the faces
(a new object, a remeshed mesh, the timeline hiding objects) rebuilds the polydata.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pyvista as pv

from marble_core.render import (
    BACKGROUND_BOTTOM,
    BACKGROUND_TOP,
    add_colored_mesh,
    apply_camera,
    colored_polydata,
    sharp_colors,
)

from .gestures import Gizmo

__all__ = ["MeshView", "GIZMO_COLOR", "FrameTimes"]

GIZMO_COLOR = (0.10, 0.55, 0.95)
#: The ground grid: a little darker than the background's lower colour.
GROUND_COLOR = (0.62, 0.64, 0.70)
HINT_COLOR = (0.30, 0.32, 0.40)
GIZMO_PREVIEW_COLOR = (1.0, 0.55, 0.10)


def _cells(faces: np.ndarray) -> np.ndarray:
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    return np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces]).ravel()


class FrameTimes:
    """Milliseconds of the phases of one interactive frame."""

    __slots__ = ("deform", "normals", "upload", "render")

    def __init__(self) -> None:
        self.deform = self.normals = self.upload = self.render = 0.0

    def as_dict(self) -> dict[str, float]:
        """The phases as a dict."""
        return {k: getattr(self, k) for k in self.__slots__}


class MeshView:
    """The scene's mesh, gizmos and camera helpers on a pyvista plotter.

    Parameters
    ----------
    plotter : pyvista.Plotter or pyvistaqt.QtInteractor
    multi_samples : int
        Multisampling of still frames (turned off while interacting).
    sharp : bool
        Sharp colour boundaries (colour indices through a nearest-neighbour texture, see
        :class:`marble_core.render.SharpColors`) instead of interpolated vertex colours.

    Attributes
    ----------
    clip_plane : vtkPlane or None
        The plane every mesh actor is clipped at (the section plane), see
        :meth:`set_clip_plane`.
    """

    def __init__(self, plotter: Any, multi_samples: int = 4, sharp: bool = True) -> None:
        self.plotter = plotter
        self.multi_samples = int(multi_samples)
        self.sharp = bool(sharp)
        self.clip_plane: Any = None
        self._copies: np.ndarray | None = None
        self.poly: pv.PolyData | None = None
        self.actor: Any = None
        self.wire_actor: Any = None
        self.show_wireframe = False
        self.show_gizmos = True
        self._n_points = 0
        self._faces = np.zeros((0, 3), np.int64)
        self._visible: np.ndarray | None = None
        self._gizmo_lines = pv.PolyData()
        self._gizmo_surface = pv.PolyData()
        self._gizmo_line_actor: Any = None
        self._gizmo_surface_actor: Any = None
        self._gizmo_marker_actor: Any = None
        self._drop_actor: Any = None
        self._ground_actor: Any = None
        self._hint_actor: Any = None
        self._hint: str | None = None
        self.show_ground = True
        self._interactive = False
        plotter.set_background(BACKGROUND_BOTTOM, top=BACKGROUND_TOP)
        plotter.enable_lightkit()
        self._set_samples(self.multi_samples)
        self._overlay = self._add_overlay()

    def _add_overlay(self) -> Any:
        """A renderer layered over the scene, sharing its camera, for the gizmos: drawn on top
        of the model (a vortex's circles lie inside it), never hidden by it."""
        from vtkmodules.vtkRenderingCore import vtkRenderer

        overlay = vtkRenderer()
        overlay.SetLayer(1)
        overlay.InteractiveOff()
        overlay.SetActiveCamera(self.plotter.renderer.GetActiveCamera())
        rw = self._render_window()
        if rw is not None:
            rw.SetNumberOfLayers(max(2, rw.GetNumberOfLayers()))
            rw.AddRenderer(overlay)
        return overlay

    def _render_window(self) -> Any:
        return getattr(self.plotter, "render_window", None) or getattr(self.plotter, "ren_win",
                                                                      None)

    # -- mesh -----------------------------------------------------------------------------

    def set_mesh(
        self,
        points: np.ndarray,
        faces: np.ndarray,
        colors: np.ndarray,
        normals: np.ndarray,
        visible: np.ndarray | None = None,
    ) -> None:
        """Replace the mesh (new connectivity). ``visible`` masks faces (timeline)."""
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        n = len(points)
        if len(faces) and (faces.min() < 0 or faces.max() >= n):
            raise ValueError("face index out of range")  # never hand VTK invalid ids
        self._faces = faces
        self._n_points = n
        self._visible = None
        shown = faces if visible is None else faces[np.asarray(visible, bool)]
        self._visible = None if visible is None else np.asarray(visible, bool).copy()
        if n == 0:
            for actor in (self.actor, self.wire_actor):
                if actor is not None:
                    self.plotter.remove_actor(actor, render=False)
            self.actor = self.wire_actor = self.poly = None
            return
        sc = sharp_colors(shown, colors) if self.sharp else None
        # Copies of the vertices of triangles with non-consecutive colour indices follow the
        # input vertices; update_points moves them with their originals.
        self._copies = sc.source[n:] if sc is not None and sc.n_copies else None
        poly = colored_polydata(points, shown, colors, normals, sharp=sc, dtype=np.float32)
        camera = self.plotter.camera.copy() if self.poly is not None else None
        if self.actor is not None:
            self.plotter.remove_actor(self.actor, render=False)
        if self.wire_actor is not None:
            self.plotter.remove_actor(self.wire_actor, render=False)
            self.wire_actor = None
        self.poly = poly
        self.actor = None
        if n and len(shown):
            self.actor = add_colored_mesh(
                self.plotter, poly, specular=0.3, specular_power=24.0, diffuse=0.85,
                ambient=0.12, name="marble-mesh", render=False, reset_camera=False,
            )
            self.actor.SetPickable(True)
            self._apply_clip(self.actor)
            self._update_wire()
        if camera is not None:
            # Into the same camera object: the gizmo overlay shares it.
            self.plotter.renderer.GetActiveCamera().DeepCopy(camera)

    def set_visible(self, visible: np.ndarray | None, points: np.ndarray, colors: np.ndarray,
                    normals: np.ndarray) -> None:
        """Show only the faces in ``visible`` (``None``: all), keeping the points."""
        same = (visible is None and self._visible is None) or (
            visible is not None and self._visible is not None
            and np.array_equal(visible, self._visible)
        )
        if same:
            self.update_points(points, normals)
        else:
            self.set_mesh(points, self._faces, colors, normals, visible)

    def update_points(self, points: np.ndarray, normals: np.ndarray | None = None) -> float:
        """Assign new point positions (and normals) into VTK; returns the seconds it took."""
        t0 = time.perf_counter()
        if self.poly is None or len(points) != self._n_points:
            return 0.0
        n, copies = self._n_points, self._copies
        self.poly.points[:n] = points
        if copies is not None:
            self.poly.points[n:] = np.take(points, copies, axis=0)
        self.poly.GetPoints().Modified()
        if normals is not None:
            self.poly.point_data["Normals"][:n] = normals
            if copies is not None:
                self.poly.point_data["Normals"][n:] = np.take(normals, copies, axis=0)
            self.poly.GetPointData().GetNormals().Modified()
        self.poly.Modified()
        return time.perf_counter() - t0

    def _update_wire(self) -> None:
        if self.show_wireframe and self.poly is not None and self.poly.n_cells:
            if self.wire_actor is None:
                self.wire_actor = self.plotter.add_mesh(
                    self.poly, style="wireframe", color=(0.15, 0.15, 0.18), opacity=0.35,
                    line_width=1, name="marble-wire", render=False, reset_camera=False,
                    show_scalar_bar=False, lighting=False,
                )
                self.wire_actor.SetPickable(False)
                self._apply_clip(self.wire_actor)
        elif self.wire_actor is not None:
            self.plotter.remove_actor(self.wire_actor, render=False)
            self.wire_actor = None

    # -- clipping (the section plane) -------------------------------------------------------

    def set_clip_plane(self, origin: Sequence[float] | None,
                       normal: Sequence[float] | None = None) -> None:
        """Clip the mesh at the plane through ``origin``: the half ``normal`` points to is cut
        away (``None``: no clipping). The wireframe overlay is clipped with it."""
        from vtkmodules.vtkCommonDataModel import vtkPlane

        if origin is None:
            for actor in (self.actor, self.wire_actor):
                if actor is not None:
                    actor.GetMapper().RemoveAllClippingPlanes()
            self.clip_plane = None
            return
        n = np.asarray(normal, dtype=np.float64)
        n = n / max(float(np.linalg.norm(n)), 1e-300)
        if self.clip_plane is None:
            self.clip_plane = vtkPlane()
        # VTK keeps the side the plane's normal points to: keep -normal, cut +normal.
        self.clip_plane.SetOrigin(*map(float, origin))
        self.clip_plane.SetNormal(*map(float, -n))
        for actor in (self.actor, self.wire_actor):
            if actor is not None:
                self._apply_clip(actor)

    def add_copy_to(self, plotter: Any) -> Any:
        """Add a copy of the mesh, in the viewport's look and clipping, to another plotter
        (screenshots); returns the actor or ``None`` when there is no mesh."""
        if self.poly is None or not self.poly.n_cells:
            return None
        actor = add_colored_mesh(plotter, self.poly.copy(), specular=0.3, specular_power=24.0,
                                 diffuse=0.85, ambient=0.12)
        if self.clip_plane is not None:
            actor.GetMapper().AddClippingPlane(self.clip_plane)
        return actor

    def _apply_clip(self, actor: Any) -> None:
        mapper = actor.GetMapper()
        if self.clip_plane is None:
            mapper.RemoveAllClippingPlanes()
            return
        planes = mapper.GetClippingPlanes()
        if planes is None or planes.GetNumberOfItems() != 1 or \
                planes.GetItemAsObject(0) is not self.clip_plane:
            mapper.RemoveAllClippingPlanes()
            mapper.AddClippingPlane(self.clip_plane)

    def set_wireframe(self, on: bool) -> None:
        """Wireframe overlay on or off."""
        self.show_wireframe = bool(on)
        self._update_wire()
        self.render()

    # -- gizmos ---------------------------------------------------------------------------

    def set_gizmos(
        self, gizmos: Sequence[Gizmo], *, preview: bool = False, scale: float = 1.0,
        surface: pv.PolyData | None = None, drop: tuple[pv.PolyData, Any] | None = None,
    ) -> None:
        """Show ``gizmos`` (lines, circles, spheres; ``surface``: an extra translucent mesh;
        ``drop``: ``(mesh, colour)`` of paint being dropped, drawn as it will be)."""
        lines: list[pv.PolyData] = []
        surfaces: list[pv.PolyData] = []
        markers: list[pv.PolyData] = []
        if self.show_gizmos:
            for g in gizmos:
                if g.kind == "line":
                    lines.append(pv.Line(g.a, g.b))
                elif g.kind == "polyline" and len(g.points) > 1:
                    lines.append(pv.MultipleLines(np.asarray(g.points)))
                elif g.kind == "circle" and g.radius > 0:
                    circle = pv.Circle(radius=g.radius, resolution=96)
                    lines.append(_orient(circle.extract_feature_edges(
                        boundary_edges=True, feature_edges=False, manifold_edges=False),
                        g.center, g.normal))
                elif g.kind == "sphere" and g.radius > 0:
                    # Three great circles, not a translucent surface (see below).
                    ring = pv.Circle(radius=g.radius, resolution=96).extract_feature_edges(
                        boundary_edges=True, feature_edges=False, manifold_edges=False)
                    for normal in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
                        lines.append(_orient(ring, g.center, normal))
                elif g.kind == "point":
                    markers.append(pv.Sphere(radius=0.025 * scale, center=g.center,
                                              theta_resolution=12, phi_resolution=8))
            if surface is not None:
                surfaces.append(surface)
        color = GIZMO_PREVIEW_COLOR if preview else GIZMO_COLOR
        self._drop_actor = self._replace(
            self._drop_actor, [drop[0]] if drop is not None else [], "marble-drop-preview",
            color=drop[1] if drop is not None else "white", smooth_shading=True,
            specular=0.3, specular_power=24.0, diffuse=0.85, ambient=0.12)
        self._gizmo_line_actor = self._replace(
            self._gizmo_line_actor, lines, "marble-gizmo-lines", color=color, line_width=3,
            lighting=False, overlay=True)
        # Translucency costs a depth-sorted pass (about 40 ms a frame on llvmpipe): only the
        # large previews (drops, primitives) are translucent, point markers are opaque.
        self._gizmo_surface_actor = self._replace(
            self._gizmo_surface_actor, surfaces, "marble-gizmo-surface", color=color,
            opacity=0.22, smooth_shading=True)
        self._gizmo_marker_actor = self._replace(
            self._gizmo_marker_actor, markers, "marble-gizmo-markers", color=color,
            smooth_shading=True, overlay=True)

    def _replace(self, actor: Any, parts: list[pv.PolyData], name: str, overlay: bool = False,
                 **kw: Any) -> Any:
        if not parts:
            if actor is not None:
                if overlay:
                    self._overlay.RemoveActor(actor)
                else:
                    self.plotter.remove_actor(actor, render=False)
            return None
        merged = parts[0] if len(parts) == 1 else pv.merge(parts)
        if actor is not None:
            # Swap the data under the existing actor: re-creating actors every drag frame
            # rebuilds VTK's shaders and buffers (about 17 ms a frame on llvmpipe).
            actor.GetMapper().SetInputData(merged)
            actor.GetProperty().SetColor(pv.Color(kw["color"]).float_rgb)
            return actor
        if overlay:
            mapper = pv.DataSetMapper(merged)
            mapper.scalar_visibility = False
            actor = pv.Actor(mapper=mapper)
            prop = actor.prop
            prop.color = kw["color"]
            prop.line_width = kw.get("line_width", 1.0)
            prop.lighting = kw.get("lighting", True)
            if kw.get("smooth_shading"):
                prop.interpolation = "gouraud"
            self._overlay.AddActor(actor)
        else:
            actor = self.plotter.add_mesh(merged, name=name, render=False, reset_camera=False,
                                          show_scalar_bar=False, **kw)
        actor.SetPickable(False)
        return actor

    def gizmo_count(self) -> int:
        """Gizmo actors shown (for tests)."""
        return sum(a is not None for a in (self._gizmo_line_actor, self._gizmo_surface_actor,
                                            self._gizmo_marker_actor))

    # -- ground grid and hint ---------------------------------------------------------------

    def set_ground(self, bounds: np.ndarray | None) -> None:
        """A subtle grid on the floor under ``bounds`` (2, 3) (``None``: none), as modelling
        tools show one: it gives the scene a scale and a ground. Not pickable, not part of
        :meth:`bounds`, of screenshots or of renders."""
        if self._ground_actor is not None:
            self.plotter.remove_actor(self._ground_actor, render=False)
            self._ground_actor = None
        if bounds is None or not self.show_ground:
            return
        lo, hi = np.asarray(bounds, dtype=np.float64)
        center = (lo + hi) / 2
        size = max(float(np.max(hi - lo)), 1e-6)
        step = 10.0 ** np.floor(np.log10(size / 2))  # a round spacing, 5 to 20 lines a side
        half = step * np.ceil(1.5 * size / step)
        ticks = np.arange(-half, half + step / 2, step)
        y = lo[1] - 0.02 * size
        cx, cz = (np.round(center[[0, 2]] / step) * step)
        segments = [((cx + t, y, cz - half), (cx + t, y, cz + half)) for t in ticks] + \
                   [((cx - half, y, cz + t), (cx + half, y, cz + t)) for t in ticks]
        points = np.asarray(segments, dtype=np.float64).reshape(-1, 3)
        lines = np.column_stack([np.full(len(segments), 2),
                                 np.arange(0, 2 * len(segments), 2),
                                 np.arange(1, 2 * len(segments), 2)]).ravel()
        grid = pv.PolyData(points, lines=lines)
        self._ground_actor = self.plotter.add_mesh(
            grid, name="marble-ground", color=GROUND_COLOR, line_width=1, lighting=False,
            opacity=0.55, render=False, reset_camera=False, show_scalar_bar=False)
        self._ground_actor.SetPickable(False)
        # Not part of "reset camera" bounds (the axes gizmo's snap frames the model only).
        self._ground_actor.SetUseBounds(False)

    def set_hint(self, text: str | None) -> None:
        """A line of help at the top of the viewport (the empty scene's), or none."""
        if self._hint_actor is not None:
            self.plotter.remove_actor(self._hint_actor, render=False)
            self._hint_actor = None
        self._hint = text or None
        if text:
            self._hint_actor = self.plotter.add_text(
                text, position="upper_edge", font_size=12, color=HINT_COLOR, name="marble-hint")

    @property
    def hint(self) -> str | None:
        """The hint shown, if any."""
        return self._hint if self._hint_actor is not None else None

    # -- camera, picking --------------------------------------------------------------------

    def bounds(self) -> np.ndarray:
        """Axis-aligned bounds (2, 3) of the mesh (a unit box when empty)."""
        if self.poly is None or self.poly.n_points == 0:
            return np.array([[-1.0, -1, -1], [1, 1, 1]])
        b = np.asarray(self.poly.bounds, dtype=np.float64)
        return np.array([b[0::2], b[1::2]])

    def apply_view(self, view: Any | None, bounds: np.ndarray | None = None) -> None:
        """Set the camera to a session ``view``, or frame ``bounds`` in a three-quarter view."""
        apply_camera(self.plotter, self.bounds() if bounds is None else bounds, view)

    def frame_all(self) -> None:
        """Fit the whole mesh into the view, keeping the viewing direction."""
        self.plotter.reset_camera(bounds=self.bounds().T.ravel().tolist())
        self.render()

    def snap_view(self, name: str) -> None:
        """Look at the model from one of :data:`SNAP_VIEWS` (numpad 1/3/7, Ctrl: the opposite
        side), keeping the camera's distance; the focal point moves to the model's centre."""
        side, up = SNAP_VIEWS[name]
        b = self.bounds()
        center = (b[0] + b[1]) / 2
        cam = self.plotter.camera
        distance = float(np.linalg.norm(np.asarray(cam.position) - np.asarray(cam.focal_point)))
        if not np.isfinite(distance) or distance <= 0:
            distance = float(np.linalg.norm(b[1] - b[0])) * 2
        cam.focal_point = tuple(center)
        cam.position = tuple(center + distance * np.asarray(side, dtype=np.float64))
        cam.up = up
        self.plotter.renderer.ResetCameraClippingRange()
        self.render()

    def view_direction(self) -> np.ndarray:
        """Unit vector from the camera to its focal point."""
        cam = self.plotter.camera
        d = np.asarray(cam.focal_point) - np.asarray(cam.position)
        return d / max(float(np.linalg.norm(d)), 1e-12)

    def display_ray(self, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
        """World points on the near and far planes under display pixel ``(x, y)``."""
        ren = self.plotter.renderer
        out = []
        for z in (0.0, 1.0):
            ren.SetDisplayPoint(float(x), float(y), z)
            ren.DisplayToWorld()
            w = np.asarray(ren.GetWorldPoint(), dtype=np.float64)
            out.append(w[:3] / (w[3] if w[3] != 0 else 1.0))
        return out[0], out[1]

    def plane_point(self, x: float, y: float, origin: np.ndarray) -> np.ndarray:
        """Where the ray under ``(x, y)`` meets the view plane through ``origin``."""
        near, far = self.display_ray(x, y)
        n = self.view_direction()
        ray = far - near
        denom = float(ray @ n)
        if abs(denom) < 1e-12:
            return np.asarray(origin, dtype=np.float64)
        t = float((np.asarray(origin) - near) @ n) / denom
        return near + t * ray

    def pick(self, x: float, y: float) -> tuple[np.ndarray, bool]:
        """The model point under display ``(x, y)``, or the point on the plane through the
        scene centre facing the camera; the flag says whether the model was hit."""
        from vtkmodules.vtkRenderingCore import vtkCellPicker

        if self.actor is not None:
            picker = vtkCellPicker()
            picker.SetTolerance(0.0005)
            picker.PickFromListOn()
            picker.AddPickList(self.actor)
            if picker.Pick(float(x), float(y), 0.0, self.plotter.renderer):
                return np.asarray(picker.GetPickPosition(), dtype=np.float64), True
        b = self.bounds()
        return self.plane_point(x, y, (b[0] + b[1]) / 2), False

    # -- rendering ----------------------------------------------------------------------------

    def _set_samples(self, n: int) -> None:
        rw = self._render_window()
        if rw is not None:
            rw.SetMultiSamples(int(n))

    def set_interactive(self, on: bool) -> None:
        """Interaction in progress: a light "interaction look" (on again for still frames).

        Mesa's software rasteriser pays per fragment and per light: the five-light kit with a
        gradient background costs about 130 ms a frame on the rose at 1024x768, one headlight on
        a flat background about 30 ms. So while dragging: no multisampling, a headlight, and a
        flat background; the full look returns on release.
        """
        if on == self._interactive:
            return
        self._interactive = on
        self._set_samples(0 if on else self.multi_samples)
        renderer = self.plotter.renderer
        if on:
            self._still_lights = list(renderer.lights)
            renderer.remove_all_lights()
            renderer.add_light(pv.Light(light_type="headlight"))
            self.plotter.set_background(BACKGROUND_BOTTOM)
        else:
            renderer.remove_all_lights()
            for light in getattr(self, "_still_lights", []):
                renderer.add_light(light)
            self.plotter.set_background(BACKGROUND_BOTTOM, top=BACKGROUND_TOP)

    def render(self) -> float:
        """Render now; returns the seconds it took."""
        t0 = time.perf_counter()
        self.plotter.render()
        return time.perf_counter() - t0


#: Named views, Y up as the session's default camera: the side the camera looks from and its up.
#: Top looks down with -Z up on screen, so +X stays to the right in front, right and top views.
SNAP_VIEWS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "front": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    "back": ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    "right": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "left": ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "top": ((0.0, 1.0, 0.0), (0.0, 0.0, -1.0)),
    "bottom": ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),
}


def _orient(poly: pv.PolyData, center: Sequence[float], normal: Sequence[float]) -> pv.PolyData:
    """Move a shape built around the origin in the xy plane to ``center`` facing ``normal``."""
    from marble_core.tools import frame_from_normal

    n, u, v = frame_from_normal(normal)
    pts = np.asarray(poly.points, dtype=np.float64)
    poly = poly.copy()
    poly.points = np.asarray(center) + np.outer(pts[:, 0], u) + np.outer(pts[:, 1], v) + \
        np.outer(pts[:, 2], n)
    return poly
