"""The app's side of issue 16: sessions naming meshes outside their folder ask before they
open, Save As keeps mesh paths loadable, and names from files are shown as plain, escaped text."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from guihelpers import small_session
from PySide6.QtCore import Qt, QTimer
from PySide6.QtWidgets import QMessageBox

from marble_core.session import Session, SessionError, load_session

TET = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
CONTROL = re.compile("[\x00-\x1f\x7f-\x9f]")


@pytest.fixture
def folders(tmp_path: Path) -> dict[str, Path]:
    project, private = tmp_path / "project", tmp_path / "private"
    (project / "meshes").mkdir(parents=True)
    private.mkdir()
    (project / "meshes" / "tet.obj").write_text(TET)
    (private / "secret.obj").write_text(TET)
    return {"project": project, "private": private, "root": tmp_path}


def session_file(path: Path, *mesh_paths: str) -> Path:
    steps = [{"type": "object", "shape": {"kind": "mesh", "path": p}} for p in mesh_paths]
    path.write_text(json.dumps({"format": "marble-session", "version": 1,
                                "remesh": {"max_edge": 0.5}, "steps": steps}))
    return path


def answer_box(window, button_text: str, seen: list) -> None:
    """Click ``button_text`` in the question box once it is shown (from its own event loop)."""

    def click() -> None:
        box = getattr(window, "_message_box", None)
        if not isinstance(box, QMessageBox) or not box.isVisible():
            QTimer.singleShot(20, click)
            return
        seen.append((box.text(), box.textFormat()))
        for button in box.buttons():
            if button.text().replace("&", "") == button_text:
                button.click()
                return
        raise AssertionError(f"no button {button_text!r} in {[b.text() for b in box.buttons()]}")

    QTimer.singleShot(0, click)


def test_outside_meshes_ask_first_and_cancel_opens_nothing(window, folders):
    path = session_file(folders["project"] / "s.marble.json", "meshes/tet.obj",
                        "../private/secret.obj")
    before = window.document.session
    seen: list = []
    answer_box(window, "Cancel", seen)
    assert not window.open_file(path, ask=False)
    assert window.document.session is before and window.document.path is None
    text, fmt = seen[0]
    assert "../private/secret.obj" in text and "meshes/tet.obj" not in text
    assert fmt == Qt.TextFormat.PlainText


def test_open_anyway_opens_the_session(window, folders):
    path = session_file(folders["project"] / "s.marble.json", "../private/secret.obj")
    seen: list = []
    answer_box(window, "Open anyway", seen)
    assert window.open_file(path, ask=False)
    assert window.document.path == path and len(seen) == 1
    assert window.engine.n_vertices == 4 and window.document.session.allow_outside


def test_inside_meshes_open_without_a_question(window, folders, monkeypatch):
    asked: list = []
    monkeypatch.setattr(window, "confirm_outside_meshes", lambda p, o: asked.append(o))
    path = session_file(folders["project"] / "s.marble.json", "meshes/tet.obj")
    assert window.open_file(path, ask=False) and asked == []
    assert not window.document.session.allow_outside
    assert window.open_file(path, ask=False, allow_outside=True)  # marble gui --allow-outside


def test_save_as_rebases_mesh_paths(window, folders, monkeypatch):
    monkeypatch.setattr(window, "confirm_outside_meshes", lambda p, o: True)
    project = folders["project"]
    assert window.open_file(session_file(project / "s.marble.json", "meshes/tet.obj"),
                            ask=False)
    inner = project / "meshes" / "copy.marble.json"
    assert window.save_to(inner)
    assert json.loads(inner.read_text())["steps"][0]["shape"]["path"] == "tet.obj"
    assert load_session(inner).steps[0].shape.path == "tet.obj"  # no flag needed
    aside = folders["root"] / "aside" / "copy.marble.json"
    aside.parent.mkdir()
    assert window.save_to(aside)
    saved = json.loads(aside.read_text())["steps"][0]["shape"]["path"]
    assert saved == "../project/meshes/tet.obj"
    with pytest.raises(SessionError, match="leaves the session's folder"):
        load_session(aside)  # honest: the mesh is not in the new folder
    assert load_session(aside, allow_outside=True).steps[0].shape.path == saved
    assert window.engine.n_vertices == 4


def test_imported_meshes_and_a_new_session_saved_beside_them(window, folders, monkeypatch):
    project = folders["project"]
    window.new_session()
    assert window.import_mesh(project / "meshes" / "tet.obj")
    assert Path(window.document.session.steps[-1].shape.path).is_absolute()
    target = project / "new.marble.json"
    assert window.save_to(target)
    assert load_session(target).steps[0].shape.path == "meshes/tet.obj"
    # An import into the saved session: relative inside its folder, absolute outside it.
    assert window.import_mesh(folders["private"] / "secret.obj")
    steps = window.document.session.steps
    assert steps[-1].shape.path == str(folders["private"] / "secret.obj")
    assert window.document.session.allow_outside and window.engine.n_vertices == 8
    asked: list = []
    monkeypatch.setattr(window, "confirm_outside_meshes",
                        lambda p, o: asked.append(o) or False)
    assert window.save_to(target)
    window.new_session()
    assert not window.open_file(target, ask=False)
    assert asked == [[str(folders["private"] / "secret.obj")]]


def test_titles_and_history_rows_show_names_as_plain_text(make_window):
    hostile = "<b>bold</b>\x1b]0;owned\x07two\nlines\x9b"
    base = small_session()
    step = base.steps[0].model_copy(update={"name": hostile, "label": hostile})
    window = make_window(Session.new([step], metadata={"title": hostile},
                                     remesh=base.remesh))
    title = window.windowTitle()
    assert not CONTROL.search(title) and "<b>bold</b>\\x1b]0;owned\\x07two\\x0alines" in title
    row = window.history.item(0).text()
    assert not CONTROL.search(row) and "\\x0alines" in row
    window.report_error("Cannot open session", hostile)
    assert window._message_box.textFormat() == Qt.TextFormat.PlainText


def test_an_edit_past_the_step_cap_is_refused_and_nothing_is_lost(make_window, monkeypatch):
    import app.gui.main_window as mw
    from app.gui.document import append_step
    from app.gui.gestures import build_step

    window = make_window()
    monkeypatch.setattr(mw, "MAX_STEPS", 2)
    line = build_step("line", (0, 0, 1), (0.4, 0, 0), (0, 0, -1))
    window.push(append_step(window.document.session, line), "add line")
    assert len(window.document.session.steps) == 2
    window.push(append_step(window.document.session, line), "add line")
    assert len(window.document.session.steps) == 2, "a third step would pass the cap"
    assert "at most 2 steps" in window.statusBar().currentMessage()


def test_a_primitive_past_the_scene_budget_is_refused_before_tessellating(make_window):
    from app.gui.document import append_step
    from marble_core.session import ObjectStep, SphereShape

    window = make_window()  # max_edge 0.2: a sphere of radius 400 needs about 50 M faces
    huge = ObjectStep(shape=SphereShape(center=(0, 0, 0), radius=400.0), color="#336699")
    before = window.document.session
    window.push(append_step(before, huge), "add sphere")
    assert window.document.session == before
    assert window.errors and "faces" in window.errors[-1]


def test_a_camera_zoomed_out_past_the_bound_still_saves_a_file_that_opens(make_window,
                                                                          tmp_path):
    from marble_core.session import MAX_VIEW_COORDINATE, load_session

    window = make_window()
    cam = window.plotter.camera
    cam.position = (3 * MAX_VIEW_COORDINATE, 0.0, 0.0)
    cam.focal_point = (0.0, 0.0, 0.0)
    path = tmp_path / "far.marble.json"
    assert window.save_to(path)
    view = load_session(path).view
    assert max(abs(x) for x in view.position) <= MAX_VIEW_COORDINATE
    d = np.subtract(view.position, view.focal_point)
    assert np.allclose(d / np.linalg.norm(d), (1, 0, 0)), "the same line of sight"


def test_opening_a_scene_past_the_budget_changes_nothing(make_window, tmp_path):
    from marble_core.session import ObjectStep, Remesh, Session, SphereShape, dumps_session

    balls = [ObjectStep(shape=SphereShape(center=(3.0 * i, 0, 0), radius=1.0)) for i in range(4)]
    big = Session.new(balls, remesh=Remesh(max_edge=0.0015))  # about 4 x 3.7 M faces
    path = tmp_path / "big.marble.json"
    path.write_text(dumps_session(big))
    window = make_window()
    before = window.document.session
    assert not window.open_file(path, ask=False)
    assert window.document.session == before and window.document.path != path
    assert window.errors and "faces" in window.errors[-1]
