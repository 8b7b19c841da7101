"""A closed window lets go of its VTK objects and of its X resources.

pytest-xvfb stops its Xvfb in an ``atexit`` handler, before the interpreter frees what is left.
A VTK render window still alive then closes its X display on a dead connection, and Xlib's
I/O error handler ends the process with status 1 after every test has passed.
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import weakref
from pathlib import Path

from testhelpers import small_session

ROOT = Path(__file__).resolve().parents[2]


def _closed_window(qtbot, tmp_path: Path) -> weakref.ref:
    """Open, draw, close and delete a window; a weak reference to its plotter."""
    from PySide6.QtCore import QCoreApplication, QEvent, QSettings

    from app.gui.main_window import MainWindow
    from marble_core.evaluate import NumpyBackend

    settings = QSettings(str(tmp_path / "ui.ini"), QSettings.Format.IniFormat)
    window = MainWindow(small_session(), None, recovery_dir=tmp_path / "recovery",
                        settings=settings, backend=NumpyBackend(), auto_remesh=False,
                        multi_samples=0)
    window.ask_save_changes = lambda: "discard"
    window.resize(900, 600)
    window.show()
    qtbot.waitExposed(window)
    window.view.set_interactive(True)
    window.view.render()
    window.view.set_interactive(False)
    window.view.render()
    plotter = weakref.ref(window.plotter)
    window.close()
    window.deleteLater()
    QCoreApplication.sendPostedEvents(None, QEvent.Type.DeferredDelete)
    return plotter


def test_a_closed_window_leaves_no_plotter_behind(qtbot, tmp_path: Path) -> None:
    plotter = _closed_window(qtbot, tmp_path)
    gc.collect()
    assert plotter() is None, "VTK still holds a callable that keeps the closed plotter alive"


CHILD = """
import atexit, gc, tempfile
from pathlib import Path
from pyvirtualdisplay import Display

display = Display(backend="xvfb", size=(1000, 700), color_depth=24)
display.start()
atexit.register(display.stop)  # registered first, so run last: as pytest-xvfb does
from PySide6.QtWidgets import QApplication
from test_teardown import _closed_window

class Bot:
    def waitExposed(self, window):
        for _ in range(50):
            app.processEvents()

app = QApplication([])
plotter = _closed_window(Bot(), Path(tempfile.mkdtemp()))
gc.collect()
print("collected", plotter() is None, flush=True)
"""


def test_the_process_ends_cleanly_when_the_x_server_stops_at_exit() -> None:
    path = os.pathsep.join(str(p) for p in (ROOT, ROOT / "tests", ROOT / "tests" / "gui"))
    env = dict(os.environ, PYTHONPATH=path)
    env.pop("DISPLAY", None)
    done = subprocess.run([sys.executable, "-c", CHILD], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=180)
    assert "collected True" in done.stdout, done.stdout + done.stderr[-2000:]
    assert done.returncode == 0, done.stderr[-2000:]
    assert "XIO" not in done.stderr, done.stderr[-2000:]


def test_a_closed_window_still_held_in_python_frees_its_render_window(window) -> None:
    """Closed but not deleted (the test holds it, as Qt may): the X render window is freed at
    the close, not when the window object is."""
    render_window = window.plotter.GetRenderWindow()
    window.close()
    freed: list[bool] = []
    render_window.AddObserver("DeleteEvent", lambda *_: freed.append(True))
    del render_window
    gc.collect()
    assert freed, "something the closed window keeps still holds its render window"
