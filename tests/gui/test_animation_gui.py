"""File → Export Animation…: the dialog renders the committed session in a child process."""

from __future__ import annotations

import os
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from guihelpers import small_session
from PySide6.QtGui import QKeySequence

from app.gui.animation_dialog import AnimationDialog, AnimationSettings, expected_frames
from app.gui.document import append_step
from marble_core.session import LineStep, Session


def two_step_session() -> Session:
    """The small ball, then a line that visibly drags it."""
    line = LineStep(point=(0, 0, 0), direction=(1, 0, 0), alpha=0.6, lam=0.3)
    return append_step(small_session(max_edge=0.3), line)


@pytest.fixture
def out_dir(tmp_path: Path) -> Path:
    """An empty folder for the films (``tmp_path`` also holds the window's settings)."""
    folder = tmp_path / "films"
    folder.mkdir()
    return folder


def _leftovers(folder: Path) -> list[Path]:
    return sorted(folder.iterdir())


def test_menu_action_opens_the_dialog(make_window) -> None:
    window = make_window(two_step_session())
    action = window.actions_by_name["animation"]
    assert action.shortcut() == QKeySequence("Ctrl+Shift+A")
    assert action in window.menuBar().actions()[0].menu().actions()
    action.trigger()
    dialog = window._animation_dialog
    assert isinstance(dialog, AnimationDialog) and dialog.isVisible()
    assert not dialog.running
    window.animation_dialog()  # a second time: the same dialog
    assert window._animation_dialog is dialog


def test_settings_are_validated_before_rendering(make_window, out_dir: Path) -> None:
    window = make_window(two_step_session())
    dialog = window.animation_dialog()
    dialog.set_settings(AnimationSettings(out_dir / "odd.mp4", (65, 48)))
    assert dialog.preset.currentText() == "Custom" and dialog.width_box.isEnabled()
    assert not dialog.render_button.isEnabled()
    assert "even width and height" in dialog.message.text()
    assert not dialog.start() and not dialog.running
    dialog.format_box.setCurrentIndex(dialog.format_box.findData(".gif"))  # GIF: odd is fine
    assert dialog.path_edit.text().endswith("odd.gif") and dialog.render_button.isEnabled()
    dialog.path_edit.setText(str(out_dir / "missing" / "x.gif"))
    assert "does not exist" in dialog.message.text() and not dialog.render_button.isEnabled()
    dialog.set_settings(AnimationSettings(out_dir / "a.gif", (64, 48), fps=2,
                                          seconds_per_step=0.5, turntable=1.0))
    assert dialog.summary.text().startswith("2 steps × 1 frame + 2 turntable = 4 frames")
    assert expected_frames(window.document.session, 2, 0.5, 1.0) == (2, 1, 2)
    # Frames are remeshed unless the box is cleared (then --no-remesh, the fixed tessellation).
    assert dialog.remesh_box.isChecked() and dialog.settings().remesh
    assert "--no-remesh" not in dialog.settings().argv(out_dir / "s.marble.json")
    dialog.remesh_box.setChecked(False)
    assert "--no-remesh" in dialog.settings().argv(out_dir / "s.marble.json")


def test_dialog_writes_a_tiny_gif_with_the_requested_frames(make_window, qtbot,
                                                            out_dir: Path) -> None:
    window = make_window(two_step_session())
    dialog = window.animation_dialog()
    out = out_dir / "tiny.gif"
    dialog.set_settings(AnimationSettings(out, (64, 48), fps=2, seconds_per_step=0.5))
    assert dialog.preset.currentText() == "Custom"
    seen: list[tuple[int, int]] = []
    dialog.job.progress.connect(lambda done, total: seen.append((done, total)))
    with qtbot.waitSignal(dialog.job.finished, timeout=30000) as blocker:
        dialog.render_button.click()
        assert dialog.running and dialog.cancel_button.isEnabled()
        assert not dialog.render_button.isEnabled()
    path, frames = blocker.args
    assert Path(path) == out and frames == 2  # 2 steps x (2 fps x 0.5 s)
    assert seen[-1] == (2, 2)
    assert dialog.progress.value() == dialog.progress.maximum() == 100
    assert dialog.last_result == ("finished", str(out))
    assert "wrote" in dialog.message.text()
    images = iio.imread(out, index=None)
    assert images.shape[:3] == (2, 48, 64)
    first, second = images[0][..., :3].astype(int), images[1][..., :3].astype(int)
    assert first.std() > 5 and np.abs(first - second).mean() > 0.5  # the line moved the ball
    assert _leftovers(out_dir) == [out]  # no temporary file left beside it
    assert not dialog.running and dialog.render_button.isEnabled()


def test_cancel_stops_within_a_second_and_writes_nothing(make_window, qtbot,
                                                         out_dir: Path) -> None:
    window = make_window(two_step_session())
    dialog = window.animation_dialog()
    out = out_dir / "long.gif"
    dialog.set_settings(AnimationSettings(out, (160, 120), fps=24, seconds_per_step=4.0,
                                          turntable=4.0))  # 288 frames: it is still running
    with qtbot.waitSignal(dialog.job.progress, timeout=30000):
        assert dialog.start()
    assert dialog.job.done_frames < dialog.job.frames == 288
    t0 = time.perf_counter()
    with qtbot.waitSignal(dialog.job.cancelled, timeout=5000):
        dialog.cancel_button.click()
    assert time.perf_counter() - t0 < 1.0
    assert not dialog.running and dialog.last_result == ("cancelled", None)
    assert "nothing was written" in dialog.message.text()
    assert _leftovers(out_dir) == []  # neither the film nor its temporary file


def test_closing_the_window_stops_a_render(make_window, qtbot, out_dir: Path) -> None:
    window = make_window(two_step_session())
    dialog = window.animation_dialog()
    dialog.set_settings(AnimationSettings(out_dir / "film.gif", (160, 120), fps=24,
                                          seconds_per_step=4.0))
    with qtbot.waitSignal(dialog.job.started, timeout=30000):
        dialog.start()
    pid = dialog.job.pid
    assert pid > 0
    window.close()
    assert not dialog.job.running
    with pytest.raises(ProcessLookupError):  # ended and reaped
        os.kill(pid, 0)
    assert _leftovers(out_dir) == []
