"""Background remeshing: revision-tagged jobs in a worker thread, results on the GUI thread.

:class:`RemeshService` runs at most one job at a time in a single worker thread. Every request
carries the document revision it was made for; a new request cancels the running job (its
``cancel`` callable starts returning True) and supersedes any queued one. Results come back as
Qt signals, delivered on the GUI thread (the service lives there); results whose revision is no
longer current are dropped (:meth:`RemeshService.is_current`).

A job is any callable ``job(progress, cancel) -> result``: ``progress(fraction, message)``
reports, ``cancel()`` says whether to stop (raise :class:`JobCancelled` or the remesher's own
``RemeshCancelled``). :func:`remesh_job` adapts :mod:`marble_core.remesh` to that shape.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from PySide6.QtCore import QObject, Signal

from marble_core.text import one_line

if TYPE_CHECKING:
    from marble_core.scene_remesh import RemeshJob

__all__ = [
    "JobCancelled",
    "RemeshOutcome",
    "RemeshService",
    "RevisionGate",
    "remesh_job",
    "snapshot_job",
    "run_child_process",
]

Job = Callable[[Callable[[float, str], None], Callable[[], bool]], Any]


def _import_remesher() -> None:
    from marble_core.remesh import warm_up

    warm_up()  # compiles the kernels once ever (then loads numba's cache: about 0.5 s)


class JobCancelled(Exception):  # noqa: N818 - says what happened
    """A job stopped because it was cancelled or superseded."""


class RevisionGate:
    """Qt-free bookkeeping of revision-tagged requests.

    ``request(rev)`` makes ``rev`` the wanted revision; ``accept(rev)`` is True only for a
    result of the wanted revision that was not cancelled.
    """

    def __init__(self) -> None:
        self.wanted: int | None = None
        self._lock = threading.Lock()

    def request(self, revision: int) -> None:
        """A job for ``revision`` was requested (it supersedes every earlier one)."""
        with self._lock:
            self.wanted = revision

    def cancel(self) -> None:
        """Nothing is wanted any more."""
        with self._lock:
            self.wanted = None

    def accept(self, revision: int) -> bool:
        """Should a result computed for ``revision`` be applied?"""
        with self._lock:
            return self.wanted is not None and revision == self.wanted


@dataclass
class RemeshOutcome:
    """A finished job: the revision it was for, its result and its wall time."""

    revision: int
    result: Any
    seconds: float


class RemeshService(QObject):
    """One worker thread running revision-tagged jobs (see the module docstring).

    Signals
    -------
    started(int)
        A job for the revision began.
    progress(int, float, str)
        Revision, fraction in [0, 1], message.
    finished(object)
        A :class:`RemeshOutcome` for the wanted revision (stale results are not emitted).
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
    _done = Signal(int, object, float, str)

    def __init__(self, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.gate = RevisionGate()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="marble-remesh")
        self._cancel_flags: dict[int, threading.Event] = {}
        self._lock = threading.Lock()
        self.running: int | None = None
        self._done.connect(self._on_done)
        # Import and compile the remesher (numba; scipy.spatial) while the app is idle, in the
        # worker, so the first edit neither waits for the compiler nor misses cancel polls.
        self._pool.submit(_import_remesher)

    def request(self, revision: int, job: Job) -> None:
        """Run ``job`` for ``revision``, cancelling every earlier job."""
        self.gate.request(revision)
        flag = threading.Event()
        with self._lock:
            for event in self._cancel_flags.values():
                event.set()
            self._cancel_flags[revision] = flag
        self._pool.submit(self._run, revision, job, flag)

    def cancel(self) -> None:
        """Cancel every job; nothing is applied until the next request."""
        self.gate.cancel()
        with self._lock:
            for event in self._cancel_flags.values():
                event.set()

    def is_current(self, revision: int) -> bool:
        """True when a result for ``revision`` would still be applied."""
        return self.gate.accept(revision)

    @property
    def busy(self) -> bool:
        """A job is queued or running."""
        with self._lock:
            return bool(self._cancel_flags)

    def shutdown(self) -> None:
        """Cancel everything and wait for the worker thread to finish."""
        self.cancel()
        self._pool.shutdown(wait=True, cancel_futures=True)

    # -- worker thread --------------------------------------------------------------------

    def _run(self, revision: int, job: Job, flag: threading.Event) -> None:
        t0 = time.perf_counter()
        status, payload = "cancelled", None
        try:
            if flag.is_set():
                raise JobCancelled()
            self.started.emit(revision)

            def progress(fraction: float, message: str) -> None:
                if not flag.is_set():
                    self.progress.emit(revision, float(fraction), str(message))

            payload = job(progress, flag.is_set)
            status = "cancelled" if flag.is_set() else "ok"
        except Exception as exc:  # noqa: BLE001 - reported to the GUI as one line
            name = type(exc).__name__
            if isinstance(exc, JobCancelled) or name == "RemeshCancelled" or flag.is_set():
                status = "cancelled"
            else:
                status = "failed"
                payload = one_line(exc)
                traceback.print_exc()
        finally:
            with self._lock:
                self._cancel_flags.pop(revision, None)
        self._done.emit(revision, payload, time.perf_counter() - t0, status)

    # -- GUI thread -----------------------------------------------------------------------

    def _on_done(self, revision: int, payload: object, seconds: float, status: str) -> None:
        if status == "cancelled":
            self.cancelled.emit(revision)
        elif status == "failed":
            self.failed.emit(revision, str(payload))
        elif self.gate.accept(revision):
            self.finished.emit(RemeshOutcome(revision, payload, seconds))
        else:
            self.dropped.emit(revision)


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


def _remesh_process_main(payload: RemeshJob, conn: Any) -> None:
    """Child process: remesh and send ``("progress", f, m)`` then ``("result", r)``."""
    try:
        result = payload.run(progress=lambda f, m: conn.send(("progress", f, m)))
        conn.send(("result", result))
    except Exception as exc:  # noqa: BLE001 - reported to the parent
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def run_child_process(
    target: Callable[..., None],
    args: tuple[Any, ...],
    cancel: Callable[[], bool],
    on_message: Callable[[str, list[Any]], bool],
    *,
    what: str,
) -> None:
    """Run ``target(*args, conn)`` in a ``spawn`` child and hand its messages to the caller.

    The child sends ``(kind, *rest)`` tuples through ``conn``; ``on_message(kind, rest)``
    returns True when the job is complete. ``cancel()`` is polled every 50 ms and terminates the
    child (raising :class:`JobCancelled`); a child that dies without finishing is an error.
    """
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=target, args=(*args, child), daemon=True)
    proc.start()
    child.close()
    try:
        while True:
            if cancel():
                raise JobCancelled()
            if parent.poll(0.05):
                try:
                    kind, *rest = parent.recv()
                except EOFError:
                    raise RuntimeError(f"the {what} process ended unexpectedly") from None
                if on_message(kind, rest):
                    return
            elif not proc.is_alive() and not parent.poll(0):
                raise RuntimeError(f"the {what} process exited with code {proc.exitcode}")
    finally:
        if proc.is_alive():
            proc.terminate()
        proc.join(timeout=5)
        parent.close()


def remesh_job(snapshot: dict[str, Any], *, child_process: bool = False) -> Job:
    """A job remeshing an engine snapshot (:meth:`SceneEngine.remesh_input`).

    It continues from the current (possibly already remeshed) rest mesh with the session's
    ``remesh`` settings, using :func:`marble_core.remesh.remesh`, the scene's exact projections
    and the committed history. By default it runs in the calling (worker) thread: the
    remesher's compiled kernels release the interpreter lock, so the event loop keeps
    answering, and numba's compiled code stays loaded between jobs. With ``child_process`` it
    runs in a ``spawn`` child instead (cancelling terminates it). The result is the remesher's
    ``RemeshResult``.
    """
    payload = snapshot_job(snapshot)

    def job(progress: Callable[[float, str], None], cancel: Callable[[], bool]) -> Any:
        if not child_process:
            return payload.run(progress=progress, cancel=cancel)
        outcome: list[Any] = []

        def on_message(kind: str, rest: list[Any]) -> bool:
            if kind == "progress":
                progress(float(rest[0]), str(rest[1]))
                return False
            if kind == "result":
                outcome.append(rest[0])
                return True
            raise RuntimeError(str(rest[0]))

        run_child_process(_remesh_process_main, (payload,), cancel, on_message, what="remesh")
        return outcome[0]

    return job
