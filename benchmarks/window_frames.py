"""Benchmark: what a frame of the real window costs, native viewport against pyvistaqt's.

Opens the main window on the rose demo (1400×900, as a user's window) and times frames of its
viewport: ``still`` (a full frame), ``moving`` (the interactive look of a drag or orbit, drawn at
the viewport's moving resolution), ``moving_full_res`` (the same at full resolution) and
``moving_without_axes`` (moving, with the corner's axes gizmo hidden, to show what it costs).
Each timed frame is ``render()`` plus the event loop's processing of it, so a framebuffer that
Qt composes afterwards is counted. Every variant runs in its own process, in
turn, ``--runs`` times; the medians are printed as one JSON object::

    {"viewport": [w, h], "native": {"still_ms", "moving_ms", "moving_full_res_ms",
                                    "moving_without_axes_ms"},
     "qopenglwidget": {...}, "ratio_moving": qopenglwidget / native}

With ``xdotool`` installed each run also drags a vortex by real pointer events and reports
``drag_frame_ms`` (median interval between drawn frames) and ``drag_fps``, then orbits the
camera with the middle button the same way (``orbit_frame_ms``, ``orbit_fps``).

The ``qopenglwidget`` variant (pyvistaqt's ``QtInteractor``, what the window used before) runs
only where pyvistaqt is installed. It needs a display: run it under ``xvfb-run``.

Usage::

    xvfb-run -a -s "-screen 0 1600x1000x24" python benchmarks/window_frames.py [--runs 3]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _measure(variant: str, frames: int, scene: str = "rose") -> dict[str, object]:
    import numpy as np
    from PySide6.QtWidgets import QApplication

    import app.gui.main_window as mw
    from app.demos import DEMO_SESSION
    from marble_core.session import Remesh, load_session

    if variant == "qopenglwidget":
        from pyvistaqt import QtInteractor

        mw.NativeInteractor = lambda parent, multi_samples=0: QtInteractor(  # type: ignore
            parent, multi_samples=multi_samples, auto_update=False)
    qapp = QApplication.instance() or QApplication(sys.argv)
    session = load_session(DEMO_SESSION)
    if scene == "rose-300k":  # the rose tessellated finely: about 300k triangles on screen
        session = session.model_copy(update={"remesh": Remesh(max_edge=0.0108)})
    win = mw.MainWindow(session, auto_remesh=False)
    win.resize(1400, 900)
    win.show()
    for _ in range(30):
        qapp.processEvents()
        time.sleep(0.02)
    out: dict[str, object] = {"viewport": list(win.plotter.render_window.GetSize()),
                              "triangles": int(win.engine.n_faces)}

    scale = getattr(win.plotter, "set_render_scale", None)
    axes = getattr(win, "axes", None)

    def look(name: str) -> None:
        """Set up one of the timed looks (still, or a moving frame with one thing changed)."""
        win.view.set_interactive(name != "still_ms")
        if scale is not None:
            scale(1.0 if name in ("still_ms", "moving_full_res_ms") else win.view.moving_scale)
        if axes is not None:
            axes.set_enabled(name != "moving_without_axes_ms")

    # Round robin, a few frames of each look at a time: a drift of the host's load (or of the
    # caches) then falls on every look alike, not on whichever was timed last.
    names = ("still_ms", "moving_ms", "moving_full_res_ms", "moving_without_axes_ms")
    times: dict[str, list[float]] = {name: [] for name in names}
    for _ in range(max(frames // 4, 2)):
        for name in names:
            look(name)
            for k in range(5):
                t0 = time.perf_counter()
                win.plotter.render()
                qapp.processEvents()
                if k:  # the first frame of a look pays for switching to it
                    times[name].append(time.perf_counter() - t0)
    for name in names:
        out[name] = round(1e3 * float(np.median(times[name])), 2)
    look("still_ms")
    if shutil.which("xdotool"):
        out.update(_xdotool_drag(qapp, win))
    win.shutdown()
    return out


def _xdotool_drag(qapp: Any, win: Any) -> dict[str, float]:
    """A vortex dragged, then the camera orbited (middle button), by real X pointer events
    (``xdotool``, 200 moves 12 ms apart each), as a user's hand does it: the median interval
    between the frames the window drew, for each."""
    win.set_tool("vortex")
    out = _pointer_frames(qapp, win, ["click", "1", "sleep", "0.3"], "1", camera=False)
    out = {"drag_frame_ms": out["frame_ms"], "drag_fps": out["fps"]}
    orbit = _pointer_frames(qapp, win, [], "2", camera=True)
    out.update({"orbit_frame_ms": orbit["frame_ms"], "orbit_fps": orbit["fps"]})
    return out


def _pointer_frames(qapp: Any, win: Any, before: list[str], button: str, *, camera: bool
                    ) -> dict[str, float]:
    """Frames drawn while ``xdotool`` presses ``button`` and moves the pointer: tool-drag
    frames (the window's ``frame_rendered``) or, for the camera, every render of the window."""
    import numpy as np

    stamps: list[float] = []

    def stamp(*_: Any) -> None:
        stamps.append(time.perf_counter())

    rw = win.plotter.render_window
    tag = rw.AddObserver("EndEvent", stamp) if camera else win.frame_rendered.connect(stamp)
    centre = win.plotter.mapToGlobal(win.plotter.rect().center())
    x, y = centre.x() - 150, centre.y()
    cmd = ["xdotool", "mousemove", str(x), str(y), *before,
           "mousemove", str(x), str(y), "mousedown", button, "sleep", "0.2"]
    for i in range(1, 201):
        cmd += ["mousemove", str(x + (i * 3) % 300), str(y + i % 7), "sleep", "0.012"]
    cmd += ["sleep", "0.3", "mouseup", button, "sleep", "0.3"]
    proc = subprocess.Popen(cmd)
    deadline = time.perf_counter() + 60
    while proc.poll() is None and time.perf_counter() < deadline:
        qapp.processEvents()
    proc.wait(10)
    if camera:
        rw.RemoveObserver(tag)
    else:
        win.frame_rendered.disconnect(stamp)
    gaps = np.diff(stamps)
    gaps = gaps[gaps < 0.5]  # the press's and release's pauses are no moving frames
    ms = 1e3 * float(np.median(gaps)) if len(gaps) else float("nan")
    return {"frame_ms": round(ms, 2), "fps": round(1e3 / ms, 1)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--scene", choices=["rose", "rose-300k"], default="rose",
                        help="the rose demo as opened (23k triangles) or finely tessellated "
                             "(about 300k)")
    parser.add_argument("--child", choices=["native", "qopenglwidget"], help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(_measure(args.child, args.frames, args.scene)))
        return 0
    variants = ["native"]
    if importlib.util.find_spec("pyvistaqt") is not None:
        variants.append("qopenglwidget")
    rows: dict[str, list[dict[str, object]]] = {v: [] for v in variants}
    env = {**os.environ, "MARBLE_RECOVERY_DIR": tempfile.mkdtemp(prefix="marble-bench-")}
    for _ in range(args.runs):
        for v in variants:  # alternated, so load changes hit both alike
            cmd = [sys.executable, __file__, "--child", v, "--frames", str(args.frames),
                   "--scene", args.scene]
            done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                                  timeout=600, check=True)
            rows[v].append(json.loads(done.stdout.strip().splitlines()[-1]))
    result: dict[str, object] = {"viewport": rows["native"][0]["viewport"], "runs": args.runs,
                                 "scene": args.scene,
                                 "triangles": rows["native"][0]["triangles"]}
    for v, runs in rows.items():
        result[v] = {k: round(statistics.median(float(r[k]) for r in runs), 2)  # type: ignore
                     for k in ("still_ms", "moving_ms", "moving_full_res_ms",
                               "moving_without_axes_ms", "drag_frame_ms", "drag_fps",
                               "orbit_frame_ms", "orbit_fps")
                     if all(k in r for r in runs)}
    if "qopenglwidget" in result:
        result["ratio_moving"] = round(result["qopenglwidget"]["moving_ms"]  # type: ignore
                                       / result["native"]["moving_ms"], 2)  # type: ignore
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
