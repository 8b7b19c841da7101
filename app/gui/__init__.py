"""Marble's desktop application: a PySide6 main window around a native VTK viewport.

The modules split into a Qt-free core (:mod:`~app.gui.document`, :mod:`~app.gui.engine`,
:mod:`~app.gui.gestures`) that the tests exercise without a window, and the Qt layer on top
(:mod:`~app.gui.main_window` and its panels). Start the application with :func:`run_gui`.
"""

from __future__ import annotations

from typing import Any

__all__ = ["run_gui"]


def run_gui(*args: Any, **kwargs: Any) -> int:
    """Open the main window; see :func:`app.gui.app.run_gui` (imported lazily: Qt is heavy)."""
    from .app import run_gui as _run

    return _run(*args, **kwargs)
