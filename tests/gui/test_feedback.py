"""What the user sees while working (issue 15 §2): the brush circle before a press, gizmos
that show a tool's reach and are drawn on top of the model, the drop itself in its preview, a
wave that moves across the view, and a timeline that hides the gizmos of steps not yet shown."""

from __future__ import annotations

import numpy as np
import pytest
from guihelpers import points_of

from app.gui.document import append_step
from app.gui.gestures import (
    DEFAULTS,
    build_step,
    gizmos_of,
    hover_radius,
    reach,
)
from app.gui.viewport import GIZMO_COLOR, GIZMO_PREVIEW_COLOR
from marble_core.session import Session, ShellStep


def _color_pixels(image: np.ndarray, rgb: tuple[float, float, float], tol: int = 40) -> int:
    target = np.asarray(rgb) * 255
    return int((np.abs(image[..., :3].astype(float) - target).max(axis=-1) < tol).sum())


def _gizmo_points(window) -> np.ndarray:
    actor = window.view._gizmo_line_actor
    assert actor is not None
    return np.asarray(actor.GetMapper().GetInput().GetPoints().GetData())


def test_a_brush_circle_follows_the_cursor_before_the_press(window, drag):
    window.set_tool("line")
    assert window.view.gizmo_count() == 0
    x, y = drag.center()
    drag.move(x, y)  # no button: a hover
    assert window.controller.hovering and window.view.gizmo_count() >= 1
    pts = _gizmo_points(window)
    center = pts.mean(axis=0)
    radius = np.linalg.norm(pts - center, axis=1)
    expected = hover_radius("line", window.tool_settings, window.controller.scene_radius())
    assert radius.max() == pytest.approx(expected, rel=0.02)
    # facing the camera: the circle's plane is normal to the view direction
    assert np.abs((pts - center) @ window.view.view_direction()).max() < 1e-3 * expected
    assert np.linalg.norm(center) == pytest.approx(1.0, abs=0.05), "on the unit sphere"
    assert len(window.document.session.steps) == 1, "hovering adds nothing"
    drag.move(3, 3)  # off the model: the circle goes
    assert not window.controller.hovering and window.view.gizmo_count() == 0
    window.set_tool("navigate")
    drag.move(x, y)
    assert window.view.gizmo_count() == 0, "no brush without a tool"


def test_gizmos_are_drawn_on_top_of_the_model(make_window, qtbot):
    # A shell whose circle lies wholly inside the unit sphere: hidden unless drawn on top.
    shell = ShellStep(shape="spherical", point=[0, 0, 0], direction=[0, 0, 1], radius=0.5,
                      alpha=0.0, lam=0.001)  # reach 1/3: every ring inside the sphere
    window = make_window()
    window.push(append_step(window.document.session, shell), "shell")
    window.select_step(1)
    window.view.render()
    image = window.plotter.screenshot(None, return_img=True)
    assert _color_pixels(image, GIZMO_COLOR) > 200


def test_the_drop_preview_shows_the_drop_in_its_colour(window, drag):
    window.set_tool("sphere")
    drag.drag(60, 0, release=False)
    step = window.controller.step
    actor = window.view._drop_actor
    assert actor is not None and step is not None
    assert np.allclose(actor.GetProperty().GetColor(),
                       np.array([int(step.color[i:i + 2], 16) for i in (1, 3, 5)]) / 255,
                       atol=1e-6)
    b = np.asarray(actor.GetMapper().GetInput().bounds).reshape(3, 2)
    assert np.allclose((b[:, 1] - b[:, 0]) / 2, step.radius, rtol=0.02)
    image = window.plotter.screenshot(None, return_img=True)
    rgb = tuple(int(step.color[i:i + 2], 16) / 255 for i in (1, 3, 5))
    assert _color_pixels(image, rgb, tol=60) > 100, "the drop is drawn"
    window.cancel_drag()
    assert window.view._drop_actor is None


def test_a_wave_moves_the_surface_across_the_view(window, drag):
    before = points_of(window)
    window.set_tool("wave")
    drag.drag(0, 80, release=False)
    moved = points_of(window) - before
    v = window.view.view_direction()
    across = np.linalg.norm(moved - np.outer(moved @ v, v), axis=1)
    assert across.mean() > 0.5 * np.linalg.norm(moved, axis=1).mean() > 0
    window.cancel_drag()


def test_gizmos_show_the_reach_and_stay_by_the_model():
    bounds = np.array([[-1.0, -1, -1], [1, 1, 1]])
    view = np.array([0.0, 0.0, -1.0])
    line = build_step("line", (0, 0, 1), (0.4, 0, 0), view, settings=DEFAULTS)
    g = gizmos_of(line, 1.7, bounds, view)
    ends = np.array([p for x in g if x.kind == "line" for p in (x.a, x.b)])
    assert np.abs(ends).max() <= 1.0 + 0.2 + np.sqrt(3), "finite, across the model"
    r = reach(line.lam, line.decay, cap=1.7)
    beside = [x for x in g if x.kind == "line" and np.allclose(np.cross(np.subtract(x.b, x.a),
                                                                        (1, 0, 0)), 0)]
    offsets = sorted(round(float(np.asarray(x.a)[1] - 0.0), 6) for x in beside
                     if abs(np.asarray(x.a)[1]) > 1e-9)
    assert offsets == pytest.approx([-r, r]), "the band the line reaches, across the view"
    assert reach(0.1) == pytest.approx(1.0)  # 0.1 ** 1 = 10 % of alpha
    vortex = build_step("vortex", (0, 0, 1), (0.3, 0, 0), view, settings=DEFAULTS)
    radii = sorted(x.radius for x in gizmos_of(vortex, 1.7, bounds) if x.kind == "circle")
    assert radii[0] == pytest.approx(vortex.radius)
    assert radii[-1] == pytest.approx(vortex.radius + reach(vortex.lam, cap=1.7))


def test_play_and_scrubbing_hide_gizmos_of_steps_not_yet_applied(make_window):
    window = make_window()
    line = build_step("line", (0, 0, 1), (0.4, 0, 0), (0, 0, -1))
    window.push(append_step(window.document.session, line), "line")
    window.select_step(1)
    assert window.view.gizmo_count() > 0
    window.timeline.setValue(1)  # the model before the line
    assert window.view.gizmo_count() == 0
    window.timeline.setValue(2)
    assert window.view.gizmo_count() > 0
    window.show_upto(1, grow=0.5)  # a Play frame of step 1 (the sphere): the line not yet
    assert window.view.gizmo_count() == 0
    window.show_upto(2, grow=0.5)  # the line growing: its gizmo shows
    assert window.view.gizmo_count() > 0


def test_preview_gizmos_use_the_preview_colour(window, drag):
    window.set_tool("vortex")
    drag.drag(50, 0, release=False)
    color = window.view._gizmo_line_actor.GetProperty().GetColor()
    assert np.allclose(color, GIZMO_PREVIEW_COLOR, atol=1 / 255)
    window.cancel_drag()
    assert isinstance(window.document.session, Session)


def test_an_empty_scene_says_what_to_do_and_shows_a_ground_grid(make_window, drag):
    window = make_window(Session.new([]))
    assert window.view.hint == window.EMPTY_HINT
    assert "D" in window.view.hint and "P" in window.view.hint
    ground = window.view._ground_actor
    assert ground is not None and not ground.GetPickable()
    window.set_tool("sphere")
    type(drag)(window).drag(60, 0)
    assert len(window.document.session.steps) == 1
    assert window.view.hint is None, "the hint goes with the first object"
    grid = np.asarray(window.view._ground_actor.GetMapper().GetInput().points)
    rest = window.engine.rest
    assert grid[:, 1].max() < rest[:, 1].min(), "the grid lies under the model"
    assert np.allclose(window.view.bounds(), [rest.min(axis=0), rest.max(axis=0)], atol=1e-3), \
        "the grid is not part of the model's bounds"
    window.actions_by_name["ground"].trigger()
    assert window.view._ground_actor is None
