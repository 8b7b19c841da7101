"""Export → Animation…: the ``marble animate`` options, rendered in a child process.

The film is rendered by ``python -m app.cli animate --progress-json`` in a child process
(:class:`AnimationJob`, a job of the app's background lane), never in the GUI process: VTK's
off-screen rendering stays away from the window's on-screen render window and OpenGL context,
and the event loop is never blocked.
The committed session (optionally looking along the viewport's current camera) is written to a
temporary session file first; relative mesh paths are rewritten so they still resolve. The
child reports one JSON object per line (``start``, ``progress``, ``done``), which drives the
dialog's progress bar.

Cancelling sends SIGTERM (the child removes its temporary output and exits at once) and, if it
is still running after :data:`KILL_AFTER_MS`, SIGKILL; any temporary output the child left
behind is removed, and the target file is never touched unless the film was complete (the
command writes to a temporary file and renames it over the target).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from PySide6.QtCore import QObject, Signal
from PySide6.QtGui import QCloseEvent
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDialog,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QFrame,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QProgressBar,
    QPushButton,
    QSpinBox,
    QToolButton,
    QVBoxLayout,
    QWidget,
)

from marble_core.session import Session, View
from marble_core.text import one_line

from .jobs import JobCancelled, JobOutcome
from .qt_jobs import BackgroundJobs

__all__ = [
    "ANIMATION_SIZE_PRESETS",
    "AnimationDialog",
    "AnimationJob",
    "AnimationSettings",
    "KILL_AFTER_MS",
    "expected_frames",
]

#: Size presets of the dialog (the last one, ``None``, is "Custom").
ANIMATION_SIZE_PRESETS: tuple[tuple[str, tuple[int, int] | None], ...] = (
    ("Small 320 × 240", (320, 240)),
    ("VGA 640 × 480", (640, 480)),
    ("HD 1280 × 720", (1280, 720)),
    ("Full HD 1920 × 1080", (1920, 1080)),
    ("Square 720 × 720", (720, 720)),
    ("Custom", None),
)
#: Milliseconds between SIGTERM and SIGKILL when cancelling.
KILL_AFTER_MS = 600
_ROOT = Path(__file__).resolve().parents[2]
_FORMATS = {".mp4": "MP4 video (H.264)", ".gif": "GIF animation"}


@dataclass(frozen=True)
class AnimationSettings:
    """The options of one ``marble animate`` run.

    Attributes
    ----------
    output : Path
        Target ``.mp4`` or ``.gif``.
    size : (int, int)
        Width and height in pixels.
    fps : float
        Frames per second.
    seconds_per_step : float
        Duration of each step.
    turntable : float
        Seconds of the final orbit (0: none).
    easing : str
        ``"smoothstep"`` or ``"linear"``.
    remesh : bool
        Remesh every frame adaptively (as a still render does); else the fixed tessellation,
        which is faster.
    """

    output: Path
    size: tuple[int, int] = (640, 480)
    fps: float = 24.0
    seconds_per_step: float = 1.0
    turntable: float = 0.0
    easing: str = "smoothstep"
    remesh: bool = True

    def problem(self) -> str | None:
        """Why these settings cannot be rendered (one line), or ``None``."""
        out = Path(self.output)
        if not str(self.output).strip() or not out.name:
            return "choose an output file"
        suffix = out.suffix.lower()
        if suffix not in _FORMATS:
            return f"{out.name}: use .mp4 or .gif"
        w, h = self.size
        if suffix == ".mp4" and (w % 2 or h % 2):
            return f"MP4 (H.264) needs an even width and height, got {w} × {h}"
        folder = out.parent if str(out.parent) else Path(".")
        if not folder.is_dir():
            return f"folder {str(folder)!r} does not exist"
        return None

    def argv(self, session_path: Path) -> list[str]:
        """Arguments of ``python -m app.cli`` rendering ``session_path`` with these settings."""
        w, h = self.size
        return ["-m", "app.cli", "animate", str(session_path), "-o", str(self.output),
                "--size", f"{int(w)}x{int(h)}", "--fps", repr(float(self.fps)),
                "--seconds-per-step", repr(float(self.seconds_per_step)),
                "--turntable", repr(float(self.turntable)), "--easing", self.easing,
                "--backend", "numpy", "--progress-json",
                # The temporary session lies in its own folder: its mesh paths (the open
                # session's, which the user opened or imported) always leave it.
                "--allow-outside"] + ([] if self.remesh else ["--no-remesh"])


def expected_frames(session: Session, fps: float, seconds_per_step: float,
                    turntable: float) -> tuple[int, int, int]:
    """``(steps, frames per step, turntable frames)`` of the film of ``session``.

    Every enabled step is one segment of :func:`marble_core.animation.plan_animation`.
    """
    steps = sum(1 for s in session.steps if s.enabled)
    return steps, max(1, round(fps * seconds_per_step)), round(fps * turntable)


def _label(text: str) -> QLabel:
    """A form label of one width, so the group boxes' fields line up."""
    label = QLabel(text)
    label.setMinimumWidth(78)
    return label




class AnimationJob(QObject):
    """One ``marble animate`` child process with progress, cancel and clean-up, run as a job of
    the app's background mechanism (:class:`~app.gui.qt_jobs.BackgroundJobs`).

    Signals
    -------
    started(int)
        The child planned the film: its number of frames.
    progress(int, int)
        Frames done, frames in all.
    finished(str, int)
        The film was written: its path and number of frames.
    failed(str)
        The child failed (its one-line message).
    cancelled()
        :meth:`cancel` stopped it; no output was written.
    """

    started = Signal(int)
    progress = Signal(int, int)
    finished = Signal(str, int)
    failed = Signal(str)
    cancelled = Signal()

    def __init__(self, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.jobs = BackgroundJobs("film", self)
        self.jobs.finished.connect(self._on_finished)
        self.jobs.failed.connect(lambda _rev, message: self._end("failed", message))
        self.jobs.cancelled.connect(lambda _rev: self._end("cancelled"))
        self.settings: AnimationSettings | None = None
        self.frames = 0
        self.done_frames = 0
        self.pid = 0
        self._revision = 0
        self._tmpdir: Path | None = None
        self._running = False

    @property
    def running(self) -> bool:
        """A render is running (its outcome not yet reported)."""
        return self._running

    def start(self, session: Session, settings: AnimationSettings,
              view: View | None = None) -> None:
        """Render ``session`` (with ``view`` as its camera, when given) to ``settings.output``.

        Raises
        ------
        RuntimeError
            A render is already running.
        ValueError
            The settings cannot be rendered (:meth:`AnimationSettings.problem`).
        """
        from marble_core.session import dumps_session, rebase_mesh_paths

        if self.running:
            raise RuntimeError("an animation is already being rendered")
        problem = settings.problem()
        if problem:
            raise ValueError(problem)
        self._tmpdir = Path(tempfile.mkdtemp(prefix="marble-animate-"))
        src = rebase_mesh_paths(session, self._tmpdir)
        if view is not None:
            src = src.model_copy(update={"view": view})
        session_path = self._tmpdir / "animate.marble.json"
        session_path.write_text(dumps_session(src), encoding="utf-8")
        self.settings = settings
        self.frames = self.done_frames = self.pid = 0
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_ROOT), env.get("PYTHONPATH")) if p)
        env["PYTHONUNBUFFERED"] = "1"
        argv = [sys.executable, *settings.argv(session_path)]
        self._revision += 1
        self._running = True
        self.jobs.request(self._revision,
                          lambda _progress, cancel: self._render(argv, env, cancel))

    def cancel(self) -> None:
        """Stop the render: SIGTERM now, SIGKILL after :data:`KILL_AFTER_MS` (no output)."""
        if self.running:
            self.jobs.cancel()

    def shutdown(self) -> None:
        """Cancel and wait (at most a few seconds) for the child to end; idempotent."""
        if not self.running:
            return
        self.jobs.cancel()
        self.jobs.wait_idle(KILL_AFTER_MS / 1000 + 5)
        self._end("cancelled")

    # -- the child process (on the worker thread) ----------------------------------------------

    def _render(self, argv: list[str], env: dict[str, str],
                cancel: Callable[[], bool]) -> dict[str, Any]:
        import selectors
        import subprocess

        try:
            proc = subprocess.Popen(argv, cwd=str(_ROOT), env=env, stdin=subprocess.DEVNULL,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        except OSError as exc:
            raise RuntimeError(f"cannot start {sys.executable} ({exc.strerror or exc})") from None
        self.pid = proc.pid
        assert proc.stdout is not None and proc.stderr is not None
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ, "out")
        sel.register(proc.stderr, selectors.EVENT_READ, "err")
        out, err = b"", b""
        result: dict[str, Any] | None = None
        try:
            while sel.get_map():
                if cancel():
                    _terminate(proc)
                    raise JobCancelled()
                for key, _ in sel.select(timeout=0.05):  # cancel is polled every 50 ms
                    chunk = os.read(key.fd, 1 << 16)
                    if not chunk:
                        sel.unregister(key.fileobj)
                    elif key.data == "err":
                        err = (err + chunk)[-(1 << 16):]  # the end says what went wrong
                    else:
                        *lines, out = (out + chunk).split(b"\n")
                        for line in lines:
                            result = self._handle_line(line) or result
            if out.strip():
                result = self._handle_line(out) or result
            code = proc.wait()
        finally:
            sel.close()
            if proc.poll() is None:
                _terminate(proc)
            proc.stdout.close()
            proc.stderr.close()
        return {"code": code, "result": result, "stderr": err}

    def _handle_line(self, line: bytes) -> dict[str, Any] | None:
        """One line of the child's ``--progress-json`` output; the ``done`` event's object."""
        try:
            event = json.loads(line.decode("utf-8", "replace"))
        except ValueError:
            return None  # not ours (e.g. a library's notice)
        if not isinstance(event, dict):
            return None
        kind = event.get("event")
        if kind == "start":
            self.frames = int(event.get("frames", 0))
            self.pid = int(event.get("pid", self.pid) or self.pid)
            self.started.emit(self.frames)
        elif kind == "progress":
            self.done_frames = int(event.get("frame", 0))
            self.frames = int(event.get("frames", self.frames))
            self.progress.emit(self.done_frames, self.frames)
        elif kind == "done":
            return event
        return None

    # -- outcomes (GUI thread) -----------------------------------------------------------------

    def _on_finished(self, outcome: JobOutcome) -> None:
        res = outcome.result
        if res["code"] == 0 and res["result"] is not None:
            done = res["result"]
            self._end("finished", str(done.get("path", "")),
                      int(done.get("frames", self.done_frames)))
            return
        lines = [x for x in res["stderr"].decode("utf-8", "replace").splitlines() if x.strip()]
        message = lines[-1] if lines else f"the render process exited with code {res['code']}"
        self._end("failed", one_line(message.removeprefix("marble: ")))

    def _end(self, what: str, *args: Any) -> None:
        if not self._running:
            return
        self._running = False
        self._clean_up()
        if what == "finished":
            self.finished.emit(*args)
        elif what == "failed":
            self.failed.emit(*args)
        else:
            self.cancelled.emit()

    def _clean_up(self) -> None:
        """Remove the temporary session and whatever temporary output the child left."""
        from marble_core.fileutil import temporary_glob

        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None
        if self.settings is not None and self.pid:
            out = Path(self.settings.output)
            for leftover in out.parent.glob(temporary_glob(out, self.pid)):
                with contextlib.suppress(OSError):
                    leftover.unlink()


def _terminate(proc: Any) -> None:
    """SIGTERM (the child removes its temporary output and exits), SIGKILL after
    :data:`KILL_AFTER_MS`; the child is reaped."""
    import subprocess

    proc.terminate()
    try:
        proc.wait(KILL_AFTER_MS / 1000)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class AnimationDialog(QDialog):
    """Export → Animation…: output, size, timing; Render runs in the background.

    Parameters
    ----------
    parent : QWidget, optional
    session_provider : callable
        Returns the committed session to render (called when Render is pressed).
    view_provider : callable, optional
        Returns the viewport's camera as a :class:`View` ("Use the current camera").
    default_path : Path, optional
        Initial output file.

    Attributes
    ----------
    job : AnimationJob
        The background render.
    """

    def __init__(
        self,
        parent: QWidget | None = None,
        *,
        session_provider: Any,
        view_provider: Any = None,
        default_path: Path | None = None,
    ) -> None:
        super().__init__(parent)
        self.setWindowTitle("Export Animation")
        self.setObjectName("animationDialog")
        self.session_provider = session_provider
        self.view_provider = view_provider
        self.job = AnimationJob(self)
        self.job.started.connect(self._job_started)
        self.job.progress.connect(self._job_progress)
        self.job.finished.connect(self._job_finished)
        self.job.failed.connect(self._job_failed)
        self.job.cancelled.connect(self._job_cancelled)
        self.last_result: tuple[str, Any] | None = None

        outer = QVBoxLayout(self)
        outer.setSpacing(10)
        outer.setContentsMargins(14, 14, 14, 12)
        header = QLabel("Render the history as a film: every step grows from zero to full "
                        "strength, then an optional turntable orbit of the final model.")
        header.setWordWrap(True)
        header.setObjectName("animationHeader")
        header.setStyleSheet("color: #55525e;")
        outer.addWidget(header)

        # output
        out_box = QGroupBox("Output")
        out_form = QFormLayout(out_box)
        row = QHBoxLayout()
        self.path_edit = QLineEdit(str(default_path or Path.cwd() / "animation.mp4"))
        self.path_edit.setMinimumWidth(300)
        self.browse = QToolButton()
        self.browse.setText("…")
        self.browse.setToolTip("Choose the output file")
        self.browse.clicked.connect(self._browse)
        row.addWidget(self.path_edit, 1)
        row.addWidget(self.browse)
        out_form.addRow(_label("File"), row)
        self.format_box = QComboBox()
        for suffix, name in _FORMATS.items():
            self.format_box.addItem(f"{name} ({suffix})", suffix)
        out_form.addRow(_label("Format"), self.format_box)
        outer.addWidget(out_box)

        # frame
        frame_box = QGroupBox("Frame")
        frame_form = QFormLayout(frame_box)
        self.preset = QComboBox()
        for name, size in ANIMATION_SIZE_PRESETS:
            self.preset.addItem(name, size)
        self.width_box = QSpinBox()
        self.height_box = QSpinBox()
        for box in (self.width_box, self.height_box):
            box.setRange(16, 4096)
            box.setSuffix(" px")
        size_row = QHBoxLayout()
        size_row.addWidget(self.width_box)
        size_row.addWidget(QLabel("×"))
        size_row.addWidget(self.height_box)
        size_row.addStretch(1)
        frame_form.addRow(_label("Size"), self.preset)
        frame_form.addRow("", size_row)
        self.use_camera = QCheckBox("Look along the current camera")
        self.use_camera.setToolTip("Frame the film from the viewport's viewing direction "
                                   "(else the session's saved view)")
        self.use_camera.setChecked(view_provider is not None)
        self.use_camera.setEnabled(view_provider is not None)
        frame_form.addRow("", self.use_camera)
        outer.addWidget(frame_box)

        # timing
        time_box = QGroupBox("Timing")
        time_form = QFormLayout(time_box)
        self.fps_box = QDoubleSpinBox()
        self.fps_box.setRange(1.0, 240.0)
        self.fps_box.setDecimals(1)
        self.fps_box.setValue(24.0)
        self.fps_box.setSuffix(" fps")
        self.step_box = QDoubleSpinBox()
        self.step_box.setRange(0.05, 60.0)
        self.step_box.setDecimals(2)
        self.step_box.setSingleStep(0.25)
        self.step_box.setValue(1.0)
        self.step_box.setSuffix(" s")
        self.turn_box = QDoubleSpinBox()
        self.turn_box.setRange(0.0, 120.0)
        self.turn_box.setDecimals(1)
        self.turn_box.setSingleStep(1.0)
        self.turn_box.setSuffix(" s")
        self.turn_box.setSpecialValueText("none")
        self.easing = QComboBox()
        self.easing.addItems(["smoothstep", "linear"])
        time_form.addRow(_label("Frame rate"), self.fps_box)
        time_form.addRow(_label("Each step"), self.step_box)
        time_form.addRow(_label("Turntable"), self.turn_box)
        time_form.addRow(_label("Easing"), self.easing)
        self.remesh_box = QCheckBox("Remesh every frame")
        self.remesh_box.setToolTip("Resolve each frame's surface as a still render does "
                                   "(slower); unchecked, frames keep the fixed tessellation")
        self.remesh_box.setChecked(True)
        time_form.addRow("", self.remesh_box)
        outer.addWidget(time_box)

        self.summary = QLabel()
        self.summary.setObjectName("animationSummary")
        self.summary.setStyleSheet("color: #3a3846; font-weight: 600;")
        outer.addWidget(self.summary)
        self.message = QLabel()
        self.message.setObjectName("animationMessage")
        self.message.setWordWrap(True)
        outer.addWidget(self.message)

        line = QFrame()
        line.setFrameShape(QFrame.Shape.HLine)
        line.setFrameShadow(QFrame.Shadow.Sunken)
        outer.addWidget(line)
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.progress.setValue(0)
        self.progress.setFormat("%p%")
        self.progress.setTextVisible(True)
        outer.addWidget(self.progress)

        buttons = QHBoxLayout()
        buttons.addStretch(1)
        self.render_button = QPushButton("Render")
        self.render_button.setDefault(True)
        self.render_button.clicked.connect(self.start)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.cancel_button.clicked.connect(self.cancel)
        self.close_button = QPushButton("Close")
        self.close_button.clicked.connect(self.close)
        for b in (self.render_button, self.cancel_button, self.close_button):
            b.setMinimumWidth(88)
            buttons.addWidget(b)
        outer.addLayout(buttons)

        self.preset.currentIndexChanged.connect(self._preset_changed)
        self.format_box.currentIndexChanged.connect(self._format_changed)
        self.path_edit.textChanged.connect(self._path_changed)
        for box in (self.width_box, self.height_box):
            box.valueChanged.connect(self._update_summary)
        for box in (self.fps_box, self.step_box, self.turn_box):
            box.valueChanged.connect(self._update_summary)
        self.preset.setCurrentIndex(1)
        self._preset_changed(1)
        self._path_changed(self.path_edit.text())
        self._set_running(False)
        self.setMinimumWidth(460)

    # -- settings -------------------------------------------------------------------------

    def settings(self) -> AnimationSettings:
        """The options as shown."""
        return AnimationSettings(
            output=Path(self.path_edit.text().strip()).expanduser(),
            size=(int(self.width_box.value()), int(self.height_box.value())),
            fps=float(self.fps_box.value()),
            seconds_per_step=float(self.step_box.value()),
            turntable=float(self.turn_box.value()),
            easing=self.easing.currentText(),
            remesh=self.remesh_box.isChecked(),
        )

    def set_settings(self, s: AnimationSettings) -> None:
        """Show ``s`` (a matching size preset, else Custom)."""
        self.path_edit.setText(str(s.output))
        index = next((i for i, (_, size) in enumerate(ANIMATION_SIZE_PRESETS)
                      if size == tuple(s.size)), len(ANIMATION_SIZE_PRESETS) - 1)
        self.preset.setCurrentIndex(index)
        self.width_box.setValue(int(s.size[0]))
        self.height_box.setValue(int(s.size[1]))
        self.fps_box.setValue(float(s.fps))
        self.step_box.setValue(float(s.seconds_per_step))
        self.turn_box.setValue(float(s.turntable))
        self.easing.setCurrentText(s.easing)
        self.remesh_box.setChecked(bool(s.remesh))
        self._update_summary()

    def _preset_changed(self, index: int) -> None:
        size = self.preset.itemData(index)
        custom = size is None
        if not custom:
            self.width_box.setValue(size[0])
            self.height_box.setValue(size[1])
        self.width_box.setEnabled(custom)
        self.height_box.setEnabled(custom)
        self._update_summary()

    def _format_changed(self, index: int) -> None:
        suffix = self.format_box.itemData(index)
        p = Path(self.path_edit.text().strip() or "animation")
        if p.suffix.lower() != suffix:
            base = p.with_suffix("") if p.suffix.lower() in _FORMATS else p
            self.path_edit.setText(str(base) + suffix)

    def _path_changed(self, text: str) -> None:
        suffix = Path(text.strip()).suffix.lower()
        index = self.format_box.findData(suffix)
        if index >= 0 and index != self.format_box.currentIndex():
            self.format_box.blockSignals(True)
            self.format_box.setCurrentIndex(index)
            self.format_box.blockSignals(False)
        self._update_summary()

    def _browse(self) -> None:
        current = Path(self.path_edit.text().strip() or "animation.mp4")
        filters = ";;".join(f"{name} (*{suffix})" for suffix, name in _FORMATS.items())
        chosen_filter = next((f"{n} (*{s})" for s, n in _FORMATS.items()
                              if s == current.suffix.lower()), "")
        path, chosen = QFileDialog.getSaveFileName(self, "Save animation", str(current),
                                                   filters, chosen_filter)
        if not path:
            return
        if Path(path).suffix.lower() not in _FORMATS:
            path += next((s for s, n in _FORMATS.items() if chosen.startswith(n)), ".mp4")
        self.path_edit.setText(path)

    def _update_summary(self) -> None:
        s = self.settings()
        try:
            session = self.session_provider()
        except Exception:  # noqa: BLE001 - a provider of a closing window
            session = None
        if session is not None:
            steps, per_step, turn = expected_frames(session, s.fps, s.seconds_per_step,
                                                    s.turntable)
            total = steps * per_step + turn
            text = (f"{steps} step{'s' * (steps != 1)} × {per_step} frame"
                    f"{'s' * (per_step != 1)}" + (f" + {turn} turntable" if turn else "")
                    + f" = {total} frames · {total / s.fps:.1f} s · "
                    f"{s.size[0]} × {s.size[1]}")
            self.summary.setText(text)
        problem = s.problem()
        if problem and not self.job.running:
            self._show_message(problem, error=True)
        elif not self.job.running and self.message.property("kind") == "error":
            self._show_message("")
        if not self.job.running:
            self.render_button.setEnabled(problem is None)

    def _show_message(self, text: str, *, error: bool = False, success: bool = False) -> None:
        self.message.setText(text)
        self.message.setProperty("kind", "error" if error else "info")
        color = "#b3261e" if error else "#2f6b3a" if success else "#55525e"
        self.message.setStyleSheet(f"color: {color};")

    # -- running --------------------------------------------------------------------------

    @property
    def running(self) -> bool:
        """A render is in progress."""
        return self.job.running

    def start(self) -> bool:
        """Render the committed session with the shown options (in the background)."""
        if self.job.running:
            return False
        settings = self.settings()
        problem = settings.problem()
        if problem:
            self._show_message(problem, error=True)
            return False
        session = self.session_provider()
        if not any(s.enabled for s in session.steps):
            self._show_message("nothing to animate: the history has no enabled steps",
                               error=True)
            return False
        view = None
        if self.use_camera.isChecked() and self.view_provider is not None:
            view = self.view_provider()
        self.last_result = None
        self.progress.setRange(0, 0)  # busy until the child has planned the film
        self.progress.setValue(0)
        self._show_message(f"starting… (writing {settings.output.name})")
        try:
            self.job.start(session, settings, view)
        except (OSError, ValueError, RuntimeError) as exc:
            self.progress.setRange(0, 100)
            self._show_message(one_line(str(exc)), error=True)
            return False
        self._set_running(self.job.running)  # False if the process failed to start
        return self.job.running

    def cancel(self) -> None:
        """Cancel the render in progress (no output file is written)."""
        if self.job.running:
            self._show_message("cancelling…")
            self.job.cancel()

    def shutdown(self) -> None:
        """Stop any render and wait for its process (the window is closing)."""
        self.job.shutdown()

    def _set_running(self, running: bool) -> None:
        for w in (self.path_edit, self.browse, self.format_box, self.preset, self.fps_box,
                  self.step_box, self.turn_box, self.easing, self.use_camera, self.remesh_box):
            w.setEnabled(not running)
        custom = self.preset.itemData(self.preset.currentIndex()) is None
        self.width_box.setEnabled(custom and not running)
        self.height_box.setEnabled(custom and not running)
        self.use_camera.setEnabled(not running and self.view_provider is not None)
        self.render_button.setEnabled(not running)
        self.cancel_button.setEnabled(running)
        if not running:
            self._update_summary()

    def _job_started(self, frames: int) -> None:
        self.progress.setRange(0, max(frames, 1))
        self.progress.setValue(0)
        self.progress.setFormat(f"%p%  ·  frame %v of {frames}")
        self._show_message(f"rendering {frames} frames…")

    def _job_progress(self, done: int, total: int) -> None:
        self.progress.setRange(0, max(total, 1))
        self.progress.setValue(done)

    def _job_finished(self, path: str, frames: int) -> None:
        self.progress.setRange(0, 100)
        self.progress.setValue(100)
        self.progress.setFormat("%p%  ·  done")
        self.last_result = ("finished", path)
        self._set_running(False)
        self._show_message(f"wrote {path} ({frames} frames)", success=True)

    def _job_failed(self, message: str) -> None:
        self.progress.setRange(0, 100)
        self.progress.setValue(0)
        self.progress.setFormat("%p%")
        self.last_result = ("failed", message)
        self._set_running(False)
        self._show_message(f"failed: {message}", error=True)

    def _job_cancelled(self) -> None:
        self.progress.setRange(0, 100)
        self.progress.setValue(0)
        self.progress.setFormat("%p%")
        self.last_result = ("cancelled", None)
        self._set_running(False)
        self._show_message("cancelled: nothing was written")

    def closeEvent(self, event: QCloseEvent) -> None:  # noqa: N802 - Qt API
        """Closing the dialog cancels a render in progress."""
        if self.job.running:
            self.job.shutdown()
        super().closeEvent(event)

    def reject(self) -> None:
        """Esc: cancel a render in progress, else close."""
        if self.job.running:
            self.cancel()
            return
        super().reject()
