"""The GUI's Qt-free machinery: background job lanes, child processes, Play and the remesh
decisions (no display needed)."""

from __future__ import annotations

import os
import threading
import time
from types import SimpleNamespace

import pytest
from testhelpers import child_die, child_double, child_fail, child_niceness, child_sleep

from app.gui.jobs import ChildProcess, JobCancelled, JobLane, JobOutcome
from app.gui.playback import Frame, Playback
from app.gui.remesh_state import Phase, RemeshTracker, Verdict


class Recorder:
    """A lane's ``deliver``: collects ``(status, revision, payload)``."""

    def __init__(self) -> None:
        self.events: list[tuple[str, int, object]] = []
        self.cond = threading.Condition()

    def __call__(self, status: str, revision: int, payload: object, _s: float) -> None:
        with self.cond:
            self.events.append((status, revision, payload))
            self.cond.notify_all()

    def wait_for(self, n: int, timeout: float = 10.0) -> list[tuple[str, int, object]]:
        with self.cond:
            assert self.cond.wait_for(lambda: len(self.events) >= n, timeout), self.events
            return list(self.events)


def blocking(gate: threading.Event, result: object, started: threading.Event | None = None):
    def job(progress, cancel):
        if started is not None:
            started.set()
        while not gate.wait(0.005):
            if cancel():
                raise JobCancelled()
        return result
    return job


def test_replace_cancels_the_running_job_and_drops_stale_results():
    rec = Recorder()
    lane = JobLane("t", rec)
    try:
        started, never = threading.Event(), threading.Event()
        lane.request(1, blocking(never, "one", started))
        assert started.wait(5)
        lane.request(2, lambda p, c: "two")
        events = rec.wait_for(2)
        assert events == [("cancelled", 1, None), ("ok", 2, "two")]
        release = threading.Event()
        lane.request(3, blocking(release, "three"))
        lane.gate.request(4)  # the document moved on, without a new job
        release.set()
        assert rec.wait_for(3)[2] == ("dropped", 3, None)
        lane.request(5, lambda p, c: 1 / 0)
        status, rev, message = rec.wait_for(4)[3]
        assert (status, rev) == ("failed", 5) and "division by zero" in str(message)
        assert "\n" not in str(message)
    finally:
        lane.shutdown()


def test_finish_lets_the_running_job_finish_and_runs_only_the_newest_waiting_one():
    rec = Recorder()
    lane = JobLane("t", rec, policy="finish")
    try:
        started, release = threading.Event(), threading.Event()
        lane.request(1, blocking(release, "one", started))
        assert started.wait(5)
        lane.request(2, lambda p, c: "two")
        lane.request(3, lambda p, c: "three")
        assert lane.busy
        release.set()
        events = rec.wait_for(3)
        assert events == [("ok", 1, "one"), ("cancelled", 2, None), ("ok", 3, "three")]
        assert lane.wait_idle(5) and not lane.busy
        # cancel() does stop a running job under "finish" too
        started.clear()
        lane.request(4, blocking(threading.Event(), "four", started))
        assert started.wait(5)
        lane.cancel()
        assert rec.wait_for(4)[3] == ("cancelled", 4, None)
    finally:
        lane.shutdown()


def test_progress_start_and_acknowledged_outcomes():
    rec = Recorder()
    seen: list[tuple] = []
    lane = JobLane("t", rec, on_start=lambda r: seen.append(("start", r)),
                   on_progress=lambda r, f, m: seen.append((r, f, m)), acknowledged=True)
    try:
        def job(progress, cancel):
            progress(0.25, "a quarter")
            return "ok"
        lane.request(7, job)
        rec.wait_for(1)
        assert seen == [("start", 7), (7, 0.25, "a quarter")]
        assert lane.busy, "an outcome not yet handled keeps the lane busy"
        lane.acknowledge()
        assert not lane.busy
        gate = threading.Event()
        lane.request(8, blocking(gate, "x"))
        assert not lane.wait_idle(0.2), "a job still runs"
        gate.set()
        assert lane.wait_idle(5)
    finally:
        lane.shutdown()
    with pytest.raises(ValueError, match="unknown policy"):
        JobLane("t", rec, policy="sometimes")  # type: ignore[arg-type]


def test_a_child_process_stays_warm_reports_and_restarts_after_cancel_or_death():
    child = ChildProcess("test")
    try:
        steps: list[tuple[float, str]] = []
        assert child.call(child_double, (21,), cancel=lambda: False,
                          on_progress=lambda f, m: steps.append((f, m))) == 42
        assert steps == [(0.5, "half"), (1.0, "done")]
        pid = child.pid
        assert pid is not None and child.call(child_double, (1,), cancel=lambda: False) == 2
        assert child.pid == pid, "the same process serves the next call"
        with pytest.raises(RuntimeError, match="ValueError: bad input"):
            child.call(child_fail, ("bad input",), cancel=lambda: False)
        t0 = time.monotonic()
        deadline = t0 + 0.3
        with pytest.raises(JobCancelled):
            child.call(child_sleep, (30,), cancel=lambda: time.monotonic() > deadline)
        assert time.monotonic() - t0 < 10, "cancelling terminates the child"
        assert child.pid is None
        with pytest.raises(RuntimeError, match="exited with code 3"):
            child.call(child_die, (3,), cancel=lambda: False)
        assert child.call(child_double, (2,), cancel=lambda: False) == 4
        assert child.pid not in (None, pid), "a fresh process after the cancel and the crash"
    finally:
        child.close()
    assert child.pid is None


def test_a_child_process_yields_to_the_window():
    """The background child runs at a lower priority than the window (a drag's frames first
    where both want the cores)."""
    from app.gui.jobs import CHILD_NICENESS

    child = ChildProcess("test")
    try:
        assert child.call(child_niceness, (), cancel=lambda: False) == min(
            os.nice(0) + CHILD_NICENESS, 19)
    finally:
        child.close()


def test_playback_grows_every_step_and_follows_a_shrinking_history():
    play = Playback(frames_per_step=3)
    assert not play.start(0) and not play.playing
    assert play.start(2)
    frames = [play.tick(2) for _ in range(7)]
    assert frames == [Frame(1, 1 / 3), Frame(1, 2 / 3), Frame(1, 1.0),
                      Frame(2, 1 / 3), Frame(2, 2 / 3), Frame(2, 1.0), None]
    assert not play.playing and play.tick(2) is None
    play.start(3)
    play.tick(3), play.tick(3), play.tick(3)
    assert play.tick(1) is None, "the history lost its second step: Play ends"
    play.start(5)
    assert play.stop() and not play.stop()
    with pytest.raises(ValueError):
        Playback(0)


def outcome(rev: int) -> JobOutcome:
    return JobOutcome(rev, SimpleNamespace(), 0.1)


def decide(tracker: RemeshTracker, rev: int, **kw) -> Verdict:
    args = {"document_revision": 5, "dragging": False, "playing": False, "drag_step": None,
            "topology_key": "k"}
    args.update(kw)
    return tracker.verdict(outcome(rev), **args)


def test_the_remesh_tracker_applies_holds_and_drops_committed_results():
    t = RemeshTracker()
    t.started(5, "k")
    assert t.phase is Phase.COMMITTED
    assert decide(t, 5) is Verdict.APPLY and t.phase is Phase.IDLE
    t.started(4, "k")
    assert decide(t, 4) is Verdict.DROP, "the document moved on to 5"
    t.started(5, "k", {"0": "h"})
    assert decide(t, 5, dragging=True) is Verdict.HOLD and t.phase is Phase.HELD
    preview = t.started_preview("k2", {}, step="vortex")  # the drag's pause meanwhile
    assert preview.revision < 0 and t.phase is Phase.PREVIEW
    held = t.release()
    assert held is not None and held.revision == 5 and t.release() is None
    ticket = t.ticket_of(5)
    assert ticket is not None and ticket.remeshed_for == {"0": "h"}, "the held result's ticket"
    assert decide(t, 5) is Verdict.APPLY
    t.started(5, "k")
    assert decide(t, 5, playing=True) is Verdict.HOLD
    t.release()
    assert decide(t, 5, document_revision=6) is Verdict.DROP, "an edit during Play"


def test_the_remesh_tracker_previews_caches_and_drops_drag_results():
    t = RemeshTracker()
    a = t.started_preview("k", {}, step="A")
    b = t.started_preview("k", {}, step="B")
    assert b.revision < a.revision < 0
    assert decide(t, a.revision, dragging=True, drag_step="A") is Verdict.DROP, "superseded"
    t.started_preview("k", {}, step="B")
    c = t.ticket
    assert c is not None
    assert decide(t, c.revision, dragging=True, drag_step="B") is Verdict.PREVIEW
    d = t.started_preview("k", {}, step="B")
    assert decide(t, d.revision, dragging=True, drag_step="C") is Verdict.DROP, "moved on"
    e = t.started_preview("k", {}, step="B")
    assert decide(t, e.revision, topology_key="k") is Verdict.CACHE, "released there"
    f = t.started_preview("k", {}, step="B")
    assert decide(t, f.revision, topology_key="other") is Verdict.DROP, "released elsewhere"
    assert t.is_current(f.revision, 5) and t.is_current(5, 5) and not t.is_current(4, 5)
    t.ended("dropped", f.revision, busy=False)
    assert t.log[-1] == ("dropped", f.revision) and t.phase is Phase.IDLE
