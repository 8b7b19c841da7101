"""View → Variations: background thumbnails of variants; clicking one is one undoable step."""

from __future__ import annotations

import multiprocessing
import threading

import numpy as np
from guihelpers import small_session
from PySide6.QtCore import Qt
from PySide6.QtGui import QImage, QKeySequence

from app.gui.document import append_step
from app.gui.variations_panel import THUMB_SIZE, VariationsPanel
from marble_core.session import LineStep, Session, WeldStep, dumps_session
from marble_core.variations import make_variations

TIMEOUT = 30000


def line_session() -> Session:
    """The small ball dragged by a line (so the variants perturb a tool)."""
    line = LineStep(point=(0, 0, 0), direction=(1, 0, 0), alpha=0.6, lam=0.3)
    return append_step(small_session(max_edge=0.3), line)


def _array(image: QImage) -> np.ndarray:
    image = image.convertToFormat(QImage.Format.Format_RGB888)
    w, h = image.width(), image.height()
    raw = np.frombuffer(image.constBits(), np.uint8, image.sizeInBytes())
    return raw.reshape(h, image.bytesPerLine())[:, : 3 * w].reshape(h, w, 3)


def _show_panel(window, qtbot) -> VariationsPanel:
    panel = window.variations
    panel._timer.setInterval(0)  # no debounce in tests
    window.actions_by_name["variations"].trigger()
    qtbot.waitUntil(window.variations_dock.isVisible, timeout=5000)
    return panel


def _dumps(sessions: list[Session]) -> list[str]:
    return [dumps_session(s) for s in sessions]


def _worker_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("marble-remesh")]


def test_hidden_panel_renders_nothing(make_window) -> None:
    window = make_window(line_session())
    action = window.actions_by_name["variations"]
    assert action.shortcut() == QKeySequence("Ctrl+Shift+V") and not action.isChecked()
    assert not window.variations_dock.isVisible()
    assert window.variations.request is None and not window.variations.busy


def test_thumbnails_click_applies_one_undoable_step(make_window, qtbot) -> None:
    source = line_session()
    window = make_window(source)
    panel = _show_panel(window, qtbot)
    assert panel.count_box.value() == 6 and panel.thumb_size == THUMB_SIZE == (192, 144)
    qtbot.waitUntil(lambda: panel.request is not None and panel.request.done, timeout=TIMEOUT)

    expected = make_variations(source, 6, panel.seed_box.value(), panel.strength_box.value())
    assert _dumps(panel.variants()) == _dumps(expected)
    thumbs = panel.thumbnails()
    assert len(thumbs) == panel.list.count() == 6
    for image in thumbs:
        assert image is not None and (image.width(), image.height()) == THUMB_SIZE
        a = _array(image).astype(int)
        assert a.std() > 5
        reddish = (a[..., 0] - a[..., 1] > 60).mean()  # the ball is #d94f70
        assert 0.01 < reddish < 0.9
    for i in range(6):
        assert not panel.list.item(i).icon().pixmap(*THUMB_SIZE).isNull()
    assert "6 variants" in panel.status.text()

    # a real click on the third thumbnail
    rect = panel.list.visualItemRect(panel.list.item(2))
    qtbot.mouseClick(panel.list.viewport(), Qt.MouseButton.LeftButton, pos=rect.center())
    assert dumps_session(window.document.session) == dumps_session(expected[2])
    assert window.undo_stack.count() == 1
    assert window.undo_stack.undoText() == "apply variation 3"

    window.undo_stack.undo()
    assert window.document.session == source
    assert dumps_session(window.document.session) == dumps_session(source)
    window.undo_stack.redo()
    assert dumps_session(window.document.session) == dumps_session(expected[2])
    window.undo_stack.undo()
    # the source's variants come back from the cache, without a new render
    qtbot.waitUntil(lambda: panel.request.session is window.document.session
                    and panel.request.done, timeout=TIMEOUT)
    assert _dumps(panel.variants()) == _dumps(expected)

    window.close()  # teardown: the worker thread and its child process are gone
    assert not panel.busy
    assert not [t for t in _worker_threads() if t.is_alive()]
    assert multiprocessing.active_children() == []


def test_stale_thumbnails_are_dropped_when_the_session_changes(make_window, qtbot) -> None:
    window = make_window(line_session())
    panel = _show_panel(window, qtbot)
    panel.count_box.setValue(4)
    qtbot.waitUntil(lambda: panel.request is not None
                    and panel.request.key[2][0] == 4 and len(panel.request.variants) == 4,
                    timeout=TIMEOUT)
    first = panel.request.number
    qtbot.waitUntil(lambda: ("shown", first) in {(w, n) for w, n, _ in panel.log},
                    timeout=TIMEOUT)
    old_variants = panel.variants()

    # commit a change while the first request is still rendering
    changed = append_step(window.document.session,
                          WeldStep(point=(0, 0, 0), direction=(0, 0, 1), twist=1.5))
    window.push(changed, "add weld")
    assert not panel.choose(0)  # the shown variants belong to the old session
    assert window.document.session is changed
    qtbot.waitUntil(lambda: panel.request.number > first and panel.request.done,
                    timeout=TIMEOUT)
    r = panel.request
    assert r.session is window.document.session and r.revision == window.document.revision
    expected = make_variations(changed, 4, panel.seed_box.value(), panel.strength_box.value())
    assert _dumps(panel.variants()) == _dumps(expected) != _dumps(old_variants)
    assert all(image is not None for image in panel.thumbnails())
    after_change = panel.log[[n for _, n, _ in panel.log].index(r.number):]
    assert all(n == r.number for what, n, _ in after_change if what == "shown")

    # a thumbnail of the old request arriving late (as from the worker) is dropped
    before = [_array(image).copy() for image in panel.thumbnails()]
    panel._thumb_arrived.emit(first, 0, np.zeros((144, 192, 3), np.uint8))
    assert panel.log[-1] == ("stale", first, 0)
    assert all(np.array_equal(a, _array(b)) for a, b in zip(before, panel.thumbnails(),
                                                            strict=True))
    assert panel.choose(1)  # current again


def test_new_seed_gives_new_variants(make_window, qtbot) -> None:
    window = make_window(line_session())
    panel = _show_panel(window, qtbot)
    panel.count_box.setValue(2)
    qtbot.waitUntil(lambda: panel.request is not None and panel.request.done
                    and len(panel.variants()) == 2, timeout=TIMEOUT)
    seed = panel.seed_box.value()
    with qtbot.waitSignal(panel.request_done, timeout=TIMEOUT):
        panel.new_seed_button.click()
    assert panel.seed_box.value() != seed
    expected = make_variations(window.document.session, 2, panel.seed_box.value(),
                               panel.strength_box.value())
    assert _dumps(panel.variants()) == _dumps(expected)
