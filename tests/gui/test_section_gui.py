"""The section plane, the pattern editor and sharp colours in the viewport, under Xvfb."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app.gui.section_view import COARSE, EMPTY_RGBA, SHARP, cut_face
from marble_core.render import COLOR_TABLE
from marble_core.section import plane_frame, section_image
from marble_core.session import (
    ObjectStep,
    Pattern,
    Remesh,
    Session,
    SphereShape,
    WeldStep,
)

TIMEOUT = 20000


def striped_session() -> Session:
    """A striped unit sphere, twisted by a weld (the section shows the twisted stripes)."""
    return Session.new(
        [ObjectStep(shape=SphereShape(center=(0, 0, 0), radius=1.0), color="#2f6690",
                    name="ball",
                    pattern=Pattern(kind="stripes", axis=(1, 0, 0), period=0.3,
                                    colors=["#d94f70", "#f4f1de", "#2f6690"])),
         WeldStep(point=(0, 0, 0), direction=(0, 0, 1), twist=1.5)],
        metadata={"title": "Striped"},
        remesh=Remesh(max_edge=0.2),
    )


@pytest.fixture
def striped(make_window):
    return make_window(striped_session())


def clip_planes(actor) -> list[tuple[np.ndarray, np.ndarray]]:
    planes = actor.GetMapper().GetClippingPlanes()
    if planes is None:
        return []
    out = []
    for i in range(planes.GetNumberOfItems()):
        p = planes.GetItemAsObject(i)
        out.append((np.array(p.GetOrigin()), np.array(p.GetNormal())))
    return out


def texture_pixels(section) -> np.ndarray:
    """The RGBA pixels in the section quad's texture, row 0 at the top."""
    from vtkmodules.util.numpy_support import vtk_to_numpy

    image = section.texture.GetInput()
    w, h, _ = image.GetDimensions()
    flat = vtk_to_numpy(image.GetPointData().GetScalars())
    return flat.reshape(h, w, -1)[::-1]


def enable(window, qtbot) -> None:
    with qtbot.waitSignal(window.section.updated, timeout=TIMEOUT):
        window.actions_by_name["section"].trigger()


def test_toggling_the_section_plane_adds_the_widget_quad_and_clipping(striped, qtbot):
    window = striped
    section = window.section
    renderer = window.plotter.renderer
    enable(window, qtbot)
    assert window.actions_by_name["section"].isChecked() and section.enabled
    assert section.widget is not None and section.widget.GetEnabled()
    assert section.quad_actor is not None
    assert renderer.GetActors().IsItemPresent(section.quad_actor)
    assert section.representation.GetDrawPlane() == 0, "the section quad is the plane"
    rep = section.representation
    rep.BuildRepresentation()  # the representation applies its colours over the properties'
    outline = rep.GetOutlineProperty()
    assert np.allclose(outline.GetColor(), (0.42, 0.46, 0.56)) and outline.GetOpacity() < 0.5, \
        "the app's quiet outline, not VTK's white box"
    assert np.allclose(rep.GetNormalProperty().GetColor(), (0.10, 0.55, 0.95))
    (origin, normal), = clip_planes(window.view.actor)
    assert np.allclose(origin, section.origin) and np.allclose(normal, -section.normal)
    image = window.plotter.screenshot(None, return_img=True)
    assert image.std() > 5

    window.actions_by_name["section"].trigger()
    assert not section.enabled and section.quad_actor is None
    assert not section.widget.GetEnabled()
    assert clip_planes(window.view.actor) == []


def test_moving_the_plane_updates_the_exact_section(striped, qtbot):
    window = striped
    section = window.section
    enable(window, qtbot)
    first = section.image.copy()
    origin, normal = np.array([0.1, -0.2, 0.15]), np.array([0.2, 0.5, 1.0])
    with qtbot.waitSignal(section.updated, timeout=TIMEOUT) as blocker:
        section.set_plane(origin, normal)
    assert blocker.args[1] == "sharp"
    req = section.shown
    n = normal / np.linalg.norm(normal)
    assert np.allclose(req.normal, n) and max(req.size) == SHARP
    assert abs(float((req.center - origin) @ n)) < 1e-9, "the image lies in the plane"
    pixels = texture_pixels(section)
    assert pixels.shape == section.image.shape and np.array_equal(pixels, section.image)
    assert pixels.shape != first.shape or not np.array_equal(pixels, first), "pixels change"
    expected = section_image(window.document.session, req.center, req.normal, req.size,
                             req.extent, background=EMPTY_RGBA[:3])
    inside = pixels[..., 3] == 255
    assert np.array_equal(pixels[..., :3][inside], cut_face(expected[inside])), \
        "exactly section_image of the plane, lightened as a cut face"
    assert np.array_equal(pixels[..., :3][~inside], expected[~inside])
    surface = {tuple(c) for c in window.engine.colors.tolist()}
    assert not surface & {tuple(c) for c in pixels[inside][:, :3].tolist()}, \
        "the cut face is distinct from the surface's colours"
    assert 0.1 < inside.mean() < 0.95, "the model is in the picture, with room around it"
    assert len(np.unique(pixels[inside][:, :3], axis=0)) == 3, "the three stripe colours"
    # the quad: on the plane, right = u, up = v of plane_frame
    corners = np.asarray(section.quad.points, dtype=np.float64)
    assert np.allclose((corners - origin) @ n, 0, atol=1e-5)
    _, u, v = plane_frame(n)
    assert (corners[1] - corners[0]) @ u > 0 and abs((corners[1] - corners[0]) @ v) < 1e-5
    assert (corners[3] - corners[0]) @ v > 0
    # the model covers the quad's middle, not its corners
    b = window.view.bounds()
    half = np.array(req.half_sizes)
    assert np.all(half >= 0.99 * np.abs((b - req.center) @ np.stack([u, v]).T).max(axis=0))
    (co, cn), = clip_planes(window.view.actor)
    assert np.allclose(co, origin) and np.allclose(cn, -n), "the mesh is clipped there"


def test_dragging_the_widget_is_coarse_then_sharp(striped, qtbot):
    window = striped
    section = window.section
    enable(window, qtbot)
    rep = section.representation
    rep.SetOrigin(0.0, 0.0, 0.3)
    rep.SetNormal(0.0, 0.0, 1.0)
    with qtbot.waitSignal(section.updated, timeout=TIMEOUT) as blocker:
        section.widget.InvokeEvent("StartInteractionEvent")
        section.widget.InvokeEvent("InteractionEvent")
    assert blocker.args[1] == "coarse" and max(section.image.shape[:2]) == COARSE
    assert window.view._interactive, "interacting while the plane is dragged"
    assert np.allclose(section.origin, (0, 0, 0.3))
    (co, _), = clip_planes(window.view.actor)
    assert np.allclose(co, (0, 0, 0.3))
    with qtbot.waitSignal(section.updated, timeout=TIMEOUT) as blocker:
        section.widget.InvokeEvent("EndInteractionEvent")
    assert blocker.args[1] == "sharp" and max(section.image.shape[:2]) == SHARP
    assert not window.view._interactive


def test_slow_sections_run_in_the_background_and_stale_results_are_dropped(striped, qtbot):
    window = striped
    section = window.section
    enable(window, qtbot)
    section._px_seconds = 1.0  # pretend images are slow: every request goes to the worker
    shown = section.shown.revision
    section.set_plane((0, 0, 0.1), (0, 0, 1))
    assert section.busy and section.shown.revision == shown, "not computed on the GUI thread"
    section.set_plane((0, 0, 0.2), (0, 0, 1))  # waits
    section.set_plane((0, 0, 0.3), (0, 0, 1))  # replaces the waiting one
    last = section._rev
    qtbot.waitUntil(lambda: not section.busy and section.shown.revision == last,
                    timeout=TIMEOUT)
    assert abs(section.shown.center[2] - 0.3) < 1e-9
    # a result computed for an older history is dropped, and the new history recomputed
    section.set_plane((0, 0, -0.1), (0, 0, 1))
    running = section._rev
    window.toggle_step(1, False)  # the weld off: a new document revision
    qtbot.waitUntil(lambda: not section.busy, timeout=TIMEOUT)
    assert section.shown.revision != running
    assert section.shown.history_key == window.document.revision
    expected = section_image(window.document.session, section.shown.center,
                             section.shown.normal, section.shown.size, section.shown.extent,
                             background=EMPTY_RGBA[:3])
    inside = section.image[..., 3] == 255
    expected[inside] = cut_face(expected[inside])
    assert np.array_equal(section.image[..., :3], expected), "the section without the weld"


def test_screenshot_includes_the_section(striped, qtbot, tmp_path: Path):
    window = striped
    enable(window, qtbot)
    out = window.save_screenshot(tmp_path / "shot.png", (320, 240))
    assert out is not None and Image.open(out).size == (320, 240)


def test_viewport_colours_are_sharp_and_copies_follow_their_vertices(striped, drag):
    window = striped
    poly = window.view.poly
    n = window.engine.n_vertices
    assert COLOR_TABLE in poly.field_data, "the viewport draws colour indices"
    assert np.array_equal(poly.point_data["color"][:n], window.engine.colors)
    copies = window.view._copies
    assert copies is not None and len(copies) == poly.n_points - n > 0
    window.set_tool("line")
    drag.drag(60, 20, release=False)
    pts = np.asarray(poly.points, dtype=np.float64)
    assert np.allclose(pts[n:], pts[copies]), "copied vertices move with their originals"
    x, y = drag.center()
    drag.release(x + 60, y + 20)


def test_pattern_editor_recolours_and_undo_restores(striped, qtbot):
    window = striped
    window.select_step(0)
    editor = window.properties.editors["pattern"]
    assert editor.enabled.isChecked() and editor.kind.currentText() == "stripes"
    assert editor.period.value() == pytest.approx(0.3)
    before = window.engine.colors.copy()
    editor.period.setValue(0.55)
    assert window.document.session.steps[0].pattern.period == pytest.approx(0.55)
    after = window.engine.colors.copy()
    assert not np.array_equal(after, before), "a new period re-colours the model"
    shown = np.asarray(window.view.poly.point_data["color"][: len(after)])
    assert np.array_equal(shown, after), "the viewport shows the new colours"
    window.undo_stack.undo()
    assert window.document.session.steps[0].pattern.period == pytest.approx(0.3)
    assert np.array_equal(window.engine.colors, before)
    assert editor.period.value() == pytest.approx(0.3), "the editor follows undo"

    editor.set_color(1, "#000000")
    assert window.document.session.steps[0].pattern.colors[1] == "#000000"
    assert (window.engine.colors == 0).all(axis=1).any()
    editor.add_color("#00ff00")
    editor.kind.setCurrentText("shells")
    pattern = window.document.session.steps[0].pattern
    assert pattern.kind == "shells" and pattern.colors[-1] == "#00ff00"
    assert len(editor.swatches) == 4
    count = window.undo_stack.count()
    editor.remove_color()
    assert len(window.document.session.steps[0].pattern.colors) == 3
    assert window.undo_stack.count() == count + 1, "each discrete change is one undo step"
    for _ in range(4):
        window.undo_stack.undo()
    assert window.document.session.steps[0].pattern == striped_session().steps[0].pattern

    editor.enabled.setChecked(False)
    assert window.document.session.steps[0].pattern is None
    assert (window.engine.colors == (0x2F, 0x66, 0x90)).all(), "the object's own colour"
    window.undo_stack.undo()
    assert window.document.session.steps[0].pattern is not None


def test_pattern_editor_switches_a_pattern_on(window):
    window.select_step(0)
    editor = window.properties.editors["pattern"]
    assert not editor.enabled.isChecked() and not editor.body.isVisibleTo(editor)
    editor.enabled.setChecked(True)
    pattern = window.document.session.steps[0].pattern
    assert pattern is not None and pattern.kind == "stripes"
    assert pattern.colors[0] == "#d94f70", "it starts from the object's colour"
    assert len(np.unique(window.engine.colors, axis=0)) == 2
    editor.period.setValue(0.0)  # clamped by the spin box: never an invalid step
    assert window.document.session.steps[0].pattern.period > 0


def test_section_follows_pattern_edits(striped, qtbot):
    window = striped
    enable(window, qtbot)
    window.select_step(0)
    before = window.section.image.copy()
    with qtbot.waitSignal(window.section.updated, timeout=TIMEOUT):
        window.properties.editors["pattern"].set_color(0, "#00ff00")
    assert not np.array_equal(window.section.image, before)
    inside = window.section.image[..., 3] == 255
    green = tuple(cut_face(np.array([0, 255, 0])).tolist())
    assert (window.section.image[inside][:, :3] == green).all(axis=1).any()
