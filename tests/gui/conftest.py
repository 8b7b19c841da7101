"""Fixtures of the GUI tests: a real X server (pytest-xvfb), a small session, a main window.

The tests need a display: pytest-xvfb starts Xvfb automatically. Without Xvfb (and without a
``DISPLAY``), Qt would abort the whole run inside ``qapp``; the autouse fixture below fails
these tests with a clear message instead.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from guihelpers import Drag, small_session

from marble_core.session import Session

NO_DISPLAY = (
    "GUI tests need an X server: install Xvfb (Debian: apt-get install xvfb, or run "
    "scripts/setup); pytest-xvfb then starts it automatically"
)


@pytest.fixture(scope="session", autouse=True)
def _require_display() -> None:
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        why = "Xvfb is not installed" if shutil.which("Xvfb") is None else "no DISPLAY"
        pytest.fail(f"{NO_DISPLAY} ({why})", pytrace=False)


@pytest.fixture(autouse=True)
def _recovery_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    folder = tmp_path / "recovery"
    monkeypatch.setenv("MARBLE_RECOVERY_DIR", str(folder))
    return folder


@pytest.fixture
def make_window(qtbot, tmp_path: Path) -> Iterator[Callable[..., object]]:
    """``make_window(session=None, path=None, **kw)``: a shown MainWindow, closed afterwards."""
    from PySide6.QtCore import QSettings

    from app.gui.main_window import MainWindow
    from marble_core.evaluate import NumpyBackend

    windows = []

    def make(session: Session | None = None, path: Path | None = None, **kw: object):
        settings = QSettings(str(tmp_path / f"ui{len(windows)}.ini"), QSettings.Format.IniFormat)
        kw.setdefault("backend", NumpyBackend())
        kw.setdefault("auto_remesh", False)
        kw.setdefault("multi_samples", 0)
        window = MainWindow(session if session is not None else small_session(), path,
                            recovery_dir=tmp_path / "recovery", settings=settings, **kw)
        window.ask_save_changes = lambda: "discard"
        qtbot.addWidget(window)
        window.resize(1000, 700)
        window.show()
        qtbot.waitExposed(window)
        window.view.apply_view(None)
        window.view.render()
        windows.append(window)
        return window

    yield make
    from PySide6.QtCore import QCoreApplication, QEvent

    for window in windows:
        window.ask_save_changes = lambda: "discard"
        window.close()
        assert window.plotter._closed, "the plotter must be closed with its window"
        window.deleteLater()
    # Outside an event loop Qt never runs deferred deletes by itself: a closed window would
    # live on with its connections, and its X render window with it, until after pytest-xvfb
    # has stopped the server (the test_teardown module checks what that does).
    QCoreApplication.sendPostedEvents(None, QEvent.Type.DeferredDelete)
    windows.clear()


@pytest.fixture
def window(make_window):
    """A main window with the small session."""
    return make_window()


@pytest.fixture
def drag(window) -> Drag:
    """Drags on the default window."""
    return Drag(window)
