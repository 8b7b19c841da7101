"""Benchmark: adaptive remeshing to convergence vs ONE iteration of pymeshlab's isotropic remesh.

Prints JSON ``{"remesh": [{"case", "faces_in", "faces_out", "passes", "seconds",
"reference_seconds", "converged"}]}``. pymeshlab is a benchmark-only extra
(``pip install pymeshlab``); without it ``reference_seconds`` is null.

Usage: ``python benchmarks/bench_remesh.py [--cases rose,bunny] [--max-passes N]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from marble_core.evaluate import NumpyBackend  # noqa: E402
from marble_core.remesh import RemeshSettings, remesh, remesh_scene  # noqa: E402

BUNNY = "/work/shared/models/bunny-closed.obj"


def reference_seconds(vertices: np.ndarray, faces: np.ndarray, max_edge: float) -> float | None:
    """One iteration of pymeshlab's isotropic explicit remeshing at target length max_edge."""
    try:
        import pymeshlab
    except ImportError:
        return None
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int32)))
    value = getattr(pymeshlab, "PureValue", None) or pymeshlab.AbsoluteValue
    start = time.perf_counter()
    ms.meshing_isotropic_explicit_remeshing(iterations=1, targetlen=value(max_edge))
    return time.perf_counter() - start


def rose_case(max_passes: int) -> dict:
    from marble_core.scene import Scene
    from marble_core.session import load_session

    scene = Scene.from_session(load_session(
        os.path.join(ROOT, "assets", "sessions", "fig8-rose.marble.json")))
    mesh = scene.evaluate()
    res = remesh_scene(scene, mesh=mesh, max_passes=max_passes)
    ref = reference_seconds(mesh.points, mesh.faces, scene.max_edge)
    return _row("fig8-rose", mesh.faces, res, ref)


def bunny_case(max_passes: int) -> dict:
    from marble_core.mesh_io import read_mesh
    from marble_core.tools import Vortex

    m = read_mesh(BUNNY)
    v, f = m.vertices, m.faces
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    tools = [Vortex(point=tuple(v.mean(0)), direction=(0, 1, 0), radius=0.3 * diag, alpha=1.0,
                    lam=0.3, shape="cylindrical")]
    be = NumpyBackend()
    d = be.deform(tools, v)
    settings = RemeshSettings(max_edge=0.02 * diag)
    res = remesh(v, d, f, np.zeros(len(v), np.int32), lambda p, o: be.deform(tools, p),
                 settings, max_passes=max_passes)
    ref = reference_seconds(d, f, settings.max_edge)
    return _row("bunny-closed + cylindrical vortex", f, res, ref)


def _row(case, faces_in, res, ref) -> dict:
    return {
        "case": case,
        "faces_in": int(len(faces_in)),
        "faces_out": int(len(res.faces)),
        "passes": res.passes,
        "seconds": round(res.seconds, 4),
        "reference_seconds": None if ref is None else round(ref, 4),
        "converged": res.converged,
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cases", default="rose,bunny")
    ap.add_argument("--max-passes", type=int, default=50)
    args = ap.parse_args(argv)
    rows = []
    cases = {"rose": rose_case, "bunny": bunny_case}
    for name in args.cases.split(","):
        rows.append(cases[name](args.max_passes))
    print(json.dumps({"remesh": rows}, indent=2))


if __name__ == "__main__":
    main()
