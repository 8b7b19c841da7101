"""A helper thread for the compiled kernels' halves of a job (numba ``nogil``: they release
the interpreter lock, so two halves run at once on two cores).

The callers split their work so that the two halves write disjoint entries and read nothing
the other writes: the result is then the one of running the halves in turn, whatever the
threads' timing (the remesher's tests compare the two bit for bit).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any

__all__ = ["THREADS", "Cancelled", "in_two"]

#: Whether the second half runs on the helper thread (False: both halves here, in turn; the
#: result is the same).
THREADS = os.cpu_count() != 1
# Seconds between calls of ``check`` while waiting for the helper's half.
_WAIT = 0.02
_HELPER: ThreadPoolExecutor | None = None
_LOCK = threading.Lock()

Poll = Callable[[], None]


class Cancelled(Exception):  # noqa: N818 - the name says what happened
    """Raised by the helper's ``poll`` once the calling thread's ``check`` raised."""


def _helper() -> ThreadPoolExecutor:
    """The one helper thread of this process (a job in another thread queues its halves
    behind this one's: slower, never wrong)."""
    global _HELPER
    with _LOCK:
        if _HELPER is None:
            _HELPER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="marble-core-helper")
        return _HELPER


def _forget_helper() -> None:
    # A forked child has the executor but not its thread: it would wait for ever.
    global _HELPER, _LOCK
    _HELPER, _LOCK = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_helper)


def in_two(first: Callable[[Poll], Any], second: Callable[[Poll], Any], check: Poll, *,
           threaded: bool = True) -> tuple[Any, Any]:
    """``first(check)`` here and ``second(poll)`` on the helper thread; both here, in turn,
    unless ``threaded`` and :data:`THREADS`.

    ``check`` (a cancellation hook that may raise) is also called here while the helper
    runs. Once it (or ``first``) raises, the helper's ``poll`` raises :class:`Cancelled`, and
    the error is raised here when the helper has let go (its arrays are the caller's).
    """
    if not (threaded and THREADS):
        return first(check), second(check)
    stop = threading.Event()

    def poll() -> None:
        if stop.is_set():
            raise Cancelled("stopped by the calling thread")

    future: Future[Any] = _helper().submit(second, poll)
    try:
        a = first(check)
        while True:
            try:
                b = future.result(timeout=_WAIT)
                break
            except FutureTimeout:
                check()
    except BaseException:
        stop.set()
        while not future.done():
            try:
                future.result(timeout=_WAIT)
            except BaseException:  # noqa: BLE001, S110 - the first error is the one raised
                pass
        raise
    return a, b
