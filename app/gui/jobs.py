"""The app's one background-work mechanism, Qt-free: revision-tagged jobs on a worker thread.

A :class:`JobLane` runs one job at a time on its own thread. Every request carries a revision;
a newer request supersedes older ones by the lane's policy:

- ``"replace"``: the running job is cancelled too (its ``cancel()`` starts returning True) and
  only a result of the newest revision is delivered (remeshing, variations, films);
- ``"finish"``: the running job finishes and is delivered, waiting ones are dropped, and the
  newest waits its turn (the section image and the level-of-detail proxy: a result that is a
  little old is still worth showing while the user drags).

A job is any callable ``job(progress, cancel) -> result``: ``progress(fraction, message)``
reports, ``cancel()`` says whether to stop (raise :class:`JobCancelled`, or the remesher's
``RemeshCancelled``). Outcomes reach ``deliver`` on the worker thread; the Qt face of a lane,
:class:`app.gui.qt_jobs.BackgroundJobs`, re-emits them as signals on the GUI thread.

Work that holds the interpreter lock (fast-simplification, VTK thumbnails) runs in a spawned
process from inside its job: :class:`ChildProcess` keeps one warm for repeated calls,
:func:`run_child_process` starts one per call. Both poll ``cancel`` every 50 ms and terminate
the child when it returns True, and a child exits when the app's process is gone.
"""

from __future__ import annotations

import os
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Literal

from marble_core.text import one_line

__all__ = [
    "ChildProcess",
    "Job",
    "JobCancelled",
    "JobLane",
    "JobOutcome",
    "RevisionGate",
    "run_child_process",
]

Job = Callable[[Callable[[float, str], None], Callable[[], bool]], Any]
#: ``deliver(status, revision, payload, seconds)``: status ``"ok"``, ``"failed"`` (payload: the
#: one-line message), ``"cancelled"`` or ``"dropped"`` (a result no longer wanted).
Deliver = Callable[[str, int, Any, float], None]


class JobCancelled(Exception):  # noqa: N818 - says what happened
    """A job stopped because it was cancelled or superseded."""


class RevisionGate:
    """Which revision is wanted: ``request(rev)`` makes ``rev`` the one, ``accept(rev)`` is True
    only for a result of it, until :meth:`cancel`."""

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
class JobOutcome:
    """A finished job: the revision it was for, its result and its wall time."""

    revision: int
    result: Any
    seconds: float


class JobLane:
    """One worker thread running revision-tagged jobs (see the module docstring).

    Parameters
    ----------
    name : str
        Names the thread (``marble-<name>``).
    deliver : callable
        ``deliver(status, revision, payload, seconds)``, called on the worker thread.
    policy : {"replace", "finish"}
        What a new request does to the running job.
    on_start, on_progress : callable, optional
        ``on_start(revision)`` and ``on_progress(revision, fraction, message)``, on the worker
        thread.
    acknowledged : bool
        ``deliver`` only posts the outcome elsewhere (to the GUI thread), which calls
        :meth:`acknowledge` when it handles it: until then the lane counts as busy.
    """

    def __init__(self, name: str, deliver: Deliver, *,
                 policy: Literal["replace", "finish"] = "replace",
                 on_start: Callable[[int], None] | None = None,
                 on_progress: Callable[[int, float, str], None] | None = None,
                 acknowledged: bool = False) -> None:
        if policy not in ("replace", "finish"):
            raise ValueError(f"unknown policy {policy!r}")
        self.name = name
        self.policy = policy
        self.gate = RevisionGate()
        self._deliver = deliver
        self._on_start = on_start
        self._on_progress = on_progress
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"marble-{name}")
        self._flags: dict[int, threading.Event] = {}  # queued or running, by revision
        self._running: int | None = None
        self._acknowledged = acknowledged
        self._unhandled = 0  # outcomes delivered but not yet acknowledged
        self._lock = threading.Lock()
        self._idle = threading.Condition(self._lock)

    def request(self, revision: int, job: Job) -> None:
        """Run ``job`` for ``revision``, superseding earlier requests by the policy."""
        self.gate.request(revision)
        flag = threading.Event()
        with self._lock:
            for rev, event in self._flags.items():
                if self.policy == "replace" or rev != self._running:
                    event.set()
            self._flags[revision] = flag
        self._pool.submit(self._run, revision, job, flag)

    def submit(self, fn: Callable[[], Any]) -> None:
        """Run ``fn()`` on the lane's thread between jobs (warming up; its result is unused)."""
        self._pool.submit(fn)

    def cancel(self) -> None:
        """Cancel every job; nothing is delivered as a result until the next request."""
        self.gate.cancel()
        with self._lock:
            for event in self._flags.values():
                event.set()

    def is_current(self, revision: int) -> bool:
        """True when a result for ``revision`` would still be delivered."""
        return self.gate.accept(revision)

    @property
    def busy(self) -> bool:
        """A job is queued or running, or its outcome not yet handled."""
        with self._lock:
            return bool(self._flags) or self._unhandled > 0

    def acknowledge(self) -> None:
        """An outcome posted by ``deliver`` was handled (see ``acknowledged``)."""
        with self._lock:
            self._unhandled = max(self._unhandled - 1, 0)

    def wait_idle(self, timeout: float) -> bool:
        """Block until no job is queued or running (tests, benchmarks); False on timeout."""
        deadline = time.monotonic() + timeout
        with self._idle:
            while self._flags:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._idle.wait(left)
        return True

    def shutdown(self, wait: bool = True) -> None:
        """Cancel everything and stop the thread (waiting for a running job with ``wait``)."""
        self.cancel()
        self._pool.shutdown(wait=wait, cancel_futures=True)
        with self._idle:
            self._flags.clear()
            self._unhandled = 0
            self._idle.notify_all()

    # -- worker thread ------------------------------------------------------------------------

    def _accepted(self, revision: int) -> bool:
        if self.policy == "replace":
            return self.gate.accept(revision)
        return self.gate.wanted is not None  # superseded while running: still delivered

    def _run(self, revision: int, job: Job, flag: threading.Event) -> None:
        t0 = time.perf_counter()
        status, payload = "cancelled", None
        stop = flag.is_set if self.policy == "replace" else self._cancelled
        try:
            with self._lock:
                if flag.is_set():
                    raise JobCancelled()
                self._running = revision
            if self._on_start is not None:
                self._on_start(revision)
            report = self._on_progress

            def progress(fraction: float, message: str) -> None:
                if report is not None and not flag.is_set():
                    report(revision, float(fraction), str(message))

            payload = job(progress, stop)
            status = "cancelled" if stop() else "ok"
        except Exception as exc:  # noqa: BLE001 - reported as one line
            name = type(exc).__name__
            if isinstance(exc, JobCancelled) or name == "RemeshCancelled" or stop():
                status = "cancelled"
            else:
                status, payload = "failed", one_line(exc)
                traceback.print_exc()
        if status == "ok" and not self._accepted(revision):
            status, payload = "dropped", None  # not kept: a remesh result is large
        with self._idle:
            self._flags.pop(revision, None)
            if self._running == revision:
                self._running = None
            if self._acknowledged:
                self._unhandled += 1
            self._idle.notify_all()
        self._deliver(status, revision, payload, time.perf_counter() - t0)

    def _cancelled(self) -> bool:
        """``cancel()`` of a running job under ``"finish"``: only :meth:`cancel` stops it."""
        return self.gate.wanted is None


# -- out of process ------------------------------------------------------------------------------


def _exit_with_parent(parent: int) -> None:
    """In a child: exit when the app's process is gone (killed, crashed), which a child
    waiting for its next call would not notice."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=watch, daemon=True).start()


#: How much a :class:`ChildProcess` yields to the window (``os.nice``): the remesher runs on
#: two threads, and where a drag and a remesh both want the cores the drag's frames come first.
CHILD_NICENESS = 5


def _serve(conn: Any, parent: int) -> None:
    """A :class:`ChildProcess`'s loop: ``(fn, args)`` in; ``fn(*args, send)``'s messages out."""
    _exit_with_parent(parent)
    if hasattr(os, "nice"):
        try:
            os.nice(CHILD_NICENESS)
        except OSError:  # not allowed here: run at the window's priority
            pass

    def send(kind: str, *rest: Any) -> None:
        conn.send((kind, *rest))

    while True:
        try:
            fn, args = conn.recv()
        except (EOFError, OSError):
            return
        try:
            send("result", fn(*args, send))
        except Exception as exc:  # noqa: BLE001 - reported to the parent
            send("error", f"{type(exc).__name__}: {exc}")


def _pump(conn: Any, proc: Any, cancel: Callable[[], bool],
          on_message: Callable[[str, list[Any]], bool], what: str) -> None:
    """Hand a child's ``(kind, *rest)`` messages to ``on_message`` until it returns True;
    raise :class:`JobCancelled` on cancel and ``RuntimeError`` when the child dies."""
    while True:
        if cancel():
            raise JobCancelled()
        if conn.poll(0.05):
            try:
                kind, *rest = conn.recv()
            except EOFError:  # the child closed its end: it died, or is dying
                proc.join(timeout=2)
                code = proc.exitcode
                detail = "ended unexpectedly" if code is None else f"exited with code {code}"
                raise RuntimeError(f"the {what} process {detail}") from None
            if on_message(kind, rest):
                return
        elif not proc.is_alive() and not conn.poll(0):
            raise RuntimeError(f"the {what} process exited with code {proc.exitcode}")


class ChildProcess:
    """A spawned process kept warm for calls that hold the interpreter lock.

    :meth:`call` runs ``fn(*args, send)`` there (``fn`` a module-level function; ``send(kind,
    *rest)`` with ``"progress", fraction, message`` reports) and returns its value. A cancelled
    call terminates the process; the next call starts a fresh one.
    """

    def __init__(self, what: str) -> None:
        self.what = what
        self._proc: Any = None
        self._conn: Any = None
        self._lock = threading.Lock()

    @property
    def pid(self) -> int | None:
        """The child's process id while it runs."""
        proc = self._proc
        return proc.pid if proc is not None and proc.is_alive() else None

    def call(self, fn: Callable[..., Any], args: tuple[Any, ...], *,
             cancel: Callable[[], bool],
             on_progress: Callable[[float, str], None] | None = None) -> Any:
        """Run ``fn`` in the child; raises :class:`JobCancelled` or ``RuntimeError``."""
        with self._lock:
            if self._proc is None or not self._proc.is_alive():
                self._start()
            proc, conn = self._proc, self._conn
            out: list[Any] = []

            def on_message(kind: str, rest: list[Any]) -> bool:
                if kind == "progress":
                    if on_progress is not None:
                        on_progress(float(rest[0]), str(rest[1]))
                    return False
                if kind == "result":
                    out.append(rest[0])
                    return True
                raise RuntimeError(str(rest[0]))

            try:
                conn.send((fn, args))
                _pump(conn, proc, cancel, on_message, self.what)
            except BaseException:
                self._stop()
                raise
            return out[0]

    def close(self) -> None:
        """Stop the child (idempotent)."""
        with self._lock:
            self._stop()

    def _start(self) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_serve, args=(child, os.getpid()), daemon=True,
                           name=f"marble-{self.what}")
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent

    def _stop(self) -> None:
        proc, conn, self._proc, self._conn = self._proc, self._conn, None, None
        if proc is not None:
            if proc.is_alive():
                proc.terminate()
            proc.join(timeout=5)
        if conn is not None:
            conn.close()


def run_child_process(
    target: Callable[..., None],
    args: tuple[Any, ...],
    cancel: Callable[[], bool],
    on_message: Callable[[str, list[Any]], bool],
    *,
    what: str,
) -> None:
    """Run ``target(*args, conn)`` in a ``spawn`` child of its own and hand its messages over.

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
        _pump(parent, proc, cancel, on_message, what)
    finally:
        if proc.is_alive():
            proc.terminate()
        proc.join(timeout=5)
        parent.close()
