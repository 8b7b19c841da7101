"""Benchmark: what a frame of the real window costs, native viewport against pyvistaqt's.

Opens the main window on the rose demo (1400×900, as a user's window) and times frames of its
viewport: ``still`` (a full frame), ``moving`` (the interactive look of a drag or orbit) and
``moving_without_axes`` (the same with the corner's axes widget off, to show what that widget
costs). Each timed frame is ``render()`` plus the event loop's processing of it, so a
framebuffer that Qt composes afterwards is counted. Every variant runs in its own process, in
turn, ``--runs`` times; the medians are printed as one JSON object::

    {"viewport": [w, h], "native": {"still_ms", "moving_ms", "moving_without_axes_ms"},
     "qopenglwidget": {...}, "ratio_moving": qopenglwidget / native}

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
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _measure(variant: str, frames: int) -> dict[str, object]:
    import numpy as np
    from PySide6.QtWidgets import QApplication

    import app.gui.main_window as mw
    from app.demos import DEMO_SESSION
    from marble_core.session import load_session

    if variant == "qopenglwidget":
        from pyvistaqt import QtInteractor

        mw.NativeInteractor = lambda parent, multi_samples=0: QtInteractor(  # type: ignore
            parent, multi_samples=multi_samples, auto_update=False)
    qapp = QApplication.instance() or QApplication(sys.argv)
    win = mw.MainWindow(load_session(DEMO_SESSION), auto_remesh=False)
    win.resize(1400, 900)
    win.show()
    for _ in range(30):
        qapp.processEvents()
        time.sleep(0.02)
    out: dict[str, object] = {"viewport": list(win.plotter.render_window.GetSize())}

    def timed(label: str) -> None:
        times = []
        for _ in range(frames):
            t0 = time.perf_counter()
            win.plotter.render()
            qapp.processEvents()
            times.append(time.perf_counter() - t0)
        out[label] = round(1e3 * float(np.median(times[3:])), 2)

    timed("still_ms")
    win.view.set_interactive(True)
    timed("moving_ms")
    win.orientation_widget.Off()
    timed("moving_without_axes_ms")
    win.shutdown()
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--child", choices=["native", "qopenglwidget"], help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(_measure(args.child, args.frames)))
        return 0
    variants = ["native"]
    if importlib.util.find_spec("pyvistaqt") is not None:
        variants.append("qopenglwidget")
    rows: dict[str, list[dict[str, object]]] = {v: [] for v in variants}
    env = {**os.environ, "MARBLE_RECOVERY_DIR": tempfile.mkdtemp(prefix="marble-bench-")}
    for _ in range(args.runs):
        for v in variants:  # alternated, so load changes hit both alike
            done = subprocess.run([sys.executable, __file__, "--child", v, "--frames",
                                   str(args.frames)], cwd=ROOT, env=env, capture_output=True,
                                  text=True, timeout=600, check=True)
            rows[v].append(json.loads(done.stdout.strip().splitlines()[-1]))
    result: dict[str, object] = {"viewport": rows["native"][0]["viewport"], "runs": args.runs}
    for v, runs in rows.items():
        result[v] = {k: round(statistics.median(float(r[k]) for r in runs), 2)  # type: ignore
                     for k in ("still_ms", "moving_ms", "moving_without_axes_ms")}
    if "qopenglwidget" in result:
        result["ratio_moving"] = round(result["qopenglwidget"]["moving_ms"]  # type: ignore
                                       / result["native"]["moving_ms"], 2)  # type: ignore
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
