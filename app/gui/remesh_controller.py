"""The window's background remeshing: when to start, and what each result does.

:class:`RemeshController` owns the remesh lane (:class:`~app.gui.qt_jobs.BackgroundJobs`), the
two debounce timers (the committed model 300 ms after a change, the drag's preview 150 ms after
the cursor pauses) and the :class:`~app.gui.remesh_state.RemeshTracker` that decides what every
result does. It changes only the engine's rest mesh; the window redraws on its signals.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from PySide6.QtCore import QObject, QTimer, Signal

from marble_core.text import one_line

from ..backends import WorkerBackend
from .document import Document
from .engine import SceneEngine
from .interaction import DragController
from .jobs import Job, JobOutcome
from .qt_jobs import BackgroundJobs
from .remesh_state import RemeshTracker, Verdict, remesh_job, remesh_message, warm_up

__all__ = ["RemeshController"]


class RemeshController(QObject):
    """Background remeshing of a window's model (see the module docstring).

    Parameters
    ----------
    engine, document, drag
        The window's evaluated model, document and drag controller.
    playing : callable
        True while Play runs (results wait for it to stop).
    parent : QObject, optional

    Signals
    -------
    mesh_replaced()
        The engine's rest mesh was replaced (committed result, or a cached one shown).
    preview_replaced(object)
        The drag's preview was remeshed: the step being dragged.
    applied(int)
        A committed remesh was shown (its revision).
    preview_applied(int)
        A remesh of the drag was shown (its negative revision).
    refined_shown(int)
        A job's first refinement was shown while the rest of its remesh runs (its revision;
        ``mesh_replaced`` or ``preview_replaced`` came with it). It is never cached: the
        job's result replaces it.
    activity(bool, float, str)
        Busy or not, progress fraction and message (the status bar's bar); while the remesher
        is still being compiled (the first use in an environment) :attr:`compiling` is True.
    message(str, int)
        A status-bar message and its timeout in ms.
    """

    mesh_replaced = Signal()
    preview_replaced = Signal(object)
    applied = Signal(int)
    preview_applied = Signal(int)
    refined_shown = Signal(int)
    activity = Signal(bool, float, str)
    message = Signal(str, int)
    _compiled = Signal()
    _refined = Signal(int, object)  # emitted on the worker thread: queued to this one

    COMMIT_DELAY_MS = 300
    PAUSE_DELAY_MS = 150

    def __init__(self, engine: SceneEngine, document: Document, drag: DragController,
                 playing: Callable[[], bool], parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.engine, self.document, self.drag, self._playing = engine, document, drag, playing
        self.auto = True
        self.tracker = RemeshTracker()
        # The remesher's new points are deformed on the worker thread by a backend of its own
        # (OpenCL with a private context when the window deforms on OpenCL).
        self.worker_backend = WorkerBackend(engine.backend)
        self.jobs = BackgroundJobs("remesh", self)
        self.jobs.progress.connect(self._progress)
        self.jobs.finished.connect(self._finished)
        self.jobs.failed.connect(self._failed)
        self.jobs.cancelled.connect(lambda rev: self._ended("cancelled", rev))
        self.jobs.dropped.connect(lambda rev: self._ended("dropped", rev))
        self._refined.connect(self._show_refined)
        self._delivered: int | None = None  # the revision of the last outcome handled
        self._commit_timer = QTimer(self, singleShot=True, interval=self.COMMIT_DELAY_MS)
        self._commit_timer.timeout.connect(self._changes_paused)
        self._burst = False  # changes came while the commit timer ran
        self._after_preview = False  # a commit waits for the preview remesh of its state
        self._stopped = False
        self._pause_timer = QTimer(self, singleShot=True, interval=self.PAUSE_DELAY_MS)
        self._pause_timer.timeout.connect(self.start_preview)
        # Compile the remesher while the app is idle, so the first edit does not wait for it.
        self.compiling = True
        self._compiled.connect(self._on_compiled)
        self.jobs.submit(self._warm_up)

    @property
    def log(self) -> list[tuple[str, int]]:
        """How every job ended: ``(what, revision)``."""
        return self.tracker.log

    # -- when --------------------------------------------------------------------------------

    def schedule(self) -> None:
        """The document changed: remesh it at once (after this event's own handling), or,
        in a burst of changes (typing, a slider), once they pause for ``COMMIT_DELAY_MS``.

        A release used to wait out the delay too: 0.3 s of every release's time to the
        remeshed model. In a burst, the job started at its head is cancelled at its second
        change, so it does not compete with the edits' own evaluations."""
        if not self.auto:
            return
        if self._commit_timer.isActive():
            if not self._burst:
                self._burst = True
                self._after_preview = False  # the burst's end starts what is left
                self.jobs.cancel()
        else:
            self._burst = False
            QTimer.singleShot(0, self, self._start_at_once)  # dropped if this object goes
        self._commit_timer.start()

    def _start_at_once(self) -> None:
        if self._burst or self._stopped:
            return  # the burst's end starts it, or the window closed
        ticket = self.tracker.ticket
        if ticket is not None and ticket.revision < 0 and self.jobs.busy:
            # A paused drag's preview remesh still runs: where it is of the state just
            # committed, its result is cached for it; starting over would throw it away.
            if ticket.remeshed_for == self.engine.remesh_input()["remeshed_for"]:
                self._after_preview = True
                return
        self.start()

    def _changes_paused(self) -> None:
        if self._burst:
            self._burst = False
            self.start()

    def drag_moved(self) -> None:
        """A drag frame was drawn: remesh its preview once the cursor pauses."""
        if self.auto and self.document.session.remesh.enabled:
            self._pause_timer.start()  # restarted by every move: fires on a pause

    def interaction_ended(self) -> None:
        """A drag or Play ended: a result held meanwhile is decided again."""
        self._pause_timer.stop()
        outcome = self.tracker.release()
        if outcome is not None:
            self._finished(outcome)

    def start(self) -> int | None:
        """Request a remesh of the committed model; returns its revision (``None``: nothing
        to do)."""
        if not self.document.session.remesh.enabled or not self.engine.n_faces:
            return None
        rev = self.document.revision
        snapshot = self.engine.remesh_input()
        if not snapshot["objects"]:
            return None  # every object already shows its remesh for this history
        self.tracker.started(rev, snapshot["key"], snapshot["remeshed_for"])
        self._run(rev, remesh_job(snapshot, self.worker_backend, self._hand_over(rev)))
        return rev

    def start_preview(self) -> int | None:
        """Remesh the model as the drag in progress shows it; returns the job's revision.

        The result replaces the rest mesh during the drag (the drag goes on deforming it) and
        is cached under the history the drag would commit, so releasing there shows it at once.
        Only tool steps are previewed (a drop or a new object changes the objects).
        """
        from marble_core.session import ObjectStep, SphereStep

        step = self.drag.step
        if (not self.drag.active or step is None
                or isinstance(step, ObjectStep | SphereStep) or not self.engine.n_faces):
            return None
        snapshot = self.engine.remesh_input(preview=step)
        ticket = self.tracker.started_preview(snapshot["key"], snapshot["remeshed_for"], step)
        self._run(ticket.revision, remesh_job(snapshot, self.worker_backend,
                                              self._hand_over(ticket.revision)))
        return ticket.revision

    def request_job(self, revision: int, job: Job, key: Any = None) -> None:
        """Run any remesh ``job`` for ``revision`` (tests, custom remeshers)."""
        self.tracker.started(revision, key)
        self._run(revision, job)

    def cancel(self) -> None:
        """Cancel the background remesh (the model stays as it is)."""
        self.jobs.cancel()
        self._ended("cancelled", -1)

    def stop(self) -> None:
        """Stop the timers and the worker (the window closes)."""
        self._commit_timer.stop()
        self._pause_timer.stop()
        self._burst = self._after_preview = False
        self._stopped = True
        self.jobs.shutdown()

    # -- results ------------------------------------------------------------------------------

    def _warm_up(self) -> None:  # on the worker thread
        try:
            warm_up()
            self.worker_backend.deform([], np.zeros((1, 3)))  # opens its OpenCL context here
        finally:
            self._compiled.emit()

    def _on_compiled(self) -> None:
        self.compiling = False
        if self.jobs.busy:  # a job waited for the compiler: its bar now shows remeshing
            self.activity.emit(True, 0.0, "")

    def _run(self, revision: int, job: Job) -> None:
        self.activity.emit(True, 0.0, "")
        self.jobs.request(revision, job)

    def _progress(self, rev: int, fraction: float, message: str) -> None:
        if self.tracker.is_current(rev, self.document.revision):
            self.activity.emit(True, fraction, message)

    def _now(self) -> dict[str, Any]:
        """The window's state that decides what a result does (:meth:`RemeshTracker.decide`)."""
        return {"document_revision": self.document.revision, "dragging": self.drag.active,
                "playing": self._playing(), "drag_step": self.drag.step,
                "topology_key": self.engine.topology_key}

    def _hand_over(self, revision: int) -> Callable[[Any], None]:
        """The ``refined`` callback of a job for ``revision`` (called on the worker thread)."""
        return lambda res: self._refined.emit(revision, res)

    def _show_refined(self, rev: int, res: Any) -> None:
        """Show a job's first refinement where its result would be applied now (the
        committed model, or the drag it previews); never cached, never held."""
        ticket = self.tracker.ticket_of(rev)
        if ticket is None or rev == self._delivered or not self.jobs.is_current(rev):
            return
        if self.tracker.decide(rev, **self._now()) not in (Verdict.APPLY, Verdict.PREVIEW):
            return
        try:
            shown = self.engine.apply_remesh(res.rest, res.faces, res.owner, ticket.key,
                                             ticket.remeshed_for, refined_only=True)
        except Exception:  # noqa: BLE001 - the job's own result decides what is shown
            return
        if not shown:
            return
        if rev < 0:
            self.preview_replaced.emit(ticket.step)
        else:
            self.mesh_replaced.emit()
        self.refined_shown.emit(rev)

    def _finished(self, outcome: JobOutcome) -> None:
        self._delivered = outcome.revision
        ticket = self.tracker.ticket_of(outcome.revision)
        verdict = self.tracker.verdict(outcome, **self._now())
        res = outcome.result
        if verdict is Verdict.HOLD:
            return
        if verdict is Verdict.DROP or ticket is None:
            self._ended("dropped", outcome.revision)
            return
        if verdict is Verdict.CACHE:
            self.engine.cache_remesh(res.rest, res.faces, res.owner, ticket.remeshed_for or {})
            if self.engine.use_cached_remeshes():
                self.mesh_replaced.emit()
            self._ended("cached", outcome.revision)
            return
        try:
            replaced = self.engine.apply_remesh(res.rest, res.faces, res.owner, ticket.key,
                                                ticket.remeshed_for)
        except Exception as exc:  # noqa: BLE001 - keep the current mesh
            self._failed(outcome.revision, one_line(exc))
            return
        if not replaced:
            self._ended("dropped", outcome.revision)
            return
        if verdict is Verdict.PREVIEW:
            self.preview_replaced.emit(ticket.step)
            self._ended("applied", outcome.revision)
            self.preview_applied.emit(outcome.revision)
            return
        self.mesh_replaced.emit()
        self.message.emit(remesh_message(outcome.seconds, res), 5000)
        self._ended("applied", outcome.revision)
        self.applied.emit(outcome.revision)

    def _failed(self, rev: int, message: str) -> None:
        self._ended("failed", rev)
        self.message.emit(f"remeshing failed: {message}", 10000)

    def _ended(self, what: str, rev: int) -> None:
        busy = self.jobs.busy
        self.tracker.ended(what, rev, busy)
        if self._after_preview and not busy:
            self._after_preview = False
            if self.start() is not None:  # what the preview's result left to remesh
                return
        if not busy:
            self.activity.emit(False, 1.0, "")
