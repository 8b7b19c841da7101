"""The viewport's widget: a pyvista plotter drawn straight into a native window.

pyvistaqt's ``QtInteractor`` renders into a ``QOpenGLWidget``'s framebuffer, which Qt then
composes into the window. With Mesa's software rasteriser that composition costs about 35 ms a
frame at 1400×900 (measured: a 95k-triangle sphere took 113 ms a frame there against 65-84 ms
drawn natively), a third of every drag frame. :class:`NativeInteractor` is the same pyvista
plotter on VTK's own ``QVTKRenderWindowInteractor`` (a ``QWidget`` with a native window that
VTK draws into directly; Qt paints nothing there), so the frame is VTK's alone.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

from pyvista import global_theme
from pyvista.plotting import BasePlotter
from pyvista.plotting.render_window_interactor import RenderWindowInteractor
from vtkmodules.qt import QVTKRenderWindowInteractor as _qvtk_module

__all__ = ["NativeInteractor"]

# OpenGL enums of the scaled frame's blit (VTK's wrappers take them as ints).
_GL_DRAW_FRAMEBUFFER = 0x8CA9
_GL_READ_FRAMEBUFFER = 0x8CA8
_GL_BACK = 0x0405
_GL_COLOR_BUFFER_BIT = 0x4000
# Nearest, not linear: as sharp as the still frame (which has no multisampling either) and,
# in Mesa's software blit, about 5 ms a frame cheaper at 926x788 (linear: 30-33 ms per drag
# frame of the rose against 26 ms, measured in turn).
_GL_NEAREST = 0x2600

if _qvtk_module.QVTKRWIBase != "QWidget":  # pragma: no cover - set by whoever imported VTK's Qt
    raise ImportError("VTK's Qt interactor must be based on QWidget for a native viewport")


@contextlib.contextmanager
def _no_base_plotter_init() -> Iterator[None]:
    """Qt's bindings continue the cooperative ``__init__`` chain past the widget into
    ``BasePlotter.__init__`` (without its arguments): skip that call, the real one follows."""
    init = BasePlotter.__init__
    BasePlotter.__init__ = lambda *args, **kwargs: None  # type: ignore[method-assign]
    try:
        yield
    finally:
        BasePlotter.__init__ = init  # type: ignore[method-assign]


class _Closed:
    """Stands in for the interactor after :meth:`NativeInteractor.close` (Qt may still send
    a leave event)."""

    def __getattr__(self, _name: str) -> Any:
        return lambda *args, **kwargs: None


class NativeInteractor(_qvtk_module.QVTKRenderWindowInteractor, BasePlotter):
    """A pyvista plotter that is a Qt widget with a native window (see the module docstring).

    Parameters
    ----------
    parent : QWidget, optional
    multi_samples : int
        Multisampling of the render window (0: none; the viewport draws without).
    **kwargs
        Passed to :class:`pyvista.BasePlotter`.
    """

    def __init__(self, parent: Any = None, *, multi_samples: int = 0, **kwargs: Any) -> None:
        with _no_base_plotter_init():
            _qvtk_module.QVTKRenderWindowInteractor.__init__(self, parent=parent)
        BasePlotter.__init__(self, **kwargs)
        self.interactor = self
        render_window = self.GetRenderWindow()
        if BasePlotter.render_window.fset is not None:  # pyvista >= 0.50
            self.render_window = render_window
        else:
            self.ren_win = render_window
        render_window.SetMultiSamples(int(multi_samples))
        for renderer in self.renderers:
            renderer.view_isometric()
            render_window.AddRenderer(renderer)
        self.background_color = global_theme.background
        self._off_screen = False
        self.iren = RenderWindowInteractor(self, interactor=render_window.GetInteractor())
        self.iren.interactor.RemoveObservers("MouseMoveEvent")
        self.iren.initialize()
        self.enable_trackball_style()
        self._observers: dict[Any, Any] = {}
        self.iren.add_observer("KeyPressEvent", self.key_press_event)
        self.reset_key_events()
        self._first_time = False  # pyvista: this plotter is set up and renders by itself
        self.render_scale = 1.0
        self._full_viewports: list[tuple[Any, tuple[float, ...]]] | None = None
        self._blit_mode = render_window.GetFrameBlitMode()
        # After every other StartEvent observer (the axes gizmo places its viewport there).
        render_window.AddObserver("StartEvent", self._scale_viewports, -10.0)
        render_window.AddObserver("EndEvent", self._present_scaled, -10.0)

    def set_render_scale(self, scale: float) -> None:
        """Draw the next frames at ``scale`` (0.25 to 1) of the viewport's resolution, scaled up
        to it (nearest pixel: no blur); 1 draws at full resolution.

        While the user drags or orbits, Mesa's software rasteriser spends much of a frame on
        the model's pixels: at 0.75 a moving frame of the rose costs a sixth less here (25
        against 30 ms; most of the rest is the swap to the X server, at full size). Each frame
        is drawn into the lower-left part of VTK's framebuffer (every renderer's viewport
        scaled) and blitted to the window, then the viewports are put back, so picking and
        display coordinates between frames are the full window's.
        """
        scale = min(max(float(scale), 0.25), 1.0)
        if scale == self.render_scale:
            return
        self.render_scale = scale
        rw = self.GetRenderWindow()
        if scale < 1.0:
            rw.SetFrameBlitModeToNoBlit()
            rw.SwapBuffersOff()
        else:
            rw.SetFrameBlitMode(self._blit_mode)
            rw.SwapBuffersOn()

    def screenshot(self, *args: Any, **kwargs: Any) -> Any:  # type: ignore[override]
        """pyvista's screenshot, always of a full-resolution frame (drawn first if the last
        frame was a moving one)."""
        scale = self.render_scale
        if scale < 1.0:
            self.set_render_scale(1.0)
            self.render()
        try:
            return BasePlotter.screenshot(self, *args, **kwargs)
        finally:
            self.set_render_scale(scale)

    def _scale_viewports(self, *_: Any) -> None:
        if self.render_scale >= 1.0 or self._full_viewports is not None:
            return
        s = self.render_scale
        renderers = self.GetRenderWindow().GetRenderers()
        self._full_viewports = []
        for i in range(renderers.GetNumberOfItems()):
            ren = renderers.GetItemAsObject(i)
            vp = tuple(ren.GetViewport())
            self._full_viewports.append((ren, vp))
            ren.SetViewport(vp[0] * s, vp[1] * s, vp[2] * s, vp[3] * s)

    def _present_scaled(self, *_: Any) -> None:
        if self._full_viewports is None:
            return
        for ren, vp in self._full_viewports:
            ren.SetViewport(*vp)
        self._full_viewports = None
        rw = self.GetRenderWindow()
        w, h = rw.GetSize()
        s = self.render_scale
        if s >= 1.0 or w <= 0 or h <= 0:
            return
        rw.MakeCurrent()
        # From the framebuffer the renderers drew into this frame (VTK copies it to its display
        # framebuffer only in Frame(), which would make the window one frame late).
        source = rw.GetRenderFramebuffer()
        source.Bind(_GL_READ_FRAMEBUFFER)
        source.ActivateReadBuffer(0)
        state = rw.GetState()
        state.vtkglBindFramebuffer(_GL_DRAW_FRAMEBUFFER, 0)  # the window's own
        state.vtkglDrawBuffer(_GL_BACK)
        state.vtkglViewport(0, 0, w, h)
        state.vtkglScissor(0, 0, w, h)
        state.vtkglBlitFramebuffer(0, 0, max(round(w * s), 1), max(round(h * s), 1), 0, 0, w, h,
                                   _GL_COLOR_BUFFER_BIT, _GL_NEAREST)
        rw.SwapBuffersOn()
        rw.Frame()  # no blit in this mode: the swap
        rw.SwapBuffersOff()

    def _drop_observers(self) -> None:
        """Remove every observer of the render window, its renderers, interactor and style.

        An observer is a Python callable that VTK holds: one that reaches back to its VTK
        object (this plotter's bound methods, a lambda over the viewport) is a cycle Python's
        collector cannot see, so a closed window's plotter, renderers and meshes would never
        be freed."""
        rw = self.GetRenderWindow()
        iren = rw.GetInteractor()
        style = iren.GetInteractorStyle() if iren is not None else None
        renderers = rw.GetRenderers()
        objects = [rw, iren, style]
        objects += [renderers.GetItemAsObject(i) for i in range(renderers.GetNumberOfItems())]
        for obj in objects:
            if obj is not None:
                obj.RemoveAllObservers()

    def render(self) -> None:  # type: ignore[override]
        """Draw the scene now (nothing after :meth:`close`)."""
        if getattr(self, "_closed", False):
            return
        self._rendered = True
        BasePlotter.render(self)

    def close(self) -> None:  # type: ignore[override]
        """Release the render window and the widget (idempotent)."""
        if getattr(self, "_closed", True):
            return
        self._drop_observers()
        BasePlotter.close(self)
        _qvtk_module.QVTKRenderWindowInteractor.close(self)
        self._Iren = _Closed()
        for key in ("_RenderWindow", "renderer"):
            with contextlib.suppress(AttributeError):
                setattr(self, key, None)
