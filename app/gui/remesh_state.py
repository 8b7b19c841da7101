"""What the window's background remeshing does with each result, as a state machine (Qt-free).

The window remeshes the committed model after every change (debounced) and, while a tool is
dragged and the cursor pauses, the preview of the drag. :class:`RemeshTracker` keeps which job
runs for what, and decides for every finished job (:meth:`RemeshTracker.verdict`):

============  ===========================================================================
``APPLY``     the committed model's rest mesh becomes the result
``HOLD``      a committed result arrived during a drag or Play: kept, and applied when it
              ends if the document has not changed meanwhile (:meth:`RemeshTracker.release`)
``PREVIEW``   the drag in progress goes on deforming the remeshed preview
``CACHE``     the drag ended on the history the preview was made for: cached for it
``DROP``      stale (another revision, or the drag moved on)
============  ===========================================================================

The phase is ``IDLE``, ``COMMITTED`` (a remesh of a document revision runs), ``PREVIEW`` (a
remesh of the drag's state runs, its revision negative) or ``HELD``.

:func:`remesh_job` turns an engine snapshot into the job the worker runs.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from marble_core.evaluate import DeformBackend
    from marble_core.remesh import RemeshResult
    from marble_core.scene_remesh import RemeshJob

    from .jobs import Job, JobOutcome

__all__ = ["Phase", "RemeshTracker", "Ticket", "Verdict", "remesh_job", "remesh_message",
           "snapshot_job", "warm_up"]


class Phase(enum.Enum):
    """What the remeshing of the window is doing."""

    IDLE = "idle"
    COMMITTED = "committed"
    PREVIEW = "preview"
    HELD = "held"


class Verdict(enum.Enum):
    """What to do with a finished remesh (see the module docstring)."""

    APPLY = "apply"
    HOLD = "hold"
    PREVIEW = "preview"
    CACHE = "cache"
    DROP = "drop"


@dataclass(frozen=True)
class Ticket:
    """What a job was started for: its revision, the engine's topology key and the histories
    its objects are remeshed for, and (preview jobs) the drag's step."""

    revision: int
    key: Any
    remeshed_for: Any = None
    step: Any = None


class RemeshTracker:
    """The bookkeeping and decisions of the window's remeshing (see the module docstring)."""

    def __init__(self) -> None:
        self.phase = Phase.IDLE
        self.ticket: Ticket | None = None  # the newest request
        self.held: JobOutcome | None = None
        self._held_ticket: Ticket | None = None
        self.log: list[tuple[str, int]] = []
        self._preview_rev = 0

    def started(self, revision: int, key: Any, remeshed_for: Any = None) -> Ticket:
        """A remesh of document revision ``revision`` was requested."""
        self.ticket = Ticket(revision, key, remeshed_for)
        self.phase = Phase.COMMITTED
        return self.ticket

    def started_preview(self, key: Any, remeshed_for: Any, step: Any) -> Ticket:
        """A remesh of the drag's state with ``step`` was requested; its revision is new and
        negative (never a document revision)."""
        self._preview_rev -= 1
        self.ticket = Ticket(self._preview_rev, key, remeshed_for, step)
        self.phase = Phase.PREVIEW
        return self.ticket

    def is_current(self, revision: int, document_revision: int) -> bool:
        """Does progress of ``revision`` belong on the status bar?"""
        return revision == document_revision or (
            revision < 0 and self.ticket is not None and revision == self.ticket.revision)

    def decide(self, revision: int, *, document_revision: int, dragging: bool, playing: bool,
               drag_step: Any, topology_key: Any) -> Verdict:
        """What a result for ``revision`` would do now, the phase left as it is (a job's first
        refinement is shown where this is APPLY or PREVIEW; :meth:`verdict` for an outcome)."""
        ticket = self.ticket_of(revision)
        if revision < 0:
            if ticket is None:
                return Verdict.DROP
            if not dragging:
                return Verdict.CACHE if ticket.key == topology_key else Verdict.DROP
            return Verdict.PREVIEW if drag_step == ticket.step else Verdict.DROP
        if dragging or playing:
            return Verdict.HOLD
        return Verdict.APPLY if revision == document_revision else Verdict.DROP

    def verdict(self, outcome: JobOutcome, *, document_revision: int, dragging: bool,
                playing: bool, drag_step: Any, topology_key: Any) -> Verdict:
        """Decide what a finished job's ``outcome`` does (and move to the next phase)."""
        verdict = self.decide(outcome.revision, document_revision=document_revision,
                              dragging=dragging, playing=playing, drag_step=drag_step,
                              topology_key=topology_key)
        if verdict is Verdict.HOLD:
            self.held, self._held_ticket = outcome, self.ticket_of(outcome.revision)
            self.phase = Phase.HELD
            return verdict
        if self._held_ticket is not None and self._held_ticket.revision == outcome.revision:
            self._held_ticket = None  # decided
        if self.phase is not Phase.HELD:
            self.phase = Phase.IDLE
        return verdict

    def ticket_of(self, revision: int) -> Ticket | None:
        """The ticket of ``revision``: the newest request's, or the held result's."""
        for t in (self.ticket, self._held_ticket):
            if t is not None and t.revision == revision:
                return t
        return None

    def release(self) -> JobOutcome | None:
        """The drag or Play ended: the held outcome (to decide again), if any."""
        outcome, self.held = self.held, None
        if self.phase is Phase.HELD:
            self.phase = Phase.IDLE
        return outcome

    def ended(self, what: str, revision: int, busy: bool) -> None:
        """A job ended as ``what`` (``applied``, ``dropped``, ``cancelled``, ``failed``)."""
        self.log.append((what, revision))
        if not busy and self.phase in (Phase.COMMITTED, Phase.PREVIEW):
            self.phase = Phase.IDLE


def warm_up() -> None:
    """Import and compile the remesher (numba; scipy.spatial), on the worker thread at start."""
    from marble_core.remesh import warm_up as compile_kernels

    compile_kernels()  # compiles the kernels once ever (then loads numba's cache: about 0.5 s)


def snapshot_job(snapshot: dict[str, Any]) -> RemeshJob:
    """The :class:`~marble_core.scene_remesh.RemeshJob` of an engine snapshot
    (:meth:`SceneEngine.remesh_input`): its current rest mesh, the session's settings."""
    from marble_core.remesh import RemeshSettings
    from marble_core.scene_remesh import RemeshJob

    scene = snapshot["scene"]
    return RemeshJob(
        rest=snapshot["rest"], deformed=snapshot["deformed"], faces=snapshot["faces"],
        owner=snapshot["owner"], tools=list(snapshot["tools"]),
        births=snapshot["object_birth"], shapes=[o.shape for o in scene.objects],
        patterns=[o.pattern for o in scene.objects],
        settings=RemeshSettings.from_session(snapshot["session"].remesh, scene.max_edge,
                                             scene.min_edge))


def remesh_job(snapshot: dict[str, Any], backend: DeformBackend | None = None,
               refined: Callable[[RemeshResult], None] | None = None) -> Job:
    """A job remeshing an engine snapshot (:meth:`SceneEngine.remesh_input`).

    It continues from the current (possibly already remeshed) rest mesh with the session's
    ``remesh`` settings, the scene's exact projections and the committed history, in the
    calling (worker) thread: the remesher's compiled kernels release the interpreter lock, so
    the event loop keeps answering, and numba's compiled code stays loaded between jobs. New
    points are deformed by ``backend`` (numpy when None; the window passes its worker's
    :class:`~app.backends.WorkerBackend`). The result is the remesher's ``RemeshResult``;
    ``refined(result)`` gets its refinements on the worker thread (see
    :func:`marble_core.remesh.remesh`).
    """
    payload = snapshot_job(snapshot)

    def job(progress: Callable[[float, str], None], cancel: Callable[[], bool]) -> Any:
        return payload.run(backend, progress=progress, cancel=cancel, refined=refined)

    return job


def remesh_message(seconds: float, res: Any) -> str:
    """The status bar's line after a remesh (``res``: a :class:`RemeshResult`)."""
    from marble_core.remesh import cores_note

    # A remesh stopped at max_vertices has left edges longer than max_edge: say so, or the
    # unresolved surface looks like the remesher's best.
    stopped = (f"; stopped at max_vertices ({len(res.rest):,} vertices): edges longer than "
               "max_edge are left" if getattr(res, "stopped_by_max_vertices", False) else "")
    return (f"remeshed in {seconds:.2f} s: {getattr(res, 'splits', 0)} splits, "
            f"{getattr(res, 'collapses', 0)} collapses"
            + cores_note(getattr(res, "cores", 0), getattr(res, "tangled", 0)) + stopped)
