"""The 3D view: one pyvista mesh updated in place, gizmos, picking, the look of ``render_png``.

:class:`MeshView` works with any pyvista plotter: the window's
:class:`~app.gui.native_view.NativeInteractor` or an off-screen ``pyvista.Plotter`` (the GUI
benchmark). The mesh is kept: a frame assigns the new
points and normals into the VTK arrays (float32) and renders; only a change of the faces
(a new object, a remeshed mesh, the timeline hiding objects) rebuilds the polydata.

One look (:func:`marble_core.render.apply_look`) whether still or moving. While the user drags
a tool or the camera, a mesh of more than :data:`~.lod.LOD_FACES` triangles is drawn through
its :class:`~.lod.Proxy`, and in full again the moment the mouse stops.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pyvista as pv

from marble_core.render import (
    MATERIAL,
    add_colored_mesh,
    apply_camera,
    apply_look,
    colored_polydata,
    sharp_colors,
)

from .gestures import Gizmo
from .lod import LOD_FACES, PROXY_FACES, Proxy, ProxyBuilder

__all__ = ["MeshView", "GIZMO_COLOR", "FrameTimes"]

#: Resolution of moving frames in a native viewport (see ``NativeInteractor.set_render_scale``):
#: a sixth off a moving frame here, more when the model fills the view; on a model in motion
#: the softer picture does not show, and the still frame after it is sharp.
MOVING_SCALE = 0.75

GIZMO_COLOR = (0.10, 0.55, 0.95)
#: The ground grid: a little darker than the background. Opaque: a translucent grid costs a
#: depth-sorted pass of about 25 ms a frame on a software rasteriser.
GROUND_COLOR = (0.74, 0.755, 0.79)
HINT_COLOR = (0.30, 0.32, 0.40)
GIZMO_PREVIEW_COLOR = (1.0, 0.55, 0.10)


def _cells(faces: np.ndarray) -> np.ndarray:
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    return np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces]).ravel()


class FrameTimes:
    """Milliseconds of the phases of one interactive frame (``gizmos``: building the gizmos
    and the drop preview)."""

    __slots__ = ("deform", "normals", "upload", "gizmos", "render")

    def __init__(self) -> None:
        self.deform = self.normals = self.upload = self.gizmos = self.render = 0.0

    def as_dict(self) -> dict[str, float]:
        """The phases as a dict."""
        return {k: getattr(self, k) for k in self.__slots__}


class MeshView:
    """The scene's mesh, gizmos and camera helpers on a pyvista plotter.

    Parameters
    ----------
    plotter : pyvista.Plotter or NativeInteractor
    multi_samples : int
        Multisampling of still frames (turned off while interacting; the default 0 keeps one
        look and costs about 3x less per still frame on a software rasteriser).
    sharp : bool
        Sharp colour boundaries (colour indices through a nearest-neighbour texture, see
        :class:`marble_core.render.SharpColors`) instead of interpolated vertex colours.

    Attributes
    ----------
    clip_plane : vtkPlane or None
        The plane every mesh actor is clipped at (the section plane), see
        :meth:`set_clip_plane`.
    lod_faces : int
        Meshes of more triangles are drawn through a proxy while moving (0: never).
    moving_scale : float
        Resolution of moving frames, where the plotter can draw at a lower one
        (:data:`MOVING_SCALE`; 1: full).
    proxies : ProxyBuilder or None
        Builds the proxies in the background (the window's); ``None``: on first use, inline.
    """

    def __init__(self, plotter: Any, multi_samples: int = 0, sharp: bool = True,
                 proxies: ProxyBuilder | None = None) -> None:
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
        self._colors = np.zeros((0, 3), np.uint8)
        self._closed: np.ndarray | None = None
        self._embedded: np.ndarray | None = None
        # Whether every shown face is closed / embedded: asked before every render.
        self._all_closed = self._all_embedded = False
        self.lod_faces = LOD_FACES
        self.moving_scale = MOVING_SCALE
        self.proxies = proxies
        self._mesh_revision = 0
        self._lod_wanted = False
        self._proxy: Proxy | None = None
        self._proxy_poly: pv.PolyData | None = None
        self._proxy_actor: Any = None
        self._proxy_copies: np.ndarray | None = None
        apply_look(plotter)
        self._set_samples(self.multi_samples)
        plotter.renderer.AddObserver("StartEvent", lambda *_: self._update_culling())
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
        *,
        closed: np.ndarray | None = None,
        embedded: np.ndarray | None = None,
    ) -> None:
        """Replace the mesh (new connectivity). ``visible`` masks faces (timeline).

        ``closed`` says per face that it bounds a closed object, ``embedded`` that no face
        turned away from the camera is ever seen on its object (:meth:`SceneEngine.
        cullable_faces <app.gui.engine.SceneEngine.cullable_faces>`): when all shown faces are,
        those faces are skipped in still frames (embedded) or moving ones (closed), see
        :meth:`may_cull`."""
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self._closed = None if closed is None else np.asarray(closed, bool).copy()
        self._embedded = None if embedded is None else np.asarray(embedded, bool).copy()
        n = len(points)
        if len(faces) and (faces.min() < 0 or faces.max() >= n):
            raise ValueError("face index out of range")  # never hand VTK invalid ids
        self._drop_proxy()
        self._mesh_revision += 1
        self._faces = faces
        self._n_points = n
        self._colors = np.asarray(colors, dtype=np.uint8)
        self._visible = None
        shown = faces if visible is None else faces[np.asarray(visible, bool)]
        self._visible = None if visible is None else np.asarray(visible, bool).copy()
        self._all_closed = self._all_shown(self._closed)
        self._all_embedded = self._all_shown(self._embedded)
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
            self.actor = add_colored_mesh(self.plotter, poly, name="marble-mesh", render=False,
                                          reset_camera=False)
            self.actor.SetPickable(True)
            self._apply_clip(self.actor)
            self._update_wire()
            if self.proxies is not None and self.lod_faces > 0 and len(shown) > self.lod_faces:
                self.proxies.request(self._mesh_revision, points, shown, _proxy_target(shown))
        if camera is not None:
            # Into the same camera object: the gizmo overlay shares it.
            self.plotter.renderer.GetActiveCamera().DeepCopy(camera)

    def set_embedded(self, embedded: np.ndarray | None) -> None:
        """Replace the ``embedded`` mask of :meth:`set_mesh` (same faces)."""
        if embedded is not None and len(embedded) != len(self._faces):
            raise ValueError("one flag per face")
        self._embedded = None if embedded is None else np.asarray(embedded, bool).copy()
        self._all_embedded = self._all_shown(self._embedded)

    def _all_shown(self, mask: np.ndarray | None) -> bool:
        """Every shown face has ``mask`` (per face) set."""
        if mask is None:
            return False
        return bool(np.all(mask if self._visible is None else mask[self._visible]))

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
            self.set_mesh(points, self._faces, colors, normals, visible, closed=self._closed,
                          embedded=self._embedded)

    def update_points(self, points: np.ndarray, normals: np.ndarray | None = None) -> float:
        """Assign new point positions (and normals) into VTK; returns the seconds it took."""
        t0 = time.perf_counter()
        if self.poly is None or len(points) != self._n_points:
            return 0.0
        _assign(self.poly, self._n_points, self._copies, points, normals)
        if self._proxy is not None and self._proxy_actor is not None and \
                self._proxy_actor.GetVisibility():
            self.update_proxy_points(self._proxy.points_of(points))
        return time.perf_counter() - t0

    # -- level of detail --------------------------------------------------------------------

    def _drop_proxy(self) -> None:
        if self._proxy_actor is not None:
            self.plotter.remove_actor(self._proxy_actor, render=False)
        self._proxy = self._proxy_poly = self._proxy_actor = self._proxy_copies = None
        if self.actor is not None:
            self.actor.SetVisibility(True)

    def _shown_faces(self) -> np.ndarray:
        return self._faces if self._visible is None else self._faces[self._visible]

    def _ensure_proxy(self) -> Proxy | None:
        """The proxy of the mesh as shown now, built on first use after a change of faces."""
        if self._proxy is not None:
            return self._proxy
        shown = self._shown_faces()
        if self.poly is None or self.lod_faces <= 0 or len(shown) <= self.lod_faces:
            return None
        points = np.asarray(self.poly.points[:self._n_points])
        if self.proxies is not None:
            proxy = self.proxies.result(self._mesh_revision)
        else:
            proxy = Proxy.build(points, shown, target=_proxy_target(shown))
        if proxy is None or proxy.n_faces == 0:
            return None
        sub = proxy.points_of(points)
        colors = proxy.points_of(self._colors)
        sc = sharp_colors(proxy.faces, colors) if self.sharp else None
        self._proxy_copies = sc.source[len(sub):] if sc is not None and sc.n_copies else None
        self._proxy_poly = colored_polydata(sub, proxy.faces, colors, proxy.normals(sub),
                                            sharp=sc, dtype=np.float32)
        self._proxy_actor = add_colored_mesh(self.plotter, self._proxy_poly, name="marble-lod",
                                             render=False, reset_camera=False)
        self._proxy_actor.SetPickable(False)
        self._proxy_actor.SetVisibility(False)
        self._apply_clip(self._proxy_actor)
        self._proxy = proxy
        return proxy

    @property
    def proxy_faces(self) -> int | None:
        """Triangles of the proxy drawn while moving, ``None`` while the mesh is drawn."""
        return self._proxy.n_faces if self.lod_shown and self._proxy is not None else None

    @property
    def lod_shown(self) -> bool:
        """The proxy is drawn instead of the mesh."""
        return self._proxy_actor is not None and bool(self._proxy_actor.GetVisibility())

    def lod_index(self) -> np.ndarray | None:
        """While moving: draw the proxy (if the mesh has one) and return the ids of the mesh's
        vertices it keeps; ``None`` when the full mesh is drawn (small mesh, wireframe shown,
        not moving)."""
        if not self._lod_wanted or self.show_wireframe or self.actor is None:
            return None
        proxy = self._ensure_proxy()
        if proxy is None:
            return None
        if not self.lod_shown:
            self.update_proxy_points(proxy.points_of(np.asarray(
                self.poly.points[:self._n_points])))
            self._proxy_actor.SetVisibility(True)
            self.actor.SetVisibility(False)
        return proxy.index

    def _update_culling(self) -> None:
        """Before every render (the trackball's own included): skip the faces turned away from
        the camera when :meth:`may_cull` (VTK's setter changes nothing when the flag stays)."""
        on = self.may_cull()
        for actor in (self.actor, self._proxy_actor):
            if actor is not None:
                actor.GetProperty().SetBackfaceCulling(on)

    def may_cull(self) -> bool:
        """Whether faces turned away from the camera can be skipped: every shown face is on a
        closed surface, embedded in still frames (``closed`` and ``embedded`` of
        :meth:`set_mesh`), nothing clips them open and the camera is outside the mesh's bounds.

        On a software rasteriser this saves about a third of a frame. Still frames change no
        pixel; moving frames of a tessellation that a tool folded may lose the few pixels where
        a fold shows its back (33 of 120,000 on the tangled core of ``fig4-shell-vortex``).
        """
        if self.clip_plane is not None or not len(self._faces):
            return False
        if not (self._all_closed if self._interactive else self._all_embedded):
            return False
        b = self.bounds()
        margin = 0.05 * float(np.linalg.norm(b[1] - b[0]))
        eye = np.asarray(self.plotter.camera.position, dtype=np.float64)
        return bool(np.any(eye < b[0] - margin) or np.any(eye > b[1] + margin))

    def show_full(self) -> None:
        """Draw the full mesh (the mouse stopped); the next :meth:`lod_index` draws the proxy
        again."""
        if self._proxy_actor is not None:
            self._proxy_actor.SetVisibility(False)
        if self.actor is not None:
            self.actor.SetVisibility(True)

    def update_proxy_points(self, points: np.ndarray) -> tuple[float, float]:
        """Move the proxy's vertices to ``points`` (``(K, 3)``); returns the seconds of its
        normals and of the upload."""
        if self._proxy is None or self._proxy_poly is None:
            return 0.0, 0.0
        t0 = time.perf_counter()
        normals = self._proxy.normals(points)
        t1 = time.perf_counter()
        _assign(self._proxy_poly, len(self._proxy.index), self._proxy_copies, points, normals)
        return t1 - t0, time.perf_counter() - t1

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
            for actor in (self.actor, self.wire_actor, self._proxy_actor):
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
        for actor in (self.actor, self.wire_actor, self._proxy_actor):
            if actor is not None:
                self._apply_clip(actor)

    def add_copy_to(self, plotter: Any) -> Any:
        """Add a copy of the mesh, in the viewport's look and clipping, to another plotter
        (screenshots); returns the actor or ``None`` when there is no mesh."""
        if self.poly is None or not self.poly.n_cells:
            return None
        actor = add_colored_mesh(plotter, self.poly.copy())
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
        lines: list[np.ndarray] = []  # polylines, each (K, 3)
        surfaces: list[pv.PolyData] = []
        markers: list[pv.PolyData] = []
        if self.show_gizmos:
            for g in gizmos:
                if g.kind == "line":
                    lines.append(np.array([g.a, g.b], dtype=np.float64))
                elif g.kind == "polyline" and len(g.points) > 1:
                    lines.append(np.asarray(g.points, dtype=np.float64))
                elif g.kind == "circle" and g.radius > 0:
                    lines.append(_circle(g.center, g.normal, g.radius))
                elif g.kind == "sphere" and g.radius > 0:
                    # Three great circles, not a translucent surface (see below).
                    lines.extend(_circle(g.center, normal, g.radius)
                                 for normal in ((1, 0, 0), (0, 1, 0), (0, 0, 1)))
                elif g.kind == "point":
                    markers.append(sphere_at(g.center, 0.025 * scale))
            if surface is not None:
                surfaces.append(surface)
        color = GIZMO_PREVIEW_COLOR if preview else GIZMO_COLOR
        self._drop_actor = self._replace(
            self._drop_actor, [drop[0]] if drop is not None else [], "marble-drop-preview",
            color=drop[1] if drop is not None else "white", smooth_shading=True, **MATERIAL)
        self._gizmo_line_actor = self._replace(
            self._gizmo_line_actor, [_polylines(lines)] if lines else [], "marble-gizmo-lines",
            color=color, line_width=3, lighting=False, overlay=True)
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
            render=False, reset_camera=False, show_scalar_bar=False)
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

    def set_interactive(self, on: bool, *, lod: bool = True) -> None:
        """Interaction in progress (or over): the look stays, lights and background included.

        While on, multisampling (if any) is off, and with ``lod`` a large mesh is drawn through
        its proxy: :meth:`lod_index` shows it at once (a camera move) or the drag controller
        moves it. Off: the full mesh, as it is.
        """
        self._lod_wanted = bool(on and lod)
        if on and lod and self.actor is not None:
            self.lod_index()
        elif not on:
            self.show_full()
        set_scale = getattr(self.plotter, "set_render_scale", None)
        if set_scale is not None:
            set_scale(self.moving_scale if on and lod else 1.0)
        if on == self._interactive:
            return
        self._interactive = on
        self._set_samples(0 if on else self.multi_samples)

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


def _proxy_target(faces: np.ndarray) -> int:
    """Triangles of the proxy of ``faces``: :data:`~.lod.PROXY_FACES`, and at most a quarter of
    the mesh's (a proxy not much smaller would only cost its build)."""
    return max(min(PROXY_FACES, len(faces) // 4), 1)


def _assign(poly: pv.PolyData, n: int, copies: np.ndarray | None, points: np.ndarray,
            normals: np.ndarray | None) -> None:
    """Assign ``points`` (and ``normals``) to the first ``n`` vertices of ``poly`` and to the
    sharp-colour copies that follow them (``copies``: their source vertex ids)."""
    poly.points[:n] = points
    if copies is not None:
        poly.points[n:] = np.take(points, copies, axis=0)
    poly.GetPoints().Modified()
    if normals is not None:
        poly.point_data["Normals"][:n] = normals
        if copies is not None:
            poly.point_data["Normals"][n:] = np.take(normals, copies, axis=0)
        poly.GetPointData().GetNormals().Modified()
    poly.Modified()


#: Segments of a gizmo circle, and the cosines and sines of its closed polyline.
_CIRCLE_SEGMENTS = 96
_CIRCLE = np.exp(2j * np.pi * np.arange(_CIRCLE_SEGMENTS + 1) / _CIRCLE_SEGMENTS)


def _circle(center: Sequence[float], normal: Sequence[float], radius: float) -> np.ndarray:
    """The closed polyline ``(97, 3)`` of the circle around ``center`` facing ``normal``."""
    # Any frame of the plane draws the same circle; plain floats, as numpy's cross product on
    # single vectors costs half a millisecond a call and a drag frame draws several circles.
    nx, ny, nz = (float(c) for c in normal)
    length = math.sqrt(nx * nx + ny * ny + nz * nz) or 1.0
    nx, ny, nz = nx / length, ny / length, nz / length
    ax, ay, az = (1.0, 0.0, 0.0) if abs(nx) <= min(abs(ny), abs(nz)) else \
        (0.0, 1.0, 0.0) if abs(ny) <= abs(nz) else (0.0, 0.0, 1.0)
    ux, uy, uz = ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax
    length = math.sqrt(ux * ux + uy * uy + uz * uz) or 1.0
    u = np.array([ux, uy, uz]) / length
    v = np.array([ny * u[2] - nz * u[1], nz * u[0] - nx * u[2], nx * u[1] - ny * u[0]])
    return (np.asarray(center, dtype=np.float64)
            + radius * (np.outer(_CIRCLE.real, u) + np.outer(_CIRCLE.imag, v)))


def _polylines(parts: Sequence[np.ndarray]) -> pv.PolyData:
    """One polydata of polylines (each ``(K, 3)``), built from arrays: a drag frame rebuilds
    its gizmo, and merging pyvista shapes cost about 10 ms a frame."""
    sizes = np.array([len(p) for p in parts], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    cells = np.empty(int(sizes.sum()) + len(parts), dtype=np.int64)
    heads = starts + np.arange(len(parts))
    cells[heads] = sizes
    mask = np.ones(len(cells), bool)
    mask[heads] = False
    cells[mask] = np.arange(int(sizes.sum()))
    return pv.PolyData(np.concatenate(parts), lines=cells)


@functools.cache
def _unit_sphere(theta: int, phi: int) -> pv.PolyData:
    return pv.Sphere(radius=1.0, theta_resolution=theta, phi_resolution=phi)


def sphere_at(center: Sequence[float], radius: float, theta: int = 12, phi: int = 8
              ) -> pv.PolyData:
    """A sphere (a scaled copy of one unit sphere per resolution: drag frames build them)."""
    unit = _unit_sphere(theta, phi)
    sphere = unit.copy()
    sphere.points = np.asarray(center, dtype=np.float64) + float(radius) * unit.points
    return sphere
