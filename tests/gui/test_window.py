"""The main window under Xvfb: drags for every tool, undo, editing, files, recovery, export."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from guihelpers import Drag, points_of, small_session
from PySide6.QtCore import QEvent, QPoint, QPointF, Qt
from PySide6.QtGui import QKeySequence, QMouseEvent
from PySide6.QtWidgets import QApplication

from app.gui.document import append_step
from app.gui.gestures import build_step
from app.gui.recovery import RecoveryStore
from marble_core.session import load_session

KINDS = ["sphere", "line", "comb", "shell", "vortex", "wave", "weld", "object"]


def test_window_shows_the_session(window):
    assert window.windowTitle().startswith("Marble — Test")
    assert window.view.poly is not None and window.view.poly.n_cells == window.engine.n_faces
    image = window.plotter.screenshot(None, return_img=True)
    assert image.shape[0] > 100 and image.std() > 5, "the viewport renders the model"
    assert "vertices" in window.mesh_label.text() and "rest" in window.volume_label.text()


@pytest.mark.parametrize("kind", KINDS)
def test_drag_previews_live_and_commits_one_step(window, drag, kind):
    window.set_tool(kind)
    before = points_of(window)
    n = len(window.document.session.steps)
    drag.drag(70, 25, release=False)
    assert window.controller.active and window.controller.step is not None
    if kind == "object":
        assert window.view.gizmo_count() > 0, "a primitive previews as a gizmo"
    else:
        assert not np.allclose(points_of(window), before, atol=1e-6), "the preview deforms"
    assert len(window.document.session.steps) == n, "nothing is committed while dragging"
    x, y = drag.center()
    drag.release(x + 70, y + 25)
    steps = window.document.session.steps
    assert len(steps) == n + 1 and window.undo_stack.count() == 1
    step = steps[-1]
    assert step.type == kind
    view = window.view.view_direction()
    if kind in ("line", "comb", "weld", "wave"):
        assert abs(np.dot(step.direction, view)) < 1e-3, "drag direction is in the view plane"
        assert np.linalg.norm(step.point) == pytest.approx(1.0, abs=0.03), "picked on the model"
    if kind in ("shell", "vortex"):
        assert np.allclose(step.direction, view, atol=1e-3)
    if kind == "sphere":
        assert step.radius > 0.05 and step.color is not None
    window.undo_stack.undo()
    assert len(window.document.session.steps) == n
    window.undo_stack.redo()
    assert window.document.session.steps[-1] == step


@pytest.mark.parametrize("kind", KINDS)
def test_escape_cancels_the_drag(window, drag, qtbot, kind):
    window.set_tool(kind)
    before = points_of(window)
    session = window.document.session
    drag.drag(60, -30, release=False)
    qtbot.keyClick(window.plotter, Qt.Key.Key_Escape)
    assert not window.controller.active
    assert np.allclose(points_of(window), before), "the committed model is back"
    x, y = drag.center()
    drag.release(x + 60, y - 30)
    assert window.document.session == session and window.undo_stack.count() == 0


def test_qt_mouse_events_reach_the_tool(window, qtbot):
    """The same drag through Qt events (press, moves with the button held, release)."""
    window.set_tool("line")
    widget = window.plotter
    c = widget.rect().center()
    qtbot.mousePress(widget, Qt.MouseButton.LeftButton, pos=c)
    for i in range(1, 5):
        p = QPointF(c.x() + 15 * i, c.y() - 5 * i)
        QApplication.sendEvent(widget, QMouseEvent(
            QEvent.Type.MouseMove, p, widget.mapToGlobal(p), Qt.MouseButton.NoButton,
            Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier))
    assert window.controller.active
    qtbot.mouseRelease(widget, Qt.MouseButton.LeftButton, pos=QPoint(c.x() + 60, c.y() - 20))
    assert window.document.session.steps[-1].type == "line"


def test_navigate_mode_moves_the_camera_not_the_model(window, drag):
    window.set_tool("navigate")
    position = np.array(window.plotter.camera.position)
    drag.drag(80, 40)
    assert len(window.document.session.steps) == 1
    assert not np.allclose(window.plotter.camera.position, position)


def test_editing_a_parameter_reevaluates_and_a_slider_drag_is_one_undo_step(make_window):
    session = append_step(small_session(), build_step("vortex", (0, 0, 0), (0.8, 0, 0),
                                                      (0, 0, -1)))
    window = make_window(session)
    window.select_step(1)
    editor = window.properties.editors["alpha"]
    before = points_of(window)
    editor.slider.sliderPressed.emit()
    for pos in (600, 700, 800, 900):
        editor.slider.setValue(pos)
    editor.slider.sliderReleased.emit()
    assert window.undo_stack.count() == 1, "one slider drag, one undo step"
    assert window.document.session.steps[1].alpha == pytest.approx(-3 + 6 * 0.9)
    assert not np.allclose(points_of(window), before)
    window.properties.editors["radius"].spin.setValue(0.3)
    assert window.undo_stack.count() == 2 and window.document.session.steps[1].radius == 0.3
    window.undo_stack.undo()
    window.undo_stack.undo()
    assert np.allclose(points_of(window), before), "undo restores the model exactly"
    # an invalid value is reported, not applied
    window.properties.editors["lambda"].spin.setValue(5.0)
    assert "lambda" in window.properties.message.text() or window.properties.message.text()
    assert window.document.session.steps[1].lam == pytest.approx(0.3)


def test_reorder_disable_delete_from_the_history(make_window, qtbot):
    session = small_session()
    for kind, d in (("line", (0.5, 0, 0)), ("weld", (0, 0.6, 0))):
        session = append_step(session, build_step(kind, (0, 0, 1), d, (0, 0, -1)))
    window = make_window(session)
    full = points_of(window)
    item = window.history.item(1)
    item.setCheckState(Qt.CheckState.Unchecked)
    qtbot.waitUntil(lambda: not window.document.session.steps[1].enabled, timeout=3000)
    disabled = points_of(window)
    assert not np.allclose(disabled, full)
    window.undo_stack.undo()
    assert np.allclose(points_of(window), full)
    model = window.history.model()
    assert model.moveRow(model.index(-1, -1).parent(), 2, model.index(-1, -1).parent(), 1)
    qtbot.waitUntil(lambda: window.document.session.steps[1].type == "weld", timeout=3000)
    assert not np.allclose(points_of(window), full), "tool order matters"
    window.history.setCurrentRow(1)
    qtbot.keyClick(window.history, Qt.Key.Key_Delete)
    assert [s.type for s in window.document.session.steps] == ["object", "line"]
    assert window.undo_stack.count() == 2  # the undone toggle was replaced by the move


def test_save_and_reopen_give_the_same_model(make_window, drag, tmp_path):
    window = make_window()
    Drag(window)
    window.set_tool("vortex")
    Drag(window).drag(60, 0)
    path = tmp_path / "made.marble.json"
    assert window.windowTitle().endswith("[*]") and window.isWindowModified()
    assert window.save_to(path)
    assert not window.isWindowModified() and "made" in window.windowTitle()
    points = window.engine.points.copy()
    other = make_window(load_session(path), path)
    assert other.document.session.steps == window.document.session.steps
    assert np.allclose(other.engine.points, points)
    assert str(path.resolve()) in window.recent_files()


def test_bad_session_and_bad_mesh_show_a_message_and_lose_nothing(window, tmp_path):
    bad = tmp_path / "bad.marble.json"
    bad.write_text('{"format": "marble-session", "version": 1, "steps": [{"type": "line"}]}')
    session = window.document.session
    assert not window.open_file(bad, ask=False)
    assert window.errors and "bad.marble.json" in window.errors[-1]
    mesh = tmp_path / "broken.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")
    assert not window.import_mesh(mesh)
    assert "broken.obj" in window.errors[-1]
    assert window.document.session == session and window.isVisible()


def test_recovery_file_after_a_simulated_crash(make_window, tmp_path, qtbot):
    window = make_window()
    window.set_tool("line")
    Drag(window).drag(50, 10)
    with qtbot.waitSignal(window.autosaved, timeout=5000) as saved:
        pass
    recovery = Path(saved.args[0])
    assert recovery.is_file()
    # simulate a crash: the process that wrote the file is gone
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    meta = recovery.with_name(recovery.name.replace(".marble.json", ".meta.json"))
    data = json.loads(meta.read_text())
    data["pid"] = int(dead)
    meta.write_text(json.dumps(data))
    orphans = RecoveryStore(tmp_path / "recovery").orphans()
    assert [e.path for e in orphans] == [recovery]
    fresh = make_window(small_session())
    assert fresh.recover(orphans[0])
    assert fresh.document.session.steps == window.document.session.steps
    assert fresh.document.dirty and recovery.is_file(), "kept until saved or discarded"
    assert fresh.save_to(tmp_path / "saved.marble.json")
    assert not recovery.exists()


def test_screenshot_has_the_requested_size_and_is_not_blank(window, tmp_path):
    from PIL import Image

    out = window.save_screenshot(tmp_path / "shot.png", (320, 200))
    image = np.asarray(Image.open(out).convert("RGB"), dtype=np.float64)
    assert image.shape == (200, 320, 3)
    assert image.std() > 10 and (np.abs(image - image[0, 0]).sum(axis=2) > 60).mean() > 0.05
    clear = window.save_screenshot(tmp_path / "clear.png", (160, 120), transparent=True)
    rgba = np.asarray(Image.open(clear))
    assert rgba.shape == (120, 160, 4) and (rgba[..., 3] == 0).any() and (rgba[..., 3] > 0).any()


def test_export_mesh_formats(window, tmp_path):
    import pyvista as pv

    for suffix in (".vtp", ".ply", ".stl"):
        out = window.export_mesh(tmp_path / f"model{suffix}")
        assert out is not None and out.stat().st_size > 0
    mesh = pv.read(tmp_path / "model.vtp")
    assert mesh.n_points == window.engine.n_vertices and "rest_position" in mesh.point_data
    assert window.export_mesh(tmp_path / "model.xyz") is None and window.errors


def test_export_dialog_names_one_format_and_remembers_the_last(window, tmp_path, monkeypatch):
    from PySide6.QtWidgets import QFileDialog

    from app.gui.main_window import EXPORT_FILTERS

    asked = []
    answer = {"path": "", "filter": ""}

    def fake(parent, caption, directory, filters, selected=""):
        asked.append((Path(directory).suffix, selected))
        return answer["path"], answer["filter"]

    monkeypatch.setattr(QFileDialog, "getSaveFileName", staticmethod(fake))
    window.export_dialog()  # cancelled
    assert asked[-1] == (".obj", EXPORT_FILTERS[".obj"]), "the name and the filter agree"
    answer.update(path=str(tmp_path / "piece"), filter=EXPORT_FILTERS[".stl"])
    window.export_dialog()  # no suffix typed: the chosen filter's
    assert (tmp_path / "piece.stl").stat().st_size > 0
    window.export_dialog()
    assert asked[-1] == (".stl", EXPORT_FILTERS[".stl"]), "the last format exported"
    answer.update(path=str(tmp_path / "typed.ply"), filter=EXPORT_FILTERS[".stl"])
    window.export_dialog()  # a typed suffix wins over the filter
    assert (tmp_path / "typed.ply").is_file() and not (tmp_path / "typed.ply.stl").exists()
    window.export_dialog()
    assert asked[-1] == (".ply", EXPORT_FILTERS[".ply"])


def test_timeline_and_play(make_window, qtbot):
    session = append_step(small_session(), build_step("weld", (0, 0, 0), (0, 0.8, 0),
                                                      (0, 0, -1)))
    session = append_step(session, build_step("sphere", (1.4, 0, 0), (0.3, 0, 0), (0, 0, -1)))
    window = make_window(session)
    full_cells = window.view.poly.n_cells
    full = window.engine.points.copy()
    window.timeline.setValue(1)
    assert window.view.poly.n_cells < full_cells, "the drop is not there yet"
    window.timeline.setValue(3)
    assert window.view.poly.n_cells == full_cells
    assert window.document.session == session, "the timeline is non-destructive"
    shown = []
    window.frame_rendered.connect(lambda: shown.append(1))
    window.toggle_play()
    assert window.playing
    window._play_tick()
    assert not np.allclose(window.engine.points[: len(full)], full)
    qtbot.waitUntil(lambda: not window.playing, timeout=15000)
    assert np.allclose(window.engine.points, full)


def test_a_remesh_that_finishes_during_play_is_shown_when_play_stops(make_window, qtbot):
    window = make_window(small_session(0.25))
    window.set_tool("line")
    Drag(window).drag(70, 0)
    faces_before = window.engine.n_faces
    window.toggle_play()
    assert window.playing
    with qtbot.waitSignal(window.remesh.jobs.finished, timeout=60000):
        window.remesh.start()
    assert window.remesh.tracker.held is not None, "held while Play runs"
    assert window.engine.n_faces == faces_before
    with qtbot.waitSignal(window.remesh_applied, timeout=5000):
        window.toggle_play()  # stop
    assert not window.playing and window.engine.remeshed
    assert window.view.poly.n_cells == window.engine.n_faces != faces_before


def test_shortcuts_sheet_lists_standard_keys_and_tools(window):
    table = dict(window.shortcut_table())
    assert table["Quit"] == "Ctrl+Q" and table["Undo"] == "Ctrl+Z"
    assert {"Drop", "Line", "Comb", "Shell", "Vortex", "Wave", "Weld"} <= set(table)
    dialog = window.show_shortcuts()
    dialog.close()


def test_ctrl_y_and_ctrl_shift_z_both_redo(window, drag, qtbot):
    window.set_tool("line")
    drag.drag(60, 0)
    step = window.document.session.steps[-1]
    window.activateWindow()  # window shortcuts need the active window (no WM under Xvfb)
    qtbot.waitUntil(window.isActiveWindow, timeout=5000)
    for keys in ("Ctrl+Shift+Z", "Ctrl+Y"):
        window.undo_stack.undo()
        assert window.document.session.steps[-1] != step
        key = QKeySequence(keys)[0]
        qtbot.keyClick(window, key.key(), key.keyboardModifiers())
        assert window.document.session.steps[-1] == step, keys


def test_remesh_results_are_applied_and_stale_ones_dropped(make_window, qtbot):
    window = make_window(small_session(0.25))
    window.set_tool("line")
    Drag(window).drag(70, 0)
    faces_before = window.engine.n_faces
    with qtbot.waitSignal(window.remesh_applied, timeout=60000):
        rev = window.remesh.start()
    assert rev == window.document.revision
    assert window.engine.remeshed and window.engine.n_faces != faces_before
    assert window.view.poly.n_cells == window.engine.n_faces
    # later drags deform the remeshed rest points
    remeshed = window.engine.n_vertices
    window.set_tool("line")
    Drag(window).drag(40, 40, release=False)
    assert window.engine.points.shape == (remeshed, 3)
    window.cancel_drag()
    # a result for an old revision is dropped
    old = window.document.revision
    window.undo_stack.undo()
    res = type("R", (), {"rest": np.zeros((3, 3)), "faces": np.array([[0, 1, 2]]),
                         "owner": np.zeros(3, np.int32)})()
    window.remesh.jobs.gate.request(old)
    with qtbot.waitSignal(window.remesh.jobs.finished, timeout=5000):
        window.remesh.request_job(old, lambda p, c: res)
    assert ("dropped", old) in window.remesh.log
    assert window.engine.n_vertices > 3


def test_a_remesh_shows_its_first_refinement_then_its_result(make_window, qtbot):
    """The first refinement is shown while the remesh runs (f of its rest points, never
    cached: the object still needs its remesh); the job's result then replaces it. A
    refinement of a job no longer wanted is not shown."""
    from marble_core.evaluate import NumpyBackend

    window = make_window(small_session(0.25))
    window.set_tool("vortex")
    Drag(window).drag(70, 30)
    engine = window.engine
    faces_before = engine.n_faces
    seen = []

    def on_refined(rev):
        tools = [t for t, on in zip(engine.tools, engine.enabled, strict=True) if on]
        ref = NumpyBackend().deform(tools, engine.rest, np.zeros(len(engine.rest), np.int32))
        window._update_status(force=True)
        seen.append((rev, engine.n_faces, window.view.poly.n_cells, engine.needs_remesh(),
                     float(np.abs(points_of(window) - ref).max()), engine.faces.copy(),
                     window.mesh_label.text()))

    outcomes = []
    window.remesh.refined_shown.connect(on_refined)
    window.remesh.jobs.finished.connect(outcomes.append)
    with qtbot.waitSignal(window.remesh_applied, timeout=60000):
        rev = window.remesh.start()
    assert 1 <= len(seen) <= 2  # early (after a split round) and after the split phase
    for srev, faces, cells, needs, err, _, label in seen:
        assert label.endswith("· refining"), label
        assert srev == rev and faces != faces_before and cells == faces
        assert needs == [0], "a refinement is not the remesh of this history"
        assert err < 1e-5
    final = outcomes[-1].result
    assert not np.array_equal(seen[-1][5], final.faces), "the clean-up came after them"
    assert engine.needs_remesh() == [], "the result replaced it"
    np.testing.assert_array_equal(engine.rest, final.rest)
    np.testing.assert_array_equal(engine.faces, final.faces)
    window._update_status(force=True)
    assert window.mesh_label.text().endswith("· remeshed")
    shown, shown_count = engine.rest.copy(), len(seen)
    res = type("R", (), {"rest": np.zeros((3, 3)), "faces": np.array([[0, 1, 2]]),
                         "owner": np.zeros(3, np.int32)})()
    window.remesh._show_refined(rev, res)  # its job's outcome was already handled
    window.remesh._show_refined(rev + 7, res)  # never requested
    np.testing.assert_array_equal(engine.rest, shown)
    assert len(seen) == shown_count


def test_ui_stays_responsive_while_the_bunny_remeshes(make_window, qtbot):
    from PySide6.QtCore import QTimer

    from marble_core.session import MeshShape, ObjectStep, Remesh, Session

    bunny = Path(__file__).resolve().parents[1] / "data" / "models" / "bunny-closed.obj"
    session = Session.new([ObjectStep(shape=MeshShape(path=str(bunny)))], remesh=Remesh())
    window = make_window(session)
    lo, hi = window.engine.rest.min(0), window.engine.rest.max(0)
    c = (lo + hi) / 2
    r = float(np.linalg.norm(hi - lo)) / 2
    vortex = build_step("vortex", c, (0.5 * r, 0, 0), (0, 0, -1))
    window.push(append_step(session, vortex.model_copy(update={"alpha": r})), "vortex")
    gaps: list[float] = []
    last = [time.perf_counter()]

    def tick() -> None:
        now = time.perf_counter()
        if window.remesh.jobs.busy:  # the remesh runs in the worker thread meanwhile
            gaps.append(now - last[0])
        last[0] = now

    timer = QTimer(interval=20)
    timer.timeout.connect(tick)
    with qtbot.waitSignal(window.remesh.jobs.started, timeout=20000):
        window.remesh.start()
    QApplication.processEvents()  # the repaint after the edit is not part of remeshing
    last[0] = time.perf_counter()
    timer.start()
    qtbot.waitUntil(lambda: not window.remesh.jobs.busy or len(gaps) > 150, timeout=60000)
    timer.stop()
    if window.remesh.jobs.busy:
        with qtbot.waitSignal(window.remesh.jobs.cancelled, timeout=20000):
            window.remesh.cancel()
    assert len(gaps) > 10, "the remesh ran for a while with the event loop ticking"
    # A worker that held the interpreter lock through a stage of the remesh would stall the
    # ticks for seconds; on a shared 2-core host a single tick is now and then late by 100 ms
    # (measured: 120-132 ms once in a run, with the 99th percentile at 60-70 ms), so the
    # bounds are on the ticks' rate and on a stall a user would see, not on one late tick.
    assert np.median(gaps) < 0.03, f"the event loop ticked every {np.median(gaps) * 1e3:.0f} ms"
    assert max(gaps) < 0.5, f"event loop blocked for {max(gaps) * 1e3:.0f} ms"


def test_the_remesh_bar_says_when_the_remesher_is_compiled_first(make_window, qtbot,
                                                                 monkeypatch):
    import threading

    import app.gui.remesh_controller as rc

    release = threading.Event()
    monkeypatch.setattr(rc, "warm_up", lambda: release.wait(30))
    window = make_window(small_session(0.25))
    assert window.remesh.compiling
    window.set_tool("line")
    Drag(window).drag(70, 0)
    assert window.remesh.start() is not None
    assert window.remesh_bar.isVisibleTo(window) and window.remesh_bar.format() == "compiling…"
    with qtbot.waitSignal(window.remesh_applied, timeout=60000):
        release.set()
    assert not window.remesh.compiling and window.remesh_bar.format() == "remesh %p%"


def test_the_viewport_draws_into_a_native_window_what_render_draws(window, qtbot):
    """VTK draws the viewport straight into a native window (no framebuffer for Qt to
    compose), and what it draws is the model: the rose's colour fills its middle."""
    from PySide6.QtCore import Qt

    plotter = window.plotter
    assert plotter.testAttribute(Qt.WidgetAttribute.WA_PaintOnScreen)
    assert plotter.internalWinId() and plotter.render_window.GetClassName() != \
        "vtkGenericOpenGLRenderWindow"
    plotter.render()
    image = plotter.screenshot(return_img=True)
    h, w = image.shape[:2]
    assert (h, w) == tuple(plotter.render_window.GetSize())[::-1]
    middle = image[h // 3: 2 * h // 3, w // 3: 2 * w // 3].reshape(-1, 3).astype(float)
    # small_session's sphere is #d94f70: red well above green and blue, shaded
    reddish = ((middle[:, 0] > middle[:, 1] + 40) & (middle[:, 0] > middle[:, 2] + 20)).mean()
    assert reddish > 0.5, f"the sphere's colour covers {reddish:.0%} of the middle"


def _window_pixels(window) -> np.ndarray:
    """What the X server shows in the viewport's native window (not VTK's framebuffers)."""
    from PySide6.QtGui import QGuiApplication

    QApplication.processEvents()
    image = QGuiApplication.primaryScreen().grabWindow(window.plotter.winId()).toImage()
    image = image.convertToFormat(image.Format.Format_RGB888)
    w, h = image.width(), image.height()
    rows = np.frombuffer(image.constBits(), np.uint8, count=image.bytesPerLine() * h)
    return rows.reshape(h, image.bytesPerLine())[:, :3 * w].reshape(h, w, 3).astype(int)


def _model_mask(image: np.ndarray) -> np.ndarray:
    # the sphere's red against the pale background
    return (image[..., 0] > image[..., 1] + 40) & (image[..., 0] > image[..., 2] + 20)


def test_moving_frames_are_drawn_at_a_lower_resolution_and_show_this_frame(window):
    """While moving, the viewport draws at ``moving_scale`` of its resolution, scaled up: the
    window shows the same picture (the model where it is, not a corner of it enlarged), of
    the frame just drawn (not the one before), and still frames are at full resolution."""
    plotter, view = window.plotter, window.view
    plotter.render()
    still = _window_pixels(window)
    view.set_interactive(True)
    assert 0.25 <= plotter.render_scale == view.moving_scale < 1.0
    plotter.render()
    moving = _window_pixels(window)
    a, b = _model_mask(still), _model_mask(moving)
    assert a.sum() > 1000
    assert (a & b).sum() / (a | b).sum() > 0.95, "the moving frame shows the still picture"
    plotter.camera.Azimuth(90)  # a frame that differs from the one before
    plotter.camera.Elevation(40)
    plotter.render()
    turned_moving = _model_mask(_window_pixels(window))
    view.set_interactive(False)
    assert plotter.render_scale == 1.0
    plotter.render()
    turned_still = _model_mask(_window_pixels(window))
    overlap = (turned_moving & turned_still).sum() / (turned_moving | turned_still).sum()
    assert overlap > 0.95, "the window shows the frame just drawn"
    assert (turned_still != a).sum() > 500, "the turn changed the picture"


def test_no_windows_or_plotters_leak(make_window):
    windows = [make_window() for _ in range(2)]
    for w in windows:
        w.close()
        assert w.plotter._closed and not w.isVisible()
    alive = [w for w in QApplication.topLevelWidgets()
             if type(w).__name__ == "MainWindow" and w.isVisible()]
    assert alive == []


def test_an_opened_session_is_remeshed_in_the_background(make_window, qtbot):
    session = append_step(small_session(0.25), build_step("line", (0, 0, 0.5), (0.6, 0, 0),
                                                          (0, 0, -1)))
    window = make_window(session, auto_remesh=True)
    faces = window.engine.n_faces
    with qtbot.waitSignal(window.remesh_applied, timeout=60000):
        pass  # no edit: opening is enough
    assert window.engine.remeshed and window.engine.n_faces != faces
    assert window.view.poly.n_cells == window.engine.n_faces


@pytest.mark.parametrize("kind", ["vortex", "weld"])
def test_a_paused_drag_shows_its_remesh_and_release_keeps_it(make_window, qtbot, kind):
    from marble_core.evaluate import NumpyBackend

    window = make_window(auto_remesh=True)
    drag = Drag(window)
    with qtbot.waitSignal(window.remesh_applied, timeout=120_000):
        pass  # the opened model is remeshed first
    window.set_tool(kind)
    committed_rest = window.engine.rest.copy()
    engine = window.engine
    refined = []

    def on_refined(rev):  # the preview's first refinement, shown while its remesh runs
        step = window.controller.step
        tools = [*[t for t, on in zip(engine.tools, engine.enabled, strict=True) if on],
                 step.tool()]
        ref = NumpyBackend().deform(tools, engine.rest, np.zeros(len(engine.rest), np.int32))
        refined.append((rev, len(engine.rest), float(np.abs(points_of(window) - ref).max())))

    window.remesh.refined_shown.connect(on_refined)
    with qtbot.waitSignal(window.preview_remeshed, timeout=120_000):
        drag.drag(70, 25, release=False)  # then the cursor pauses
    assert window.controller.active, "the drag goes on"
    assert 1 <= len(refined) <= 2
    assert all(rev < 0 and err < 1e-5 and n != len(committed_rest) for rev, n, err in refined)
    assert len(engine.rest) != len(committed_rest), "the preview was remeshed"
    # What the viewport shows is f of the new rest mesh with the dragged step appended.
    step = window.controller.step
    tools = [*[t for t, on in zip(engine.tools, engine.enabled, strict=True) if on], step.tool()]
    ref = NumpyBackend().deform(tools, engine.rest, np.zeros(len(engine.rest), np.int32))
    np.testing.assert_allclose(points_of(window), ref, atol=1e-5)
    remeshed = engine.rest.copy()
    x, y = drag.center()
    drag.release(x + 70, y + 25)  # where it paused: the same step
    assert window.document.session.steps[-1] == step
    assert engine.needs_remesh() == [], "the commit shows the preview's remesh, no new job"
    np.testing.assert_array_equal(engine.rest, remeshed)


def _opened(make_window, qtbot, monkeypatch, delay_ms):
    """A window that remeshes on its own (commit delay ``delay_ms``), its opened model
    remeshed and the delay after the opening out."""
    from app.gui.remesh_controller import RemeshController

    monkeypatch.setattr(RemeshController, "COMMIT_DELAY_MS", delay_ms)
    window = make_window(auto_remesh=True)
    with qtbot.waitSignal(window.remesh_applied, timeout=120_000):
        pass
    qtbot.waitUntil(lambda: not window.remesh._commit_timer.isActive(), timeout=delay_ms + 5000)
    return window


def test_a_release_is_remeshed_at_once_not_after_the_commit_delay(make_window, qtbot,
                                                                  monkeypatch):
    """A single change (a drag's release) starts its remesh at once, not once the commit
    delay is out; the delay's end does not start a second job."""
    window = _opened(make_window, qtbot, monkeypatch, 5000)
    window.set_tool("line")
    Drag(window).drag(60, 20)
    rev = window.document.revision
    timer = window.remesh._commit_timer
    assert timer.isActive()
    qtbot.waitUntil(lambda: window.remesh.tracker.ticket.revision == rev, timeout=4000)
    assert timer.isActive(), "requested before the delay was out"
    with qtbot.waitSignal(window.remesh_applied, timeout=60_000) as applied:
        pass
    assert applied.args == [rev]
    qtbot.waitUntil(lambda: not timer.isActive(), timeout=10_000)
    qtbot.wait(50)  # (events the timer's end may have posted)
    assert [r for _, r in window.remesh.log if r == rev] == [rev], "one job"
    assert window.engine.needs_remesh() == []


def test_a_burst_of_changes_is_remeshed_once_it_pauses(make_window, qtbot, monkeypatch):
    """The job started by a burst's first change is cancelled at its second (it would compete
    with the edits' evaluations); the burst's last state is remeshed once the changes pause."""
    import threading

    from app.gui import remesh_controller
    from app.gui.jobs import JobCancelled

    window = _opened(make_window, qtbot, monkeypatch, 1500)
    gate = threading.Event()  # holds the jobs, which still answer a cancel
    real = remesh_controller.remesh_job

    def gated(snapshot, backend=None, refined=None):
        job = real(snapshot, backend, refined)

        def run(progress, cancel):
            while not gate.wait(0.01):
                if cancel():
                    raise JobCancelled()
            return job(progress, cancel)
        return run

    monkeypatch.setattr(remesh_controller, "remesh_job", gated)
    window.set_tool("line")
    drag = Drag(window)
    try:
        drag.drag(60, 20)
        first = window.document.revision
        qtbot.waitUntil(lambda: window.remesh.tracker.ticket.revision == first, timeout=10_000)
        drag.drag(-40, 30)
        last = window.document.revision
        assert last != first
        # Cancelled while the burst's delay runs, not superseded at its end.
        qtbot.waitUntil(lambda: ("cancelled", first) in window.remesh.log, timeout=10_000)
        assert window.remesh._commit_timer.isActive()
        assert window.remesh.tracker.ticket.revision == first, "the next waits for the pause"
    finally:
        gate.set()
    with qtbot.waitSignal(window.remesh_applied, timeout=60_000) as applied:
        pass
    assert applied.args == [last]
    assert [what for what, r in window.remesh.log if r == first] == ["cancelled"]
    assert window.engine.needs_remesh() == []


def test_a_release_while_its_preview_remeshes_waits_for_that_remesh(make_window, qtbot,
                                                                     monkeypatch):
    """Released where the drag paused while the paused state's remesh still runs: the commit
    waits for that remesh (cached for the committed history) instead of starting over."""
    import threading

    from app.gui import remesh_controller

    window = _opened(make_window, qtbot, monkeypatch, 300)
    gate = threading.Event()  # holds the preview's job until the release is handled
    real = remesh_controller.remesh_job

    def gated(snapshot, backend=None, refined=None):
        job = real(snapshot, backend, refined)
        return lambda progress, cancel: gate.wait(30) and job(progress, cancel)

    monkeypatch.setattr(remesh_controller, "remesh_job", gated)
    waited = []
    at_once = window.remesh._start_at_once

    def spy():
        at_once()
        waited.append(window.remesh._after_preview)

    monkeypatch.setattr(window.remesh, "_start_at_once", spy)
    window.set_tool("vortex")
    drag = Drag(window)
    try:
        drag.drag(70, 25, release=False)
        rev = window.remesh.start_preview()  # (the pause; its job waits at the gate)
        assert rev is not None and rev < 0
        x, y = drag.center()
        drag.release(x + 70, y + 25)  # where it paused: the same step
        committed = window.document.revision
        qtbot.waitUntil(lambda: waited == [True], timeout=10_000)
    finally:
        gate.set()
    qtbot.waitUntil(lambda: ("cached", rev) in window.remesh.log, timeout=60_000)
    qtbot.waitUntil(lambda: not window.remesh.jobs.busy, timeout=60_000)
    assert window.engine.needs_remesh() == [], "the preview's remesh is the commit's"
    assert committed not in [r for _, r in window.remesh.log], "no job of its own"
    assert not window.remesh._after_preview


ROSE = Path(__file__).resolve().parents[2] / "assets" / "sessions" / "fig8-rose.marble.json"


@pytest.mark.parametrize("start", ["new", "rose", "rose-lod"])
def test_every_gesture_shows_what_the_saved_session_renders(make_window, tmp_path, start):
    """After each gesture the viewport's vertices are Scene's f of their rest points, on the
    session the app saves, and the volume it displays is the volume `marble info` reports.
    ``rose-lod``: every drag is drawn through the level-of-detail proxy until its release."""
    from app.scene_cmds import scene_info
    from marble_core.evaluate import NumpyBackend
    from marble_core.meshutil import signed_volume
    from marble_core.scene import Scene

    window = make_window(load_session(ROSE) if start != "new" else None)
    if start == "new":
        window.new_session()
        assert window.engine.n_vertices == 0
    lod = start == "rose-lod"
    if lod:
        window.view.lod_faces = 5000
        window._show_engine_mesh()  # the mesh again: its proxy is requested
    drag = Drag(window)
    kinds = (["sphere"] if start == "new" else []) + KINDS + (["sphere"] if lod else [])
    for i, kind in enumerate(kinds):
        window.set_tool(kind)
        if lod:
            assert window.proxies.wait(window.view._mesh_revision) is not None
            drag.drag(80 - 5 * i, 10 + 3 * i, release=False)
            assert window.view.lod_shown, kind
            x, y = drag.center()
            drag.release(x + 80 - 5 * i, y + 10 + 3 * i)
            assert not window.view.lod_shown, kind
            np.testing.assert_allclose(points_of(window)[:window.engine.n_vertices],
                                       window.engine.points, atol=1e-5)
        else:
            drag.drag(80 - 5 * i, 10 + 3 * i)
        path = tmp_path / f"{start}-{i}-{kind}.marble.json"
        assert window.save_to(path)
        scene = Scene.from_session(load_session(path))
        e = window.engine
        births = np.array([o.birth for o in scene.objects], dtype=np.int32)
        ref = NumpyBackend().deform(scene.tools, e.rest, births[e.owner])
        diag = float(np.linalg.norm(np.ptp(ref, axis=0)))
        assert np.abs(e.points - ref).max() <= 1e-9 * diag, kind
        closed = [o.id for o in scene.objects if o.closed]
        faces = e.faces[np.isin(e.owner[e.faces[:, 0]], closed)]
        vol, rest = e.volumes()
        assert vol == pytest.approx(signed_volume(ref, faces), rel=1e-9), kind
        if not e.remeshed:  # the tessellation: what `marble info --no-remesh` evaluates
            info = scene_info(scene, scene.evaluate(NumpyBackend()))
            assert vol == pytest.approx(sum(o["volume"] for o in info["objects"]
                                            if o["volume"] is not None), rel=1e-9), kind
            assert rest == pytest.approx(sum(o["rest_volume"] for o in info["objects"]
                                             if o["volume"] is not None), rel=1e-9), kind
        # the status bar shows that volume; a drop keeps its own volume (no insertion of its
        # own pushes it)
        window._update_status(force=True)
        assert window.volume_label.text().startswith(f"volume {vol:.5g} / rest {rest:.5g}")
        if kind == "sphere":
            drop = scene.objects[-1]
            sel = faces[e.owner[faces[:, 0]] == drop.id]
            assert signed_volume(e.points, sel) == pytest.approx(drop.rest_volume, rel=1e-6)


def test_a_small_window_keeps_the_viewport_and_whole_status_messages(make_window, qtbot):
    from app.gui.remesh_state import remesh_message

    window = make_window(load_session(ROSE))
    window.resize(800, 600)
    qtbot.waitUntil(lambda: window.width() == 800, timeout=5000)
    QApplication.processEvents()
    window._update_status(force=True)
    QApplication.processEvents()
    # The panels take at most their share; the viewport keeps the rest.
    assert all(d.width() <= window.SIDE_SHARE * window.width() + 2 for d in window._side_docks)
    assert window.plotter.width() >= 0.6 * window.width()
    # A long remesh message fits beside the labels that stay (timing and device move to a
    # tooltip), and the status bar lies inside the window.
    res = type("R", (), {"splits": 12345, "collapses": 678, "cores": 1, "tangled": 0})()
    message = remesh_message(1.23, res)
    assert "1 singular core untangled" in message
    window.statusBar().showMessage(message)
    QApplication.processEvents()
    sb = window.statusBar()
    shown = [w for w in (window.mesh_label, window.volume_label, window.eval_label,
                         window.device_label) if w.isVisible()]
    assert window.volume_label in shown
    tip = window.volume_label.toolTip()  # what the narrow bar leaves out is one hover away
    assert "rest" in tip and window.eval_label.text() in tip and "faces" in tip
    assert window.volume_label.text().startswith("volume ") and "%" in window.volume_label.text()
    # The message is drawn left of the permanent labels: it must fit there.
    room = min(w.geometry().left() for w in shown)
    assert sb.fontMetrics().horizontalAdvance(message) + 16 <= room
    assert sb.isVisible() and sb.geometry().bottom() < window.height()
    # Wide again: everything back.
    window.resize(1400, 900)
    qtbot.waitUntil(lambda: window.width() == 1400, timeout=5000)
    QApplication.processEvents()
    assert window.eval_label.isVisible() and window.device_label.isVisible()
    assert window.mesh_label.isVisible() and "vertices" in window.mesh_label.text()


@pytest.mark.parametrize("width", [1000, 1100, 1400])
def test_a_tools_hint_is_shown_whole_and_the_labels_come_back(make_window, qtbot, width):
    """A tool's hint (longer than a remesh report) is never cut off: the optional labels
    (timing, device, mesh size) step aside while it is shown and come back after."""
    window = make_window(load_session(ROSE))
    window.resize(width, 800)
    qtbot.waitUntil(lambda: window.width() == width, timeout=5000)
    # The labels as long as a user's: a remeshed model on an OpenCL device's full name.
    window.engine.backend.device_name = "pthread-AMD EPYC 7B13 64-Core Processor"
    window.engine.remeshed = True
    window._update_status(force=True)
    QApplication.processEvents()
    before = [w.isVisible() for w in (window.eval_label, window.device_label,
                                      window.mesh_label)]
    window.set_tool("vortex")  # shows the vortex's hint in the status bar
    message = window.statusBar().currentMessage()
    assert message.startswith("Vortex")
    QApplication.processEvents()
    sb = window.statusBar()
    shown = [w for w in (window.mesh_label, window.volume_label, window.eval_label,
                         window.device_label) if w.isVisible()]
    assert window.volume_label in shown
    room = min(w.geometry().left() for w in shown)
    assert sb.fontMetrics().horizontalAdvance(message) + 16 <= room, (message, room)
    # A remesh starting meanwhile shows its bar and Cancel: the hint still fits.
    window._remesh_activity(True, 0.19, "remeshing")
    QApplication.processEvents()
    shown = [w for w in (window.mesh_label, window.volume_label, window.eval_label,
                         window.device_label, window.remesh_bar) if w.isVisible()]
    assert window.remesh_bar in shown
    room = min(w.geometry().left() for w in shown)
    assert sb.fontMetrics().horizontalAdvance(message) + 16 <= room, (message, room)
    window._remesh_activity(False, 1.0, "")
    sb.clearMessage()
    QApplication.processEvents()
    assert [w.isVisible() for w in (window.eval_label, window.device_label,
                                    window.mesh_label)] == before


def test_opening_a_session_tessellates_and_reads_every_object_once(make_window, tmp_path,
                                                                    monkeypatch):
    import shutil

    import marble_core.shapes as shapes_module

    shutil.copy(Path(__file__).resolve().parents[1] / "data" / "models" / "spot.obj",
                tmp_path / "spot.obj")
    doc = {"format": "marble-session", "version": 1, "remesh": {"max_edge": 0.1},
           "steps": [{"type": "object", "shape": {"kind": "torus", "center": [0, 0, 0],
                                                   "axis": [0, 0, 1], "major_radius": 1.0,
                                                   "minor_radius": 0.3}},
                     {"type": "object", "shape": {"kind": "mesh", "path": "spot.obj"}},
                     {"type": "sphere", "center": [0.5, 0, 0], "radius": 0.4},
                     {"type": "line", "point": [0, 0, 0], "direction": [1, 0, 0],
                      "alpha": 0.3, "lambda": 0.5}]}
    path = tmp_path / "three.marble.json"
    path.write_text(json.dumps(doc))
    window = make_window()
    tessellated: list[str] = []

    def counting(tessellate):
        def counting_tessellate(self, *args, **kw):
            tessellated.append(self.kind)
            return tessellate(self, *args, **kw)
        return counting_tessellate

    for adapter in shapes_module.KINDS.values():
        monkeypatch.setattr(adapter, "tessellate", counting(adapter.tessellate))
    import marble_core.mesh_io as mesh_io

    files: list[str] = []
    read_mesh = mesh_io.read_mesh
    monkeypatch.setattr(mesh_io, "read_mesh", lambda p: files.append(str(p)) or read_mesh(p))
    assert window.open_file(path, ask=False)
    assert window.engine.n_faces > 0 and len(window.engine.scene.objects) == 3
    assert sorted(tessellated) == ["mesh", "sphere", "torus"], tessellated
    assert len(files) == 1, files


def _box_distance(q: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Exact distance from points ``q`` to the surface of the box ``|x| <= half``."""
    d = np.abs(q) - half
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=1)
    return np.abs(outside + np.minimum(d.max(axis=1), 0.0))


@pytest.mark.parametrize("kind", ["vortex", "shell"])
def test_a_swirl_dragged_on_a_thin_part_is_centred_clear_of_its_far_side(make_window, kind):
    """A plate 0.3 thick seen from above: the swirl's centre is on the ray through the press,
    one radius behind it only where that is clear of the plate's faces."""
    from app.gui.gestures import CENTRE_CLEARANCE
    from marble_core.session import BoxShape, ObjectStep, Remesh, Session

    half = np.array([1.5, 1.5, 0.15])
    session = Session.new([ObjectStep(shape=BoxShape(center=(0, 0, 0), size=list(2 * half)),
                                      color="#5c8fd6", name="plate")],
                          remesh=Remesh(max_edge=0.04))
    window = make_window(session)
    window.plotter.view_xy()
    window.view.render()
    window.set_tool(kind)
    drag = Drag(window)
    view = window.view.view_direction()
    x, y = drag.center()
    press, hit = window.view.pick(x, y)
    assert hit and press[2] == pytest.approx(0.15, abs=1e-3)
    moved = 0
    for dx in (30, 55, 90):
        drag.drag(dx, 0)
        step = window.document.session.steps[-1]
        centre, r = np.asarray(step.point), step.radius
        along = centre - press
        assert np.linalg.norm(np.cross(along, view)) < 1e-4, "on the ray through the press"
        old = _box_distance((press + r * view)[None], half)[0]
        got = _box_distance(centre[None], half)[0]
        if old >= CENTRE_CLEARANCE * r + 0.02:  # beyond the vertex-distance's error
            assert along @ view == pytest.approx(r, abs=1e-5)
        elif old < CENTRE_CLEARANCE * r - 0.02:
            ts = np.linspace(0.25, 2.0, 2001) * r
            best = _box_distance(press[None] + ts[:, None] * view, half).max()
            assert got > old and got >= 0.8 * best, (r, old, got, best)
            moved += 1
        window.undo_stack.undo()
    assert moved, "a drag whose centre one radius behind would lie near the far face"
