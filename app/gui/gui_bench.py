"""``marble bench --gui``: a scripted drag and orbit, frame by frame, in an off-screen window.

For the rose demo as opened (its tessellation), the rose after the background remesh (what the
user drags on once it has landed) and a 300k-triangle scene (the rose at a finer tessellation), a
new vortex (rose) or line (300k) is dragged over 40 frames exactly as the window does it: pick
on press, then per frame the incremental evaluation of the dragged step only (of the
level-of-detail proxy's vertices when the mesh has one), normals, the upload into VTK, the gizmos
and a render in the one look. Reported per frame (median milliseconds): ``deform``, ``normals``,
``upload``, ``gizmos``, ``render``, the whole frame (``frame_ms``, what the user waits for) and
the resulting frames per second; ``settle_ms``, the full frame drawn when the mouse pauses; and
``orbit_ms`` / ``orbit_fps``, a camera orbit's frames.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from typing import Any

__all__ = ["run_gui_bench", "run_release_bench", "main"]


def _scene_sessions() -> list[tuple[str, Any, str, bool]]:
    """(label, session, dragged tool, drag on the remeshed model) of each scene."""
    from app.demos import DEMO_SESSION
    from marble_core.session import Remesh, load_session

    rose = load_session(DEMO_SESSION)
    big = rose.model_copy(update={"remesh": Remesh(max_edge=0.0108)})
    return [("rose", rose, "vortex", False), ("rose-remeshed", rose, "vortex", True),
            ("rose-300k", big, "line", False)]


def _bench_one(session: Any, tool: str, backend: Any, frames: int, size: tuple[int, int],
               remeshed: bool = False) -> dict[str, Any]:
    import numpy as np
    import pyvista as pv

    from .engine import SceneEngine
    from .gestures import default_settings
    from .interaction import DragController
    from .viewport import MeshView

    engine = SceneEngine(backend)
    engine.set_session(session)
    if remeshed:  # as the window applies a background remesh result
        from .remesh_state import remesh_job

        snapshot = engine.remesh_input()
        res = remesh_job(snapshot)(lambda fraction, message: None, lambda: False)
        engine.apply_remesh(res.rest, res.faces, res.owner, snapshot["key"])
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    try:
        view = MeshView(plotter)
        view.set_mesh(engine.points, engine.faces, engine.colors, engine.normals,
                      closed=engine.closed_faces,
                      embedded=engine.cullable_faces())
        view.apply_view(session.view)
        view.set_ground(np.array([engine.rest.min(axis=0), engine.rest.max(axis=0)]))
        plotter.show(auto_close=False, interactive=False)  # realise the off-screen window
        view.render()
        settings = default_settings()
        controller = DragController(view, engine, lambda step: None, lambda: settings)
        controller.kind = tool
        w, h = size
        x0, y0 = w // 2, h // 2
        controller.press(x0, y0)
        for i in range(3):  # warm-up: kernel launches, first VTK upload, the proxy's build
            controller.move(x0 + 10 + i, y0)
        controller.frames.clear()
        whole = []
        for i in range(frames):
            controller.move(x0 + 12 + 4 * i, y0 + 1.5 * i)
            whole.append(controller.last_frame_ms)
        proxy_faces = view.proxy_faces
        t0 = time.perf_counter()
        controller.settle()  # the mouse pauses: the whole mesh, the whole preview
        settle_ms = (time.perf_counter() - t0) * 1e3
        controller.cancel()
        rows = [f.as_dict() for f in controller.frames[:frames]]
        # A camera orbit, as the trackball style drives it: interactive, one render a move.
        view.set_interactive(True)
        orbit = []
        for _ in range(frames):
            plotter.camera.azimuth += 2.0
            orbit.append(view.render() * 1e3)
        view.set_interactive(False)
    finally:
        plotter.close()
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    frame = statistics.median(whole)
    orbit_ms = statistics.median(orbit)
    return {
        "vertices": engine.n_vertices,
        "triangles": engine.n_faces,
        "proxy_triangles": proxy_faces,
        "tool": tool,
        "backend": engine.backend_name,
        "device": engine.device_name,
        "frames": len(rows),
        "ms": {k: round(v, 2) for k, v in med.items()},
        "frame_ms": round(frame, 2),
        "fps": round(1000.0 / frame, 1) if frame else None,
        "fps_without_render": round(1000.0 / (frame - med["render"]), 1)
        if frame > med["render"] else None,
        "settle_ms": round(settle_ms, 1),
        "orbit_ms": round(orbit_ms, 2),
        "orbit_fps": round(1000.0 / orbit_ms, 1) if orbit_ms else None,
    }


#: The scripted gestures of :func:`run_release_bench`: (tool, drag in units of the radius).
GESTURES = [("line", 0.5), ("comb", 0.4), ("shell", 0.3), ("vortex", 0.3), ("wave", 0.2),
            ("weld", 0.4), ("line", 0.3), ("comb", 0.3), ("vortex", 0.25), ("wave", 0.15),
            ("object", 0.3)]


def run_release_bench(session: Any = None, backend: Any = None) -> dict[str, Any]:
    """Release → remeshed model, for a scripted session of gestures on the rose.

    Each gesture of :data:`GESTURES` (ten tool gestures of every type, then a primitive) is
    built as a drag makes it (pressed on the model's surface, seen from outside), committed as
    the window commits it, and the background remesh job run and applied; ``seconds`` is the
    time from the release to the remeshed model in the engine (the viewport's upload and render,
    timed by :func:`run_gui_bench`, come on top), ``refined_seconds`` to its first refinement
    shown in the engine (None when the remesh split nothing). Then every step is undone and
    redone once: ``undo_seconds`` / ``redo_seconds`` to a revision whose remesh is cached, with
    ``jobs`` the remesh jobs that needed (0 when the cache served it).
    """
    import queue
    import threading
    import time

    import numpy as np

    from app.demos import DEMO_SESSION
    from marble_core.evaluate import NumpyBackend
    from marble_core.meshutil import vertex_normals
    from marble_core.session import load_session

    from ..backends import WorkerBackend, resolve_backend
    from .document import append_step
    from .engine import SceneEngine
    from .gestures import DEFAULTS, build_step, centres_swirl, surface_clearance
    from .remesh_state import remesh_job

    session = session or load_session(DEMO_SESSION)
    if backend is None:  # as the window chooses it
        backend = resolve_backend("auto")[0]
    engine = SceneEngine(backend)
    worker = WorkerBackend(backend)  # as the window's remesh worker deforms new points

    refined_at: list[float] = []

    def show(s: Any) -> tuple[float, int]:
        t0 = time.perf_counter()
        refined_at.clear()
        engine.set_session(s)
        snap = engine.remesh_input()
        jobs = 0
        if snap["objects"]:
            # As the window runs it: the job on a worker thread, its first refinement and its
            # result applied on this one (the refinement's apply overlaps the job's rest).
            handed: queue.Queue[tuple[str, Any]] = queue.Queue()
            job = remesh_job(snap, worker, lambda r: handed.put(("refined", r)))

            def work() -> None:
                try:
                    handed.put(("result", job(lambda f, m: None, lambda: False)))
                except BaseException as exc:  # noqa: BLE001 - re-raised on this thread
                    handed.put(("error", exc))

            threading.Thread(target=work, name="remesh-bench", daemon=True).start()
            while True:
                what, r = handed.get()
                if what == "error":
                    raise r
                engine.apply_remesh(r.rest, r.faces, r.owner, snap["key"],
                                    snap["remeshed_for"], refined_only=what == "refined")
                if what == "result":
                    break
                refined_at.append(time.perf_counter() - t0)
            jobs = 1
        return time.perf_counter() - t0, jobs

    show(session)  # the opened model, remeshed
    rng = np.random.default_rng(7)
    # Each gesture is pressed where a point of the opened model's rest tessellation is now, so
    # the script is the same whatever the remesher did before it (an index into the remeshed
    # mesh would follow every change of the remesher or of float32 rounding elsewhere).
    base = engine.scene.rest_mesh()
    anchors = rng.choice(len(base.rest), len(GESTURES), replace=False)
    history = [session]
    rows = []
    for (kind, length), anchor in zip(GESTURES, anchors, strict=True):
        scene = engine.scene  # of history[-1], as shown
        # Pressed, viewed and sized on the opened tessellation as the history deforms it now,
        # not on the remeshed mesh shown: then no remesher change alters the script's tools
        # (the view along the nearest remeshed vertex's normal did, and every later gesture).
        points = NumpyBackend().deform(scene.tools, base.rest, base.birth)
        normals = vertex_normals(points, base.faces)
        radius = float(np.linalg.norm(np.ptp(points, axis=0))) / 2
        press, view = points[anchor], -normals[anchor]
        drag = np.cross(view, rng.normal(size=3))
        drag *= length * radius / np.linalg.norm(drag)
        step = build_step(kind, press, drag, view, scene_radius=radius,
                          drop_index=len(engine.scene.objects),
                          clearance=surface_clearance(points, base.faces)
                          if centres_swirl(kind, DEFAULTS.get(kind, {})) else None)
        history.append(append_step(history[-1], step))
        seconds, jobs = show(history[-1])
        rows.append({"gesture": kind, "seconds": round(seconds, 3),
                     "refined_seconds": round(refined_at[0], 3) if refined_at else None,
                     "jobs": jobs, "vertices": engine.n_vertices})
    undo, redo = [], []
    for s in reversed(history[:-1]):
        undo.append(show(s))
    for s in history[1:]:
        redo.append(show(s))
    return {
        "scene": "fig8-rose", "gestures": rows,
        "max_seconds": max(r["seconds"] for r in rows),
        "max_refined_seconds": max((r["refined_seconds"] for r in rows
                                    if r["refined_seconds"] is not None), default=None),
        "undo_seconds": round(max(t for t, _ in undo), 3),
        "undo_jobs": sum(j for _, j in undo),
        "redo_seconds": round(max(t for t, _ in redo), 3),
        "redo_jobs": sum(j for _, j in redo),
        "target_seconds": 1.0, "target_undo_seconds": 0.1,
    }


def run_gui_bench(frames: int = 40, size: tuple[int, int] = (1024, 768),
                  backends: tuple[str, ...] = ("auto", "numpy"), quiet: bool = False,
                  release_session: Any = None) -> dict[str, Any]:
    """Run the scripted drags; returns (and unless ``quiet`` prints) the JSON document.

    ``release_session``: the session of the release-to-remesh script (default the rose demo).
    """
    from marble_core.render import prepare_vtk_environment

    prepare_vtk_environment()
    from app.backends import resolve_backend

    resolved = []
    for name in backends:
        backend, notice = resolve_backend(name)
        if any(b.name == backend.name for b in resolved):
            continue
        resolved.append(backend)
    results = []
    for label, session, tool, remeshed in _scene_sessions():
        for backend in resolved:
            row = _bench_one(session, tool, backend, frames, size, remeshed)
            row["scene"] = label
            results.append(row)
    doc = {"gui": results, "window": list(size), "multisampling": 0, "target_fps": 30,
           "release_to_remesh": run_release_bench(release_session)}
    if not quiet:
        print(json.dumps(doc, indent=2))
    return doc


def main() -> int:
    """Entry point: ``python -m app.gui.gui_bench``."""
    run_gui_bench()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
