"""Logic that needs Qt but no window: undo commands, the remesh service, the GUI bench, status
messages (the rest of the window's logic is in ``tests/test_gui_logic.py``, without Qt)."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from testhelpers import small_session

from app.gui.document import Document, append_step
from app.gui.gestures import build_step

P = (0.1, 0.2, 0.9)
D = (0.3, 0.4, 0.0)  # length 0.5, in the view plane
V = (0.0, 0.0, -1.0)


def test_undo_commands_merge_by_key(qapp):
    from PySide6.QtGui import QUndoStack

    from app.gui.commands import SessionCommand

    doc = Document(small_session())
    stack = QUndoStack()
    base = append_step(doc.session, build_step("line", P, D, V))
    stack.push(SessionCommand(doc, base, "add line"))
    for alpha in (0.6, 0.7, 0.8):  # one slider drag
        step = doc.session.steps[1].model_copy(update={"alpha": alpha})
        stack.push(SessionCommand(doc, doc.session.with_steps([doc.session.steps[0], step]),
                                  "edit", merge_key=("edit", (1, "alpha", 0))))
    assert stack.count() == 2 and doc.session.steps[1].alpha == 0.8
    stack.undo()
    assert doc.session.steps[1].alpha == pytest.approx(0.5)
    stack.undo()
    assert len(doc.session.steps) == 1
    stack.redo()
    stack.redo()
    assert doc.session.steps[1].alpha == 0.8


def test_background_jobs_drop_stale_and_cancels_superseded(qtbot):
    from app.gui.jobs import RevisionGate
    from app.gui.qt_jobs import BackgroundJobs

    gate = RevisionGate()
    gate.request(3)
    assert gate.accept(3) and not gate.accept(2)
    gate.cancel()
    assert not gate.accept(3)

    service = BackgroundJobs("test")
    started = threading.Event()

    def slow(progress, cancel):
        started.set()
        while not cancel():
            threading.Event().wait(0.005)
        raise RuntimeError("unreachable: a cancelled job raises RemeshCancelled")

    try:
        with qtbot.waitSignal(service.cancelled, timeout=5000) as blocker:
            service.request(1, slow)
            assert started.wait(5)
            with qtbot.waitSignal(service.finished, timeout=5000) as done:
                service.request(2, lambda progress, cancel: "result-2")
        assert blocker.args == [1], "the superseded job was cancelled"
        assert done.args[0].revision == 2 and done.args[0].result == "result-2"
        # a result for a revision nobody wants any more is dropped, not emitted
        gate_rev = 5
        release = threading.Event()
        service.request(gate_rev, lambda p, c: release.wait(5) and "late")
        service.gate.request(6)  # the document moved on (without a new job)
        with qtbot.waitSignal(service.dropped, timeout=5000) as dropped:
            release.set()
        assert dropped.args == [gate_rev]
        with qtbot.waitSignal(service.failed, timeout=5000) as failed:
            service.request(7, lambda p, c: 1 / 0)
        assert failed.args[0] == 7 and "division" in failed.args[1]
    finally:
        service.shutdown()


def test_gui_bench_reports_every_scene_and_stage(monkeypatch):
    # A shortened run of `marble bench --gui`: the remeshed rose must be the remesher's mesh.
    from app.gui import gui_bench
    from marble_core.session import Remesh

    rose = gui_bench._scene_sessions()[0][1]
    small = rose.model_copy(update={"remesh": Remesh(max_edge=0.1)})
    monkeypatch.setattr(gui_bench, "_scene_sessions", lambda: [
        ("rose", small, "vortex", False), ("rose-remeshed", small, "vortex", True)])
    import app.gui.viewport

    # The remeshed rose is large enough for a proxy; the tessellated one is not.
    rows_of = gui_bench._bench_one

    def bench_one(session, tool, backend, frames, size, remeshed=False):
        monkeypatch.setattr(app.gui.viewport, "LOD_FACES", 600 if remeshed else 10**9)
        return rows_of(session, tool, backend, frames, size, remeshed)

    monkeypatch.setattr(gui_bench, "_bench_one", bench_one)
    from marble_core.session import load_session

    bud = load_session(Path(__file__).resolve().parents[1] / "data" / "sessions"
                       / "fig8-rose-bud.marble.json")  # the release script at a test's cost
    bud = bud.model_copy(update={"remesh": Remesh(max_edge=0.1)})
    doc = gui_bench.run_gui_bench(frames=3, size=(320, 240), backends=("numpy",), quiet=True,
                                  release_session=bud)
    release = doc["release_to_remesh"]
    assert len(release["gestures"]) >= 10 and all(r["jobs"] == 1 for r in release["gestures"])
    refined = [r for r in release["gestures"] if r["refined_seconds"] is not None]
    assert refined and all(0 < r["refined_seconds"] <= r["seconds"] for r in refined)
    rows = {r["scene"]: r for r in doc["gui"]}
    assert set(rows) == {"rose", "rose-remeshed"}
    assert rows["rose-remeshed"]["triangles"] > rows["rose"]["triangles"]
    for r in rows.values():
        assert r["frames"] == 3
        assert set(r["ms"]) == {"deform", "normals", "upload", "gizmos", "render"}
        assert r["frame_ms"] >= sum(r["ms"].values()) * 0.95  # the medians of the phases
        assert r["fps"] == pytest.approx(1000 / r["frame_ms"], rel=0.01)
        assert r["orbit_fps"] > 0 and r["settle_ms"] >= 0
    assert rows["rose"]["proxy_triangles"] is None, "a small mesh is drawn in full"
    assert 0 < rows["rose-remeshed"]["proxy_triangles"] < rows["rose-remeshed"]["triangles"]


def test_remesh_status_message_names_untangled_and_tangled_cores():
    from types import SimpleNamespace

    from app.gui.remesh_state import remesh_message

    plain = SimpleNamespace(splits=10, collapses=3, cores=0, tangled=0)
    assert remesh_message(1.5, plain) == "remeshed in 1.50 s: 10 splits, 3 collapses"
    cored = SimpleNamespace(splits=10, collapses=3, cores=2, tangled=1)
    text = remesh_message(1.5, cored)
    assert "2 singular cores untangled" in text and "1 tangled core left" in text
    one = remesh_message(1.5, SimpleNamespace(splits=1, collapses=0, cores=1, tangled=2))
    assert "1 singular core untangled" in one and "2 tangled cores left" in one
    stopped = remesh_message(2.0, SimpleNamespace(splits=5, collapses=0, cores=0, tangled=0,
                                                  stopped_by_max_vertices=True,
                                                  rest=[None] * 20_000))
    assert stopped.endswith("; stopped at max_vertices (20,000 vertices): edges longer than "
                            "max_edge are left")


