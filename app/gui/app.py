"""Start the desktop application: ``marble`` (rose demo) and ``marble gui SESSION``."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from app.demos import DEMO_SESSION

__all__ = ["no_display_message", "run_gui"]


def no_display_message() -> str | None:
    """Why the GUI cannot start here (no X11/Wayland display), or ``None``."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        or os.environ.get("QT_QPA_PLATFORM")
    ):
        return ("no display: Marble's window needs X11 or Wayland. Run it on a desktop, or "
                "under a virtual display: xvfb-run -s '-screen 0 1600x1000x24' marble; "
                "without any display, `marble render SESSION -o out.png` renders headless")
    return None


def run_gui(session_path: str | Path | None = None, *, demo: bool = True,
            backend: str = "auto", device: str | None = None,
            allow_outside: bool = False) -> int:
    """Open the main window and run the event loop; returns the exit status.

    Parameters
    ----------
    session_path : path, optional
        A session to open; without one the rose demo is opened (``demo=True``) or an empty one.
    backend, device
        Deformation backend (``auto``: OpenCL when a device works) and OpenCL device selector.
    allow_outside
        Open ``session_path`` without asking even if it names meshes outside its folder.
    """
    problem = no_display_message()
    if problem:
        print(f"marble: {problem}", file=sys.stderr)
        return 1
    from PySide6.QtWidgets import QApplication, QMessageBox

    from app.backends import BackendError, resolve_backend

    from .main_window import MainWindow
    from .recovery import RecoveryStore

    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setApplicationName("Marble")
    app.setOrganizationName("Marble")
    try:
        engine_backend, notice = resolve_backend(backend, device)
    except BackendError as exc:
        from marble_core.evaluate import NumpyBackend

        engine_backend, notice = NumpyBackend(), f"{exc}; using the numpy backend"
    window = MainWindow(backend=engine_backend, backend_notice=notice)
    orphans = RecoveryStore().orphans()
    recovered = False
    if orphans:
        entry = orphans[0]
        name = entry.original.name if entry.original else "an unsaved session"
        answer = QMessageBox.question(
            window, "Recover unsaved work?",
            f"Marble did not close properly. Recover the autosaved copy of {name}?\n"
            "(No discards it.)",
            QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No
            | QMessageBox.StandardButton.Cancel, QMessageBox.StandardButton.Yes)
        if answer == QMessageBox.StandardButton.Yes:
            recovered = window.recover(entry)
        elif answer == QMessageBox.StandardButton.No:
            RecoveryStore.remove(entry)
    if not recovered:
        path = Path(session_path) if session_path is not None else (DEMO_SESSION if demo
                                                                     else None)
        if path is not None:
            window.open_file(path, ask=False, allow_outside=allow_outside)
    window.show()
    return int(app.exec())
