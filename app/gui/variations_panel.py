"""The Variations panel: thumbnails of N variants of the current session; click one to use it.

The variants come from :func:`marble_core.variations.make_variations` (seed, strength, count
and "add a random tool" are the panel's controls; the same settings always give the same
variants). Everything slow happens off the GUI thread: a revision-tagged job on a
:class:`~app.gui.qt_jobs.BackgroundJobs` (the application's one background mechanism) makes the
variants and streams their thumbnails back from a child process
(:func:`app.offscreen.thumbnail_process_main`), so VTK's off-screen rendering never touches the
window's on-screen render window or the GUI process's OpenGL state.

Every request has a number; a new request (the session or a control changed) cancels the
running job (its child process is terminated) and any thumbnail that still arrives for an older
request is dropped. Results are cached per (session, settings), so undo shows the earlier
variants at once. The panel renders only while it is visible (:meth:`set_active`).

Clicking a thumbnail emits :attr:`VariationsPanel.variant_chosen`; the main window pushes the
variant as one undoable command.
"""

from __future__ import annotations

import secrets
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from PySide6.QtCore import QSize, Qt, QTimer, Signal
from PySide6.QtGui import QColor, QFont, QIcon, QImage, QPainter, QPixmap, QResizeEvent
from PySide6.QtWidgets import (
    QBoxLayout,
    QCheckBox,
    QDoubleSpinBox,
    QHBoxLayout,
    QLabel,
    QListView,
    QListWidget,
    QListWidgetItem,
    QProgressBar,
    QPushButton,
    QSizePolicy,
    QSpacerItem,
    QSpinBox,
    QVBoxLayout,
    QWidget,
)

from marble_core.session import ObjectStep, Session
from marble_core.text import one_line

from .jobs import JobCancelled, JobOutcome, run_child_process
from .qt_jobs import BackgroundJobs

__all__ = ["THUMB_SIZE", "VariationRequest", "VariationsPanel", "array_to_qimage"]

#: Default thumbnail size (width, height).
THUMB_SIZE = (192, 144)
_CACHE_SIZE = 6
_STYLE = """
QListWidget#variations { background: #fbfaf8; border: none; }
QListWidget#variations::item { border: 1px solid transparent; border-radius: 6px;
                               padding: 4px; color: #3a3846; }
QListWidget#variations::item:hover { background: #ece8f8; border: 1px solid #c9c0ea; }
QListWidget#variations::item:selected { background: #d8d2f0; border: 1px solid #9d8fd6;
                                        color: #1d1b26; }
QLabel#variationsStatus { color: #55525e; }
"""


def array_to_qimage(image: np.ndarray) -> QImage:
    """A deep-copied ``QImage`` (RGB888) of a uint8 ``(h, w, 3)`` array."""
    a = np.ascontiguousarray(np.asarray(image, dtype=np.uint8)[..., :3])
    h, w = a.shape[:2]
    return QImage(a.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()


@dataclass
class VariationRequest:
    """One request of the panel: what it asked for and what came back.

    Attributes
    ----------
    number : int
        Increasing request number (the worker's revision tag).
    revision : int
        The document revision of ``session``.
    session : Session
        The source session.
    key : tuple
        Cache key: the session's content and the settings.
    variants : list of Session
        The variants (filled by the worker).
    images : dict
        Thumbnail ``QImage`` by variant index.
    errors : dict
        Message by variant index, for variants that could not be rendered.
    """

    number: int
    revision: int
    session: Session
    key: tuple
    variants: list[Session] = field(default_factory=list)
    images: dict[int, QImage] = field(default_factory=dict)
    errors: dict[int, str] = field(default_factory=dict)
    done: bool = False


def _describe(variant: Session, source: Session) -> str:
    """A short tooltip line: what a variant changes."""
    from marble_core.variations import APPENDED_LABEL

    parts = []
    changed = [i + 1 for i, (a, b) in enumerate(zip(source.steps, variant.steps, strict=False))
               if a != b]
    if changed:
        parts.append("perturbs step" + ("s " if len(changed) > 1 else " ")
                     + ", ".join(map(str, changed)))
    extra = variant.steps[len(source.steps):]
    for step in extra:
        if step.label == APPENDED_LABEL:
            parts.append(f"adds a {step.type}")
    return "; ".join(parts) or "same as the current session"


class VariationsPanel(QWidget):
    """Thumbnails of variants of the current session (see the module docstring).

    Parameters
    ----------
    parent : QWidget, optional
    thumb_size : (int, int)
        Thumbnail size in pixels.
    debounce_ms : int
        Delay between a change and the new request (changes in quick succession make one).
    max_edge : float, optional
        Tessellation edge length of the thumbnails (default each session's own).
    in_process : bool
        Render in a child process (default). ``False`` renders in the worker thread itself
        (only for diagnostics: VTK off-screen rendering outside the main thread is not reliable
        on every OpenGL driver).

    Signals
    -------
    variant_chosen(object, int)
        A thumbnail was clicked: the variant (a :class:`Session`) and its index.
    thumbnail_ready(int, int)
        Request number, variant index: a thumbnail was shown.
    request_done(int)
        Every thumbnail of the request is shown (or failed).
    """

    variant_chosen = Signal(object, int)
    thumbnail_ready = Signal(int, int)
    request_done = Signal(int)
    _variants_made = Signal(int, object)
    _thumb_arrived = Signal(int, int, object)
    _thumb_failed = Signal(int, int, str)

    def __init__(
        self,
        parent: QWidget | None = None,
        *,
        thumb_size: tuple[int, int] = THUMB_SIZE,
        debounce_ms: int = 350,
        max_edge: float | None = None,
        in_process: bool = True,
    ) -> None:
        super().__init__(parent)
        self.setObjectName("variationsPanel")
        self.setStyleSheet(_STYLE)
        self.thumb_size = (int(thumb_size[0]), int(thumb_size[1]))
        self.max_edge = max_edge
        self.in_process = in_process
        self.active = False
        self.session: Session | None = None
        self.revision = -1
        self.request: VariationRequest | None = None
        self._number = 0
        self._cache: OrderedDict[tuple, VariationRequest] = OrderedDict()
        #: ``(what, request number, index)`` of every thumbnail event (tests, diagnostics):
        #: ``"shown"`` or ``"stale"`` (dropped: its request was superseded).
        self.log: list[tuple[str, int, int]] = []
        self.service = BackgroundJobs("variations", self)
        self.service.finished.connect(self._job_finished)
        self.service.failed.connect(self._job_failed)
        self._variants_made.connect(self._on_variants)
        self._thumb_arrived.connect(self._on_thumb)
        self._thumb_failed.connect(self._on_thumb_failed)
        self._timer = QTimer(self, singleShot=True, interval=max(0, int(debounce_ms)))
        self._timer.timeout.connect(self.refresh)
        self._closed = False

        lay = QVBoxLayout(self)
        lay.setContentsMargins(6, 6, 6, 4)
        lay.setSpacing(6)
        # two rows of controls, side by side when the panel is wide (see resizeEvent)
        self._controls = QBoxLayout(QBoxLayout.Direction.TopToBottom)
        self._controls.setSpacing(6)
        row1 = QHBoxLayout()
        row1.setSpacing(6)
        row1.addWidget(QLabel("Variants"))
        self.count_box = QSpinBox()
        self.count_box.setRange(1, 24)
        self.count_box.setValue(6)
        self.count_box.setToolTip("Number of variants")
        row1.addWidget(self.count_box)
        row1.addSpacing(8)
        row1.addWidget(QLabel("Seed"))
        self.seed_box = QSpinBox()
        self.seed_box.setRange(0, 2**31 - 1)
        self.seed_box.setValue(1)
        self.seed_box.setToolTip("Random seed: the same seed gives the same variants")
        self.seed_box.setMinimumWidth(90)
        row1.addWidget(self.seed_box)
        self.new_seed_button = QPushButton("New seed")
        self.new_seed_button.setToolTip("Draw a new random seed and render its variants")
        self.new_seed_button.clicked.connect(self.new_seed)
        row1.addWidget(self.new_seed_button)
        self._row1_spacer = QSpacerItem(0, 0, QSizePolicy.Policy.Expanding,
                                        QSizePolicy.Policy.Minimum)
        row1.addItem(self._row1_spacer)
        self._controls.addLayout(row1)

        row2 = QHBoxLayout()
        row2.setSpacing(6)
        row2.addWidget(QLabel("Strength"))
        self.strength_box = QDoubleSpinBox()
        self.strength_box.setRange(0.05, 1.0)
        self.strength_box.setSingleStep(0.05)
        self.strength_box.setDecimals(2)
        self.strength_box.setValue(0.5)
        self.strength_box.setToolTip("How far the variants stray from the session (0.05–1)")
        row2.addWidget(self.strength_box)
        row2.addSpacing(8)
        self.append_box = QCheckBox("Add a random tool")
        self.append_box.setChecked(True)
        self.append_box.setToolTip("End every variant with one random tool")
        row2.addWidget(self.append_box)
        row2.addStretch(1)
        self.refresh_button = QPushButton("Refresh")
        self.refresh_button.setToolTip("Render the variants again")
        self.refresh_button.clicked.connect(lambda: self.refresh(use_cache=False))
        row2.addWidget(self.refresh_button)
        self._controls.addLayout(row2)
        lay.addLayout(self._controls)

        self.list = QListWidget()
        self.list.setObjectName("variations")
        self.list.setViewMode(QListView.ViewMode.IconMode)
        self.list.setFlow(QListView.Flow.LeftToRight)
        self.list.setWrapping(True)
        self.list.setResizeMode(QListView.ResizeMode.Adjust)
        self.list.setMovement(QListView.Movement.Static)
        self.list.setUniformItemSizes(True)
        self.list.setSelectionMode(QListWidget.SelectionMode.SingleSelection)
        self.list.setIconSize(QSize(*self.thumb_size))
        self.list.setGridSize(QSize(self.thumb_size[0] + 14, self.thumb_size[1] + 30))
        self.list.setSpacing(2)
        self.list.setMinimumHeight(self.thumb_size[1] + 40)
        self.list.setMinimumWidth(self.thumb_size[0] + 40)
        self.list.setToolTip("Click a variant to make it the current session (undoable)")
        self.list.itemClicked.connect(self._item_clicked)
        lay.addWidget(self.list, 1)

        bottom = QHBoxLayout()
        self.status = QLabel("")
        self.status.setObjectName("variationsStatus")
        bottom.addWidget(self.status, 1)
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.progress.setMaximumWidth(120)
        self.progress.setMaximumHeight(14)
        self.progress.setTextVisible(False)
        self.progress.hide()
        bottom.addWidget(self.progress)
        lay.addLayout(bottom)

        for box in (self.count_box, self.seed_box):
            box.valueChanged.connect(self._schedule)
        self.strength_box.valueChanged.connect(self._schedule)
        self.append_box.toggled.connect(self._schedule)

    def resizeEvent(self, event: QResizeEvent) -> None:  # noqa: N802 - Qt API
        """Put the two rows of controls side by side when the panel is wide enough."""
        wide = event.size().width() >= 820
        self._controls.setDirection(QBoxLayout.Direction.LeftToRight if wide
                                    else QBoxLayout.Direction.TopToBottom)
        # side by side, the first row's controls sit next to the second's
        policy = QSizePolicy.Policy.Fixed if wide else QSizePolicy.Policy.Expanding
        self._row1_spacer.changeSize(12 if wide else 0, 0, policy, QSizePolicy.Policy.Minimum)
        self._controls.invalidate()
        super().resizeEvent(event)

    # -- inputs -----------------------------------------------------------------------------

    def set_session(self, session: Session, revision: int) -> None:
        """The document's session changed: its variants are requested (after the debounce).

        The shown variants belong to the old session and can no longer be chosen.
        """
        if self.session is session and self.revision == revision:
            return
        self.session = session
        self.revision = int(revision)
        if self.request is not None and self.request.revision != self.revision:
            self._set_enabled_items(False)
        self._schedule()

    def set_active(self, active: bool) -> None:
        """Render only while visible: inactive, requests wait until it is active again."""
        self.active = bool(active)
        if self.active and not self._is_current():
            self._schedule()
        elif not self.active:
            self._timer.stop()

    def settings_key(self) -> tuple:
        """The settings part of a request's cache key."""
        return (int(self.count_box.value()), int(self.seed_box.value()),
                round(float(self.strength_box.value()), 6), bool(self.append_box.isChecked()),
                self.thumb_size, self.max_edge)

    def new_seed(self) -> None:
        """Draw a new seed (the variants are rendered at once)."""
        self.seed_box.blockSignals(True)
        self.seed_box.setValue(secrets.randbelow(2**31 - 1))
        self.seed_box.blockSignals(False)
        self.refresh()

    # -- requests ---------------------------------------------------------------------------

    def _key(self) -> tuple:
        from marble_core.session import dumps_session

        assert self.session is not None
        base = self.session.base_dir
        return (dumps_session(self.session), str(base) if base else None, self.settings_key())

    def _is_current(self) -> bool:
        return (self.request is not None and self.session is not None
                and self.request.revision == self.revision
                and self.request.key == self._key())

    def _schedule(self, *_: Any) -> None:
        if self.active and not self._closed:
            self._timer.start()

    def refresh(self, use_cache: bool = True) -> int | None:
        """Request the variants of the current session now; returns the request number.

        ``None`` when there is nothing to vary or the panel is inactive.
        """
        self._timer.stop()
        if self._closed or not self.active or self.session is None:
            return None
        if not any(isinstance(s, ObjectStep) or s.type == "sphere"
                   for s in self.session.steps if s.enabled):
            self.service.cancel()
            self.request = None
            self.list.clear()
            self.progress.hide()
            self.status.setText("Add an object to see variations of the session.")
            return None
        key = self._key()
        self._number += 1
        number = self._number
        cached = self._cache.get(key) if use_cache else None
        if cached is not None and cached.done:
            self.service.cancel()
            self._cache.move_to_end(key)
            self.request = VariationRequest(number, self.revision, self.session, key,
                                            list(cached.variants), dict(cached.images),
                                            dict(cached.errors), True)
            self._show_request()
            self.request_done.emit(number)
            return number
        self.request = VariationRequest(number, self.revision, self.session, key)
        self._show_request()
        n, seed, strength, append, size, max_edge = self.settings_key()
        self.service.request(number, self._job(number, self.session, n, seed, strength,
                                               append, size, max_edge))
        return number

    def _job(self, number: int, session: Session, n: int, seed: int, strength: float,
             append: bool, size: tuple[int, int], max_edge: float | None) -> Callable:
        """The worker job of request ``number`` (runs in the worker thread)."""
        from marble_core.variations import make_variations

        def job(progress: Callable[[float, str], None], cancel: Callable[[], bool]) -> int:
            variants = make_variations(session, n, seed, strength, append_tool=append)
            if cancel():
                raise JobCancelled()
            self._variants_made.emit(number, variants)
            if self.in_process:
                self._render_in_child(number, session, variants, size, max_edge, progress,
                                      cancel)
            else:
                self._render_here(number, variants, size, max_edge, progress, cancel)
            return len(variants)

        return job

    def _render_in_child(self, number: int, session: Session, variants: list[Session],
                         size: tuple[int, int], max_edge: float | None,
                         progress: Callable[[float, str], None],
                         cancel: Callable[[], bool]) -> None:
        from app.offscreen import thumbnail_process_main
        from marble_core.session import dumps_session

        texts = [dumps_session(v) for v in variants]
        base = str(session.base_dir) if session.base_dir else None
        done = 0

        def on_message(kind: str, rest: list[Any]) -> bool:
            nonlocal done
            if kind == "thumb":
                done += 1
                self._thumb_arrived.emit(number, int(rest[0]), rest[1])
                progress(done / max(len(texts), 1), f"variant {done}")
            elif kind == "error":
                done += 1
                self._thumb_failed.emit(number, int(rest[0]), str(rest[1]))
            elif kind == "done":
                return True
            else:
                raise RuntimeError(str(rest[0]))
            return False

        run_child_process(thumbnail_process_main,
                          (texts, base, size, max_edge, session.allow_outside), cancel,
                          on_message, what="thumbnail")

    def _render_here(self, number: int, variants: list[Session], size: tuple[int, int],
                     max_edge: float | None, progress: Callable[[float, str], None],
                     cancel: Callable[[], bool]) -> None:
        from app.offscreen import OffscreenRenderer, render_thumbnail

        with OffscreenRenderer(size) as renderer:
            for i, variant in enumerate(variants):
                if cancel():
                    raise JobCancelled()
                try:
                    image = render_thumbnail(renderer, variant, max_edge=max_edge)
                except ValueError as exc:
                    self._thumb_failed.emit(number, i, one_line(exc))
                    continue
                self._thumb_arrived.emit(number, i, image)
                progress((i + 1) / len(variants), f"variant {i + 1}")

    # -- results (GUI thread) ---------------------------------------------------------------

    def _current(self, number: int) -> VariationRequest | None:
        r = self.request
        return r if r is not None and r.number == number and not self._closed else None

    def _on_variants(self, number: int, variants: list[Session]) -> None:
        r = self._current(number)
        if r is None:
            return
        r.variants = list(variants)
        self._show_request()

    def _on_thumb(self, number: int, index: int, image: np.ndarray) -> None:
        r = self._current(number)
        if r is None or not (0 <= index < len(r.variants)):
            self.log.append(("stale", number, index))
            return
        r.images[index] = array_to_qimage(image)
        self.log.append(("shown", number, index))
        self._show_item(index)
        self._check_done(r)
        self.thumbnail_ready.emit(number, index)

    def _on_thumb_failed(self, number: int, index: int, message: str) -> None:
        r = self._current(number)
        if r is None or not (0 <= index < len(r.variants)):
            self.log.append(("stale", number, index))
            return
        r.errors[index] = message
        self._show_item(index)
        self._check_done(r)

    def _check_done(self, r: VariationRequest) -> None:
        n = len(r.variants)
        finished = len(r.images) + len(r.errors)
        self.progress.setValue(int(round(100 * finished / max(n, 1))))
        if finished < n or r.done:
            self.status.setText(f"rendering {finished}/{n}…")
            return
        r.done = True
        self._cache[r.key] = r
        self._cache.move_to_end(r.key)
        while len(self._cache) > _CACHE_SIZE:
            self._cache.popitem(last=False)
        self._show_status()
        self.request_done.emit(r.number)

    def _job_finished(self, outcome: JobOutcome) -> None:
        r = self._current(outcome.revision)
        if r is not None and not r.done:  # e.g. no thumbnail at all
            self._check_done(r)

    def _job_failed(self, number: int, message: str) -> None:
        r = self._current(number)
        if r is None:
            return
        self.progress.hide()
        self.status.setText(f"cannot render the variants: {message}")

    # -- display ----------------------------------------------------------------------------

    def _placeholder(self, text: str, color: str = "#9a97a3") -> QPixmap:
        w, h = self.thumb_size
        pix = QPixmap(w, h)
        pix.fill(QColor("#ebe8e3"))
        p = QPainter(pix)
        p.setPen(QColor(color))
        font = QFont(p.font())
        font.setPointSize(max(8, font.pointSize()))
        p.setFont(font)
        p.drawText(pix.rect(), Qt.AlignmentFlag.AlignCenter, text)
        p.end()
        return pix

    def _show_request(self) -> None:
        r = self.request
        self.list.clear()
        if r is None:
            return
        n = len(r.variants) if r.variants else int(self.count_box.value())
        for i in range(n):
            item = QListWidgetItem(self._label(i))
            item.setTextAlignment(Qt.AlignmentFlag.AlignHCenter | Qt.AlignmentFlag.AlignTop)
            item.setData(Qt.ItemDataRole.UserRole, i)
            self.list.addItem(item)
            self._show_item(i)
        self._show_status()

    def _label(self, index: int) -> str:
        """``"3 · + comb"``: the variant's number and the tool it adds (if any)."""
        from marble_core.variations import APPENDED_LABEL

        r = self.request
        if r is not None and index < len(r.variants):
            extra = r.variants[index].steps[len(r.session.steps):]
            added = [s.type for s in extra if s.label == APPENDED_LABEL]
            if added:
                return f"{index + 1}  ·  + {added[0]}"
        return f"Variant {index + 1}"

    def _show_item(self, index: int) -> None:
        r = self.request
        item = self.list.item(index)
        if r is None or item is None:
            return
        if index in r.images:
            item.setIcon(QIcon(QPixmap.fromImage(r.images[index])))
        elif index in r.errors:
            item.setIcon(QIcon(self._placeholder("cannot render", "#b3261e")))
        else:
            item.setIcon(QIcon(self._placeholder("rendering…")))
        ready = index < len(r.variants) and index not in r.errors
        flags = Qt.ItemFlag.ItemIsEnabled | Qt.ItemFlag.ItemIsSelectable
        item.setFlags(flags if ready else Qt.ItemFlag.NoItemFlags)
        if index < len(r.variants):
            tip = f"Variant {index + 1}: {_describe(r.variants[index], r.session)}"
            if index in r.errors:
                tip += f"\ncannot render: {r.errors[index]}"
            else:
                tip += "\nClick to make it the current session (Undo restores)"
            item.setToolTip(tip)

    def _show_status(self) -> None:
        r = self.request
        if r is None:
            return
        n = len(r.variants) or int(self.count_box.value())
        finished = len(r.images) + len(r.errors)
        if r.done or (r.variants and finished >= n):
            self.progress.hide()
            s = self.settings_key()
            failed = f" · {len(r.errors)} failed" if r.errors else ""
            self.status.setText(f"{n} variants · seed {s[1]} · strength {s[2]:g}{failed}")
        else:
            self.progress.setValue(int(round(100 * finished / max(n, 1))))
            self.progress.show()
            self.status.setText(f"rendering {finished}/{n}…")

    def _set_enabled_items(self, enabled: bool) -> None:
        for i in range(self.list.count()):
            item = self.list.item(i)
            if enabled:
                self._show_item(i)
            else:
                item.setFlags(Qt.ItemFlag.NoItemFlags)

    def _item_clicked(self, item: QListWidgetItem) -> None:
        self.choose(int(item.data(Qt.ItemDataRole.UserRole)))

    def choose(self, index: int) -> bool:
        """Emit :attr:`variant_chosen` for variant ``index`` of the current request.

        Refused (False) when the shown variants are not those of the current session.
        """
        r = self.request
        if (r is None or r.revision != self.revision or r.session is not self.session
                or not (0 <= index < len(r.variants))):
            return False
        self.variant_chosen.emit(r.variants[index], index)
        return True

    # -- queries, shutdown ------------------------------------------------------------------

    def variants(self) -> list[Session]:
        """The variants of the current request (empty until the worker made them)."""
        return list(self.request.variants) if self.request is not None else []

    def thumbnails(self) -> list[QImage | None]:
        """The thumbnails of the current request (``None`` where not rendered yet)."""
        r = self.request
        if r is None:
            return []
        return [r.images.get(i) for i in range(len(r.variants))]

    @property
    def busy(self) -> bool:
        """A job is queued or running."""
        return self.service.busy

    def shutdown(self) -> None:
        """Cancel every job and wait for the worker (and its child process) to stop."""
        if self._closed:
            return
        self._closed = True
        self._timer.stop()
        self.service.shutdown()
