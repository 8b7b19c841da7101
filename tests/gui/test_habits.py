"""Sculptors' habits (issue 15 §3): the camera, a layout that stays put, a named palette and
file dialogs that start where the user's files are."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from guihelpers import Drag
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QToolBar, QToolButton

from app.demos import ASSETS, DEMO_SESSION
from app.gui.gestures import TOOLS
from marble_core.session import load_session


def _camera(window) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cam = window.plotter.camera
    return (np.array(cam.position), np.array(cam.focal_point), np.array(cam.up))


def _middle_drag(drag: Drag, dx: float, dy: float, shift: bool = False) -> None:
    x0, y0 = drag.center()
    drag.iren.SetShiftKey(int(shift))
    drag.event("MiddleButtonPressEvent", x0, y0)
    for i in range(1, 4):
        drag.event("MouseMoveEvent", x0 + dx * i / 3, y0 + dy * i / 3)
    drag.event("MiddleButtonReleaseEvent", x0 + dx, y0 + dy)
    drag.iren.SetShiftKey(0)


def test_middle_drag_orbits_and_shift_middle_pans(window, drag):
    window.set_tool("line")  # any tool: the middle button is the camera's
    pos, focal, _ = _camera(window)
    _middle_drag(drag, 80, 30)
    pos1, focal1, _ = _camera(window)
    assert np.allclose(focal1, focal), "an orbit keeps the focal point"
    assert not np.allclose(pos1, pos)
    assert np.linalg.norm(pos1 - focal1) == pytest.approx(np.linalg.norm(pos - focal), rel=1e-6)
    _middle_drag(drag, 60, 0, shift=True)
    pos2, focal2, _ = _camera(window)
    assert not np.allclose(focal2, focal1), "Shift+middle pans"
    assert np.allclose(pos2 - focal2, pos1 - focal1, atol=1e-9), "a pan keeps the direction"
    assert len(window.document.session.steps) == 1, "camera moves add no step"


def test_alt_left_orbits_with_a_tool_chosen(window, drag):
    window.set_tool("vortex")
    pos, focal, _ = _camera(window)
    drag.iren.SetAltKey(1)
    try:
        drag.drag(80, 20)
    finally:
        drag.iren.SetAltKey(0)
    pos1, focal1, _ = _camera(window)
    assert len(window.document.session.steps) == 1, "Alt+drag is no vortex"
    assert np.allclose(focal1, focal) and not np.allclose(pos1, pos)
    drag.drag(80, 20)  # without Alt the tool acts again
    assert len(window.document.session.steps) == 2


def test_the_wheel_zooms_in_fine_steps(window, drag):
    pos, focal, _ = _camera(window)
    x, y = drag.center()
    for _ in range(3):
        drag.event("MouseWheelForwardEvent", x, y)
    pos1, focal1, _ = _camera(window)
    zoom = np.linalg.norm(pos - focal) / np.linalg.norm(pos1 - focal1)
    assert 1.15 < zoom < 1.45, f"three notches zoom {zoom:.2f}x"


@pytest.mark.parametrize(("key", "ctrl", "side", "up"), [
    (Qt.Key.Key_1, False, (0, 0, 1), (0, 1, 0)), (Qt.Key.Key_1, True, (0, 0, -1), (0, 1, 0)),
    (Qt.Key.Key_3, False, (1, 0, 0), (0, 1, 0)), (Qt.Key.Key_3, True, (-1, 0, 0), (0, 1, 0)),
    (Qt.Key.Key_7, False, (0, 1, 0), (0, 0, -1)), (Qt.Key.Key_7, True, (0, -1, 0), (0, 0, 1)),
])
@pytest.mark.parametrize("keypad", [True, False])
def test_numpad_keys_snap_to_the_axis_views(window, qtbot, key, ctrl, side, up, keypad):
    window.activateWindow()  # window shortcuts need the active window (no WM under Xvfb)
    qtbot.waitUntil(window.isActiveWindow, timeout=5000)
    mods = Qt.KeyboardModifier.NoModifier
    if ctrl:
        mods |= Qt.KeyboardModifier.ControlModifier
    if keypad:
        mods |= Qt.KeyboardModifier.KeypadModifier
    qtbot.keyClick(window, key, mods)
    pos, focal, view_up = _camera(window)
    b = window.view.bounds()
    assert np.allclose(focal, (b[0] + b[1]) / 2)
    direction = (pos - focal) / np.linalg.norm(pos - focal)
    assert np.allclose(direction, side, atol=1e-9)
    assert np.allclose(view_up, up, atol=1e-9)


#: Pixels of each positive ball in the corner: +X red, +Y green, +Z blue (the negative balls
#: are paler, the letters white).
_BALL_PIXELS = {
    "+x": lambda r, g, b: (r > 180) & (g < 110) & (b < 120),
    "+y": lambda r, g, b: (g > 150) & (r < 160) & (b < 100),
    "+z": lambda r, g, b: (b > 180) & (r < 110) & (g < 170),
}


def _ball_centres(window) -> dict[str, tuple[float, float]]:
    """Display coordinates (origin bottom left) of the positive balls, found in the pixels."""
    window.plotter.render()
    image = window.plotter.screenshot(None, return_img=True).astype(int)
    h = image.shape[0]
    x0, y0, side = window.axes._viewport_pixels()
    corner = image[h - (y0 + side):h - y0, x0:x0 + side]
    out = {}
    for name, test in _BALL_PIXELS.items():
        rows, cols = np.nonzero(test(corner[..., 0], corner[..., 1], corner[..., 2]))
        if len(rows) > 20:
            out[name] = (x0 + cols.mean(), y0 + side - 1 - rows.mean())
    return out


def test_an_axes_gizmo_sits_in_a_corner_and_turns_with_the_camera(window):
    assert window.axes.enabled
    x0, y0, side = window.axes._viewport_pixels()
    w, h = window.plotter.window_size
    assert x0 + side > 0.9 * w and y0 + side > 0.9 * h, "the top right corner"
    before = _ball_centres(window)
    assert set(before) == {"+x", "+y", "+z"}
    window.plotter.camera.Azimuth(40)  # an orbit about the screen's vertical
    after = _ball_centres(window)
    assert abs(after["+y"][1] - before["+y"][1]) < 3, "Y stays up"
    assert np.hypot(*np.subtract(after["+x"], before["+x"])) > 10, "X turns"


@pytest.mark.parametrize(("ball", "side", "up"), [
    ("+x", (1, 0, 0), (0, 1, 0)), ("+y", (0, 1, 0), (0, 0, -1)), ("+z", (0, 0, 1), (0, 1, 0))])
def test_clicking_an_axis_ball_looks_along_it(window, drag, ball, side, up):
    window.set_tool("vortex")  # a click on the gizmo is no vortex
    window.plotter.camera.Azimuth(20)  # no ball hides behind another
    window.plotter.camera.Elevation(15)
    window.plotter.camera.OrthogonalizeViewUp()
    x, y = _ball_centres(window)[ball]
    drag.press(x, y)
    drag.release(x, y)
    pos, focal, view_up = _camera(window)
    b = window.view.bounds()
    assert np.allclose(focal, (b[0] + b[1]) / 2)
    assert np.allclose((pos - focal) / np.linalg.norm(pos - focal), side, atol=1e-9)
    assert np.allclose(view_up, up, atol=1e-9), "the named view's up, not a rolled one"
    assert len(window.document.session.steps) == 1


def test_a_drag_on_the_axes_gizmo_orbits(window, drag):
    window.set_tool("line")
    x0, y0, side = window.axes._viewport_pixels()
    pos, focal, _ = _camera(window)
    x, y = x0 + 8, y0 + 8  # the square's corner: no ball there
    drag.press(x, y)
    for i in range(1, 6):
        drag.move(x - 12 * i, y + 4 * i)
    drag.release(x - 60, y + 20)
    pos1, focal1, _ = _camera(window)
    assert np.allclose(focal1, focal) and not np.allclose(pos1, pos)
    assert np.linalg.norm(pos1 - focal1) == pytest.approx(np.linalg.norm(pos - focal), rel=1e-6)
    d = (pos1 - focal1) / np.linalg.norm(pos1 - focal1)
    assert np.max(np.abs(d)) < 0.999, "an orbit, not a snap"
    assert len(window.document.session.steps) == 1, "no line drawn"
    assert not window.controller.active


def test_the_view_menu_hides_the_axes_gizmo_and_its_corner_goes_to_the_tool(window, drag):
    action = window.actions_by_name["axes"]
    assert action in window.view_menu.actions()
    assert action.isChecked() and _ball_centres(window)
    action.trigger()
    assert not window.axes.enabled and _ball_centres(window) == {}
    window.set_tool("line")
    x0, y0, side = window.axes._viewport_pixels()
    drag.press(x0 + side / 2, y0 + side / 2)  # where a ball was: now the tool's press
    drag.move(x0 + side / 2 - 40, y0 + side / 2 - 30)
    drag.release(x0 + side / 2 - 40, y0 + side / 2 - 30)
    assert len(window.document.session.steps) == 2, "a line was drawn from the corner"
    action.trigger()
    assert window.axes.enabled and set(_ball_centres(window)) == {"+x", "+y", "+z"}


def test_the_axes_gizmo_under_the_pointer_takes_the_brush_circle_away(window, drag):
    window.set_tool("line")
    cx, cy = drag.center()
    drag.move(cx, cy)  # over the model: the brush circle
    assert window.controller.hovering
    x, y = _ball_centres(window)["+y"]
    drag.move(x, y)
    assert window.axes.hovered == "+y", "the ball under the pointer is lit"
    assert not window.controller.hovering
    drag.move(cx, cy)
    assert window.axes.hovered is None and window.controller.hovering


def test_the_side_dock_keeps_its_width_whatever_it_shows(make_window, qtbot):
    window = make_window(load_session(DEMO_SESSION), DEMO_SESSION)
    window.resize(1400, 900)
    qtbot.wait(50)
    dock = window._side_docks[1]
    widths = set()
    for i in range(len(window.document.session.steps)):
        window._step_selected(i)
        qtbot.wait(10)
        widths.add(dock.width())
    for info in TOOLS:
        window.set_tool(info.kind)
        qtbot.wait(10)
        widths.add(dock.width())
    assert len(widths) == 1, widths
    assert window.properties.width() <= dock.width(), "the form fits the dock (no clipping)"


def test_the_toolbar_does_not_shift_when_the_undo_text_changes(window, drag, qtbot):
    top = window.findChild(QToolBar, "file")
    buttons = [b for b in top.findChildren(QToolButton) if b.defaultAction() is not None]

    def geometry() -> list[tuple[int, int]]:
        return [(b.x(), b.width()) for b in buttons]

    assert all(not b.defaultAction().icon().isNull() for b in buttons)
    assert all(b.toolButtonStyle() == Qt.ToolButtonStyle.ToolButtonIconOnly for b in buttons)
    before = geometry()
    window.set_tool("weld")
    drag.drag(90, 10)
    qtbot.wait(10)
    assert "weld" in window.actions_by_name["undo"].text().lower()
    assert geometry() == before
    assert "weld" in window.actions_by_name["undo"].toolTip().lower(), "the tooltip names it"


def test_the_palette_shows_the_tools_names(window, qtbot):
    tools = window.findChild(QToolBar, "tools")
    window.resize(1200, 800)
    qtbot.waitUntil(lambda: window.width() == 1200, timeout=5000)
    assert tools.toolButtonStyle() == Qt.ToolButtonStyle.ToolButtonTextUnderIcon
    labels = {b.text() for b in tools.findChildren(QToolButton)}
    assert {info.label for info in TOOLS} <= labels
    window.resize(800, 600)  # a narrow window keeps the viewport: icons only, names in tooltips
    qtbot.waitUntil(lambda: window.width() == 800, timeout=5000)
    assert tools.toolButtonStyle() == Qt.ToolButtonStyle.ToolButtonIconOnly
    assert all(info.label in window.tool_actions[info.kind].toolTip() for info in TOOLS)


def test_closing_the_variations_dock_gives_the_history_its_height_back(make_window, qtbot):
    window = make_window(load_session(DEMO_SESSION), DEMO_SESSION)
    window.resize(1400, 900)
    window._step_selected(1)
    qtbot.wait(50)
    history = window._side_docks[0]
    before = history.height()
    window.variations_dock.show()
    qtbot.waitUntil(window.variations_dock.isVisible)
    qtbot.wait(50)
    window.variations_dock.close()
    qtbot.wait(50)
    assert history.height() == before


def test_file_dialogs_start_in_the_sessions_folder_never_in_the_bundled_demos(
        make_window, tmp_path, monkeypatch):
    home = tmp_path / "home"
    (home / "Pictures").mkdir(parents=True)
    monkeypatch.setenv("HOME", str(home))
    demo = make_window(load_session(DEMO_SESSION), DEMO_SESSION)
    assert Path(demo.output_path(".png")) == home / "Pictures" / "fig8-rose.png"
    assert Path(demo.output_path(".obj", pictures=False)).parent == home
    assert not Path(demo._last_dir()).resolve().is_relative_to(ASSETS)
    saved = tmp_path / "work" / "mine.marble.json"
    saved.parent.mkdir()
    assert demo.save_to(saved)
    assert Path(demo.output_path(".png")) == saved.parent / "mine.png"
    assert Path(demo._last_dir()) == saved.parent
    fresh = make_window()  # a new scene, never saved
    assert Path(fresh.output_path(".mp4")).parent == home / "Pictures"
