"""The Qt face of :class:`~app.gui.jobs.JobLane`: background jobs whose outcomes arrive as
signals on the GUI thread (the object lives there), stale results dropped by the lane."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

from PySide6.QtCore import QObject, Signal

from .jobs import Job, JobLane, JobOutcome

__all__ = ["BackgroundJobs"]


class BackgroundJobs(QObject):
    """Revision-tagged jobs on one worker thread (see :mod:`app.gui.jobs`).

    Parameters
    ----------
    name : str
        What the jobs do (names the thread).
    policy : {"replace", "finish"}
        ``"replace"``: a request cancels the running job; ``"finish"``: it lets it finish.
    parent : QObject, optional

    Signals
    -------
    started(int)
        A job for the revision began.
    progress(int, float, str)
        Revision, fraction in [0, 1], message.
    finished(object)
        A :class:`~app.gui.jobs.JobOutcome` the lane's policy delivers.
    failed(int, str)
        The job raised; the message is one line.
    cancelled(int)
        The job stopped because it was cancelled or superseded.
    dropped(int)
        A result arrived for a revision that is no longer wanted.
    """

    started = Signal(int)
    progress = Signal(int, float, str)
    finished = Signal(object)
    failed = Signal(int, str)
    cancelled = Signal(int)
    dropped = Signal(int)
    _done = Signal(str, int, object, float)

    def __init__(self, name: str, parent: QObject | None = None, *,
                 policy: Literal["replace", "finish"] = "replace") -> None:
        super().__init__(parent)
        self._done.connect(self._on_done)
        self.lane = JobLane(name, self._done.emit, policy=policy, on_start=self.started.emit,
                            on_progress=self.progress.emit, acknowledged=True)
        self.gate = self.lane.gate

    def request(self, revision: int, job: Job) -> None:
        """Run ``job`` for ``revision``, superseding earlier requests."""
        self.lane.request(revision, job)

    def submit(self, fn: Callable[[], Any]) -> None:
        """Run ``fn()`` on the worker thread between jobs (warming up)."""
        self.lane.submit(fn)

    def cancel(self) -> None:
        """Cancel every job; nothing is applied until the next request."""
        self.lane.cancel()

    def is_current(self, revision: int) -> bool:
        """True when a result for ``revision`` would still be delivered."""
        return self.lane.is_current(revision)

    @property
    def busy(self) -> bool:
        """A job is queued or running, or its outcome not yet delivered on the GUI thread."""
        return self.lane.busy

    def wait_idle(self, timeout: float) -> bool:
        """Block until no job is queued or running; outcomes still wait for the event loop."""
        return self.lane.wait_idle(timeout)

    def shutdown(self) -> None:
        """Cancel everything and wait for the worker thread to finish."""
        self.lane.shutdown(wait=True)

    def _on_done(self, status: str, revision: int, payload: object, seconds: float) -> None:
        self.lane.acknowledge()  # first: the handlers see whether more work is left
        if status == "ok":
            self.finished.emit(JobOutcome(revision, payload, seconds))
        elif status == "failed":
            self.failed.emit(revision, str(payload))
        elif status == "cancelled":
            self.cancelled.emit(revision)
        else:
            self.dropped.emit(revision)
