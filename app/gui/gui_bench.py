"""``marble bench --gui``: a scripted drag, frame by frame, in an off-screen window.

For the rose demo as opened (its tessellation), the rose after the background remesh (what the
user drags on once it has landed) and a 300k-triangle scene (the rose at a finer tessellation), a
new vortex (rose) or line (300k) is dragged over 40 frames exactly as the window does it: pick
on press, then per frame the incremental evaluation of the dragged step only, vectorised
normals, the upload into VTK and a render without multisampling. Reported per frame (median
milliseconds): ``deform``, ``normals``, ``upload``, ``render``, their total and the resulting
frames per second, with and without the render.
"""

from __future__ import annotations

import json
import statistics
import sys
from typing import Any

__all__ = ["run_gui_bench", "main"]


def _scene_sessions() -> list[tuple[str, Any, str, bool]]:
    """(label, session, dragged tool, drag on the remeshed model) of each scene."""
    from marble_core.session import Remesh, load_session

    from .app import DEMO_SESSION

    rose = load_session(DEMO_SESSION)
    big = rose.model_copy(update={"remesh": Remesh(max_edge=0.0108)})
    return [("rose", rose, "vortex", False), ("rose-remeshed", rose, "vortex", True),
            ("rose-300k", big, "line", False)]


def _bench_one(session: Any, tool: str, backend: Any, frames: int, size: tuple[int, int],
               remeshed: bool = False) -> dict[str, Any]:
    import pyvista as pv

    from .engine import SceneEngine
    from .gestures import default_settings
    from .interaction import DragController
    from .viewport import MeshView

    engine = SceneEngine(backend)
    engine.set_session(session)
    if remeshed:  # as the window applies a background remesh result
        from .worker import _remesh_payload, _run_remesh

        snapshot = engine.remesh_input()
        res = _run_remesh(_remesh_payload(snapshot))
        engine.apply_remesh(res.rest, res.faces, res.owner, snapshot["key"])
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    try:
        view = MeshView(plotter, multi_samples=4)
        view.set_mesh(engine.points, engine.faces, engine.colors, engine.normals)
        view.apply_view(session.view)
        plotter.show(auto_close=False, interactive=False)  # realise the off-screen window
        view.render()
        settings = default_settings()
        controller = DragController(view, engine, lambda step: None, lambda: settings)
        controller.kind = tool
        w, h = size
        x0, y0 = w // 2, h // 2
        controller.press(x0, y0)
        for i in range(3):  # warm-up: kernel launches, first VTK upload of a new size
            controller.move(x0 + 10 + i, y0)
        controller.frames.clear()
        for i in range(frames):
            controller.move(x0 + 12 + 4 * i, y0 + 1.5 * i)
        controller.cancel()
        rows = [f.as_dict() for f in controller.frames]
    finally:
        plotter.close()
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    total = sum(med.values())
    return {
        "vertices": engine.n_vertices,
        "triangles": engine.n_faces,
        "tool": tool,
        "backend": engine.backend_name,
        "device": engine.device_name,
        "frames": len(rows),
        "ms": {k: round(v, 2) for k, v in med.items()},
        "total_ms": round(total, 2),
        "fps": round(1000.0 / total, 1) if total else None,
        "fps_without_render": round(1000.0 / (total - med["render"]), 1)
        if total > med["render"] else None,
    }


def run_gui_bench(frames: int = 40, size: tuple[int, int] = (1024, 768),
                  backends: tuple[str, ...] = ("auto", "numpy"), quiet: bool = False
                  ) -> dict[str, Any]:
    """Run the scripted drags; returns (and unless ``quiet`` prints) the JSON document."""
    from marble_core.render import _prepare_vtk_environment

    _prepare_vtk_environment()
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
    doc = {"gui": results, "window": list(size), "multisampling_during_drag": 0,
           "target_fps_rose": 20}
    if not quiet:
        print(json.dumps(doc, indent=2))
    return doc


def main() -> int:
    """Entry point: ``python -m app.gui.gui_bench``."""
    run_gui_bench()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
