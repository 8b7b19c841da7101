"""The level-of-detail proxy (app.gui.lod) and the engine's evaluation of its vertices.

No display needed: the proxy is arrays, and the engine is Qt-free.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from app.gui.engine import SceneEngine
from app.gui.lod import PROXY_FACES, Proxy, ProxyBuilder, simplify
from marble_core.evaluate import NumpyBackend
from marble_core.primitives import icosphere
from marble_core.session import Remesh, load_session
from marble_core.tools import Line, Vortex, Weld

SESSIONS = Path(__file__).resolve().parents[1] / "assets" / "sessions"


def _engine(name: str, max_edge: float | None = None) -> SceneEngine:
    session = load_session(SESSIONS / f"{name}.marble.json")
    if max_edge is not None:
        session = session.model_copy(update={"remesh": Remesh(max_edge=max_edge)})
    engine = SceneEngine(NumpyBackend())
    engine.set_session(session)
    return engine


@pytest.fixture(scope="module")
def rose() -> SceneEngine:
    """The rose demo finely tessellated (about 90k triangles)."""
    return _engine("fig8-rose", 0.02)


def _check_proxy(points: np.ndarray, faces: np.ndarray, index: np.ndarray,
                 proxy_faces: np.ndarray) -> None:
    assert np.all(np.diff(index) > 0), "increasing, no repeats"
    assert np.isin(index, np.unique(faces)).all(), "vertices of the mesh's own triangles"
    assert proxy_faces.min() >= 0 and proxy_faces.max() < len(index)
    f = proxy_faces
    assert np.all((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0]))
    # The proxy covers the mesh: no vertex of the mesh is far from a proxy vertex.
    diag = float(np.linalg.norm(np.ptp(points, axis=0)))
    gap, _ = cKDTree(points[index]).query(points[np.unique(faces)])
    assert gap.max() < 0.05 * diag


@pytest.mark.parametrize("name", ["fig8-rose", "fig5-weld", "fig9-annulus", "fig2-drops"])
def test_a_proxy_keeps_mesh_vertices_and_covers_the_mesh(name: str) -> None:
    engine = _engine(name)
    target = max(len(engine.faces) // 6, 500)
    index, faces = simplify(engine.points, engine.faces, target)
    _check_proxy(engine.points, engine.faces, index, faces)
    assert len(faces) < len(engine.faces) / 2


def test_the_proxy_keeps_the_meshs_orientation(rose: SceneEngine) -> None:
    proxy = Proxy.build(rose.points, rose.faces)
    assert PROXY_FACES / 2 < proxy.n_faces < 2 * PROXY_FACES
    # The enclosed volume keeps its sign and about its size: the triangles face as the mesh's.
    def volume(p: np.ndarray, f: np.ndarray) -> float:
        a, b, c = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6)

    full = volume(rose.points, rose.faces[rose.closed_faces])
    coarse = volume(proxy.points_of(rose.points), proxy.faces)
    assert full > 0 and coarse == pytest.approx(full, rel=0.05)
    # Its normals point the way the mesh's do at the same vertices.
    mine = proxy.normals(proxy.points_of(rose.points))
    theirs = proxy.points_of(rose.normals)
    agree = np.einsum("ij,ij->i", mine, theirs)
    assert np.median(agree) > 0.95


def test_a_small_mesh_is_its_own_proxy() -> None:
    vertices, triangles = icosphere((0, 0, 0), 1.0, 0.3)
    index, faces = simplify(vertices, triangles, target=10 * len(triangles))
    np.testing.assert_array_equal(index, np.arange(len(vertices)))
    np.testing.assert_array_equal(faces, triangles)


@pytest.mark.parametrize("tool", [
    Vortex((0.1, 0.2, 0.0), (0.3, 1.0, 0.2), 0.3, 2.0, 0.5),
    Line((0.0, 0.1, 0.0), (1.0, 0.0, 0.3), 0.2, 0.6),
    Weld((0.0, 0.0, 0.1), (0.0, 1.0, 0.0), 1.5),
    None,
])
def test_the_proxys_preview_is_the_full_previews_at_its_vertices(rose: SceneEngine,
                                                                  tool) -> None:
    proxy = Proxy.build(rose.points, rose.faces)
    sub = rose.preview_subset(tool, proxy.index)
    committed = rose.points.copy()
    full = rose.preview_tool(tool)
    np.testing.assert_array_equal(sub, full[proxy.index])
    rose.evaluate_committed()
    np.testing.assert_array_equal(rose.points, committed)


def test_the_proxys_preview_leaves_the_full_points_as_committed(rose: SceneEngine) -> None:
    committed = rose.evaluate_committed().copy()
    proxy = Proxy.build(rose.points, rose.faces)
    for i, alpha in enumerate((0.5, 1.0, 2.0)):  # a drag: the same tool growing
        rose.preview_subset(Vortex((0, 0, 0), (0, 1, 0), 0.3, alpha, 0.5), proxy.index)
        if i:  # the first frame evaluates the history at the proxy's vertices, once
            assert rose.stats.tools_evaluated == 1, "only the dragged step is evaluated"
    np.testing.assert_array_equal(rose.points, committed)


def test_the_builder_builds_in_its_process_and_keeps_the_latest_request_only(
        rose: SceneEngine) -> None:
    builder = ProxyBuilder()
    try:
        builder.request(1, rose.points, rose.faces)
        builder.request(2, rose.points, rose.faces, target=4000)
        assert builder.result(1) is None, "a superseded request gives nothing"
        proxy = builder.wait(2)
        assert proxy is not None and proxy.n_faces < 8000
        index, faces = simplify(rose.points, rose.faces, 4000)
        np.testing.assert_array_equal(proxy.index, index)
        np.testing.assert_array_equal(proxy.faces, faces)
    finally:
        builder.shutdown()


def test_the_builders_process_ends_with_the_window_process_even_when_killed(
        tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "window.py"
    script.write_text(
        "import os, sys\n"
        "import numpy as np\n"
        "if __name__ == '__main__':\n"
        "    from app.gui.lod import ProxyBuilder\n"
        "    from marble_core.primitives import icosphere\n"
        "    v, f = icosphere((0, 0, 0), 1.0, 0.05)\n"
        "    b = ProxyBuilder()\n"
        "    b.request(1, v, f, target=500)\n"
        "    assert b.wait(1) is not None\n"
        "    print(b.process_id, flush=True)\n"
        "    os.kill(os.getpid(), 9)\n")
    root = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        p for p in (root, os.environ.get("PYTHONPATH")) if p)}
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          env=env, timeout=120)
    assert done.returncode == -signal.SIGKILL, done.stderr
    (child,) = map(int, done.stdout.split())

    def alive() -> bool:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            return False
        return True

    deadline = time.monotonic() + 10
    while alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(), "the builder's process outlived the killed window"
