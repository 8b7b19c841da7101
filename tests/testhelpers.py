"""Helpers shared by the whole suite (the GUI tests' and the rest): plain functions, no fixtures."""

from __future__ import annotations

from marble_core.session import ObjectStep, Remesh, Session, SphereShape

__all__ = ["child_die", "child_double", "child_fail", "child_sleep", "small_session"]


def small_session(max_edge: float = 0.2) -> Session:
    """One unit sphere, coarsely tessellated (a few hundred vertices)."""
    return Session.new(
        [ObjectStep(shape=SphereShape(center=(0, 0, 0), radius=1.0), color="#d94f70",
                    name="ball")],
        metadata={"title": "Test"},
        remesh=Remesh(max_edge=max_edge),
    )


# -- calls for app.gui.jobs.ChildProcess (module level: a spawned child imports them) ---------


def child_double(x: float, send) -> float:
    """Report two progress steps, then return ``2 * x``."""
    send("progress", 0.5, "half")
    send("progress", 1.0, "done")
    return 2 * x


def child_niceness(send) -> int:
    """The child's niceness (``os.nice(0)``)."""
    import os

    return os.nice(0)


def child_fail(message: str, send) -> None:
    """Raise ``ValueError(message)`` in the child."""
    raise ValueError(message)


def child_sleep(seconds: float, send) -> float:
    """Sleep ``seconds`` (a call to cancel)."""
    import time

    time.sleep(seconds)
    return seconds


def child_die(code: int, send) -> None:
    """End the child at once with exit ``code`` (a crash)."""
    import os

    os._exit(code)
