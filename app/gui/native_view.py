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
        BasePlotter.close(self)
        _qvtk_module.QVTKRenderWindowInteractor.close(self)
        self._Iren = _Closed()
        for key in ("_RenderWindow", "renderer"):
            with contextlib.suppress(AttributeError):
                setattr(self, key, None)
